"""The learned view selection with every usable view of a cube embedded against at most
`max_learned_views` views spread over its directions (view_pairs.spread_views), on the
Cycles validation scenes (benchmarks/cycles_scenes.py), trained weights, defaults
(τ 0.7, γ 0.8, N_v 5). Prints F@1 voxel, accuracy and completeness (voxels) and the select
stage's seconds per scene and setting.

    OMP_WAIT_POLICY=PASSIVE PYTHONPATH=. .venv-backend/bin/python benchmarks/spread_views_compare.py \
        [--scenes runs/cycles_val] [--views 1000 16] [--threads 1]
"""
from __future__ import annotations

import argparse
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

from validate import Reference, find_scenes, measure  # noqa: E402

from surfacenet_addon.evaluation import load_reference  # noqa: E402
from surfacenet_addon.job import load_job  # noqa: E402
from surfacenet_addon.pipeline import RunOptions, reconstruct  # noqa: E402
from surfacenet_addon.view_pairs import PairRule  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default=os.path.join(ROOT, "runs", "cycles_val"))
    ap.add_argument("--views", type=int, nargs="+", default=[1000, 16], help="max_learned_views settings")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    print(f"{'scene':10} {'views':>5} {'F@1vox':>7} {'acc mean':>8} {'acc med':>7} {'compl mean':>10} {'compl med':>9} {'select s':>8} {'total s':>7}")
    for scene in find_scenes(a.scenes):
        job = load_job(os.path.join(scene, "job.json"))
        ref = Reference(load_reference(os.path.join(scene, "reference.npy")), job.voxel_size)
        for m in a.views:
            t0 = time.perf_counter()
            rec = reconstruct(job, RunOptions(threads=a.threads, pair_rule=PairRule(max_learned_views=m)))
            r = measure(rec.surface.points, ref)
            print(f"{os.path.basename(scene):10} {m:5d} {r['fscore_1vox']:7.3f} {r['accuracy_mean_vox']:8.3f} "
                  f"{r['accuracy_median_vox']:7.3f} {r['completeness_mean_vox']:10.3f} {r['completeness_median_vox']:9.3f} "
                  f"{rec.report['seconds']['select']:8.2f} {time.perf_counter() - t0:7.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
