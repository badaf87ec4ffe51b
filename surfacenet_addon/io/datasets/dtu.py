"""DTU MVS 2014 (Aanæs et al.): one scan folder with projection matrices and rectified images.

    SCAN/Calibration/cal18/pos_VVV.txt   3×4 P, pixel ≃ P [X; 1] (world millimetres)
    SCAN/images_jpg/rect_VVV_L_r5000.jpg  image of view VVV under lighting L (or .png)
    SCAN/ObsMask/ObsMask*_10.mat          evaluation mask; its BB (2×3, min/max) is the bbox

P[:, :3] is RQ-decomposed into K (positive diagonal, K[2, 2] = 1) and R (det +1). A view is
kept only when it has both a pos file and an image (the calibration covers 64 positions,
most scans use 49).
"""
from __future__ import annotations

import glob
import os
import re

import numpy as np

from ...geometry.camera import Camera
from ...errors import InputError
from ..images import image_size
from . import Dataset, folder_name, parse_floats, read_text

#: The paper's voxel size on DTU (0.4 mm; the reference models are sampled at 0.2 mm).
VOXEL_SIZE_MM = 0.4

_POS = re.compile(r"pos_(\d+)\.txt$")
_RECT = re.compile(r"rect_(\d+)_([^_]+)_r5000\.(png|jpg|jpeg)$", re.IGNORECASE)


def detect(path: str) -> bool:
    return os.path.isdir(path) and _calibration_dir(path) is not None


def read(path: str, images: str = "images_jpg", lighting: str = "3") -> Dataset:
    """path: a scan folder. images: the subfolder holding rect_VVV_L_r5000.* (e.g.
    "images_jpg", "images_png_subset"); lighting: L, the lighting index to use ("0".."6",
    "max")."""
    if not os.path.isdir(path):
        raise InputError(f"a DTU scan must be a folder, got {path}")
    calib = _calibration_dir(path)
    if calib is None:
        raise InputError(f"no DTU calibration (Calibration/cal18/pos_VVV.txt) in {path}")
    image_dir = os.path.join(path, images)
    if not os.path.isdir(image_dir):
        raise InputError(f"DTU image folder not found: {image_dir}")

    poses = {}
    for p in glob.glob(os.path.join(glob.escape(calib), "pos_*.txt")):
        m = _POS.search(os.path.basename(p))
        if m:
            poses[int(m.group(1))] = p
    found = {}
    for p in os.listdir(image_dir):
        m = _RECT.match(p)
        if m and m.group(2) == str(lighting):
            found[int(m.group(1))] = os.path.join(image_dir, p)

    cams = []
    for view in sorted(poses.keys() & found.keys()):
        K, R, t = decompose_projection(_read_P(poses[view]), where=poses[view])
        image = found[view]
        w, h = image_size(image)
        name = os.path.splitext(os.path.basename(image))[0]
        cams.append(Camera(name, K, R, t, w, h, image, meta={"view": view}))
    if not cams:
        raise InputError(
            f"no DTU view of {path} has both a pos_VVV.txt in {calib} and an image "
            f"rect_VVV_{lighting}_r5000.png/.jpg in {image_dir}"
        )
    return Dataset(cameras=cams, bbox=_obsmask_bbox(path), voxel_size_hint=VOXEL_SIZE_MM, name=folder_name(path))


def decompose_projection(P: np.ndarray, where: str = "projection matrix") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """P: (3, 4) → K (3, 3) upper triangular, positive diagonal, K[2, 2] = 1; R (3, 3) with
    det +1; t (3,); such that P ≃ K [R | t] with a positive scale (points in front of the
    camera get positive depth)."""
    P = np.asarray(P, dtype=np.float64)
    M = P[:, :3]
    det = np.linalg.det(M)
    if not np.isfinite(det) or abs(det) < 1e-12 * max(1.0, np.abs(M).max()) ** 3:
        raise InputError(f"{where}: the projection matrix is singular")
    if det < 0:  # P is defined up to scale; the scale whose R has det +1 is positive
        P = -P
        M = P[:, :3]
    K, R = _rq(M)
    signs = np.sign(np.diag(K))
    K, R = K * signs, signs[:, None] * R
    t = np.linalg.solve(K, P[:, 3])
    K = K / K[2, 2]
    return K, R, t


def _rq(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """M = U Q with U upper triangular and Q orthogonal (via QR of the row-reversed Mᵀ)."""
    flip = np.eye(3)[::-1]
    q, r = np.linalg.qr((flip @ M).T)
    return flip @ r.T @ flip, flip @ q.T


def _read_P(path: str) -> np.ndarray:
    values = parse_floats(read_text(path, "DTU camera file").split(), path)
    if values.size != 12:
        raise InputError(f"{path}: expected a 3×4 projection matrix (12 numbers), found {values.size}")
    return values.reshape(3, 4)


def _calibration_dir(path: str) -> str | None:
    for d in (os.path.join(path, "Calibration", "cal18"), path):
        if glob.glob(os.path.join(glob.escape(d), "pos_*.txt")):
            return d
    return None


def _obsmask_bbox(path: str) -> np.ndarray | None:
    """BB of the scan's ObsMask .mat, or None without one (or without scipy)."""
    masks = sorted(glob.glob(os.path.join(glob.escape(path), "ObsMask", "ObsMask*.mat")))
    if len(masks) > 1:  # a shared ObsMask folder: pick this scan's (ObsMask9_10.mat for scan9)
        digits = re.findall(r"\d+", folder_name(path))
        masks = [m for m in masks if digits and os.path.basename(m).startswith(f"ObsMask{int(digits[-1])}_")]
    if len(masks) != 1:
        return None
    try:
        from scipy.io import loadmat
    except ImportError:
        return None
    try:
        contents = loadmat(masks[0], variable_names=["BB"])
    except Exception as e:  # scipy raises a variety of errors on a damaged file
        raise InputError(f"cannot read the DTU observation mask {masks[0]}: {e}") from None
    if "BB" not in contents:
        return None
    bb = np.asarray(contents["BB"], dtype=np.float64)
    if bb.shape != (2, 3):
        raise InputError(f"{masks[0]}: BB has shape {bb.shape}, expected (2, 3)")
    return bb.reshape(6)
