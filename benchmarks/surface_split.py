"""Ground against objects: the validation figures split by which surface they are about.

    PYTHONPATH=. .venv-backend/bin/python benchmarks/surface_split.py runs/final5/validate \
        [--scenes runs/cycles_val] [--method trained]

The Cycles validation scenes (benchmarks/cycles_scenes.py) stand their objects on a ground
plane at z = 0, so a reference point within half a voxel of z = 0 is "ground" and every other
one "objects". Per scene and class: the share of the reference, completeness (mean, median,
share within one voxel) of that part of the reference against all the points, and the
accuracy of the points whose nearest reference point is of that class. Each is given as the
run left it (its τ, γ) and, re-extracted from the run's result cache, without ray pooling
(γ = 0): the difference is what thinning costs each class.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

from validate import Reference, find_scenes, measure  # noqa: E402

from surfacenet_addon.evaluation import load_reference  # noqa: E402
from surfacenet_addon.job import Params, load_job  # noqa: E402
from surfacenet_addon.io.ply import read_ply  # noqa: E402
from surfacenet_addon.io.result_cache import load_cache  # noqa: E402
from surfacenet_addon.extraction.surface_extraction import extract_surface  # noqa: E402

CLASSES = ("ground", "objects")


def ground_mask(ref: np.ndarray, voxel_size: float) -> np.ndarray:
    """(R,) bool: reference points on the ground plane z = 0 (within half a voxel)."""
    return np.abs(ref[:, 2]) < 0.5 * voxel_size


def split_metrics(points: np.ndarray, ref: np.ndarray, voxel_size: float) -> dict:
    """{class: {share, completeness_mean/median, within_1vox, accuracy_median}} for points
    against the reference ref split by ground_mask."""
    from scipy.spatial import cKDTree

    ground = ground_mask(ref, voxel_size)
    whole = Reference(ref, voxel_size)
    nearest_ground = ground[cKDTree(ref).query(points)[1]] if len(points) else np.zeros(0, bool)
    out = {}
    for name, in_class, pts_class in (("ground", ground, nearest_ground), ("objects", ~ground, ~nearest_ground)):
        part = Reference(ref[in_class], voxel_size)
        m = measure(points, part)
        acc = measure(points[pts_class], whole) if pts_class.any() else {"accuracy_median_vox": float("nan")}
        out[name] = {"share": float(in_class.mean()), "completeness_mean_vox": m["completeness_mean_vox"],
                     "completeness_median_vox": m["completeness_median_vox"], "within_1vox": m["recall_1vox"],
                     "accuracy_median_vox": acc["accuracy_median_vox"], "points": int(pts_class.sum())}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", help="a benchmarks/validate.py output folder (SCENE/METHOD.ply and .npz)")
    ap.add_argument("--scenes", default=os.path.join(ROOT, "runs", "cycles_val"))
    ap.add_argument("--method", default="trained")
    ap.add_argument("--json", action="store_true", help="also print the figures as one JSON line")
    args = ap.parse_args(argv)
    rows, result = [], {}
    for scene_dir in find_scenes(args.scenes):
        name = os.path.basename(scene_dir)
        ply = os.path.join(args.run_dir, name, args.method + ".ply")
        if not os.path.exists(ply):
            continue
        job = load_job(os.path.join(scene_dir, "job.json"))
        ref = load_reference(os.path.join(scene_dir, "reference.npy"))
        cache = load_cache(os.path.join(args.run_dir, name, args.method + ".npz"))
        with open(os.path.join(args.run_dir, name, args.method + ".report.json")) as f:
            p = json.load(f)["params"]  # the τ, β, N_v the run used
        as_run = read_ply(ply)[0]
        unthinned = extract_surface(cache, Params(tau=p["tau"], gamma=0.0, beta=p["beta"], nv=p["nv"])).points
        result[name] = {"as_run": split_metrics(as_run, ref, job.voxel_size),
                        "gamma_0": split_metrics(unthinned, ref, job.voxel_size)}
        for label, key in (("as run", "as_run"), ("γ = 0", "gamma_0")):
            for c in CLASSES:
                m = result[name][key][c]
                rows.append(f"{name:9s} {label:7s} {c:8s} {m['share']:6.2f} {m['completeness_mean_vox']:10.2f} "
                            f"{m['completeness_median_vox']:10.2f} {m['within_1vox']:8.2f} {m['accuracy_median_vox']:8.2f} "
                            f"{m['points']:8d}")
    if not rows:
        print(f"no {args.method}.ply under {args.run_dir} for the scenes in {args.scenes}", file=sys.stderr)
        return 1
    print(f"Ground (|z| < ½ voxel) against objects, {args.method} ({args.run_dir})")
    print("scene     run     class     share  compl mean  compl med  ≤1 vox  acc med   points")
    print("\n".join(rows))
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
