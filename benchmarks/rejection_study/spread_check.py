"""Early rejection in the ×3 boxes with the learned selection's view cap
(PairRule.max_learned_views): fraction of the visible ground-truth surface voxels
(visible_ref.py) that lie in kept cubes, and how many empty cubes are skipped, for each cap."""
import copy
import sys

import numpy as np
import torch

from surfacenet_addon.network.colored_voxel_cube import ViewStack
from surfacenet_addon.job import load_job
from surfacenet_addon.view_selection.planner import plan_job_pairs
from surfacenet_addon.pipeline import _load_views, plan_cubes
from surfacenet_addon.training.rejection_fit import surface_voxels_per_cube
from surfacenet_addon.view_selection.geometric import PairRule
from surfacenet_addon.geometry.volume import cube_margin, scaled_box

torch.set_num_threads(1)
for sc in sys.argv[1:]:
    job = load_job(f"runs/cycles_val/{sc}/job.json")
    job = copy.deepcopy(job)
    job.bbox = scaled_box(job.bbox, 3)
    K, R, t = (np.stack([getattr(c, k) for c in job.cameras]) for k in ("K", "R", "t"))
    views = ViewStack(_load_views(job), K, R, t)
    gt_pts = np.load(f"runs/rejection_study/{sc}_visible_x3.npy")
    for cap in (1000, 16):
        rule = PairRule(max_learned_views=cap)
        grid, origins, pairs, weights, _ = plan_cubes(job, rule)
        s = job.cube_size
        gt = surface_voxels_per_cube(origins, grid.origin, grid.voxel_size, s, cube_margin(s), gt_pts, grid.shape)
        plan = plan_job_pairs(job.cameras, views, grid, origins, s, job.params.nv, (pairs, weights), rule=rule)
        keep = plan.keep
        empty = gt == 0
        print(f"{sc} cap {cap:4d}: {len(origins)} cubes, {int((~empty).sum())} with visible surface; "
              f"surface voxels in kept cubes {gt[keep].sum() / max(gt.sum(), 1):.4f}; "
              f"empty cubes skipped {int((~keep & empty).sum())} of {int(empty.sum())}; "
              f"surface cubes skipped {int((~keep & ~empty).sum())}; select {plan.counts['seconds']:.1f} s", flush=True)
