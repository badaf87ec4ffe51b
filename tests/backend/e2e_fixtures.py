"""Small end-to-end inputs made inside the tests: a rendered scene and a weights file."""
import os

import numpy as np
import torch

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
