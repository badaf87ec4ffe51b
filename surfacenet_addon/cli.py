"""Command line: `python -m surfacenet_addon {reconstruct,evaluate,train,bench}`."""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time

from .errors import Cancelled, SurfaceNetError


def _progress_bar(stream=sys.stderr):
    """A one-line progress bar with an ETA on stderr (only redrawn when a TTY or every 10 %)."""
    state = {"stage": None, "t0": 0.0, "last_pct": -1}

    def show(stage, done, total):
        now = time.monotonic()
        if stage != state["stage"]:
            state.update(stage=stage, t0=now, last_pct=-1)
        pct = int(100 * done / max(total, 1))
        if not stream.isatty() and pct // 10 == state["last_pct"] // 10 and done < total:
            return
        state["last_pct"] = pct
        el = now - state["t0"]
        eta = el / done * (total - done) if done else 0.0
        bar = "#" * (pct // 4) + "-" * (25 - pct // 4)
        end = "\n" if done >= total or not stream.isatty() else "\r"
        unit = "cubes" if stage.endswith("network") else "views" if stage.endswith("load") else "steps"
        stream.write(f"{stage:13s} [{bar}] {done}/{total} {unit}  {el:6.1f}s elapsed  ETA {eta:6.1f}s{end}")
        stream.flush()

    return show


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default, except where there is none or the help says it already."""

    def _get_help_string(self, action):
        if action.default in (None, False, argparse.SUPPRESS) or "default" in (action.help or "") or \
                isinstance(action, argparse._StoreFalseAction):  # --no-X: its default is "not given"
            return action.help
        return super()._get_help_string(action)


def _number(kind, name, lo=None, hi=None, lo_open=False, hi_open=False):
    """An argparse type: a `kind` (int or float) in [lo, hi] (open where said), or an error
    that names the option and the allowed range."""
    lo_s = "" if lo is None else ("(" if lo_open else "[") + f"{lo:g}"
    hi_s = "" if hi is None else f"{hi:g}" + (")" if hi_open else "]")
    if lo is not None and hi is not None:
        allowed = f"in {lo_s}, {hi_s}"
    elif lo is not None:
        allowed = f"{'>' if lo_open else '≥'} {lo:g}"
    elif hi is not None:
        allowed = f"{'<' if hi_open else '≤'} {hi:g}"
    else:
        allowed = "finite"

    def parse(text):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be {'an integer' if kind is int else 'a number'} "
                                             f"{allowed}, got {text!r}") from None
        if v != v or (lo is not None and (v < lo or (lo_open and v == lo))) or \
                (hi is not None and (v > hi or (hi_open and v == hi))) or v in (float("inf"), float("-inf")):
            raise argparse.ArgumentTypeError(f"{name} must be {allowed}, got {text}")
        return v

    parse.__name__ = kind.__name__  # argparse's "invalid <name> value" fallback
    return parse


def _device(text):
    if text in ("auto", "cpu", "cuda", "mps") or (text.startswith("cuda:") and text[5:].isdigit()):
        return text
    raise argparse.ArgumentTypeError(f"--device must be auto, cpu, cuda, cuda:N or mps, got {text!r}")


def _shard(text):
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard must look like I/N (e.g. 0/4), got {text!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise argparse.ArgumentTypeError(f"--shard I/N needs N ≥ 1 and 0 ≤ I < N, got {text}")
    return text


def _add_threshold_args(p: argparse.ArgumentParser) -> None:
    """τ, γ, β and --adaptive, as reconstruct and merge take them (defaults and help:
    run_config.Params)."""
    from .run_config import ADAPTIVE_BETA, argparse_kwargs as kw

    p.add_argument("--tau", type=_number(float, "--tau", 0, 1, True, True), **kw("tau"))
    p.add_argument("--gamma", type=_number(float, "--gamma", 0, 1), **kw("gamma"))
    p.add_argument("--beta", type=_number(float, "--beta", 0), **kw("beta"))
    p.add_argument("--adaptive", action="store_true", help=f"adaptive threshold with β = {ADAPTIVE_BETA:g}")
    p.add_argument("--verify-min", type=_number(float, "--verify-min", -1, 1), **kw("verify_min"))
    p.add_argument("--verify-share", type=_number(float, "--verify-share", 0, 1), **kw("verify_share"))


def build_parser() -> argparse.ArgumentParser:
    from .run_config import argparse_kwargs as kw

    p = argparse.ArgumentParser(prog="python -m surfacenet_addon", description="SurfaceNet multi-view stereo")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("reconstruct", help="reconstruct points from calibrated views", formatter_class=_HelpFormatter)
    r.add_argument("dataset", help="par / transforms / job file, or a DTU or Strecha folder")
    r.add_argument("--format", choices=["middlebury", "dtu", "nerf", "strecha", "colmap", "json"], default=None,
                   help="dataset format (guessed when left out)")
    r.add_argument("--bbox", nargs=6, type=_number(float, "--bbox"), metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
                   help="volume: its min and max corners, in the dataset's world units (the cameras' units: "
                        "mm for DTU, m for most others; default: the dataset's own box, if it has one)")
    r.add_argument("--voxel-size", type=_number(float, "--voxel-size", 0, lo_open=True),
                   help="voxel edge in the dataset's world units (> 0; default: the dataset's suggested size)")
    r.add_argument("--out", default="points.ply", help="output PLY")
    r.add_argument("--cache", help="result cache (default: next to --out, .npz)")
    r.add_argument("--mesh", help="also write a triangle mesh of the surface here (PLY; surface_mesh.py)")
    r.add_argument("--report", help="write the run's summary as JSON here")
    r.add_argument("--cube-size", type=int, **kw("cube_size"))
    _add_threshold_args(r)
    r.add_argument("--nv", type=_number(int, "--nv", 1), **kw("nv"))
    r.add_argument("--subvoxel", action=argparse.BooleanOptionalAction, **kw("subvoxel"))
    r.add_argument("--device", type=_device, **kw("device"))
    r.add_argument("--precision", **kw("precision"))
    r.add_argument("--weights", **kw("weights"))
    r.add_argument("--views", default=None, help="comma-separated view names to use")
    r.add_argument("--threads", type=_number(int, "--threads", 1), **kw("threads"))
    r.add_argument("--method", **kw("method"))
    r.add_argument("--pairs", **kw("pairs"))
    r.add_argument("--fusion", **kw("fusion"))
    r.add_argument("--no-rejection", dest="rejection", action="store_false", **kw("rejection"))
    # None: on, except on a shard (cmd_reconstruct).
    r.add_argument("--visibility-pass", action=argparse.BooleanOptionalAction, **kw("visibility_pass", default=None))
    # default None here: the RunConfig default (clamped to --nv) unless given, when it is checked
    r.add_argument("--first-pass-nv", type=_number(int, "--first-pass-nv", 1), metavar="N",
                   **kw("first_pass_nv", default=None))
    r.add_argument("--skip-empty", action=argparse.BooleanOptionalAction, **kw("skip_empty"))
    r.add_argument("--no-backdrop-hull", dest="backdrop_hull", action="store_false", **kw("backdrop_hull"))
    r.add_argument("--no-verify", dest="verify", action="store_false", **kw("verify"))
    r.add_argument("--up", **kw("up"))
    r.add_argument("--view-pair-weights", **kw("view_pair_weights"))
    r.add_argument("--full-resolution", dest="match_footprint", action="store_false", **kw("match_footprint"))
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--shard", type=_shard, metavar="I/N", **kw("shard", default="0/1"))

    m = sub.add_parser("merge", help="join the caches of a sharded run and extract the points",
                       formatter_class=_HelpFormatter)
    m.add_argument("parts", nargs="+", help="the N shard caches (.npz)")
    m.add_argument("--out", default="points.ply", help="output PLY (missing folders are created)")
    m.add_argument("--cache", help="merged cache (default: next to --out, .npz)")
    m.add_argument("--mesh", help="also write a triangle mesh of the surface here (PLY; surface_mesh.py)")
    _add_threshold_args(m)
    m.add_argument("--nv", type=_number(int, "--nv", 1), default=None,
                   help="view pairs to fuse (default: all the cache has)")
    m.add_argument("--subvoxel", action=argparse.BooleanOptionalAction, **kw("subvoxel"))

    e = sub.add_parser("evaluate", help="DTU-style accuracy and completeness against reference points",
                       formatter_class=_HelpFormatter)
    e.add_argument("points", help="reconstructed PLY")
    e.add_argument("--reference", required=True, help="reference PLY or .npy of points")
    e.add_argument("--voxel-size", type=_number(float, "--voxel-size", 0, lo_open=True), required=True,
                   help="the reconstruction's voxel edge, in the points' units (> 0)")
    e.add_argument("--spacing", type=_number(float, "--spacing", 0, lo_open=True), default=None,
                   help="thinning spacing (> 0; default: half a voxel)")
    e.add_argument("--cap", type=_number(float, "--cap", 0, lo_open=True), default=None,
                   help="outlier cap (> 0; default: 50 voxels)")

    sub.add_parser("train", help="train SurfaceNet (see --help after 'train')", add_help=False)
    sub.add_parser("bench", help="benchmarks (see --help after 'bench')", add_help=False)
    return p


def _clamp_nv(nv: int, n_views: int, pairs: str, quiet: bool) -> int:
    """N_v lowered to the pairs a cube can have: each view is in at most max_pairs_per_view of
    a cube's pairs, among at most max_learned_views views with learned pairs."""
    from .view_selection.geometric import PairRule

    rule = PairRule()
    views = min(n_views, rule.max_learned_views) if pairs == "learned" else n_views
    most = max(1, min(views * (views - 1) // 2, views * rule.max_pairs_per_view // 2))
    if nv > most:
        if not quiet:
            print(f"--nv {nv}: a cube has at most {most} view pairs with {n_views} views "
                  f"({pairs} pairs, each view in at most {rule.max_pairs_per_view}); using --nv {most}", file=sys.stderr)
        return most
    return nv


def _check_reconstruct_outputs(a, cams, out: str, cache: str, report: str) -> dict:
    """The three outputs, refused (output_paths.check_outputs) before any work when one is an
    input of the run, a link, a folder, a device, a file of another kind or not writable."""
    from .io.output_paths import check_outputs

    shipped = os.path.join(os.path.dirname(os.path.abspath(__file__)), "weights")  # weights.py imports torch
    inputs = [a.dataset, a.weights or os.path.join(shipped, "surfacenet.pt"),
              a.view_pair_weights or os.path.join(shipped, "view_pairs.pt")]
    inputs += [c.image_path for c in cams if c.image_path]
    return check_outputs({"ply": out, "cache": cache, "report": report}, inputs,
                         {"ply": "--out", "cache": "--cache", "report": "--report"})


def _check_precision(device: str, precision: str) -> None:
    """fp16 only where it runs: refused on the CPU instead of reported and computed in fp32."""
    if precision != "fp16":
        return
    import torch

    gpu = device.startswith("cuda") and torch.cuda.is_available() or device == "mps" or (
        device == "auto" and (torch.cuda.is_available() or getattr(torch.backends, "mps", None) is not None
                              and torch.backends.mps.is_available()))
    if not gpu:
        raise SurfaceNetError("--precision fp16 runs only on a GPU (CUDA or Apple); on the CPU use fp32, or bf16 "
                              "where the CPU has AMX or AVX-512-BF16 (auto chooses)")


def _print_estimate(job, cams) -> None:
    """The run's size, time bound and memory for this device and precision (run_estimate),
    and the panel's warning when a voxel spans less than a pixel."""
    import numpy as np

    from .geometry.footprint import footprint_note
    from .run_estimate import describe

    device = job.device
    if device == "auto":
        import torch

        device = "cuda" if torch.cuda.is_available() else "cpu"
    pixels = sum(c.width * c.height for c in cams)
    print(describe(job.bbox, job.voxel_size, job.cube_size, job.params.nv, job.config.first_pass_nv,
                   job.visibility_pass, device, job.config.precision, pixels), file=sys.stderr)
    line, warning = footprint_note(cams, (np.asarray(job.bbox[:3]) + job.bbox[3:]) / 2, job.voxel_size)
    if line:
        print(line.lower()[0] + line[1:], file=sys.stderr)
    if warning:
        print(f"warning: {warning}", file=sys.stderr)


def _check_mesh_output(mesh: str, paths: dict) -> str:
    """--mesh's absolute path, refused like the other outputs (and if it is one of them)."""
    from .io.output_paths import check_output

    path = check_output(mesh, "mesh", (), "--mesh")
    if any(os.path.normcase(path) == os.path.normcase(p) for p in paths.values()):
        raise SurfaceNetError(f"--mesh is the same file as another output ({path}): give it its own path")
    return path


def _write_mesh(path: str, cache, params, quiet: bool) -> None:
    """--mesh: the iso-surface mesh of the cache for the points' parameters, as a PLY."""
    from .io.ply import write_mesh_ply
    from .extraction.surface_mesh import surface_mesh

    t0 = time.perf_counter()
    mesh = surface_mesh(cache, params)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    write_mesh_ply(path, mesh.vertices, mesh.faces, mesh.colors)
    if not quiet:
        print(f"mesh: {len(mesh):,} triangles, {len(mesh.vertices):,} vertices in {time.perf_counter() - t0:.1f} s, "
              f"wrote {path}", file=sys.stderr)


def cmd_reconstruct(a) -> int:
    from .io.datasets import guess_format, load_dataset
    from .io.image_intrinsics import fit_intrinsics
    from .job import Job
    from .run_config import ADAPTIVE_BETA, Params, RunConfig

    ds = load_dataset(a.dataset, a.format)
    for w in ds.warnings:
        print(f"warning: {w}", file=sys.stderr)
    cams = ds.cameras
    if (a.format or guess_format(a.dataset)) in ("middlebury", "dtu", "nerf"):  # sizes read from the photos
        cams, notes = fit_intrinsics(cams)
        for n in notes:
            print(f"warning: {n}", file=sys.stderr)
    if a.views:
        want = [v.strip() for v in a.views.split(",") if v.strip()]
        by_name = {c.name: c for c in cams}
        missing = [v for v in want if v not in by_name]
        if missing:
            raise SurfaceNetError(f"views not in the dataset: {', '.join(missing)}")
        cams = [by_name[v] for v in want]
    bbox = a.bbox if a.bbox is not None else ds.bbox
    if bbox is None:
        raise SurfaceNetError("this dataset has no bounding box of its own: give one with --bbox")
    voxel = a.voxel_size if a.voxel_size is not None else ds.voxel_size_hint
    if voxel is None:
        raise SurfaceNetError("give the voxel size with --voxel-size")
    if a.voxel_size is None and not a.quiet:
        print(f"voxel size {voxel:g} (the dataset's suggestion; --voxel-size to choose)", file=sys.stderr)
    lo, hi = bbox[:3], bbox[3:]
    for axis, l, h in zip("xyz", lo, hi):
        if not h > l:
            raise SurfaceNetError(f"--bbox is inverted along {axis} ({l:g} ≥ {h:g}): give X0 Y0 Z0 (min corner) "
                                  "then X1 Y1 Z1 (max corner)")
    beta = a.beta if a.beta is not None else (ADAPTIVE_BETA if a.adaptive else None)
    nv = _clamp_nv(a.nv, len(cams), a.pairs, a.quiet)
    if a.first_pass_nv is not None and a.first_pass_nv > nv:
        raise SurfaceNetError(f"--first-pass-nv must lie in [1, --nv = {nv}], got {a.first_pass_nv}")
    out = os.path.abspath(a.out)
    cache = os.path.abspath(a.cache) if a.cache else os.path.splitext(out)[0] + ".npz"
    report = os.path.abspath(a.report) if a.report else os.path.splitext(out)[0] + ".report.json"
    paths = _check_reconstruct_outputs(a, cams, out, cache, report)
    mesh_path = _check_mesh_output(a.mesh, paths) if a.mesh else None
    _check_precision(a.device, a.precision)
    from .pipeline import reconstruct, write_outputs

    shard = tuple(int(x) for x in a.shard.split("/"))  # checked by _shard
    # The second run needs the whole first pass, so a shard runs one pass unless asked for
    # both (then reconstruct_two_pass says why it cannot).
    visibility_pass = a.visibility_pass if a.visibility_pass is not None else shard[1] == 1
    if a.visibility_pass is None and shard[1] > 1 and not a.quiet:
        print("a shard runs without the visibility pass (it needs the whole first pass); "
              "compare the merged result with a --no-visibility-pass run", file=sys.stderr)
    config = RunConfig(
        params=Params(tau=a.tau, gamma=a.gamma, beta=beta, nv=nv, subvoxel=a.subvoxel, verify_min=a.verify_min,
                      verify_share=a.verify_share),
        cube_size=a.cube_size, device=a.device, precision=a.precision, threads=a.threads, weights=a.weights,
        view_pair_weights=a.view_pair_weights, method=a.method, pairs=a.pairs, fusion=a.fusion,
        rejection=a.rejection, visibility_pass=visibility_pass,
        first_pass_nv=a.first_pass_nv if a.first_pass_nv is not None else RunConfig.first_pass_nv,
        skip_empty=bool(a.skip_empty), backdrop_hull=a.backdrop_hull, up=a.up, match_footprint=a.match_footprint, shard=shard,
        verify=a.verify,
    )
    job = Job(cameras=cams, bbox=bbox, voxel_size=voxel, config=config, outputs=paths)
    if not a.quiet:
        _print_estimate(job, cams)
    rec = reconstruct(
        job,
        progress=None if a.quiet else _progress_bar(),
        log=None if a.quiet else (lambda m: print(m, file=sys.stderr)),
    )
    paths = write_outputs(job, rec)
    if mesh_path:
        _write_mesh(mesh_path, rec.cache, job.params, a.quiet)
    rep = rec.report
    if not a.quiet:
        secs = rep["seconds"]
        print(
            f"{rep['points']:,} points from {rep['cubes_processed']} cubes ({rep['view_pairs']} view pairs, "
            f"{rep['cubes_rejected']} rejected early) "
            f"in {secs['total']:.1f} s on {rep['device']} ({rep['precision']})",
            file=sys.stderr,
        )
        print("time per stage: " + ", ".join(f"{k} {v:.2f}s" for k, v in secs.items() if k != "total"), file=sys.stderr)
        print(f"wrote {paths['ply']}, {paths['cache']}, {paths['report']}", file=sys.stderr)
    return 0


def cmd_merge(a) -> int:
    from .run_config import ADAPTIVE_BETA, Params
    from .io.output_paths import check_outputs, write_set
    from .io.ply import write_ply
    from .io.result_cache import load_cache, save_cache
    from .shards import merge_caches
    from .extraction.surface_extraction import extract_surface

    out = os.path.abspath(a.out)
    paths = check_outputs({"ply": out, "cache": a.cache or os.path.splitext(out)[0] + ".npz"}, a.parts,
                          {"ply": "--out", "cache": "--cache"})
    cache = merge_caches([load_cache(p) for p in a.parts])
    beta = a.beta if a.beta is not None else (ADAPTIVE_BETA if a.adaptive else None)
    params = Params(tau=a.tau, gamma=a.gamma, beta=beta, nv=a.nv or cache.n_pairs, subvoxel=a.subvoxel,
                    verify_min=a.verify_min, verify_share=a.verify_share)
    params.validate()
    surface = extract_surface(cache, params)
    mesh_path = _check_mesh_output(a.mesh, paths) if a.mesh else None
    write_set(paths, {"ply": lambda p: write_ply(p, surface.points, surface.colors),
                      "cache": lambda p: save_cache(cache, p)})
    if mesh_path:
        _write_mesh(mesh_path, cache, params, False)
    print(f"merged {len(a.parts)} shards: {len(surface.points):,} points, wrote {paths['ply']} and {paths['cache']}",
          file=sys.stderr)
    return 0


def cmd_evaluate(a) -> int:
    from .evaluation import evaluate_points, load_reference
    from .io.ply import read_ply

    pts = read_ply(a.points)[0]
    ref = load_reference(a.reference)
    res = evaluate_points(pts, ref, a.voxel_size, spacing=a.spacing, cap=a.cap)
    print(json.dumps(res, indent=1))
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "train":
        from .training.train import main as train_main

        return train_main(argv[1:])
    if argv and argv[0] == "bench":
        from .bench import main as bench_main

        return bench_main(argv[1:])
    args = build_parser().parse_args(argv)
    from .io.output_paths import describe_written

    def on_term(signum, frame):  # kill, timeout and schedulers send SIGTERM: stop as on Ctrl-C
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a second SIGTERM ends it at once
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, on_term)
    try:
        if args.command == "reconstruct":
            return cmd_reconstruct(args)
        if args.command == "evaluate":
            return cmd_evaluate(args)
        if args.command == "merge":
            return cmd_merge(args)
    except Cancelled:
        print("cancelled", file=sys.stderr)
        return 3
    except SurfaceNetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        print(f"interrupted: {describe_written(e)}", file=sys.stderr)
        return 3
    return 1
