"""Colored voxel cubes (CVC, paper sec. 3.1): each voxel of a cube takes the colour of the
pixel its centre projects to in one view, which encodes that camera into the network input.

Built for many (cube, view) samples at once: samples are grouped by view and each view's
image is sampled once (bilinear, `grid_sample`) for all its samples. A voxel that projects
outside the image or lies behind the camera is marked invalid and set to 0 (the cube's mean
after mean subtraction), never coloured by a clamped border pixel.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F


class ViewStack:
    """The images and cameras of a job as tensors, ready for sampling.

    images: list of (H_v, W_v, 3) uint8 numpy arrays (sizes may differ per view);
    K, R, t: (V, 3, 3), (V, 3, 3), (V, 3) numpy or tensors.
    """

    def __init__(self, images, K, R, t, device="cpu"):
        self.device = torch.device(device)
        self.images = [
            torch.as_tensor(im, device=self.device).permute(2, 0, 1).float().div_(255.0).unsqueeze(0)
            for im in images
        ]
        self.sizes = torch.tensor([[im.shape[1], im.shape[0]] for im in images], dtype=torch.float64)
        self.K = torch.as_tensor(K, dtype=torch.float64, device=self.device)
        if not torch.allclose(self.K[:, 2], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64, device=self.device)):
            raise ValueError("intrinsics must have (0, 0, 1) as last row")
        self.R = torch.as_tensor(R, dtype=torch.float64, device=self.device)
        self.t = torch.as_tensor(t, dtype=torch.float64, device=self.device)

    def __len__(self):
        return len(self.images)


def project_points(points: torch.Tensor, K: torch.Tensor, R: torch.Tensor, t: torch.Tensor):
    """points: (N, 3); K, R: (3, 3); t: (3,) → uv (N, 2) pixels, depth (N,). OpenCV convention."""
    x = points @ R.T + t
    depth = x[:, 2]
    uvw = x @ K.T
    uv = uvw[:, :2] / depth.clamp_min(1e-12).unsqueeze(1)
    return uv, depth


def build_cvcs(views: ViewStack, centers: torch.Tensor, view_index: torch.Tensor, subtract_mean: bool = True):
    """Colored voxel cubes for a batch of (cube, view) samples at arbitrary voxel centres
    (training rotates its cubes).

    centers: (B, s, s, s, 3) world voxel centres (float64) of each sample's cube;
    view_index: (B,) long, the view of each sample.
    Returns cvc (B, 3, s, s, s) float32 (mean colour of the valid voxels subtracted when
    subtract_mean, else colours in [0, 1]) and valid (B, s, s, s) bool.
    """
    B = centers.shape[0]
    flat = centers.reshape(B, -1, 3).to(views.device, torch.float64)

    def project(v, rows):
        return project_points(flat[rows].reshape(-1, 3), views.K[v], views.R[v], views.t[v])

    return _sample_views(views, view_index, project, B, centers.shape[1:4], subtract_mean)


def build_grid_cvcs(views: ViewStack, origin, voxel_size: float, cube_origins: torch.Tensor, s: int,
                    view_index: torch.Tensor, subtract_mean: bool = True):
    """The same as build_cvcs(views, cube_centers(origin, voxel_size, cube_origins, s), ...)
    for axis-aligned grid cubes, but faster: projection is affine in the voxel index before
    the perspective divide, so K(R X + t) is built from three per-axis steps instead of a
    matrix product per voxel. cube_origins: (B, 3) integer voxel index of each sample's cube."""
    B = len(cube_origins)
    dev = views.device
    base = torch.as_tensor(origin, dtype=torch.float64, device=dev) + torch.as_tensor(
        cube_origins, dtype=torch.float64, device=dev) * voxel_size  # (B, 3) first voxel centre
    step = torch.arange(s, dtype=torch.float64, device=dev) * voxel_size

    def project(v, rows):
        KR = views.K[v] @ views.R[v]
        a = (base[rows] @ KR.T + views.K[v] @ views.t[v]).float()  # (b, 3) homogeneous pixel of voxel 0
        ax, ay, az = ((step[:, None] * KR[:, i]).float() for i in range(3))  # (s, 3) steps along x, y, z
        uvw = a[:, None, None, None, :] + ax[None, :, None, None] + ay[None, None, :, None] + az[None, None, None, :]
        uvw = uvw.reshape(-1, 3)
        # K's last row is (0, 0, 1) (ViewStack checks it), so w is the depth along +z.
        depth = uvw[:, 2]
        uv = uvw[:, :2] / depth.clamp_min(1e-12).unsqueeze(1)
        return uv, depth

    return _sample_views(views, view_index, project, B, torch.Size((s, s, s)), subtract_mean)


