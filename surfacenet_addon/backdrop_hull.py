"""No work where a plain backdrop shows: a silhouette test that skips cubes before the network.

Turntable and studio captures (Middlebury's dino and temple, an object on black velvet) and
renders of an object against Blender's world colour show the object against a backdrop that
is dark, or one flat colour. Whatever lies
inside a cube projects, in every view, onto a pixel that shows either it or whatever hides
it, and neither is backdrop. So a block of space that one view sees wholly inside its
picture and on backdrop pixels only holds no surface, a cube whose core is tiled by such
blocks (each cleared by any view) holds none, and neither does a voxel that one view shows
on the backdrop: the visual hull, one view at a time, without drawing a silhouette. The
pipeline skips such cubes before the network and drops such candidate voxels before they
reach the cache, so that the floaters the network finds in a black, textureless backdrop
(photo-consistent everywhere) never become points.

Which views can tell: those whose border ring is dark throughout (the 99.9th percentile of
its brightest channel at most DARK_LEVEL), or one flat colour throughout (each channel's
0.1st to 99.9th percentile within FLAT_SPREAD levels: a render's world colour, which is
noise-free; a photographed wall or sweep has more shading and grain than that), and that
show something else. A view where the object crosses the border, a textured or shaded
background (a ground, a room), or a picture of nothing fails that and carves nothing. In a
view with a dark ring, a pixel is backdrop when its brightest channel stays within
FOREGROUND_MARGIN of the ring's 99.9th percentile; with a flat ring, when every channel stays
within FOREGROUND_MARGIN of the ring's range. The foreground is grown by GROW_PX pixels
before a block's projected box is tested, so a surface point next to a block's faces or
blurred into the backdrop still keeps the cube.

A photo with an alpha channel that leaves part of the picture transparent (a Blender render
with Film > Transparent, a masked photo, NeRF's synthetic sets) says the same exactly: its
backdrop is where alpha is (nearly) zero, whatever the colour there and wherever the
object lies in the picture, so such a view needs no dark border.

numpy only; the pipeline (plan stage) calls `cubes_outside_hull` with the decoded photos.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry.camera import pixel_ids
from .geometry.volume import VoxelGrid, cube_margin

DARK_LEVEL = 60
"""Brightest channel (0–255) that the border ring's 99.9th percentile may reach."""
FOREGROUND_MARGIN = 10
"""A pixel brighter than the ring's 99.9th percentile by more than this (dark ring), or with a
channel this far outside the ring's range (flat ring), is not backdrop."""
FLAT_SPREAD = 6
"""Levels (0–255) that each channel of a flat ring may span, 0.1st to 99.9th percentile."""
RING_FRACTION = 0.03
"""Width of the border ring, as a fraction of the picture's shorter side (at least 2 px)."""
GROW_PX = 3
"""Pixels by which each view's foreground grows before a block's projected box is tested."""
MIN_FOREGROUND = 0.002
"""A view whose non-backdrop pixels are fewer than this share shows no object: it carves nothing."""
ALPHA_LEVEL = 16
"""Alpha (0–255) from which a pixel is object: only the nearly transparent is backdrop, so the
soft edge of an anti-aliased or blurred silhouette stays object."""


@dataclass(frozen=True)
class Backdrop:
    """What one view's border says: what kind of backdrop it shows, and how a pixel tells
    itself from it."""

    kind: str
    """"dark", "flat" or "none" (the view cannot tell backdrop from the rest)."""
    level: float
    """dark: brightest channel above which a pixel is not backdrop."""
    low: tuple = (0, 0, 0)
    high: tuple = (255, 255, 255)
    """flat: per channel, the values outside which a pixel is not backdrop."""

    @property
    def usable(self) -> bool:
        return self.kind != "none"


def _ring(image: np.ndarray) -> np.ndarray:
    """(N, C) the pixels of the picture's border ring (RING_FRACTION of its shorter side)."""
    h, w, c = image.shape
    b = max(2, int(RING_FRACTION * min(h, w)))
    return np.concatenate([part.reshape(-1, c) for part in (image[:b], image[-b:], image[b:-b, :b], image[b:-b, -b:])])


