"""No work on empty space against the full run on one dataset: cubes, seconds, and the full
run's surface points that are lost. The full run has neither the backdrop test
(backdrop_hull.py) nor the coarse pass (empty_space.py); then the defaults (the backdrop
test alone), then the coarse pass on top of them for each threshold and pad.

    .venv-backend/bin/python benchmarks/empty_space.py DATASET [--format F] [--voxel-size V]
        [--thresholds 0.5,0.7] [--pads 5] [--factor 2] [--no-coarse] [--object-threshold 40]
        [--box-scale 2] [--threads 2] [--out runs/empty_space/NAME]

DATASET is anything `reconstruct` reads (a job.json of the validation suite, a Middlebury
par file, a DTU folder, ...). Every run is the default reconstruction (visibility pass,
sub-voxel points) but for what it compares. A full-run point counts as lost when no point
of the faster run lies within one voxel of it. --object-threshold T (an object on a dark
backdrop): the lost points are also split by whether they lie on the object, inside every
view's silhouette (pixels brighter than T, benchmarks.evaluation.suite_scoring), within a
voxel's footprint. With the scene's reference.npy beside a job.json, F@1 voxel of each run is
printed too (benchmarks/validate.py). --box-scale K grows the box K times about its centre,
as a user's loose box around the object. The last line is one JSON object of all figures.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
from scipy.spatial import cKDTree

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from surfacenet_addon.io.datasets import load_dataset  # noqa: E402
from surfacenet_addon.empty_space import CoarsePass  # noqa: E402
from surfacenet_addon.geometry.volume import scaled_box  # noqa: E402
from surfacenet_addon.run_config import RunConfig  # noqa: E402
from surfacenet_addon.job import Job, Params, load_job  # noqa: E402
from surfacenet_addon.pipeline import reconstruct  # noqa: E402
from surfacenet_addon.io.ply import write_ply  # noqa: E402


def lost_points(full: np.ndarray, fast: np.ndarray, voxel: float) -> np.ndarray:
    """The points of full (N, 3) with no point of fast within one voxel."""
    if len(fast) == 0:
        return full
    d, _ = cKDTree(fast).query(full, k=1, distance_upper_bound=voxel)
    return full[~np.isfinite(d)]


def object_masks(cameras, threshold: int) -> list[np.ndarray]:
    """Each view's dark-backdrop silhouette (pixels brighter than threshold,
    benchmarks.evaluation.suite_scoring), decoded once for every share a run asks."""
    from benchmarks.evaluation.suite_scoring import dark_backdrop_masks
    from surfacenet_addon.io.images import load_image

    return dark_backdrop_masks([load_image(c.image_path) for c in cameras], threshold)


def on_object_share(points: np.ndarray, cameras, masks, voxel: float) -> float | None:
    """Share of points inside every view's silhouette (object_masks), grown by half a voxel's
    diagonal in pixels (the validation's "on the object")."""
    from benchmarks.evaluation.validation import silhouette_fraction

    if len(points) == 0:
        return None
    depth = [float(np.median((points @ c.R.T + c.t)[:, 2])) for c in cameras]
    dil = [max(1, int(np.ceil(0.5 * np.sqrt(3) * c.K[0, 0] * voxel / max(1e-6, z)))) for c, z in zip(cameras, depth)]
    return round(silhouette_fraction(points, cameras, masks, dil)["inside_all"], 4)


def f_score(points: np.ndarray, ref_path: str, voxel: float) -> float | None:
    if not os.path.exists(ref_path):
        return None
    from benchmarks.evaluation.validation import Reference, measure

    return round(measure(points, Reference(np.load(ref_path), voxel))["fscore_1vox"], 4)


def job_of(path: str, fmt: str | None, voxel_size: float | None) -> Job:
    """A job.json as it is, or another format's cameras and box at voxel_size (default: the
    dataset's suggested voxel)."""
    if path.endswith(".json") and fmt in (None, "json"):
        job = load_job(path)
        if voxel_size:
            job.voxel_size = voxel_size
        return job
    ds = load_dataset(path, fmt)
    return Job(cameras=ds.cameras, bbox=ds.bbox, voxel_size=voxel_size or ds.voxel_size_hint, config=RunConfig())


def run(job) -> dict:
    t = time.perf_counter()
    rec = reconstruct(job)
    return {"rec": rec, "seconds": time.perf_counter() - t}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--format", default=None)
    ap.add_argument("--voxel-size", type=float, default=None)
    ap.add_argument("--thresholds", default="0.5", help="coarse thresholds to try, comma-separated")
    ap.add_argument("--pads", default="5", help="pads (fine voxels) to try, comma-separated")
    ap.add_argument("--factor", type=int, default=2)
    ap.add_argument("--coarse-nv", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--no-visibility-pass", action="store_true", help="one run instead of the default two (quicker)")
    ap.add_argument("--no-coarse", action="store_true", help="the backdrop test only, no coarse-pass rows")
    ap.add_argument("--object-threshold", type=int, default=None,
                    help="an object on a dark backdrop: split the lost points by whether they are on it")
    ap.add_argument("--box-scale", type=float, default=1.0,
                    help="grow the dataset's box about its centre by this factor per axis (a user's loose box)")
    ap.add_argument("--out", default=None, help="folder for the JSON summary and each run's points (full.ply, RUN_k.ply)")
    a = ap.parse_args(argv)
    job = job_of(a.dataset, a.format, a.voxel_size)
    if a.box_scale != 1.0:
        job.bbox = scaled_box(job.bbox, a.box_scale)
    job.visibility_pass = not a.no_visibility_pass
    ref = os.path.join(os.path.dirname(os.path.abspath(a.dataset)), "reference.npy")
    voxel = job.voxel_size
    job.skip_empty = False
    full = run(job.with_config(threads=a.threads, backdrop_hull=False))
    frep = full["rec"].report
    fpts = full["rec"].surface.points
    summary = {"dataset": a.dataset, "voxel_size": voxel, "box_scale": a.box_scale, "visibility_pass": job.visibility_pass, "full": {
        "seconds": round(full["seconds"], 1), "cubes": frep["cubes_processed"], "points": int(len(fpts)),
        "f": f_score(fpts, ref, voxel)}, "runs": []}
    masks = object_masks(job.cameras, a.object_threshold) if a.object_threshold is not None else None
    if masks is not None:
        summary["full"]["on_object"] = on_object_share(fpts, job.cameras, masks, voxel)
    print(f"full: {summary['full']}", flush=True)
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        write_ply(os.path.join(a.out, "full.ply"), fpts, full["rec"].surface.colors)
    settings = [("backdrop", None)]
    if not a.no_coarse:
        settings += [("backdrop+coarse", CoarsePass(factor=a.factor, threshold=float(t), pad=float(p), nv=a.coarse_nv))
                     for t in a.thresholds.split(",") for p in a.pads.split(",")]
    for name, cp in settings:
        job.skip_empty = cp is not None
        fast = run(job.with_config(threads=a.threads, backdrop_hull=True, coarse=cp))
        rep, pts = fast["rec"].report, fast["rec"].surface.points
        lost = lost_points(fpts, pts, voxel)
        row = {"run": name, "seconds": round(fast["seconds"], 1), "cubes": rep["cubes_processed"],
               "cubes_outside_hull": rep.get("cubes_outside_hull", 0), "backdrop_views": rep.get("backdrop_views", 0),
               "points": int(len(pts)), "lost": round(len(lost) / max(1, len(fpts)), 5),
               "speedup": round(full["seconds"] / fast["seconds"], 2), "f": f_score(pts, ref, voxel)}
        if cp is not None:
            row.update({"threshold": cp.threshold, "pad": cp.pad, "factor": cp.factor, "coarse_nv": cp.nv,
                        "coarse_seconds": rep["coarse_pass"]["seconds"], "cubes_skipped": rep.get("cubes_empty_coarse", 0)})
        if masks is not None:
            share = on_object_share(lost, job.cameras, masks, voxel)
            row["lost_on_object"] = None if share is None else round(share * len(lost) / max(1, len(fpts)), 5)
            row["on_object"] = on_object_share(pts, job.cameras, masks, voxel)
        summary["runs"].append(row)
        print(row, flush=True)
        if a.out:
            write_ply(os.path.join(a.out, f"{name.replace('+', '_')}_{len(summary['runs'])}.ply"), pts, fast["rec"].surface.colors)
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        with open(os.path.join(a.out, "summary.json"), "w") as f:
            json.dump(summary, f, indent=1)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
