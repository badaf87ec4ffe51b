"""The verification stage in one call: verify_points(points, cameras, images, voxel_size).

    normals      PCA of each point's voxel neighbours (normals.py)
    visibility   frame and z-buffer occlusion (visibility.py); the normals turned towards
                 the views that see the point; then the facing test
    refinement   reference and source views, NCC of tangent-plane patches along the
                 reference ray, the move (photometric.py, refine.py)

The device is the points' (a tensor's) or the one given; the result's tensors live there, but for
the refined positions (float64, on the CPU).
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

from ..errors import Cancelled, InputError
from .normals import estimate_normals, nearest_normals, orient_normals
from .refine import refine_points
from .settings import VerificationSettings
from .views import view_stack
from .visibility import depth_buffers, facing, framed, mean_view_direction, unoccluded


@dataclass(frozen=True)
class Verification:
    """Per-point outcome of the verification stage (N points)."""

    positions: torch.Tensor
    """(N, 3) float64 world refined positions (the given ones where moved is False), on the CPU:
    world coordinates far from the origin (georeferenced scenes) need float64's grain."""
    moved: torch.Tensor
    """(N,) bool: the point moved to its photo-consistent depth."""
    view_count: torch.Tensor
    """(N,) int64 views that see the point: in frame, unoccluded and facing."""
    frame_count: torch.Tensor
    """(N,) int64 views that hold the point in their frame (seen or not)."""
    score: torch.Tensor
    """(N,) aggregated NCC at the given position; −1 where it cannot be scored."""
    peak_score: torch.Tensor
    """(N,) highest aggregated NCC along the depth search; −1 where it cannot be scored."""
    offset_vox: torch.Tensor
    """(N,) signed move along the reference ray in voxels (positive: away from the camera)."""
    texture: torch.Tensor
    """(N,) grey standard deviation of the reference patch (full scale 1)."""
    reference: torch.Tensor
    """(N,) int64 index of the reference view; −1 where no view sees the point."""
    normals: torch.Tensor
    """(N, 3) unit normals towards the views (zero where undetermined and unseen)."""

    def to_numpy(self) -> dict[str, np.ndarray]:
        """The fields as numpy arrays, by name."""
        return {k: v.cpu().numpy() for k, v in self.__dict__.items()}


def verify_points(points, cameras, images, voxel_size: float,
                  settings: VerificationSettings = VerificationSettings(), device=None,
                  surface=None, progress=None, cancel=None) -> Verification:
    """Check and refine reconstructed points in the photos.

    points: (N, 3) world (numpy or torch); cameras: V geometry.camera.Camera; images: V photos,
    (H, W, 3) RGB or (H, W) grey, uint8 or float in [0, 1], each its camera's size;
    voxel_size: the grid spacing the settings' lengths are counted in. Photos that do not fit
    their cameras raise InputError, with points or without.

    surface: (K, 3) world, the reconstruction the points are checked against (its z-buffers
    decide occlusion, its PCA normals orient the patches: each point takes the nearest
    one's); None: the points themselves. With a surface the points are independent of each
    other and go through in blocks: progress(done, total) after each, and cancel() → True
    raises Cancelled.
    """
    settings.validate()
    if voxel_size <= 0:
        raise InputError(f"voxel_size must be positive, got {voxel_size}")
    if device is None:
        device = points.device if torch.is_tensor(points) else "cpu"
    given = (points.detach().cpu() if torch.is_tensor(points) else torch.as_tensor(np.asarray(points)))
    given = given.double().reshape(-1, 3)
    # float32 from here on, relative to the points' centre so that coordinates far from the
    # world origin keep their precision (float64 stays on the CPU: MPS has none)
    centre = given.mean(0) if len(given) else torch.zeros(3, dtype=torch.float64)
    views = view_stack(cameras, images, device, origin=centre.numpy())
    if len(given) == 0:
        return _empty(device)
    p = (given - centre).float().to(device)
    chunk = settings.chunk_size
    big = max(chunk, 8192)  # the normals' and z-buffers' per-point work is small: larger chunks
    if surface is None:
        normals = estimate_normals(p, voxel_size, settings.normal_radius_vox, big)
        buffers = depth_buffers(views, p, settings.zbuffer_scale, big)
        return _verify_block(views, p, given, normals, buffers, voxel_size, settings, device)
    s = (torch.as_tensor(np.asarray(surface, np.float64)).reshape(-1, 3) - centre).float().to(device)
    site_normals = estimate_normals(s, voxel_size, settings.normal_radius_vox, big) if len(s) else s
    buffers = depth_buffers(views, s, settings.zbuffer_scale, big)
    block = max(chunk, 16 * chunk)
    parts = []
    for a in range(0, len(p), block):
        if cancel is not None and cancel():
            raise Cancelled("cancelled")
        q = p[a : a + block]
        normals = nearest_normals(q, s, site_normals, voxel_size, settings.normal_radius_vox, big)
        parts.append(_verify_block(views, q, given[a : a + block], normals, buffers, voxel_size, settings, device))
        if progress is not None:
            progress(min(a + block, len(p)), len(p))
    return Verification(*(torch.cat([getattr(v, f.name) for v in parts]) for f in fields(Verification)))


def _verify_block(views, p, given, normals, buffers, voxel_size, settings, device) -> Verification:
    """The points p (relative to the views' origin; given: the same in world float64) with
    their unoriented normals, against the z-buffers."""
    chunk = max(settings.chunk_size, 8192)  # the depth search (refine_points) chunks by chunk_size
    seen = unoccluded(views, p, buffers, voxel_size, settings.occlusion_tol_vox, settings.zbuffer_scale, chunk)
    normals = orient_normals(normals, mean_view_direction(views, p, seen, chunk))
    visible = seen & facing(views, p, normals, settings.facing_margin, chunk)
    r = refine_points(views, p, normals, visible, voxel_size, settings)
    positions = given + (r.positions - p).cpu().double()
    return Verification(positions=positions, moved=r.moved, view_count=visible.sum(1),
                        frame_count=framed(views, p, chunk), score=r.score, peak_score=r.peak_score,
                        offset_vox=r.offset_vox, texture=r.texture, reference=r.reference, normals=normals)


def _empty(device) -> Verification:
    f = torch.zeros(0, device=device)
    i = torch.zeros(0, dtype=torch.int64, device=device)
    return Verification(positions=torch.zeros(0, 3, dtype=torch.float64),
                        moved=torch.zeros(0, dtype=torch.bool, device=device), view_count=i, frame_count=i, score=f,
                        peak_score=f, offset_vox=f, texture=f, reference=i, normals=torch.zeros(0, 3, device=device))