def backdrop_of(image: np.ndarray) -> Backdrop:
    """image (H, W, 3) uint8 → its Backdrop, from the border ring: one flat colour (each
    channel's spread), else dark (its brightest channel), else none."""
    ring = _ring(image).astype(np.float32)
    p999 = float(np.percentile(ring.max(axis=1), 99.9))
    lo, hi = np.percentile(ring, [0.1, 99.9], axis=0)
    if (hi - lo).max() <= FLAT_SPREAD:
        # flat before dark: a dark world's flat colour tells a darker shadow on the object
        # from itself, where the dark rule would carve it
        bd = Backdrop("flat", p999, tuple(float(v) - FOREGROUND_MARGIN for v in lo),
                      tuple(float(v) + FOREGROUND_MARGIN for v in hi))
    elif p999 <= DARK_LEVEL:
        bd = Backdrop("dark", p999 + FOREGROUND_MARGIN)
    else:
        return Backdrop("none", p999)
    if foreground(image, bd).mean() < MIN_FOREGROUND:  # nothing but backdrop in view
        return Backdrop("none", p999)
    return bd


def foreground(image: np.ndarray, backdrop: Backdrop) -> np.ndarray:
    """(H, W) bool: the pixels that are not backdrop."""
    if backdrop.kind == "flat":
        return ((image < np.array(backdrop.low)) | (image > np.array(backdrop.high))).any(axis=2)
    return image.max(axis=2) > backdrop.level


def silhouette_in_alpha(alpha: np.ndarray) -> np.ndarray | None:
    """(H, W) uint8 alpha → (H, W) bool, where it shows the object; None when it tells
    nothing: no transparent backdrop (an opaque picture saved with alpha) or no object."""
    fg = alpha >= ALPHA_LEVEL
    share = fg.mean()
    if share < MIN_FOREGROUND or share > 1.0 - MIN_FOREGROUND:
        return None
    return fg


def _summed_area(mask: np.ndarray) -> np.ndarray:
    """(H + 1, W + 1) int64: sat[i, j] = mask[:i, :j].sum()."""
    sat = np.zeros((mask.shape[0] + 1, mask.shape[1] + 1), np.int64)
    sat[1:, 1:] = mask.cumsum(0).cumsum(1)
    return sat


def _box_count(sat: np.ndarray, v0, u0, v1, u1):
    """Pixels set in rows [v0, v1) × columns [u0, u1) (arrays of int64, clipped to the picture)."""
    return sat[v1, u1] - sat[v0, u1] - sat[v1, u0] + sat[v0, u0]


def grow(mask: np.ndarray, r: int) -> np.ndarray:
    """(H, W) bool: set where mask is set within r pixels (a (2r + 1)² square), as two
    passes of shifted ORs (rows, then columns): no array wider than a bool picture."""
    rows = mask.copy()
    for d in range(1, r + 1):
        rows[d:] |= mask[:-d]
        rows[:-d] |= mask[d:]
    out = rows.copy()
    for d in range(1, r + 1):
        out[:, d:] |= rows[:, :-d]
        out[:, :-d] |= rows[:, d:]
    return out


