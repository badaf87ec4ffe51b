"""End to end with the real worker: a small scene the test renders with Cycles (8 cameras,
160×120, 16 samples), Reconstruct, live τ / γ, cancel, and batch mode.

Uses the shipped weights when there are some, else a random network whose output layer is
biased above τ (a random net answers nearly the same probability everywhere, so its points
fill the volume: the flow is what is tested here, not the quality).
"""
import os
import subprocess
import sys
import time

import bpy
import numpy as np
import pytest

from blender_helpers import BACKEND_PYTHON, ROOT, process_alive

pytestmark = [
    pytest.mark.slow,  # real reconstructions from Blender and the batch script
    pytest.mark.skipif(not os.path.isfile(BACKEND_PYTHON), reason="no backend venv (.venv-backend)"),
]
SHIPPED = os.path.join(ROOT, "surfacenet_addon", "weights", "surfacenet.pt")

_TEST_WEIGHTS = """
import sys, torch
from surfacenet_addon.network.surfacenet import SurfaceNet, SurfaceNetConfig
from surfacenet_addon.network.weights import save_weights
torch.manual_seed(0)
m = SurfaceNet(SurfaceNetConfig(width=0.25))
with torch.no_grad():
    m.y[1].weight.mul_(5.0)
    m.y[1].bias.fill_(1.5)
save_weights(sys.argv[1], m, meta={"note": "random, biased output: tests only"})
"""


@pytest.fixture(scope="module")
def rendered(tmp_path_factory, _addon_session):
    """(scene.blend, weights path or None) of an 8-camera Cycles scene."""
    sys.path.insert(0, os.path.join(ROOT, "demo"))
    import make_scene

    out = tmp_path_factory.mktemp("full_run")
    info = make_scene.build_scene(str(out), n_cameras=8, width=160, height=120, samples=16)
    weights = None
    if not os.path.isfile(SHIPPED):
        weights = str(out / "test_weights.pt")
        subprocess.run([BACKEND_PYTHON, "-c", _TEST_WEIGHTS, weights], cwd=ROOT, check=True,
                       env={**os.environ, "PYTHONPATH": ROOT})
    return info["blend"], weights


@pytest.fixture
def scene(rendered, addon, prefs):
    blend, weights = rendered
    bpy.ops.wm.open_mainfile(filepath=blend)
    prefs.weights = weights or ""
    sc = bpy.context.scene
    s = sc.surfacenet
    s.voxel_size, s.nv, s.tau, s.gamma = 0.05, 2, 0.5, 0.0
    return sc


def _extract(addon, path, **params):
    from importlib import import_module

    pkg = addon.__name__ + ".surfacenet_addon"
    cache = import_module(pkg + ".io.result_cache").load_cache(path)
    Params = import_module(pkg + ".job").Params
    return import_module(pkg + ".extraction.surface_extraction").extract_surface(cache, Params(**params)), cache


