"""Import Dataset: calibrated photos → cameras whose K, R, t (read back by the scene reader)
are the dataset's, with the photos as background images, and a Volume the cameras see."""
import math
import os

import bpy
import numpy as np
import pytest

from blender_helpers import write_png

SHARED = os.environ.get("SURFACENET_SHARED_DATA",
                        os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "..", "shared", "data"))


def _shared(name):
    path = os.path.join(SHARED, name)
    if not os.path.isdir(path):
        pytest.skip(f"shared dataset {name} not present")
    return path


def _check_round_trip(addon, scene, cams, every=1):
    sr = addon.operators.scene_reader
    for cam in cams[::every]:
        obj = bpy.data.objects[cam.name]
        assert obj.type == "CAMERA" and obj.data.show_background_images
        img = sr.reference_image(obj)
        assert img is not None and os.path.samefile(bpy.path.abspath(img.filepath), cam.image_path)
        back = sr.read_camera(obj, scene, None)
        np.testing.assert_allclose(back.K, cam.K, rtol=2e-5, atol=1e-3)
        np.testing.assert_allclose(back.R, cam.R, atol=2e-5)
        scale = max(1.0, float(np.linalg.norm(cam.t)))
        np.testing.assert_allclose(back.t, cam.t, atol=2e-5 * scale)
        assert (back.width, back.height) == (cam.width, cam.height)
    vol = sr.find_volume(scene, scene.surfacenet.volume_object)
    bbox = sr.volume_bbox(vol)
    all_cams = sr.read_cameras(scene, None)
    assert len(sr.cameras_seeing(bbox, all_cams)) >= 2
    return bbox


def test_middlebury(empty_scene, addon):
    path = os.path.join(_shared("middlebury_templeSparseRing"), "templeSR_par.txt")
    imp = addon.operators.import_dataset
    cams, bbox, _hint, name, _w = imp.read_dataset(path)
    assert bpy.ops.surfacenet.import_dataset(filepath=path) == {"FINISHED"}
    assert len([o for o in empty_scene.objects if o.type == "CAMERA"]) == 16
    got = _check_round_trip(addon, empty_scene, cams)
    np.testing.assert_allclose(got, bbox, atol=1e-6)  # the README's box
    assert empty_scene.render.resolution_x == 640 and empty_scene.render.pixel_aspect_x != 1.0


def test_nerf(empty_scene, addon):
    path = os.path.join(_shared("nerf_synthetic_lego"), "transforms_train.json")
    cams, *_ = addon.operators.import_dataset.read_dataset(path)
    assert bpy.ops.surfacenet.import_dataset(filepath=path) == {"FINISHED"}
    bbox = _check_round_trip(addon, empty_scene, cams, every=17)
    centre = (bbox[:3] + bbox[3:]) / 2
    assert np.linalg.norm(centre) < 0.5 and 1.0 < (bbox[3] - bbox[0]) < 6.0  # around the lego at the origin


def test_dtu_folder(empty_scene, addon):
    path = _shared("dtu_scan9")
    cams, *_ = addon.operators.import_dataset.read_dataset(path, "dtu")
    assert bpy.ops.surfacenet.import_dataset(filepath=path + os.sep, directory=path + os.sep, format="dtu") == {"FINISHED"}
    _check_round_trip(addon, empty_scene, cams, every=12)


def _rot(rx, ry, rz):
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rx @ Ry @ Rz


def _quat(R):
    w = math.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    return w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)


def test_colmap_text(empty_scene, addon, tmp_path):
    """A COLMAP project: sparse/0/{cameras,images,points3D}.txt and images/."""
    (tmp_path / "images").mkdir()
    model = tmp_path / "sparse" / "0"
    model.mkdir(parents=True)
    W, H = 96, 64
    Ks = {1: ("PINHOLE", [80.0, 82.0, 47.0, 33.5]), 2: ("SIMPLE_RADIAL", [78.0, 48.5, 31.0, 0.0])}
    (model / "cameras.txt").write_text("# Camera list\n" + "".join(
        f"{cid} {m} {W} {H} {' '.join(map(str, p))}\n" for cid, (m, p) in Ks.items()))
    lines, expect = ["# Image list", "#   POINTS2D"], []
    for i in range(4):
        a = 2 * math.pi * i / 4
        C = np.array([3 * math.cos(a), 3 * math.sin(a), 1.0])
        fwd = -C / np.linalg.norm(C)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        R = np.stack([right, down, fwd]) @ _rot(0.01 * i, 0.02, -0.01)
        t = -R @ C
        q = _quat(R)
        write_png(str(tmp_path / "images" / f"img{i}.png"), W, H, seed=i)
        lines.append(f"{i + 1} {' '.join(f'{v:.12f}' for v in (*q, *t))} {1 + i % 2} img{i}.png")
        lines.append("" if i % 2 else "10.0 20.0 -1 30.0 40.0 -1")
        expect.append((f"img{i}", R, t, 1 + i % 2))
    (model / "images.txt").write_text("\n".join(lines) + "\n")
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.4, 0.4, (50, 3))
    (model / "points3D.txt").write_text("".join(f"{k} {x} {y} {z} 128 128 128 0.5 1 0\n" for k, (x, y, z) in enumerate(pts)))

    imp = addon.operators.import_dataset
    cams, bbox, _h, name, warnings = imp.read_dataset(str(tmp_path))
    assert [c.name for c in cams] == [e[0] for e in expect] and not warnings
    for c, (_n, R, t, cid) in zip(cams, expect):
        np.testing.assert_allclose(c.R, R, atol=1e-9)
        np.testing.assert_allclose(c.t, t, atol=1e-9)
        K = c.K
        if cid == 1:
            np.testing.assert_allclose([K[0, 0], K[1, 1], K[0, 2], K[1, 2]], Ks[1][1])
    assert np.all(bbox[:3] > -0.5) and np.all(bbox[3:] < 0.5)
    # Blender has one render size and pixel aspect per scene: the first camera sets them and
    # a camera with another pixel aspect is imported with a warning; the first is exact.
    assert bpy.ops.surfacenet.import_dataset(filepath=str(model / "cameras.txt")) == {"FINISHED"}
    sr = addon.operators.scene_reader
    back = sr.read_camera(bpy.data.objects["img0"], empty_scene, None)
    np.testing.assert_allclose(back.K, cams[0].K, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(back.R, cams[0].R, atol=1e-5)


def test_colmap_fisheye_rejected(addon, tmp_path):
    (tmp_path / "cameras.txt").write_text("1 OPENCV_FISHEYE 10 10 5 5 5 5 0 0 0 0\n")
    (tmp_path / "images.txt").write_text("1 1 0 0 0 0 0 0 1 a.png\n\n")
    with pytest.raises(addon.surfacenet_addon.errors.InputError, match="fisheye"):
        addon.operators.import_dataset.read_dataset(str(tmp_path))


def test_import_bad_path(empty_scene, addon, tmp_path):
    with pytest.raises(RuntimeError, match="cannot tell the dataset format|not found"):
        bpy.ops.surfacenet.import_dataset(filepath=str(tmp_path / "nothing.txt"))
    assert len(empty_scene.objects) == 0
