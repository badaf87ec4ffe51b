"""Reconstruct → point object → live tweaks → export, and cancel, with a fake worker that
follows the protocol (tests/blender/fake_worker.py) and writes a synthetic result cache.
The same flows run on the real worker in test_full_run.py."""
import os
import sys
import time

import bpy
import numpy as np
import pytest

from blender_helpers import (evaluated_point_count, make_fake_backend, process_alive,
                             ring_scene)


def _expected_count(addon, path, **params):
    from importlib import import_module

    pkg = addon.__name__ + ".surfacenet_addon"
    load_cache = import_module(pkg + ".io.result_cache").load_cache
    extract_surface = import_module(pkg + ".extraction.surface_extraction").extract_surface
    Params = import_module(pkg + ".job").Params
    return len(extract_surface(load_cache(path), Params(**params)).points)


@pytest.fixture
def fake_result(empty_scene, addon, prefs, tmp_path):
    ring_scene(empty_scene, tmp_path, n=4)
    prefs.backend_python = make_fake_backend(tmp_path, "done")
    assert bpy.ops.surfacenet.reconstruct() == {"FINISHED"}
    objs = addon.operators.result_object.result_objects(empty_scene)
    assert len(objs) == 1
    return objs[0]


def test_result_object(fake_result, addon):
    obj = fake_result
    ro = addon.operators.result_object
    path = obj[ro.CACHE_KEY]
    assert os.path.isfile(path)
    assert obj.name.startswith("SurfaceNet_")
    n = len(obj.data.vertices)
    assert n > 10 and n == obj.surfacenet.point_count
    assert n == _expected_count(addon, path, nv=2)  # the default τ, γ; the cache holds 2 pairs
    col = obj.data.color_attributes["Col"]
    assert (col.domain, col.data_type) == ("POINT", "BYTE_COLOR")
    mod = obj.modifiers["SurfaceNet Points"]
    assert mod.type == "NODES" and mod.node_group.name == "SurfaceNet Points"
    assert any(n.bl_idname == "GeometryNodeMeshToPoints" for n in mod.node_group.nodes)
    assert ro.get_radius(obj) == pytest.approx(0.025)  # half the 0.05 voxel
    assert bpy.context.view_layer.objects.active == obj
    # the modifier turns the vertices into as many points
    assert evaluated_point_count(obj) == n
    assert "torch" not in sys.modules


def test_live_tau_gamma_nv(fake_result, addon):
    obj = fake_result
    path = obj["surfacenet_cache"]
    s = obj.surfacenet
    counts = {}
    for tau, gamma, nv in ((0.5, 0.0, 2), (0.9, 0.0, 2), (0.9, 0.8, 2), (0.6, 0.5, 1)):
        s.tau, s.gamma, s.nv = tau, gamma, nv
        want = _expected_count(addon, path, tau=tau, gamma=gamma, nv=nv)
        assert len(obj.data.vertices) == want == s.point_count, (tau, gamma, nv)
        counts[(tau, gamma, nv)] = want
    assert counts[(0.5, 0.0, 2)] > counts[(0.9, 0.0, 2)] > counts[(0.9, 0.8, 2)]
    s.use_adaptive = True
    s.beta = 6.0
    assert len(obj.data.vertices) == _expected_count(addon, path, tau=0.6, gamma=0.5, nv=1, beta=6.0)
    # N_v beyond the cache's pairs: a message, the points stay
    n = len(obj.data.vertices)
    s.nv = 5
    assert "at most 2" in s.status and len(obj.data.vertices) == n


def test_live_subvoxel_toggle(fake_result, addon):
    from importlib import import_module

    cache = import_module(addon.__name__ + ".surfacenet_addon.io.result_cache").load_cache(fake_result["surfacenet_cache"])
    obj, s = fake_result, fake_result.surfacenet
    assert s.subvoxel  # on by default, as for a new scene

    def lattice_index():
        co = np.array([v.co for v in obj.data.vertices], np.float64)
        return (co - cache.origin) / cache.voxel_size

    moved = lattice_index()
    n = len(moved)
    s.subvoxel = False
    centres = lattice_index()
    assert len(centres) == n == s.point_count  # the same voxels …
    assert np.abs(centres - np.round(centres)).max() < 1e-3  # … at voxel centres
    assert np.abs(moved - np.round(moved)).max() > 0.01  # the default had moved them
    assert np.abs(moved - centres).max() <= 1.0 + 1e-3
    s.subvoxel = True
    assert np.allclose(lattice_index(), moved, atol=1e-3)


