"""The one camera type every reader returns, and the projection maths on it.

Convention (OpenCV, used everywhere in this package): a world point X maps to camera
coordinates x_cam = R @ X + t, and to pixels by u ~ K @ x_cam. The image origin is the
top-left corner of the top-left pixel, u grows right, v grows down, +z looks forward.
Pixel (i, j) has its centre at u = j + 0.5, v = i + 0.5.

numpy only: Blender's Python imports this module too.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

#: How far R Rᵀ may stray from identity; Middlebury's files are rounded to ~1.5e-6.
ORTHONORMAL_TOLERANCE = 1e-4


@dataclass
class Camera:
    """A calibrated pinhole view with its reference image."""

    name: str
    """Unique name of the view (usually the image's file stem)."""
    K: np.ndarray
    """(3, 3) intrinsics in pixels."""
    R: np.ndarray
    """(3, 3) world-to-camera rotation."""
    t: np.ndarray
    """(3,) world-to-camera translation."""
    width: int
    """Image width in pixels."""
    height: int
    """Image height in pixels."""
    image_path: str = ""
    """Path of the reference image ("" when the image is given in memory)."""
    meta: dict = field(default_factory=dict)
    """Reader-specific extras (e.g. an alpha mask path); never needed by the method."""

    def __post_init__(self):
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3)
        self.width = int(self.width)
        self.height = int(self.height)
        validate_camera(self)

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates, C = -Rᵀ t."""
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:
        """(3, 4) projection matrix K [R | t]."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """points: (N, 3) world → (uv (N, 2) pixels, depth (N,) along +z)."""
        return project(points, self.K, self.R, self.t)

    def ray_direction(self, points: np.ndarray) -> np.ndarray:
        """points: (N, 3) → (N, 3) unit vectors from the camera centre towards each point."""
        d = np.asarray(points, dtype=np.float64) - self.center
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def scaled(self, width: int, height: int) -> "Camera":
        """The same view for an image resized to (width, height): K's rows scale."""
        sx, sy = width / self.width, height / self.height
        K = np.diag([sx, sy, 1.0]) @ self.K
        return Camera(self.name, K, self.R, self.t, width, height, self.image_path, dict(self.meta))

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "K": self.K.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "width": self.width,
            "height": self.height,
            "image": self.image_path,
        }

    @classmethod
    def from_json(cls, d: dict) -> "Camera":
        try:
            return cls(d["name"], d["K"], d["R"], d["t"], d["width"], d["height"], d.get("image", ""))
        except KeyError as e:
            raise InputError(f"camera entry is missing the field {e.args[0]!r}") from None


def project(points: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray):
    """Pinhole projection.

    points: (N, 3) world; K, R: (3, 3); t: (3,).
    Returns uv: (N, 2) in pixels (image spans [0, W] × [0, H]) and depth: (N,).
    Points behind the camera get a meaningless uv; callers must check depth > 0.
    """
    x = np.asarray(points, dtype=np.float64) @ R.T + t
    depth = x[:, 2]
    safe = np.where(np.abs(depth) < 1e-12, 1e-12, depth)
    uvw = x @ K.T
    uv = uvw[:, :2] / safe[:, None]
    return uv, depth


def pixel_ids(points: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray, width: int, height: int) -> np.ndarray:
    """points: (N, 3) → (N,) int64 index v·W + u of the pixel each point projects into, −1 for
    points behind the camera or outside the image. Points on the same pixel share a ray,
    which is what ray pooling groups by.

    The pipeline calls this for every candidate voxel and view (millions of points), so it
    is written as a few element-wise passes with K R and K t folded: a (N, 3) @ (3, 3)
    matmul goes through BLAS, whose threads spin against the network's on a busy CPU."""
    P, c = K @ R, K @ t
    p = np.asarray(points, dtype=np.float64)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    w = x * P[2, 0] + y * P[2, 1] + z * P[2, 2] + c[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (x * P[0, 0] + y * P[0, 1] + z * P[0, 2] + c[0]) / w
        v = (x * P[1, 0] + y * P[1, 1] + z * P[1, 2] + c[1]) / w
    ok = (w > 0) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    ids = np.floor(v, out=v)
    ids *= width
    ids += np.floor(u, out=u)
    out = np.full(len(p), -1, np.int64)
    out[ok] = ids[ok]
    return out


def validate_camera(cam: Camera) -> None:
    """Raise InputError for a camera the method cannot use, naming the camera."""
    for label, a in (("K", cam.K), ("R", cam.R), ("t", cam.t)):
        if not np.all(np.isfinite(a)):
            raise InputError(f"camera {cam.name!r}: {label} contains NaN or infinite values")
    err = np.abs(cam.R @ cam.R.T - np.eye(3)).max()
    if err > ORTHONORMAL_TOLERANCE or np.linalg.det(cam.R) < 0:
        raise InputError(
            f"camera {cam.name!r}: R is not a rotation (|R Rᵀ - I| = {err:.2g}, det = {np.linalg.det(cam.R):.3f})"
        )
    if cam.K[0, 0] <= 0 or cam.K[1, 1] <= 0:
        raise InputError(f"camera {cam.name!r}: focal lengths must be positive (fx={cam.K[0, 0]}, fy={cam.K[1, 1]})")
    if cam.width <= 0 or cam.height <= 0:
        raise InputError(f"camera {cam.name!r}: image size {cam.width}×{cam.height} is empty")
