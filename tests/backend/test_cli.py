"""The command line, end to end: reconstruct and evaluate."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import shared_dataset
from e2e_fixtures import tiny_scene, untrained_weights
from surfacenet_addon import cli
from surfacenet_addon.network import weights
from surfacenet_addon.io.ply import read_ply

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def run_cli(*args):
    env = dict(os.environ, PYTHONPATH=ROOT, SURFACENET_THREADS="2")
    return subprocess.run([sys.executable, "-m", "surfacenet_addon", *args], capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)


def test_no_weights_means_no_run(tmp_path, monkeypatch, capsys):
    """Without shipped weights and without --weights the CLI says so and stops: it never
    falls back to random weights."""
    tiny_scene(tmp_path)
    monkeypatch.setattr(weights, "SHIPPED_WEIGHTS", str(tmp_path / "not_shipped.pt"))
    out = tmp_path / "points.ply"
    rc = cli.main(["reconstruct", str(tmp_path / "scene" / "job.json"), "--out", str(out), "--quiet"])
    assert rc == 2
    assert "no trained weights" in capsys.readouterr().err
    assert not out.exists()


def test_reconstruct_and_evaluate_a_generated_scene(tmp_path):
    # An untrained network at τ 0.01 without ray pooling: whatever it predicts, the voxels the
    # views see come out as points, so the checks on them always run.
    job = tiny_scene(tmp_path)
    w = untrained_weights(tmp_path)
    out = tmp_path / "out" / "points.ply"
    rep = tmp_path / "report.json"
    r = run_cli("reconstruct", str(tmp_path / "scene" / "job.json"), "--format", "json", "--out", str(out),
                "--weights", w, "--nv", "2", "--report", str(rep), "--tau", "0.01", "--gamma", "0")
    assert r.returncode == 0, r.stderr
    assert "time per stage" in r.stderr and "ETA" in r.stderr
    pts, cols, _ = read_ply(str(out))
    report = json.load(open(rep))
    assert report["points"] == len(pts)
    assert report["params"]["nv"] == 2 and report["precision"] in ("bfloat16", "float32")
    assert "first_pass_seconds" in report["visibility_pass"]  # two runs by default
    assert os.path.exists(tmp_path / "out" / "points.npz")
    assert len(pts) > 0
    lo, hi = job.bbox[:3], job.bbox[3:]
    assert np.all(pts >= lo - 1e-6) and np.all(pts <= hi + 1e-6)
    assert cols is not None and cols.shape == pts.shape
    e = run_cli("evaluate", str(out), "--reference", str(tmp_path / "scene" / "reference.npy"), "--voxel-size", str(job.voxel_size))
    assert e.returncode == 0, e.stderr
    res = json.loads(e.stdout)
    assert {"accuracy_mean", "accuracy_median", "completeness_mean", "completeness_median", "accuracy_mean_vox"} <= set(res)


@pytest.mark.slow  # the real network on a shared data set
def test_reconstruct_dino_sparse_ring(tmp_path):
    path = shared_dataset("middlebury_dinoSparseRing")
    w = untrained_weights(tmp_path)
    out = tmp_path / "dino.ply"
    r = run_cli("reconstruct", os.path.join(path, "dinoSR_par.txt"), "--format", "middlebury", "--voxel-size", "0.0025",
                "--out", str(out), "--weights", w, "--nv", "2", "--views",
                ",".join(f"dinoSR{i:04d}" for i in (1, 2, 3, 5, 9, 13)), "--quiet")
    assert r.returncode == 0, r.stderr
    assert out.exists()


def test_reconstruct_reports_bad_input_cleanly(tmp_path):
    tiny_scene(tmp_path)
    r = run_cli("reconstruct", str(tmp_path / "scene" / "job.json"), "--bbox", "0", "0", "0", "-1", "1", "1",
                "--voxel-size", "0.05", "--weights", untrained_weights(tmp_path), "--out", str(tmp_path / "x.ply"))
    assert r.returncode == 2
    assert "inverted along x" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x.ply").exists()
    r = run_cli("reconstruct", str(tmp_path / "nowhere"), "--format", "middlebury")
    assert r.returncode == 2 and "not found" in r.stderr
    # the visibility pass needs the whole first pass
    r = run_cli("reconstruct", str(tmp_path / "scene" / "job.json"), "--visibility-pass", "--shard", "1/2",
                "--weights", untrained_weights(tmp_path), "--out", str(tmp_path / "y.ply"))
    assert r.returncode == 2 and "cannot run on a shard" in r.stderr and not (tmp_path / "y.ply").exists()
    # unasked, a shard runs one pass and says so
    r = run_cli("reconstruct", str(tmp_path / "scene" / "job.json"), "--shard", "1/2", "--nv", "2",
                "--weights", untrained_weights(tmp_path), "--out", str(tmp_path / "z.ply"))
    assert r.returncode == 0 and "a shard runs without the visibility pass" in r.stderr, r.stderr
    assert "visibility_pass" not in json.load(open(tmp_path / "z.report.json"))
