"""Training samples cut from rendered scenes: cubes, their ground-truth surface voxels, the
view pairs that look at them, and the network inputs built by colored_voxel_cube.build_cvcs
(the very code inference uses).

- Cube centres: a random pixel of a random view with a hit is back-projected to its surface
  point, then jittered by up to ±jitter·s voxels per axis (translation augmentation); a
  fraction `offset_p` of cubes is pushed one cube size further along a random direction
  (mostly empty cubes). The voxel size makes a voxel project to `footprint` pixels in that
  view, log-uniform in [footprint_min, footprint_max]. A fraction `rotate_p` of cubes has its
  voxel grid rotated by a random rotation (the cube's axes need not follow the world's).
- Ground truth: a voxel is surface when its centre lies within half a voxel of the surface,
  |sdf| / |∇sdf| < voxel/2 (the gradient normalisation corrects the non-exact displacement
  bumps and height fields; exact SDFs have |∇sdf| = 1). Blender scenes (blender_samples.py)
  measure the distance to their triangles instead (RenderedScene.surface_label).
- Visibility: a point is visible in a view when it projects inside the image, in front of the
  camera, and no deeper than the depth map (3×3 max-pooled, so grazing surfaces are not
  lost) plus a tolerance of `vis_tol` voxels.
- View pairs: the views that see the cube's anchor surface point, pairs with a baseline angle
  in [angle_min, angle_max] degrees (any pair of them if none is in range). With probability
  `occluded_pair_p` the pairs are drawn from all views the cube projects into instead, so the
  network also learns from pairs where one view is occluded.
- Loss mask: a surface voxel that is not visible in both views of at least one selected pair
  is left out of the loss (no pair could have seen it, so it must not be punished for missing
  it); empty voxels always count. The fused prediction of the pairs is what the loss sees.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from ..network.colored_voxel_cube import ViewStack, build_cvcs, cube_centers, pair_input
from .renderer import Renders, render
from .scene_generator import Rig, Scene, distance_estimate, random_rig, random_rotation, random_scene


@dataclass
class SampleConfig:
    """How cubes and pairs are drawn from a rendered scene."""

    s: int = 32
    """Cube size in voxels."""
    n_pairs: int = 2
    """View pairs per cube whose predictions are averaged before the loss (N_v^train)."""
    footprint_min: float = 1.0
    """Smallest voxel footprint in pixels."""
    footprint_max: float = 5.0
    """Largest voxel footprint in pixels."""
    jitter: float = 0.25
    """Translation jitter of the cube centre, as a fraction of the cube size per axis."""
    offset_p: float = 0.1
    """Fraction of cubes pushed one cube size off the surface (mostly empty)."""
    rotate_p: float = 0.5
    """Fraction of cubes whose grid is randomly rotated."""
    angle_min: float = 5.0
    """Smallest baseline angle of a pair (degrees)."""
    angle_max: float = 70.0
    """Largest baseline angle of a pair (degrees)."""
    occluded_pair_p: float = 0.2
    """Probability of drawing a cube's pairs among all views it projects into."""
    vis_tol: float = 1.5
    """Depth-test tolerance in voxels."""
    noise_max: float = 0.02
    """Largest std of the Gaussian noise added to the CVCs (colour units 0..1)."""
    illum: float = 0.2
    """Strength of the per-view illumination change (gain, per-channel tint, gamma)."""
    max_views: int = 8
    """Views rendered per scene (a random subset of the rig)."""
    image_sizes: tuple = ((128, 128), (144, 144), (176, 132), (160, 120))
    """Render sizes (W, H) to draw from."""
    plain_background_p: float = 0.0
    """Fraction of scenes rendered against one flat backdrop colour instead of the noisy sky
    (renderer.background)."""


@dataclass
class RenderedScene:
    scene: Scene
    rig: Rig
    renders: Renders
    depth_pooled: torch.Tensor
    """(V, H, W) 3×3 max-pooled finite depth (1e6 where nothing near was hit)."""

    def surface_label(self, centers: torch.Tensor, vox: float) -> torch.Tensor:
        """centers: (s, s, s, 3) float64 voxel centres → (s³,) bool ground-truth surface voxels."""
        pts = centers.reshape(-1, 3)
        dist = distance_estimate(self.scene, pts.to(self.scene.device, self.scene.center.dtype), band=2.0 * vox).cpu()
        return dist < vox / 2


