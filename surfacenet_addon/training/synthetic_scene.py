"""A generated scene written out as a dataset: PNG images, a job.json and reference points.

Uses the training renderer (training/) with seeds outside the training range, so a test or
a demo can reconstruct a scene with exact ground truth and no data of its own:

    python -m surfacenet_addon.training.synthetic_scene OUT_DIR --seed 900001 --views 24

The reference is the union of every view's depth map back-projected to 3D: exactly the
surface the cameras see (hidden faces such as the ground under an object are not in it,
so completeness is not charged for what no method could recover).
"""
from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np
import torch

from ..geometry.camera import Camera
from ..job import Job, Params, RunConfig
from .renderer import render
from .scene_generator import Rig, look_at, random_scene

#: Seeds at or above this are never drawn by training (see training/config.py).
HELD_OUT_SEED_BASE = 900_000


def ring_rig(n_views: int, size=(160, 120), fov_deg=45.0, elevation_deg=30.0, distance=3.4):
    """n cameras evenly on a ring looking at the scene's centre (a typical turntable capture)."""
    W, H = size
    f = W / 2 / math.tan(math.radians(fov_deg) / 2)
    az = torch.arange(n_views, dtype=torch.float64) * (2 * math.pi / n_views)
    el = torch.full((n_views,), math.radians(elevation_deg), dtype=torch.float64)
    eye = torch.stack([distance * torch.cos(el) * torch.cos(az), distance * torch.cos(el) * torch.sin(az), distance * torch.sin(el)], -1)
    target = torch.tensor([0.0, 0.0, 0.15], dtype=torch.float64).expand(n_views, 3)
    R, t = look_at(eye, target)
    K = torch.tensor([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]], dtype=torch.float64).expand(n_views, 3, 3).clone()
    return Rig(K, R, t, W, H, "ring")


def reference_points(depth: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray, bbox, stride: int = 1) -> np.ndarray:
    """Back-project depth maps (V, H, W) (z-depth, inf = background) to world points (N, 3)
    inside bbox."""
    pts = []
    V, H, W = depth.shape
    jj, ii = np.meshgrid(np.arange(0, W, stride) + 0.5, np.arange(0, H, stride) + 0.5)
    for v in range(V):
        z = depth[v, ::stride, ::stride]
        ok = np.isfinite(z)
        pix = np.stack([jj[ok], ii[ok], np.ones(ok.sum())], -1) * z[ok][:, None]
        xc = pix @ np.linalg.inv(K[v]).T
        pts.append((xc - t[v]) @ R[v])  # Rᵀ (x_cam − t)
    p = np.concatenate(pts)
    lo, hi = np.asarray(bbox[:3]), np.asarray(bbox[3:])
    return p[np.all((p >= lo) & (p <= hi), axis=1)]


def write_scene(out_dir: str, seed: int = HELD_OUT_SEED_BASE + 1, n_views: int = 24, size=(160, 120),
                voxel_size: float = 0.03, bbox=(-1.3, -1.3, -0.1, 1.3, 1.3, 1.3), flat_backdrop: bool = False) -> Job:
    """Render scene `seed` from a ring of n_views cameras into out_dir (images/, job.json,
    reference.npy) and return the job. flat_backdrop: one uniform colour behind the scene
    instead of the noisy sky (training.renderer.background)."""
    import cv2

    os.makedirs(os.path.join(out_dir, "images"), exist_ok=True)
    scene = random_scene(seed)
    rig = ring_rig(n_views, size)
    renders = render(scene, rig, seed=seed, noise_sigma=0.005, plain_background_p=1.0 if flat_backdrop else 0.0)
    K, R, t = rig.K.numpy(), rig.R.numpy(), rig.t.numpy()
    cams = []
    for v in range(n_views):
        name = f"view_{v:03d}"
        rel = os.path.join("images", name + ".png")
        cv2.imwrite(os.path.join(out_dir, rel), renders.images[v].numpy()[:, :, ::-1])
        cams.append(Camera(name, K[v], R[v], t[v], rig.width, rig.height, rel))
    ref = reference_points(renders.depth.numpy(), K, R, t, bbox)
    np.save(os.path.join(out_dir, "reference.npy"), ref.astype(np.float32))
    job = Job(cameras=cams, bbox=bbox, voxel_size=voxel_size, config=RunConfig(params=Params(nv=3)), base_dir=out_dir)
    job.save(os.path.join(out_dir, "job.json"))
    return job


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m surfacenet_addon.training.synthetic_scene", description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--seed", type=int, default=HELD_OUT_SEED_BASE + 1)
    p.add_argument("--views", type=int, default=24)
    p.add_argument("--size", type=int, nargs=2, default=(160, 120))
    p.add_argument("--voxel-size", type=float, default=0.03)
    a = p.parse_args(argv)
    job = write_scene(a.out, a.seed, a.views, tuple(a.size), a.voxel_size)
    print(f"wrote {len(job.cameras)} views, job.json and reference.npy to {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