def _sample_views(views, view_index, project, B, spatial, subtract_mean):
    """Shared sampling: project(v, rows) → uv (N, 2), depth (N,) for the samples `rows` of
    view v; each view's image is sampled once for all its samples. Samples ordered by view
    (as cube_batch orders them) are written in place, without a gather-and-copy."""
    n = spatial.numel()
    dev = views.device
    cvc = torch.empty(B, 3, n, device=dev)
    valid = torch.empty(B, n, dtype=torch.bool, device=dev)
    view_index = torch.as_tensor(view_index, device="cpu")
    for v in torch.unique(view_index).tolist():
        rows = (view_index == v).nonzero().squeeze(1)
        b = len(rows)
        uv, depth = project(v, rows.to(dev))
        W, H = views.sizes[v].tolist()
        # grid_sample with align_corners=False maps -1 / +1 to the outer edges of the border
        # pixels, which is exactly our [0, W] × [0, H] image convention: a voxel is valid
        # when it lies in front of the camera and |grid| ≤ 1 on both axes.
        grid = torch.addcmul(torch.tensor(-1.0, device=dev), uv.float(), torch.tensor([2 / W, 2 / H], device=dev))
        ok = (grid.abs().amax(1) <= 1) & (depth > 0)
        grid.masked_fill_(~ok.unsqueeze(1), 0.0)
        col = F.grid_sample(
            views.images[v], grid.view(1, 1, -1, 2), mode="bilinear", padding_mode="border", align_corners=False
        ).view(3, b, n).permute(1, 0, 2)  # (b, 3, n)
        okr = ok.view(b, n)
        a = int(rows[0])
        if int(rows[-1]) - a + 1 == b:  # contiguous rows: write in place
            torch.mul(col, okr.unsqueeze(1), out=cvc[a : a + b])
            valid[a : a + b] = okr
        else:
            cvc.index_copy_(0, rows.to(dev), col * okr.unsqueeze(1))
            valid.index_copy_(0, rows.to(dev), okr)
    cvc = cvc.view(B, 3, *spatial)
    valid = valid.view(B, *spatial)
    if subtract_mean:
        cvc = subtract_cube_mean(cvc, valid)
    return cvc, valid


def subtract_cube_mean(cvc: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """cvc: (B, 3, s, s, s) colours, valid: (B, s, s, s) → each sample's colours minus the
    mean colour of its valid voxels, invalid voxels 0. Removes a view's overall brightness
    so that the network compares patterns, not exposure."""
    B, C = cvc.shape[:2]
    v = valid.reshape(B, 1, -1).to(cvc.dtype)
    flat = cvc.reshape(B, C, -1)
    cnt = v.sum(2, keepdim=True).clamp_min(1)
    mean = torch.bmm(flat, v.transpose(1, 2)) / cnt  # (B, C, 1): Σ over the valid voxels in one pass
    return (flat - mean).mul_(v).view_as(cvc)


def cube_centers(origin, voxel_size: float, cube_origins: torch.Tensor, s: int) -> torch.Tensor:
    """cube_origins: (B, 3) integer voxel index of each cube's first voxel →
    (B, s, s, s, 3) float64 world centres (grid axes x, y, z)."""
    local = torch.arange(s, dtype=torch.float64)
    offs = torch.stack(torch.meshgrid(local, local, local, indexing="ij"), -1)  # (s, s, s, 3)
    base = torch.as_tensor(origin, dtype=torch.float64) + torch.as_tensor(cube_origins, dtype=torch.float64) * voxel_size
    return base[:, None, None, None, :] + offs * voxel_size


def pair_input(cvc: torch.Tensor, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
    """Stack two CVCs per sample into the network's 6-channel input.
    cvc: (N, 3, s, s, s); first, second: (B,) indices into cvc → (B, 6, s, s, s)."""
    return torch.cat([cvc[first], cvc[second]], 1)
