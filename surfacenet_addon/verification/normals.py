"""Per-point unit normals: PCA of each point's neighbours within a few voxels, oriented
towards the views that see it.

The points come from a voxel grid (about one per voxel), so neighbours are found by hashing
integer voxel coordinates: each point's cell is round((p − p_min) / voxel), cells are sorted
once, and each of the (2r + 1)³ offsets within radius r is one binary search per point. A
cell holding several points (sub-voxel positions can collide) answers with one of them.
"""
from __future__ import annotations

import itertools

import torch

#: Neighbours a point needs for its normal; fewer leave it undetermined (zero).
MIN_NEIGHBOURS = 4


def neighbour_offsets(radius_vox: int, device="cpu") -> torch.Tensor:
    """(M, 3) int64 voxel offsets within the ball of radius_vox, (0, 0, 0) included."""
    r = range(-radius_vox, radius_vox + 1)
    offs = [o for o in itertools.product(r, r, r) if sum(c * c for c in o) <= radius_vox**2]
    return torch.tensor(offs, dtype=torch.int64, device=device)


def voxel_neighbours(points: torch.Tensor, voxel_size: float, radius_vox: int = 2,
                     chunk_size: int = 8192) -> torch.Tensor:
    """points: (N, 3) → (N, M) int64 index of the point in each neighbouring cell within
    radius_vox voxels (M offsets, neighbour_offsets order), −1 where the cell is empty."""
    cells = torch.round((points - points.amin(0)) / voxel_size).long() + radius_vox
    dims = cells.amax(0) + radius_vox + 1
    strides = torch.stack([dims[1] * dims[2], dims[2], torch.ones_like(dims[2])])
    keys = cells @ strides
    sorted_keys, order = torch.sort(keys)
    offs = neighbour_offsets(radius_vox, points.device) @ strides
    out = torch.empty(len(points), len(offs), dtype=torch.int64, device=points.device)
    for a in range(0, len(points), chunk_size):
        q = keys[a : a + chunk_size, None] + offs
        pos = torch.searchsorted(sorted_keys, q).clamp_max(len(points) - 1)
        found = sorted_keys[pos] == q
        out[a : a + chunk_size] = torch.where(found, order[pos], -1)
    return out


def estimate_normals(points: torch.Tensor, voxel_size: float, radius_vox: int = 2,
                     chunk_size: int = 8192) -> torch.Tensor:
    """points: (N, 3) → (N, 3) unit normals (unoriented) of the plane through each point's
    neighbours within radius_vox voxels; zero where fewer than MIN_NEIGHBOURS are found."""
    nbr = voxel_neighbours(points, voxel_size, radius_vox, chunk_size)
    normals = torch.zeros_like(points)
    for a in range(0, len(points), chunk_size):
        idx = nbr[a : a + chunk_size]
        ok = idx >= 0
        q = points[idx.clamp_min(0)]  # (C, M, 3)
        w = ok.to(points.dtype)[..., None]
        n = w.sum(1)  # (C, 1)
        centred = (q - ((q * w).sum(1) / n.clamp_min(1))[:, None]) * w
        cov = centred.transpose(1, 2) @ centred / n.clamp_min(1)[..., None]
        _, vecs = torch.linalg.eigh(cov)  # ascending eigenvalues: the normal is the first
        normals[a : a + chunk_size] = vecs[..., 0] * (n >= MIN_NEIGHBOURS)
    return normals


def orient_normals(normals: torch.Tensor, towards: torch.Tensor) -> torch.Tensor:
    """normals, towards: (N, 3) → (N, 3) normals flipped to point along towards; an
    undetermined (zero) normal becomes towards normalised (zero where towards is zero)."""
    towards = towards / towards.norm(dim=1, keepdim=True).clamp_min(1e-12)
    sign = torch.where((normals * towards).sum(1, keepdim=True) < 0, -1.0, 1.0)
    undetermined = normals.norm(dim=1, keepdim=True) < 0.5
    return torch.where(undetermined, towards, normals * sign)


def nearest_normals(points: torch.Tensor, sites: torch.Tensor, site_normals: torch.Tensor, voxel_size: float,
                    radius_vox: int = 2, chunk_size: int = 8192) -> torch.Tensor:
    """points: (N, 3), sites: (K, 3) with their normals (K, 3) → (N, 3) the normal of a site in
    the nearest occupied cell within radius_vox voxels of each point (cells searched nearest
    first); zero where there is none. Candidates below τ borrow the normals of the
    reconstruction's points: a thick shell of candidates has no plane of its own."""
    out = torch.zeros_like(points)
    if not len(sites) or not len(points):
        return out
    low = torch.minimum(points.amin(0), sites.amin(0))
    cells_s = torch.round((sites - low) / voxel_size).long() + radius_vox
    cells_p = torch.round((points - low) / voxel_size).long() + radius_vox
    dims = torch.maximum(cells_s.amax(0), cells_p.amax(0)) + radius_vox + 1
    strides = torch.stack([dims[1] * dims[2], dims[2], torch.ones_like(dims[2])])
    sorted_keys, order = torch.sort(cells_s @ strides)
    offs = neighbour_offsets(radius_vox, points.device)
    offs = offs[torch.argsort((offs * offs).sum(1), stable=True)] @ strides  # nearest cells first
    keys = cells_p @ strides
    for a in range(0, len(points), chunk_size):
        q = keys[a : a + chunk_size, None] + offs
        pos = torch.searchsorted(sorted_keys, q).clamp_max(len(sites) - 1)
        found = sorted_keys[pos] == q
        first = found.float().argmax(1)  # the nearest found offset (0 where none: masked below)
        hit = found.any(1)
        idx = order[pos.gather(1, first[:, None])[:, 0]]
        out[a : a + chunk_size] = torch.where(hit[:, None], site_normals[idx], 0.0)
    return out
