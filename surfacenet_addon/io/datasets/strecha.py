"""Strecha et al. 2008 (EPFL fountain-P11, Herz-Jesu, ...): one `.camera` file per image.

    SCENE/gt_dense_cameras/0000.jpg.camera   (or .png.camera)
    SCENE/images/0000.jpg                    (or the image next to its .camera file)

A .camera file holds 26 numbers: K (3 lines), radial distortion (1 line, must be 0 0 0: the
images are undistorted), R (3 lines), C (1 line), "W H". R is CAMERA-TO-WORLD and C the
centre, so x_cam = Rᵀ (X − C): in OpenCV's form R_w2c = Rᵀ, t = −Rᵀ C. Metres. No bbox.
"""
from __future__ import annotations

import glob
import os

import numpy as np

from ...geometry.camera import Camera
from ...errors import InputError
from ..images import check_size, image_size
from . import Dataset, folder_name, parse_floats, read_text, require_image


def detect(path: str) -> bool:
    if os.path.isfile(path):
        return False
    return bool(_camera_files(path))


def read(path: str) -> Dataset:
    """path: a scene folder (with gt_dense_cameras/ and images/) or a folder of .camera files."""
    files = _camera_files(path) if os.path.isdir(path) else []
    if not files:
        raise InputError(f"no Strecha .camera files in {path} (or its gt_dense_cameras folder)")
    cams = []
    for file in files:
        image_name = os.path.basename(file)[: -len(".camera")]
        image = require_image(_image_for(path, file, image_name), image_name)
        K, dist, R_c2w, C, size = read_camera_file(file)
        if np.any(dist != 0):
            raise InputError(
                f"{file}: radial distortion {dist.tolist()} is not supported; undistort the images first"
            )
        check_size(image, image_size(image), size)
        R = R_c2w.T
        cams.append(Camera(os.path.splitext(image_name)[0], K, R, -R @ C, size[0], size[1], image))
    return Dataset(cameras=cams, name=folder_name(path))


def read_camera_file(file: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]:
    """→ K (3, 3), distortion (3,), R camera-to-world (3, 3), C (3,), (W, H) as in the file."""
    v = parse_floats(read_text(file, "Strecha camera file").split(), file)
    if v.size != 26:
        raise InputError(f"{file}: expected 26 numbers (K, distortion, R, C, W H), found {v.size}")
    w, h = v[24], v[25]
    if w != int(w) or h != int(h):
        raise InputError(f"{file}: the image size {w} {h} must be whole numbers")
    return v[0:9].reshape(3, 3), v[9:12], v[12:21].reshape(3, 3), v[21:24], (int(w), int(h))


def _camera_files(path: str) -> list[str]:
    for d in (os.path.join(path, "gt_dense_cameras"), path):
        files = sorted(glob.glob(os.path.join(glob.escape(d), "*.camera")))
        if files:
            return files
    return []


def _image_for(root: str, camera_file: str, image_name: str) -> str:
    """The image a .camera file describes: in ROOT/images, else next to the .camera file;
    failing that, the one image there with the same stem (openMVG's copies renamed
    0000.png.camera to 0000.jpg.camera when they re-encoded the images)."""
    folders = [os.path.join(root, "images"), os.path.dirname(camera_file)]
    for d in folders:
        if os.path.isfile(os.path.join(d, image_name)):
            return os.path.join(d, image_name)
    stem = os.path.splitext(image_name)[0]
    for d in folders:
        same_stem = [p for p in glob.glob(os.path.join(glob.escape(d), glob.escape(stem) + ".*")) if not p.endswith(".camera")]
        if len(same_stem) == 1:
            return same_stem[0]
    return os.path.join(folders[0], image_name)
