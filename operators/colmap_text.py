"""COLMAP's text model (cameras.txt, images.txt, optional points3D.txt) → Cameras.

COLMAP uses the OpenCV convention too: images.txt holds the world-to-camera rotation as a
quaternion (QW QX QY QZ) and the translation (TX TY TZ), x_cam = R X + t; pixel centres are
at +0.5 like ours. Distortion is ignored (with a warning): run COLMAP's image_undistorter
first for exact results. Pure Python + numpy: the backend has no COLMAP reader.
"""
from __future__ import annotations

import os

import numpy as np

from ..surfacenet_addon.camera import Camera
from ..surfacenet_addon.errors import InputError

#: Models without distortion, and the parameters of the pinhole part of the others.
PINHOLE_MODELS = {"SIMPLE_PINHOLE", "PINHOLE"}
DISTORTED_MODELS = {"SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV"}
FISHEYE_MODELS = {"SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE", "OPENCV_FISHEYE", "FOV", "THIN_PRISM_FISHEYE"}


def find_model(path: str) -> str:
    """The folder holding cameras.txt and images.txt: path itself, path's folder, or the
    usual sparse/0 and sparse layouts under it."""
    base = path if os.path.isdir(path) else os.path.dirname(path)
    for d in (base, os.path.join(base, "sparse", "0"), os.path.join(base, "sparse")):
        if os.path.isfile(os.path.join(d, "cameras.txt")) and os.path.isfile(os.path.join(d, "images.txt")):
            return d
    raise InputError(f"No COLMAP text model (cameras.txt and images.txt) in {base}")


def detect(path: str) -> bool:
    try:
        find_model(path)
        return True
    except InputError:
        return False


def _lines(path: str) -> list[tuple[int, str]]:
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            raw = f.read().splitlines()
    except OSError as e:
        raise InputError(f"Cannot read {path}: {e.strerror or e}") from None
    return [(i + 1, ln) for i, ln in enumerate(raw) if not ln.lstrip().startswith("#")]


def _floats(tokens, where: str) -> list[float]:
    try:
        return [float(t) for t in tokens]
    except ValueError as e:
        raise InputError(f"{where}: {e}") from None


def read_cameras_txt(path: str, warnings: list) -> dict[int, tuple[np.ndarray, int, int]]:
    """camera id → (K (3, 3), width, height)."""
    out = {}
    for no, ln in _lines(path):
        tok = ln.split()
        if not tok:
            continue
        where = f"{path}, line {no}"
        if len(tok) < 5:
            raise InputError(f"{where}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS")
        cid, model = int(tok[0]), tok[1].upper()
        w, h = int(tok[2]), int(tok[3])
        p = _floats(tok[4:], where)
        if model in FISHEYE_MODELS:
            raise InputError(f"{where}: fisheye camera model {model} is not supported; undistort the images first")
        if model == "SIMPLE_PINHOLE" or model in ("SIMPLE_RADIAL", "RADIAL"):
            fx = fy = p[0]
            cx, cy = p[1], p[2]
            dist = p[3:]
        elif model in ("PINHOLE", "OPENCV", "FULL_OPENCV"):
            fx, fy, cx, cy = p[:4]
            dist = p[4:]
        else:
            raise InputError(f"{where}: unknown camera model {model}")
        if any(abs(d) > 1e-9 for d in dist):
            warnings.append(f"camera {cid} ({model}) has lens distortion, which is ignored; "
                            "undistort the images with COLMAP for exact results")
        out[cid] = (np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64), w, h)
    if not out:
        raise InputError(f"{path} lists no cameras")
    return out


def qvec_to_R(q) -> np.ndarray:
    """COLMAP quaternion (w, x, y, z) → (3, 3) rotation matrix."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def read_images_txt(path: str) -> list[tuple[str, np.ndarray, np.ndarray, int]]:
    """[(name, R, t, camera id)] in the file's order. Each image takes two lines (the second,
    its 2D points, may be empty)."""
    lines = _lines(path)
    out = []
    i = 0
    while i < len(lines):
        no, ln = lines[i]
        tok = ln.split()
        if not tok:
            i += 1
            continue
        where = f"{path}, line {no}"
        if len(tok) < 10:
            raise InputError(f"{where}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
        v = _floats(tok[1:8], where)
        out.append((" ".join(tok[9:]), qvec_to_R(v[:4]), np.array(v[4:7]), int(tok[8])))
        i += 2  # skip the POINTS2D line
    if not out:
        raise InputError(f"{path} lists no images")
    return out


def read_points_bbox(path: str) -> np.ndarray | None:
    """(6,) robust bounds (2nd–98th percentile, 5 % margin) of points3D.txt, or None."""
    if not os.path.isfile(path):
        return None
    pts = []
    for _no, ln in _lines(path):
        tok = ln.split()
        if len(tok) >= 4:
            try:
                pts.append([float(tok[1]), float(tok[2]), float(tok[3])])
            except ValueError:
                continue
    if len(pts) < 10:
        return None
    p = np.array(pts)
    lo, hi = np.percentile(p, 2, axis=0), np.percentile(p, 98, axis=0)
    pad = 0.05 * (hi - lo)
    return np.concatenate([lo - pad, hi + pad])


def find_images_dir(model_dir: str, first_name: str) -> str:
    """The folder the image names are relative to: the model folder's images/ or those of
    its parents (COLMAP's usual project layout)."""
    candidates = []
    d = model_dir
    for _ in range(3):
        candidates += [os.path.join(d, "images"), d]
        d = os.path.dirname(d)
    for c in candidates:
        if os.path.isfile(os.path.join(c, first_name)):
            return c
    raise InputError(
        f"Cannot find the image {first_name!r} of the COLMAP model in {model_dir}; looked in: "
        + ", ".join(dict.fromkeys(candidates))
    )


def read(path: str, images_dir: str | None = None):
    """A COLMAP text model → (cameras, bbox or None, warnings)."""
    model = find_model(path)
    warnings: list[str] = []
    intr = read_cameras_txt(os.path.join(model, "cameras.txt"), warnings)
    imgs = read_images_txt(os.path.join(model, "images.txt"))
    folder = images_dir or find_images_dir(model, imgs[0][0])
    cams = []
    for name, R, t, cid in imgs:
        if cid not in intr:
            raise InputError(f"image {name!r} refers to camera {cid}, which cameras.txt does not list")
        K, w, h = intr[cid]
        stem = os.path.splitext(os.path.basename(name))[0]
        cams.append(Camera(stem, K, R, t, w, h, os.path.join(folder, name)))
    names = [c.name for c in cams]
    if len(set(names)) != len(names):  # same file names in several folders: keep the paths
        for c, (name, *_rest) in zip(cams, imgs):
            c.name = os.path.splitext(name)[0].replace(os.sep, "_").replace("/", "_")
    return cams, read_points_bbox(os.path.join(model, "points3D.txt")), warnings
