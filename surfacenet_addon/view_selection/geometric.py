"""Which view pairs look at a cube, and how much each pair's prediction counts.

The geometric rule (the fallback until the learned r(θ, d, e_i, e_j) of paper sec. 4.1
exists): a view is usable for a cube when it sees at least `min_coverage` of the cube's
corners and centre in front of it and inside its image; a pair's score is its coverage times
a bell on the baseline angle θ between the two rays to the cube centre, highest near
`best_angle` (wide enough for depth, narrow enough that both views see the same surface
patch), zero outside [min_angle, max_angle]. The N_v best pairs are fused with equal weights
(the paper's plain-mean fusion), each view appearing in at most `max_pairs_per_view` of a
cube's pairs, so that ray pooling gets votes from many distinct views.

numpy only: runs once per job on cube centres, not per voxel.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PairRule:
    """Parameters of the geometric pair rule (angles in degrees)."""

    min_angle: float = 4.0
    """Pairs with a smaller baseline angle see too little parallax."""
    max_angle: float = 60.0
    """Pairs with a larger angle rarely see the same side of a surface."""
    best_angle: float = 20.0
    """Angle of the highest score."""
    angle_sigma: float = 12.0
    """Width of the bell on the angle."""
    min_coverage: float = 0.25
    """Fraction of the cube's test points (a 4×4×4 lattice) a view must see."""
    max_pairs_per_view: int = 2
    """Most pairs of one cube that may share a view."""
    max_learned_views: int = 16
    """Most views per cube whose patches the learned selection embeds (spread_views); the
    embedding of every (cube, view) is what the learned selection spends its time on."""


def view_coverage(cube_points: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Fraction of each cube's test points that each view sees.

    cube_points: (C, Q, 3) world points per cube (corners and centre); K, R: (V, 3, 3);
    t: (V, 3); sizes: (V, 2) width, height → (C, V) in [0, 1].
    """
    C, Q, _ = cube_points.shape
    pts = cube_points.reshape(-1, 3)
    out = np.zeros((C, len(K)))
    for v in range(len(K)):
        x = pts @ R[v].T + t[v]
        z = x[:, 2]
        uv = (x @ K[v].T)[:, :2] / np.where(z > 1e-12, z, 1e-12)[:, None]
        ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= sizes[v, 0]) & (uv[:, 1] >= 0) & (uv[:, 1] <= sizes[v, 1])
        out[:, v] = ok.reshape(C, Q).mean(1)
    return out


def pair_angles(centers: np.ndarray, cam_centers: np.ndarray) -> np.ndarray:
    """centers: (C, 3), cam_centers: (V, 3) → (C, V, V) angle in degrees between the rays
    from each camera centre to each cube centre."""
    d = centers[:, None, :] - cam_centers[None, :, :]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    cos = np.clip(np.einsum("cvk,cwk->cvw", d, d), -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def spread_views(usable: np.ndarray, coverage: np.ndarray, angles: np.ndarray, max_views: int) -> np.ndarray:
    """At most max_views usable views per cube, spread over the directions the cube is seen
    from: the view of highest coverage first, then again and again the usable view whose
    smallest angle to the views already kept is largest (farthest-point sampling on the
    rays to the cube centre). A dense capture (49 views on an arc) keeps views about as far
    apart as the geometric rule's best pair angle, a sparse one keeps all its views.

    usable: (C, V) bool; coverage: (C, V); angles: (C, V, V) degrees → (C, V) bool ⊆ usable.
    """
    C, V = usable.shape
    if max_views >= V:
        return usable.copy()
    keep = np.zeros_like(usable)
    rows = np.arange(C)
    first = np.argmax(np.where(usable, coverage, -1.0), axis=1)
    has = usable[rows, first]
    keep[rows[has], first[has]] = True
    nearest = np.where(usable, angles[rows, first], -np.inf)  # (C, V) angle to the closest kept view
    for _ in range(max_views - 1):
        cand = np.where(keep | ~usable, -np.inf, nearest)
        nxt = np.argmax(cand, axis=1)
        ok = np.isfinite(cand[rows, nxt])
        keep[rows[ok], nxt[ok]] = True
        nearest = np.minimum(nearest, angles[rows, nxt])
    return keep


def select_pairs(coverage: np.ndarray, angles: np.ndarray, nv: int, rule: PairRule = PairRule()):
    """Choose up to nv pairs per cube.

    coverage: (C, V); angles: (C, V, V) degrees.
    Returns pairs (C, nv, 2) int16 (−1 padding), weights (C, nv) float32 (1 for a pair, 0
    for padding) and scores (C, nv) float32 (the rule's score, for reports).
    """
    V = coverage.shape[1]
    usable = coverage >= rule.min_coverage
    bell = np.exp(-0.5 * ((angles - rule.best_angle) / rule.angle_sigma) ** 2)
    inside = (angles >= rule.min_angle) & (angles <= rule.max_angle)
    score = bell * inside * (coverage[:, :, None] * coverage[:, None, :]) * (usable[:, :, None] & usable[:, None, :])
    iu, ju = np.triu_indices(V, 1)
    flat = score[:, iu, ju]  # (C, V(V-1)/2)
    pairs, scores = greedy_pairs(flat, flat > 0, iu, ju, nv, V, rule.max_pairs_per_view)
    weights = (pairs[:, :, 0] >= 0).astype(np.float32)
    return pairs, weights, scores


def greedy_pairs(values: np.ndarray, ok: np.ndarray, iu: np.ndarray, ju: np.ndarray, nv: int, V: int,
                 max_pairs_per_view: int):
    """Up to nv pairs per cube in decreasing `values`, stopping at the first pair that is not
    `ok`, each view in at most max_pairs_per_view chosen pairs. values, ok: (C, Q) over the
    pairs (iu[q], ju[q]). Returns pairs (C, nv, 2) int16 (−1 padding) and their values (C, nv)
    float32 (0 for padding). The loop is over cubes and a few candidate pairs each; it runs
    once per job on at most ~10^5 cubes."""
    C = values.shape[0]
    order = np.argsort(-values, axis=1, kind="stable")
    pairs = np.full((C, nv, 2), -1, np.int16)
    out = np.zeros((C, nv), np.float32)
    top = min(order.shape[1], max(4 * nv, nv + 2 * V))
    for c in range(C):
        used = np.zeros(V, np.int32)
        k = 0
        for q in order[c, :top]:
            if k == nv or not ok[c, q]:
                break
            i, j = iu[q], ju[q]
            if used[i] >= max_pairs_per_view or used[j] >= max_pairs_per_view:
                continue
            pairs[c, k] = (i, j)
            out[c, k] = values[c, q]
            used[i] += 1
            used[j] += 1
            k += 1
    return pairs, out


def cube_test_points(cube_origins: np.ndarray, origin: np.ndarray, voxel_size: float, s: int) -> np.ndarray:
    """(C, 3) cube origins → (C, 65, 3) world points: a 4×4×4 lattice spanning the cube,
    then its centre (last, used for the pair angles)."""
    f = (np.arange(4) + 0.5) / 4
    lattice = np.stack(np.meshgrid(f, f, f, indexing="ij"), -1).reshape(-1, 3)
    pts = np.vstack([lattice, [[0.5, 0.5, 0.5]]])
    lo = origin + cube_origins * voxel_size
    return lo[:, None, :] + pts[None] * (s - 1) * voxel_size
