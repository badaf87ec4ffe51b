"""View pairs, fusion weights and early rejection for the cubes of a job: the learned parts
of view selection (embedding, weighting, rejection) put together, or the geometric rule
where the run asks for it or no view-pair weights are shipped.

`plan_job_pairs` is what the pipeline calls: it returns pairs (C, N_v, 2) and weights
(C, N_v) in exactly the format of geometric.select_pairs, plus the early rejection's keep
mask (rejection.py) and counts for the report.

Backend only (torch).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from .embedding import PatchSampler, cube_view_embeddings
from .geometric import PairRule, cube_test_points, pair_angles, spread_views, view_coverage
from .models import ViewPairModels, default_view_pair_weights, load_view_pair_weights
from .rejection import informative_pairs, reject_cubes
from .weighting import candidate_pairs, cube_softmax, pair_distances, pair_scores, top_pairs


@dataclass
class PairPlan:
    """View pairs, fusion weights and early rejection for the cubes of a job."""

    pairs: np.ndarray
    """(C, nv, 2) int16 view indices, best first; −1 padding (geometric.select_pairs' format)."""
    weights: np.ndarray
    """(C, nv) float32 fusion weight of each slot (0 for padding)."""
    keep: np.ndarray
    """(C,) bool: the cube passed early rejection (all True without rejection)."""
    counts: dict
    """For the report: cubes_rejected and why, modes, seconds."""



def plan_view_pairs(models: ViewPairModels, views, centers: np.ndarray, edge: float, coverage: np.ndarray,
                    angles: np.ndarray, nv: int, rule: PairRule = PairRule(), pairs: str = "learned",
                    fusion: str = "learned", rejection: bool = True, geometric=None, sampler=None) -> PairPlan:
    """Choose and weigh the view pairs of C cubes, and run early rejection (one chunk of
    cubes: the (C, V, V) angles are held at once; `plan_job_pairs` chunks a whole job).

    models: loaded models.load_view_pair_weights(); views: the job's ViewStack;
    centers: (C, 3) world cube centres; edge: cube edge length (s · voxel size);
    coverage: (C, V) (geometric.view_coverage); angles: (C, V, V) degrees
    (geometric.pair_angles); pairs: "learned" (highest r) or "geometric" (then `geometric`
    must be the (pairs, weights) of geometric.select_pairs for these cubes); fusion:
    "learned" (softmax weights) or "mean" (weight 1 per chosen pair); rejection: apply the
    logistic rule; sampler: an embedding.PatchSampler of `views` to reuse across chunks.
    """
    if pairs not in ("learned", "geometric"):
        raise ValueError(f"pairs must be learned or geometric, got {pairs!r}")
    if fusion not in ("learned", "mean"):
        raise ValueError(f"fusion must be learned or mean, got {fusion!r}")
    C, V = coverage.shape
    dev = views.device
    cov = torch.as_tensor(coverage, device=dev)
    ang = torch.as_tensor(angles, device=dev)
    usable = torch.as_tensor(spread_views(coverage >= rule.min_coverage, coverage, angles, rule.max_learned_views), device=dev)
    cand, theta, iu, ju = candidate_pairs(cov, ang, rule, usable)
    emb, _, contrast = cube_view_embeddings(models.embedding, views, torch.as_tensor(centers), edge, usable, sampler=sampler)
    d = pair_distances(emb, iu, ju)
    keep = np.ones(C, bool)
    counts = {"cubes_rejected": 0, "rejected_dissimilar": 0, "rejected_few_pairs": 0, "rejected_flat": 0}
    if rejection:
        informative = informative_pairs(contrast, iu, ju, models.rejection.min_pair_contrast)
        keep, cnt = reject_cubes(models.rejection, d, cand, informative=informative)
        counts = {k: cnt[k] for k in counts}
    need_w = pairs == "learned" or fusion == "learned"
    if need_w:
        scores = pair_scores(models.pair_weight, emb, theta, d, cand, iu, ju)
        w = cube_softmax(scores, cand, models.pair_weight.config.temperature).cpu().numpy()
    else:
        w = None
    cand_np = cand.cpu().numpy()
    if pairs == "learned":
        p, pw = top_pairs(w, cand_np, iu.cpu().numpy(), ju.cpu().numpy(), nv, V, rule.max_pairs_per_view)
    else:
        p = np.asarray(geometric[0]).astype(np.int16)
        pw = np.zeros(p.shape[:2], np.float32)
        if w is not None:
            q = _pair_index(p, V)
            ok = p[..., 0] >= 0
            rows = np.broadcast_to(np.arange(C)[:, None], q.shape)
            pw[ok] = w[rows[ok], q[ok]]
    if fusion == "mean":
        pw = (p[..., 0] >= 0).astype(np.float32)
    counts["candidate_pairs"] = cand_np.sum(1)
    return PairPlan(p, pw.astype(np.float32), keep, counts)


def plan_job_pairs(cameras, views, grid, origins: np.ndarray, s: int, nv: int, geometric, pairs: str = "learned",
                   fusion: str = "learned", rejection: bool = True, weights_path: str | None = None,
                   rule: PairRule = PairRule(), log=None, chunk: int = 1024) -> PairPlan:
    """View pairs, fusion weights and early rejection for all cubes of a job (what the
    pipeline calls, once the images are loaded).

    cameras: the job's Camera list; views: its ViewStack; grid: volume.VoxelGrid; origins:
    (C, 3) cube origins (voxel index); geometric: (pairs (C, nv, 2), weights (C, nv)) of the
    geometric rule for these cubes. pairs / fusion / rejection as in plan_view_pairs.
    weights_path: e, r and rejection weights (None: the shipped file). When the shipped
    file is absent, the geometric rule, the plain mean and no rejection are used (with a
    log line); a named file that does not load raises WeightsError.
    Returns a PairPlan; counts hold pairs, fusion, rejection, cubes_rejected,
    rejected_dissimilar, rejected_few_pairs, rejected_flat (of the rejected: no pair with
    contrast in both patches), rejection_n_min, fusion_temperature (None for
    the plain mean), candidate_pairs_median, seconds.
    """
    log = log or (lambda m: None)
    t0 = time.perf_counter()
    C = len(origins)
    geo_pairs, geo_w = np.asarray(geometric[0]), np.asarray(geometric[1], np.float32)
    wanted = {"pairs": pairs, "fusion": fusion, "rejection": bool(rejection)}
    if pairs == "geometric" and fusion == "mean" and not rejection:
        return PairPlan(geo_pairs, geo_w, np.ones(C, bool), {**wanted, "cubes_rejected": 0, "seconds": 0.0})
    if weights_path is None and default_view_pair_weights() is None:
        log("no view-pair weights shipped: geometric pairs, plain mean, no early rejection")
        return PairPlan(geo_pairs, geo_w, np.ones(C, bool),
                        {"pairs": "geometric", "fusion": "mean", "rejection": False, "cubes_rejected": 0, "seconds": 0.0})
    models = load_view_pair_weights(weights_path, device=views.device)
    K = np.stack([c.K for c in cameras])
    R = np.stack([c.R for c in cameras])
    t = np.stack([c.t for c in cameras])
    sizes = np.array([[c.width, c.height] for c in cameras], float)
    cam_centers = np.stack([c.center for c in cameras])
    out_p = np.full((C, nv, 2), -1, np.int16)
    out_w = np.zeros((C, nv), np.float32)
    keep = np.ones(C, bool)
    n_cand = np.zeros(C, np.int64)
    counts = {"cubes_rejected": 0, "rejected_dissimilar": 0, "rejected_few_pairs": 0, "rejected_flat": 0}
    edge = s * grid.voxel_size
    sampler = PatchSampler(views, models.embedding.config.patch)  # one set of image pyramids for all chunks
    for a in range(0, C, chunk):
        sl = slice(a, min(a + chunk, C))
        pts = cube_test_points(origins[sl], grid.origin, grid.voxel_size, s)
        cov = view_coverage(pts, K, R, t, sizes)
        ang = pair_angles(pts[:, -1], cam_centers)
        plan = plan_view_pairs(models, views, pts[:, -1], edge, cov, ang, nv, rule, pairs, fusion, rejection,
                               (geo_pairs[sl], geo_w[sl]), sampler)
        out_p[sl], out_w[sl], keep[sl] = plan.pairs, plan.weights, plan.keep
        n_cand[sl] = plan.counts["candidate_pairs"]
        for k in counts:
            counts[k] += plan.counts[k]
    counts = {
        **wanted, **counts,
        "rejection_n_min": int(models.rejection.n_min),
        "rejection_min_pair_contrast": float(models.rejection.min_pair_contrast),
        "fusion_temperature": float(models.pair_weight.config.temperature) if fusion == "learned" else None,
        "candidate_pairs_median": float(np.median(n_cand)) if C else 0.0,
        "seconds": round(time.perf_counter() - t0, 3),
    }
    log(f"view pairs: {pairs}, fusion {fusion}; early rejection "
        + (f"skipped {counts['cubes_rejected']} of {C} cubes ({counts['rejected_flat']} seen only as flat patches)"
           if rejection else "off"))
    return PairPlan(out_p, out_w, keep, counts)


def _pair_index(p: np.ndarray, V: int) -> np.ndarray:
    """(…, 2) view pairs (i ≠ j, any order) → (…,) index into torch.triu_indices(V, V, 1)."""
    i = np.minimum(p[..., 0], p[..., 1]).astype(np.int64)
    j = np.maximum(p[..., 0], p[..., 1]).astype(np.int64)
    q = i * V - i * (i + 1) // 2 + (j - i - 1)
    return np.where(p[..., 0] >= 0, q, 0)
