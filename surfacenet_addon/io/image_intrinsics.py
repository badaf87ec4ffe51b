"""Photos whose size does not fit their camera's K: scale K when the aspect matches, else refuse.

Readers that take a view's size from its image file (Middlebury, DTU, NeRF) cannot see a
photo that was resized after calibration: K still describes the original size, and the
run would project every voxel to the wrong pixel. The principal point gives the size K was
calibrated for (about 2·cx × 2·cy: calibrated principal points lie near the image centre),
so a photo at half or double that size is found. numpy only.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..geometry.camera import Camera
from ..errors import InputError

#: Photo size / K's size, per axis, accepted as it is (a principal point off centre).
ACCEPTED_RATIO = (0.6, 1.6)
#: Largest relative difference between the x and y scales for K to be scaled.
ASPECT_TOLERANCE = 0.03


def fit_intrinsics(cameras: list[Camera]) -> tuple[list[Camera], list[str]]:
    """(cameras, warnings): each camera whose photo is a scaled copy of the size its K was
    calibrated for gets K scaled to the photo (and a warning); InputError for a photo of
    another aspect."""
    out, warnings = [], []
    for cam in cameras:
        cx, cy = float(cam.K[0, 2]), float(cam.K[1, 2])
        if cx <= 0 or cy <= 0:
            out.append(cam)
            continue
        kw, kh = 2 * cx, 2 * cy
        sx, sy = cam.width / kw, cam.height / kh
        lo, hi = ACCEPTED_RATIO
        if lo < sx < hi and lo < sy < hi:
            out.append(cam)
            continue
        where = f" ({cam.image_path})" if cam.image_path else ""
        if abs(sx / sy - 1) > ASPECT_TOLERANCE:
            raise InputError(
                f"image of view {cam.name!r}{where} is {cam.width}×{cam.height} pixels but its camera's K "
                f"(principal point {cx:.1f}, {cy:.1f}) was calibrated for about {kw:.0f}×{kh:.0f}, another "
                "aspect ratio: give the photo at its calibrated size"
            )
        sx, sy = _snap(sx), _snap(sy)
        K = np.diag([sx, sy, 1.0]) @ cam.K
        out.append(dataclasses.replace(cam, K=K))
        warnings.append(f"image of view {cam.name!r}{where} is {cam.width}×{cam.height} pixels but its K was "
                        f"calibrated for about {kw:.0f}×{kh:.0f}: K scaled by {sx:.3g} to fit the photo")
    return out, warnings


def _snap(scale: float) -> float:
    """The simple fraction p/q (p, q ≤ 8) a resize most likely used, when within 1.5 % of
    `scale` (2·cx is only about the calibrated width); else scale itself."""
    best = min((p / q for p in range(1, 9) for q in range(1, 9)), key=lambda r: abs(r - scale))
    return best if abs(best - scale) <= 0.015 * scale else scale