def make_scene(seed: int, cfg: SampleConfig, device="cpu") -> RenderedScene:
    """Generate and render scene `seed` (a pure function of seed)."""
    scene = random_scene(seed, device=device)
    rig = random_rig(seed, max_views=cfg.max_views, sizes=cfg.image_sizes)
    return render_scene(scene, rig, seed, plain_background_p=cfg.plain_background_p)


def render_scene(scene: Scene, rig: Rig, seed: int = 0, noise_sigma: float | None = None,
                 plain_background_p: float = 0.0) -> RenderedScene:
    """Render a given scene from a given rig (lighting and noise drawn from seed)."""
    r = render(scene, rig, seed, noise_sigma, plain_background_p)
    return RenderedScene(scene, rig, r, pooled_depth(r.depth))


def pooled_depth(depth: torch.Tensor) -> torch.Tensor:
    """(V, H, W) z-depth, inf where nothing was hit → the max over the finite depths of each
    3×3 neighbourhood (no hit anywhere near: 1e6), so grazing surfaces stay visible but the
    background never leaks through a silhouette."""
    fin = torch.isfinite(depth)
    d = torch.where(fin, depth, torch.full_like(depth, -1.0))
    dp = F.max_pool2d(d[:, None], 3, 1, 1)[:, 0]
    return torch.where(dp < 0, torch.full_like(dp, 1e6), dp)


def visibility(rs: RenderedScene, pts: torch.Tensor, tol: torch.Tensor | float,
               views: torch.Tensor | None = None) -> torch.Tensor:
    """pts: (N, 3) float64 world points; tol: scalar or (N,) depth tolerance →
    (V, N) bool: the point is visible (not occluded) in each view (views: (U,) long, only
    those, → (U, N))."""
    rig = rs.rig
    dev = pts.device
    R, t, K = rig.R.to(dev), rig.t.to(dev), rig.K.to(dev)
    dm = rs.depth_pooled
    if views is not None:
        R, t, K, dm = R[views], t[views], K[views], dm[views.to(dm.device)]
    x = torch.einsum("vij,nj->vni", R, pts) + t[:, None]
    z = x[..., 2]
    uv = torch.einsum("vij,vnj->vni", K, x)[..., :2] / z.clamp_min(1e-9)[..., None]
    W, H = rig.width, rig.height
    inside = (z > 1e-6) & (uv[..., 0] >= 0) & (uv[..., 0] < W) & (uv[..., 1] >= 0) & (uv[..., 1] < H)
    ju = uv[..., 0].clamp(0, W - 1).long()
    iv = uv[..., 1].clamp(0, H - 1).long()
    dm = dm.to(dev).double().view(len(R), -1)
    dpix = torch.gather(dm, 1, iv * W + ju)
    return inside & (z <= dpix + tol)


def in_image(rs: RenderedScene, pts: torch.Tensor) -> torch.Tensor:
    """(V, N) bool: point in front of the camera and inside the image."""
    return visibility(rs, pts, math.inf)


@dataclass
class Cube:
    """One training cube of one scene."""

    centers: torch.Tensor
    """(s, s, s, 3) float64 world voxel centres."""
    voxel: float
    """Voxel size (world units)."""
    label: torch.Tensor
    """(s, s, s) bool ground-truth surface voxels."""
    mask: torch.Tensor
    """(s, s, s) bool voxels that count in the loss."""
    pairs: torch.Tensor
    """(n_pairs, 2) long view indices."""


def _local_grid(s: int) -> torch.Tensor:
    """(s, s, s, 3) voxel offsets of a unit-voxel cube centred on 0 (cube_centers' layout)."""
    g = cube_centers(torch.zeros(3, dtype=torch.float64), 1.0, torch.zeros(1, 3), s)[0]
    return g - (s - 1) / 2


