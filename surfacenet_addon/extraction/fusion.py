"""Fusion of the view pairs' probabilities (paper sec. 4, eq. fusion).

The probability of a voxel is the weighted mean of the SurfaceNet outputs of the cube's
N_v best view pairs: p_x = Σ_k w_k p_x^(k) / Σ_k w_k over the first N_v pair slots. Slots
whose weight is 0 (padding, or a pair the selection gave no weight) do not count.

numpy only: Blender's Python imports this module too.
"""
from __future__ import annotations

import numpy as np


def fuse(pair_probs: np.ndarray, weights: np.ndarray, nv: int, voxel_cube: np.ndarray | None = None) -> np.ndarray:
    """Weighted mean of the first `nv` pair slots of each voxel.

    pair_probs: (M, P) probability per pair slot (any float dtype; float16 in the cache).
    weights: (M, P) weight per voxel and slot, or (C, P) per cube when voxel_cube is given.
    nv: number of slots to fuse; nv > P uses all P slots.
    voxel_cube: (M,) cube index of each voxel, to look per-cube weights up.
    Returns (M,) float32 in [0, 1]. Slots with weight ≤ 0 (or NaN) are ignored, whatever
    their probability holds; a voxel with no slot of positive weight gets 0.
    """
    if nv < 1:
        raise ValueError(f"nv must be at least 1, got {nv}")
    pair_probs = np.asarray(pair_probs)
    if pair_probs.ndim != 2:
        raise ValueError(f"pair_probs must be (M, P), got shape {pair_probs.shape}")
    M, P = pair_probs.shape
    k = min(int(nv), P)
    w = np.asarray(weights, dtype=np.float32)
    if w.ndim != 2 or w.shape[1] != P:
        raise ValueError(f"weights must be (M, {P}) or (C, {P}), got shape {w.shape}")
    w = w[:, :k]
    w = np.where(w > 0, w, np.float32(0))  # NaN > 0 is False
    total = w.sum(axis=1)
    # Normalise once per weight row (per cube when voxel_cube is given: C rows, not M).
    norm = np.divide(w, total[:, None], out=np.zeros_like(w), where=total[:, None] > 0)
    if voxel_cube is None and w.shape[0] != M:
        raise ValueError(f"weights has {w.shape[0]} rows for {M} voxels; pass voxel_cube for per-cube weights")
    if voxel_cube is not None:
        voxel_cube = np.asarray(voxel_cube)
    out = np.zeros(M, dtype=np.float32)
    term = np.empty(M, dtype=np.float32)
    for j in range(k):  # k ≤ P is small; each step is a vector operation over M voxels
        wj, on = norm[:, j], norm[:, j] > 0
        if voxel_cube is not None:  # per-cube weights: look the column up per voxel
            wj = wj[voxel_cube]
        term[:] = pair_probs[:, j]
        term *= wj
        if not on.all():  # a slot of weight 0 adds nothing, whatever (NaN) it holds
            term[~(on if voxel_cube is None else on[voxel_cube])] = 0
        out += term
    np.clip(out, 0.0, 1.0, out=out)
    return out
