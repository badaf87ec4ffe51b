"""The visibility pass with a cheaper first run: reconstruct_two_pass with RunConfig.first_pass_nv = K
on the Cycles validation scenes over two tilings (tilings.shifted_job), or (MODE x3) on their x3
boxes against the visible ground truth of benchmarks/rejection_study. Study script (session 7).

    PYTHONPATH=. .venv-backend/bin/python benchmarks/first_pass_nv.py K [tilings|x3]
"""
import copy, os, sys, time
import numpy as np
sys.path.insert(0, "."); sys.path.insert(0, "benchmarks")
from validate import Reference, measure
from tilings import shifted_job, inside
from surfacenet_addon.job import load_job
from surfacenet_addon.pipeline import reconstruct_two_pass
from surfacenet_addon.geometry.volume import scaled_box
KEYS = ("accuracy_mean_vox", "accuracy_median_vox", "completeness_mean_vox", "completeness_median_vox", "fscore_1vox")
K = int(sys.argv[1]); mode = sys.argv[2] if len(sys.argv) > 2 else "tilings"
rows, secs, net = [], [], []
for name in ["scene_00", "scene_01", "scene_02"]:
    d = os.path.join("runs/cycles_val", name)
    job0 = load_job(d)
    if mode == "tilings":
        ref = Reference(np.load(os.path.join(d, "reference.npy")), job0.voxel_size)
        jobs = [shifted_job(job0, sh) for sh in (0, 13)]
    else:
        ref = Reference(np.load(f"runs/rejection_study/{name}_visible_x3.npy"), job0.voxel_size)
        j = copy.deepcopy(job0); j.bbox = scaled_box(j.bbox, 3); jobs = [j]
    for job in jobs:
        t = time.perf_counter()
        rec = reconstruct_two_pass(job.with_config(threads=2, first_pass_nv=K))
        secs.append(time.perf_counter() - t); net.append(rec.report["seconds"]["network"])
        pts = inside(rec.surface.points, job0.bbox) if mode == "tilings" else rec.surface.points
        m = measure(pts, ref); rows.append(m)
        vp = rec.report["visibility_pass"]
        print(name, K, " ".join(f"{m[x]:.3f}" for x in KEYS), len(pts), vp["cubes_repaired"], vp["cubes_reused"],
              f"{secs[-1]:.1f}s net {net[-1]:.1f}s", flush=True)
print(f"mean {mode} first N_v {K}", " ".join(f"{np.mean([r[x] for r in rows]):.3f}" for x in KEYS),
      f"seconds {np.sum(secs):.1f} network {np.sum(net):.1f}")
