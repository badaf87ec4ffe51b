"""What a reconstruction will cost, before running it (pure Python, no bpy).

The panel shows these numbers under the voxel and cube size, and the Reconstruct operator
refuses a grid beyond MAX_VOXELS. The figures are rough: the backend rejects most cubes of
empty space early, so the time is an upper bound for a scene that fills its volume.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..surfacenet_addon import run_estimate

#: Largest grid accepted: voxel indices and pixel indices are int32 in the result cache.
MAX_VOXELS = 2**31 - 1
#: Rough backend baseline: interpreter, torch and the network's weights.
BASE_BYTES = 600 * 2**20


def cube_margin(cube_size: int) -> int:
    """m: neighbouring cubes overlap by 2m voxels (3 for s = 32, 6 for s = 64)."""
    return max(1, (3 * cube_size) // 32)


def grid_shape(extent: tuple[float, float, float], voxel_size: float) -> tuple[int, int, int]:
    """Voxels along x, y, z covering a box of the given edge lengths."""
    return tuple(max(1, math.ceil(e / voxel_size - 1e-9)) for e in extent)  # type: ignore[return-value]


@dataclass
class Estimate:
    """The size and cost of one reconstruction."""

    grid: tuple[int, int, int]
    """Voxels along x, y, z."""
    voxels: int
    """Total voxels of the grid."""
    cubes: int
    """Cubes of s³ voxels that tile the grid (cores of s − 2m voxels)."""
    seconds: float
    """Upper bound on the network time, every cube with n_pairs pairs."""
    bytes: int
    """Rough peak memory of the backend."""

    @property
    def too_large(self) -> bool:
        return self.voxels > MAX_VOXELS


def estimate(extent, voxel_size: float, cube_size: int = 32, n_pairs: int = 5, n_views: int = 0,
             image_pixels: int = 0, device: str = "cpu") -> Estimate:
    """extent: (3,) box edge lengths; n_pairs: view pairs run per cube (≥ N_v).

    n_views and image_pixels (pixels of one image) add the images' memory.
    """
    if voxel_size <= 0:
        raise ValueError("voxel size must be positive")
    grid = grid_shape(tuple(float(e) for e in extent), voxel_size)
    voxels = grid[0] * grid[1] * grid[2]
    core = cube_size - 2 * cube_margin(cube_size)
    cubes = 1
    for n in grid:
        cubes *= math.ceil(n / core)
    # Per cube and pair for this machine's CPU (AVX2 fp32 or AMX bf16) or a GPU: run_estimate's table,
    # which the command line and the batch script print too.
    kind = run_estimate.device_kind(device)
    per = run_estimate.SECONDS_PER_CUBE_PAIR[(kind, run_estimate.default_precision(kind))]
    # A 64³ cube costs 8× a 32³ one (the paper: 400 ms vs 50 ms per cube and pair).
    seconds = cubes * n_pairs * per * (cube_size / 32) ** 3
    # Candidate voxels: a band a few voxels thick around surfaces as large as the box's faces.
    nx, ny, nz = grid
    candidates = min(voxels, 6 * (nx * ny + ny * nz + nx * nz))
    cache = candidates * (20 + 10 * n_pairs)
    # One batch of 8 cubes and pairs in the network: ~420 bf16 channels per voxel.
    network = 8 * cube_size**3 * 420 * 2
    images = n_views * image_pixels * 3 * 4
    return Estimate(grid, voxels, cubes, seconds, int(BASE_BYTES + network + images + 3 * cache))


def format_seconds(s: float) -> str:
    """'45 s', '12 min', '3.4 h'."""
    if s < 90:
        return f"{s:.0f} s"
    if s < 90 * 60:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


def format_bytes(b: float) -> str:
    """'512 MiB', '3.2 GiB'."""
    if b < 2**30:
        return f"{b / 2**20:.0f} MiB"
    return f"{b / 2**30:.1f} GiB"


def format_count(n: int) -> str:
    """'950', '12.3 k', '4.1 M', '2.0 G', '1.0e+15'."""
    if n >= 1e12:
        return f"{n:.1e}"
    for div, unit in ((1e9, " G"), (1e6, " M"), (1e3, " k")):
        if n >= div:
            return f"{n / div:.1f}{unit}"
    return str(n)