def test_live_verification(fake_result, addon, tmp_path):
    """On a cache that holds the verification stage's results the Verification slider
    re-extracts: a verified row is kept iff some view sees it and it is untextured, moved or
    scores at least the threshold (unverified rows stay); a moved row lies at its refined
    position."""
    from importlib import import_module

    pkg = addon.__name__ + ".surfacenet_addon"
    result_cache = import_module(pkg + ".io.result_cache")
    extract_surface = import_module(pkg + ".extraction.surface_extraction").extract_surface
    live, ro = addon.operators.live, addon.operators.result_object
    obj, s = fake_result, fake_result.surfacenet
    assert s.verified is False
    with live.suspended():
        s.gamma, s.verify_min, s.verify_share = 0.0, -1.0, 0.2  # no thinning: whether a row is a point is its own matter
    cache = result_cache.load_cache(obj[ro.CACHE_KEY])
    rows = extract_surface(cache, live.params_of(s)).rows  # before verification
    M = cache.n_voxels
    rng = np.random.default_rng(1)
    verified = rng.random(M) < 0.9
    views = np.where(rng.random(M) < 0.1, 0, rng.integers(1, 6, M))
    textured = rng.random(M) < 0.6
    moved = rng.random(M) < 0.15
    refined = np.where(moved[:, None], rng.uniform(-0.4, 0.4, (M, 3)), 0.0)
    cache.set_verification(voxel_verified=verified, voxel_views=views, voxel_frames=np.full(M, 5), voxel_ncc=rng.uniform(-1, 1, M),
                           voxel_textured=textured, voxel_moved=moved, voxel_refined=refined)
    path = str(tmp_path / "verified.npz")
    result_cache.save_cache(cache, path)
    obj[ro.CACHE_KEY] = path
    bpy.ops.surfacenet.refresh()
    assert s.verified

    def by_the_rule(threshold, share=0.2):  # 5 views frame every row here
        r = rows
        ncc = cache.voxel_ncc[r]
        ok = (views[r] > 0) & (views[r] >= share * 5 - 1e-6) & (~textured[r] | moved[r] | (ncc == -1) | (ncc >= threshold))
        return int(np.count_nonzero(~verified[r] | ok))

    low = len(obj.data.vertices)
    assert low == s.point_count == by_the_rule(-1.0) < len(rows)  # what no view sees goes even at -1
    s.verify_min = 0.5  # a float16, float32 and float64 alike: no rounding at the threshold
    assert len(obj.data.vertices) == s.point_count == by_the_rule(0.5) < low
    surf = extract_surface(cache, live.params_of(s))
    np.testing.assert_allclose(ro.get_points(obj.data)[0], surf.points, atol=1e-6)
    m = moved[surf.rows] & verified[surf.rows]
    assert m.any()
    at = cache.origin + (cache.voxel_coords[surf.rows[m]] + cache.voxel_refined[surf.rows[m]].astype(np.float64)) \
        * cache.voxel_size
    np.testing.assert_allclose(surf.points[m], at, atol=1e-6)
    s.verify_min = -1.0
    assert len(obj.data.vertices) == low
    s.verify_share = 0.6  # the Seen by slider: 3 of the 5 views
    assert len(obj.data.vertices) == by_the_rule(-1.0, 0.6) < low
    s.verify_share = 0.2
    assert len(obj.data.vertices) == low


def test_cache_gone(fake_result, addon):
    obj = fake_result
    path = obj["surfacenet_cache"]
    n = len(obj.data.vertices)
    os.remove(path)
    obj.surfacenet.tau = 0.5
    assert "cache is gone" in obj.surfacenet.status
    assert len(obj.data.vertices) == n
    with pytest.raises(RuntimeError, match="cache is gone"):
        bpy.ops.surfacenet.refresh()


def test_earlier_results_kept_unless_replace(fake_result, empty_scene, addon):
    ro = addon.operators.result_object
    assert bpy.ops.surfacenet.reconstruct() == {"FINISHED"}
    names = sorted(o.name for o in ro.result_objects(empty_scene))
    assert len(names) == 2 and len({o["surfacenet_cache"] for o in ro.result_objects(empty_scene)}) == 2
    empty_scene.surfacenet.replace_previous = True
    assert bpy.ops.surfacenet.reconstruct() == {"FINISHED"}
    results = ro.result_objects(empty_scene)
    assert len(results) == 1 and results[0].name not in names[:1]


