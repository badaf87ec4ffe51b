"""Dataset readers on the shared data (skipped where absent) and on broken files made here."""
import json
import os
import sys

import cv2
import numpy as np
import pytest
from conftest import shared_dataset

from surfacenet_addon.geometry.camera import Camera
from surfacenet_addon.io.datasets import READERS, Dataset, guess_format, load_dataset
from surfacenet_addon.io.datasets.dtu import decompose_projection
from surfacenet_addon.errors import InputError
from surfacenet_addon.io.images import load_image_with_alpha
from surfacenet_addon.job import Job


def assert_inside(cam: Camera, point):
    uv, depth = cam.project(np.asarray(point, dtype=np.float64)[None])
    assert depth[0] > 0, f"{cam.name}: depth {depth[0]}"
    u, v = uv[0]
    assert 0 <= u < cam.width and 0 <= v < cam.height, f"{cam.name}: ({u:.1f}, {v:.1f})"
    return u, v


def bbox_centre(ds: Dataset):
    return (ds.bbox[:3] + ds.bbox[3:]) / 2


# Middlebury

MIDDLEBURY = {
    # folder: (README bbox, fx, fy, cx, cy)
    "middlebury_dinoSparseRing": (
        [-0.061897, -0.018874, -0.057845, 0.010897, 0.068227, 0.015495], 3310.4, 3325.5, 316.73, 200.55),
    "middlebury_templeSparseRing": (
        [-0.073568, 0.021728, -0.012445, 0.028855, 0.181892, 0.062736], 1520.4, 1525.9, 302.32, 246.87),
}


@pytest.mark.parametrize("folder", sorted(MIDDLEBURY))
def test_middlebury(folder):
    path = shared_dataset(folder)
    bbox, fx, fy, cx, cy = MIDDLEBURY[folder]
    assert guess_format(path) == "middlebury"
    ds = load_dataset(path, "middlebury")
    assert len(ds.cameras) == 16 and ds.name == folder
    np.testing.assert_allclose(ds.bbox, bbox)
    for cam in ds.cameras:
        assert (cam.width, cam.height) == (640, 480)
        np.testing.assert_allclose(cam.K, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
        assert os.path.isfile(cam.image_path)
        assert_inside(cam, bbox_centre(ds))
    assert ds.cameras[0].name.endswith("0001")


def test_middlebury_par_file_path():
    path = shared_dataset("middlebury_dinoSparseRing")
    par = os.path.join(path, "dinoSR_par.txt")
    assert guess_format(par) == "middlebury"
    u, v = assert_inside(load_dataset(par).cameras[0], bbox_centre(load_dataset(path)))
    # SOURCE.txt: dinoSR0001 -> (382.1, 207.9)
    assert abs(u - 382.1) < 0.1 and abs(v - 207.9) < 0.1


# DTU


def test_dtu_scan9():
    path = shared_dataset("dtu_scan9")
    assert guess_format(path) == "dtu"
    ds = load_dataset(path, "dtu")
    assert len(ds.cameras) == 49  # pos_050..064 have no image
    assert [c.meta["view"] for c in ds.cameras] == list(range(1, 50))
    assert ds.voxel_size_hint == pytest.approx(0.4)
    cam = ds.cameras[0]
    assert cam.name == "rect_001_3_r5000" and cam.image_path.endswith(".jpg")
    assert (cam.width, cam.height) == (1600, 1200)
    np.testing.assert_allclose([cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]],
                               [2892.33, 2883.18, 823.21, 619.07], atol=0.01)
    assert abs(cam.K[0, 1]) < 0.01 and cam.K[2, 2] == 1.0
    np.testing.assert_allclose(cam.center, [190.8, -1.2, 24.3], atol=0.05)
    if ds.bbox is None:
        pytest.importorskip("scipy")
        pytest.fail("scipy is importable but the ObsMask BB was not read")
    np.testing.assert_allclose(ds.bbox, [-73, -197, 472, 129, 183, 810])
    for c in ds.cameras:
        assert_inside(c, bbox_centre(ds))
    u, v = assert_inside(ds.cameras[0], bbox_centre(ds))
    assert abs(u - 783.2) < 0.1 and abs(v - 682.2) < 0.1  # SOURCE.txt


