"""Training cubes from Blender/Cycles scenes written by datagen/render_dataset.py, drawn
exactly as samples.py draws them from the torch renderer (the same Cube, sample_cube,
cube_inputs and CVC code); only the ground truth differs:

- labels from the scene's triangles: a voxel is surface when its centre lies within half a
  voxel of the mesh (exact point–triangle distances, for any voxel size and any rotation
  of the cube's grid);
- visibility and the loss mask from the stored per-view z-depth maps, pooled as
  samples.pooled_depth pools the renderer's.

A scene folder holds view_VV.png, scene.npz (K, R, t, depth float16, triangles float32) and
meta.json; see datagen/render_dataset.py.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np
import torch

from .renderer import Renders
from .samples import RenderedScene, pooled_depth
from .scene_generator import Rig

#: Largest number of (voxel, triangle) pairs measured at once.
PAIR_CHUNK = 2_000_000


@dataclass
class BlenderScene(RenderedScene):
    """A rendered Blender scene: its views, cameras and depth maps (RenderedScene, with
    scene None) and the triangles its labels come from."""

    triangles: torch.Tensor = None
    """(T, 3, 3) float64 world-space triangles of the rendered meshes."""
    folder: str = ""

    def surface_label(self, centers: torch.Tensor, vox: float) -> torch.Tensor:
        return surface_voxels(centers, vox, self.triangles).reshape(-1)


def list_scenes(root: str, held_out: int = 0, which: str = "train") -> list[str]:
    """The finished scene folders of a dataset (those with meta.json), sorted: with held_out
    = n > 0, which="train" leaves out every n-th scene (scene_NNNNNN with NNNNNN % n ==
    n − 1), which="held_out" gives only those; a name without a number is a training scene."""
    if not os.path.isdir(root):
        raise FileNotFoundError(f"Blender training data folder {root!r} does not exist "
                                "(render it with datagen/render_dataset.py)")
    names = sorted(n for n in os.listdir(root) if n.startswith("scene_") and os.path.exists(os.path.join(root, n, "meta.json")))

    def is_held_out(name: str) -> bool:
        number = name[len("scene_"):]
        return held_out > 0 and number.isdigit() and int(number) % held_out == held_out - 1

    return [os.path.join(root, n) for n in names if is_held_out(n) == (which == "held_out")]


def load_scene(folder: str) -> BlenderScene:
    """Read one scene folder → BlenderScene (images uint8 RGB, depth float32 with inf)."""
    import cv2

    with open(os.path.join(folder, "meta.json")) as f:
        meta = json.load(f)
    with np.load(os.path.join(folder, "scene.npz")) as z:
        K, R, t = (torch.from_numpy(z[k].astype(np.float64)) for k in ("K", "R", "t"))
        depth = torch.from_numpy(z["depth"].astype(np.float32))
        tris = torch.from_numpy(z["triangles"].astype(np.float64))
    V, H, W = depth.shape
    if K.shape != (V, 3, 3) or R.shape != (V, 3, 3) or t.shape != (V, 3) or tris.ndim != 3 or tris.shape[1:] != (3, 3):
        raise ValueError(f"{folder}: inconsistent scene.npz shapes K {tuple(K.shape)} R {tuple(R.shape)} "
                         f"t {tuple(t.shape)} depth {tuple(depth.shape)} triangles {tuple(tris.shape)}")
    imgs = []
    for v in range(V):
        path = os.path.join(folder, f"view_{v:02d}.png")
        im = cv2.imread(path, cv2.IMREAD_COLOR)
        if im is None or im.shape[:2] != (H, W):
            raise ValueError(f"{path}: missing, unreadable or not {W}x{H}")
        imgs.append(torch.from_numpy(im[..., ::-1].copy()))
    rig = Rig(K, R, t, W, H, name=meta.get("rig", ""))
    renders = Renders(torch.stack(imgs), depth)
    return BlenderScene(None, rig, renders, pooled_depth(depth), triangles=tris, folder=folder)


def point_triangle_distance(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """p, a, b, c: (N, 3) → (N,) distance from each point to its triangle (a, b, c): to the
    plane where the point projects inside the triangle, else to the nearest edge."""

    def seg(a_, b_):
        ab = b_ - a_
        s = ((p - a_) * ab).sum(1) / (ab * ab).sum(1).clamp_min(1e-30)
        return (p - a_ - s.clamp(0, 1)[:, None] * ab).norm(dim=1)

    n = torch.cross(b - a, c - a, dim=1)
    nn = n.norm(dim=1)
    inside = ((torch.cross(b - a, p - a, dim=1) * n).sum(1) >= 0) & ((torch.cross(c - b, p - b, dim=1) * n).sum(1) >= 0) \
        & ((torch.cross(a - c, p - c, dim=1) * n).sum(1) >= 0) & (nn > 1e-30)
    plane = torch.where(inside, ((p - a) * n).sum(1).abs() / nn.clamp_min(1e-30), torch.full_like(nn, float("inf")))
    return torch.minimum(plane, torch.minimum(seg(a, b), torch.minimum(seg(b, c), seg(c, a))))


def surface_voxels(centers: torch.Tensor, vox: float, triangles: torch.Tensor) -> torch.Tensor:
    """centers: (s, s, s, 3) float64 voxel centres of one cube (any rotation, spacing vox);
    triangles: (T, 3, 3) → (s, s, s) bool, True where a centre is within vox/2 of a triangle.

    Works in the cube's voxel frame: each triangle is measured only against the centres in
    its bounding box grown by half a voxel."""
    s = centers.shape[0]
    c0 = centers[0, 0, 0]
    axes = torch.stack([centers[1, 0, 0] - c0, centers[0, 1, 0] - c0, centers[0, 0, 1] - c0])  # rows: grid steps
    local = ((triangles.to(centers) - c0) @ axes.T) / (vox * vox)  # (T, 3, 3) in voxel units
    lo = torch.ceil(local.amin(1) - 0.5).clamp(0, s - 1).long()
    hi = torch.floor(local.amax(1) + 0.5).clamp(-1, s - 1).long()
    near = (local.amax(1) >= -0.5).all(1) & (local.amin(1) <= s - 0.5).all(1) & (hi >= lo).all(1)
    local, lo, hi = local[near], lo[near], hi[near]
    label = torch.zeros(s * s * s, dtype=torch.bool)
    if len(local) == 0:
        return label.view(s, s, s)
    n = hi - lo + 1  # (T', 3)
    count = n.prod(1)
    # Each triangle's plane, once: a centre farther than half a voxel from the plane is
    # farther from the triangle, so only the pairs within that slab are measured exactly (a
    # large triangle's box holds many centres and few near its plane).
    normal = torch.cross(local[:, 1] - local[:, 0], local[:, 2] - local[:, 0], dim=1)
    normal_len = normal.norm(dim=1)
    reach = torch.where(normal_len > 1e-30, 0.5 * normal_len, torch.inf)  # degenerate: no plane, keep all
    start = 0
    while start < len(local):
        # a chunk of triangles whose pairs fit PAIR_CHUNK (at least one triangle)
        csum = torch.cumsum(count[start:], 0)
        stop = start + max(1, int((csum <= PAIR_CHUNK).sum()))
        cnt = count[start:stop]
        tri = torch.repeat_interleave(torch.arange(start, stop), cnt)
        first = torch.cumsum(cnt, 0) - cnt
        k = torch.arange(int(cnt.sum())) - torch.repeat_interleave(first, cnt)  # index inside the box
        nt = n[tri]
        ijk = torch.stack([k // (nt[:, 1] * nt[:, 2]), (k // nt[:, 2]) % nt[:, 1], k % nt[:, 2]], 1) + lo[tri]
        p = ijk.to(local)
        slab = ((p - local[tri, 0]) * normal[tri]).sum(1).abs() < reach[tri]
        tri, ijk = tri[slab], ijk[slab]
        d = point_triangle_distance(p[slab], local[tri, 0], local[tri, 1], local[tri, 2])
        hit = ijk[d < 0.5]
        label[(hit[:, 0] * s + hit[:, 1]) * s + hit[:, 2]] = True
        start = stop
    return label.view(s, s, s)


class BlenderPool:
    """The Blender scenes held at a given step, like train.ScenePool for the renderer: a
    pure function of the step and of the dataset's training scenes when the pool was made (a
    resumed run that finds more scenes draws from more; held-out scenes never). Scene k of the stream is folder
    perm_e[k mod n] with perm_e a seeded permutation per epoch e = k // n."""

    def __init__(self, root: str, seed: int, rank: int, pool: int, refresh: int, held_out: int = 0):
        self.folders = list_scenes(root, held_out)
        if not self.folders:
            raise FileNotFoundError(f"{root!r} holds no finished Blender training scenes"
                                    + (f" (every {held_out}th is held out)" if held_out else ""))
        self.seed, self.rank, self.pool, self.refresh = seed, rank, pool, refresh
        self.cache: dict[int, BlenderScene] = {}
        self.load_s = 0.0

    def folder(self, k: int) -> str:
        n = len(self.folders)
        gen = torch.Generator().manual_seed((self.seed * 1_000_003 + self.rank) * 7919 + k // n)
        return self.folders[int(torch.randperm(n, generator=gen)[k % n])]

    def at(self, step: int) -> list[BlenderScene]:
        import time

        last = step // self.refresh + self.pool
        ids = list(range(last - self.pool, last))
        for i in ids:
            if i not in self.cache:
                t0 = time.time()
                self.cache[i] = load_scene(self.folder(i))
                self.load_s += time.time() - t0
        for i in list(self.cache):
            if i not in ids:
                del self.cache[i]
        return [self.cache[i] for i in ids]