def test_export_ply(fake_result, addon, tmp_path):
    from importlib import import_module

    read_ply = import_module(addon.__name__ + ".surfacenet_addon.io.ply").read_ply
    out = str(tmp_path / "out.ply")
    assert bpy.ops.surfacenet.export_ply(filepath=out) == {"FINISHED"}
    pts, cols, _normals = read_ply(out)
    want_pts, want_cols = addon.operators.result_object.get_points(fake_result.data)
    np.testing.assert_allclose(pts, want_pts, atol=1e-6)
    np.testing.assert_array_equal(cols, want_cols)


def _start(scene, addon, prefs, tmp_path, mode):
    rc = addon.operators.reconstruct
    prefs.backend_python = make_fake_backend(tmp_path, mode)
    cfg = addon.operators.preferences.backend_config(bpy.context)
    prepared = rc.prepare_job(scene, rc.options_from_scene(scene), cfg)
    run = rc.start_run(prepared, cfg)
    return prepared, run


def _pids(job_dir):
    out = []
    for name in ("fake_worker.pid", "child.pid"):
        for _ in range(100):
            p = os.path.join(job_dir, name)
            if os.path.exists(p) and open(p).read().strip():
                out.append(int(open(p).read()))
                break
            time.sleep(0.05)
    return out


@pytest.mark.parametrize("mode", ["slow", "stubborn"])
def test_cancel_leaves_no_process(empty_scene, addon, prefs, tmp_path, monkeypatch, mode):
    """The panel's Cancel: JOB_DIR/cancel, then SIGTERM and SIGKILL to the worker's group."""
    wr = addon.surfacenet_addon.worker_client
    monkeypatch.setattr(wr, "CANCEL_GRACE_S", 0.5)
    monkeypatch.setattr(wr, "KILL_GRACE_S", 0.5)
    ring_scene(empty_scene, tmp_path)
    prepared, run = _start(empty_scene, addon, prefs, tmp_path, mode)
    pids = _pids(prepared.job_dir)
    assert len(pids) == 2 and all(process_alive(p) for p in pids)
    t0 = time.monotonic()
    while run.fraction < 0.13 and time.monotonic() - t0 < 20:  # the network stage started
        run.poll()
        time.sleep(0.05)
    assert "Running SurfaceNet" in run.status_text()
    run.cancel()
    t0 = time.monotonic()
    while not run.finished and time.monotonic() - t0 < 20:
        run.poll()  # what the modal timer does
        time.sleep(0.05)
    assert run.finished
    assert run.outcome().status == "cancelled"
    time.sleep(0.2)
    assert not any(process_alive(p) for p in pids), pids
    assert not wr._ACTIVE
    before = len(bpy.data.objects)
    with pytest.raises(addon.surfacenet_addon.errors.Cancelled):
        addon.operators.reconstruct.finish_run(empty_scene, prepared, run.outcome())
    assert len(bpy.data.objects) == before


def test_unregister_kills_running_worker(empty_scene, addon, prefs, tmp_path):
    import addon_utils

    from blender_helpers import ADDON

    ring_scene(empty_scene, tmp_path)
    prepared, run = _start(empty_scene, addon, prefs, tmp_path, "slow")
    pids = _pids(prepared.job_dir)
    addon_utils.disable(ADDON, default_set=True)
    time.sleep(0.3)
    assert not any(process_alive(p) for p in pids)


def test_evaluate_against_reference_mesh(fake_result, addon, prefs, empty_scene):
    """The synthetic cache's points lie on a sphere of radius 0.3 at the volume's centre."""
    from blender_helpers import BACKEND_PYTHON

    if not os.path.isfile(BACKEND_PYTHON):
        pytest.skip("no backend venv")
    prefs.backend_python = BACKEND_PYTHON
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.3, segments=64, ring_count=32, location=(0, 0, 0))
    sphere = bpy.context.active_object
    empty_scene.surfacenet.eval_reference = sphere
    bpy.context.view_layer.objects.active = fake_result
    assert bpy.ops.surfacenet.evaluate() == {"FINISHED"}
    ev = fake_result["surfacenet_eval"]
    assert ev["accuracy_mean_vox"] < 1.5 and ev["points"] == len(fake_result.data.vertices)
    assert fake_result.data.attributes["Error"].domain == "POINT"
    mod = fake_result.modifiers["SurfaceNet Points"]
    ident = mod.node_group.interface.items_tree["Material"].identifier
    assert mod[ident].name == "SurfaceNet Error"
    fake_result.surfacenet.tau = 0.6  # new points: back to the photo colours
    assert mod[ident].name == "SurfaceNet Points"