def test_dtu_reprojects_like_P():
    path = shared_dataset("dtu_scan9")
    ds = load_dataset(path, "dtu", images="images_png_subset")
    assert [c.meta["view"] for c in ds.cameras] == [1, 8, 15, 22, 29, 36, 43]
    assert all(c.image_path.endswith(".png") for c in ds.cameras)
    X = np.array([[28.0, -7.0, 641.0], [0.0, 50.0, 600.0], [-60.0, 100.0, 750.0]])
    for cam in ds.cameras:
        P = np.loadtxt(os.path.join(path, "Calibration", "cal18", f"pos_{cam.meta['view']:03d}.txt"))
        x = np.hstack([X, np.ones((3, 1))]) @ P.T
        uv, depth = cam.project(X)
        np.testing.assert_allclose(uv, x[:, :2] / x[:, 2:], atol=1e-6)
        assert np.all(depth > 0)


def test_rq_decomposition_recovers_a_camera():
    rng = np.random.default_rng(0)
    K = np.array([[1000.0, 2.0, 320.0], [0.0, 1100.0, 240.0], [0.0, 0.0, 1.0]])
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R *= np.sign(np.linalg.det(R))
    t = np.array([0.1, -0.2, 3.0])
    for scale in (1.0, -2.5, 1e-3):  # P is only defined up to scale, sign included
        K2, R2, t2 = decompose_projection(scale * K @ np.hstack([R, t[:, None]]))
        np.testing.assert_allclose(K2, K, atol=1e-9)
        np.testing.assert_allclose(R2, R, atol=1e-12)
        np.testing.assert_allclose(t2, t, atol=1e-12)
    with pytest.raises(InputError, match="singular"):
        decompose_projection(np.zeros((3, 4)))


# NeRF


def test_nerf_lego():
    path = shared_dataset("nerf_synthetic_lego")
    assert guess_format(path) == "nerf"
    ds = load_dataset(path, "nerf")
    assert len(ds.cameras) == 100 and ds.bbox is None
    for cam in ds.cameras:
        assert (cam.width, cam.height) == (800, 800)
        assert cam.meta["alpha"] is True
        np.testing.assert_allclose(cam.K, [[1111.11, 0, 400], [0, 1111.11, 400], [0, 0, 1]], atol=0.01)
        assert_inside(cam, [0.0, 0.0, 0.0])
    # The origin lies on the model: opaque in the silhouette (a sample of views, to stay fast).
    for cam in ds.cameras[::20]:
        u, v = assert_inside(cam, [0.0, 0.0, 0.0])
        _, alpha = load_image_with_alpha(cam.image_path, (cam.width, cam.height))
        assert alpha[int(v), int(u)] > 0, cam.name
    # The camera centre is the translation of the camera-to-world matrix (to the float32
    # rounding of its rotation), and the camera looks down the matrix's -z column.
    with open(os.path.join(path, "transforms_train.json")) as f:
        c2w = np.array(json.load(f)["frames"][0]["transform_matrix"])
    np.testing.assert_allclose(ds.cameras[0].center, c2w[:3, 3], atol=1e-5)
    np.testing.assert_allclose(ds.cameras[0].R[2], -c2w[:3, 2], atol=1e-12)


# Strecha


def test_strecha_fountain():
    path = shared_dataset("strecha_fountain-P11")
    assert guess_format(path) == "strecha"
    ds = load_dataset(path, "strecha")
    assert [c.name for c in ds.cameras] == [f"{i:04d}" for i in range(11)]
    for cam in ds.cameras:
        with open(os.path.join(path, "gt_dense_cameras", cam.name + ".jpg.camera")) as f:
            lines = f.read().split("\n")
        C = np.array(lines[7].split(), dtype=float)
        np.testing.assert_allclose(cam.center, C, atol=1e-4)  # the file's R is rounded to 6 digits
        assert (cam.width, cam.height) == (3072, 2048)
        np.testing.assert_allclose(cam.K[0], [2759.48, 0, 1520.69])
        # SOURCE.txt: the optical axes meet near this point; it is in front of every view.
        assert_inside(cam, [-16.46, -11.88, -0.49])


