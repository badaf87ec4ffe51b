"""View pairs from a first reconstruction's visibility (the visibility pass).

The view-pair rules choose a cube's pairs before anything is known about its surface, so a
pair may include a view that sees the cube but not its surface (the far side of an object
in the same cube, or an occluder in front). Once a first pass has put points in the cube,
each view can be tested: a point is visible in a view when it lies no more than
DEPTH_TOLERANCE_VOX voxels behind the nearest first-pass point on its pixel. A second pass
then chooses the cube's pairs with the geometric rule (geometric.select_pairs) on these
visible fractions instead of the fraction of the cube inside the image, and fuses them with
the plain mean.

Measured on the Cycles validation scenes (docs/MODEL_CARD.md): F@1 voxel 0.578 → 0.66, the
objects' surface within a voxel 31 % → 44 %, for a second network pass.

numpy and OpenCV (a 3×3 minimum filter).
"""
from __future__ import annotations

from itertools import product

import cv2
import numpy as np

from ..geometry.camera import pixel_ids
from .geometric import PairRule, pair_angles, select_pairs
from ..geometry.volume import cube_margin

#: Depth slack of the visibility test, in voxels: first-pass surfaces are a voxel or two thick.
DEPTH_TOLERANCE_VOX = 2.0
#: First-pass points a cube needs before its visibility is trusted.
MIN_POINTS = 20


def _pixels(camera, points: np.ndarray):
    """Linear pixel id v·W + u of points in camera (−1 behind it or outside the image) and
    their depth along its +z."""
    ids = pixel_ids(points, camera.K, camera.R, camera.t, camera.width, camera.height)
    r = camera.R[2]  # element-wise, as pixel_ids: no BLAS threads beside the network's
    depth = points[:, 0] * r[0] + points[:, 1] * r[1] + points[:, 2] * r[2] + camera.t[2]
    return ids, depth


def splat_depth(camera, points: np.ndarray, pixels=None) -> np.ndarray:
    """(H, W) depth of the nearest point on each pixel, spread to the 3×3 neighbours (the
    points are about a voxel apart, which can leave pixels between them); inf where none.
    pixels: _pixels(camera, points) if the caller has it already."""
    ids, z = pixels if pixels is not None else _pixels(camera, np.asarray(points, np.float64))
    H, W = camera.height, camera.width
    depth = np.full(H * W, np.inf)
    ok = ids >= 0
    np.minimum.at(depth, ids[ok], z[ok])
    # The 3×3 minimum is an erosion; outside the image counts as empty (inf).
    return cv2.erode(depth.reshape(H, W), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT,
                     borderValue=float("inf"))


def visible_fractions(cameras, points: np.ndarray, grid, origins: np.ndarray, s: int,
                      tol_vox: float = DEPTH_TOLERANCE_VOX) -> tuple[np.ndarray, np.ndarray]:
    """For each cube and view, the fraction of the cube's points that the view sees.

    points: (N, 3) first-pass surface points; grid: volume.VoxelGrid; origins: (C, 3) cube
    origins (voxel index) with cubes of s voxels. Returns visible (C, V) float64 and
    counts (C,) the points in each cube (0: visible is 0 for every view).
    """
    points = np.asarray(points, np.float64).reshape(-1, 3)
    C, V = len(origins), len(cameras)
    visible = np.zeros((C, V))
    owner, rows = cube_memberships(points, grid, origins, s)
    counts = np.bincount(owner, minlength=C).astype(np.int64)
    if not counts.any():
        return visible, counts
    for v, cam in enumerate(cameras):
        ids, z = px = _pixels(cam, points)
        depth = splat_depth(cam, points, px).reshape(-1)
        ok = ids >= 0
        seen = np.zeros(len(points), bool)
        seen[ok] = z[ok] <= depth[ids[ok]] + tol_vox * grid.voxel_size
        visible[:, v] = np.bincount(owner, weights=seen[rows], minlength=C) / np.maximum(counts, 1)
    return visible, counts


