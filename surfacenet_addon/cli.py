"""Command line: `python -m surfacenet_addon {reconstruct,evaluate,train,bench}`."""
from __future__ import annotations

import argparse
import json
import os
import sys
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


def build_parser() -> argparse.ArgumentParser:
    from .job import UP_CHOICES

    p = argparse.ArgumentParser(prog="python -m surfacenet_addon", description="SurfaceNet multi-view stereo")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("reconstruct", help="reconstruct points from calibrated views")
    r.add_argument("dataset", help="par / transforms / job file, or a DTU or Strecha folder")
    r.add_argument("--format", choices=["middlebury", "dtu", "nerf", "strecha", "colmap", "json"], default=None,
                   help="dataset format (guessed when left out)")
    r.add_argument("--bbox", nargs=6, type=float, metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
                   help="volume (default: the dataset's own box, if it has one)")
    r.add_argument("--voxel-size", type=float, help="voxel edge in scene units")
    r.add_argument("--out", default="points.ply", help="output PLY")
    r.add_argument("--cache", help="result cache (default: next to --out, .npz)")
    r.add_argument("--mesh", help="also write a triangle mesh of the surface here (PLY; surface_mesh.py)")
    r.add_argument("--report", help="write the run's summary as JSON here")
    r.add_argument("--cube-size", type=int, default=32)
    r.add_argument("--tau", type=float, default=0.7)
    r.add_argument("--gamma", type=float, default=0.8)
    r.add_argument("--beta", type=float, default=None, help="adaptive threshold trade-off (enables it)")
    r.add_argument("--adaptive", action="store_true", help="adaptive threshold with beta = 6")
    r.add_argument("--nv", type=int, default=5, help="view pairs per cube")
    r.add_argument("--subvoxel", action=argparse.BooleanOptionalAction, default=True,
                   help="points at sub-voxel positions (the probability-weighted centre of each point's 3×3×3 "
                        "neighbourhood); --no-subvoxel gives voxel centres")
    r.add_argument("--device", default="auto")
    r.add_argument("--precision", default="auto", choices=["auto", "fp32", "bf16", "fp16"])
    r.add_argument("--weights", default=None, help="weights file (default: the shipped weights)")
    r.add_argument("--views", default=None, help="comma-separated view names to use")
    r.add_argument("--threads", type=int, default=None)
    r.add_argument("--method", default="surfacenet", choices=["surfacenet", "photo-consistency"],
                   help="photo-consistency: the classical baseline, for comparisons")
    r.add_argument("--pairs", default="learned", choices=["learned", "geometric"],
                   help="view pairs per cube: learned r(θ, d, e_i, e_j) or the geometric rule")
    r.add_argument("--fusion", default="learned", choices=["learned", "mean"],
                   help="fuse the pairs with the learned weights or the plain mean")
    r.add_argument("--no-rejection", action="store_true", help="run the network on every cube (no early rejection)")
    r.add_argument("--visibility-pass", action=argparse.BooleanOptionalAction, default=None,
                   help="run twice: the second pass takes each cube's pairs from the views that see the first pass's "
                        "points (more complete, 1.4–1.7× the time). On by default, off on a shard")
    r.add_argument("--first-pass-nv", type=int, default=None, metavar="N",
                   help="view pairs per cube in the visibility pass's first run (default: --nv); fewer is faster "
                        "(2: about 25 %% less time) but leaves more stray points in a loose box")
    r.add_argument("--up", default="auto", choices=["auto", *UP_CHOICES],
                   help="the scene's up, the axis the network takes as its z (auto: from the cameras' up vectors)")
    r.add_argument("--view-pair-weights", default=None, help="e, r and rejection weights (default: the shipped ones)")
    r.add_argument("--full-resolution", action="store_true",
                   help="keep every photo at full size, even where a voxel spans more pixels than the network was trained on")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--shard", default="0/1", metavar="I/N",
                   help="compute only shard I of N (0-based); join the parts with 'merge'")

    m = sub.add_parser("merge", help="join the caches of a sharded run and extract the points")
    m.add_argument("parts", nargs="+", help="the N shard caches (.npz)")
    m.add_argument("--out", default="points.ply")
    m.add_argument("--cache", help="merged cache (default: next to --out, .npz)")
    m.add_argument("--mesh", help="also write a triangle mesh of the surface here (PLY; surface_mesh.py)")
    m.add_argument("--tau", type=float, default=0.7)
    m.add_argument("--gamma", type=float, default=0.8)
    m.add_argument("--beta", type=float, default=None)
    m.add_argument("--adaptive", action="store_true")
    m.add_argument("--nv", type=int, default=None, help="view pairs to fuse (default: all the cache has)")
    m.add_argument("--subvoxel", action=argparse.BooleanOptionalAction, default=True,
                   help="points at sub-voxel positions (default) or voxel centres")

    e = sub.add_parser("evaluate", help="DTU-style accuracy and completeness against reference points")
    e.add_argument("points", help="reconstructed PLY")
    e.add_argument("--reference", required=True, help="reference PLY or .npy of points")
    e.add_argument("--voxel-size", type=float, required=True)
    e.add_argument("--spacing", type=float, default=None, help="thinning spacing (default: half a voxel)")
    e.add_argument("--cap", type=float, default=None, help="outlier cap (default: 50 voxels)")

    sub.add_parser("train", help="train SurfaceNet (see --help after 'train')", add_help=False)
    sub.add_parser("bench", help="benchmarks (see --help after 'bench')", add_help=False)
    return p


