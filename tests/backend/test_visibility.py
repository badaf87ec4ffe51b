"""The visibility pass: depth splats, which views see a cube's first-pass points, the pairs
chosen from them, and the two-pass run end to end."""
import json

import numpy as np
import pytest
import torch

from surfacenet_addon.geometry.camera import Camera
from surfacenet_addon.pipeline import reconstruct, reconstruct_two_pass
from surfacenet_addon.training.scene_generator import look_at
from surfacenet_addon.view_selection.visibility import cube_members, splat_depth, visibility_pairs, visible_fractions
from surfacenet_addon.geometry.volume import make_grid

from e2e_fixtures import tiny_scene, untrained_weights


def camera_at(eye, target=(0.0, 0.0, 0.0), name="cam", size=64, f=60.0) -> Camera:
    R, t = look_at(torch.tensor([eye], dtype=torch.float64), torch.tensor([target], dtype=torch.float64))
    K = np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]])
    return Camera(name, K, R[0].numpy(), t[0].numpy(), size, size)


def plane(x, n=12, half=0.3):
    """A square of n × n points in the plane x = const."""
    g = np.linspace(-half, half, n)
    y, z = np.meshgrid(g, g, indexing="ij")
    return np.stack([np.full(y.size, x), y.ravel(), z.ravel()], 1)


def test_splat_depth_keeps_the_nearest_point_and_fills_its_neighbours():
    cam = camera_at((-3.0, 0.0, 0.0))
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])  # the second hides behind the first
    d = splat_depth(cam, pts)
    uv, z = cam.project(pts[:1])
    u, v = int(uv[0, 0]), int(uv[0, 1])
    assert d[v, u] == z[0] == 3.0
    assert d[v + 1, u - 1] == 3.0 and np.isinf(d[v + 3, u])


def test_points_behind_a_nearer_surface_are_not_visible_from_that_side():
    # A front plane at x = -0.4 hides a back plane at x = +0.4 from a camera on the −x side;
    # a camera on the +x side sees the back plane. Cubes of 8 voxels of 0.1: the planes'
    # points fall in different cubes.
    grid = make_grid((-0.8, -0.4, -0.4, 0.8, 0.4, 0.4), 0.1)
    front, back = plane(-0.4), plane(0.4)
    pts = np.concatenate([front, back])
    cams = [camera_at((-4.0, 0.0, 0.0), name="minus_x"), camera_at((4.0, 0.0, 0.0), name="plus_x")]
    origins = np.array([[0, 0, 0], [8, 0, 0]])  # x voxels 0–7 (−0.8…−0.05) and 8–15; y, z hold the planes
    members = cube_members(pts, grid, origins, 8)
    assert len(members[0]) == len(front) and len(members[1]) == len(back)
    vis, counts = visible_fractions(cams, pts, grid, origins, 8)
    assert counts.tolist() == [len(front), len(back)]
    assert vis[0, 0] > 0.9 and vis[1, 0] < 0.1  # from −x: the front plane only
    assert vis[1, 1] > 0.9 and vis[0, 1] < 0.1  # from +x: the back plane only


def test_overlapping_cubes_share_their_points():
    grid = make_grid((0, 0, 0, 1, 1, 1), 0.1)
    pts = np.array([[0.55, 0.15, 0.15]])  # voxel x = 5 or 6
    members = cube_members(pts, grid, np.array([[0, 0, 0], [4, 0, 0], [8, 0, 0]]), 8)
    assert [len(m) for m in members] == [1, 1, 0]


