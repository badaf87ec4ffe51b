"""Where the far points of a reconstruction lie: for each validation scene, the points more than
FAR voxels from the reference surface, split by where the cameras put them: in front of the
visible surface (in free space) in at least half of the views that see them, or behind it
in every view (inside objects or under the ground). Free-space points are false surfaces the
network fires on; they are what drives the mean accuracy up.

    PYTHONPATH=. .venv-backend/bin/python benchmarks/far_points.py runs/final4/validate \
        [--scenes runs/cycles_val] [--method trained] [--far 3]

RUN_DIR holds SCENE/METHOD.ply as benchmarks/validate.py writes them. The visible surface of
a view is a depth map splatted from the reference points (3×3 minimum), so a point counts as
in front when it is more than 2 voxels nearer the camera than that depth.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

from validate import find_scenes  # noqa: E402

from surfacenet_addon.evaluation import load_reference  # noqa: E402
from surfacenet_addon.job import load_job  # noqa: E402
from surfacenet_addon.io.ply import read_ply  # noqa: E402
from surfacenet_addon.view_selection.visibility import splat_depth  # noqa: E402


def reference_depth(cam, ref: np.ndarray) -> np.ndarray:
    """(H, W) depth of the nearest reference point per pixel, spread to its 3×3 neighbours
    (the reference is about one point per pixel, so single pixels would leave holes); inf
    where none. The visibility pass splats its first-pass points the same way."""
    return splat_depth(cam, ref)


def classify(points: np.ndarray, cameras, ref: np.ndarray, margin: float) -> dict:
    """For each point: views that see it (inside the image, in front of the camera), and in
    how many it is more than `margin` in front of / behind the visible reference surface."""
    n = len(points)
    seen, front, behind = np.zeros(n), np.zeros(n), np.zeros(n)
    for cam in cameras:
        depth = reference_depth(cam, ref)
        uv, z = cam.project(points)
        u, v = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
        ok = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        d = np.full(n, np.inf)
        d[ok] = depth[v[ok], u[ok]]
        seen += ok
        front += ok & (z < d - margin)
        behind += ok & (z > d + margin)
    return {"seen": seen, "front": front, "behind": behind}


def main() -> int:
    from scipy.spatial import cKDTree

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", help="folder with SCENE/METHOD.ply (benchmarks/validate.py --out)")
    ap.add_argument("--scenes", default=os.path.join(ROOT, "runs", "cycles_val"))
    ap.add_argument("--method", default="trained")
    ap.add_argument("--far", type=float, default=3.0, help="distance to the reference, voxels, beyond which a point is far")
    a = ap.parse_args()
    print(f"{'scene':10} {'points':>7} {'far':>6} {'far %':>6} {'in free space':>13} {'behind':>7} {'other':>6}  share of Σ distance")
    for scene in find_scenes(a.scenes):
        name = os.path.basename(scene)
        ply = os.path.join(a.run_dir, name, f"{a.method}.ply")
        if not os.path.exists(ply):
            print(f"{name:10} no {ply}")
            continue
        job = load_job(os.path.join(scene, "job.json"))
        ref = load_reference(os.path.join(scene, "reference.npy"))
        pts = read_ply(ply)[0]
        dist = cKDTree(ref).query(pts)[0] / job.voxel_size
        far = dist > a.far
        c = classify(pts[far], job.cameras, ref, 2 * job.voxel_size)
        free = c["front"] >= 0.5 * np.maximum(c["seen"], 1)
        behind = (c["behind"] == c["seen"]) & (c["seen"] > 0) & ~free
        n_far = int(far.sum())
        print(f"{name:10} {len(pts):7d} {n_far:6d} {100 * n_far / max(len(pts), 1):5.1f}% "
              f"{100 * free.mean() if n_far else 0:12.0f}% {100 * behind.mean() if n_far else 0:6.0f}% "
              f"{100 * max(0.0, 1 - free.mean() - behind.mean()) if n_far else 0:5.0f}%  "
              f"{dist[far].sum() / max(dist.sum(), 1e-12):.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
