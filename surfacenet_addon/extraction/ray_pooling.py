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
- p > τ is compared in float64 (p itself is float32).
- Ties: of the voxels of one ray with the same (float32) probability, the one with the
  lowest row index gets the vote, so exactly one voxel per ray votes.
- Votes do not depend on τ: the winner of a ray is its most probable voxel whatever τ is,
  and a voxel that passes τ can only have lost its ray to a voxel that passes τ too. So the
  votes are computed once per N_v and a change of τ or γ is a comparison.
- Only the cache's candidates take part. Voxels below the cache's floor are missing from
  it; for τ ≥ floor that changes nothing (they could never win a ray against a voxel > τ).

Everything is vectorised, with no Python loop over cubes or voxels: the rows of each ray
column are sorted into rays once per cache (ray_groups); each N_v then takes a segmented
maximum per column (pooled_votes, at most 2·N_v columns) over the rays of two or more
rows (a row alone on its ray wins it: those votes are counted once, in ray_groups).

numpy only: Blender's Python imports this module too.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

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


@dataclass
class RayGroups:
    """The rays of a cache, grouped once: they depend on neither the probabilities nor N_v.

    For ray column j (view cube_pairs[c, j // 2, j % 2]), the rows that take part in
    pooling are those whose cube holds that view first at column j and whose pixel there is
    not −1. A row alone on its ray wins it whatever the probabilities, so those are only
    counted (single_votes); the rays of two or more rows are sorted by (cube, pixel), rows
    ascending within a ray, so each is one contiguous segment. (Whether column j holds a
    cube's view first does not depend on N_v: only earlier columns count.)
    """

    rows: list
    """Per column: (E_j,) rows of the rays with at least two rows, segment after segment."""
    starts: list
    """Per column: (G_j,) offset of each such ray's segment in rows[j]."""
    cube_pairs: np.ndarray
    """(C, P, 2) the view pairs the groups were built from."""
    single_votes: np.ndarray
    """(P, M) uint8 (for 2P < 256): [k − 1, x] the number of columns j < 2k in which row x is alone on its ray."""


#: Entries per block of pooled_votes.
VOTE_BLOCK = 1 << 14
#: Rows per block of ray_groups (whole cubes): a block's arrays stay in the CPU caches.
BLOCK_ROWS = 1 << 16
#: Most threads ray_groups groups blocks with.
MAX_GROUP_THREADS = 8


def _cube_blocks(voxel_cube: np.ndarray, block_rows: int) -> np.ndarray:
    """Row offsets [0, ..., M] that cut the rows into blocks of whole cubes of about
    block_rows rows when each cube's rows are contiguous and in cube order (as in every
    cache the pipeline writes); otherwise one block of all rows."""
    M = voxel_cube.shape[0]
    if M <= block_rows or not np.all(voxel_cube[1:] >= voxel_cube[:-1]):
        return np.array([0, M])
    cube_starts = np.flatnonzero(voxel_cube[1:] != voxel_cube[:-1]) + 1
    pos = np.searchsorted(cube_starts, np.arange(block_rows, M, block_rows))  # first cube at or after each target
    return np.unique(np.concatenate([[0], cube_starts[pos[pos < len(cube_starts)]], [M]]))