def _pick_pairs(cand: torch.Tensor, centre: torch.Tensor, rig: Rig, cfg: SampleConfig, gen) -> torch.Tensor | None:
    """cand: (k,) candidate view indices → (n_pairs, 2) pairs or None when k < 2."""
    if len(cand) < 2:
        return None
    c = rig.centers[cand]
    ray = c - centre
    ray = ray / ray.norm(dim=1, keepdim=True)
    cosang = (ray @ ray.T).clamp(-1, 1)
    ang = torch.rad2deg(torch.acos(cosang))
    ii, jj = torch.triu_indices(len(cand), len(cand), 1)
    a = ang[ii, jj]
    ok = (a >= cfg.angle_min) & (a <= cfg.angle_max)
    if ok.any():
        ii, jj = ii[ok], jj[ok]
    n = len(ii)
    pick = torch.randperm(n, generator=gen)[: cfg.n_pairs] if n >= cfg.n_pairs else torch.randint(0, n, (cfg.n_pairs,), generator=gen)
    pairs = torch.stack([cand[ii[pick]], cand[jj[pick]]], 1)
    swap = torch.rand(cfg.n_pairs, generator=gen) < 0.5
    pairs[swap] = pairs[swap].flip(1)
    return pairs


def sample_cube(rs: RenderedScene, cfg: SampleConfig, gen: torch.Generator, tries: int = 20) -> Cube | None:
    """Draw one cube from a rendered scene (None if no usable cube was found)."""
    rig, depth = rs.rig, rs.renders.depth
    V = len(rig)
    s = cfg.s
    for _ in range(tries):
        v0 = int(torch.randint(0, V, (1,), generator=gen))
        dflat = depth[v0].reshape(-1).cpu()
        hits = torch.isfinite(dflat).nonzero().squeeze(1)
        if len(hits) == 0:
            continue
        pix = int(hits[int(torch.randint(0, len(hits), (1,), generator=gen))])
        z = float(dflat[pix])
        u, v = pix % rig.width + 0.5, pix // rig.width + 0.5
        K, R, t = rig.K[v0], rig.R[v0], rig.t[v0]
        xc = torch.linalg.solve(K, torch.tensor([u, v, 1.0], dtype=torch.float64)) * z
        anchor = R.T @ (xc - t)
        fp = math.exp(math.log(cfg.footprint_min) + (math.log(cfg.footprint_max) - math.log(cfg.footprint_min)) * float(torch.rand((), generator=gen)))
        vox = fp * z / float(K[0, 0])
        centre = anchor + (torch.rand(3, generator=gen, dtype=torch.float64) * 2 - 1) * cfg.jitter * s * vox
        offset = float(torch.rand((), generator=gen)) < cfg.offset_p
        if offset:
            dirn = torch.randn(3, generator=gen, dtype=torch.float64)
            centre = centre + dirn / dirn.norm() * s * vox
        grid = _local_grid(s) * vox
        if float(torch.rand((), generator=gen)) < cfg.rotate_p:
            grid = grid @ random_rotation(gen)[0].T
        centers = centre + grid
        # which views see the cube
        probe = centre[None] if offset else anchor[None]
        if float(torch.rand((), generator=gen)) < cfg.occluded_pair_p:
            seen = in_image(rs, centre[None])[:, 0]
        else:
            seen = visibility(rs, probe, 2.0 * vox)[:, 0] & in_image(rs, centre[None])[:, 0]
        cand = seen.nonzero().squeeze(1)
        pairs = _pick_pairs(cand, centre, rig, cfg, gen)
        if pairs is None:
            continue
        pts = centers.reshape(-1, 3)
        label = rs.surface_label(centers, vox)
        used = torch.unique(pairs)  # the pairs' views only, of all the rig's, for 32³ voxels
        vis = visibility(rs, pts, cfg.vis_tol * vox, used)  # (U, N)
        slot = torch.searchsorted(used, pairs)
        pair_seen = (vis[slot[:, 0]] & vis[slot[:, 1]]).any(0)
        mask = ~label | pair_seen
        return Cube(centers, vox, label.view(s, s, s), mask.view(s, s, s), pairs)
    return None


