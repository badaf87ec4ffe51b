"""Training and evaluation helpers of early rejection (view_selection/rejection.py): fitting
its logistic model on embedding distances, and counting the ground-truth surface voxels of
each cube (the label of "should this cube have been kept"). numpy only; the pipeline never
calls these."""
from __future__ import annotations

import numpy as np


def fit_logistic(d: np.ndarray, y: np.ndarray, pos_weight: float = 0.5, l2: float = 1e-4, iters: int = 50) -> tuple[float, float]:
    """Weighted logistic regression of y (1 = similar) on d by Newton's method.

    d, y: (N,); pos_weight: total weight of the positives (the negatives get 1 − pos_weight),
    so 0.5 balances the classes and more moves the p = 0.5 boundary to larger d.
    Returns (coef, bias)."""
    d = np.asarray(d, np.float64)
    y = np.asarray(y, np.float64)
    npos, nneg = max(y.sum(), 1.0), max((1 - y).sum(), 1.0)
    w = np.where(y > 0, pos_weight / npos, (1 - pos_weight) / nneg)
    X = np.stack([d, np.ones_like(d)], 1)
    beta = np.array([-1.0, 1.0])
    for _ in range(iters):
        p = 1 / (1 + np.exp(-(X @ beta)))
        g = X.T @ (w * (p - y)) + l2 * np.array([beta[0], 0.0])
        H = (X * (w * p * (1 - p))[:, None]).T @ X + l2 * np.diag([1.0, 0.0]) + 1e-12 * np.eye(2)
        step = np.linalg.solve(H, g)
        beta = beta - step
        if np.abs(step).max() < 1e-10:
            break
    return float(beta[0]), float(beta[1])


def surface_voxels_per_cube(origins: np.ndarray, origin: np.ndarray, voxel_size: float, s: int, m: int,
                            points: np.ndarray, grid_shape: np.ndarray) -> np.ndarray:
    """For evaluation: how many distinct ground-truth surface voxels (voxels holding a
    reference point) lie in each cube's core. origins: (C, 3) cube origins (voxel index,
    volume.tile_cubes' layout: cores of s − 2m voxels tile the grid); points: (N, 3) world
    reference points → (C,) int64."""
    core = s - 2 * m
    idx = np.floor((np.asarray(points) - origin) / voxel_size + 0.5).astype(np.int64)
    idx = idx[np.all((idx >= 0) & (idx < np.asarray(grid_shape)), axis=1)]
    idx = np.unique(idx, axis=0)
    pos = idx // core
    cube_pos = (np.asarray(origins, np.int64) + m) // core
    lookup = {tuple(p): i for i, p in enumerate(cube_pos.tolist())}
    out = np.zeros(len(origins), np.int64)
    for p in map(tuple, pos.tolist()):
        i = lookup.get(p)
        if i is not None:
            out[i] += 1
    return out
