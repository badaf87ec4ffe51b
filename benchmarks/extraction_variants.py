"""Thinner or cleaner points from the same caches: is the suite's score the extraction's or the
network's? Scores, on the scenes of a suite_score.py folder, the defaults' points against three
post-processes none of which the product uses:

- neighbours: drop points with fewer than k others within r voxels (isolated strays);
- nms: keep a point only where the fused probability, smoothed (Gaussian σ voxels), is at
  least that of its two neighbours along the smoothed gradient, less a tolerance (a thin band);
- ridge: move each point along the normal of the smoothed probability's structure tensor to
  the highest value within ±reach voxels (the band's ridge);
- shift: move every point δ voxels away from the cameras along the normal of its neighbours
  (undoing a band offset towards the cameras, if there were one).

Before the variants each scene's line gives the defaults' points' signed offset from the true
surface along its camera-facing normal (median and quartiles, voxels; points within 2 voxels).

    .venv-backend/bin/python benchmarks/extraction_variants.py runs/suite_scores/NAME [--suite runs/suite]

Prints F@1 voxel (precision / recall) per scene and variant, then the means. scipy only here.
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from benchmarks.evaluation import validation as V  # noqa: E402
from surfacenet_addon.extraction.surface_extraction import Extractor  # noqa: E402
from surfacenet_addon.io.result_cache import load_cache  # noqa: E402
from surfacenet_addon.job import Params  # noqa: E402

VARIANTS = [("defaults", {})] + [(f"neighbours r{r} k{k}", {"r": r, "k": k}) for r in (1.5, 2.5) for k in (4, 8)] \
    + [("nms σ1", {"sigma": 1.0, "tol": 0.0}), ("nms σ1 tol 0.1", {"sigma": 1.0, "tol": 0.1})] \
    + [("ridge σ0.7 reach 2", {"sigma": 0.7, "reach": 2.0})] \
    + [(f"shift {d} voxel", {"shift": d}) for d in (0.25, 0.5)]
#: The 13 directions of a 3-D non-maximum suppression: a gradient component counts when it is
#: at least sin(22.5°) of the gradient's length.
AXIS_SHARE = 0.3827


def cube_fields(cache, probs, rows, sigma: float):
    """For each cube that holds some of `rows`: (k, its fused probabilities as a dense s³
    array (missing rows 0) smoothed by a Gaussian of sigma voxels, the indices into `rows` of
    its rows). The cache's rows and `rows` are grouped by cube once, by sorting."""
    s = cache.cube_size
    order = np.argsort(cache.voxel_cube, kind="stable")
    by_cube = cache.voxel_cube[order]
    row_cube = cache.voxel_cube[rows]
    row_order = np.argsort(row_cube, kind="stable")
    by_row_cube = row_cube[row_order]
    for k in np.unique(row_cube):
        mine = order[np.searchsorted(by_cube, k) : np.searchsorted(by_cube, k, "right")]
        loc = cache.voxel_coords[mine] - cache.cube_origins[k]
        p = np.zeros((s, s, s), np.float32)
        p[loc[:, 0], loc[:, 1], loc[:, 2]] = probs[mine]
        sel = row_order[np.searchsorted(by_row_cube, k) : np.searchsorted(by_row_cube, k, "right")]
        yield k, ndimage.gaussian_filter(p, sigma), sel


def nms_keep(cache, probs, rows, sigma: float, tol: float) -> np.ndarray:
    keep = np.zeros(len(rows), bool)
    s = cache.cube_size
    for k, g, sel in cube_fields(cache, probs, rows, sigma):
        loc = cache.voxel_coords[rows[sel]] - cache.cube_origins[k]
        grad = np.stack(np.gradient(g), -1)[loc[:, 0], loc[:, 1], loc[:, 2]]
        n = grad / (np.linalg.norm(grad, axis=1, keepdims=True) + 1e-12)
        d = (np.sign(n) * (np.abs(n) > AXIS_SHARE)).astype(int)
        a, b = np.clip(loc + d, 0, s - 1), np.clip(loc - d, 0, s - 1)
        g0 = g[loc[:, 0], loc[:, 1], loc[:, 2]]
        keep[sel] = (g0 >= g[a[:, 0], a[:, 1], a[:, 2]] - tol) & (g0 >= g[b[:, 0], b[:, 1], b[:, 2]] - tol)
    return keep


