"""Rules on the embedding distances d, scored against visibility-filtered ground truth (x3 boxes)."""
import numpy as np
from surfacenet_addon.job import load_job
from surfacenet_addon.pipeline import plan_cubes
from surfacenet_addon.view_selection.geometric import PairRule
from surfacenet_addon.training.rejection_fit import surface_voxels_per_cube
from surfacenet_addon.geometry.volume import cube_margin, scaled_box
z = np.load("runs/rejection_study/collect_scene_00_scene_01_scene_02.npz")
data = []
for sc in ("scene_00", "scene_01", "scene_02"):
    job = load_job(f"runs/cycles_val/{sc}/job.json"); job.bbox = scaled_box(job.bbox, 3)
    grid, origins, _, _, _ = plan_cubes(job, PairRule())
    gt = surface_voxels_per_cube(origins, grid.origin, grid.voxel_size, 32, cube_margin(32), np.load(f"runs/rejection_study/{sc}_visible_x3.npy"), grid.shape)
    d = z[f"{sc}_x3_d"].astype(np.float32); c = z[f"{sc}_x3_cand"]
    data.append((d, c, gt))
    med = np.array([np.median(d[i][c[i]]) if c[i].any() else np.nan for i in range(len(d))])
    print(sc, "cubes", len(gt), "surface", int((gt > 0).sum()), "median d: surface", np.nanmedian(med[gt > 0]).round(3), "empty", np.nanmedian(med[gt == 0]).round(3))
def stats(name, fn):
    vk = vt = ek = et = 0
    for d, c, gt in data:
        keep = fn(d, c); vk += gt[keep].sum(); vt += gt.sum(); et += (gt == 0).sum(); ek += ((gt == 0) & ~keep).sum()
    print(f"{name:28s} surface voxels in kept cubes {vk / vt:.4f}   empty cubes skipped {ek}/{et} = {ek / et:.2f}")
def count_rule(dmax, nmin):
    return lambda d, c: (((d < dmax) & c).sum(1) >= np.minimum(c.sum(1), nmin)) & (c.sum(1) > 0)
def frac_rule(dmax, f):
    return lambda d, c: (((d < dmax) & c).sum(1) >= f * c.sum(1)) & (c.sum(1) > 0)
stats("shipped: d<1.09, N_min 1", count_rule(1.09, 1))
for nmin in (3, 8):
    stats(f"d<1.09, N_min {nmin}", count_rule(1.09, nmin))
for dmax in (0.9, 1.0):
    for f in (0.2, 0.3, 0.4):
        stats(f"d<{dmax}, fraction >= {f}", frac_rule(dmax, f))
