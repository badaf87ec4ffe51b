"""Sub-voxel point positions: each surface voxel moves to the probability-weighted centre of
its 3×3×3 neighbourhood.

SurfaceNet's band of high probability around a surface is two to three voxels thick, and
ray pooling keeps one voxel of it per ray, not always the middle one. Weighting the
neighbourhood by the fused probability pulls each kept voxel across the band's thickness
towards its centre; along the surface the band is flat, so the pull there is small. Points
then lie off the voxel lattice by less than one voxel in each axis.

A voxel's neighbours are taken from the same cube's prediction (its own rows), so the centre
is computed from one set of view pairs. The cube margin (≥ 1 voxel) holds every neighbour of
a core voxel. Rows below the cache's floor count as probability 0.

numpy only: Blender's Python imports this module too.
"""
from __future__ import annotations

import numpy as np

#: Cubes handled per dense block: (s + 2)³ float32 and three window sums each, ~40 MB at s = 32.
BLOCK_CUBES = 64


def _sum3(a: np.ndarray, axis: int) -> np.ndarray:
    """Sum of three neighbours along `axis` (the array shrinks by 2 there)."""
    n = a.shape[axis]

    def part(lo: int) -> np.ndarray:
        idx = [slice(None)] * a.ndim
        idx[axis] = slice(lo, lo + n - 2)
        return a[tuple(idx)]

    return part(0) + part(1) + part(2)


def centroid_offsets(
    voxel_coords: np.ndarray,
    voxel_cube: np.ndarray,
    cube_origins: np.ndarray,
    cube_size: int,
    probs: np.ndarray,
    rows: np.ndarray | None = None,
) -> np.ndarray:
    """Offset, in voxels, from each voxel to the probability-weighted mean of its 3×3×3
    neighbourhood within its own cube.

    voxel_coords: (M, 3) global voxel index of each row; voxel_cube: (M,) its cube;
    cube_origins: (C, 3) each cube's first voxel; probs: (M,) fused probability per row.
    rows: the rows to return offsets for (default: all). Returns (len(rows), 3) float32 in
    [−1, 1]; a row whose neighbourhood sums to 0 gets (0, 0, 0).
    """
    voxel_cube = np.asarray(voxel_cube)
    rows = np.arange(len(voxel_cube)) if rows is None else np.asarray(rows, dtype=np.int64)
    out = np.zeros((len(rows), 3), np.float32)
    if len(rows) == 0:
        return out
    s = int(cube_size)
    # Only the cubes that own a requested row are filled; every row of such a cube is a
    # potential neighbour.
    wanted_cubes = np.unique(voxel_cube[rows])
    order = np.argsort(voxel_cube, kind="stable")
    sorted_cube = voxel_cube[order]
    row_order = np.argsort(voxel_cube[rows], kind="stable")
    sorted_row_cube = voxel_cube[rows][row_order]
    for a in range(0, len(wanted_cubes), BLOCK_CUBES):
        block = wanted_cubes[a : a + BLOCK_CUBES]
        slot = np.full(int(block[-1]) + 1, -1, np.int64)
        slot[block] = np.arange(len(block))
        # Every row of the block's cubes, scattered into a zero-padded dense grid per cube.
        src = order[np.searchsorted(sorted_cube, block[0]) : np.searchsorted(sorted_cube, block[-1], "right")]
        src = src[slot[voxel_cube[src]] >= 0]
        dense = np.zeros((len(block), s + 2, s + 2, s + 2), np.float32)
        b = slot[voxel_cube[src]]
        loc = voxel_coords[src] - cube_origins[voxel_cube[src]] + 1
        dense[b, loc[:, 0], loc[:, 1], loc[:, 2]] = probs[src]
        # Window sums are separable: with A the 3-sum of p over y and z, the window's Σp at
        # x is A[x − 1] + A[x] + A[x + 1] and its Σp·dx is A[x + 1] − A[x − 1]; B (sums over
        # x and z) gives Σp·dy, C (over x and y) Σp·dz. Only the requested voxels are read.
        z3 = _sum3(dense, 3)
        A = _sum3(z3, 2)  # (b, s + 2, s, s): padded along x only
        B = _sum3(z3, 1)  # (b, s, s + 2, s)
        del z3
        C = _sum3(_sum3(dense, 2), 1)  # (b, s, s, s + 2)
        del dense
        # The requested rows of this block (all its cubes are wanted ones), at their voxel.
        pos = row_order[np.searchsorted(sorted_row_cube, block[0]) : np.searchsorted(sorted_row_cube, block[-1], "right")]
        q = rows[pos]
        bq = slot[voxel_cube[q]]
        x, y, z = (voxel_coords[q] - cube_origins[voxel_cube[q]]).T
        a_lo, a_hi = A[bq, x, y, z], A[bq, x + 2, y, z]
        tot = a_lo + A[bq, x + 1, y, z] + a_hi
        ok = tot > 0
        inv = 1.0 / tot[ok]
        out[pos[ok], 0] = (a_hi - a_lo)[ok] * inv
        out[pos[ok], 1] = (B[bq, x, y + 2, z] - B[bq, x, y, z])[ok] * inv
        out[pos[ok], 2] = (C[bq, x, y, z + 2] - C[bq, x, y, z])[ok] * inv
    return out
