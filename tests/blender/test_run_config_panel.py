"""The panel builds the run configuration: its defaults are RunConfig's, and the job.json a
Reconstruct writes is the RunConfig of the scene's settings and the preferences."""
import os
from importlib import import_module
from pathlib import Path

import bpy

from blender_helpers import make_fake_backend, ring_scene


def test_a_new_scenes_settings_are_the_run_configurations_defaults(empty_scene, addon):
    rc = import_module(addon.__name__ + ".surfacenet_addon.run_config")
    s, d = empty_scene.surfacenet, rc.RunConfig()
    # Blender's float properties are float32: equal to float32 precision.
    assert abs(s.tau - d.params.tau) < 1e-6 and abs(s.gamma - d.params.gamma) < 1e-6
    assert (s.nv, s.subvoxel, s.use_adaptive) == (d.params.nv, d.params.subvoxel, d.params.beta is not None)
    assert abs(s.tau - 0.6) < 1e-6 and abs(s.beta - rc.ADAPTIVE_BETA) < 1e-6
    assert (int(s.cube_size), s.visibility_pass, s.scene_up) == (d.cube_size, d.visibility_pass, d.up)
    assert s.backdrop_hull is d.backdrop_hull is True


def test_the_job_file_holds_the_scenes_run_configuration(empty_scene, addon, tmp_path):
    ring_scene(empty_scene, tmp_path)
    s = empty_scene.surfacenet
    s.tau, s.gamma, s.nv, s.use_adaptive, s.beta = 0.55, 0.4, 3, True, 2.5
    s.subvoxel, s.visibility_pass, s.scene_up, s.backdrop_hull = False, False, "-y", False
    reconstruct = addon.operators.reconstruct
    cfg = addon.operators.preferences.backend_config(bpy.context)
    cfg.python = make_fake_backend(Path(cfg.resolved_cache_dir()), "done")
    prepared = reconstruct.prepare_job(empty_scene, reconstruct.options_from_scene(empty_scene), cfg)
    job = import_module(addon.__name__ + ".surfacenet_addon.job").load_job(os.path.join(prepared.job_dir, "job.json"))
    rc = import_module(addon.__name__ + ".surfacenet_addon.run_config")
    want = rc.RunConfig(params=rc.Params(tau=0.55, gamma=0.4, beta=2.5, nv=3, subvoxel=False), visibility_pass=False,
                        backdrop_hull=False, up="-y", device=cfg.device, weights=cfg.weights)
    got = job.config
    assert abs(got.params.tau - 0.55) < 1e-6 and abs(got.params.gamma - 0.4) < 1e-6
    got.params.tau, got.params.gamma = 0.55, 0.4  # float32 properties
    assert got == want
