"""What a run will cost, before it starts, for the processor in use: the line the CLI and the
batch script print (`describe`) and the figures the panel shows (`estimate`; the Reconstruct
operator refuses a grid beyond MAX_VOXELS).

The network's time is cubes × view pairs × seconds per (32³ cube, pair) for the device
type and precision, taken from SECONDS_PER_CUBE_PAIR. The figures are upper bounds: early
rejection drops most cubes of empty space, and the visibility pass's second run runs
neither the cubes without first-run points nor the pairs the first run ran on a cube.
Standard library only (Blender imports it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .network.cpu_features import cpu_flags, kernels

#: Largest grid accepted: voxel indices and pixel indices are int32 in the result cache
#: (volume.MAX_GRID_VOXELS, which the backend enforces).
MAX_VOXELS = 2**31 - 1
#: Rough backend baseline: interpreter, torch and the network's weights.
BASE_BYTES = 600 * 2**20

#: Seconds per 32³ cube and view pair of the optimised shipped SurfaceNet (width 0.5, l5 of
#: 24 channels; inference.optimise), by (device type, precision). A 64³ cube costs 8×.
#: - ("cpu-avx2", "fp32"): the default dino run on the 2-core AMD EPYC (AVX2 + FMA, no
#:   AVX-512) of 2026-12-17, quiet: 184.3 s of network for its 2,045 cube pairs (both runs),
#:   90 ms each with the l5 of 50 channels (docs/BENCHMARKS.md, "AVX2 machine"); the l5 of
#:   24 channels takes half of that (93 against 185 ms on one loaded thread, 2026-12-18).
#: - ("cpu-amx", "bf16"): the same run on the 2-core AMX machine (session 8): 71 % of 40.8 s
#:   in the network, 14 ms per pair with the l5 of 50 channels; halved like the AVX2 figure
#:   (an estimate: not measured on that machine).
#: - ("cpu-amx", "fp32"): the AVX2 figure scaled by the two machines' fp32 matmul peaks
#:   (about 330 against 134 GFLOP/s): an estimate.
#: - ("cpu-avx512bf16", *): the default dino run on a 2-core AMD EPYC Zen 5 (AVX-512 with
#:   AVX512-BF16, no AMX), quiet, 2 threads, 2026-12-24: 12.1 s of network for 709 pairs in bf16
#:   (17 ms each), 19.3 s for 707 in fp32 (27 ms).
#: - ("cpu-avx2", "bf16"): bf16 is emulated without AVX-512-BF16/AMX (NOTES: one conv3d
#:   200× slower than fp32): an estimate, which says so.
#: - ("cuda", *): the paper's 50 ms per 32³ cube and pair on a Titan X at full width, scaled
#:   down for a current GPU: not measured here.
SECONDS_PER_CUBE_PAIR = {
    ("cpu-avx2", "fp32"): 0.045,
    ("cpu-avx2", "bf16"): 10.0,
    ("cpu-amx", "bf16"): 0.007,
    ("cpu-amx", "fp32"): 0.02,
    ("cpu-avx512bf16", "bf16"): 0.017,
    ("cpu-avx512bf16", "fp32"): 0.027,
    ("cuda", "fp32"): 0.005,
    ("cuda", "bf16"): 0.0025,
    ("cuda", "fp16"): 0.0025,
}


def cpu_kind(cpuinfo: str = "/proc/cpuinfo") -> str:
    """The table's CPU type: 'cpu-amx' (AMX-BF16), 'cpu-avx512bf16' (bf16 by AVX512-BF16 alone,
    2.4× slower a pair than AMX) or 'cpu-avx2' (no native bf16)."""
    return {"AMX": "cpu-amx", "AVX512-BF16": "cpu-avx512bf16"}.get(kernels(cpu_flags(cpuinfo)), "cpu-avx2")


def device_kind(device: str) -> str:
    """The table's device type for a device string (auto means the CPU unless CUDA is named:
    the caller that knows a GPU is there passes 'cuda')."""
    return "cuda" if str(device).startswith("cuda") else cpu_kind()


def default_precision(kind: str) -> str:
    """The precision 'auto' is expected to choose on a device type."""
    return {"cpu-amx": "bf16", "cpu-avx512bf16": "bf16", "cpu-avx2": "fp32"}.get(kind, "bf16")


def grid_and_cubes(bbox, voxel_size: float, cube_size: int = 32) -> tuple[tuple[int, int, int], int]:
    """(voxels along x, y, z) of the grid and the number of cubes that tile it."""
    ext = [float(bbox[i + 3]) - float(bbox[i]) for i in range(3)]
    grid = tuple(max(1, math.ceil(e / voxel_size - 1e-9)) for e in ext)  # as volume.make_grid
    # volume.cube_margin's rounding (the reconstruction's), not (3 s) // 32: they differ for
    # cube sizes that are not a multiple of 32 (s = 16: 2 against 1).
    core = cube_size - 2 * max(1, round(cube_size * 3 / 32))
    cubes = 1
    for n in grid:
        cubes *= math.ceil(n / core)
    return grid, cubes  # type: ignore[return-value]


def network_seconds(cubes: int, pairs_per_cube: int, kind: str, precision: str, cube_size: int = 32) -> float:
    """Upper bound on the network's time: every cube with pairs_per_cube pairs."""
    per = SECONDS_PER_CUBE_PAIR.get((kind, precision))
    if per is None:
        per = SECONDS_PER_CUBE_PAIR.get((kind, default_precision(kind)), SECONDS_PER_CUBE_PAIR[("cpu-avx2", "fp32")])
    return cubes * pairs_per_cube * per * (cube_size / 32) ** 3


