"""Plot `python -m surfacenet_addon bench --json` results as PNG (needs requirements-bench.txt).

    python -m surfacenet_addon bench --json | tail -1 > bench.json
    python benchmarks/plot_network.py bench.json --out docs/bench/network_cpu.png

One bar per measured case (variant, precision, s, batch) in GFLOP/s, with the matmul peaks of
the same run as lines and the 70 %-of-bf16-peak target dashed; a second panel gives cube
pairs per second.
"""
from __future__ import annotations

import argparse
import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def load(path: str) -> dict:
    with open(path) as f:
        lines = [ln for ln in f.read().splitlines() if ln.strip().startswith("{")]
    return json.loads(lines[-1])


def plot(res: dict, out: str, prefix: str = "") -> None:
    rows = res[prefix + "results"]
    labels = [f"{r['variant'][:3]} {r['precision']}\ns={r['s']} b={r['batch']}" for r in rows]
    colors = ["#4c72b0" if r["variant"] == "optimised" else "#a0a0a0" for r in rows]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(max(6, 0.7 * len(rows) + 2), 7), sharex=True)
    x = range(len(rows))
    ax1.bar(x, [r["gflops"] for r in rows], color=colors)
    for p, style in (("bf16", "-"), ("fp32", ":")):
        peak = res.get(f"{prefix}matmul_{p}_gflops")
        if peak:
            ax1.axhline(peak, color="k", ls=style, lw=1, label=f"matmul peak {p}: {peak:.0f}")
    if res.get(prefix + "matmul_bf16_gflops"):
        ax1.axhline(0.7 * res[prefix + "matmul_bf16_gflops"], color="r", ls="--", lw=1, label="70 % of the bf16 peak")
    for i, r in enumerate(rows):
        ax1.text(i, r["gflops"], f"{100 * r['efficiency']:.0f}%", ha="center", va="bottom", fontsize=7)
    ax1.set_ylabel("GFLOP/s")
    ax1.legend(fontsize=7, loc="upper left")
    la, lb = res.get(prefix + "loadavg_before"), res.get(prefix + "loadavg_after")
    load = f"load average {la:.1f} → {lb:.1f}" if la is not None and lb is not None else "load unknown"
    ax1.set_title(f"SurfaceNet on {res.get(prefix + 'device')} (threads: {res.get(prefix + 'threads')}, clock: {res.get(prefix + 'clock')}, {load})", fontsize=9)
    ax2.bar(x, [r["cubes_per_s"] for r in rows], color=colors)
    ax2.set_ylabel("cube pairs / s")
    ax2.set_xticks(list(x))
    ax2.set_xticklabels(labels, fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("json", help="file whose last JSON line is the bench output")
    p.add_argument("--out", default="network_throughput.png")
    p.add_argument("--cuda", action="store_true", help="plot the cuda_ figures instead of the CPU's")
    a = p.parse_args(argv)
    plot(load(a.json), a.out, "cuda_" if a.cuda else "")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
