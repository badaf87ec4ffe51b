"""Sub-voxel points away from Blender: held-out scenes of the training renderer, each
reconstructed once with the defaults (two runs), its cache extracted with voxel-centre and
with sub-voxel points (τ = 0.7, γ = 0.8, N_v = 5) and scored against the scene's reference.

    PYTHONPATH=. .venv-backend/bin/python benchmarks/subvoxel_generated.py [--seeds 900123,900124,900125] [--out runs/subvoxel_generated]

Prints accuracy mean / median, completeness mean / median (voxels) and F@1 voxel per scene
and their means.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

from validate import Reference, measure  # noqa: E402

from surfacenet_addon.job import Params, load_job  # noqa: E402
from surfacenet_addon.pipeline import reconstruct_two_pass  # noqa: E402
from surfacenet_addon.extraction.surface_extraction import Extractor  # noqa: E402
from surfacenet_addon.training.synthetic_scene import write_scene  # noqa: E402

KEYS = ("accuracy_mean_vox", "accuracy_median_vox", "completeness_mean_vox", "completeness_median_vox", "fscore_1vox")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="900123,900124,900125")
    ap.add_argument("--out", default=os.path.join(ROOT, "runs", "subvoxel_generated"))
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    rows: dict[bool, list] = {False: [], True: []}
    print("scene   points     acc mean   acc med  compl mean  compl med    F@1vox")
    for seed in (int(x) for x in a.seeds.split(",")):
        d = os.path.join(a.out, str(seed))
        write_scene(d, seed=seed, n_views=40, size=(320, 240), voxel_size=0.02)
        job = load_job(d)
        job.params = Params()
        job.outputs = {k: os.path.join(d, f"out.{k}") for k in ("ply", "cache", "report")}
        rec = reconstruct_two_pass(job.with_config(threads=a.threads))
        ref = Reference(np.load(os.path.join(d, "reference.npy")), job.voxel_size)
        ex = Extractor(rec.cache)
        for sub in (False, True):
            m = measure(ex.extract(Params(subvoxel=sub)).points, ref)
            rows[sub].append([m[k] for k in KEYS])
            print(f"{seed}  {'sub-voxel' if sub else 'centres  '}  " + "  ".join(f"{x:8.3f}" for x in rows[sub][-1]), flush=True)
    for sub, r in rows.items():
        print(f"mean    {'sub-voxel' if sub else 'centres  '}  " + "  ".join(f"{x:8.3f}" for x in np.mean(r, 0)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
