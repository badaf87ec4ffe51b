"""Probe: does a classical photo-consistency score separate empty cubes from surface cubes in
the enlarged boxes, where the embedding's pair distances do not (docs/VIEW_PAIRS.md)?

Per cube and geometric pair: the two views' grey colored voxel cubes, their zero-mean
normalised cross-correlation over 3×3×3 voxel windows, and the fraction of the cube's
voxels where it is high (≥ NCC) with local contrast in both views (std ≥ STD). A cube's
score is its best pair's fraction. Prints, per scene, the scores of cubes with and without
ground-truth surface and, per threshold, the empty cubes skipped when every surface cube
must be kept.

    PYTHONPATH=. .venv-backend/bin/python benchmarks/rejection_study/consistency_probe.py scene_00 scene_01 scene_02
"""
import copy
import sys

import numpy as np
import torch
import torch.nn.functional as F

from surfacenet_addon.network.colored_voxel_cube import ViewStack, build_grid_cvcs
from surfacenet_addon.job import load_job
from surfacenet_addon.pipeline import _load_views, plan_cubes
from surfacenet_addon.training.rejection_fit import surface_voxels_per_cube
from surfacenet_addon.view_selection.geometric import PairRule
from surfacenet_addon.geometry.volume import cube_margin, scaled_box

torch.set_num_threads(1)
NCCS = (0.7, 0.8, 0.9)
STDS = (0.01, 0.02, 0.04)


def pair_scores(a, b, va, vb):
    """a, b: (P, 1, s, s, s) grey CVCs of the pairs' two views; va, vb valid masks → (P, len(NCCS), len(STDS))
    fractions of voxels with windowed NCC ≥ n and both local stds ≥ d."""
    m = (va & vb).float().unsqueeze(1)
    pool = lambda x: F.avg_pool3d(x, 3, 1, 1)
    ma, mb = pool(a), pool(b)
    sa = (pool(a * a) - ma * ma).clamp_min(0).sqrt()
    sb = (pool(b * b) - mb * mb).clamp_min(0).sqrt()
    ncc = (pool(a * b) - ma * mb) / (sa * sb + 1e-6)
    n = m.sum((1, 2, 3, 4)).clamp_min(1)
    out = torch.zeros(len(a), len(NCCS), len(STDS))
    for i, t in enumerate(NCCS):
        for j, d in enumerate(STDS):
            hit = (ncc >= t) & (sa >= d) & (sb >= d)
            out[:, i, j] = (hit.float() * m).sum((1, 2, 3, 4)) / n
    return out


def main():
    rule = PairRule()
    allres = []
    for sc in sys.argv[1:]:
        job = load_job(f"runs/cycles_val/{sc}/job.json")
        job = copy.deepcopy(job)
        job.bbox = scaled_box(job.bbox, 3)
        job.params.nv = 6
        grid, origins, pairs, weights, _ = plan_cubes(job, rule)
        s = job.cube_size
        ref = np.load(f"runs/rejection_study/{sc}_visible_x3.npy")
        gt = surface_voxels_per_cube(origins, grid.origin, grid.voxel_size, s, cube_margin(s), ref, grid.shape)
        imgs = _load_views(job)
        views = ViewStack(imgs, np.stack([c.K for c in job.cameras]), np.stack([c.R for c in job.cameras]),
                          np.stack([c.t for c in job.cameras]))
        scores = np.zeros((len(origins), len(NCCS), len(STDS)))
        for c in range(len(origins)):
            ok = weights[c] > 0
            pc = pairs[c][ok]
            vs = np.unique(pc)
            cvc, valid = build_grid_cvcs(views, grid.origin, grid.voxel_size,
                                         torch.as_tensor(np.repeat(origins[c : c + 1], len(vs), 0)), s,
                                         torch.as_tensor(vs), subtract_mean=False)
            grey = cvc.mean(1, keepdim=True)
            idx = {int(v): k for k, v in enumerate(vs)}
            ia = torch.tensor([idx[int(p)] for p in pc[:, 0]])
            ib = torch.tensor([idx[int(p)] for p in pc[:, 1]])
            sc_p = pair_scores(grey[ia], grey[ib], valid[ia], valid[ib])
            scores[c] = sc_p.max(0).values.numpy()
        surf = gt > 0
        print(f"{sc}: {len(origins)} cubes, {surf.sum()} with surface", flush=True)
        allres.append((scores, surf, gt))
    scores = np.concatenate([r[0] for r in allres])
    surf = np.concatenate([r[1] for r in allres])
    gt = np.concatenate([r[2] for r in allres])
    for i, t in enumerate(NCCS):
        for j, d in enumerate(STDS):
            x = scores[:, i, j]
            # the largest threshold that keeps 99 % of the surface voxels
            order = np.argsort(x[surf])
            cum = np.cumsum(gt[surf][order]) / gt[surf].sum()
            k = np.searchsorted(cum, 0.01, side="right")
            thr = x[surf][order][k] if k < order.size else 0
            keep_all = x[surf].min()
            print(f"NCC≥{t} std≥{d}: surface median {np.median(x[surf]):.4f} min {keep_all:.4f}; empty median "
                  f"{np.median(x[~surf]):.4f}; skip at 100 % surface cubes: {(x[~surf] < keep_all).mean():.1%}; "
                  f"at 99 % voxels (thr {thr:.4f}): {(x[~surf] < thr).mean():.1%}")


if __name__ == "__main__":
    main()
