"""Reference images (background image, per-camera choice, packed, relative, resized) and
the job the scene becomes."""
import json
import os

import bpy
import numpy as np
import pytest

from blender_helpers import make_fake_backend, ring_scene, scene_fingerprint, write_png


def _prepare(addon, scene):
    rc = addon.operators.reconstruct
    cfg = addon.operators.preferences.backend_config(bpy.context)
    cfg.python = make_fake_backend(__import__("pathlib").Path(cfg.resolved_cache_dir()), "done")
    return rc.prepare_job(scene, rc.options_from_scene(scene), cfg)


def test_job_file(empty_scene, addon, tmp_path):
    cams, vol = ring_scene(empty_scene, tmp_path)
    prepared = _prepare(addon, empty_scene)
    with open(os.path.join(prepared.job_dir, "job.json")) as f:
        job = json.load(f)
    assert [c["name"] for c in job["cameras"]] == [c.name for c in cams]
    assert job["voxel_size"] == pytest.approx(0.05) and job["cube_size"] == 32 and job["device"] == "cpu"
    np.testing.assert_allclose(job["bbox"], [-0.5, -0.5, -0.5, 0.5, 0.5, 0.5], atol=1e-6)
    sr = addon.operators.scene_reader
    K, W, H = sr.intrinsics(cams[0].data, empty_scene)
    np.testing.assert_allclose(job["cameras"][0]["K"], K)
    assert all(os.path.isabs(c["image"]) and os.path.isfile(c["image"]) for c in job["cameras"])
    assert (job["tau"], job["gamma"], job["beta"], job["nv"]) == (pytest.approx(0.55), pytest.approx(0.6), None, 5)
    # the backend reads it back
    from importlib import import_module

    loaded = import_module(addon.__name__ + ".surfacenet_addon.job").load_job(prepared.job_dir)
    assert len(loaded.cameras) == 4
    assert job["visibility_pass"] is True and loaded.visibility_pass is True  # on by default
    # the panel's Visibility Pass reaches the job: off, the worker runs once
    empty_scene.surfacenet.visibility_pass = False
    again = import_module(addon.__name__ + ".surfacenet_addon.job").load_job(_prepare(addon, empty_scene).job_dir)
    assert again.visibility_pass is False
    # and the panel's Scene Up (auto by default) reaches the job
    assert job["up"] == "auto" and loaded.up == "auto"
    empty_scene.surfacenet.scene_up = "-x"
    turned = import_module(addon.__name__ + ".surfacenet_addon.job").load_job(_prepare(addon, empty_scene).job_dir)
    assert turned.up == "-x"


def test_two_jobs_never_share_a_folder(empty_scene, addon, tmp_path):
    ring_scene(empty_scene, tmp_path)
    a, b = _prepare(addon, empty_scene), _prepare(addon, empty_scene)
    assert a.job_dir != b.job_dir and os.path.isdir(a.job_dir) and os.path.isdir(b.job_dir)


def test_packed_image_written_to_job(empty_scene, addon, tmp_path):
    cams, _ = ring_scene(empty_scene, tmp_path)
    img = cams[1].data.background_images[0].image
    img.pack()
    os.remove(tmp_path / "view01.png")
    before = scene_fingerprint(empty_scene)
    prepared = _prepare(addon, empty_scene)
    cam = next(c for c in prepared.job.cameras if c.name == "view01")
    assert cam.image_path.startswith(prepared.job_dir) and os.path.isfile(cam.image_path)
    assert scene_fingerprint(empty_scene) == before  # still packed, nothing unpacked
    assert img.packed_file is not None


def test_relative_image_path(empty_scene, addon, tmp_path):
    cams, _ = ring_scene(empty_scene, tmp_path)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "scene.blend"))
    img = cams[0].data.background_images[0].image
    img.filepath = "//view00.png"
    c = addon.operators.scene_reader.read_camera(cams[0], empty_scene, None)
    assert c.image_path == str(tmp_path / "view00.png")


def test_per_camera_image_choice(empty_scene, addon, tmp_path):
    cams, _ = ring_scene(empty_scene, tmp_path)
    other = bpy.data.images.load(write_png(str(tmp_path / "other.png"), 64, 48, seed=9))
    cams[2].surfacenet_image = other
    assert addon.operators.scene_reader.read_camera(cams[2], empty_scene, None).image_path == str(tmp_path / "other.png")
    cams[3].data.background_images.clear()
    cams[3].surfacenet_image = other  # a camera without background image, but a chosen photo
    assert addon.operators.scene_reader.read_camera(cams[3], empty_scene, None).image_path.endswith("other.png")


