"""Faults of batch_reconstruct.py (docs/SAFETY.md): outputs refused before the worker starts,
options checked with their range, and SIGTERM handled like Ctrl+C — the worker (in its own
session, where the signal does not reach it) stopped and waited for, its job folder removed.
Each case checks that the .blend and the photos hash the same afterwards."""
import hashlib
import os
import signal
import subprocess
import sys
import time

import bpy
import pytest

from blender_helpers import BACKEND_PYTHON, ROOT, process_alive, ring_scene

pytestmark = [
    pytest.mark.slow,  # faults of real batch runs
    pytest.mark.skipif(not os.path.isfile(BACKEND_PYTHON), reason="no backend venv (.venv-backend)"),
]

_WEIGHTS = """
import sys, torch
from surfacenet_addon.network.surfacenet import SurfaceNet, SurfaceNetConfig
from surfacenet_addon.network.weights import save_weights
torch.manual_seed(0)
save_weights(sys.argv[1], SurfaceNet(SurfaceNetConfig(width=0.25)))
"""


@pytest.fixture(scope="module")
def blend(tmp_path_factory, _addon_session):
    """(scene.blend with 6 cameras and noise photos, a small untrained weights file, folder)."""
    root = tmp_path_factory.mktemp("faults_batch")
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    ring_scene(bpy.context.scene, root, n=6, w=64, h=48)
    path = str(root / "scene.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    weights = str(root / "untrained.pt")
    subprocess.run([BACKEND_PYTHON, "-c", _WEIGHTS, weights], cwd=ROOT, check=True, env={**os.environ, "PYTHONPATH": ROOT})
    return path, weights, root


def hashes(folder) -> dict:
    return {os.path.join(d, f): hashlib.sha256(open(os.path.join(d, f), "rb").read()).hexdigest()
            for d, _s, fs in os.walk(folder) for f in fs if not f.endswith(".blend1")}


def batch(blend_path, weights, cache_dir, *args):
    return [sys.executable, os.path.join(ROOT, "batch_reconstruct.py"), "--blend", blend_path, "--device", "cpu",
            "--backend-python", BACKEND_PYTHON, "--weights", weights, "--cache-dir", str(cache_dir), "--nv", "2", *args]


def workers_under(folder) -> list:
    """pids of live worker processes whose job folder is under `folder`."""
    out = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            cmd = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
        except OSError:
            continue
        if b"surfacenet_addon.worker" in cmd and any(str(folder).encode() in c for c in cmd):
            if process_alive(int(pid)):
                out.append(int(pid))
    return out


@pytest.mark.parametrize("case", ["--out is the .blend", "--save is the .blend", "--save unwritable", "--tau 1",
                                  "--nv 0", "--out a folder"])
def test_batch_refuses_before_the_worker_starts(blend, tmp_path, case):
    path, weights, root = blend
    unwritable = "/sys" if os.geteuid() == 0 else str(tmp_path / "ro")
    if os.geteuid() != 0:
        os.mkdir(unwritable, 0o555)
    args, message = {
        "--out is the .blend": (["--out", path], "is an input of this run"),
        "--save is the .blend": (["--save", path], "is an input of this run"),
        "--save unwritable": (["--save", os.path.join(unwritable, "out.blend")], "is not writable"),
        "--tau 1": (["--tau", "1"], "--tau must be in (0, 1)"),
        "--nv 0": (["--nv", "0"], "--nv must be ≥ 1"),
        "--out a folder": (["--out", str(tmp_path)], "is a folder"),
    }[case]
    before = hashes(root)
    cache = tmp_path / "cache"
    p = subprocess.run(batch(path, weights, cache, *args), capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr
    assert message in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert hashes(root) == before
    assert not cache.exists() or os.listdir(cache) == []  # no job folder: the worker never started


def test_batch_sigterm_stops_the_worker_and_removes_its_job_folder(blend, tmp_path):
    path, weights, root = blend
    before = hashes(root)
    cache = tmp_path / "cache"
    out = tmp_path / "points.ply"
    proc = subprocess.Popen(batch(path, weights, cache, "--voxel-size", "0.02", "--out", str(out)),
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    seen, pids = [], []
    t0 = time.monotonic()
    for line in proc.stderr:
        seen.append(line)
        pids = workers_under(cache)
        if "Running SurfaceNet" in line and pids:
            break
        assert time.monotonic() - t0 < 240, "".join(seen)
    assert pids, "".join(seen)
    assert any("batch_reconstruct: estimate:" in s for s in seen), "".join(seen)
    proc.send_signal(signal.SIGTERM)
    t1 = time.monotonic()
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 3, "".join(seen) + err
    assert "cancelled" in err and "Traceback" not in err
    assert time.monotonic() - t1 < 30
    deadline = time.monotonic() + 10
    while any(process_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(process_alive(p) for p in pids), "the worker outlived the batch script"
    assert os.listdir(cache) == [], os.listdir(cache)
    assert not out.exists()
    assert hashes(root) == before