def ray_groups(
    voxel_cube: np.ndarray,
    voxel_rays: np.ndarray,
    cube_pairs: np.ndarray,
    *,
    _force_stable: bool = False,
    _block_rows: int = BLOCK_ROWS,
) -> RayGroups:
    """Group the rows of every ray column by (cube, pixel); see RayGroups.

    voxel_cube: (M,) cube of each row; voxel_rays: (M, 2P) pixel index per ray column
    (−1: outside that image); cube_pairs: (C, P, 2), −1 padding (set slots that should not
    count, e.g. of weight 0, to −1 before calling).
    """
    cube_pairs = np.asarray(cube_pairs)
    voxel_cube = np.asarray(voxel_cube).astype(np.int64, copy=False)
    voxel_rays = np.asarray(voxel_rays)
    C, P = cube_pairs.shape[:2]
    M = voxel_cube.shape[0]
    first, _ = cube_views(cube_pairs, P)
    idx = np.int32 if M < 2**31 else np.int64
    rows_parts = [[] for _ in range(2 * P)]
    starts_parts = [[] for _ in range(2 * P)]
    count_dtype = np.uint8 if 2 * P < 256 else np.int32
    alone_count = np.zeros((2 * P, M), dtype=count_dtype)
    blocks = _cube_blocks(voxel_cube, _block_rows)

    def group_block(a: int, b: int) -> list:
        """Rows and ray starts per column of rows a..b (whole cubes); marks alone rows."""
        parts = [None] * (2 * P)
        # Rays never cross a block: a block holds all rows of its cubes. The key of a row in
        # column j is (cube, pixel) = cube · n_pixels + pixel, the same n_pixels for all j.
        cube = voxel_cube[a:b] - voxel_cube[a:b].min()
        first_rows = first[voxel_cube[a:b]]
        n_pixels = int(voxel_rays[a:b].max()) + 1
        row_bits = max(b - a - 1, 1).bit_length()
        packable = not _force_stable and (int(cube.max()) + 1) * n_pixels < (1 << (63 - row_bits))
        if packable:
            # One sort of (key, row) packed in an int64: keys are unique, so rows stay
            # ascending per ray; rows left out sort last under the int64 maximum.
            base = (cube * n_pixels) << row_bits
            base |= np.arange(b - a, dtype=np.int64)
        for j in range(2 * P):
            ray = voxel_rays[a:b, j]
            take = first_rows[:, j] & (ray >= 0)
            n = int(np.count_nonzero(take))
            if n == 0:
                continue
            if packable:
                packed = np.left_shift(ray, row_bits, dtype=np.int64)
                packed += base
                packed[~take] = np.iinfo(np.int64).max
                packed.sort()
                packed = packed[:n]
                rows, key = packed & ((1 << row_bits) - 1), packed >> row_bits
            else:
                rows = np.flatnonzero(take)
                key = cube[rows] * n_pixels + ray[rows]
                order = np.argsort(key, kind="stable")
                rows, key = rows[order], key[order]
            head = np.ones(n, dtype=bool)  # a ray starts at each change of key
            head[1:] = key[1:] != key[:-1]
            alone = head.copy()
            alone[:-1] &= head[1:]
            alone_count[j, a:b][rows[alone]] = 1  # blocks write disjoint slices
            shared = ~alone
            parts[j] = (rows[shared].astype(idx) + a, np.flatnonzero(head[shared]))
        return parts

    spans = [(a, b) for a, b in zip(blocks[:-1].tolist(), blocks[1:].tolist()) if a < b]
    # numpy's sorts release the GIL, so blocks group in parallel on the idle cores (the
    # network is done by the time the points are extracted).
    workers = min(len(spans), os.cpu_count() or 1, MAX_GROUP_THREADS)
    if workers > 1:
        with ThreadPoolExecutor(workers) as pool:
            block_parts = list(pool.map(lambda ab: group_block(*ab), spans))
    else:
        block_parts = [group_block(a, b) for a, b in spans]
    for parts in block_parts:
        for j, part in enumerate(parts):
            if part is not None:
                rows_parts[j].append(part[0])
                starts_parts[j].append(part[1])
    out = RayGroups([], [], cube_pairs, np.zeros((P, M), dtype=count_dtype))
    for j in range(2 * P):
        sizes = [len(r) for r in rows_parts[j]]
        offsets = np.cumsum([0] + sizes[:-1])
        out.rows.append(np.concatenate(rows_parts[j]) if sizes else np.zeros(0, idx))
        out.starts.append(
            np.concatenate([st + o for st, o in zip(starts_parts[j], offsets)]).astype(idx) if sizes else np.zeros(0, idx))
    acc = np.zeros(M, dtype=count_dtype)
    for j in range(2 * P):
        acc += alone_count[j]
        if j % 2:
            out.single_votes[j // 2] = acc
    return out


def pooled_votes(probs: np.ndarray, groups: RayGroups, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """Ray-pooling votes for probabilities `probs` (M,) with the cube's first nv pairs.

    Returns votes (M,) int32, the number of the cube's views whose ray this voxel wins, and
    n_views (C,) int32. On each ray the most probable row wins (float32 comparison; ties go
    to the lowest row).
    """
    p = np.asarray(probs, dtype=np.float32)
    p = np.where(p > 0, p, np.float32(0))  # NaN and −0.0 become +0.0
    bits = p.view(np.int32)  # non-negative floats order like their bit patterns
    _, n_views = cube_views(groups.cube_pairs, nv)
    k = min(int(nv), groups.cube_pairs.shape[1])
    if k == 0:
        return np.zeros(p.shape[0], dtype=np.int32), n_views
    votes = groups.single_votes[k - 1].astype(np.int32)  # the rays a row has to itself
    low = np.int64(0xFFFFFFFF)
    for j in range(2 * k):
        rows, starts = groups.rows[j], groups.starts[j]
        # Blocks of whole rays, about VOTE_BLOCK entries each, so the temporaries stay in cache.
        cuts = np.concatenate([[0], np.searchsorted(starts, np.arange(VOTE_BLOCK, rows.size, VOTE_BLOCK)), [len(starts)]])
        ends = np.append(starts, rows.size)
        for s0, s1 in zip(cuts[:-1].tolist(), cuts[1:].tolist()):
            if s0 == s1:
                continue
            r = rows[ends[s0]:ends[s1]]
            # One int64 per entry: probability bits high, inverted row low. The maximum of a
            # ray's segment is its most probable row and, among equals, the lowest.
            key = bits[r].astype(np.int64)
            key <<= 32
            key |= low - r
            best = np.maximum.reduceat(key, starts[s0:s1] - ends[s0])
            votes[low - (best & low)] += 1  # one winner per ray, rows distinct
    return votes, n_views


def ray_votes(
    probs: np.ndarray,
    voxel_cube: np.ndarray,
    voxel_rays: np.ndarray,
    cube_pairs: np.ndarray,
    nv: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Ray-pooling votes of every voxel in one call: ray_groups, then pooled_votes.

    probs: (M,) fused probability; the other arguments as for ray_groups.
    Returns votes (M,) int32 and n_views (C,) int32.
    """
    return pooled_votes(probs, ray_groups(voxel_cube, voxel_rays, cube_pairs), nv)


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
    return above(probs, tau) & vote_passes(fraction, gamma)


def above(probs: np.ndarray, tau) -> np.ndarray:
    """p > τ compared in float64 (the same under numpy 1 and 2 casting rules, and the same
    comparison the adaptive threshold's level counts make)."""
    return np.asarray(probs, dtype=np.float64) > np.asarray(tau, dtype=np.float64)


def threshold_and_pool(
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
