"""The ceiling of the shipped rejection rule on the Cycles ×3 boxes, whatever its calibration.

The rule keeps a cube when some candidate pair with contrast in both patches has d < d_max,
i.e. when the cube's smallest such d is below d_max. This records that smallest d per cube
(restricted to pairs of at least 0 / 15 / 25 degrees) through the pipeline's own planning,
and reports the d_max that an oracle would pick on these very scenes for 100 / 99.5 / 99 %
of the surface voxels in kept cubes, with the share of empty cubes it would skip.

    PYTHONPATH=. .venv-backend/bin/python benchmarks/rejection_study/oracle_sweep.py [shipped | VIEW_PAIRS.pt | E.ckpt] [THREADS]

E.ckpt: an embedding checkpoint of view_pairs_training (put into the shipped file for the run).
"""
import sys

import numpy as np
import torch
sys.path.insert(0, ".")
from surfacenet_addon.view_selection import planner, rejection
from surfacenet_addon.network.colored_voxel_cube import ViewStack
from surfacenet_addon.io.images import load_image
from surfacenet_addon.job import load_job
from surfacenet_addon.pipeline import plan_cubes
from surfacenet_addon.view_selection.geometric import PairRule
from surfacenet_addon.geometry.volume import cube_margin, scaled_box
from surfacenet_addon.view_selection.models import load_view_pair_weights
torch.set_num_threads(int(sys.argv[2]) if len(sys.argv) > 2 else 1)
weights = sys.argv[1] if len(sys.argv) > 1 and sys.argv[1] != "shipped" else None
if weights and weights.endswith(".ckpt"):  # an embedding checkpoint: the shipped file with this e
    import tempfile

    m = load_view_pair_weights(None)
    m.embedding.load_state_dict(torch.load(weights, weights_only=True)["model"])
    from surfacenet_addon.view_selection.models import save_view_pair_weights
    weights = tempfile.mktemp(suffix=".pt"); save_view_pair_weights(weights, m)
rec = []
ANGLES = (0, 15, 25)
last_theta = []
orig_cp = planner.candidate_pairs
def spy_cp(*a, **k):
    out = orig_cp(*a, **k); last_theta[:] = [out[1]]; return out
planner.candidate_pairs = spy_cp
orig = rejection.reject_cubes
def spy(model, d, candidate, n_min=None, informative=None):
    ok = candidate & (informative if informative is not None else True)
    deg = torch.rad2deg(last_theta[0])
    rec.append(np.stack([torch.where(ok & (deg >= a), d, torch.full_like(d, 9.0)).min(1).values.numpy() for a in ANGLES], 1))
    return orig(model, d, candidate, n_min, informative)
planner.reject_cubes = spy
allm, allsurf = [], []
for sc in ("scene_00", "scene_01", "scene_02"):
    job = load_job(f"runs/cycles_val/{sc}"); job.bbox = scaled_box(job.bbox, 3); job.params.nv = 6
    grid, origins, gp, gw, counts = plan_cubes(job, PairRule())
    s = job.cube_size
    imgs = [load_image(c.image_path, expected_size=(c.width, c.height)) for c in job.cameras]
    views = ViewStack(imgs, np.stack([c.K for c in job.cameras]), np.stack([c.R for c in job.cameras]), np.stack([c.t for c in job.cameras]))
    rec.clear()
    plan = planner.plan_job_pairs(job.cameras, views, grid, origins, s, 6, (gp, gw), "learned", "learned", rejection=True, weights_path=weights)
    dm = np.concatenate(rec)
    assert len(dm) == len(origins), (len(dm), len(origins))
    surf = rejection.surface_voxels_per_cube(origins, grid.origin, grid.voxel_size, s, cube_margin(s), np.load(f"runs/rejection_study/{sc}_visible_x3.npy"), grid.shape)
    allm.append(dm); allsurf.append(surf)
    print(sc, len(origins), "cubes; shipped-rule rejected", int((~plan.keep).sum()), flush=True)
DM, surf = np.concatenate(allm), np.concatenate(allsurf)
empty = surf == 0
for ai, A in enumerate(ANGLES):
  dm = DM[:, ai]
  print(f"pairs of at least {A} degrees")
  order = np.sort(np.unique(dm))
  for recall in (1.0, 0.995, 0.99):
    # the smallest d_max keeping >= recall of the surface voxels
    best = None
    for t in order:
        if surf[dm < t + 1e-9].sum() >= recall * surf.sum():
            best = t; break
    skip = (empty & (dm > best + 1e-9)).sum()
    print(f"  recall {recall}: d_max {best:.3f}, empty cubes skipped {skip}/{empty.sum()} = {skip / empty.sum():.3f}")
  print("  median min-d: surface", np.median(dm[~empty]).round(3), "empty", np.median(dm[empty & (dm < 9)]).round(3), "flat (no informative pair)", int((dm >= 9).sum()))
