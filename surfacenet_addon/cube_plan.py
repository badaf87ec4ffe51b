"""The cube plan: tile the volume into cubes and choose each cube's geometric view pairs.

The first stage of a run (pipeline.py): every cube of the volume's tiling (volume.py) that
two views see, with the pairs of the geometric rule (geometric.py), which the learned
selection (weighting.py) then refines. Planned in chunks, so that only the seen cubes'
pairs outlive a chunk. A volume no camera sees, or whose views form no pair, is refused with
a message that says what to change. numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .job import Job
from .view_selection.geometric import PairRule, cube_test_points, pair_angles, select_pairs, view_coverage
from .geometry.volume import cameras_seeing, make_grid, tile_cubes

#: Cubes planned at a time in plan_cubes: its (chunk, 65, 3) test points and (chunk, V, V)
#: angles are all that grows with the volume, and only for one chunk.
PLAN_CHUNK = 2048


@dataclass
class JobPlan:
    """What a run planned before the network: its cubes and geometric pairs (plan_cubes) and
    its learned pairs, weights and rejection (planner.plan_job_pairs). Both runs of
    the visibility pass plan the same job, so the second takes the first's plan instead of
    embedding every (cube, view) again."""

    cubes: tuple
    """plan_cubes' (grid, origins, pairs, weights, counts)."""
    pairs: object
    """plan_job_pairs' PairPlan for those cubes."""
    backdrop: object = None
    """The backdrop test's views (backdrop_hull.BackdropViews) or None: the second run drops
    the same candidates."""


def plan_cubes(job: Job, rule: PairRule):
    """Tile the volume and choose view pairs. Returns grid, cube origins (C, 3), pairs
    (C, nv, 2), weights (C, nv) for the cubes that at least one pair sees, and counts."""
    grid = make_grid(job.bbox, job.voxel_size)
    s = job.cube_size
    if s % 4:
        raise InputError(f"cube size must be a multiple of 4, got {s}")
    origins = tile_cubes(grid, s)
    K = np.stack([c.K for c in job.cameras])
    R = np.stack([c.R for c in job.cameras])
    t = np.stack([c.t for c in job.cameras])
    sizes = np.array([[c.width, c.height] for c in job.cameras], float)
    cam_centers = np.stack([c.center for c in job.cameras])
    nv = job.params.nv
    # Chunked: only the seen cubes' pairs outlive a chunk.
    kept = []
    two_see = False  # some cube is seen by two views: no pair then means the angle limit
    for a in range(0, len(origins), PLAN_CHUNK):
        o = origins[a : a + PLAN_CHUNK]
        pts = cube_test_points(o, grid.origin, grid.voxel_size, s)
        cov = view_coverage(pts, K, R, t, sizes)
        ang = pair_angles(pts[:, -1], cam_centers)
        two_see = two_see or bool(((cov >= rule.min_coverage).sum(1) >= 2).any())
        p, w, _ = select_pairs(cov, ang, nv, rule)
        seen = w.sum(1) > 0
        kept.append((o[seen], p[seen], w[seen]))
    n_seen = sum(len(k[0]) for k in kept)
    # The same test as the Blender layer's, which leaves these cameras out before a run.
    seeing = set(cameras_seeing(job.bbox, job.cameras))
    blind = [c.name for c in job.cameras if c.name not in seeing]
    if len(blind) == len(job.cameras):
        raise InputError("no camera sees the volume: check the box and the cameras")
    if blind:
        raise InputError(
            f"camera{'s' if len(blind) > 1 else ''} {', '.join(repr(b) for b in blind)} "
            "do{} not see the volume; leave {} out (--views) or enlarge the box".format(
                "" if len(blind) > 1 else "es", "them" if len(blind) > 1 else "it"
            )
        )
    if not n_seen and two_see:
        raise InputError(f"no view pair qualifies: the cameras that see the same part of the volume are all less "
                         f"than {rule.min_angle:g}° or more than {rule.max_angle:g}° apart as seen from it (the pair "
                         "angle limit); add photos taken in between")
    if not n_seen:
        raise InputError("no two cameras see a common part of the volume (fewer than two usable views)")
    counts = {"cubes_in_volume": int(len(origins)), "cubes_unseen": int(len(origins) - n_seen)}
    o, p, w = (np.concatenate(x) for x in zip(*kept))
    return grid, o, p, w, counts
