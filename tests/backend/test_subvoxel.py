"""Sub-voxel point positions (subvoxel.py) and their use in the extraction."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from synthetic_cache import synthetic_cache
from surfacenet_addon.job import Params
from surfacenet_addon.io.result_cache import ResultCache
from surfacenet_addon.extraction.subvoxel import centroid_offsets
from surfacenet_addon.extraction.surface_extraction import Extractor


def _dense_cube(p: np.ndarray, origin=(0, 0, 0)):
    """Rows of one cube holding every voxel of the dense probability block p (s, s, s)."""
    s = p.shape[0]
    loc = np.stack(np.meshgrid(*[np.arange(s)] * 3, indexing="ij"), -1).reshape(-1, 3)
    return loc + np.asarray(origin), p.reshape(-1)


def test_offset_is_the_weighted_mean_of_the_neighbourhood():
    s = 6
    p = np.zeros((s, s, s), np.float32)
    p[2] = 1.0  # a plane x = 2 …
    p[3] = 0.6  # … with a weaker layer beside it
    coords, probs = _dense_cube(p)
    off = centroid_offsets(coords, np.zeros(len(coords), int), np.zeros((1, 3), int), s, probs)
    at = lambda x, y, z: off[(x * s + y) * s + z]  # noqa: E731
    # x = 2: neighbours 1.0 at dx = 0 and 0.6 at dx = +1 → 0.6 / 1.6 towards +x.
    assert at(2, 3, 3) == pytest.approx([0.6 / 1.6, 0, 0], abs=1e-6)
    # x = 3: 1.0 at dx = −1, 0.6 at 0 → −1 / 1.6.
    assert at(3, 3, 3) == pytest.approx([-1 / 1.6, 0, 0], abs=1e-6)
    # At the plane's edge (y = 0) the missing row pulls towards +y.
    assert at(2, 0, 3)[1] > 0
    # A voxel with nothing around it stays put.
    assert np.all(at(5, 3, 3) == 0)


def test_neighbours_come_from_the_same_cube_and_rows_select():
    s = 6
    rng = np.random.default_rng(1)
    c0, p0 = _dense_cube(rng.random((s, s, s)).astype(np.float32))
    c1, p1 = _dense_cube(rng.random((s, s, s)).astype(np.float32), origin=(4, 0, 0))  # overlaps cube 0
    coords = np.concatenate([c0, c1])
    cube = np.repeat([0, 1], len(c0))
    origins = np.array([[0, 0, 0], [4, 0, 0]])
    probs = np.concatenate([p0, p1])
    full = centroid_offsets(coords, cube, origins, s, probs)
    alone = centroid_offsets(c0, np.zeros(len(c0), int), origins[:1], s, p0)
    assert np.allclose(full[: len(c0)], alone)  # cube 1's rows, on the same voxels, do not count
    rows = rng.choice(len(coords), 50, replace=False)
    assert np.allclose(centroid_offsets(coords, cube, origins, s, probs, rows), full[rows])
    assert np.all(np.abs(full) <= 1)


def _one_cube_cache(coords, probs, core, s: int, m: int, origin, grid: int, floor: float) -> ResultCache:
    """A cache of one cube (origin, edge s, margin m) in a grid of grid³ voxels, one pair,
    with the rows coords (M, 3) of probabilities probs (M,) and core flags core (M,)."""
    M = len(coords)
    return ResultCache(
        voxel_size=1.0, floor=floor, origin=np.zeros(3), grid_shape=np.array([grid] * 3), cube_size=s, cube_margin=m,
        cube_origins=np.array([origin], np.int32), cube_pairs=np.array([[[0, 1]]], np.int16),
        cube_pair_weights=np.ones((1, 1), np.float32), voxel_coords=np.asarray(coords, np.int32),
        voxel_cube=np.zeros(M, np.int32), voxel_core=core, voxel_pair_probs=np.asarray(probs)[:, None].astype(np.float16),
        voxel_rays=np.full((M, 2), -1, np.int32), voxel_colors=np.zeros((M, 3), np.uint8),
        camera_names=np.array(["a", "b"]), cube_done=np.ones(1, bool),
    )


def _tilted_plane_cache(s: int = 12, m: int = 2) -> tuple[ResultCache, np.ndarray, float]:
    """One cube whose probability falls off with the distance to a tilted plane."""
    normal = np.array([0.3, -0.2, 1.0])
    normal /= np.linalg.norm(normal)
    offset = 5.37
    coords, _ = _dense_cube(np.zeros((s, s, s)))
    d = coords @ normal - offset
    probs = np.exp(-(d**2) / 2.0).astype(np.float32)
    keep = probs > 0.05
    coords, probs = coords[keep], probs[keep]
    core = ((coords >= m) & (coords < s - m)).all(axis=1)
    return _one_cube_cache(coords, probs, core, s, m, (0, 0, 0), s, floor=0.05), normal, offset


def test_subvoxel_points_lie_closer_to_a_tilted_plane():
    cache, normal, offset = _tilted_plane_cache()
    ex = Extractor(cache)
    on = ex.extract(Params(tau=0.5, gamma=0.0, nv=1))
    off = ex.extract(Params(tau=0.5, gamma=0.0, nv=1, subvoxel=False))
    assert np.array_equal(on.rows, off.rows)  # the same voxels, moved
    assert np.allclose(off.points, cache.voxel_coords[off.rows])  # voxel centres
    err_on = np.abs(on.points @ normal - offset).mean()
    err_off = np.abs(off.points @ normal - offset).mean()
    assert err_on < 0.6 * err_off, (err_on, err_off)
    assert np.all(np.abs(on.points - off.points) <= 1)


def test_live_and_one_shot_extraction_agree():
    from surfacenet_addon.extraction.surface_extraction import extract_surface

    cache = synthetic_cache(seed=3, cubes=(2, 2, 1))
    ex = Extractor(cache)
    for tau in (0.5, 0.3):
        live = ex.extract(Params(tau=tau, gamma=0.5, nv=3))
        assert ex._states[3].offsets is not None  # kept for the next slider move
        np.testing.assert_array_equal(live.points, extract_surface(cache, Params(tau=tau, gamma=0.5, nv=3)).points)
    centres = ex.extract(Params(tau=0.3, gamma=0.5, nv=3, subvoxel=False))
    assert np.array_equal(centres.rows, live.rows) and not np.array_equal(centres.points, live.points)


def test_job_file_keeps_the_choice(tmp_path):
    from e2e_fixtures import tiny_scene
    from surfacenet_addon.job import job_from_json, load_job

    job = tiny_scene(tmp_path)
    assert job.params.subvoxel  # the default
    job.params = dataclasses.replace(job.params, subvoxel=False)
    job.save(str(tmp_path / "off.json"))
    assert load_job(str(tmp_path / "off.json")).params.subvoxel is False
    d = job.to_json()
    del d["subvoxel"]  # a job written before the option: on
    assert job_from_json(d, str(tmp_path)).params.subvoxel is True


def test_points_stay_inside_the_volume():
    # The cube's margin reaches one voxel past the grid (x = −1), where the network saw a
    # stronger layer than the grid's first one (x = 0): the centroid pulls those points to
    # x ≈ −0.67 voxel, beyond the volume's face at −0.5. They stop at the face.
    s, g = 6, 4
    coords, _ = _dense_cube(np.zeros((s, s, s)), origin=(-1, -1, -1))
    p = np.where(coords[:, 0] == -1, 1.0, np.where(coords[:, 0] == 0, 0.5, 0.0))
    keep = p > 0
    coords, p = coords[keep], p[keep]
    core = ((coords >= 0) & (coords < g)).all(1)
    cache = _one_cube_cache(coords, p, core, s, 1, (-1, -1, -1), g, floor=0.3)
    off = centroid_offsets(cache.voxel_coords, cache.voxel_cube, cache.cube_origins, s, p.astype(np.float32))
    assert off[core & (coords[:, 1] == 1) & (coords[:, 2] == 1), 0].min() == pytest.approx(-1 / 1.5, abs=1e-6)
    pts = Extractor(cache).extract(Params(tau=0.4, gamma=0.0, nv=1)).points
    assert len(pts) == core.sum()
    assert pts[:, 0].min() == pytest.approx(-0.5) and np.all(pts >= -0.5) and np.all(pts <= g - 0.5)