def cube_memberships(points: np.ndarray, grid, origins: np.ndarray, s: int) -> tuple[np.ndarray, np.ndarray]:
    """Every (cube, point) pair where the point's voxel lies in the cube (whole cube, margins
    included: neighbouring cubes overlap, so a point can belong to several), as owner (M,)
    cube and rows (M,) point indices, cube after cube and points ascending within a cube."""
    vox = np.floor((np.asarray(points) - grid.origin) / grid.voxel_size + 0.5).astype(np.int64)
    origins = np.asarray(origins, np.int64).reshape(-1, 3)
    core = s - 2 * cube_margin(s)
    low = origins.min(0) if len(origins) else np.zeros(3, np.int64)
    if len(origins) == 0 or len(vox) == 0 or np.any((origins - low) % core):
        return _memberships_by_cube(vox, origins, s)
    # The pipeline's cubes lie on a lattice of stride `core` (volume.tile_cubes): each voxel
    # falls in the cube of its lattice cell and the ones just before it on each axis.
    cell = (origins - low) // core
    lut = np.full(cell.max(0) + 1, -1, np.int64)
    lut[tuple(cell.T)] = np.arange(len(origins))
    base = (vox - low) // core
    reach = -(-s // core) - 1  # earlier cells whose cube can still reach a voxel
    owners, rows = [], []
    for back in product(range(reach + 1), repeat=3):
        c = base - np.asarray(back)
        o = low + c * core
        ok = np.all((c >= 0) & (c < lut.shape) & (vox >= o) & (vox < o + s), axis=1)
        idx = np.flatnonzero(ok)
        cube = lut[tuple(c[idx].T)]
        owners.append(cube[cube >= 0])
        rows.append(idx[cube >= 0])
    owner, rows = np.concatenate(owners), np.concatenate(rows)
    order = np.lexsort((rows, owner))
    return owner[order], rows[order]


def _memberships_by_cube(vox: np.ndarray, origins: np.ndarray, s: int) -> tuple[np.ndarray, np.ndarray]:
    """cube_memberships for cubes anywhere (not on a lattice), one cube at a time."""
    order = np.argsort(vox[:, 0], kind="stable")
    xs = vox[order, 0]
    out = []
    for o in origins:
        a, b = np.searchsorted(xs, o[0]), np.searchsorted(xs, o[0] + s)
        idx = order[a:b]
        rel = vox[idx, 1:] - o[1:]
        out.append(np.sort(idx[np.all((rel >= 0) & (rel < s), axis=1)]))
    owner = np.repeat(np.arange(len(origins)), [len(m) for m in out])
    return owner.astype(np.int64), (np.concatenate(out) if out else np.zeros(0, np.int64)).astype(np.int64)


def cube_members(points: np.ndarray, grid, origins: np.ndarray, s: int) -> list:
    """For each cube, the indices of the points whose voxel lies in it (cube_memberships
    split by cube)."""
    owner, rows = cube_memberships(points, grid, origins, s)
    return np.split(rows, np.searchsorted(owner, np.arange(1, len(np.asarray(origins).reshape(-1, 3)))))


def visibility_pairs(cameras, points: np.ndarray, grid, origins: np.ndarray, s: int, nv: int,
                     rule: PairRule = PairRule(), min_points: int = MIN_POINTS):
    """Pairs chosen among the views that see each cube's first-pass points.

    Returns pairs (C, nv, 2) int16 (−1 padding), weights (C, nv) float32 (1 per pair),
    repaired (C,) bool: the cubes with at least min_points points and a pair found (the
    others' rows are padding, for the caller to fill from its own rule), and counts (C,) the
    points in each cube.
    """
    visible, counts = visible_fractions(cameras, points, grid, origins, s)
    centers = grid.origin + (np.asarray(origins) + (s - 1) / 2) * grid.voxel_size
    angles = pair_angles(centers, np.stack([c.center for c in cameras]))
    pairs, weights, _ = select_pairs(visible, angles, nv, rule)
    repaired = (counts >= min_points) & (weights.sum(1) > 0)
    pairs[~repaired] = -1
    weights[~repaired] = 0
    return pairs.astype(np.int16), weights.astype(np.float32), repaired, counts