def augmented_views(rs: RenderedScene, cfg: SampleConfig, gen: torch.Generator, device="cpu") -> ViewStack:
    """A ViewStack of the scene's renders after a random per-view illumination change."""
    raw = rs.renders.images  # (V, H, W, 3) uint8
    V = raw.shape[0]
    a = cfg.illum
    gain = (1 + a * (torch.rand(V, 1, 1, 1, generator=gen) * 2 - 1)) * (1 + 0.5 * a * (torch.rand(V, 1, 1, 3, generator=gen) * 2 - 1))
    gamma = torch.exp(a * (torch.rand(V, 1, 1, 1, generator=gen) * 2 - 1))
    # The change maps each channel's 256 levels: a (V, 256, 3) table, looked up per pixel,
    # instead of the arithmetic on every pixel of every view.
    levels = (torch.arange(256, dtype=torch.float32) / 255.0).view(1, 256, 1)
    lut = ((levels ** gamma.view(V, 1, 1) * gain.view(V, 1, 3)).clamp(0, 1) * 255 + 0.5).to(torch.uint8)
    imgs = apply_levels(raw, lut)
    return ViewStack(list(imgs.to(device)), rs.rig.K, rs.rig.R, rs.rig.t, device=device)


def apply_levels(images: torch.Tensor, lut: torch.Tensor, opencv: bool | None = None) -> torch.Tensor:
    """images (V, H, W, 3) uint8, lut (V, 256, 3) uint8 → each pixel's channel c of view v
    replaced by lut[v, level, c]: OpenCV's table lookup (opencv None: on the CPU), else a
    gather on the images' device."""
    if opencv is None:
        opencv = images.device.type == "cpu"
    if opencv:
        import cv2

        out = np.empty(tuple(images.shape), np.uint8)
        for v, (im, table) in enumerate(zip(images.numpy(), lut.numpy())):
            out[v] = cv2.LUT(im, table[None])
        return torch.from_numpy(out)
    V = images.shape[0]
    dev = images.device
    index = images.long() * 3 + torch.arange(3, device=dev) + (torch.arange(V, device=dev) * 768).view(V, 1, 1, 1)
    return lut.to(dev).view(-1)[index]


def cube_inputs(views: ViewStack, cubes: list[Cube], cfg: SampleConfig, gen: torch.Generator | None) -> torch.Tensor:
    """Network inputs of cubes of one scene → (len(cubes), n_pairs, 6, s, s, s) float32.
    gen None: no CVC noise (validation)."""
    s = cfg.s
    cvc_centres, cvc_views, index = [], [], []
    for b, c in enumerate(cubes):
        ids = {}
        for v in c.pairs.reshape(-1).tolist():
            if v not in ids:
                ids[v] = len(cvc_views)
                cvc_views.append(v)
                cvc_centres.append(c.centers)
        index.append([[ids[int(i)], ids[int(j)]] for i, j in c.pairs.tolist()])
    cvc, valid = build_cvcs(views, torch.stack(cvc_centres), torch.tensor(cvc_views))
    if gen is not None and cfg.noise_max > 0:
        sig = cfg.noise_max * torch.rand(cvc.shape[0], 1, 1, 1, 1, generator=gen).to(cvc)
        cvc = cvc + sig * torch.randn(cvc.shape, generator=gen).to(cvc) * valid[:, None]
    idx = torch.tensor(index)  # (B, n_pairs, 2)
    x = pair_input(cvc, idx[..., 0].reshape(-1).to(cvc.device), idx[..., 1].reshape(-1).to(cvc.device))
    return x.view(len(cubes), cfg.n_pairs, 6, s, s, s)


def make_batch(pool: list[RenderedScene], n: int, cfg: SampleConfig, gen: torch.Generator, device="cpu"):
    """n cubes drawn from random scenes of the pool → x (n, n_pairs, 6, s, s, s), label and
    mask (n, s, s, s) bool. A scene with no usable cube hands its turn to the next one."""
    chosen: dict[int, list[Cube]] = {}
    for k in torch.randint(0, len(pool), (n,), generator=gen).tolist():
        for j in range(len(pool)):
            kk = (k + j) % len(pool)
            c = sample_cube(pool[kk], cfg, gen)
            if c is not None:
                chosen.setdefault(kk, []).append(c)
                break
        else:
            raise RuntimeError("no scene of the pool yields a usable cube")
    xs, labels, masks = [], [], []
    for k in sorted(chosen):
        cubes = chosen[k]
        views = augmented_views(pool[k], cfg, gen, device)
        xs.append(cube_inputs(views, cubes, cfg, gen))
        labels += [c.label[None] for c in cubes]
        masks += [c.mask[None] for c in cubes]
    return torch.cat(xs), torch.cat(labels).to(device), torch.cat(masks).to(device)
