"""COLMAP models (datasets/colmap.py), text and binary, written here byte by byte; and the
command line on one (`reconstruct --format colmap --mesh`)."""
import math
import os
import shutil
import struct
import subprocess
import sys

import cv2
import numpy as np
import pytest

from e2e_fixtures import tiny_scene
from surfacenet_addon.io.datasets import guess_format, load_dataset
from surfacenet_addon.errors import InputError
from surfacenet_addon.io.ply import read_ply

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MODEL_IDS = {"SIMPLE_PINHOLE": 0, "PINHOLE": 1, "SIMPLE_RADIAL": 2, "OPENCV": 4, "OPENCV_FISHEYE": 5}


def _quat(R):
    """Rotation → COLMAP quaternion (w, x, y, z), by the largest of the four squares."""
    t = np.trace(R)
    sq = [1 + t, 1 + 2 * R[0, 0] - t, 1 + 2 * R[1, 1] - t, 1 + 2 * R[2, 2] - t]
    k = int(np.argmax(sq))
    s = math.sqrt(sq[k]) * 2
    if k == 0:
        q = (s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s)
    elif k == 1:
        q = ((R[2, 1] - R[1, 2]) / s, s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s)
    elif k == 2:
        q = ((R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s)
    else:
        q = ((R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4)
    return tuple(float(x) for x in q)


def _look_at(C):
    fwd = -np.asarray(C, float) / np.linalg.norm(C)
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(fwd, right), fwd])


def _model(n=4, W=96, H=64):
    """Cameras (id → model, params), images [(name, R, t, camera id)], points (50, 3)."""
    cams = {1: ("PINHOLE", [80.0, 82.0, 47.0, 33.5]), 2: ("SIMPLE_RADIAL", [78.0, 48.5, 31.0, 0.01]),
            3: ("OPENCV", [79.0, 79.5, 48.0, 32.0, 0, 0, 0, 0])}
    images = []
    for i in range(n):
        a = 2 * math.pi * i / n
        C = np.array([3 * math.cos(a), 3 * math.sin(a), 1.0])
        R = _look_at(C)
        images.append((f"img{i}.png", R, -R @ C, 1 + i % 3))
    pts = np.random.default_rng(0).uniform(-0.4, 0.4, (50, 3))
    return cams, images, pts, (W, H)


def _write_text(folder, cams, images, pts, size):
    os.makedirs(folder, exist_ok=True)
    W, H = size
    with open(os.path.join(folder, "cameras.txt"), "w") as f:
        f.write("# Camera list with one line of data per camera:\n")
        for cid, (m, p) in cams.items():
            f.write(f"{cid} {m} {W} {H} {' '.join(repr(float(x)) for x in p)}\n")
    with open(os.path.join(folder, "images.txt"), "w") as f:
        f.write("# Image list with two lines of data per image:\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n")
        for k, (name, R, t, cid) in enumerate(images):
            f.write(f"{k + 1} {' '.join(repr(float(v)) for v in (*_quat(R), *t))} {cid} {name}\n")
            f.write("" if k % 2 else "10.0 20.0 -1 30.0 40.0 3\n")
            f.write("\n" if k % 2 else "")
    with open(os.path.join(folder, "points3D.txt"), "w") as f:
        f.write("# 3D point list\n")
        for k, (x, y, z) in enumerate(pts):
            f.write(f"{k + 1} {x!r} {y!r} {z!r} 128 64 32 0.5 1 0 2 1\n")


def _write_binary(folder, cams, images, pts, size):
    os.makedirs(folder, exist_ok=True)
    W, H = size
    with open(os.path.join(folder, "cameras.bin"), "wb") as f:
        f.write(struct.pack("<Q", len(cams)))
        for cid, (m, p) in cams.items():
            f.write(struct.pack("<iiQQ", cid, MODEL_IDS[m], W, H) + struct.pack(f"<{len(p)}d", *p))
    with open(os.path.join(folder, "images.bin"), "wb") as f:
        f.write(struct.pack("<Q", len(images)))
        for k, (name, R, t, cid) in enumerate(images):
            f.write(struct.pack("<i7di", k + 1, *_quat(R), *t, cid) + name.encode() + b"\0")
            n2d = 0 if k % 2 else 2
            f.write(struct.pack("<Q", n2d) + b"".join(struct.pack("<ddq", 10.0 * j, 20.0, -1) for j in range(n2d)))
    with open(os.path.join(folder, "points3D.bin"), "wb") as f:
        f.write(struct.pack("<Q", len(pts)))
        for k, p in enumerate(pts):
            f.write(struct.pack("<Q3d3Bd", k + 1, *p, 128, 64, 32, 0.5) + struct.pack("<Q", 2) + struct.pack("<4i", 1, 0, 2, 1))


def _project(tmp_path, kind, **model):
    """A COLMAP project folder: images/ and sparse/0 in text or binary form."""
    cams, images, pts, size = _model(**model)
    root = tmp_path / kind
    (root / "images").mkdir(parents=True)
    for name, *_ in images:
        cv2.imwrite(str(root / "images" / name), np.full((size[1], size[0], 3), 90, np.uint8))
    (_write_text if kind == "text" else _write_binary)(str(root / "sparse" / "0"), cams, images, pts, size)
    return root, cams, images, pts


