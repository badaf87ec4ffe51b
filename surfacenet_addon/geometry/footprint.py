"""Matching the photos' resolution to the voxel size the network was trained for.

SurfaceNet colours each voxel by the pixel its centre projects to, and it was trained on
voxels that cover about 1–5 pixels (TRAINED_FOOTPRINT_MAX; training/config.py samples
footprints in that range). High-resolution photos with a coarse voxel break that: a voxel
spanning 12 pixels picks one of them and ignores the texture around it, which the network
never saw. So a view whose voxel footprint at the volume's centre exceeds the trained
maximum is shrunk by the smallest integer factor that brings it inside (area averaging, so
each new pixel is the mean of the old ones it covers), and its intrinsics are scaled with
it. With the [0, W] × [0, H] pixel convention (camera.py) the scaling is exact: u' = u · W'/W.

It also cuts the images' memory and the sampling cost by the factor squared.

numpy, plus OpenCV for the resize (imported only there): Blender's Python imports this
module for the panel's footprint line.
"""
from __future__ import annotations

import math

import numpy as np

from .camera import Camera

#: Smallest and largest voxel footprint (pixels) in the training data.
TRAINED_FOOTPRINT_MIN = 1.0
TRAINED_FOOTPRINT_MAX = 5.0


def voxel_footprint(camera: Camera, point: np.ndarray, voxel_size: float) -> float:
    """Pixels spanned by one voxel edge at `point` (world) in this view: f · voxel / depth;
    0 for a point behind the camera."""
    depth = float((camera.R @ np.asarray(point, np.float64) + camera.t)[2])
    if depth <= 0:
        return 0.0
    return float(np.sqrt(camera.K[0, 0] * camera.K[1, 1])) * voxel_size / depth


def shrink_factor(footprint: float, max_footprint: float = TRAINED_FOOTPRINT_MAX) -> int:
    """The smallest integer k ≥ 1 with footprint / k ≤ max_footprint."""
    if not footprint > max_footprint:
        return 1
    return int(math.ceil(footprint / max_footprint - 1e-9))


def scaled_camera(camera: Camera, factor: int) -> Camera:
    """The camera of its image shrunk `factor` times (size rounded to whole pixels, K scaled
    by the exact ratio of the new size to the old)."""
    if factor <= 1:
        return camera
    W, H = max(1, round(camera.width / factor)), max(1, round(camera.height / factor))
    S = np.diag([W / camera.width, H / camera.height, 1.0])
    return Camera(camera.name, S @ camera.K, camera.R, camera.t, W, H, camera.image_path, dict(camera.meta))


def shrink_image(image: np.ndarray, camera: Camera) -> np.ndarray:
    """(H, W, 3) uint8 → the image at camera's (smaller) size, by area averaging."""
    if image.shape[1] == camera.width and image.shape[0] == camera.height:
        return image
    import cv2

    return cv2.resize(image, (camera.width, camera.height), interpolation=cv2.INTER_AREA)


def match_footprints(cameras: list[Camera], point: np.ndarray, voxel_size: float,
                     max_footprint: float = TRAINED_FOOTPRINT_MAX) -> tuple[list[Camera], dict]:
    """The cameras to run with, each shrunk by its shrink_factor at `point` (the volume's
    centre), and a summary for the report: footprints before and after, the factors."""
    before = np.array([voxel_footprint(c, point, voxel_size) for c in cameras])
    factors = [shrink_factor(f, max_footprint) for f in before]
    out = [scaled_camera(c, k) for c, k in zip(cameras, factors)]
    after = np.array([voxel_footprint(c, point, voxel_size) for c in out])
    summary = {
        "footprint_px_median": round(float(np.median(before)), 3) if len(before) else 0.0,
        "footprint_px_median_used": round(float(np.median(after)), 3) if len(after) else 0.0,
        "views_shrunk": int(sum(k > 1 for k in factors)),
        "shrink_factors": sorted({int(k) for k in factors}),
    }
    return out, summary


def footprint_note(cameras: list[Camera], point: np.ndarray, voxel_size: float) -> tuple[str, str]:
    """(line, warning) for the panel: how many pixels a voxel spans in the median photo and
    whether the photos will be shrunk; a warning ("" if none) when voxels are smaller than
    the network was trained on."""
    fps = [f for f in (voxel_footprint(c, point, voxel_size) for c in cameras) if f > 0]
    if not fps:
        return "", ""
    m = float(np.median(fps))
    line = f"A voxel spans {m:.1f} px in the photos"
    if m > TRAINED_FOOTPRINT_MAX:
        line += f" (shrunk {shrink_factor(m)}× to fit)"
    warning = ""
    if m < TRAINED_FOOTPRINT_MIN:
        warning = (f"Voxels are smaller than a pixel; the network was trained on "
                   f"{TRAINED_FOOTPRINT_MIN:g}–{TRAINED_FOOTPRINT_MAX:g} px: use a larger voxel size")
    return line, warning
