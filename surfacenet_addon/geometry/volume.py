"""The reconstruction volume: a voxel grid and its tiling into overlapping cubes.

Grid convention: `origin` is the centre of voxel (0, 0, 0), which sits half a voxel inside
the box's minimum corner; voxel (i, j, k) has centre origin + (i, j, k) · voxel_size.

Tiling: each cube has s voxels a side and keeps only its core of s − 2m voxels (m the
margin). Cores tile the grid exactly, cubes overlap their neighbours by 2m voxels; the
network's predictions near a cube's faces are poor (it sees no context there), so they are
used only to compare neighbours in the adaptive threshold, never as points.

numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

#: Most voxels a grid may hold: indices are int32 and 2^31 voxels is far past any volume
#: a CPU reconstructs in reasonable time anyway.
MAX_GRID_VOXELS = 2**31 - 1


@dataclass
class VoxelGrid:
    """A regular grid of voxels over an axis-aligned box."""

    origin: np.ndarray
    """(3,) world position of the centre of voxel (0, 0, 0)."""
    voxel_size: float
    """Edge length of a voxel."""
    shape: np.ndarray
    """(3,) number of voxels along x, y, z."""

    @property
    def num_voxels(self) -> int:
        return int(np.prod(self.shape.astype(np.int64)))

    def centers(self, coords: np.ndarray) -> np.ndarray:
        """coords: (..., 3) integer voxel indices → (..., 3) world centres."""
        return self.origin + np.asarray(coords, dtype=np.float64) * self.voxel_size


def make_grid(bbox, voxel_size: float) -> VoxelGrid:
    """bbox: (6,) x0 y0 z0 x1 y1 z1. Rejects empty, inverted or non-finite boxes."""
    bbox = np.asarray(bbox, dtype=np.float64).reshape(6)
    if not np.all(np.isfinite(bbox)):
        raise InputError(f"the volume's box has non-finite corners: {bbox.tolist()}")
    if not (np.isfinite(voxel_size) and voxel_size > 0):
        raise InputError(f"voxel size must be positive, got {voxel_size}")
    lo, hi = bbox[:3], bbox[3:]
    extent = hi - lo
    if np.any(extent <= 0):
        axis = "xyz"[int(np.argmin(extent))]
        raise InputError(
            f"the volume is empty or inverted along {axis}: min {lo.tolist()} max {hi.tolist()}"
        )
    shape = np.maximum(1, np.ceil(extent / voxel_size - 1e-9)).astype(np.int64)
    if np.prod(shape.astype(np.float64)) > MAX_GRID_VOXELS:
        raise InputError(
            f"the grid would have {int(np.prod(shape.astype(np.float64))):,} voxels "
            f"({shape[0]}×{shape[1]}×{shape[2]}); use a larger voxel size or a smaller volume"
        )
    return VoxelGrid(origin=lo + voxel_size / 2, voxel_size=float(voxel_size), shape=shape)


def scaled_box(bbox, scale: float) -> np.ndarray:
    """(6,) box x0 y0 z0 x1 y1 z1 scaled by `scale` about its centre (studies of looser
    volumes: the same object in a box `scale` times as large)."""
    b = np.asarray(bbox, np.float64).reshape(6)
    c, half = (b[:3] + b[3:]) / 2, (b[3:] - b[:3]) / 2 * scale
    return np.concatenate([c - half, c + half])


def cube_margin(cube_size: int) -> int:
    """Voxels dropped at each face of a cube: 3 of 32 and 6 of 64, as the authors did."""
    if cube_size < 8:
        raise InputError(f"cube size must be at least 8, got {cube_size}")
    return max(1, round(cube_size * 3 / 32))


def tile_cubes(grid: VoxelGrid, cube_size: int) -> np.ndarray:
    """Origins (C, 3) int32 (first voxel of each full cube, may be negative) of cubes
    whose cores tile the grid; ordered x-major so neighbours are close in memory."""
    m = cube_margin(cube_size)
    core = cube_size - 2 * m
    counts = np.ceil(grid.shape / core).astype(np.int64)
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in counts], indexing="ij"), -1).reshape(-1, 3)
    return (idx * core - m).astype(np.int32)


def cube_grid_index(cube_origins: np.ndarray, cube_size: int) -> np.ndarray:
    """(C, 3) cube origins → (C, 3) integer position of each cube in the tiling."""
    m = cube_margin(cube_size)
    core = cube_size - 2 * m
    return (np.asarray(cube_origins) + m) // core


def core_mask(cube_origin: np.ndarray, cube_size: int, grid_shape: np.ndarray) -> np.ndarray:
    """(s, s, s) bool: the voxels of the cube that are in its core and inside the grid."""
    m = cube_margin(cube_size)
    s = cube_size
    local = np.arange(s)
    masks = []
    for axis in range(3):
        g = cube_origin[axis] + local
        masks.append((local >= m) & (local < s - m) & (g >= 0) & (g < grid_shape[axis]))
    return masks[0][:, None, None] & masks[1][None, :, None] & masks[2][None, None, :]


def volume_samples(bbox: np.ndarray, n: int = 7) -> np.ndarray:
    """(n³, 3) points on a regular grid spanning the box, corners included."""
    axes = [np.linspace(bbox[i], bbox[i + 3], n) for i in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def cameras_seeing(bbox: np.ndarray, cameras) -> list[str]:
    """Names of the cameras (camera.Camera) in whose image some part of the box lies, sampled
    on volume_samples' grid. The one test of "does this camera see the volume": the Blender
    layer leaves the other cameras out before a run (operators/scene_reader.py), and the
    pipeline refuses a job that still has one (cube_plan.plan_cubes)."""
    pts = volume_samples(bbox)
    names = []
    for cam in cameras:
        uv, depth = cam.project(pts)
        inside = (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] <= cam.height)
        if inside.any():
            names.append(cam.name)
    return names
