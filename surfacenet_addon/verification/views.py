"""The cameras and their grey photos as tensors on one device; projection and sampling.

Conventions are geometry/camera.py's (OpenCV): x_cam = R X + t, pixel ≃ K x_cam, the image
spans [0, W] × [0, H] and pixel (i, j) has its centre at (j + 0.5, i + 0.5). Everything here
is float32, in world coordinates less the stack's origin (view_stack).

The grey photos are tiled into a single atlas (a grid of cells of the largest photo's size,
about as many columns as rows so that float32 atlas coordinates keep ~1e-3 px precision even
for hundreds of views), so that one grid_sample call samples any mix of views: with
align_corners=False, grid_sample's ±1 are the outer edges of the atlas, which is the [0, W]
convention. A sample counts as inside its view only within [0.5, W − 0.5] × [0.5, H − 0.5],
where bilinear interpolation reads that view's pixels alone (never its neighbour's in the
atlas).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from ..errors import InputError
from ..io.images import check_size

#: Rec. 601 luma weights of R, G, B.
LUMA = (0.299, 0.587, 0.114)


@dataclass(frozen=True)
class ViewStack:
    """V calibrated views and their grey photos, as float32 tensors on one device."""

    K: torch.Tensor
    """(V, 3, 3) intrinsics in pixels."""
    K_inv: torch.Tensor
    """(V, 3, 3) inverse intrinsics."""
    R: torch.Tensor
    """(V, 3, 3) world-to-camera rotations."""
    t: torch.Tensor
    """(V, 3) world-to-camera translations."""
    centres: torch.Tensor
    """(V, 3) camera centres (world, less the stack's origin)."""
    sizes: torch.Tensor
    """(V, 2) image width and height in pixels."""
    atlas: torch.Tensor
    """(1, 1, H_atlas, W_atlas) the grey photos in [0, 1], tiled."""
    origins: torch.Tensor
    """(V, 2) the atlas pixel (x, y) at which each view's photo starts."""

    @property
    def count(self) -> int:
        return int(self.K.shape[0])

    @property
    def device(self) -> torch.device:
        return self.K.device


def grey_image(image) -> torch.Tensor:
    """image: (H, W, 3) RGB or (H, W) grey; uint8 (0–255) or float (0–1), numpy or torch →
    (H, W) float32 grey in [0, 1]."""
    img = torch.as_tensor(np.asarray(image) if not torch.is_tensor(image) else image)
    img = img.float() / 255.0 if img.dtype == torch.uint8 else img.float()
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3:
        img = img[:, :, :3] @ torch.tensor(LUMA, dtype=img.dtype, device=img.device)
    if img.ndim != 2:
        raise InputError(f"expected an (H, W) or (H, W, 3) image, got shape {tuple(img.shape)}")
    return img.clamp(0.0, 1.0)


def view_stack(cameras, images, device="cpu", origin=None) -> ViewStack:
    """cameras: V geometry.camera.Camera; images: V photos as grey_image accepts them, each the
    size of its camera → ViewStack on device. origin: (3,) the world point that becomes the
    stack's (0, 0, 0) (None: the world's), so that float32 keeps its precision far from the
    world origin: points given to the stack are then relative to it."""
    if len(cameras) != len(images):
        raise InputError(f"{len(cameras)} cameras but {len(images)} images")
    if not cameras:
        raise InputError("verification needs at least one view")
    greys = [grey_image(im).to(device) for im in images]
    for cam, g in zip(cameras, greys):
        check_size(cam.image_path or cam.name, (g.shape[1], g.shape[0]), (cam.width, cam.height))
    cell_h, cell_w = max(g.shape[0] for g in greys), max(g.shape[1] for g in greys)
    cols = int(np.ceil(np.sqrt(len(greys))))
    atlas = torch.zeros(cell_h * int(np.ceil(len(greys) / cols)), cell_w * cols, device=device)
    origins = [((i % cols) * cell_w, (i // cols) * cell_h) for i in range(len(greys))]
    for g, (x0, y0) in zip(greys, origins):
        atlas[y0 : y0 + g.shape[0], x0 : x0 + g.shape[1]] = g

    origin = np.zeros(3) if origin is None else np.asarray(origin, np.float64).reshape(3)

    def stack(arrays):
        return torch.tensor(np.stack(arrays), dtype=torch.float32, device=device)

    K = stack([c.K for c in cameras])
    return ViewStack(
        K=K, K_inv=torch.linalg.inv(K), R=stack([c.R for c in cameras]),
        t=stack([c.t + c.R @ origin for c in cameras]), centres=stack([c.center - origin for c in cameras]),
        sizes=torch.tensor([[c.width, c.height] for c in cameras], dtype=torch.float32, device=device),
        atlas=atlas[None, None], origins=torch.tensor(origins, dtype=torch.float32, device=device),
    )


def project_all(views: ViewStack, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """points: (N, 3) world → uv (V, N, 2) pixels in every view, depth (V, N) along each +z.
    uv is meaningless where depth ≤ 0."""
    x = torch.einsum("vij,nj->vni", views.R, points) + views.t[:, None]
    uvw = torch.einsum("vij,vnj->vni", views.K, x)
    depth = uvw[..., 2]
    return uvw[..., :2] / _safe(depth)[..., None], depth


def in_frame(views: ViewStack, uv: torch.Tensor, depth: torch.Tensor, view_index=None) -> torch.Tensor:
    """Whether pixels uv (..., 2) at depth (...) lie in front of their view and inside its
    image [0, W) × [0, H). view_index (...) names each one's view; None: uv is (V, N, 2)."""
    size = views.sizes[:, None] if view_index is None else views.sizes[view_index]
    return (depth > 0) & (uv >= 0).all(-1) & (uv < size).all(-1)


def sample_grey(views: ViewStack, uv: torch.Tensor, view_index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinear grey values at pixels uv (..., 2) of views view_index (broadcast against
    uv[..., 0]) → values (...), inside (...) bool; values are 0 where not inside. The caller
    checks depth."""
    A, lo, hi = atlas_transform(views, view_index)
    grid = (A[..., :2, :2] @ uv[..., None])[..., 0] + A[..., :2, 2]
    inside = ((grid >= lo) & (grid <= hi)).all(-1)
    return sample_atlas(views, grid).masked_fill(~inside, 0.0), inside


def atlas_transform(views: ViewStack, view_index: torch.Tensor):
    """The affine map from pixels of views view_index (...) to grid_sample's atlas coordinates,
    and where each view's inside region lies there → A (..., 3, 3) with (x, y, 1) = A (u, v, 1),
    lo, hi (..., 2) the atlas coordinates of pixels (0.5, 0.5) and (W − 0.5, H − 0.5). Folded
    into a projection (A K), it maps points straight to atlas coordinates."""
    H, W = views.atlas.shape[-2:]
    scale = torch.tensor([2.0 / W, 2.0 / H], device=views.device)
    offset = views.origins[view_index] * scale - 1.0
    A = torch.zeros(*offset.shape[:-1], 3, 3, device=views.device)
    A[..., 0, 0], A[..., 1, 1], A[..., 2, 2] = scale[0], scale[1], 1.0
    A[..., :2, 2] = offset
    return A, offset + 0.5 * scale, offset + (views.sizes[view_index] - 0.5) * scale


def sample_atlas(views: ViewStack, grid: torch.Tensor) -> torch.Tensor:
    """Bilinear grey values (...) at atlas coordinates grid (..., 2) (atlas_transform's)."""
    val = F.grid_sample(views.atlas, grid.reshape(1, 1, -1, 2), mode="bilinear", padding_mode="border",
                        align_corners=False)
    return val.view(grid.shape[:-1])


def _safe(depth: torch.Tensor) -> torch.Tensor:
    """depth with values near 0 replaced by a tiny positive number (no division by zero)."""
    return torch.where(depth.abs() < 1e-12, torch.full_like(depth, 1e-12), depth)
