"""Adaptive per-cube threshold τ_C (paper sec. 5, eqs. E and ψ).

Each cube C gets its own threshold, chosen to agree with its face neighbours C' on the
voxels they share:

    E(τ_C) = Σ_{C' ∈ N(C)} ψ(S^C(τ_C), S^{C'}(τ_{C'})),
    ψ(S, S') = Σ_{x ∈ C ∩ C'} (1 − s_x) s'_x + s_x (1 − s'_x) − β s_x s'_x,

where S^C(τ) is the cube's surface at threshold τ, thinned with γ (ray pooling does not
depend on τ, so s_x = [p_x > τ_C] · [votes pass γ]). τ_C starts at 0.5; each iteration
tries τ_C + 0.1, τ_C and τ_C − 0.1 within [0.5, 0.9] and keeps the lowest energy.

Decisions this module fixes:
- Neighbours are the cubes whose origin differs by exactly ±(s − 2m) along one axis and
  not at all along the others (the 6 face neighbours of the tiling).
- C ∩ C' is the geometric overlap of the two cubes. A voxel of the overlap that one cube
  stored and the other did not (it fell below the cache's floor there) counts with s = 0
  on the side that lacks it; voxels neither cube stored add nothing (ψ = 0 for s = s' = 0).
- Update order: red/black. Cubes are coloured by the parity of Σ_axis ⌊origin / (s − 2m)⌋,
  so face neighbours never share a colour. An iteration updates all red cubes at once
  (each against its fixed black neighbours), then all black cubes. Terms of two cubes of
  one colour never overlap, so each half step is an exact coordinate descent on the total
  energy Σ_{pairs {C, C'}} ψ: the total never rises.
- Ties: a cube keeps its threshold unless a move lowers its energy strictly; between an
  equal move up and down it takes the higher threshold (fewer, more accurate points).
- Thresholds are levels 0.5 + 0.1 k held as integers, so no rounding drifts over the
  iterations.

Fully vectorised over cubes and voxels. numpy only: Blender's Python imports this module.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The thresholds τ_C can take: 0.5, 0.6, ..., 0.9 (start at the first).
LEVELS = np.array([0.5, 0.6, 0.7, 0.8, 0.9])
#: Iterations the paper uses.
ITERATIONS = 8


@dataclass
class Overlaps:
    """Voxel pairs shared by face-neighbour cubes, each pair once, oriented by colour.

    Q pairs; "red" is the cube of colour 0, "black" its neighbour of colour 1.
    """

    red_cube: np.ndarray
    """(Q,) int64 red cube of the pair."""
    black_cube: np.ndarray
    """(Q,) int64 black cube of the pair."""
    red_row: np.ndarray
    """(Q,) int64 cache row of the voxel in the red cube, −1 if that cube did not store it."""
    black_row: np.ndarray
    """(Q,) int64 cache row of the voxel in the black cube, −1 if it did not store it."""
    colour: np.ndarray
    """(C,) int8 colour (0 red, 1 black) of every cube."""

    @property
    def n_pairs(self) -> int:
        """Q."""
        return int(self.red_cube.shape[0])


@dataclass
class AdaptiveResult:
    """Outcome of the adaptive threshold."""

    thresholds: np.ndarray
    """(C,) float64 τ_C of every cube."""
    levels: np.ndarray
    """(C,) int64 index of τ_C in the level table."""
    energies: np.ndarray
    """(iterations + 1,) float64 total energy Σ ψ over neighbour pairs: [0] at the start, [i] after iteration i."""


def cube_colours(cube_origins: np.ndarray, stride: int) -> np.ndarray:
    """(C,) int8 parity of Σ ⌊origin / stride⌋: face neighbours (offset ±stride) always differ."""
    o = np.asarray(cube_origins, dtype=np.int64)
    return (np.floor_divide(o, stride).sum(axis=1) % 2).astype(np.int8)


def face_neighbours(cube_origins: np.ndarray, stride: int) -> np.ndarray:
    """(C, 6) int64 index of the cube at origin ± stride along x, y, z (columns +x, −x, +y,
    −y, +z, −z); −1 where there is none."""
    o = np.asarray(cube_origins, dtype=np.int64).reshape(-1, 3)
    C = o.shape[0]
    out = np.full((C, 6), -1, dtype=np.int64)
    if C == 0:
        return out
    lo = o.min(axis=0) - stride
    dims = o.max(axis=0) + stride - lo + 1

    def lin(x):
        x = x - lo
        return (x[:, 0] * dims[1] + x[:, 1]) * dims[2] + x[:, 2]

    keys = lin(o)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    for axis in range(3):
        for d, col in ((1, 2 * axis), (-1, 2 * axis + 1)):
            target = o.copy()
            target[:, axis] += d * stride
            tk = lin(target)
            pos = np.minimum(np.searchsorted(sorted_keys, tk), C - 1)
            hit = sorted_keys[pos] == tk
            out[hit, col] = order[pos[hit]]
    return out


def overlap_pairs(
    cube_origins: np.ndarray,
    cube_size: int,
    cube_margin: int,
    voxel_coords: np.ndarray,
    voxel_cube: np.ndarray,
) -> Overlaps:
    """Every voxel of the overlap of two face-neighbour cubes that at least one of them stored.

    cube_origins: (C, 3); voxel_coords: (M, 3) global voxel indices; voxel_cube: (M,).
    Independent of τ, γ, β and N_v: compute it once per cache.
    """
    o = np.asarray(cube_origins, dtype=np.int64).reshape(-1, 3)
    C = o.shape[0]
    stride = int(cube_size) - 2 * int(cube_margin)
    colour = cube_colours(o, stride)
    coords = np.asarray(voxel_coords, dtype=np.int64).reshape(-1, 3)
    cube = np.asarray(voxel_cube, dtype=np.int64)
    M = coords.shape[0]
    empty = np.zeros(0, dtype=np.int64)
    if M == 0 or C == 0:
        return Overlaps(empty, empty, empty, empty, colour)
    nbr = face_neighbours(o, stride)

    # Lookup (voxel, cube) -> row through one sorted int64 key ((voxel, cube) is unique).
    lo = coords.min(axis=0)
    dims = coords.max(axis=0) - lo + 1
    c0 = coords - lo
    vlin = (c0[:, 0] * dims[1] + c0[:, 1]) * dims[2] + c0[:, 2]
    keys = vlin * C + cube
    row_bits = max(M - 1, 1).bit_length()
    if int(keys.max()) < (1 << (63 - row_bits)):
        packed = np.sort((keys << row_bits) | np.arange(M, dtype=np.int64))  # a sort of values, no argsort
        order, sorted_keys = packed & ((1 << row_bits) - 1), packed >> row_bits
    else:
        order = np.argsort(keys)
        sorted_keys = keys[order]

    def row_of(rows, other_cube):
        q = vlin[rows] * C + other_cube
        pos = np.minimum(np.searchsorted(sorted_keys, q), M - 1)
        return np.where(sorted_keys[pos] == q, order[pos], -1)

    # Face neighbours share their origin on the other two axes and a row lies inside its own
    # cube, so a row lies in its +axis neighbour (origin + stride) iff its offset in its cube
    # along axis is ≥ stride, and in its −axis neighbour iff that offset is < s − stride.
    local = coords - o[cube]
    lows, highs, low_rows, high_rows = [], [], [], []
    for axis in range(3):
        # Rows of the lower cube inside its +axis neighbour, with that neighbour's row if any.
        rows = np.flatnonzero(local[:, axis] >= stride)
        up = nbr[cube[rows], 2 * axis]
        rows, up = rows[up >= 0], up[up >= 0]
        partner = row_of(rows, up)
        lows.append(cube[rows])
        highs.append(up)
        low_rows.append(rows)
        high_rows.append(partner)
        # Rows of the upper cube inside its −axis neighbour that the lower cube did not store.
        matched = np.zeros(M, dtype=bool)
        matched[partner[partner >= 0]] = True
        rows = np.flatnonzero((local[:, axis] < cube_size - stride) & ~matched)
        down = nbr[cube[rows], 2 * axis + 1]
        rows, down = rows[down >= 0], down[down >= 0]
        lows.append(down)
        highs.append(cube[rows])
        low_rows.append(np.full(rows.size, -1, dtype=np.int64))
        high_rows.append(rows)
    ca, cb = np.concatenate(lows), np.concatenate(highs)
    ra, rb = np.concatenate(low_rows), np.concatenate(high_rows)
    a_red = colour[ca] == 0
    return Overlaps(
        red_cube=np.where(a_red, ca, cb),
        black_cube=np.where(a_red, cb, ca),
        red_row=np.where(a_red, ra, rb),
        black_row=np.where(a_red, rb, ra),
        colour=colour,
    )


def level_counts(probs: np.ndarray, passes: np.ndarray, levels: np.ndarray = LEVELS) -> np.ndarray:
    """(M,) int8 number of levels strictly below p (0 where the voxel fails γ).

    A voxel is a surface voxel of its cube at level k (τ = levels[k]) iff k < count.
    """
    cnt = np.searchsorted(np.asarray(levels, dtype=np.float64), np.asarray(probs, dtype=np.float64), side="left")
    return np.where(np.asarray(passes, dtype=bool), cnt, 0).astype(np.int8)


def _pair_counts(counts: np.ndarray, ov: Overlaps) -> tuple[np.ndarray, np.ndarray]:
    ext = np.append(np.asarray(counts, dtype=np.int8), np.int8(0))  # row −1 reads the 0 at the end
    return ext[ov.red_row], ext[ov.black_row]


def total_energy(level: np.ndarray, cnt_red: np.ndarray, cnt_black: np.ndarray, ov: Overlaps, beta: float) -> float:
    """Σ over neighbour pairs of ψ for the cube levels `level` (C,)."""
    s_r = level[ov.red_cube] < cnt_red
    s_b = level[ov.black_cube] < cnt_black
    n_r, n_b, n_both = int(s_r.sum()), int(s_b.sum()), int((s_r & s_b).sum())
    return float(n_r + n_b - 2 * n_both) - float(beta) * n_both


def _half_step(level, colour_now, act_cube, act_cnt, oth_cube, oth_cnt, n_cubes, n_levels, beta):
    """Update every cube of one colour to its best of (stay, up, down) given the others."""
    L1 = n_levels + 1  # counts run 0..n_levels
    s_o = (level[oth_cube] < oth_cnt).astype(np.int64)
    idx = (act_cube * L1 + act_cnt.astype(np.int64)) * 2 + s_o
    hist = np.bincount(idx, minlength=n_cubes * L1 * 2).reshape(n_cubes, L1, 2)
    # A pair adds to its active cube's energy at level k only if its active voxel is on
    # (count > k): +1 if the other side is off, 1 − (2 + β) = −(1 + β) if it is on.
    tail = np.cumsum(hist[:, ::-1, :], axis=1)[:, ::-1, :]  # tail[c, l] = Σ_{l' ≥ l}
    energy = tail[:, 1:, 0] - (1.0 + beta) * tail[:, 1:, 1]  # (C, n_levels): level k uses l > k
    cand = np.stack([level, np.minimum(level + 1, n_levels - 1), np.maximum(level - 1, 0)], axis=1)
    e = np.take_along_axis(energy, cand, axis=1)
    best = cand[np.arange(n_cubes), np.argmin(e, axis=1)]  # first minimum: stay, then up, then down
    return np.where(colour_now, best, level)


def adaptive_levels(
    counts: np.ndarray,
    overlaps: Overlaps,
    beta: float,
    iterations: int = ITERATIONS,
    levels: np.ndarray = LEVELS,
    start: np.ndarray | None = None,
) -> AdaptiveResult:
    """Run the red/black iterations on precomputed level counts (see level_counts).

    start: (C,) initial level indices; None starts every cube at levels[0] (τ_C = 0.5).
    """
    levels = np.asarray(levels, dtype=np.float64)
    n_levels = len(levels)
    C = overlaps.colour.shape[0]
    level = np.zeros(C, dtype=np.int64) if start is None else np.asarray(start, dtype=np.int64).copy()
    cnt_red, cnt_black = _pair_counts(counts, overlaps)
    is_red = overlaps.colour == 0
    energies = [total_energy(level, cnt_red, cnt_black, overlaps, beta)]
    for _ in range(int(iterations)):
        before = level
        level = _half_step(level, is_red, overlaps.red_cube, cnt_red, overlaps.black_cube, cnt_black, C, n_levels, beta)
        level = _half_step(level, ~is_red, overlaps.black_cube, cnt_black, overlaps.red_cube, cnt_red, C, n_levels, beta)
        if np.array_equal(before, level):  # a fixed point: later iterations change nothing
            energies += [energies[-1]] * (int(iterations) + 1 - len(energies))
            break
        energies.append(total_energy(level, cnt_red, cnt_black, overlaps, beta))
    return AdaptiveResult(thresholds=levels[level], levels=level, energies=np.array(energies, dtype=np.float64))


def adaptive_threshold(
    probs: np.ndarray,
    passes: np.ndarray,
    voxel_coords: np.ndarray,
    voxel_cube: np.ndarray,
    cube_origins: np.ndarray,
    cube_size: int,
    cube_margin: int,
    beta: float,
    iterations: int = ITERATIONS,
) -> AdaptiveResult:
    """Per-cube thresholds τ_C from scratch.

    probs: (M,) fused probability; passes: (M,) bool the voxel passes ray pooling at γ (all
    True for γ = 0); the rest as in the result cache. A surface voxel of cube c is then
    probs > thresholds[c] & passes.
    """
    ov = overlap_pairs(cube_origins, cube_size, cube_margin, voxel_coords, voxel_cube)
    return adaptive_levels(level_counts(probs, passes), ov, beta, iterations)