def test_lattice_memberships_equal_the_cube_by_cube_ones():
    """The pipeline's cubes (a lattice, some left out, in any order) take the fast path; it
    must give the same (cube, point) pairs as testing every cube on its own."""
    from surfacenet_addon.view_selection.visibility import _memberships_by_cube, cube_memberships
    from surfacenet_addon.geometry.volume import tile_cubes

    grid = make_grid((0, 0, 0, 3.0, 2.0, 1.5), 0.05)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.2, 3.2, (5000, 3)) * [1, 2 / 3, 0.5]
    origins = tile_cubes(grid, 16)
    origins = origins[rng.permutation(len(origins))[: len(origins) * 2 // 3]]
    owner, rows = cube_memberships(pts, grid, origins, 16)
    vox = np.floor((pts - grid.origin) / grid.voxel_size + 0.5).astype(np.int64)
    want = _memberships_by_cube(vox, origins.astype(np.int64), 16)
    assert len(owner) > len(pts) // 2 and np.array_equal(owner, want[0]) and np.array_equal(rows, want[1])


def test_pairs_come_from_the_views_that_see_the_points():
    grid = make_grid((-0.8, -0.4, -0.4, 0.8, 0.4, 0.4), 0.1)
    pts = np.concatenate([plane(-0.4), plane(0.4)])
    # three views on the −x side, three on the +x side (20° apart about the x axis)
    cams = []
    for side in (-1, 1):
        for a in (-20, 0, 20):
            r = np.radians(a)
            cams.append(camera_at((4.0 * side * np.cos(r), 4.0 * np.sin(r), 0.3), name=f"c{side}{a}"))
    origins = np.array([[0, 0, 0], [8, 0, 0], [0, 0, 8]])  # the third cube (z ≥ 0.35) holds no point
    pairs, weights, repaired, counts = visibility_pairs(cams, pts, grid, origins, 8, nv=2, min_points=10)
    assert repaired.tolist() == [True, True, False] and counts[2] == 0 < counts[0]
    assert set(pairs[0][weights[0] > 0].ravel().tolist()) <= {0, 1, 2}  # the front plane: −x views
    assert set(pairs[1][weights[1] > 0].ravel().tolist()) <= {3, 4, 5}
    assert (pairs[2] == -1).all() and (weights[2] == 0).all()


def test_two_pass_run_repairs_the_cubes_with_first_pass_points(tmp_path, monkeypatch):
    from surfacenet_addon import pipeline

    calls = []
    plan = pipeline.plan_job_pairs
    monkeypatch.setattr(pipeline, "plan_job_pairs", lambda *a, **k: calls.append(1) or plan(*a, **k))
    job = tiny_scene(tmp_path)  # the shipped weights find a surface in it
    rec = reconstruct_two_pass(job.with_config(threads=1))
    vp = rec.report["visibility_pass"]
    assert vp["first_pass_points"] > 100 and vp["cubes_repaired"] > 0
    assert len(calls) == 1  # the second run takes the first's learned pairs instead of planning again
    # the breakdown covers both runs
    secs = rec.report["seconds"]
    assert secs["total"] == pytest.approx(vp["first_pass_seconds"] + vp["second_pass_seconds"], abs=0.01)
    assert vp["first_pass_seconds"] > 0 and vp["second_pass_seconds"] > 0
    assert len(rec.surface.points) > 0
    assert rec.cache.cube_done.all() and rec.report["cubes_processed"] == rec.cache.n_cubes


def test_cubes_the_second_pass_leaves_alone_keep_the_first_runs_candidates(tmp_path):
    from surfacenet_addon.pipeline import reconstruct

    job = tiny_scene(tmp_path).with_config(first_pass_nv=None)  # both runs on N_v pairs, as `one`
    one = reconstruct(job.with_config(threads=1)).cache
    two_rec = reconstruct_two_pass(job.with_config(threads=1))
    two, vp = two_rec.cache, two_rec.report["visibility_pass"]
    assert np.array_equal(one.cube_origins, two.cube_origins)
    # repaired cubes are fused by the plain mean, the others keep the learned weights
    mean = np.all(np.isin(two.cube_pair_weights, (0.0, 1.0)), axis=1)
    kept = np.all(two.cube_pair_weights == one.cube_pair_weights, axis=1) & ~mean
    assert mean.sum() == vp["cubes_repaired"] > 0
    assert kept.sum() == vp["cubes_reused"] > 0
    assert vp["cubes_repaired"] + vp["cubes_reused"] == two.n_cubes
    for c in np.flatnonzero(kept):
        a, b = one.voxel_cube == c, two.voxel_cube == c
        assert np.array_equal(one.voxel_coords[a], two.voxel_coords[b])
        assert np.array_equal(one.voxel_pair_probs[a], two.voxel_pair_probs[b])
        assert np.array_equal(one.voxel_rays[a], two.voxel_rays[b])
    assert np.all(np.diff(two.voxel_cube) >= 0)  # rows stay in cube order


def test_rows_stay_in_cube_order_when_a_batch_skips_reused_cubes(tmp_path):
    """First-pass points in every other cube: the second run's batch holds cubes 0 and 2, the
    reused 1 and 3 lie between and after them, and their rows must still come in cube order
    (the extraction's cache-sized blocks need it: ray_pooling._cube_blocks)."""
    from surfacenet_addon.pipeline import FirstPass, PassInputs, reconstruct, run_once

    job = tiny_scene(tmp_path)
    first = reconstruct(job.with_config(threads=1))
    c = first.cache
    assert c.n_cubes == 4
    grid, s = first.plan.cubes[0], job.cube_size
    # a level patch of points in the middle of the part of cubes 0 and 2 inside the volume
    lo, hi = np.maximum(c.cube_origins[[0, 2]], 0), np.minimum(c.cube_origins[[0, 2]] + s, grid.shape)
    g = np.linspace(-3, 3, 15) * c.voxel_size
    patch = np.stack([*(a.ravel() for a in np.meshgrid(g, g)), np.zeros(g.size**2)], 1)
    pts = np.concatenate([c.origin + (a + b - 1) / 2 * c.voxel_size + patch for a, b in zip(lo, hi)])
    second = run_once(job.with_config(threads=1, cubes_per_batch=4, fusion="mean"),
                      PassInputs(visible_points=pts, first_pass=FirstPass(cache=c, plan=first.plan)))
    vp = second.report["visibility_pass"]
    assert (vp["cubes_repaired"], vp["cubes_reused"]) == (2, 2)
    cubes = second.cache.voxel_cube
    assert {0, 1, 2, 3} <= set(np.unique(cubes).tolist()) and np.all(np.diff(cubes) >= 0)


def test_a_first_run_of_fewer_pairs_is_kept_only_where_it_found_nothing(tmp_path):
    """first_pass_nv = 1: the cubes without first-run points keep its one pair (the other
    slots empty), a cube with a few points runs again with N_v learned pairs, the cubes with
    enough points take the visible views' pairs."""
    from surfacenet_addon.pipeline import FirstPass, PassInputs, run_once

    job = tiny_scene(tmp_path)
    nv = job.params.nv
    assert reconstruct_two_pass(job.with_config(threads=1, first_pass_nv=1)).report["visibility_pass"]["first_pass_nv"] == 1
    first = run_once(job.with_config(threads=1), PassInputs(pair_slots=1))
    c1 = first.cache
    assert c1.n_pairs == 1 and c1.n_cubes == 4
    grid, s = first.plan.cubes[0], job.cube_size
    lo, hi = np.maximum(c1.cube_origins, 0), np.minimum(c1.cube_origins + s, grid.shape)
    g = np.linspace(-3, 3, 15) * c1.voxel_size
    patch = np.stack([*(a.ravel() for a in np.meshgrid(g, g)), np.zeros(g.size**2)], 1)
    mid = c1.origin + (lo + hi - 1) / 2 * c1.voxel_size  # middle of each cube's part inside the volume
    # cubes 0 and 2 hold a patch each, cube 3 five points where no other cube reaches (the
    # cubes overlap by 6 voxels), cube 1 none
    corner = c1.origin + np.array([30.5, 30.5, (lo[3, 2] + hi[3, 2] - 1) / 2]) * c1.voxel_size
    pts = np.concatenate([mid[0] + patch, mid[2] + patch, corner + 0.2 * patch[:5]])
    rec = run_once(job.with_config(threads=1, fusion="mean"),
                   PassInputs(visible_points=pts, first_pass=FirstPass(cache=c1, plan=first.plan)))
    vp, c = rec.report["visibility_pass"], rec.cache
    assert (vp["cubes_repaired"], vp["cubes_reused"]) == (2, 1) and c.n_pairs == nv
    slots = (c.cube_pair_weights > 0).sum(1)
    assert slots[1] == 1 and np.all(c.cube_pairs[1, 1:] == -1)  # kept from the first run
    assert slots[3] == (first.plan.pairs.weights[3] > 0).sum() > 1  # ran again with the learned pairs
    assert np.all(np.isin(c.cube_pair_weights[[0, 2]], (0.0, 1.0))) and slots[0] > 1  # visible views
    rows = c.voxel_cube == 1
    assert rows.any() and np.all(c.voxel_pair_probs[rows, 1:] == 0) and np.all(c.voxel_rays[rows, 2:] == -1)


def test_the_job_file_carries_the_visibility_pass(tmp_path):
    from surfacenet_addon.job import load_job

    job = load_job(str(tiny_scene(tmp_path).base_dir))
    assert job.visibility_pass is True  # on by default, in a job file that does not say
    job.visibility_pass = False
    job.save(str(tmp_path / "job.json"))
    assert load_job(str(tmp_path / "job.json")).visibility_pass is False
    d = json.load(open(tmp_path / "job.json"))
    del d["visibility_pass"]
    json.dump(d, open(tmp_path / "old.json", "w"))
    assert load_job(str(tmp_path / "old.json")).visibility_pass is True


def test_two_pass_stages_have_names_of_their_own(tmp_path):
    job = tiny_scene(tmp_path)
    stages = []
    reconstruct_two_pass(job.with_config(threads=1), progress=lambda st, d, t: stages.append(st))
    seen = list(dict.fromkeys(stages))  # in order of first appearance
    assert "pass1_network" in seen and "pass2_network" in seen and "network" not in seen
    assert seen.index("pass1_network") < seen.index("pass1_extract") < seen.index("pass2_load") < seen.index("pass2_network")
    assert seen[-1] == "extract"  # the second run's extraction is the job's


def test_two_pass_with_a_network_that_finds_nothing_repairs_nothing(tmp_path):
    job = tiny_scene(tmp_path)
    job.weights = untrained_weights(tmp_path)
    rec = reconstruct_two_pass(job.with_config(threads=1))
    vp = rec.report["visibility_pass"]
    assert vp["cubes_repaired"] == 0 and vp["first_pass_points"] == 0


def test_the_second_run_takes_the_pairs_the_first_ran_from_it(tmp_path, monkeypatch):
    """The pairs of the second run that the first ran on the same cube are not run again: the
    network sees that many fewer pairs, and the result is the one without the store (the
    same points; a candidate right at the floor may differ, float16 against float32)."""
    from surfacenet_addon import visibility_pass
    from surfacenet_addon.network import colored_voxel_cube as cvc_mod
    from surfacenet_addon.pair_volumes import PairVolumes

    job = tiny_scene(tmp_path).with_config(threads=1)
    seen = []
    pair_input = cvc_mod.pair_input
    monkeypatch.setattr(cvc_mod, "pair_input", lambda cvc, a, b: seen.append(len(a)) or pair_input(cvc, a, b))
    kept = reconstruct_two_pass(job)
    with_store = sum(seen)

    class Forgetful(PairVolumes):
        def offer(self, *a):
            pass

    monkeypatch.setattr(visibility_pass, "PairVolumes", Forgetful)
    seen.clear()
    plain = reconstruct_two_pass(job)
    vp = kept.report["visibility_pass"]
    assert vp["pairs_kept"] > 0 and vp["pairs_from_first_pass"] > 0 and not vp["pairs_kept_full"]
    assert plain.report["visibility_pass"]["pairs_from_first_pass"] == 0
    assert sum(seen) - with_store == vp["pairs_from_first_pass"]
    assert np.array_equal(np.sort(kept.surface.points, 0), np.sort(plain.surface.points, 0))
    a, b = kept.cache, plain.cache
    rows_a = {(c, *x): i for i, (c, x) in enumerate(zip(a.voxel_cube.tolist(), a.voxel_coords.tolist()))}
    rows_b = {(c, *x): i for i, (c, x) in enumerate(zip(b.voxel_cube.tolist(), b.voxel_coords.tolist()))}
    common = sorted(rows_a.keys() & rows_b.keys())
    assert len(rows_a.keys() ^ rows_b.keys()) <= 0.002 * len(common)
    ia, ib = [rows_a[k] for k in common], [rows_b[k] for k in common]
    assert np.array_equal(a.voxel_pair_probs[ia], b.voxel_pair_probs[ib])