# job.json


def tiny_job(tmp_path, with_image=True):
    img = tmp_path / "v0.png"
    if with_image:
        cv2.imwrite(str(img), np.zeros((8, 10, 3), np.uint8))
    cam = Camera("v0", np.diag([10.0, 10.0, 1.0]), np.eye(3), [0, 0, 2], 10, 8, "v0.png")
    Job(cameras=[cam], bbox=[-1, -1, -1, 1, 1, 1], voxel_size=0.05).save(str(tmp_path / "job.json"))
    return tmp_path


def test_job_json(tmp_path):
    folder = tiny_job(tmp_path)
    assert guess_format(str(folder)) == "json"
    assert guess_format(str(folder / "job.json")) == "json"
    ds = load_dataset(str(folder), "json")
    assert [c.name for c in ds.cameras] == ["v0"]
    assert ds.cameras[0].image_path == str(folder / "v0.png")
    np.testing.assert_array_equal(ds.bbox, [-1, -1, -1, 1, 1, 1])
    assert ds.voxel_size_hint == 0.05


def test_json_without_cameras(tmp_path):
    d = tiny_job(tmp_path)
    job = json.loads((d / "job.json").read_text())
    del job["cameras"]
    (d / "job.json").write_text(json.dumps(job))
    with pytest.raises(InputError, match="cameras"):
        load_dataset(str(d), "json")
    job["cameras"] = []
    (d / "job.json").write_text(json.dumps(job))
    with pytest.raises(InputError, match="no cameras"):
        load_dataset(str(d), "json")


def test_nerf_json_without_frames(tmp_path):
    (tmp_path / "transforms_train.json").write_text(json.dumps({"camera_angle_x": 0.7}))
    with pytest.raises(InputError, match="frames"):
        load_dataset(str(tmp_path), "nerf")


def test_nerf_missing_image(tmp_path):
    frame = {"file_path": "./train/r_7", "transform_matrix": np.eye(4).tolist()}
    (tmp_path / "transforms_train.json").write_text(json.dumps({"camera_angle_x": 0.7, "frames": [frame]}))
    with pytest.raises(InputError, match=r"r_7\.png"):
        load_dataset(str(tmp_path))


# Broken Middlebury, DTU and Strecha files

PAR_LINE = "{} 100 0 5 0 100 4 0 0 1 1 0 0 0 1 0 0 0 1 0 0 2\n"


def write_par(tmp_path, lines, count=None):
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((8, 10, 3), np.uint8))
    par = tmp_path / "x_par.txt"
    par.write_text(f"{len(lines) if count is None else count}\n" + "".join(lines))
    return str(par)


def test_par_file_reads(tmp_path):
    ds = load_dataset(write_par(tmp_path, [PAR_LINE.format("a.png")]), "middlebury")
    assert (ds.cameras[0].name, ds.cameras[0].width, ds.cameras[0].height) == ("a", 10, 8)
    assert ds.bbox is None  # no README here


def test_par_file_names_missing_image(tmp_path):
    par = write_par(tmp_path, [PAR_LINE.format("a.png"), PAR_LINE.format("gone0002.png")])
    with pytest.raises(InputError, match="gone0002.png"):
        load_dataset(par, "middlebury")


def test_par_file_truncated_line(tmp_path):
    par = write_par(tmp_path, [PAR_LINE.format("a.png"), "b.png 100 0 5 0 100\n"])
    with pytest.raises(InputError, match=r"x_par.txt, line 3: .*found 6 fields"):
        load_dataset(par, "middlebury")


def test_par_file_bad_number_and_count(tmp_path):
    par = write_par(tmp_path, [PAR_LINE.format("a.png").replace(" 100 ", " 1o0 ", 1)])
    with pytest.raises(InputError, match="line 2"):
        load_dataset(par, "middlebury")
    par = write_par(tmp_path, [PAR_LINE.format("a.png")], count=2)
    with pytest.raises(InputError, match="announces 2 views but has 1"):
        load_dataset(par, "middlebury")