@dataclass
class BackdropViews:
    """The views that can tell backdrop from the rest, each with where its photo shows
    anything but backdrop (grown by GROW_PX)."""

    cameras: list
    """Those views' cameras, at their photos' sizes."""
    seen: list
    """(H, W) bool per view: not backdrop, or within GROW_PX of something that is not."""
    views: int
    """Views of the job, usable or not."""
    from_alpha: int = 0
    """How many of the usable views were told by their photo's alpha, not by their colours."""
    flat: int = 0
    """How many were told by a flat-coloured (not dark) backdrop."""

    def on_backdrop(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points → (N,) bool: some view shows the point on its backdrop."""
        # Called for every batch of candidates: element-wise projection (pixel_ids), not a BLAS
        # matmul per view, whose threads spin against the network's (the dino's rays stage,
        # which this dominates: 2.3 → 1.3 s at two threads).
        out = np.zeros(len(points), bool)
        for cam, seen in zip(self.cameras, self.seen):
            ids = pixel_ids(points, cam.K, cam.R, cam.t, cam.width, cam.height)
            ok = ids >= 0
            out[ok] |= ~seen.reshape(-1)[ids[ok]]
        return out


def backdrop_views(cameras, images) -> BackdropViews | None:
    """The job's cameras and their photos at the cameras' sizes, (H, W, 3) uint8 or (H, W, 4)
    with alpha last (any iterable: a generator keeps one photo in memory at a time) → the
    views with a transparent, dark or flat-coloured backdrop, or None when no view has one. A
    photo's alpha decides where it has transparent pixels; elsewhere its colours do."""
    cams, seen, from_alpha, flat = [], [], 0, 0
    for cam, img in zip(cameras, images):
        fg = silhouette_in_alpha(img[..., 3]) if img.shape[2] == 4 else None
        from_alpha += fg is not None
        if fg is None:
            bd = backdrop_of(img[..., :3])
            fg = foreground(img[..., :3], bd) if bd.usable else None
            flat += bd.kind == "flat"
        if fg is not None:
            cams.append(cam)
            seen.append(grow(fg, GROW_PX))
    return BackdropViews(cams, seen, len(cameras), from_alpha, flat) if cams else None


SPLITS = 4
"""Each cube's core is tested as SPLITS³ blocks, each of which any one view may clear."""
CHUNK = 256
"""Cubes whose blocks are projected at a time."""


def _block_corners(grid: VoxelGrid, origins: np.ndarray, cube_size: int, splits: int) -> np.ndarray:
    """(C, splits³, 8, 3) world corners of the blocks that tile each cube's core (its output
    voxels' extent) in splits × splits × splits."""
    m = cube_margin(cube_size)
    core = cube_size - 2 * m
    lo = grid.origin + (np.asarray(origins, np.float64) + m - 0.5) * grid.voxel_size  # (C, 3)
    step = core * grid.voxel_size / splits
    ijk = np.stack(np.meshgrid(*[np.arange(splits)] * 3, indexing="ij"), -1).reshape(-1, 3)  # (B, 3)
    bits = np.array([[(k >> a) & 1 for a in range(3)] for k in range(8)])  # (8, 3)
    return lo[:, None, None] + (ijk[None, :, None] + bits[None, None]) * step


def cubes_outside_hull(views: BackdropViews, grid: VoxelGrid, origins: np.ndarray, cube_size: int,
                       splits: int = SPLITS) -> np.ndarray:
    """(C,) bool: the cubes (origins as volume.tile_cubes makes them) whose core holds no
    surface by the views' backdrops: every one of its splits³ blocks is seen by some view
    wholly inside its picture and on its backdrop (each block by a view of its own, so that a
    cube that no view frames whole is still cleared by views that frame its parts)."""
    origins = np.asarray(origins)
    sats = [_summed_area(seen) for seen in views.seen]
    outside = np.zeros(len(origins), bool)
    for a in range(0, len(origins), CHUNK):  # a few MB of corners at a time, whatever the volume
        corners = _block_corners(grid, origins[a : a + CHUNK], cube_size, splits)
        n, n_blocks = corners.shape[:2]
        corners = corners.reshape(-1, 3)
        cleared = np.zeros(n * n_blocks, bool)
        for cam, sat in zip(views.cameras, sats):
            uv, depth = cam.project(corners)
            uv, depth = uv.reshape(-1, 8, 2), depth.reshape(-1, 8)
            u0, u1 = np.floor(uv[..., 0].min(1)), np.ceil(uv[..., 0].max(1))
            v0, v1 = np.floor(uv[..., 1].min(1)), np.ceil(uv[..., 1].max(1))
            inside = (depth.min(1) > 0) & (u0 >= 0) & (v0 >= 0) & (u1 <= cam.width) & (v1 <= cam.height)
            box = [np.clip(x, 0, lim).astype(np.int64) for x, lim in ((v0, cam.height), (u0, cam.width),
                                                                      (v1, cam.height), (u1, cam.width))]
            cleared |= inside & (_box_count(sat, *box) == 0)
        outside[a : a + CHUNK] = cleared.reshape(n, n_blocks).all(1)
    return outside