def test_reconstruct_live_and_no_torch(scene, addon, monkeypatch):
    live, extracted = addon.operators.live, []
    real_extract = live.extract
    monkeypatch.setattr(live, "extract", lambda ex, params: extracted.append(params) or real_extract(ex, params))
    assert bpy.ops.surfacenet.reconstruct() == {"FINISHED"}
    assert extracted == []  # the panel's settings are the run's: the worker's points, no third extraction
    ro = addon.operators.result_object
    (obj,) = ro.result_objects(scene)
    path = obj[ro.CACHE_KEY]
    surf, cache = _extract(addon, path, tau=0.5, gamma=0.0, nv=2)
    n = len(obj.data.vertices)
    assert n == len(surf.points) > 0
    _pts, cols = ro.get_points(obj.data)
    # The object's points are the worker's (its PLY, not extracted again in Blender), and
    # exactly those of an extraction here: float32 coordinates, the same colours.
    assert np.array_equal(_pts, surf.points.astype(np.float32).astype(np.float64))
    assert np.array_equal(cols, surf.colors)
    assert cols.std(axis=0).max() > 5  # coloured from the photos, not one flat colour
    # live τ: a threshold some of the current points fall below (all of them when the
    # probabilities are all equal)
    levels = np.unique(surf.probs.astype(np.float64))
    tau = float(levels[len(levels) // 2]) if len(levels) > 1 else float(levels[0]) + 0.01
    obj.surfacenet.tau = tau
    want, _ = _extract(addon, path, tau=tau, gamma=0.0, nv=2)
    assert len(obj.data.vertices) == len(want.points) < n
    obj.surfacenet.gamma = 0.8
    want_g, _ = _extract(addon, path, tau=tau, gamma=0.8, nv=2)
    assert len(obj.data.vertices) == len(want_g.points) <= len(want.points)
    assert "torch" not in sys.modules


def test_cancel_real_worker(scene, addon, prefs):
    rc = addon.operators.reconstruct
    scene.surfacenet.voxel_size = 0.015  # ~27 cubes: long enough to cancel mid-network
    cfg = addon.operators.preferences.backend_config(bpy.context)
    prepared = rc.prepare_job(scene, rc.options_from_scene(scene), cfg)
    run = rc.start_run(prepared, cfg)
    pid = run.proc.pid
    t0 = time.monotonic()
    while not str(run.stage).endswith("network") and not run.finished and time.monotonic() - t0 < 120:
        run.poll()
        time.sleep(0.05)
    assert not run.finished, "finished before it could be cancelled"
    run.cancel()
    t0 = time.monotonic()
    while not run.finished and time.monotonic() - t0 < 30:
        run.poll()
        time.sleep(0.05)
    assert run.outcome().status == "cancelled"
    assert not process_alive(pid)
    assert not os.path.exists(os.path.join(prepared.job_dir, "result.npz"))


def test_batch_end_to_end(rendered, addon, tmp_path):
    from importlib import import_module

    blend, weights = rendered
    out_ply, out_blend = tmp_path / "points.ply", tmp_path / "result.blend"
    cmd = [sys.executable, os.path.join(ROOT, "batch_reconstruct.py"), "--blend", blend, "--voxel-size", "0.05",
           "--nv", "2", "--tau", "0.5", "--gamma", "0", "--no-subvoxel", "--device", "cpu", "--backend-python", BACKEND_PYTHON,
           "--cache-dir", str(tmp_path / "cache"), "--out", str(out_ply), "--save", str(out_blend),
           "--mesh", str(tmp_path / "mesh.ply")]
    if weights:
        cmd += ["--weights", weights]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "SurfaceNet:" in p.stderr and "points" in p.stderr
    pts, cols, _ = import_module(addon.__name__ + ".surfacenet_addon.io.ply").read_ply(str(out_ply))
    assert len(pts) > 0 and cols is not None
    bpy.ops.wm.open_mainfile(filepath=str(out_blend))
    res = addon.operators.result_object.result_objects(bpy.context.scene)
    assert len(res) == 1 and len(res[0].data.vertices) == len(pts)
    assert res[0].surfacenet.tau == pytest.approx(0.5)
    # --no-subvoxel reached the worker and the result object: points at voxel centres
    assert res[0].surfacenet.subvoxel is False
    cache = import_module(addon.__name__ + ".surfacenet_addon.io.result_cache").load_cache(res[0]["surfacenet_cache"])
    lattice = (pts - cache.origin) / cache.voxel_size
    assert np.abs(lattice - np.round(lattice)).max() < 1e-3
    # --mesh: the result's mesh object, saved with it, and its PLY (vertices at cell centres)
    mobj = addon.operators.result_object.mesh_object_of(res[0])
    assert res[0].surfacenet.use_mesh and mobj is not None and len(mobj.data.polygons) > 0
    verts, _cols, _n = import_module(addon.__name__ + ".surfacenet_addon.io.ply").read_ply(str(tmp_path / "mesh.ply"))
    assert len(verts) == len(mobj.data.vertices) and "triangles" in p.stderr
    cells = (verts - cache.origin) / cache.voxel_size
    assert np.abs(cells - np.floor(cells) - 0.5).max() < 1e-3


def test_batch_failure_exit_code(rendered, tmp_path):
    blend, _ = rendered
    p = subprocess.run([sys.executable, os.path.join(ROOT, "batch_reconstruct.py"), "--blend", blend,
                        "--volume", "NoSuchBox", "--cache-dir", str(tmp_path)], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2
    assert "error: No volume" in p.stderr and "'NoSuchBox'" in p.stderr


def test_batch_visibility_pass(rendered, addon, tmp_path):
    """The visibility pass (on by default) reaches the worker through the job: two runs, the
    report says so; --no-visibility-pass runs once."""
    import glob
    import json

    blend, weights = rendered
    for flag, cache in (([], "two"), (["--no-visibility-pass"], "one")):
        cmd = [sys.executable, os.path.join(ROOT, "batch_reconstruct.py"), "--blend", blend, "--voxel-size", "0.05",
               "--nv", "2", "--device", "cpu", "--backend-python", BACKEND_PYTHON, *flag,
               "--cache-dir", str(tmp_path / cache), "--out", str(tmp_path / f"{cache}.ply")]
        if weights:
            cmd += ["--weights", weights]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        reports = glob.glob(str(tmp_path / cache / "*" / "report.json"))
        assert len(reports) == 1
        with open(reports[0]) as f:
            report = json.load(f)
        if cache == "two":
            vp = report["visibility_pass"]
            assert vp["first_pass_seconds"] > 0 and vp["cubes_repaired"] >= 0
        else:
            assert "visibility_pass" not in report