@pytest.mark.parametrize("kind", ["text", "binary"])
def test_colmap_model_reads_cameras_images_and_volume(tmp_path, kind):
    root, cams, images, pts = _project(tmp_path, kind)
    assert guess_format(str(root)) == "colmap"
    ds = load_dataset(str(root), "colmap")
    assert [c.name for c in ds.cameras] == ["img0", "img1", "img2", "img3"] and ds.name == kind
    for cam, (name, R, t, cid) in zip(ds.cameras, images):
        np.testing.assert_allclose(cam.R, R, atol=1e-12)
        np.testing.assert_allclose(cam.t, t, atol=1e-12)
        assert (cam.width, cam.height) == (96, 64)
        assert cam.image_path == str(root / "images" / name)
        p = cams[cid][1]
        f = (p[0], p[0]) if cams[cid][0] == "SIMPLE_RADIAL" else (p[0], p[1])
        c = p[1:3] if cams[cid][0] == "SIMPLE_RADIAL" else p[2:4]
        np.testing.assert_allclose(cam.K, [[f[0], 0, c[0]], [0, f[1], c[1]], [0, 0, 1]])
    # The volume: the points' 2–98 % box with a 5 % margin.
    lo, hi = np.percentile(pts, 2, axis=0), np.percentile(pts, 98, axis=0)
    np.testing.assert_allclose(ds.bbox, np.concatenate([lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo)]))
    # Camera 2's radial distortion is ignored, with one warning; OPENCV's zeros give none.
    assert len(ds.warnings) == 1 and "SIMPLE_RADIAL" in ds.warnings[0] and "distortion" in ds.warnings[0]
    # A file of the model, or the model folder itself, finds the same model.
    sub = root / "sparse" / "0"
    again = load_dataset(str(sub / ("cameras.txt" if kind == "text" else "images.bin")), "colmap")
    assert [c.name for c in again.cameras] == [c.name for c in ds.cameras]


def test_text_and_binary_models_agree(tmp_path):
    a = load_dataset(str(_project(tmp_path, "text")[0]), "colmap")
    b = load_dataset(str(_project(tmp_path, "binary")[0]), "colmap")
    for x, y in zip(a.cameras, b.cameras):
        np.testing.assert_allclose(x.K, y.K)
        np.testing.assert_allclose(x.R, y.R, atol=1e-12)
        np.testing.assert_allclose(x.t, y.t, atol=1e-12)
    np.testing.assert_allclose(a.bbox, b.bbox)


def test_bad_models_are_refused_with_a_reason(tmp_path):
    root, *_ = _project(tmp_path, "binary")
    model = root / "sparse" / "0"
    images = (model / "images.bin").read_bytes()
    (model / "images.bin").write_bytes(images[:50])
    with pytest.raises(InputError, match="truncated"):
        load_dataset(str(root), "colmap")
    (model / "images.bin").write_bytes(images)
    cams, imgs, pts, size = _model()
    _write_binary(str(model), {1: ("OPENCV_FISHEYE", [80, 80, 48, 32, 0.1, 0, 0, 0])}, imgs, pts, size)
    with pytest.raises(InputError, match="fisheye"):
        load_dataset(str(root), "colmap")
    _write_binary(str(model), {1: cams[1]}, imgs, pts, size)  # images use cameras 2 and 3 too
    with pytest.raises(InputError, match="refers to camera 2"):
        load_dataset(str(root), "colmap")
    shutil.rmtree(root / "images")
    _write_binary(str(model), cams, imgs, pts, size)
    with pytest.raises(InputError, match="cannot find the image 'img0.png'"):
        load_dataset(str(root), "colmap")
    with pytest.raises(InputError, match="no COLMAP model"):
        load_dataset(str(tmp_path), "colmap")


def test_cli_reconstructs_a_colmap_model_and_writes_its_mesh(tmp_path):
    """A generated scene's cameras as a COLMAP binary model; `--format colmap --mesh`."""
    job = tiny_scene(tmp_path)
    root = tmp_path / "project"
    (root / "images").mkdir(parents=True)
    cams = {}
    images = []
    for i, c in enumerate(job.cameras):
        name = os.path.basename(c.image_path)
        shutil.copy(c.image_path, root / "images" / name)
        cams[i + 1] = ("PINHOLE", [c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2]])
        images.append((name, c.R, c.t, i + 1))
    _write_binary(str(root / "sparse" / "0"), cams, images, np.zeros((0, 3)), (job.cameras[0].width, job.cameras[0].height))
    out, mesh = tmp_path / "out" / "points.ply", tmp_path / "out" / "mesh.ply"
    env = dict(os.environ, PYTHONPATH=ROOT, SURFACENET_THREADS="2")
    r = subprocess.run(
        [sys.executable, "-m", "surfacenet_addon", "reconstruct", str(root), "--format", "colmap",
         "--bbox", *map(str, job.bbox), "--voxel-size", str(job.voxel_size), "--nv", "2",
         "--no-visibility-pass", "--precision", "fp32", "--out", str(out), "--mesh", str(mesh)],
        capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr
    pts, _c, _n = read_ply(str(out))
    verts, cols, _n = read_ply(str(mesh))
    assert len(pts) > 100 and len(verts) > 100 and cols is not None, r.stderr
    assert "triangles" in r.stderr and "element face" in mesh.read_bytes()[:400].decode("ascii", "replace")
    # The mesh lies where the points are: its vertices within two voxels of some point.
    d = np.min(np.linalg.norm(verts[::7, None, :] - pts[None, ::3, :], axis=2), axis=1)
    assert np.median(d) < 2 * job.voxel_size
