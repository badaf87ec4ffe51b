"""The depth search: each point moved along its reference view's ray to the depth where its
patch agrees best across the source views.

Depths within ±search_vox voxels are scored in steps of step_vox (the offset 0, the
network's own position, among them); a parabola through the best step and its two
neighbours gives the sub-step peak. A point moves only when the peak lies inside the range
(a peak on its edge may belong to another surface), its aggregated NCC reaches ncc_min and
its reference patch has texture (NCC on a flat patch is noise): otherwise it keeps the
network's position. A flat reference patch is not searched at all (most of the stage's time
is the search, and a smooth object's patches are mostly flat): it keeps its position and
scores −1.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .photometric import (best_k_mean, patch_texture, plane_distances, reference_patches, reference_views,
                          source_patches, source_views, zero_mean_ncc)
from .settings import VerificationSettings
from .views import ViewStack


@dataclass(frozen=True)
class Refinement:
    """The depth search's outcome per point (N points, tensors on the points' device)."""

    positions: torch.Tensor
    """(N, 3) the moved point, or the given one where it did not move."""
    moved: torch.Tensor
    """(N,) bool: the point moved."""
    score: torch.Tensor
    """(N,) aggregated NCC at the given position; −1 where it cannot be scored (flat included)."""
    peak_score: torch.Tensor
    """(N,) the highest aggregated NCC along the search; −1 where it cannot be scored."""
    offset_vox: torch.Tensor
    """(N,) the signed move along the reference ray (away from the camera positive), in voxels;
    0 where the point did not move."""
    texture: torch.Tensor
    """(N,) grey standard deviation of the reference patch; 0 where it has none."""
    reference: torch.Tensor
    """(N,) int64 the reference view; −1 where no view sees the point."""


def search_offsets(search_vox: float, step_vox: float, device="cpu") -> torch.Tensor:
    """(2n + 1,) offsets in voxels, n = floor(search_vox / step_vox): symmetric, 0 in the middle."""
    n = int(search_vox / step_vox + 1e-6)
    return torch.arange(-n, n + 1, dtype=torch.float32, device=device) * step_vox


def parabolic_peak(scores: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """scores: (C, S) along the search → position (C,) float index of the peak with the
    parabola's sub-step (clamped to ±0.5 step), value (C,) the best step's score, interior (C,)
    bool: the best step is neither end of the range."""
    value, best = scores.max(1)
    S = scores.shape[1]
    interior = (best > 0) & (best < S - 1)
    i = best.clamp(1, S - 2)[:, None]
    lo, mid, hi = scores.gather(1, i - 1)[:, 0], scores.gather(1, i)[:, 0], scores.gather(1, i + 1)[:, 0]
    curvature = lo - 2 * mid + hi
    sub = torch.where(curvature < 0, 0.5 * (lo - hi) / curvature.clamp_max(-1e-12), torch.zeros_like(mid))
    return best + torch.where(interior, sub.clamp(-0.5, 0.5), 0.0), value, interior


def depth_scores(views: ViewStack, points: torch.Tensor, normals: torch.Tensor, reference: torch.Tensor,
                 sources: torch.Tensor, source_ok: torch.Tensor, offsets: torch.Tensor,
                 settings: VerificationSettings, patches=None) -> tuple[torch.Tensor, torch.Tensor]:
    """One chunk: points, normals (C, 3); reference (C,); sources, source_ok (C, M); offsets
    (S,) world distances along the reference ray → scores (C, S) aggregated NCC (−1 where
    unscorable) and texture (C,) of the reference patch (0 where it leaves the image).
    patches: reference_patches' result for these points, when the caller has it."""
    uv, ref_values, ref_ok = patches or reference_patches(views, points, reference, settings.patch_size)
    rays, lam = plane_distances(views, points, normals, reference, uv, offsets)
    centre = views.centres[reference.clamp_min(0)]
    ncc, ok = [], []
    for m in range(sources.shape[1]):
        values, inside = source_patches(views, centre, rays, lam, sources[:, m])
        ncc.append(zero_mean_ncc(ref_values, values))
        ok.append(inside & source_ok[:, m, None] & ref_ok[:, None])
    scores = best_k_mean(torch.stack(ncc, 1), torch.stack(ok, 1), settings.top_k, settings.min_source_views)
    return scores, torch.where(ref_ok, patch_texture(ref_values), 0.0)


def refine_points(views: ViewStack, points: torch.Tensor, normals: torch.Tensor, visible: torch.Tensor,
                  voxel_size: float, settings: VerificationSettings = VerificationSettings()) -> Refinement:
    """points, normals: (N, 3) (normals unit, towards the views); visible: (N, V) bool →
    Refinement, chunk by chunk of settings.chunk_size points."""
    steps = search_offsets(settings.search_vox, settings.step_vox, points.device)
    middle = len(steps) // 2
    parts = []
    for a in range(0, max(len(points), 1), settings.chunk_size):  # one empty chunk for no points
        p, n, vis = (x[a : a + settings.chunk_size] for x in (points, normals, visible))
        ref = reference_views(views, p, n, vis)
        uv, ref_values, ref_ok = reference_patches(views, p, ref, settings.patch_size)
        texture = torch.where(ref_ok, patch_texture(ref_values), 0.0)
        scores = torch.full((len(p), len(steps)), -1.0, device=p.device)
        todo = torch.nonzero(texture >= settings.texture_min)[:, 0]
        if len(todo):
            q, m, r = p[todo], n[todo], ref[todo]
            src, src_ok = source_views(views, q, m, vis[todo], r, settings.max_source_views,
                                       settings.angle_min_deg, settings.angle_max_deg)
            scores[todo] = depth_scores(views, q, m, r, src, src_ok, steps * voxel_size, settings,
                                        (uv[todo], ref_values[todo], ref_ok[todo]))[0]
        pos, peak, interior = parabolic_peak(scores)
        moved = interior & (peak >= settings.ncc_min) & (texture >= settings.texture_min)
        offset = torch.where(moved, (pos - middle) * settings.step_vox, 0.0)
        ray = p - views.centres[ref.clamp_min(0)]
        ray = ray / ray.norm(dim=1, keepdim=True).clamp_min(1e-12)
        parts.append((p + ray * (offset * voxel_size)[:, None], moved, scores[:, middle], peak, offset, texture, ref))
    return Refinement(*(torch.cat(x) for x in zip(*parts)))