def ridge_points(cache, probs, rows, sigma: float, reach: float) -> np.ndarray:
    """The rows' voxel centres (voxel units) moved onto the ridge of the smoothed probability."""
    out = cache.voxel_coords[rows].astype(np.float64)
    steps = np.arange(-reach, reach + 1e-9, 0.25)
    for k, g, sel in cube_fields(cache, probs, rows, sigma):
        grad = np.gradient(g)
        x = out[sel] - cache.cube_origins[k]
        i = x.astype(int)
        tensor = np.empty((len(sel), 3, 3))
        for a in range(3):
            for b in range(a, 3):
                t = ndimage.gaussian_filter(grad[a] * grad[b], 1.5)[i[:, 0], i[:, 1], i[:, 2]]
                tensor[:, a, b] = tensor[:, b, a] = t
        normal = np.linalg.eigh(tensor)[1][:, :, 2]
        samples = x[:, None, :] + steps[None, :, None] * normal[:, None, :]
        val = ndimage.map_coordinates(g, samples.reshape(-1, 3).T, order=1, mode="constant").reshape(len(sel), -1)
        best = np.argmax(val - 1e-4 * np.abs(steps), 1)  # the nearest of equal maxima
        out[sel] = x + steps[best][:, None] * normal + cache.cube_origins[k]
    return out


def camera_centres(job: dict) -> np.ndarray:
    """(V, 3) world centres −Rᵀt of a job.json's cameras."""
    return np.array([-np.array(c["R"]).T @ np.array(c["t"]) for c in job["cameras"]])


def facing_normals(points: np.ndarray, centres: np.ndarray, k: int = 16) -> np.ndarray:
    """Unit normals of a cloud (the least-variance axis of each point's k neighbours), each
    turned to the side where most of the cameras are."""
    _, idx = cKDTree(points).query(points, k=min(k, len(points)))
    nb = points[idx] - points[idx].mean(1, keepdims=True)
    n = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))[1][:, :, 0]
    to_cam = centres[None] - points[:, None]
    to_cam /= np.linalg.norm(to_cam, axis=2, keepdims=True)
    side = np.sign(np.einsum("nj,ncj->nc", n, to_cam).sum(1))
    return n * np.where(side == 0, 1.0, side)[:, None]


def signed_offsets(points: np.ndarray, surface: np.ndarray, centres: np.ndarray, voxel: float) -> np.ndarray:
    """Each point's offset from its nearest surface sample along that sample's camera-facing
    normal, in voxels (positive: towards the cameras), for the points within 2 voxels."""
    d, i = cKDTree(surface).query(points)
    off = np.einsum("nj,nj->n", points - surface[i], facing_normals(surface, centres)[i]) / voxel
    return off[d < 2 * voxel]


def variant_points(cache, surf, probs, variant, normals) -> np.ndarray:
    """The points of one variant, from the defaults' surface `surf`, the fused `probs` and the
    points' camera-facing `normals`."""
    v = variant[1]
    if not v:
        return surf.points
    if "shift" in v:
        return surf.points - v["shift"] * cache.voxel_size * normals
    if "k" in v:
        tree = cKDTree(surf.points)
        counts = tree.query_ball_point(surf.points, v["r"] * cache.voxel_size, return_length=True) - 1
        return surf.points[counts >= v["k"]]
    if "tol" in v:
        return surf.points[nms_keep(cache, probs, surf.rows, v["sigma"], v["tol"])]
    return cache.origin + ridge_points(cache, probs, surf.rows, v["sigma"], v["reach"]) * cache.voxel_size


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scores", help="a suite_score.py folder (SCENE/weights.npz)")
    ap.add_argument("--suite", default=os.path.join(ROOT, "runs", "suite"))
    a = ap.parse_args(argv)
    params = Params()
    means = {name: [] for name, _ in VARIANTS}
    offsets = []
    for npz in sorted(glob.glob(os.path.join(a.scores, "*", "weights.npz"))):
        scene = os.path.basename(os.path.dirname(npz))
        folder = os.path.join(a.suite, scene)
        job = json.load(open(os.path.join(folder, "job.json")))
        seen, whole = V.load_scene_references(folder, job["voxel_size"])
        centres = camera_centres(job)
        cache = load_cache(npz)
        ex = Extractor(cache)
        surf, probs = ex.extract(params), ex.fused(params.nv)
        off = signed_offsets(surf.points, whole.points, centres, cache.voxel_size)
        offsets.append(off)
        normals = facing_normals(surf.points, centres)  # once per scene, for every shift
        cells = [f"offset {np.median(off):+.2f} [{np.percentile(off, 25):+.2f}, {np.percentile(off, 75):+.2f}]"]
        for variant in VARIANTS:
            m = V.measure(variant_points(cache, surf, probs, variant, normals), seen, surface=whole)
            means[variant[0]].append(m["fscore_1vox"])
            cells.append(f"{m['fscore_1vox']:.3f} ({m['precision_1vox']:.2f}/{m['recall_1vox']:.2f})")
        print(f"{scene:18s} " + "  ".join(cells), flush=True)
    off = np.concatenate(offsets)
    print(f"signed offset from the surface, all scenes: median {np.median(off):+.2f}, quartiles "
          f"{np.percentile(off, 25):+.2f} / {np.percentile(off, 75):+.2f} voxel over {len(off):,} points")
    for name, f in means.items():
        print(f"{name:22s} F@1 voxel {np.mean(f):.4f} over {len(f)} scenes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
