"""The worker process: events, outputs, cancellation, and every bad input it must explain."""
import importlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from e2e_fixtures import tiny_scene, untrained_weights
from surfacenet_addon.events import decode

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("worker")
    tiny_scene(root)
    untrained_weights(root)
    return root


def make_job(scene_dir, tmp_path, edit=None):
    """A job folder in tmp_path whose job.json points at the shared scene's images."""
    d = json.load(open(os.path.join(scene_dir, "scene", "job.json")))
    for c in d["cameras"]:
        c["image"] = os.path.join(scene_dir, "scene", c["image"])
    d["weights"] = os.path.join(scene_dir, "untrained_0.25.pt")
    if edit:
        edit(d)
    job_dir = tmp_path / "job"
    job_dir.mkdir()
    json.dump(d, open(job_dir / "job.json", "w"))
    return job_dir


def start(job_dir, python=sys.executable):
    env = dict(os.environ, PYTHONPATH=ROOT, SURFACENET_THREADS="1")
    return subprocess.Popen([python, "-m", "surfacenet_addon.worker", str(job_dir)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)


def run(job_dir, python=sys.executable):
    p = start(job_dir, python)
    out, err = p.communicate(timeout=300)
    events = [e for e in map(decode, out.splitlines()) if e]
    return p.returncode, events, err


def outputs(job_dir):
    return sorted(f for f in os.listdir(job_dir) if f != "job.json")


def test_run_streams_progress_and_writes_outputs(scene_dir, tmp_path):
    job_dir = make_job(scene_dir, tmp_path)
    rc, events, err = run(job_dir)
    assert rc == 0, err
    kinds = [e["event"] for e in events]
    assert kinds[-1] == "done"
    # the job's default runs twice (the visibility pass): pass1_network, pass2_network
    prog = [e for e in events if e["event"] == "progress" and e["stage"] == "pass1_network"]
    assert prog and prog[-1]["done"] == prog[-1]["total"] > 0
    assert all(set(e) >= {"done", "total", "eta_s"} for e in prog)
    # every stage the worker reports has a span of the add-on's progress bar and a label, and
    # the spans follow one another in the order the stages come
    wr = importlib.import_module("surfacenet_addon.worker_client")  # stdlib only: no bpy needed
    stages = list(dict.fromkeys(e["stage"] for e in events if e["event"] == "progress"))
    assert {"pass1_extract", "pass2_network", "extract", "write"} <= set(stages)
    assert set(stages) <= set(wr.STAGE_SPANS) and set(stages) <= set(wr.STAGE_LABELS), stages
    starts = [wr.STAGE_SPANS[st][0] for st in stages if not st.endswith("select")]  # select: before and after load
    assert starts == sorted(starts), stages
    done = events[-1]
    for key in ("ply", "cache", "report"):
        assert os.path.isfile(done[key]) and os.path.dirname(done[key]) == str(job_dir)
    report = json.load(open(done["report"]))
    assert report["points"] == done["points"]
    assert report["cubes_processed"] + report["cubes_unseen"] + report["cubes_rejected"] == report["cubes_in_volume"]
    assert set(report["seconds"]) >= {"load", "select", "network", "extract", "write", "total"}
    assert not [f for f in os.listdir(job_dir) if "tmp" in f]


def test_cancel_file_stops_without_outputs(scene_dir, tmp_path):
    job_dir = make_job(scene_dir, tmp_path)
    (job_dir / "cancel").write_text("")
    rc, events, _ = run(job_dir)
    assert rc == 3 and events[-1]["event"] == "cancelled"
    assert outputs(job_dir) == ["cancel"]


@pytest.mark.parametrize("sig,expect_rc", [(signal.SIGTERM, 3), (signal.SIGKILL, -9)])
def test_signal_mid_run_leaves_nothing_half_written(scene_dir, tmp_path, sig, expect_rc):
    job_dir = make_job(scene_dir, tmp_path)
    p = start(job_dir)
    # Wait for the first network progress event, then stop it.
    for line in p.stdout:
        e = decode(line)
        if e and e["event"] == "progress" and e["stage"].endswith("network"):
            break
    p.send_signal(sig)
    rest = p.stdout.read()
    p.wait(timeout=60)
    assert p.returncode == expect_rc
    if sig == signal.SIGTERM:
        assert [e for e in map(decode, rest.splitlines()) if e][-1]["event"] == "cancelled"
    assert outputs(job_dir) == []


def _missing_image(d):
    d["cameras"][2]["image"] = "/nonexistent/view.png"


def _wrong_size(d):
    d["cameras"][1]["width"] = 100


def _inverted_box(d):
    d["bbox"] = [1, 1, 1, 0, 0, 0]


def _one_view(d):
    d["cameras"] = d["cameras"][:1]


def _blind_camera(d):
    c = d["cameras"][3]
    c["t"] = [0.0, 0.0, -50.0]  # the volume is behind it


def _nan_rotation(d):
    d["cameras"][0]["R"][0][0] = float("nan")


def _skewed_rotation(d):
    d["cameras"][0]["R"][0][0] += 0.2


def _huge_grid(d):
    d["voxel_size"] = 0.0004


def _missing_weights(d):
    d["weights"] = "/nonexistent/weights.pt"


@pytest.mark.parametrize("edit,kind,words", [
    (_missing_image, "input", "/nonexistent/view.png"),
    (_wrong_size, "input", "100"),
    (_inverted_box, "input", "inverted"),
    (_one_view, "input", "two views"),
    (_blind_camera, "input", "view_003"),
    (_nan_rotation, "input", "NaN"),
    (_skewed_rotation, "input", "not a rotation"),
    (_huge_grid, "input", "voxel size"),
    (_missing_weights, "weights", "not found"),
])
def test_bad_input_gives_a_clear_error(scene_dir, tmp_path, edit, kind, words):
    job_dir = make_job(scene_dir, tmp_path, edit)
    rc, events, err = run(job_dir)
    assert rc == 2, err
    e = events[-1]
    assert e["event"] == "error" and e["kind"] == kind, e
    assert words in e["message"], e["message"]
    assert "Traceback" not in err
    assert outputs(job_dir) == []


def test_corrupt_weights(scene_dir, tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(os.urandom(2000))
    job_dir = make_job(scene_dir, tmp_path, lambda d: d.update(weights=str(bad)))
    rc, events, _ = run(job_dir)
    assert rc == 2 and events[-1]["kind"] == "weights" and "corrupt" in events[-1]["message"]


def test_memory_estimate_refuses_before_starting(scene_dir, tmp_path):
    from surfacenet_addon.errors import ResourceError
    from surfacenet_addon.job import load_job
    from surfacenet_addon.pipeline import reconstruct

    job = load_job(make_job(scene_dir, tmp_path))
    with pytest.raises(ResourceError, match="GB"):
        reconstruct(job.with_config(memory_budget=1e6))


def test_backend_without_torch(scene_dir, tmp_path):
    """The Blender venv's Python has no torch: the worker must say so, not crash."""
    blender_python = os.path.join(ROOT, ".venv", "bin", "python")
    if not os.path.exists(blender_python):
        pytest.fail(".venv (make setup) is missing")
    job_dir = make_job(scene_dir, tmp_path)
    rc, events, err = run(job_dir, python=blender_python)
    assert rc == 2, err
    assert events[-1]["event"] == "error" and "no torch" in events[-1]["message"]
