"""`python -m surfacenet_addon bench`: the matmul peak and SurfaceNet's throughput, one run.

Prints, for each device (the CPU, and CUDA when a GPU is present), in each precision the
device runs natively (runtime.DeviceCapability; the others are skipped, and it says why):
- the matmul peak (GFLOP/s, best over a few square sizes and, on the CPU, over MKL and oneDNN);
- SurfaceNet throughput in cube pairs per second at s = 32 and 64, a few batch sizes, for
  the plain model (autocast, as training runs it) and for the inference form
  (`inference.optimise`);
- the ratio of the network's achieved FLOP rate to the matmul peak of the same precision.
An emulated precision (bf16 on an AVX2 CPU) would take many minutes and rate nothing the
product uses, so it is never timed.

The network's FLOPs are counted from its layer shapes (`network_flops`: 2·Cin·Cout·k³ per
output voxel of every convolution; BN, ReLU, pooling and upsampling are not counted).

Measurements are interleaved: every round times each case once, the matmul peak included,
and each figure is the best round. On a shared machine this keeps peak and network
comparable (a burst of load hits both), and the best of N filters pre-emptions. With
`--clock cpu` the process CPU time is used instead of wall time: with `--threads 1` it
discounts time-slicing by other processes (see docs/BENCHMARKS.md).

`--json`: the last line printed is one JSON object (keys documented in docs/BENCHMARKS.md).
`--quick`: the device's best native precision at s = 32, batch 4 only, two rounds: a smoke
test (seconds).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import torch

from .network.inference import optimise
from .network.runtime import PRECISIONS, Runtime, cpu_capability, device_capability
from .network.surfacenet import SurfaceNet, SurfaceNetConfig


def network_flops(s: int, config: SurfaceNetConfig = SurfaceNetConfig(), per_layer: bool = False):
    """FLOPs of one forward pass on one s³ cube pair, from the layer shapes (a forward pass on
    the meta device records each convolution's output shape): Σ 2·Cin·Cout·k³·voxels_out."""
    with torch.device("meta"):
        net = SurfaceNet(config).eval()
        x = torch.empty(1, 6, s, s, s)
    counts = {}

    def hook(mod, _inp, out, name):
        k = mod.kernel_size
        counts[name] = 2 * (mod.in_channels // mod.groups) * k[0] * k[1] * k[2] * out.shape[1:].numel()

    hooks = [
        mod.register_forward_hook(lambda m, i, o, n=name: hook(m, i, o, n))
        for name, mod in net.named_modules()
        if isinstance(mod, torch.nn.Conv3d)
    ]
    try:
        with torch.no_grad():
            net(x)
    finally:
        for h in hooks:
            h.remove()
    return dict(counts) if per_layer else float(sum(counts.values()))


def _sync(device: torch.device):
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _clock(kind: str):
    return time.process_time if kind == "cpu" else time.perf_counter


#: The matmul libraries timed on the CPU; the peak is the best of them. MKL's sgemm runs its
#: AVX2 code on AMD CPUs with AVX-512 (Zen 5: about 95 GFLOP/s a core against oneDNN's 200–214),
#: so an fp32 peak from torch.mm alone sat at half the machine's and rated the network at 220 %.
CPU_MATMUL_LIBRARIES = ("mkl", "onednn")


def _matmul_case(dtype, n, device, library="mkl"):
    """One n×n×n matmul: torch.mm (MKL on the CPU, cuBLAS on CUDA) or oneDNN's inner product."""
    g = torch.Generator(device="cpu").manual_seed(0)
    a = torch.randn(n, n, generator=g).to(device=device, dtype=dtype)
    b = torch.randn(n, n, generator=g).to(device=device, dtype=dtype)
    if library == "onednn":
        from torch.utils import mkldnn

        lin = torch.nn.Linear(n, n, bias=False).to(dtype)
        with torch.no_grad():
            lin.weight.copy_(b)
        lin, a = mkldnn.to_mkldnn(lin), a.to_mkldnn()
        return (lambda: lin(a)), 2.0 * n ** 3
    return (lambda: torch.mm(a, b)), 2.0 * n ** 3


def _net_case(model, variant, dtype, s, batch, device):
    """A callable running one forward pass of `batch` cube pairs, as the pipeline would."""
    x = torch.randn(batch, 6, s, s, s, generator=torch.Generator().manual_seed(batch)).to(device)
    cl = dtype != torch.float32 or device.type == "cuda"
    rt = Runtime(device, dtype, channels_last=cl)
    if variant == "plain":
        net = rt.prepare_model(model)

        def run():
            with rt.autocast():
                return net(rt.prepare_input(x)).float()
    else:
        net = optimise(model, rt)

        def run():
            return net(x).float()
    return run


def _measure(cases: dict, rounds: int, clock, device, inner: dict | None = None) -> dict:
    """Best time (s) per case over `rounds` interleaved rounds (after one warm-up each).
    inner[name]: repetitions per round (best of them), for short cases like the matmul."""
    inner = inner or {}
    best = {k: float("inf") for k in cases}
    with torch.inference_mode():
        for f in cases.values():
            f()
        _sync(device)
        for _ in range(rounds):
            for k, f in cases.items():
                for _ in range(inner.get(k, 1)):
                    _sync(device)
                    t = clock()
                    f()
                    _sync(device)
                    best[k] = min(best[k], clock() - t)
    return best


def _default_batches(device: torch.device, precision: str, s: int) -> list:
    if device.type == "cuda":
        return {32: [8, 32], 64: [4, 8]}.get(s, [4])
    if precision == "fp32":  # about 7x slower than bf16 on an AMX CPU: fewer cases
        return {32: [1, 4], 64: [1]}.get(s, [1])
    return {32: [1, 4, 8], 64: [1, 2]}.get(s, [1])


def native_plan(args, native: tuple) -> tuple[list, dict]:
    """(the precisions to time, the asked-for ones skipped) on a device whose native
    precisions are `native` (best first)."""
    asked = [native[0]] if args.quick else (args.precisions or list(native))
    keep = [p for p in asked if p in native]
    return keep, [p for p in asked if p not in native]


def _plan(args, device, precisions) -> list:
    """(variant, precision, s, batch) of every network case."""
    if args.quick:
        return [(v, precisions[0], 32, 4) for v in args.variants]
    return [
        (v, p, s, b)
        for p in precisions
        for s in args.sizes
        for b in (args.batches or _default_batches(device, p, s))
        for v in args.variants
    ]


def bench_device(args, device: torch.device) -> dict:
    """All measurements on one device; returns the flat result dict (unprefixed keys)."""
    clock = _clock(args.clock if device.type == "cpu" else "wall")
    cap = device_capability(str(device) if device.type != "cuda" else f"cuda:{device.index or 0}")
    precisions, skipped = native_plan(args, cap.native)
    skipped = {p: cap.why_not.get(p, "not native on this device") for p in skipped}
    if device.type == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = False
        torch.backends.cudnn.allow_tf32 = False
        sizes = [4096, 8192] if not args.quick else [4096]
        libraries = ("cublas",)
    else:
        sizes = [2048] if args.quick else [1024, 2048]  # 4096 adds seconds, not peak (docs/BENCHMARKS.md)
        libraries = CPU_MATMUL_LIBRARIES if torch.backends.mkldnn.is_available() else ("mkl",)
    cases, flops = {}, {}
    for p in precisions:
        for n in sizes:
            for lib in libraries:
                key = ("matmul", p, n, lib)
                cases[key], flops[key] = _matmul_case(PRECISIONS[p], n, device, lib)
    model = SurfaceNet(SurfaceNetConfig()).eval()  # random weights: the speed does not depend on them
    plan = _plan(args, device, precisions)
    for v, p, s, b in plan:
        cases[(v, p, s, b)] = _net_case(model, v, PRECISIONS[p], s, b, device)
        flops[(v, p, s, b)] = network_flops(s) * b
    inner = {k: 3 for k in cases if k[0] == "matmul"}
    load0 = round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None
    t0 = time.perf_counter()
    best = _measure(cases, args.rounds, clock, device, inner)
    wall = time.perf_counter() - t0
    res = {
        "device": cap.name,
        "kernels": cap.kernels,
        "native_precisions": list(cap.native),
        "skipped_precisions": skipped,
        "threads": torch.get_num_threads() if device.type == "cpu" else None,
        "clock": args.clock if device.type == "cpu" else "wall",
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", ""),
        "rounds": args.rounds,
        "loadavg_before": load0,
        "loadavg_after": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
        "seconds": round(wall, 1),
        "flops_per_cube_s32": network_flops(32),
        "flops_per_cube_s64": network_flops(64),
    }
    for p in precisions:
        rates = {(n, lib): flops[("matmul", p, n, lib)] / best[("matmul", p, n, lib)] / 1e9
                 for n in sizes for lib in libraries}
        res[f"matmul_{p}_gflops"] = round(max(rates.values()), 1)
        res[f"matmul_{p}_by_size"] = {str(n): round(max(r for (m, _), r in rates.items() if m == n), 1) for n in sizes}
        res[f"matmul_{p}_by_library"] = {lib: round(max(r for (_, k), r in rates.items() if k == lib), 1)
                                          for lib in libraries}
    rows = []
    for v, p, s, b in plan:
        t = best[(v, p, s, b)]
        g = flops[(v, p, s, b)] / t / 1e9
        rows.append({
            "variant": v, "precision": p, "s": s, "batch": b,
            "ms_per_call": round(t * 1e3, 2), "ms_per_cube": round(t * 1e3 / b, 2),
            "cubes_per_s": round(b / t, 2), "gflops": round(g, 1),
            "efficiency": round(g / res[f"matmul_{p}_gflops"], 3),
        })
    res["results"] = rows
    # Headline per (precision, s): the best optimised case at batch >= 4 (the issue's
    # condition), else the best optimised case, else the best of any variant.
    for p in {r["precision"] for r in rows}:
        for s in {r["s"] for r in rows}:
            sel = [r for r in rows if r["precision"] == p and r["s"] == s]
            pick = ([r for r in sel if r["variant"] == "optimised" and r["batch"] >= 4]
                    or [r for r in sel if r["variant"] == "optimised"] or sel)
            if not pick:
                continue
            top = max(pick, key=lambda r: r["gflops"])
            res[f"net_{p}_s{s}_gflops"] = top["gflops"]
            res[f"net_{p}_s{s}_cubes_per_s"] = top["cubes_per_s"]
            res[f"net_{p}_s{s}_batch"] = top["batch"]
            res[f"net_{p}_s{s}_variant"] = top["variant"]
            res[f"efficiency_{p}_s{s}"] = round(top["gflops"] / res[f"matmul_{p}_gflops"], 3)
    return res


def _print_table(res: dict, prefix: str, out):
    dev = prefix.rstrip("_") or "cpu"
    omp = f"  OMP_WAIT_POLICY={res['omp_wait_policy']}" if res.get("omp_wait_policy") else ""
    out.write(f"\n== {dev}: {res['device']} ({res['kernels']})  threads {res['threads']}{omp}  clock {res['clock']}  "
              f"rounds {res['rounds']}  load {res['loadavg_before']} -> {res['loadavg_after']}  ({res['seconds']} s)\n")
    for p, why in res["skipped_precisions"].items():
        out.write(f"skipped {p}: {why}\n")
    for p in ("fp32", "bf16", "fp16"):
        if f"matmul_{p}_gflops" in res:
            sizes = ", ".join(f"{n}: {g:.0f}" for n, g in res[f"matmul_{p}_by_size"].items())
            libs = ", ".join(f"{k}: {g:.0f}" for k, g in res[f"matmul_{p}_by_library"].items())
            out.write(f"matmul peak {p}: {res[f'matmul_{p}_gflops']:8.0f} GFLOP/s   (by size {sizes}; by library {libs})\n")
    out.write(f"SurfaceNet FLOPs per cube pair: s=32 {res['flops_per_cube_s32'] / 1e9:.2f} G, "
              f"s=64 {res['flops_per_cube_s64'] / 1e9:.2f} G\n")
    out.write(f"{'variant':10s} {'prec':5s} {'s':>3s} {'batch':>5s} {'ms/cube':>9s} {'cubes/s':>8s} {'GFLOP/s':>8s} {'of peak':>8s}\n")
    for r in res["results"]:
        out.write(f"{r['variant']:10s} {r['precision']:5s} {r['s']:3d} {r['batch']:5d} {r['ms_per_cube']:9.2f} "
                  f"{r['cubes_per_s']:8.2f} {r['gflops']:8.0f} {100 * r['efficiency']:7.1f}%\n")
    for k in sorted(res):
        if k.startswith("efficiency_"):
            tag = k[len("efficiency_"):]
            out.write(f"headline {tag}: {res['net_' + tag + '_gflops']:.0f} GFLOP/s = {100 * res[k]:.1f}% of the matmul peak "
                      f"({res['net_' + tag + '_variant']}, batch {res['net_' + tag + '_batch']})\n")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m surfacenet_addon bench", description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="end with one JSON line of all figures")
    p.add_argument("--quick", action="store_true", help="best native precision, s=32, batch 4, two rounds (smoke test)")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"],
                   help="auto: the CPU, and CUDA too when a GPU is present")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads on the CPU (default: all cores)")
    p.add_argument("--rounds", type=int, default=None, help="interleaved rounds, best one kept (default 3, quick 2)")
    p.add_argument("--clock", choices=["wall", "cpu"], default="wall",
                   help="cpu: process CPU time (use with --threads 1 on a loaded machine)")
    p.add_argument("--sizes", type=lambda t: [int(v) for v in t.split(",")], default=[32, 64], help="cube sizes, e.g. 32,64")
    p.add_argument("--batches", type=lambda t: [int(v) for v in t.split(",")], default=None, help="batch sizes, e.g. 1,4,8")
    p.add_argument("--precisions", type=lambda t: t.split(","), default=None,
                   help="e.g. fp32,bf16 (default: those the device runs natively; others are skipped)")
    p.add_argument("--variants", type=lambda t: t.split(","), default=["plain", "optimised"],
                   help="plain (autocast model) and/or optimised (inference.optimise)")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    if args.rounds is None:
        args.rounds = 2 if args.quick else 3
    bad = [v for v in args.variants if v not in ("plain", "optimised")] + [p for p in args.precisions or [] if p not in PRECISIONS]
    if bad:
        print(f"error: unknown variant or precision: {', '.join(bad)}", file=sys.stderr)
        return 2
    threads_before = torch.get_num_threads()
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        return _run(args)
    finally:
        torch.set_num_threads(threads_before)


def _run(args) -> int:
    out = sys.stdout
    cap = cpu_capability()
    out.write(f"torch {torch.__version__}, {os.cpu_count()} CPUs: {cap.name} ({cap.kernels}), native on the CPU: "
              f"{', '.join(cap.native)}, oneDNN: {torch.backends.mkldnn.is_available()}\n")
    devices = []
    if args.device in ("auto", "cpu"):
        devices.append(torch.device("cpu"))
    if args.device == "cuda" or (args.device == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            print("error: --device cuda but this torch build sees no CUDA GPU", file=sys.stderr)
            return 2
        devices.append(torch.device("cuda"))
    summary = {"torch": torch.__version__, "quick": bool(args.quick)}
    for dev in devices:
        res = bench_device(args, dev)
        prefix = "" if dev.type == "cpu" else "cuda_"
        _print_table(res, prefix, out)
        summary.update({prefix + k: v for k, v in res.items()})
    out.flush()
    if args.json:
        out.write(json.dumps(summary) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
