"""Small end-to-end inputs made inside the tests: a rendered scene and a weights file."""
import os

import numpy as np
import torch

from surfacenet_addon.geometry.camera import Camera
from surfacenet_addon.job import Job, Params, load_job
from surfacenet_addon.network.surfacenet import SurfaceNet, SurfaceNetConfig
from surfacenet_addon.training.synthetic_scene import write_scene
from surfacenet_addon.network.weights import save_weights


def tiny_scene(root, n_views=8, size=(96, 72), voxel_size=0.08, visibility_pass=False) -> Job:
    """A held-out generated scene, small enough that a run takes a few seconds. One run by
    default (the product's default is two, Job.visibility_pass): most tests look at one run's
    machinery, and test_visibility.py at the second."""
    path = os.path.join(str(root), "scene")
    if not os.path.exists(os.path.join(path, "job.json")):
        write_scene(path, n_views=n_views, size=size, voxel_size=voxel_size)
    job = load_job(path)
    job.visibility_pass = visibility_pass
    return job


def untrained_weights(root, width=0.25) -> str:
    """A randomly initialised network: exercises every path of the pipeline, predicts nothing."""
    path = os.path.join(str(root), f"untrained_{width}.pt")
    if not os.path.exists(path):
        torch.manual_seed(0)
        save_weights(path, SurfaceNet(SurfaceNetConfig(width=width)))
    return path


def ring_cameras(n: int, radius: float, height: float, f: float, width: int, height_px: int) -> list[Camera]:
    """n cameras on a ring of `radius` at `height` around the origin, each looking at it
    (OpenCV convention: x right, y down, z forward), without images."""
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        c = np.array([radius * np.cos(a), radius * np.sin(a), height])
        fwd = -c / np.linalg.norm(c)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        R = np.stack([right, np.cross(fwd, right), fwd])
        cams.append(Camera(f"v{i}", [[f, 0, width / 2], [0, f, height_px / 2], [0, 0, 1]], R, -R @ c, width, height_px))
    return cams
