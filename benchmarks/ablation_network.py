"""What each inference optimisation buys, measured in one interleaved run.

    python benchmarks/ablation_network.py [--batch 4] [--s 32] [--rounds 6] [--threads N] [--clock cpu]

Variants, each a step on the previous one (bf16, channels_last_3d throughout):
  autocast        the plain SurfaceNet under bf16 autocast (how training and pipeline.py run it)
  bf16-weights    the plain SurfaceNet converted with model.to(torch.bfloat16), no autocast
  fused-noprepack FusedSurfaceNet, whole batch, weights reordered by oneDNN on every call
  fused-batch     FusedSurfaceNet, whole batch, weights packed once
  fused           FusedSurfaceNet as `inference.optimise` builds it (full-res layers per sample)
Prints ms per cube pair, GFLOP/s and the ratio to the bf16 matmul peak measured in the same rounds.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from surfacenet_addon.bench import network_flops  # noqa: E402
from surfacenet_addon.network.inference import FusedSurfaceNet  # noqa: E402
from surfacenet_addon.network.surfacenet import SurfaceNet  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--s", type=int, default=32)
    p.add_argument("--rounds", type=int, default=6)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--clock", choices=["wall", "cpu"], default="wall")
    a = p.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    clock = time.process_time if a.clock == "cpu" else time.perf_counter
    cl, bf = torch.channels_last_3d, torch.bfloat16
    torch.manual_seed(0)
    model = SurfaceNet().eval().to(memory_format=cl)
    as_bf16 = SurfaceNet().eval()
    as_bf16.load_state_dict(model.state_dict())
    as_bf16 = as_bf16.to(dtype=bf, memory_format=cl)
    x = torch.randn(a.batch, 6, a.s, a.s, a.s)
    mats = {n: torch.randn(n, n, dtype=bf) for n in (1024, 2048)}  # the peak: the better of two sizes, as in `bench`

    def autocast():
        with torch.autocast("cpu", dtype=bf):
            return model(x.contiguous(memory_format=cl)).float()

    variants = {
        "autocast": autocast,
        "bf16-weights": lambda: as_bf16(x.to(bf, memory_format=cl)).float(),
        "fused-noprepack": (lambda f=FusedSurfaceNet(model, bf, full_res_chunk=None, prepack=False): f(x).float()),
        "fused-batch": (lambda f=FusedSurfaceNet(model, bf, full_res_chunk=None): f(x).float()),
        "fused": (lambda f=FusedSurfaceNet(model, bf): f(x).float()),
        **{f"matmul{n}": (lambda m=m: torch.mm(m, m)) for n, m in mats.items()},
    }
    best = {k: float("inf") for k in variants}
    with torch.inference_mode():
        for f in variants.values():
            f()
        for _ in range(a.rounds):
            for k, f in variants.items():
                for _ in range(3 if k.startswith("matmul") else 1):
                    t = clock()
                    f()
                    best[k] = min(best[k], clock() - t)
    peak = max(2 * n ** 3 / best[f"matmul{n}"] / 1e9 for n in mats)
    flops = network_flops(a.s) * a.batch
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"s={a.s} batch={a.batch} threads={torch.get_num_threads()} clock={a.clock} "
          f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', '')} load={load:.1f}  bf16 matmul peak {peak:.0f} GFLOP/s")
    base = best["autocast"]
    for k, t in best.items():
        if k.startswith("matmul"):
            continue
        g = flops / t / 1e9
        print(f"  {k:16s} {1e3 * t / a.batch:8.2f} ms/cube  {g:6.0f} GFLOP/s  {100 * g / peak:5.1f}% of peak  x{base / t:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