def memory_bytes(grid, n_pairs: int, image_pixels: int, cube_size: int = 32) -> int:
    """Rough peak memory: interpreter and network, the images as float, and the candidate
    voxels of surfaces as large as the box's faces (a few voxels thick)."""
    nx, ny, nz = grid
    candidates = min(nx * ny * nz, 6 * (nx * ny + ny * nz + nx * nz))
    network = 8 * cube_size**3 * 420 * 4
    return int(600 * 2**20 + network + image_pixels * 3 * 4 + 3 * candidates * (20 + 10 * n_pairs))


@dataclass
class Estimate:
    """The size and cost of one reconstruction (what the panel shows)."""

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

    n_views and image_pixels (pixels of one image) add the images' memory. The figures are
    rough: the backend rejects most cubes of empty space early, so the time is an upper
    bound for a scene that fills its volume.
    """
    if voxel_size <= 0:
        raise ValueError("voxel size must be positive")
    grid, cubes = grid_and_cubes((0.0, 0.0, 0.0) + tuple(float(e) for e in extent), voxel_size, cube_size)
    voxels = grid[0] * grid[1] * grid[2]
    kind = device_kind(device)
    seconds = network_seconds(cubes, n_pairs, kind, default_precision(kind), cube_size)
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
    return f"{b / 2**20:.0f} MiB" if b < 2**30 else f"{b / 2**30:.1f} GiB"


def format_count(n: int) -> str:
    """'950', '12.3 k', '4.1 M', '2.0 G', '1.0e+15'."""
    if n >= 1e12:
        return f"{n:.1e}"
    for div, unit in ((1e9, " G"), (1e6, " M"), (1e3, " k")):
        if n >= div:
            return f"{n / div:.1f}{unit}"
    return str(n)


def describe(bbox, voxel_size: float, cube_size: int, nv: int, first_pass_nv: int | None, visibility_pass: bool,
             device: str, precision: str, image_pixels: int) -> str:
    """One line for the user: grid, cubes, the time bound and the memory, for this device."""
    grid, cubes = grid_and_cubes(bbox, voxel_size, cube_size)
    kind = device_kind(device)
    prec = default_precision(kind) if precision == "auto" else precision
    pairs = nv + (min(first_pass_nv or nv, nv) if visibility_pass else 0)
    secs = network_seconds(cubes, pairs, kind, prec, cube_size)
    runs = "two runs, " if visibility_pass else ""
    line = (f"estimate: {grid[0]}×{grid[1]}×{grid[2]} voxels, {cubes:,} cubes of {cube_size}³; network at most "
            f"{format_seconds(secs)} ({runs}{pairs} pairs per cube, {prec} on {kind}; less where the backdrop test "
            f"skips cubes on a plain backdrop), memory about {format_bytes(memory_bytes(grid, nv, image_pixels, cube_size))}")
    if (kind, prec) == ("cpu-avx2", "bf16"):
        line += "; bf16 is emulated on this CPU (no AVX-512-BF16 or AMX): use fp32"
    return line
