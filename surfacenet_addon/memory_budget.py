"""The memory budget of a run: what it needs whatever the surface, and what the surface adds.

Memory follows the surface, not the volume: what every run needs (the decoded images, the
network, the per-cube plan) is checked before the network runs (`check_fixed`), the
candidate voxels after each batch as they are spooled (`check_candidates`). Either check
stops the run with a ResourceError that says what to change. The budget is
RunConfig.memory_budget, or half of the memory available. numpy-free.
"""
from __future__ import annotations

from .errors import ResourceError

#: Bytes each cube the network will see keeps until the end of a run: its origin, pairs and
#: weights in the plan and the cache, the pair planner's per-cube outputs, and slack.
PLAN_BYTES_PER_CUBE = 256

#: The candidates' peak, as a multiple of their spooled bytes: the cache built from the
#: spool, and the surface extraction's working set on top of it.
CANDIDATE_PEAK_FACTOR = 2.0


def available_memory() -> float:
    """Bytes the system can still give (MemAvailable; 8 GB where /proc/meminfo is absent)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    return 8e9


def memory_budget(configured: float | None) -> float:
    """The run's budget in bytes: the configured one, else half of the available memory."""
    return configured or 0.5 * available_memory()


def estimate_memory(num_cubes: int, s: int, nv: int, image_bytes: float) -> float:
    """Bytes a run needs whatever the surface: the decoded images, the network's working
    set and the per-cube plan of the num_cubes cubes seen by a view pair. The candidate
    voxels come on top, in proportion to the surface; `reconstruct` checks them as they
    are spooled (`candidate_memory`)."""
    network = 2e9 if s >= 64 else 1e9
    return image_bytes + network + num_cubes * (PLAN_BYTES_PER_CUBE + 8 * nv)


def candidate_memory(spooled_bytes: float) -> float:
    """Peak bytes of the candidate voxels once the spool is read back and extracted."""
    return CANDIDATE_PEAK_FACTOR * spooled_bytes


def check_fixed(need: float, budget: float, num_cubes: int, s: int) -> None:
    """ResourceError when what every run needs (estimate_memory) exceeds the budget."""
    if need > budget:
        raise ResourceError(
            f"the job needs about {need / 1e9:.1f} GB before any surface is found (the images, the network and "
            f"the plan of {num_cubes:,} cubes of {s}³ voxels seen by two views), more than the "
            f"{budget / 1e9:.1f} GB available: use a larger voxel size or a smaller box"
        )


def check_candidates(need: float, held: float, spooled_bytes: float, rows: int, budget: float, done: int,
                     total: int) -> None:
    """ResourceError when the candidates spooled so far (or the `held` bytes of a first
    pass's, whichever is larger) would not fit beside the fixed need."""
    peak = need + max(held, candidate_memory(spooled_bytes))
    if peak > budget:
        raise ResourceError(
            f"the surface is larger than memory allows: after {done:,} of {total:,} cubes its "
            f"{rows:,} candidate voxels would already need about {peak / 1e9:.1f} GB with the rest of the run, "
            f"more than the {budget / 1e9:.1f} GB available: use a larger voxel size or a smaller box around the object"
        )
