"""NeRF synthetic scenes (Mildenhall et al. 2020): `transforms_SPLIT.json` with Blender poses.

    {"camera_angle_x": a, "frames": [{"file_path": "./train/r_0", "transform_matrix": 4×4}, ...]}

transform_matrix is camera-to-world in Blender's camera convention (+x right, +y up, looking
down -z). In OpenCV's: R = diag(1, -1, -1) · c2w[:3, :3]ᵀ, t = -R · c2w[:3, 3].
fx = fy = W / 2 / tan(a / 2), principal point at the image centre (W/2, H/2), W and H from
the image. file_path is relative to the json's folder; ".png" is appended when it has no
extension. The images are RGBA with an exact silhouette in alpha: such cameras get
meta["alpha"] = True. The format gives no bbox.
"""
from __future__ import annotations

import glob
import json
import math
import os

import numpy as np

from ...geometry.camera import Camera
from ...errors import InputError
from ..images import image_has_alpha, image_size
from . import Dataset, folder_name, read_text, require_image

#: Blender camera axes (+y up, -z forward) → OpenCV camera axes (+y down, +z forward).
_BLENDER_TO_OPENCV = np.diag([1.0, -1.0, -1.0])


def detect(path: str) -> bool:
    if os.path.isfile(path):
        return os.path.basename(path).startswith("transforms") and path.endswith(".json")
    return bool(glob.glob(os.path.join(glob.escape(path), "transforms_*.json")))


def read(path: str, split: str = "train") -> Dataset:
    """path: a transforms_*.json, or a folder holding transforms_SPLIT.json."""
    file = _find_transforms(path, split)
    try:
        doc = json.loads(read_text(file, "NeRF transforms file"))
    except json.JSONDecodeError as e:
        raise InputError(f"{file} is not valid JSON: {e}") from None
    frames = doc.get("frames") if isinstance(doc, dict) else None
    if not frames:
        raise InputError(f"{file} has no camera frames (\"frames\")")
    if "camera_angle_x" not in doc:
        raise InputError(f"{file} has no \"camera_angle_x\"")
    angle = float(doc["camera_angle_x"])
    if not 0.0 < angle < math.pi:
        raise InputError(f"{file}: camera_angle_x = {angle} is not an angle in (0, π) radians")
    folder = os.path.dirname(os.path.abspath(file))
    cams = []
    for i, frame in enumerate(frames):
        where = f"{file}, frame {i}"
        if "file_path" not in frame or "transform_matrix" not in frame:
            raise InputError(f"{where}: needs \"file_path\" and \"transform_matrix\"")
        rel = frame["file_path"]
        if not os.path.splitext(rel)[1]:
            rel += ".png"
        name = os.path.splitext(os.path.basename(rel))[0]
        image = require_image(os.path.normpath(os.path.join(folder, rel)), name)
        try:
            c2w = np.asarray(frame["transform_matrix"], dtype=np.float64).reshape(4, 4)
        except (ValueError, TypeError):
            raise InputError(f"{where}: transform_matrix must be 4×4 numbers") from None
        R = _BLENDER_TO_OPENCV @ c2w[:3, :3].T
        t = -R @ c2w[:3, 3]
        w, h = image_size(image)
        f = 0.5 * w / math.tan(0.5 * angle)
        K = [[f, 0.0, 0.5 * w], [0.0, f, 0.5 * h], [0.0, 0.0, 1.0]]
        meta = {"alpha": True} if image_has_alpha(image) else {}
        cams.append(Camera(name, K, R, t, w, h, image, meta=meta))
    return Dataset(cameras=cams, name=folder_name(file))


def _find_transforms(path: str, split: str) -> str:
    if os.path.isfile(path):
        return path
    file = os.path.join(path, f"transforms_{split}.json")
    if os.path.isfile(file):
        return file
    found = sorted(os.path.basename(p) for p in glob.glob(os.path.join(glob.escape(path), "transforms_*.json")))
    hint = f" (found {', '.join(found)}; choose another split)" if found else ""
    raise InputError(f"NeRF transforms file not found: {file}{hint}")
