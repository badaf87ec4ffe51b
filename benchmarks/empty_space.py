"""The coarse pass (skip empty space) against the full run on one dataset: cubes, seconds,
and the full run's surface points it loses.

    .venv-backend/bin/python benchmarks/empty_space.py DATASET [--format F] [--voxel-size V]
        [--thresholds 0.5,0.7] [--pads 5] [--factor 2] [--threads 2] [--out runs/empty_space/NAME]

DATASET is anything `reconstruct` reads (a job.json of benchmarks/cycles_scenes.py, a DTU
folder, ...). Each setting runs the default reconstruction (visibility pass, sub-voxel
points) with skip_empty on; the full run is the same without it. A full-run point counts as
lost when no point of the faster run lies within one voxel of it. With the scene's
reference.npy beside a job.json, F@1 voxel of both runs is printed too (benchmarks/validate.py).
The last line is one JSON object of all figures.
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
from surfacenet_addon.run_config import RunConfig  # noqa: E402
from surfacenet_addon.job import Job, Params, load_job  # noqa: E402
from surfacenet_addon.pipeline import reconstruct  # noqa: E402


def lost_fraction(full: np.ndarray, fast: np.ndarray, voxel: float) -> float:
    """Share of full's points (N, 3) with no point of fast within one voxel."""
    if len(full) == 0:
        return 0.0
    if len(fast) == 0:
        return 1.0
    d, _ = cKDTree(fast).query(full, k=1, distance_upper_bound=voxel)
    return float(np.mean(~np.isfinite(d)))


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
    ap.add_argument("--out", default=None, help="folder for the JSON summary")
    a = ap.parse_args(argv)
    job = job_of(a.dataset, a.format, a.voxel_size)
    job.visibility_pass = not a.no_visibility_pass
    ref = os.path.join(os.path.dirname(os.path.abspath(a.dataset)), "reference.npy")
    voxel = job.voxel_size
    job.skip_empty = False
    full = run(job.with_config(threads=a.threads))
    frep = full["rec"].report
    fpts = full["rec"].surface.points
    summary = {"dataset": a.dataset, "voxel_size": voxel, "visibility_pass": job.visibility_pass, "full": {
        "seconds": round(full["seconds"], 1), "cubes": frep["cubes_processed"], "points": int(len(fpts)),
        "f": f_score(fpts, ref, voxel)}, "runs": []}
    print(f"full: {summary['full']}", flush=True)
    for th, pad in ((float(t), float(p)) for t in a.thresholds.split(",") for p in a.pads.split(",")):
        job.skip_empty = True
        cp = CoarsePass(factor=a.factor, threshold=th, pad=pad, nv=a.coarse_nv)
        fast = run(job.with_config(threads=a.threads, coarse=cp))
        rep, pts = fast["rec"].report, fast["rec"].surface.points
        row = {"threshold": th, "pad": pad, "factor": a.factor, "coarse_nv": a.coarse_nv,
               "seconds": round(fast["seconds"], 1), "coarse_seconds": rep["coarse_pass"]["seconds"],
               "cubes": rep["cubes_processed"], "cubes_skipped": rep.get("cubes_empty_coarse", 0),
               "points": int(len(pts)), "lost": round(lost_fraction(fpts, pts, voxel), 5),
               "speedup": round(full["seconds"] / fast["seconds"], 2), "f": f_score(pts, ref, voxel)}
        summary["runs"].append(row)
        print(row, flush=True)
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        with open(os.path.join(a.out, "summary.json"), "w") as f:
            json.dump(summary, f, indent=1)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
