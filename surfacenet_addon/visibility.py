"""View pairs from a first reconstruction's visibility (the visibility pass).

The view-pair rules choose a cube's pairs before anything is known about its surface, so a
pair may include a view that sees the cube but not its surface (the far side of an object
in the same cube, or an occluder in front). Once a first pass has put points in the cube,
each view can be tested: a point is visible in a view when it lies no more than
DEPTH_TOLERANCE_VOX voxels behind the nearest first-pass point on its pixel. A second pass
then chooses the cube's pairs with the geometric rule (view_pairs.select_pairs) on these
visible fractions instead of the fraction of the cube inside the image, and fuses them with
the plain mean.

Measured on the Cycles validation scenes (docs/MODEL_CARD.md): F@1 voxel 0.578 → 0.66, the
objects' surface within a voxel 31 % → 44 %, for a second network pass.

numpy only.
"""
from __future__ import annotations

import numpy as np

from .view_pairs import PairRule, pair_angles, select_pairs

#: Depth slack of the visibility test, in voxels: first-pass surfaces are a voxel or two thick.
DEPTH_TOLERANCE_VOX = 2.0
#: First-pass points a cube needs before its visibility is trusted.
MIN_POINTS = 20


def _pixels(camera, points: np.ndarray):
    """Pixel (u, v), depth z and in-image mask of points in camera."""
    uv, z = camera.project(points)
    u, v = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
    ok = (z > 0) & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    return u, v, z, ok


def splat_depth(camera, points: np.ndarray, pixels=None) -> np.ndarray:
    """(H, W) depth of the nearest point on each pixel, spread to the 3×3 neighbours (the
    points are about a voxel apart, which can leave pixels between them); inf where none.
    pixels: _pixels(camera, points) if the caller has it already."""
    u, v, z, ok = pixels if pixels is not None else _pixels(camera, points)
    H, W = camera.height, camera.width
    depth = np.full((H + 2, W + 2), np.inf)
    np.minimum.at(depth, (v[ok] + 1, u[ok] + 1), z[ok])
    out = depth[1:-1, 1:-1].copy()
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            np.minimum(out, depth[dy : dy + H, dx : dx + W], out=out)
    return out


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
    members = cube_members(points, grid, origins, s)
    counts = np.array([len(m) for m in members], np.int64)
    if not counts.any():
        return visible, counts
    rows = np.concatenate(members)  # (cube, point) memberships, cube after cube
    owner = np.repeat(np.arange(C), counts)
    for v, cam in enumerate(cameras):
        px = _pixels(cam, points)
        depth = splat_depth(cam, points, px)
        u, w, z, ok = px
        seen = np.zeros(len(points), bool)
        seen[ok] = z[ok] <= depth[w[ok], u[ok]] + tol_vox * grid.voxel_size
        visible[:, v] = np.bincount(owner, weights=seen[rows], minlength=C) / np.maximum(counts, 1)
    return visible, counts


def cube_members(points: np.ndarray, grid, origins: np.ndarray, s: int) -> list:
    """For each cube, the indices of the points whose voxel lies in it (whole cube, margins
    included: neighbouring cubes overlap, so a point can belong to several)."""
    vox = np.floor((points - grid.origin) / grid.voxel_size + 0.5).astype(np.int64)
    order = np.argsort(vox[:, 0], kind="stable")
    xs = vox[order, 0]
    out = []
    for o in np.asarray(origins, np.int64):
        a, b = np.searchsorted(xs, o[0]), np.searchsorted(xs, o[0] + s)
        idx = order[a:b]
        rel = vox[idx, 1:] - o[1:]
        out.append(idx[np.all((rel >= 0) & (rel < s), axis=1)])
    return out


def visibility_pairs(cameras, points: np.ndarray, grid, origins: np.ndarray, s: int, nv: int,
                     rule: PairRule = PairRule(), min_points: int = MIN_POINTS):
    """Pairs chosen among the views that see each cube's first-pass points.

    Returns pairs (C, nv, 2) int16 (−1 padding), weights (C, nv) float32 (1 per pair) and
    repaired (C,) bool: the cubes with at least min_points points and a pair found; the
    others' rows are padding, for the caller to fill from its own rule.
    """
    visible, counts = visible_fractions(cameras, points, grid, origins, s)
    centers = grid.origin + (np.asarray(origins) + (s - 1) / 2) * grid.voxel_size
    angles = pair_angles(centers, np.stack([c.center for c in cameras]))
    pairs, weights, _ = select_pairs(visible, angles, nv, rule)
    repaired = (counts >= min_points) & (weights.sum(1) > 0)
    pairs[~repaired] = -1
    weights[~repaired] = 0
    return pairs.astype(np.int16), weights.astype(np.float32), repaired