def test_par_readme_bbox(tmp_path):
    par = write_par(tmp_path, [PAR_LINE.format("a.png")])
    (tmp_path / "README.txt").write_text("The (tight) bounding box is\n(0.1 -2 3e-1)\n(-0.5, 4, 1)\n")
    np.testing.assert_allclose(load_dataset(par).bbox, [-0.5, -2, 0.3, 0.1, 4, 1])


def test_dtu_without_matching_images(tmp_path):
    calib = tmp_path / "Calibration" / "cal18"
    calib.mkdir(parents=True)
    (calib / "pos_001.txt").write_text("100 0 5 0\n0 100 4 0\n0 0 1 2\n")
    (tmp_path / "images_jpg").mkdir()
    with pytest.raises(InputError, match="no DTU view"):
        load_dataset(str(tmp_path), "dtu")
    cv2.imwrite(str(tmp_path / "images_jpg" / "rect_001_3_r5000.jpg"), np.zeros((8, 10, 3), np.uint8))
    ds = load_dataset(str(tmp_path))
    assert len(ds.cameras) == 1 and ds.bbox is None
    (calib / "pos_001.txt").write_text("100 0 5 0\n0 100 4 0\n")
    with pytest.raises(InputError, match="12 numbers"):
        load_dataset(str(tmp_path), "dtu")


def test_strecha_errors(tmp_path):
    cams = tmp_path / "gt_dense_cameras"
    cams.mkdir()
    (tmp_path / "images").mkdir()
    text = "100 0 5\n0 100 4\n0 0 1\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n0 0 -2\n10 8\n"
    (cams / "0000.jpg.camera").write_text(text)
    with pytest.raises(InputError, match="0000.jpg"):
        load_dataset(str(tmp_path), "strecha")
    cv2.imwrite(str(tmp_path / "images" / "0000.jpg"), np.zeros((8, 10, 3), np.uint8))
    cam = load_dataset(str(tmp_path), "strecha").cameras[0]
    np.testing.assert_allclose(cam.center, [0, 0, -2])
    (cams / "0000.jpg.camera").write_text(text.replace("10 8", "20 16"))
    with pytest.raises(InputError, match=r"10×8 .* expects 20×16"):
        load_dataset(str(tmp_path), "strecha")
    (cams / "0000.jpg.camera").write_text(text.replace("0 0 0\n", "0.1 0 0\n", 1))
    with pytest.raises(InputError, match="distortion"):
        load_dataset(str(tmp_path), "strecha")
    (cams / "0000.jpg.camera").write_text(text[:-5])
    with pytest.raises(InputError, match="26 numbers"):
        load_dataset(str(tmp_path), "strecha")


def test_unknown_format_and_path(tmp_path):
    with pytest.raises(InputError, match="unknown dataset format 'meshroom'.*middlebury"):
        load_dataset(str(tmp_path), "meshroom")
    with pytest.raises(InputError, match="cannot tell the dataset format"):
        guess_format(str(tmp_path))
    with pytest.raises(InputError, match="not found"):
        load_dataset(str(tmp_path / "missing"))
    assert set(READERS) == {"middlebury", "dtu", "nerf", "strecha", "colmap", "json"}


def test_dtu_without_scipy_has_no_bbox(monkeypatch):
    path = shared_dataset("dtu_scan9")
    monkeypatch.setitem(sys.modules, "scipy.io", None)  # makes `from scipy.io import ...` fail
    ds = load_dataset(path, "dtu", images="images_png_subset")
    assert ds.bbox is None and len(ds.cameras) == 7


def test_readers_need_no_cv2(monkeypatch, tmp_path):
    # Sizes come from PNG/JPEG headers, so the readers also run where OpenCV is missing.
    par = write_par(tmp_path, [PAR_LINE.format("a.png")])
    monkeypatch.setitem(sys.modules, "cv2", None)
    assert load_dataset(par).cameras[0].width == 10
