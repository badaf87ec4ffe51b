"""Does a third run help? Each Cycles validation scene: the default (two runs), then a third
run whose pairs come from the second run's points (the same machinery as the second). Prints
the figures after the first, second and third run. Study script (session 7; docs/MODEL_CARD.md).

    PYTHONPATH=. .venv-backend/bin/python benchmarks/third_pass.py [scene_00 scene_01 scene_02]
"""
import os, sys, time
import numpy as np
sys.path.insert(0, "."); sys.path.insert(0, "benchmarks")
from validate import Reference, measure
from surfacenet_addon.job import load_job
from surfacenet_addon.pipeline import FirstPass, PassInputs, run_once

KEYS = ("accuracy_mean_vox", "accuracy_median_vox", "completeness_mean_vox", "completeness_median_vox", "fscore_1vox")
rows = {1: [], 2: [], 3: []}
for name in sys.argv[1:] or ["scene_00", "scene_01", "scene_02"]:
    d = os.path.join("runs/cycles_val", name)
    job = load_job(d)
    ref = Reference(np.load(os.path.join(d, "reference.npy")), job.voxel_size)
    job = job.with_config(threads=2)
    prev, t = None, time.perf_counter()
    for k in (1, 2, 3):
        if prev is None:
            prev = run_once(job)
        else:
            prev = run_once(job.with_config(fusion="mean"), PassInputs(visible_points=prev.surface.points,
                                                                       first_pass=FirstPass(cache=prev.cache, plan=prev.plan)))
        m = measure(prev.surface.points, ref)
        rows[k].append(m)
        print(name, k, " ".join(f"{m[x]:.3f}" for x in KEYS), len(prev.surface.points),
              prev.report.get("visibility_pass", {}), f"{time.perf_counter() - t:.1f}s", flush=True)
for k in rows:
    print("mean run", k, " ".join(f"{np.mean([r[x] for r in rows[k]]):.3f}" for x in KEYS))
