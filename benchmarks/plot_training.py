"""Plot a training run's validation curve (RUN_DIR/metrics.jsonl) to a PNG.

    .venv-backend/bin/python benchmarks/plot_training.py runs/main --out docs/model/validation_curve.png
(matplotlib: pip install -r requirements-bench.txt)
"""
import argparse
import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("run_dir")
    p.add_argument("--out", required=True)
    a = p.parse_args()
    rows = [json.loads(line) for line in open(os.path.join(a.run_dir, "metrics.jsonl")) if line.strip()]
    samples = [r["samples"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(samples, [r["val_loss"] for r in rows], "o-", ms=3)
    ax[0].set_xlabel("training cubes seen")
    ax[0].set_ylabel("validation loss (balanced BCE)")
    for key, label in (("val_f", "F"), ("val_precision", "precision"), ("val_recall", "recall")):
        ax[1].plot(samples, [r[key] for r in rows], "o-", ms=3, label=label)
    ax[1].set_xlabel("training cubes seen")
    ax[1].set_ylabel("per-voxel score, τ = 0.7, 1-voxel tolerance")
    ax[1].legend()
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out} ({len(rows)} validations)")


if __name__ == "__main__":
    main()
