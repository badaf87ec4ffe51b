"""Which views see each point: in the frame, not behind the reconstruction's own front
surface (a z-buffer of the points themselves), and facing the view.

The z-buffer is kept at a fraction of the photo's resolution (bins of several pixels): the
points are about a voxel (2–4 px) apart, so a full-resolution buffer would be mostly holes
through which the far side of an object shows. Even so, a voxel surface's points are not a
regular lattice in a view and leave a bin empty here and there, which a point behind would
then fill; so each bin takes the smallest depth of its 3 × 3 neighbours (a min filter, as
view_selection/visibility.splat_depth does at full resolution). The depth tolerance (several
voxels) lets the network's thick shell count as one surface, and covers the depth change of
an oblique surface across three bins (a 70° slope at a 4 px bin and 3 px voxels).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from .views import ViewStack, in_frame, project_all


def buffer_shape(views: ViewStack, scale: float) -> tuple[int, int]:
    """(rows, columns) of the z-buffers: the largest photo's at scale (all views share it)."""
    W, H = views.sizes.amax(0).tolist()
    return math.ceil(H * scale), math.ceil(W * scale)


def depth_buffers(views: ViewStack, points: torch.Tensor, scale: float = 0.25,
                  chunk_size: int = 8192) -> torch.Tensor:
    """points: (N, 3) → (V, Hb, Wb) per view, the smallest depth of the points in each bin of
    a z-buffer at scale of the photo and its 3 × 3 neighbours; inf where no point falls."""
    Hb, Wb = buffer_shape(views, scale)
    V = views.count
    buf = torch.full((V * Hb * Wb,), math.inf, device=points.device)
    base = (torch.arange(V, device=points.device) * (Hb * Wb))[:, None]
    for a in range(0, len(points), chunk_size):
        uv, depth = project_all(views, points[a : a + chunk_size])
        ok = in_frame(views, uv, depth)
        b = _bins(uv, scale, Wb) + base
        buf.scatter_reduce_(0, b[ok], depth[ok], reduce="amin")
    return -F.max_pool2d(-buf.view(V, 1, Hb, Wb), 3, stride=1, padding=1)[:, 0]


def framed(views: ViewStack, points: torch.Tensor, chunk_size: int = 8192) -> torch.Tensor:
    """points: (N, 3) → (N,) int64 how many views hold each point in their frame (in front)."""
    out = torch.empty(len(points), dtype=torch.int64, device=points.device)
    for a in range(0, len(points), chunk_size):
        uv, depth = project_all(views, points[a : a + chunk_size])
        out[a : a + chunk_size] = in_frame(views, uv, depth).sum(0)
    return out


def unoccluded(views: ViewStack, points: torch.Tensor, buffers: torch.Tensor, voxel_size: float,
               tol_vox: float = 8.0, scale: float = 0.25, chunk_size: int = 8192) -> torch.Tensor:
    """points: (N, 3); buffers: depth_buffers(views, ..., scale) → (N, V) bool: in the view's
    frame and no more than tol_vox voxels behind its z-buffer."""
    V, Hb, Wb = buffers.shape
    flat = buffers.reshape(-1)
    base = (torch.arange(V, device=points.device) * (Hb * Wb))[:, None]
    out = torch.empty(len(points), V, dtype=torch.bool, device=points.device)
    for a in range(0, len(points), chunk_size):
        uv, depth = project_all(views, points[a : a + chunk_size])
        ok = in_frame(views, uv, depth)
        front = flat[torch.where(ok, _bins(uv, scale, Wb) + base, 0)]
        out[a : a + chunk_size] = (ok & (depth <= front + tol_vox * voxel_size)).T
    return out


def facing(views: ViewStack, points: torch.Tensor, normals: torch.Tensor, margin: float = 0.05,
           chunk_size: int = 8192) -> torch.Tensor:
    """points, normals: (N, 3) → (N, V) bool: cos(normal, direction to the camera) > margin.
    An undetermined (zero) normal faces no view."""
    out = torch.empty(len(points), views.count, dtype=torch.bool, device=points.device)
    for a in range(0, len(points), chunk_size):
        to_cam = _to_cameras(views, points[a : a + chunk_size])
        out[a : a + chunk_size] = (to_cam * normals[a : a + chunk_size, None]).sum(-1) > margin
    return out


def mean_view_direction(views: ViewStack, points: torch.Tensor, seen: torch.Tensor,
                        chunk_size: int = 8192) -> torch.Tensor:
    """points: (N, 3); seen: (N, V) bool → (N, 3) the sum of unit vectors from each point to
    the cameras that see it (zero where none does): the side its normal should face."""
    out = torch.empty_like(points)
    for a in range(0, len(points), chunk_size):
        to_cam = _to_cameras(views, points[a : a + chunk_size])
        out[a : a + chunk_size] = (to_cam * seen[a : a + chunk_size, :, None]).sum(1)
    return out


def _to_cameras(views: ViewStack, points: torch.Tensor) -> torch.Tensor:
    """points: (N, 3) → (N, V, 3) unit vectors from each point to each camera centre."""
    d = views.centres[None] - points[:, None]
    return d / d.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def _bins(uv: torch.Tensor, scale: float, Wb: int) -> torch.Tensor:
    """uv: (V, N, 2) pixels → (V, N) int64 bin index row · Wb + column within a view's buffer."""
    b = torch.floor(uv * scale).long()
    return b[..., 1] * Wb + b[..., 0]
