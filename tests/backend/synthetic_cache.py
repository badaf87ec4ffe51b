"""Builders of synthetic result caches for the post-processing tests and benchmarks.

Not product code: the product never fabricates a cache. Cubes sit on the tiling lattice
(origins at multiples of s − 2m), each stores the voxels of its box near a wavy height field
(or a random subset), and the rays come from orthographic projections, so voxels share rays
and neighbour cubes share voxels the way real caches do.
"""
from __future__ import annotations

import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from surfacenet_addon.io.result_cache import ResultCache  # noqa: E402


def synthetic_cache(
    seed: int = 0,
    cubes=(2, 2, 1),
    s: int = 8,
    m: int = 1,
    P: int = 3,
    V: int = 6,
    thickness: float = 2.0,
    keep: float = 1.0,
    ties: int | None = None,
    pad: float = 0.2,
    outside: float = 0.05,
    width: int = 512,
    noise: float = 0.15,
    peak: float = 1.0,
    spread: float = 0.5,
    pixels_per_voxel: float = 1.0,
) -> ResultCache:
    """A cache of len(cubes) lattice cubes of edge s around a height field.

    thickness: voxels within this distance (along z) of the surface are stored (a band).
    keep: fraction of the band each cube stores (random subset, independent per cube).
    ties: quantise pair probabilities to this many levels (many exact ties), None: float16.
    pad: probability that a pair slot past the first is padding (−1, weight 0).
    outside: probability that a ray is −1 (outside that image).
    spread: horizontal spread of the view directions (they look down along −z around it).
    pixels_per_voxel: image scale of the orthographic views.
    noise, peak: pair probability = peak · exp(−d² / 2) + N(0, noise²), clipped to [0, 1].
    """
    rng = np.random.default_rng(seed)
    stride = s - 2 * m
    gx, gy, gz = cubes
    lattice = np.stack(np.meshgrid(np.arange(gx), np.arange(gy), np.arange(gz), indexing="ij"), -1).reshape(-1, 3)
    origins = (lattice * stride).astype(np.int32)
    C = len(origins)
    grid_shape = np.array(cubes) * stride + 2 * m
    height = grid_shape[2] / 2.0
    amp = max(grid_shape[2] / 6.0, 1.0)
    phase = rng.uniform(0, 2 * np.pi, 2)

    def surface_z(x, y):
        return height + amp * np.sin(x / 5.0 + phase[0]) * np.cos(y / 7.0 + phase[1])

    # View pairs: distinct views per slot, some padding after the first slot.
    pairs = np.full((C, P, 2), -1, np.int16)
    weights = np.zeros((C, P), np.float32)
    for c in range(C):
        for k in range(P):
            if k > 0 and rng.random() < pad:
                continue
            a, b = rng.choice(V, 2, replace=False)
            pairs[c, k] = (a, b)
            weights[c, k] = rng.uniform(0.1, 1.0)
    # Orthographic views: pixel = (row, col) of the voxel centre projected on a random plane.
    basis = []
    for _ in range(V):
        d = np.append(rng.normal(0, spread, 2), 1.0)  # looking down on the height field
        d /= np.linalg.norm(d)
        e1 = np.cross(d, [0.3, 0.5, 0.8])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)
        basis.append(np.stack([e1, e2]))
    basis = np.array(basis) * rng.uniform(pixels_per_voxel * 0.8, pixels_per_voxel * 1.25, (V, 1, 1))

    local = np.stack(np.meshgrid(np.arange(s), np.arange(s), np.arange(s), indexing="ij"), -1).reshape(-1, 3)
    out = {k: [] for k in ("coords", "cube", "core", "probs", "rays")}
    for c in range(C):
        g = origins[c] + local
        d = g[:, 2] - surface_z(g[:, 0], g[:, 1])
        sel = np.abs(d) <= thickness
        if keep < 1.0:
            sel &= rng.random(len(g)) < keep
        g, d, loc = g[sel], d[sel], local[sel]
        n = len(g)
        base = peak * np.exp(-(d**2) / 2.0)
        probs = np.clip(base[:, None] + rng.normal(0, noise, (n, P)), 0, 1)
        if ties:
            probs = np.round(probs * ties) / ties
        probs[:, ~(weights[c] > 0)] = 0
        rays = np.full((n, 2 * P), -1, np.int64)
        for k in range(P):
            for a in range(2):
                v = int(pairs[c, k, a])
                if v < 0:
                    continue
                uv = np.floor(g @ basis[v].T).astype(np.int64) + width // 2
                r = uv[:, 0] * width + uv[:, 1]
                r[rng.random(n) < outside] = -1
                rays[:, 2 * k + a] = r
        core = ((loc >= m) & (loc < s - m)).all(axis=1)
        out["coords"].append(g)
        out["cube"].append(np.full(n, c))
        out["core"].append(core)
        out["probs"].append(probs)
        out["rays"].append(rays)
    M = sum(len(x) for x in out["coords"])
    return ResultCache(
        voxel_size=0.5,
        floor=0.0,
        origin=np.array([1.0, -2.0, 0.25]),
        grid_shape=grid_shape,
        cube_size=s,
        cube_margin=m,
        cube_origins=origins,
        cube_pairs=pairs,
        cube_pair_weights=weights,
        voxel_coords=np.concatenate(out["coords"]),
        voxel_cube=np.concatenate(out["cube"]),
        voxel_core=np.concatenate(out["core"]),
        voxel_pair_probs=np.concatenate(out["probs"]).astype(np.float16),
        voxel_rays=np.concatenate(out["rays"]),
        voxel_colors=rng.integers(0, 256, (M, 3)),
        camera_names=np.array([f"view{v:02d}" for v in range(V)]),
    )
