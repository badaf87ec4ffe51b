"""No work where a dark backdrop shows: a silhouette test that skips cubes before the network.

Turntable and studio captures (Middlebury's dino and temple, an object on black velvet, a
render against a dark world) show the object against a dark backdrop. Whatever lies
inside a cube projects, in every view, onto a pixel that shows either it or whatever hides
it, and neither is backdrop. So a cube whose core, seen from one view, falls wholly inside
that view's picture and onto backdrop pixels only holds no surface: the visual hull, one
view at a time, without drawing a silhouette.

Which views can tell: those whose border ring is dark throughout (the 99.9th percentile of
its brightest channel at most DARK_LEVEL) and that show something brighter. A view where the
object crosses the border, a bright or textured background, or a black picture fails that
and carves nothing. In a view that can tell, a pixel is backdrop when its
brightest channel stays within FOREGROUND_MARGIN of the ring's 99.9th percentile; the test
rectangle is the core's projected box grown by GROW_PX pixels, so a surface point next to
the core's faces or blurred into the backdrop still keeps the cube.

numpy only; the pipeline (plan stage) calls `cubes_outside_hull` with the decoded photos.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry.volume import VoxelGrid, cube_margin

DARK_LEVEL = 60
"""Brightest channel (0–255) that the border ring's 99.9th percentile may reach."""
FOREGROUND_MARGIN = 10
"""A pixel brighter than the ring's 99.9th percentile by more than this is not backdrop."""
RING_FRACTION = 0.03
"""Width of the border ring, as a fraction of the picture's shorter side (at least 2 px)."""
GROW_PX = 3
"""Pixels by which each projected core box grows before the test."""
MIN_FOREGROUND = 0.002
"""A view whose non-backdrop pixels are fewer than this share shows no object: it carves nothing."""


@dataclass(frozen=True)
class Backdrop:
    """What one view's border says: whether its backdrop is dark, and the level a
    pixel must pass to be something else."""

    usable: bool
    level: float
    """Brightest channel above which a pixel is not backdrop (meaningful when usable)."""
    ring_median: float
    ring_p999: float


def backdrop_of(image: np.ndarray) -> Backdrop:
    """image (H, W, 3) uint8 → its Backdrop, from the border ring's brightest channel."""
    h, w = image.shape[:2]
    b = max(2, int(RING_FRACTION * min(h, w)))
    bright = image.max(axis=2)
    ring = np.concatenate([bright[:b].ravel(), bright[-b:].ravel(), bright[b:-b, :b].ravel(), bright[b:-b, -b:].ravel()])
    med, p999 = (float(v) for v in np.percentile(ring, [50, 99.9]))
    usable = p999 <= DARK_LEVEL
    level = p999 + FOREGROUND_MARGIN
    if usable and (bright > level).mean() < MIN_FOREGROUND:
        usable = False
    return Backdrop(usable, level, med, p999)


def foreground(image: np.ndarray, backdrop: Backdrop) -> np.ndarray:
    """(H, W) bool: the pixels that are not backdrop."""
    return image.max(axis=2) > backdrop.level


def _core_corners(grid: VoxelGrid, origins: np.ndarray, cube_size: int) -> np.ndarray:
    """(C, 8, 3) world corners of each cube's core (its output voxels' extent)."""
    m = cube_margin(cube_size)
    core = cube_size - 2 * m
    lo = grid.origin + (np.asarray(origins, np.float64) + m - 0.5) * grid.voxel_size
    hi = lo + core * grid.voxel_size
    bits = np.array([[(k >> a) & 1 for a in range(3)] for k in range(8)], bool)
    return np.where(bits[None], hi[:, None], lo[:, None])


def cubes_outside_hull(cameras, images, grid: VoxelGrid, origins: np.ndarray, cube_size: int) -> tuple[np.ndarray, dict]:
    """(C,) bool: the cubes (origins as volume.tile_cubes makes them) whose core some usable
    view sees wholly as backdrop; and what the test found (views used, their levels).

    cameras: the job's Cameras; images: their photos (H, W, 3) uint8 at the cameras' sizes."""
    corners = _core_corners(grid, origins, cube_size).reshape(-1, 3)
    outside = np.zeros(len(origins), bool)
    used = []
    for cam, img in zip(cameras, images):
        bd = backdrop_of(img)
        if not bd.usable:
            continue
        used.append(cam.name)
        fg = foreground(img, bd)
        # Summed-area table: the foreground pixels of any rectangle in four lookups.
        sat = np.zeros((fg.shape[0] + 1, fg.shape[1] + 1), np.int64)
        sat[1:, 1:] = fg.cumsum(0).cumsum(1)
        uv, depth = cam.project(corners)
        uv, depth = uv.reshape(-1, 8, 2), depth.reshape(-1, 8)
        u0 = np.floor(uv[..., 0].min(1)) - GROW_PX
        u1 = np.ceil(uv[..., 0].max(1)) + GROW_PX
        v0 = np.floor(uv[..., 1].min(1)) - GROW_PX
        v1 = np.ceil(uv[..., 1].max(1)) + GROW_PX
        inside = (depth.min(1) > 0) & (u0 >= 0) & (v0 >= 0) & (u1 <= cam.width) & (v1 <= cam.height)
        r = np.stack([np.clip(v0, 0, cam.height), np.clip(u0, 0, cam.width),
                      np.clip(v1, 0, cam.height), np.clip(u1, 0, cam.width)], 1).astype(np.int64)
        n_fg = sat[r[:, 2], r[:, 3]] - sat[r[:, 0], r[:, 3]] - sat[r[:, 2], r[:, 1]] + sat[r[:, 0], r[:, 1]]
        outside |= inside & (n_fg == 0)
    return outside, {"views_used": len(used), "views": len(cameras), "cubes_outside": int(outside.sum())}
