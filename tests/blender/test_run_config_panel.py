"""The panel builds the run configuration: its defaults are RunConfig's, and the job.json a
Reconstruct writes is the RunConfig of the scene's settings and the preferences; the batch
script's options override the scene's settings."""
import dataclasses
import importlib.util
import os
import sys
from importlib import import_module
from pathlib import Path

import bpy
import pytest

from blender_helpers import ROOT, make_fake_backend, ring_scene


def test_a_new_scenes_settings_are_the_run_configurations_defaults(empty_scene, addon):
    rc = import_module(addon.__name__ + ".surfacenet_addon.run_config")
    s, d = empty_scene.surfacenet, rc.RunConfig()
    # Blender's float properties are float32: equal to float32 precision.
    assert abs(s.tau - d.params.tau) < 1e-6 and abs(s.gamma - d.params.gamma) < 1e-6
    assert (s.nv, s.subvoxel, s.use_adaptive) == (d.params.nv, d.params.subvoxel, d.params.beta is not None)
    assert abs(s.tau - d.params.tau) < 1e-6 and abs(s.beta - rc.ADAPTIVE_BETA) < 1e-6
    assert (int(s.cube_size), s.visibility_pass, s.scene_up) == (d.cube_size, d.visibility_pass, d.up)
    assert s.backdrop_hull is d.backdrop_hull is True
    assert s.verify is d.verify is True and abs(s.verify_min - d.params.verify_min) < 1e-6
    assert abs(s.verify_share - d.params.verify_share) < 1e-6
    result = bpy.data.objects.new("not_a_result", None).surfacenet
    assert abs(result.verify_min - d.params.verify_min) < 1e-6 and result.verified is False


def test_the_job_file_holds_the_scenes_run_configuration(empty_scene, addon, tmp_path):
    ring_scene(empty_scene, tmp_path)
    s = empty_scene.surfacenet
    s.tau, s.gamma, s.nv, s.use_adaptive, s.beta = 0.55, 0.4, 3, True, 2.5
    s.subvoxel, s.visibility_pass, s.scene_up, s.backdrop_hull = False, False, "-y", False
    s.verify, s.verify_min, s.verify_share = False, -0.25, 0.5
    reconstruct = addon.operators.reconstruct
    cfg = addon.operators.preferences.backend_config(bpy.context)
    cfg.python = make_fake_backend(Path(cfg.resolved_cache_dir()), "done")
    prepared = reconstruct.prepare_job(empty_scene, reconstruct.options_from_scene(empty_scene), cfg)
    job = import_module(addon.__name__ + ".surfacenet_addon.job").load_job(os.path.join(prepared.job_dir, "job.json"))
    rc = import_module(addon.__name__ + ".surfacenet_addon.run_config")
    want = rc.RunConfig(params=rc.Params(tau=0.55, gamma=0.4, beta=2.5, nv=3, subvoxel=False, verify_min=-0.25,
                                         verify_share=0.5),
                        visibility_pass=False, backdrop_hull=False, verify=False, up="-y", device=cfg.device,
                        weights=cfg.weights)
    got = job.config
    assert abs(got.params.tau - 0.55) < 1e-6 and abs(got.params.gamma - 0.4) < 1e-6
    got.params.tau, got.params.gamma = 0.55, 0.4  # float32 properties
    assert got == want


def test_a_result_keeps_its_runs_verification_threshold(empty_scene, addon, prefs, tmp_path):
    ring_scene(empty_scene, tmp_path)
    empty_scene.surfacenet.verify_min = 0.5
    prefs.backend_python = make_fake_backend(tmp_path, "done")
    assert bpy.ops.surfacenet.reconstruct() == {"FINISHED"}
    s = bpy.context.active_object.surfacenet
    assert s.verify_min == 0.5
    assert s.verified is False  # the fake worker's cache holds no verification


def _batch_script():
    spec = importlib.util.spec_from_file_location("batch_reconstruct", os.path.join(ROOT, "batch_reconstruct.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_batch_scripts_options_override_the_scenes_run_configuration(empty_scene, addon, monkeypatch, capsys):
    monkeypatch.setattr(sys, "path", [*sys.path])  # parse_args puts the repository on it
    batch = _batch_script()
    s = empty_scene.surfacenet
    s.tau, s.verify_min = 0.55, 0.25
    scene = addon.operators.reconstruct.options_from_scene(empty_scene).config

    def config(*args):
        return batch.scene_options(addon, empty_scene, batch.parse_args(list(args))).config

    assert config() == scene and scene.verify is True and scene.params.verify_min == 0.25
    got = config("--no-verify", "--verify-min", "-0.5", "--verify-share", "0.75")
    assert got == scene.replaced(verify=False, params=dataclasses.replace(scene.params, verify_min=-0.5,
                                                                          verify_share=0.75))
    s.verify = False
    assert config().verify is False and config("--verify").verify is True
    with pytest.raises(SystemExit) as e:
        batch.parse_args(["--verify-min", "1.5"])
    assert e.value.code == 2 and "--verify-min must be in [-1, 1], got 1.5" in capsys.readouterr().err
