"""No work on empty space: a coarse run of SurfaceNet finds the cubes that can hold surface.

Most of a reconstruction volume is air, and a full run spends the network on every cube a
view pair sees. The coarse pass runs the same pipeline once on a grid `factor` times coarser
(1/factor³ of the cubes, at `factor` times the voxel footprint, which the network was trained
on up to 5 px; the photos are shrunk beyond that), takes every candidate voxel whose fused
probability reaches `threshold` (well below τ: a cube is skipped only when the coarse network
saw nothing there at all), and the fine run keeps only the cubes whose core, grown by `pad`
fine voxels, holds such a voxel. The pad covers the coarse voxel's extent (factor fine
voxels) and the network's band around the surface.

numpy only (the cube selection); the coarse run itself goes through pipeline.py.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .extraction.fusion import fuse
from .io.result_cache import ResultCache
from .geometry.volume import VoxelGrid, cube_grid_index, cube_margin


@dataclass(frozen=True)
class CoarsePass:
    """How the coarse pass runs and what it keeps."""

    factor: int = 2
    """Coarse voxel = factor × the job's voxel (1/factor³ of the cubes)."""
    threshold: float = 0.5
    """Fused probability a coarse candidate voxel needs to mark its neighbourhood occupied."""
    pad: float = 5.0
    """Fine voxels around each fine cube's core in which a coarse voxel keeps the cube."""
    nv: int = 3
    """View pairs per coarse cube (fewer than the fine run's N_v: it only has to find surface)."""


def occupied_points(cache: ResultCache, nv: int, threshold: float) -> np.ndarray:
    """(N, 3) world centres of the cache's core candidate voxels whose fused probability over
    the first nv pairs is at least threshold."""
    if len(cache.voxel_coords) == 0:
        return np.zeros((0, 3))
    p = fuse(cache.voxel_pair_probs, cache.cube_pair_weights, nv, cache.voxel_cube)
    keep = (p >= threshold) & cache.voxel_core
    return cache.origin + cache.voxel_coords[keep].astype(np.float64) * cache.voxel_size


def cubes_near_points(grid: VoxelGrid, origins: np.ndarray, cube_size: int, points: np.ndarray, pad: float) -> np.ndarray:
    """(C,) bool: the cubes (origins (C, 3), as volume.tile_cubes makes them) whose core grown
    by pad voxels on every side holds at least one of points (N, 3) (world units).

    Cores tile the grid on a lattice of core = s − 2m voxels, core k spanning voxel indices
    [k·core, (k+1)·core). With pad < core a point touches at most two cores per axis, so each
    point marks at most 8 lattice cells."""
    m = cube_margin(cube_size)
    core = cube_size - 2 * m
    if not 0 <= pad < core:
        raise ValueError(f"pad must be in [0, {core}) voxels, got {pad}")
    origins = np.asarray(origins)
    if len(points) == 0 or len(origins) == 0:
        return np.zeros(len(origins), bool)
    # Continuous voxel index of each point: voxel i's centre is at index i, its extent [i - ½, i + ½).
    v = (np.asarray(points, np.float64) - grid.origin) / grid.voxel_size + 0.5
    lo = np.floor((v - pad) / core).astype(np.int64)
    hi = np.floor((v + pad) / core).astype(np.int64)
    cells = cube_grid_index(origins.astype(np.int64), cube_size)
    span = cells.max(0) + 2
    base = cells.min(0) - 1

    def key(c):
        c = np.clip(c - base, 0, span - base)
        return (c[:, 0] * (span[1] - base[1] + 1) + c[:, 1]) * (span[2] - base[2] + 1) + c[:, 2]

    marked = []
    for dx in (lo[:, 0], hi[:, 0]):
        for dy in (lo[:, 1], hi[:, 1]):
            for dz in (lo[:, 2], hi[:, 2]):
                marked.append(key(np.stack([dx, dy, dz], 1)))
    return np.isin(key(cells), np.unique(np.concatenate(marked)))
