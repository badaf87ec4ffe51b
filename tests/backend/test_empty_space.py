"""No work on empty space: the coarse pass and the cubes it keeps (empty_space.py)."""
import json

import numpy as np
import pytest

from surfacenet_addon.empty_space import CoarsePass, cubes_near_points, occupied_points
from surfacenet_addon.job import job_from_json
from surfacenet_addon.pipeline import reconstruct
from surfacenet_addon.geometry.volume import make_grid, tile_cubes

from e2e_fixtures import tiny_scene


def test_a_point_keeps_the_cubes_whose_grown_core_holds_it():
    # 80³ voxels of 1 unit from 0: cores of 26 voxels at x = 0, 26, 52, 78 (4 per axis).
    grid = make_grid([0, 0, 0, 80, 80, 80], 1.0)
    origins = tile_cubes(grid, 32)
    core = (origins + 3) // 26
    # Voxel 40 (centre x = 40.5) is deep inside core 1 along every axis: that cube alone.
    keep = cubes_near_points(grid, origins, 32, np.array([[40.5, 40.5, 40.5]]), pad=5)
    assert keep.sum() == 1 and (core[keep] == 1).all()
    # Voxel 50 lies 2 voxels from core 2 (starting at 52): with pad 5 it keeps cores 1 and 2
    # along x, with pad 1 only core 1.
    pt = np.array([[50.5, 40.5, 40.5]])
    assert sorted(core[cubes_near_points(grid, origins, 32, pt, 5.0)][:, 0]) == [1, 2]
    assert sorted(core[cubes_near_points(grid, origins, 32, pt, 1.0)][:, 0]) == [1]
    # A corner point grows into 2 cores along each axis: 8 cubes.
    assert cubes_near_points(grid, origins, 32, np.array([[52.5, 52.5, 52.5]]), 3.0).sum() == 8
    # Nothing marks nothing; a pad of a whole core is refused (it would need more than 2 cells per axis).
    assert not cubes_near_points(grid, origins, 32, np.zeros((0, 3)), 5.0).any()
    with pytest.raises(ValueError, match="pad"):
        cubes_near_points(grid, origins, 32, pt, 26.0)


def test_the_cube_selection_equals_a_brute_force_count():
    rng = np.random.default_rng(0)
    grid = make_grid([-1, -2, 0, 3, 2, 1.5], 0.05)
    origins = tile_cubes(grid, 32)
    pts = rng.uniform([-1, -2, 0], [3, 2, 1.5], (12, 3))
    pad = 4.0
    got = cubes_near_points(grid, origins, 32, pts, pad)
    v = (pts - grid.origin) / grid.voxel_size + 0.5
    lo, hi = origins + 3 - pad, origins + 29 + pad
    want = ((v[None] >= lo[:, None]) & (v[None] < hi[:, None])).all(-1).any(1)
    assert np.array_equal(got, want) and 0 < got.sum() < len(origins)


def test_a_coarse_pass_skips_empty_cubes_and_keeps_the_surface(tmp_path):
    """The generated test scene in a box that reaches 2 units past the objects along x (air
    that the cameras see): the coarse pass leaves those cubes out, and the fine run on the
    rest finds the full run's surface points."""
    job = tiny_scene(tmp_path, voxel_size=0.06)
    job.bbox = np.asarray(job.bbox, float) + [0, 0, 0, 2.0, 0, 0.6]
    # without verification: its photos' check depends on which points the run found around them
    full = reconstruct(job.with_config(threads=1, verify=False))
    job.skip_empty = True
    fast = reconstruct(job.with_config(threads=1, coarse=CoarsePass(pad=5.0), verify=False))
    cp = fast.report["coarse_pass"]
    skipped = fast.report["cubes_empty_coarse"]
    assert skipped > 0 and fast.report["cubes_processed"] + skipped == full.report["cubes_processed"]
    assert cp["occupied_voxels"] > 0 and cp["seconds"] > 0
    assert fast.report["seconds"]["total"] >= cp["seconds"]
    # Every kept cube's result is the full run's own (same pairs, same network): the points of
    # the full run that the fast one lacks are those of skipped cubes only.
    a = {tuple(p) for p in np.round(full.surface.points, 6)}
    b = {tuple(p) for p in np.round(fast.surface.points, 6)}
    assert b <= a
    assert len(a - b) <= 0.01 * len(a), (len(a - b), len(a))


def test_occupied_points_take_the_core_voxels_above_the_threshold(tmp_path):
    job = tiny_scene(tmp_path)
    cache = reconstruct(job.with_config(threads=1)).cache
    low = occupied_points(cache, 3, 0.5)
    high = occupied_points(cache, 3, 0.9)
    assert len(high) < len(low) <= int(cache.voxel_core.sum())
    lo, hi = np.asarray(job.bbox[:3]), np.asarray(job.bbox[3:])
    assert np.all((low >= lo - 1e-9) & (low <= hi + 1e-9))


def test_the_job_file_carries_skip_empty(tmp_path):
    job = tiny_scene(tmp_path)
    assert job.skip_empty is False  # off unless asked for
    job.skip_empty = True
    again = job_from_json(json.loads(json.dumps(job.to_json())), str(tmp_path))
    assert again.skip_empty is True
