"""Thresholding and ray pooling: from fused probabilities to a thin surface (paper sec. 3.3, 4.1).

A voxel x of cube C is a surface voxel if p_x > τ and, when γ > 0, at least γ of the cube's
views vote for it. Ray pooling hands out the votes: for each view of the cube, among the
cube's voxels that project onto the same pixel of that view (one ray), only the most
probable one gets the view's vote.

Decisions this module fixes (the paper leaves them open):
- The views of a cube are the distinct views of its first N_v pair slots (−1 is padding).
  A view in two pairs counts once; its ray column is the first column 2k + a it occupies.
- The denominator of the vote ratio is the number of the cube's views, n_views(C), not the
  number of views whose image contains the voxel: a voxel outside one of the images can
  never reach γ = 100 %. A cube with no view passes no voxel when γ > 0.
- The vote test is votes ≥ γ · n_views − 1e-9 (so γ = 0.7 with 7 of 10 views passes).
- Ties: of the voxels of one ray with the same (float32) probability, the one with the
  lowest row index gets the vote, so exactly one voxel per ray votes.
- Votes do not depend on τ: the winner of a ray is its most probable voxel whatever τ is,
  and a voxel that passes τ can only have lost its ray to a voxel that passes τ too. So the
  votes are computed once per N_v and a change of τ or γ is a comparison.
- Only the cache's candidates take part. Voxels below the cache's floor are missing from
  it; for τ ≥ floor that changes nothing (they could never win a ray against a voxel > τ).

Everything is vectorised: one sort per ray column (at most 2·N_v of them), no Python loop
over cubes or voxels. numpy only: Blender's Python imports this module too.
"""
from __future__ import annotations

import numpy as np

#: Slack of the vote test votes ≥ γ · n_views, against rounding of γ · n_views.
VOTE_EPS = 1e-9


