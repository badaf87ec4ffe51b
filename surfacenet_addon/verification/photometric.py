"""Photo-consistency of normal-oriented patches: reference and source views, the patches'
samples, zero-mean NCC, its robust aggregate, and the texture measure.

Each point gets a reference view (the visible view that looks at it most head-on) and up to
M source views (visible, at an angle to the reference ray within a range, most head-on
first). Its patch is the k × k pixel block of the reference view centred on its projection,
carried onto the point's tangent plane (each pixel's ray meets the plane), so each sample
spans one reference pixel. Moving the point along its reference ray moves the plane, not the
reference samples: the reference patch is sampled once, the sources once per depth.
"""
from __future__ import annotations

import math

import torch

from .views import ViewStack, atlas_transform, sample_atlas, sample_grey

#: A patch whose grey variance per sample is below this (std 0.001, a quarter of an 8-bit
#: step) counts as flat; it also hides the float32 rounding of Σb² − (Σb)²/n.
FLAT_VAR = 1e-6


def reference_views(views: ViewStack, points: torch.Tensor, normals: torch.Tensor,
                    visible: torch.Tensor) -> torch.Tensor:
    """points, normals: (N, 3); visible: (N, V) bool → (N,) int64 the visible view whose
    direction meets the normal at the smallest angle; −1 where no view is visible."""
    cos = _head_on(views, points, normals).masked_fill(~visible, -math.inf)
    best = cos.argmax(1)
    return torch.where(visible.any(1), best, -1)


def source_views(views: ViewStack, points: torch.Tensor, normals: torch.Tensor, visible: torch.Tensor,
                 reference: torch.Tensor, count: int = 8, angle_min_deg: float = 3.0,
                 angle_max_deg: float = 75.0) -> tuple[torch.Tensor, torch.Tensor]:
    """The source views of each point: visible, not its reference, at an angle between the two
    rays at the point within [angle_min_deg, angle_max_deg], the most head-on first.

    points, normals: (N, 3); visible: (N, V); reference: (N,) → index (N, M) int64 and
    ok (N, M) bool (False for padding), M = min(count, V)."""
    rays = points[:, None] - views.centres[None]  # (N, V, 3) camera → point
    rays = rays / rays.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    ref_ray = rays.gather(1, reference.clamp_min(0)[:, None, None].expand(-1, 1, 3))
    angle = torch.rad2deg(torch.acos((rays * ref_ray).sum(-1).clamp(-1.0, 1.0)))
    ok = visible & (angle >= angle_min_deg) & (angle <= angle_max_deg) & (reference[:, None] >= 0)
    ok[torch.arange(len(points), device=points.device), reference.clamp_min(0)] = False
    rank = _head_on(views, points, normals).masked_fill(~ok, -math.inf)
    top, index = rank.topk(min(count, views.count), dim=1)
    return index, top > -math.inf


def patch_offsets(k: int, device="cpu") -> torch.Tensor:
    """(k², 2) pixel offsets (du, dv) of a k × k patch around its centre, row-major."""
    r = torch.arange(k, dtype=torch.float32, device=device) - (k - 1) / 2
    dv, du = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([du.reshape(-1), dv.reshape(-1)], 1)


def reference_patches(views: ViewStack, points: torch.Tensor, reference: torch.Tensor, k: int):
    """points: (C, 3); reference: (C,) → uv (C, k², 2) the patch's pixels in the reference
    view, values (C, k²) its grey samples, ok (C,) whether it lies inside that view."""
    ref = reference.clamp_min(0)
    x = torch.einsum("cij,cj->ci", views.R[ref], points) + views.t[ref]
    h = torch.einsum("cij,cj->ci", views.K[ref], x)
    uv = h[:, None, :2] / h[:, None, 2:].clamp_min(1e-12) + patch_offsets(k, points.device)
    values, inside = sample_grey(views, uv, ref[:, None])
    return uv, values, inside.all(1) & (h[:, 2] > 0) & (reference >= 0)


