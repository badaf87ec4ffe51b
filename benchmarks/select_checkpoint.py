"""Compare SurfaceNet weights on a larger held-out set than the trainer's 48 validation cubes.

    PYTHONPATH=. python benchmarks/select_checkpoint.py RUN_DIR/best.pt RUN_DIR/last.pt ... \
        [--cubes 192] [--config RUN_DIR/config.json] [--json]

Each argument is a weights file (weights.save_weights) or a training checkpoint (last.pt:
its model is taken). The cubes come from the training generator's validation seed range
(≥ 10⁹ + 10⁶, never used for training, and disjoint from the trainer's own validation
cubes), sampled as the run's config says, fused over `val_pairs` pairs. Prints the loss,
precision, recall and F at the config's τ for each file, best F last.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from surfacenet_addon.network.runtime import choose_runtime  # noqa: E402
from surfacenet_addon.network.surfacenet import SurfaceNet, SurfaceNetConfig  # noqa: E402
from surfacenet_addon.training.config import TrainConfig  # noqa: E402
from surfacenet_addon.training.train import VAL_SEED, validate, validation_set  # noqa: E402
from surfacenet_addon.network.weights import load_weights  # noqa: E402

SEED_OFFSET = 10**6


def load_any(path: str) -> SurfaceNet:
    st = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(st, dict) and "model" in st and "optimizer" in st:  # a training checkpoint
        net = SurfaceNet(SurfaceNetConfig.from_dict({"width": 0.5, **st.get("config", {})}))
        net.load_state_dict(st["model"])
        return net
    return load_weights(path)[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights", nargs="+")
    ap.add_argument("--cubes", type=int, default=192)
    ap.add_argument("--config", default=os.path.join(ROOT, "runs", "main", "config.json"))
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    with open(a.config) as f:
        cfg = TrainConfig.from_dict(json.load(f))
    rt = choose_runtime("cpu", "auto")
    cfg.val_cubes = a.cubes
    val = validation_set(cfg, "cpu", first_seed=VAL_SEED + SEED_OFFSET)
    rows = []
    for p in a.weights:
        r = validate(load_any(p), val, cfg, rt)
        rows.append({"weights": p, **{k: round(float(v), 4) for k, v in r.items()}})
        print(f"{p}: loss {r['val_loss']:.4f}  P {r['val_precision']:.3f}  R {r['val_recall']:.3f}  F {r['val_f']:.3f}", flush=True)
    best = max(rows, key=lambda r: r["val_f"])
    print(f"best F: {best['weights']} ({best['val_f']:.3f}) on {a.cubes} held-out cubes")
    if a.json:
        print(json.dumps({"cubes": a.cubes, "rows": rows, "best": best["weights"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
