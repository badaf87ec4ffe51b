"""Every bad input gives a clear message and leaves the scene as it was."""
import os
import sys

import bpy
import pytest

from blender_helpers import add_volume, make_fake_backend, ring_scene, scene_fingerprint


def _fails(scene, match):
    before = scene_fingerprint(scene)
    with pytest.raises(RuntimeError, match=match):
        bpy.ops.surfacenet.reconstruct()
    assert scene_fingerprint(scene) == before
    st = bpy.context.window_manager.surfacenet
    assert st.message_is_error and not st.running
    print(st.message)
    return st.message


def test_no_cameras(empty_scene, addon):
    add_volume(empty_scene)
    _fails(empty_scene, "no cameras")


def test_single_camera(empty_scene, addon, tmp_path):
    ring_scene(empty_scene, tmp_path, n=4)
    for name in ("view01", "view02", "view03"):
        bpy.data.objects.remove(bpy.data.objects[name])
    _fails(empty_scene, "at least two cameras")


def test_orthographic_camera(empty_scene, addon, tmp_path):
    cams, _ = ring_scene(empty_scene, tmp_path)
    cams[2].data.type = "ORTHO"
    msg = _fails(empty_scene, "view02.*orthographic")
    assert "Perspective" in msg


def test_panoramic_camera(empty_scene, addon, tmp_path):
    cams, _ = ring_scene(empty_scene, tmp_path)
    cams[1].data.type = "PANO"
    _fails(empty_scene, "view01.*panoramic")


def test_camera_without_image(empty_scene, addon, tmp_path):
    cams, _ = ring_scene(empty_scene, tmp_path)
    cams[3].data.background_images.clear()
    _fails(empty_scene, "view03.*has no image")


def test_missing_image_file(empty_scene, addon, tmp_path):
    cams, _ = ring_scene(empty_scene, tmp_path)
    os.remove(tmp_path / "view00.png")
    _fails(empty_scene, "view00.*image file not found.*view00.png")


def test_no_volume(empty_scene, addon, tmp_path):
    _, vol = ring_scene(empty_scene, tmp_path)
    bpy.data.objects.remove(vol)
    _fails(empty_scene, "No volume.*'Volume'")


def test_volume_no_camera_sees(empty_scene, addon, tmp_path):
    _, vol = ring_scene(empty_scene, tmp_path)
    vol.location = (0, 0, -60)
    bpy.context.view_layer.update()
    _fails(empty_scene, "Volume 'Volume' is outside the cameras' views")


def test_grid_too_large(empty_scene, addon, tmp_path):
    ring_scene(empty_scene, tmp_path)
    empty_scene.surfacenet.voxel_size = 1e-5
    _fails(empty_scene, "grid is too large.*larger voxel size")


def test_backend_without_torch(empty_scene, addon, prefs, tmp_path):
    ring_scene(empty_scene, tmp_path)
    prefs.backend_python = sys.executable  # Blender's own venv: numpy, no torch, no cv2
    msg = _fails(empty_scene, "has no torch")
    assert "preferences" in msg


def test_backend_missing(empty_scene, addon, prefs, tmp_path):
    ring_scene(empty_scene, tmp_path)
    prefs.backend_python = str(tmp_path / "no" / "python")
    _fails(empty_scene, "Backend Python not found")


def test_check_backend_reports_missing(addon, prefs):
    prefs.backend_python = sys.executable
    with pytest.raises(RuntimeError, match=r"missing: torch.*cv2.*pip install torch opencv-python-headless"):
        bpy.ops.surfacenet.check_backend()


@pytest.mark.parametrize("mode, match", [
    ("crash", r"backend crashed \(exit code 1\).*Segmentation fault"),
    ("killed", r"backend was killed \(SIGKILL\)"),
    ("error", r"no two cameras see the volume"),
    ("internal", r"Backend error: internal error.*ZeroDivisionError"),
    ("notorch", r"has no module 'torch'"),
])
def test_worker_failures(empty_scene, addon, prefs, tmp_path, mode, match):
    ring_scene(empty_scene, tmp_path)
    prefs.backend_python = make_fake_backend(tmp_path, mode)
    _fails(empty_scene, match)