def test_image_of_another_aspect(empty_scene, addon, tmp_path):
    cams, _ = ring_scene(empty_scene, tmp_path)
    cams[0].surfacenet_image = bpy.data.images.load(write_png(str(tmp_path / "wide.png"), 100, 40))
    with pytest.raises(addon.surfacenet_addon.errors.InputError, match="view00.*100×40.*64×48"):
        addon.operators.scene_reader.read_camera(cams[0], empty_scene, None)


def test_selected_cameras_only(empty_scene, addon, tmp_path):
    cams, _ = ring_scene(empty_scene, tmp_path)
    cams[0].data.type = "ORTHO"  # not selected: not used, not an error
    sr = addon.operators.scene_reader
    got = sr.read_cameras(empty_scene, None, selected_only=True, selected=cams[1:3])
    assert [c.name for c in got] == ["view01", "view02"]


def test_empty_as_volume(empty_scene, addon, tmp_path):
    ring_scene(empty_scene, tmp_path)
    bpy.data.objects.remove(bpy.data.objects["Volume"])
    e = bpy.data.objects.new("Box", None)
    e.empty_display_type = "CUBE"
    e.empty_display_size = 0.5
    e.scale = (1.0, 2.0, 0.5)
    e.location = (0.1, 0, 0)
    empty_scene.collection.objects.link(e)
    bpy.context.view_layer.update()
    sr = addon.operators.scene_reader
    np.testing.assert_allclose(sr.volume_bbox(e), [-0.4, -1.0, -0.25, 0.6, 1.0, 0.25], atol=1e-6)
    empty_scene.surfacenet.volume_object = e
    assert sr.find_volume(empty_scene, empty_scene.surfacenet.volume_object) == e


def test_estimate(addon):
    est = addon.surfacenet_addon.run_estimate
    e = est.estimate((1.0, 1.0, 0.5), 0.01, 32, 5)
    assert e.grid == (100, 100, 50) and e.voxels == 500_000
    assert e.cubes == 4 * 4 * 2  # cores of 26 voxels
    re = addon.surfacenet_addon.run_estimate  # the CLI's table, for this machine's CPU
    kind = re.cpu_kind()
    assert e.seconds == pytest.approx(32 * 5 * re.SECONDS_PER_CUBE_PAIR[(kind, re.default_precision(kind))])
    assert est.estimate((1, 1, 1), 0.01, 64, 5).cubes == 2 * 2 * 2
    assert est.estimate((1, 1, 1), 1e-4, 32, 5).too_large


def test_common_view_volume(empty_scene, addon, prefs, tmp_path):
    """Volume mode 'Common View': the region every camera sees."""
    cams, vol = ring_scene(empty_scene, tmp_path, n=6)
    bpy.data.objects.remove(vol)
    empty_scene.surfacenet.volume_mode = "FRUSTA"
    empty_scene.surfacenet.voxel_size = 0.1
    rc = addon.operators.reconstruct
    opts = rc.options_from_scene(empty_scene)
    read = addon.operators.scene_reader.read_cameras(empty_scene, None)
    bbox, name = rc.volume_of(empty_scene, opts, read)
    assert np.all(bbox[:3] < 0) and np.all(bbox[3:] > 0)  # holds the point they all look at
    assert np.all(bbox[3:] - bbox[:3] < 6.0)  # and is bounded by the ring
    prefs.backend_python = make_fake_backend(tmp_path, "done")
    prepared = rc.prepare_job(empty_scene, opts, addon.operators.preferences.backend_config(bpy.context))
    np.testing.assert_allclose(prepared.job.bbox, bbox)


def test_cameras_not_seeing_the_volume_are_left_out(empty_scene, addon, tmp_path):
    cams, _ = ring_scene(empty_scene, tmp_path, n=5)
    cams[4].rotation_euler.rotate_axis("X", 3.0)  # looks away
    bpy.context.view_layer.update()
    prepared = _prepare(addon, empty_scene)
    assert [c.name for c in prepared.job.cameras] == ["view00", "view01", "view02", "view03"]
    assert any("left out: view04" in w for w in prepared.warnings)