def plane_distances(views: ViewStack, points: torch.Tensor, normals: torch.Tensor, reference: torch.Tensor,
                    uv: torch.Tensor, offsets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Where the reference pixels' rays meet the tangent plane moved along the reference ray.

    points, normals: (C, 3); uv: (C, P, 2) reference pixels; offsets: (S,) world distances
    along the unit ray camera → point → rays (C, P, 3) world directions R^T K^-1 (u, v, 1),
    lam (C, S, P) with the hit of pixel p at offset s at centre + lam[c, s, p] · rays[c, p]."""
    ref = reference.clamp_min(0)
    centre = views.centres[ref]
    pix = torch.cat([uv, torch.ones_like(uv[..., :1])], -1)
    rays = torch.einsum("cji,cjk,cpk->cpi", views.R[ref], views.K_inv[ref], pix)
    to_point = points - centre
    unit = to_point / to_point.norm(dim=1, keepdim=True).clamp_min(1e-12)
    alpha = (normals * to_point).sum(1)[:, None, None]  # the plane n·(X − p − δu) = 0
    beta = (normals * unit).sum(1)[:, None, None]
    gamma = (rays * normals[:, None]).sum(-1)[:, None]
    gamma = torch.where(gamma.abs() < 1e-9, torch.full_like(gamma, -1e-9), gamma)  # grazing ray
    return rays, (alpha + offsets[None, :, None] * beta) / gamma


def source_patches(views: ViewStack, centre: torch.Tensor, rays: torch.Tensor, lam: torch.Tensor,
                   source: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """centre: (C, 3) reference centres; rays: (C, k², 3); lam: (C, S, k²); source: (C,) one
    view per point → values (C, S, k²) grey samples of the patch in that view at each offset
    (meaningless where not ok), ok (C, S) whether the whole patch lies in front of both views
    and inside the source's image."""
    A, lo, hi = atlas_transform(views, source)
    AK = A @ views.K[source]  # projects straight to atlas coordinates
    AKR = AK @ views.R[source]
    a = torch.einsum("cij,cj->ci", AKR, centre) + torch.einsum("cij,cj->ci", AK, views.t[source])
    b = torch.einsum("cij,cpj->icp", AKR, rays)[:, :, None]  # (3, C, 1, k²)
    # a + lam · b, one contiguous (C, S, k²) coordinate at a time: this is the hot loop
    hx, hy, hz = (torch.addcmul(a[:, i, None, None], lam, b[i]) for i in range(3))
    inv = hz.clamp_min_(1e-12).reciprocal_()
    grid = torch.empty(*hz.shape, 2, device=hz.device)
    torch.mul(hx, inv, out=grid[..., 0])  # strided writes: far cheaper than torch.stack
    torch.mul(hy, inv, out=grid[..., 1])
    return sample_atlas(views, grid), _patch_inside(a, b, lam, lo, hi)


def _patch_inside(a: torch.Tensor, b: torch.Tensor, lam: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor):
    """Whether each patch (source_patches' a (C, 3), b (3, C, 1, k²), lam (C, S, k²)) lies in
    front of both views and inside the atlas box [lo, hi] (C, 2) of its source, from its four
    corners: a plane quad in front of both cameras when its corners are, its image is convex,
    so inside the view when its corners are."""
    k = math.isqrt(lam.shape[-1])
    corners = [0, k - 1, k * (k - 1), k * k - 1]
    lam_c = lam[..., corners]  # (C, S, 4)
    h = a.T[:, :, None, None] + lam_c * b[..., corners]  # (3, C, S, 4)
    g = h[:2] / h[2].clamp_min(1e-12)
    inside = (g >= lo.T[:, :, None, None]) & (g <= hi.T[:, :, None, None])
    return ((h[2] > 0) & (lam_c > 0) & inside.all(0)).all(-1)


def zero_mean_ncc(ref: torch.Tensor, src: torch.Tensor) -> torch.Tensor:
    """ref: (C, P); src: (C, S, P) → (C, S) zero-mean normalised cross-correlation in
    [−1, 1]; 0 where either patch is flat."""
    P = ref.shape[-1]
    a = ref - ref.mean(-1, keepdim=True)
    cov = (src @ a[:, :, None])[..., 0]  # Σ a (b − b̄) = Σ a b, as a sums to 0
    total = src.sum(-1)
    var_b = (src * src).sum(-1) - total * total / P
    var_a = (a * a).sum(-1)[:, None]
    flat = (var_a < FLAT_VAR * P) | (var_b < FLAT_VAR * P)
    ncc = cov / (var_a * var_b).clamp_min(FLAT_VAR**2).sqrt()
    return torch.where(flat, torch.zeros_like(ncc), ncc.clamp(-1.0, 1.0))


def patch_texture(values: torch.Tensor) -> torch.Tensor:
    """values: (C, P) grey patch samples → (C,) their standard deviation (full scale 1)."""
    return (values - values.mean(-1, keepdim=True)).square().mean(-1).sqrt()


def best_k_mean(scores: torch.Tensor, ok: torch.Tensor, k: int = 5, min_views: int = 2) -> torch.Tensor:
    """scores, ok: (C, M, S) per source view → (C, S) the mean of the k best valid scores
    (of all valid ones where fewer); −1 where fewer than min_views are valid."""
    masked = scores.masked_fill(~ok, -math.inf)
    top = masked.topk(min(k, scores.shape[1]), dim=1).values
    valid = top > -math.inf
    n = valid.sum(1)
    mean = torch.where(valid, top, 0.0).sum(1) / n.clamp_min(1)
    return torch.where(n >= min_views, mean, torch.full_like(mean, -1.0))


def _head_on(views: ViewStack, points: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
    """(N, V) cos of the angle between each point's normal and its direction to each camera."""
    d = views.centres[None] - points[:, None]
    return (d * normals[:, None]).sum(-1) / d.norm(dim=-1).clamp_min(1e-12)
