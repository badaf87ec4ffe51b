"""K, R, t from Blender cameras against bpy_extras.object_utils.world_to_camera_view."""
import math

import bpy
import numpy as np
import pytest
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

from blender_helpers import add_camera


def _oracle(scene, cam_obj, pts):
    """Pixels (u, v) of points by Blender's own camera view: u = x·W, v = (1 − y)·H."""
    W = scene.render.resolution_x * scene.render.resolution_percentage // 100
    H = scene.render.resolution_y * scene.render.resolution_percentage // 100
    out = []
    for p in pts:
        x, y, z = world_to_camera_view(scene, cam_obj, Vector(p))
        out.append((x * W, (1 - y) * H, z))
    return np.array(out)


def _points_in_view(cam_obj, n=60, seed=0):
    rng = np.random.default_rng(seed)
    M = np.array(cam_obj.matrix_world.normalized())
    local = np.stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-1.2, 1.2, n), -rng.uniform(2, 8, n)], 1)
    return local @ M[:3, :3].T + M[:3, 3]


CASES = {
    "default": {},
    "shifted": {"shift_x": 0.12, "shift_y": -0.2},
    "vertical_fit": {"sensor_fit": "VERTICAL", "sensor_height": 20.0},
    "horizontal_fit_portrait": {"sensor_fit": "HORIZONTAL", "res": (120, 200)},
    "auto_portrait": {"res": (120, 200), "shift_y": 0.1},
    "non_square_pixels": {"pixel_aspect": (1.0, 1.6), "shift_x": -0.1, "shift_y": 0.05},
    "non_square_pixels_x": {"pixel_aspect": (1.7, 1.0), "sensor_fit": "VERTICAL", "shift_y": 0.1},
    "auto_non_square_portrait": {"pixel_aspect": (2.5, 1.0), "res": (160, 120)},
    # 330×250 at 30 % is exactly 99×75. (Where the percentage does not divide evenly, the
    # renderer uses the rounded size while view_frame keeps the unscaled aspect, and the two
    # differ by under a pixel; the reader follows the renderer.)
    "scaled_down": {"percentage": 30, "res": (330, 250), "shift_x": 0.07},
    "scaled_down_half_vertical": {"percentage": 50, "res": (200, 300), "sensor_fit": "VERTICAL"},
    "fov_lens_scaled_object": {"lens": 18.0, "obj_scale": (2.0, 0.5, 3.0)},
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_projection_matches_blender(empty_scene, addon, case):
    sr = addon.operators.scene_reader
    c = CASES[case]
    scene = empty_scene
    scene.render.resolution_x, scene.render.resolution_y = c.get("res", (320, 240))
    scene.render.resolution_percentage = c.get("percentage", 100)
    scene.render.pixel_aspect_x, scene.render.pixel_aspect_y = c.get("pixel_aspect", (1.0, 1.0))
    cam = add_camera(scene, "cam", (3.0, -4.0, 2.0), target=(0.2, 0.1, 0.3), lens=c.get("lens", 35.0))
    for k in ("shift_x", "shift_y", "sensor_fit", "sensor_height"):
        if k in c:
            setattr(cam.data, k, c[k])
    cam.rotation_euler.rotate_axis("Z", math.radians(17))  # a roll, so the image axes are not world-aligned
    if "obj_scale" in c:
        cam.scale = c["obj_scale"]
    bpy.context.view_layer.update()

    K, W, H = sr.intrinsics(cam.data, scene)
    R, t = sr.extrinsics(cam)
    assert (W, H) == sr.render_size(scene)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)
    pts = _points_in_view(cam)
    x = pts @ R.T + t
    uv = (x @ K.T)[:, :2] / x[:, 2:3]
    ref = _oracle(scene, cam, pts)
    np.testing.assert_allclose(x[:, 2], ref[:, 2], rtol=1e-5, atol=1e-5)  # depth along the view axis
    np.testing.assert_allclose(uv, ref[:, :2], atol=2e-3 * max(W, H) / 100)


def test_image_corners(empty_scene, addon):
    """The frame's corners project to (0, 0) and (W, H): the image spans [0, W] × [0, H]."""
    sr = addon.operators.scene_reader
    scene = empty_scene
    scene.render.resolution_x, scene.render.resolution_y = 200, 100
    cam = add_camera(scene, "cam", (0, -5, 0), target=(0, 0, 0))
    cam.data.shift_x = 0.1
    bpy.context.view_layer.update()
    K, W, H = sr.intrinsics(cam.data, scene)
    R, t = sr.extrinsics(cam)
    frame = [cam.matrix_world @ (v * 3) for v in cam.data.view_frame(scene=scene)]  # top-right, bottom-right, bottom-left, top-left
    x = np.array(frame) @ R.T + t
    uv = (x @ K.T)[:, :2] / x[:, 2:3]
    np.testing.assert_allclose(uv, [[W, 0], [W, H], [0, H], [0, 0]], atol=1e-6 * W)


def test_reference_image_scales_K(empty_scene, addon, tmp_path):
    """An image half the render size halves K's rows (same aspect)."""
    from blender_helpers import write_png

    sr = addon.operators.scene_reader
    scene = empty_scene
    scene.render.resolution_x, scene.render.resolution_y = 320, 240
    p = write_png(str(tmp_path / "half.png"), 160, 120)
    cam = add_camera(scene, "cam", (0, -5, 1), image_path=p)
    K, W, H = sr.intrinsics(cam.data, scene)
    c = sr.read_camera(cam, scene, None)
    assert (c.width, c.height) == (160, 120)
    np.testing.assert_allclose(c.K[:2], K[:2] / 2)
    assert c.image_path == p
