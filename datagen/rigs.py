"""Camera rigs like real captures: full rings at one or two constant elevations, front-only
arcs (facades), hemispheres, DTU-like rows of arcs, and sparse 8–12 view sets; and the
cameras' matrices in the OpenCV convention (docs/ARCHITECTURE.md, "Conventions").

A rig is a list of (eye, target) pairs in world units; cameras look at their target with +z
of the world up in the image. Needs bpy only for making the camera objects.
"""
from __future__ import annotations

import math

import numpy as np

RIGS = ("ring", "two_rings", "front_arc", "hemisphere", "dtu_arcs", "sparse")
SENSOR_WIDTH = 36.0
_FLIP = np.diag([1.0, -1.0, -1.0])


def _on_sphere(centre, dist, azim, elev) -> np.ndarray:
    """(N, 3) eyes at azimuths/elevations (radians) and distance from centre."""
    azim, elev = np.asarray(azim, float), np.asarray(elev, float)
    d = np.stack([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)], -1)
    return np.asarray(centre, float) + dist * d


def rig_eyes(kind: str, rng, centre, dist: float, front_azim: float | None = None) -> np.ndarray:
    """Camera centres (N, 3) of a rig of `kind` around centre at about `dist`.

    front_azim: the direction (azimuth, radians) the scene faces; arcs are centred on it."""
    front = rng.uniform(0, 2 * math.pi) if front_azim is None else front_azim
    jit = lambda n, a: rng.normal(0, a, n)  # noqa: E731  small irregularities of a hand-held capture
    if kind == "ring":
        n = int(rng.integers(12, 21))
        az = rng.uniform(0, 2 * math.pi) + 2 * math.pi * np.arange(n) / n
        el = np.full(n, math.radians(rng.uniform(5, 45)))
        return _on_sphere(centre, dist, az + jit(n, 0.02), el)
    if kind == "two_rings":
        n = int(rng.integers(8, 12))
        az0 = rng.uniform(0, 2 * math.pi)
        az = np.concatenate([az0 + 2 * math.pi * np.arange(n) / n, az0 + math.pi / n + 2 * math.pi * np.arange(n) / n])
        e1, e2 = math.radians(rng.uniform(5, 25)), math.radians(rng.uniform(30, 60))
        el = np.concatenate([np.full(n, e1), np.full(n, e2)])
        return _on_sphere(centre, dist, az, el)
    if kind == "front_arc":
        n_rows = int(rng.integers(1, 4))
        per = int(rng.integers(5, 9))
        span = math.radians(rng.uniform(50, 140))
        az = np.concatenate([front + np.linspace(-span / 2, span / 2, per) for _ in range(n_rows)])
        el = np.concatenate([np.full(per, math.radians(e)) for e in np.sort(rng.uniform(0, 35, n_rows))])
        return _on_sphere(centre, dist * rng.uniform(0.9, 1.1, len(az))[:, None], az + jit(len(az), 0.02), el)
    if kind == "hemisphere":
        n = int(rng.integers(14, 21))
        k = np.arange(n) + 0.5
        z = np.sin(math.radians(12)) + (np.sin(math.radians(75)) - np.sin(math.radians(12))) * k / n
        az = rng.uniform(0, 2 * math.pi) + math.pi * (3 - math.sqrt(5)) * k  # Fibonacci spiral
        return _on_sphere(centre, dist, az, np.arcsin(z))
    if kind == "dtu_arcs":
        rows = int(rng.integers(3, 5))
        span = math.radians(rng.uniform(80, 130))
        eyes = []
        for r, e in enumerate(np.linspace(15, 50, rows)):
            per = 7 - r
            eyes.append(_on_sphere(centre, dist, front + np.linspace(-span / 2, span / 2, per), np.full(per, math.radians(e))))
        return np.concatenate(eyes)
    if kind == "sparse":
        n = int(rng.integers(8, 13))
        if rng.random() < 0.5:  # a sparse ring
            az = rng.uniform(0, 2 * math.pi) + 2 * math.pi * np.arange(n) / n
            el = np.full(n, math.radians(rng.uniform(10, 40)))
        else:  # a sparse front arc
            span = math.radians(rng.uniform(60, 120))
            az = front + np.linspace(-span / 2, span / 2, n)
            el = np.full(n, math.radians(rng.uniform(0, 30)))
        return _on_sphere(centre, dist, az + jit(n, 0.05), el)
    raise ValueError(f"unknown rig {kind!r}; expected one of {RIGS}")


def add_cameras(scene, eyes: np.ndarray, targets: np.ndarray, lens: float, roll_deg: float = 0.0) -> list:
    """Camera objects at eyes looking at targets (one lens, horizontal sensor fit)."""
    import bpy
    from mathutils import Vector

    cams = []
    for i, (eye, tgt) in enumerate(zip(eyes, targets)):
        data = bpy.data.cameras.new(f"cam{i:02d}")
        data.lens = lens
        data.sensor_width = SENSOR_WIDTH
        data.sensor_fit = "HORIZONTAL"
        data.clip_start = 0.01
        data.clip_end = 200.0
        obj = bpy.data.objects.new(f"cam{i:02d}", data)
        scene.collection.objects.link(obj)
        obj.location = Vector(eye)
        q = (Vector(tgt) - Vector(eye)).to_track_quat("-Z", "Y")
        if roll_deg:
            from mathutils import Quaternion

            q = q @ Quaternion((0, 0, 1), math.radians(roll_deg))
        obj.rotation_euler = q.to_euler()
        cams.append(obj)
    return cams


def camera_matrices(cam_obj, width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A perspective camera with horizontal sensor fit, square pixels and no shift → K, R, t
    (OpenCV: x_cam = R·X + t, pixel ≃ K·x_cam, the image spanning [0, W] × [0, H])."""
    data = cam_obj.data
    f = data.lens / data.sensor_width * width
    K = np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
    M = np.array(cam_obj.matrix_world.normalized(), dtype=np.float64)
    U, _s, Vt = np.linalg.svd(M[:3, :3])
    R = _FLIP @ (U @ Vt).T
    t = -R @ M[:3, 3]
    return K, R, t