def cube_views(cube_pairs: np.ndarray, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """Which ray columns stand for the distinct views of each cube's first nv pairs.

    cube_pairs: (C, P, 2) view indices, −1 for padding.
    Returns first (C, 2k) bool with k = min(nv, P): column 2j + a holds a view that no
    earlier column of the cube holds; and n_views (C,) int32, the number of such columns.
    """
    cube_pairs = np.asarray(cube_pairs)
    C, P = cube_pairs.shape[:2]
    k = min(int(nv), P)
    views = cube_pairs[:, :k, :].reshape(C, 2 * k).astype(np.int64)
    same = views[:, :, None] == views[:, None, :]  # (C, 2k, 2k), small: 2k ≤ 2P
    earlier = np.tril(np.ones((2 * k, 2 * k), dtype=bool), -1)  # [j, i]: i < j
    seen_before = (same & earlier[None]).any(axis=2)
    first = (views >= 0) & ~seen_before
    return first, first.sum(axis=1).astype(np.int32)


def _descending_rank(probs: np.ndarray) -> np.ndarray:
    """Rank of each row when sorted by probability descending, then row ascending."""
    p = np.nan_to_num(np.asarray(probs, dtype=np.float32), nan=0.0)
    p = np.maximum(p, np.float32(0))  # +0.0 and non-negative floats order like their bits
    bits = p.view(np.int32).astype(np.int64)
    key = ((0x7F800000 - bits) << 32) | np.arange(len(p), dtype=np.int64)
    order = np.argsort(key)  # keys are unique, so any sort is deterministic
    rank = np.empty(len(p), dtype=np.int64)
    rank[order] = np.arange(len(p), dtype=np.int64)
    return rank


def ray_votes(
    probs: np.ndarray,
    voxel_cube: np.ndarray,
    voxel_rays: np.ndarray,
    cube_pairs: np.ndarray,
    nv: int,
    *,
    _force_lexsort: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Ray-pooling votes of every voxel.

    probs: (M,) fused probability; voxel_cube: (M,) cube of each row; voxel_rays: (M, 2P)
    pixel index per ray column (−1: outside that image); cube_pairs: (C, P, 2), −1 padding
    (set slots that should not count, e.g. of weight 0, to −1 before calling).
    Returns votes (M,) int32, the number of the cube's views whose ray this voxel wins, and
    n_views (C,) int32.
    """
    probs = np.asarray(probs)
    voxel_cube = np.asarray(voxel_cube).astype(np.int64, copy=False)
    voxel_rays = np.asarray(voxel_rays)
    first, n_views = cube_views(cube_pairs, nv)
    C = first.shape[0]
    M = probs.shape[0]
    votes = np.zeros(M, dtype=np.int32)
    if M == 0 or C == 0:
        return votes, n_views

    # Rows grouped by cube, inside a cube by (p descending, row ascending): the local rank of
    # a row is its place in that order, so a smaller local rank means a stronger voxel.
    rank = _descending_rank(probs)
    by_cube = np.argsort((voxel_cube << 32) | rank)
    counts = np.bincount(voxel_cube, minlength=C)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    local = np.empty(M, dtype=np.int64)
    local[by_cube] = np.arange(M, dtype=np.int64) - start[voxel_cube[by_cube]]
    rank_bits = max(int(counts.max()) - 1, 1).bit_length()

    for j in range(first.shape[1]):
        rows = np.flatnonzero(first[voxel_cube, j] & (voxel_rays[:, j] >= 0))
        if rows.size == 0:
            continue
        ray = voxel_rays[rows, j].astype(np.int64)
        cube = voxel_cube[rows]
        npix = int(ray.max()) + 1
        if not _force_lexsort and (C * npix) << rank_bits < (1 << 63):
            # One int64 key per entry: (cube, pixel) in the high bits, local rank in the low
            # ones. After a plain sort each ray's first entry is its winner.
            key = ((cube * npix + ray) << rank_bits) | local[rows]
            key.sort()
            group = key >> rank_bits
            head = np.ones(key.size, dtype=bool)
            head[1:] = group[1:] != group[:-1]
            win = key[head]
            wcube = (win >> rank_bits) // npix
            winners = by_cube[start[wcube] + (win & ((1 << rank_bits) - 1))]
        else:  # keys too wide for 63 bits: same order by a (slower) lexicographic sort
            order = np.lexsort((local[rows], ray, cube))
            c_s, r_s = cube[order], ray[order]
            head = np.ones(order.size, dtype=bool)
            head[1:] = (c_s[1:] != c_s[:-1]) | (r_s[1:] != r_s[:-1])
            winners = rows[order[head]]
        votes[winners] += 1  # each row wins at most one ray per column
    return votes, n_views


def vote_fraction(votes: np.ndarray, n_views: np.ndarray, voxel_cube: np.ndarray) -> np.ndarray:
    """(M,) float64 votes / n_views of the voxel's cube (0 where the cube has no view)."""
    n = np.asarray(n_views)[np.asarray(voxel_cube)].astype(np.float64)
    return np.divide(np.asarray(votes, dtype=np.float64), n, out=np.zeros(len(n)), where=n > 0)


def vote_passes(fraction: np.ndarray, gamma: float) -> np.ndarray:
    """(M,) bool: the voxel has at least γ of its cube's votes (all True when γ = 0)."""
    if gamma <= 0:
        return np.ones(len(fraction), dtype=bool)
    return np.asarray(fraction) >= gamma - VOTE_EPS


def surface_mask(
    probs: np.ndarray,
    fraction: np.ndarray,
    tau,
    gamma: float,
    voxel_cube: np.ndarray | None = None,
) -> np.ndarray:
    """(M,) bool surface voxels: p > τ and vote fraction ≥ γ.

    tau: a number, or (C,) per-cube thresholds (then voxel_cube is needed).
    """
    tau = np.asarray(tau, dtype=np.float64)
    if tau.ndim:
        if voxel_cube is None:
            raise ValueError("per-cube thresholds need voxel_cube")
        tau = tau[np.asarray(voxel_cube)]
    return (np.asarray(probs) > tau) & vote_passes(fraction, gamma)


def thin(
    probs: np.ndarray,
    voxel_cube: np.ndarray,
    voxel_rays: np.ndarray,
    cube_pairs: np.ndarray,
    nv: int,
    tau,
    gamma: float,
) -> np.ndarray:
    """(M,) bool surface voxels after thresholding at τ (number or (C,)) and ray pooling with γ."""
    if gamma > 0:
        votes, n_views = ray_votes(probs, voxel_cube, voxel_rays, cube_pairs, nv)
        fraction = vote_fraction(votes, n_views, voxel_cube)
    else:
        fraction = np.zeros(len(probs))
    return surface_mask(probs, fraction, tau, gamma, voxel_cube)