def _check_mesh_output(mesh: str, others: list) -> str:
    """--mesh's absolute path; refused when it is another output's."""
    path = os.path.abspath(mesh)
    if any(os.path.normcase(path) == os.path.normcase(p) for p in others):
        raise SurfaceNetError(f"--mesh is the same file as another output ({path}): give it its own path")
    return path


def _write_mesh(path: str, cache, params, quiet: bool) -> None:
    """--mesh: the iso-surface mesh of the cache for the points' parameters, as a PLY."""
    from .ply import write_mesh_ply
    from .surface_mesh import surface_mesh

    t0 = time.perf_counter()
    mesh = surface_mesh(cache, params)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    write_mesh_ply(path, mesh.vertices, mesh.faces, mesh.colors)
    if not quiet:
        print(f"mesh: {len(mesh):,} triangles, {len(mesh.vertices):,} vertices in {time.perf_counter() - t0:.1f} s, "
              f"wrote {path}", file=sys.stderr)


def cmd_reconstruct(a) -> int:
    from .datasets import load_dataset
    from .job import Job, Params
    from .pipeline import RunOptions, reconstruct, write_outputs

    ds = load_dataset(a.dataset, a.format)
    for w in ds.warnings:
        print(f"warning: {w}", file=sys.stderr)
    cams = ds.cameras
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
    voxel = a.voxel_size or ds.voxel_size_hint
    if voxel is None:
        raise SurfaceNetError("give the voxel size with --voxel-size")
    beta = a.beta if a.beta is not None else (6.0 if a.adaptive else None)
    out = os.path.abspath(a.out)
    cache = os.path.abspath(a.cache) if a.cache else os.path.splitext(out)[0] + ".npz"
    report = os.path.abspath(a.report) if a.report else os.path.splitext(out)[0] + ".report.json"
    mesh_path = _check_mesh_output(a.mesh, [out, cache, report]) if a.mesh else None
    job = Job(
        cameras=cams, bbox=bbox, voxel_size=voxel, cube_size=a.cube_size,
        params=Params(tau=a.tau, gamma=a.gamma, beta=beta, nv=a.nv, subvoxel=a.subvoxel),
        device=a.device, weights=a.weights,
        outputs={"ply": out, "cache": cache, "report": report},
    )
    try:
        shard = tuple(int(x) for x in a.shard.split("/"))
        assert len(shard) == 2
    except (ValueError, AssertionError):
        raise SurfaceNetError(f"--shard must look like I/N (e.g. 0/4), got {a.shard!r}") from None
    # The second run needs the whole first pass, so a shard runs one pass unless asked for
    # both (then reconstruct_two_pass says why it cannot).
    job.visibility_pass = a.visibility_pass if a.visibility_pass is not None else shard[1] == 1
    if a.visibility_pass is None and shard[1] > 1 and not a.quiet:
        print("a shard runs without the visibility pass (it needs the whole first pass); "
              "compare the merged result with a --no-visibility-pass run", file=sys.stderr)
    job.up = a.up
    rec = reconstruct(
        job,
        RunOptions(precision=a.precision, threads=a.threads, method=a.method, shard=shard, pairs=a.pairs,
                   fusion=a.fusion, rejection=not a.no_rejection, view_pair_weights=a.view_pair_weights,
                   match_footprint=not a.full_resolution, first_pass_nv=a.first_pass_nv),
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
        print(f"wrote {paths['ply']}", file=sys.stderr)
    return 0


def cmd_merge(a) -> int:
    from .job import Params
    from .ply import write_ply
    from .result_cache import load_cache, save_cache
    from .shards import merge_caches
    from .surface_extraction import extract_surface

    cache = merge_caches([load_cache(p) for p in a.parts])
    beta = a.beta if a.beta is not None else (6.0 if a.adaptive else None)
    params = Params(tau=a.tau, gamma=a.gamma, beta=beta, nv=a.nv or cache.n_pairs, subvoxel=a.subvoxel)
    params.validate()
    surface = extract_surface(cache, params)
    out = os.path.abspath(a.out)
    cache_path = os.path.abspath(a.cache) if a.cache else os.path.splitext(out)[0] + ".npz"
    mesh_path = _check_mesh_output(a.mesh, [out, cache_path]) if a.mesh else None
    save_cache(cache, cache_path)
    write_ply(out, surface.points, surface.colors)
    if mesh_path:
        _write_mesh(mesh_path, cache, params, False)
    print(f"merged {len(a.parts)} shards: {len(surface.points):,} points, wrote {out}", file=sys.stderr)
    return 0


def cmd_evaluate(a) -> int:
    from .evaluation import evaluate_points, load_reference
    from .ply import read_ply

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
    except KeyboardInterrupt:
        print("interrupted: nothing was written", file=sys.stderr)
        return 3
    return 1
