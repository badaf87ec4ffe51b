"""Joining the partial result caches of a volume split over machines (`--shard I/N`).

Every shard plans the same cubes and pairs (the plan is deterministic) and runs the network
on its share of the batches only; `merge_caches` checks that the parts belong together and
cover every cube once, then concatenates their candidate voxels in the single run's order
(by cube, and within a cube as the network produced them). numpy only.
"""
from __future__ import annotations

import numpy as np

from .errors import InputError
from .io.result_cache import ResultCache

#: Fields every part must share exactly.
_SHARED = ("voxel_size", "floor", "origin", "grid_shape", "cube_size", "cube_margin",
           "cube_origins", "cube_pairs", "cube_pair_weights", "camera_names")
_PER_VOXEL = ("voxel_coords", "voxel_cube", "voxel_core", "voxel_pair_probs", "voxel_rays", "voxel_colors")


def merge_caches(parts: list[ResultCache]) -> ResultCache:
    if not parts:
        raise InputError("no shard caches to merge")
    first = parts[0]
    for n, p in enumerate(parts[1:], 2):
        for key in _SHARED:
            if not np.array_equal(np.asarray(getattr(p, key)), np.asarray(getattr(first, key))):
                raise InputError(f"shard {n} does not belong with shard 1: its {key} differs (another job or volume?)")
    done = np.stack([p.cube_done for p in parts]).astype(np.int32).sum(0)
    if (done > 1).any():
        raise InputError(f"{int((done > 1).sum())} cubes were computed by more than one shard: was a shard given twice?")
    if (done == 0).any():
        raise InputError(f"{int((done == 0).sum())} cubes were computed by no shard: a shard is missing")
    arrays = {k: np.concatenate([getattr(p, k) for p in parts]) for k in _PER_VOXEL}
    order = np.argsort(arrays["voxel_cube"], kind="stable")
    arrays = {k: v[order] for k, v in arrays.items()}
    shared = {k: getattr(first, k) for k in _SHARED}
    return ResultCache(**shared, **arrays, cube_done=np.ones(first.n_cubes, bool), version=first.version)
