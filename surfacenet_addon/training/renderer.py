"""A vectorised torch renderer for generated scenes: sphere tracing of every pixel of every
view at once, solid procedural textures, Lambertian + ambient shading under one directional
light with hard shadows (a second sphere-traced ray), optional Blinn-Phong highlights, and
sensor noise. Runs on whatever device the scene tensors live on.

Pixel (i, j) is sampled through its centre (u = j + 0.5, v = i + 0.5), as in camera.py.
Depth maps hold the z-depth along the camera's +z axis (inf where a ray hits nothing).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .scene_generator import Rig, Scene, sdf, sdf_and_id, sdf_gradient

T_MAX = 14.0
"""Rays that travel farther than this hit the background."""


@dataclass
class Renders:
    """The rendered views of one scene."""

    images: torch.Tensor
    """(V, H, W, 3) uint8."""
    depth: torch.Tensor
    """(V, H, W) float32 z-depth, inf where nothing was hit."""


def pixel_rays(rig: Rig, device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """→ origins (V, H·W, 3), unit directions (V, H·W, 3) and the z-component of each unit
    direction in its camera frame (V, H·W) (z-depth = distance · zdir), float32."""
    W, H = rig.width, rig.height
    j, i = torch.meshgrid(torch.arange(W, dtype=torch.float64) + 0.5, torch.arange(H, dtype=torch.float64) + 0.5, indexing="xy")
    pix = torch.stack([j, i, torch.ones_like(j)], -1).view(-1, 3)  # (HW, 3)
    d_cam = torch.einsum("vij,nj->vni", torch.linalg.inv(rig.K), pix)
    d_cam = d_cam / d_cam.norm(dim=-1, keepdim=True)
    d_world = torch.einsum("vji,vnj->vni", rig.R, d_cam)  # Rᵀ d
    o = rig.centers[:, None, :].expand_as(d_world)
    return o.float().to(device), d_world.float().to(device), d_cam[..., 2].float().to(device)


def sphere_trace(scene: Scene, o: torch.Tensor, d: torch.Tensor, max_steps: int = 96, step_scale: float = 0.8,
                 eps: float = 2e-4, t_max: float = T_MAX) -> torch.Tensor:
    """o, d: (N, 3) ray origins and unit directions → distance t (N,) to the first hit, inf
    for a miss. Only the still-marching rays are evaluated at each step."""
    N = o.shape[0]
    t = torch.zeros(N, dtype=o.dtype, device=o.device)
    hit = torch.zeros(N, dtype=torch.bool, device=o.device)
    active = torch.arange(N, device=o.device)
    for _ in range(max_steps):
        if active.numel() == 0:
            break
        ta = t[active]
        dist = sdf(scene, o[active] + ta[:, None] * d[active])
        done = dist < eps * (1.0 + ta)
        hit[active[done]] = True
        ta = ta + step_scale * dist.clamp_min(0.0)
        t[active] = ta
        keep = ~done & (ta < t_max)
        active = active[keep]
    t = torch.where(hit, t, torch.full_like(t, math.inf))
    return t


# ---------------------------------------------------------------------------------------------
# Textures


def _hash3(ix: torch.Tensor, iy: torch.Tensor, iz: torch.Tensor, seed: int) -> torch.Tensor:
    """Integer lattice coordinates (int64) → pseudo-random floats in [0, 1)."""
    m = 0x7FFFFFFF
    h = (ix * 73856093 + iy * 19349663 + iz * 83492791 + seed * 2654435761) & m
    h = ((h ^ (h >> 13)) * 1274126177) & m
    h = (h ^ (h >> 16)) & m
    h = (h * 668265263) & m
    return (h & 0xFFFFFF).float() / float(0x1000000)


def value_noise(p: torch.Tensor, seed: int) -> torch.Tensor:
    """Smooth 3D value noise in [0, 1]: p (N, 3) → (N,)."""
    fl = torch.floor(p)
    f = p - fl
    u = f * f * (3 - 2 * f)
    i = fl.long()
    out = torch.zeros(p.shape[0], dtype=p.dtype, device=p.device)
    for dx in (0, 1):
        wx = u[:, 0] if dx else 1 - u[:, 0]
        for dy in (0, 1):
            wy = u[:, 1] if dy else 1 - u[:, 1]
            for dz in (0, 1):
                wz = u[:, 2] if dz else 1 - u[:, 2]
                out += wx * wy * wz * _hash3(i[:, 0] + dx, i[:, 1] + dy, i[:, 2] + dz, seed)
    return out


def fbm(p: torch.Tensor, seed: int, octaves: int = 4) -> torch.Tensor:
    """Multi-octave value noise in ~[0, 1]: p (N, 3) → (N,)."""
    out = torch.zeros(p.shape[0], dtype=p.dtype, device=p.device)
    amp, tot = 1.0, 0.0
    for o in range(octaves):
        out += amp * value_noise(p * (2.0**o) + 17.0 * o, seed + 31 * o)
        tot += amp
        amp *= 0.5
    return out / tot


def albedo(scene: Scene, p: torch.Tensor, prim: torch.Tensor) -> torch.Tensor:
    """Solid-texture colour of surface points p (N, 3) on primitives prim (N,) → (N, 3)."""
    out = torch.zeros_like(p)
    for k in torch.unique(prim).tolist():
        m = prim == k
        q = p[m]
        tx = scene.tex[k].tolist()
        kind, freq, ca, cb, seed, contrast = int(tx[0]), tx[1], tx[2:5], tx[5:8], int(tx[8]), tx[9]
        x = q * freq
        if kind == 0:  # fbm noise
            w = fbm(x, seed)
            w = ((w - 0.5) * 2.5 * contrast + 0.5).clamp(0, 1)
        elif kind == 1:  # stripes along a seeded direction
            g = torch.Generator().manual_seed(seed)
            a = torch.randn(3, generator=g).to(p)
            w = 0.5 + 0.5 * torch.sin(x @ (a / a.norm()) * 2.0)
        elif kind == 2:  # 3D checker
            w = (torch.floor(x * 0.5).long().sum(-1) % 2).to(p.dtype)
        elif kind == 3:  # spots
            n = value_noise(x * 1.3, seed)
            w = (n > 0.62).to(p.dtype) * 0.8 + 0.2 * fbm(x * 2.0, seed + 1, 2)
        elif kind == 4:  # low texture: faint noise
            w = fbm(x * 0.5, seed, 2)
        else:  # noise-warped stripes (wood/marble-like)
            w = 0.5 + 0.5 * torch.sin(x[:, 0] * 1.5 + 6.0 * fbm(x * 0.5, seed, 3))
        a, b = torch.tensor(ca, dtype=p.dtype, device=p.device), torch.tensor(cb, dtype=p.dtype, device=p.device)
        out[m] = a + (b - a) * w[:, None]
    return out


def background(d: torch.Tensor, seed: int, plain_p: float = 0.0) -> torch.Tensor:
    """Colour of rays that hit nothing. d: (N, 3) → (N, 3).

    Mostly a noisy sky gradient. With probability plain_p (drawn from seed, so every view of
    a scene agrees) one flat colour instead — dark, grey or tinted — as behind a studio
    capture (Middlebury's black cloth) or under Blender's default uniform world. A flat
    backdrop looks the same from every view, so the network has to learn that agreeing
    untextured colour is no evidence of a surface; the noisy sky never teaches that.
    """
    g = torch.Generator().manual_seed(seed + 99)
    top, bot = torch.rand(3, generator=g).to(d), torch.rand(3, generator=g).to(d)
    if plain_p > 0:
        gp = torch.Generator().manual_seed(seed + 101)
        u = torch.rand(3, generator=gp)
        if float(u[0]) < plain_p:
            if float(u[1]) < 1 / 3:
                c = torch.full((3,), 0.08 * float(u[2]))  # near black
            elif float(u[1]) < 2 / 3:
                c = torch.full((3,), 0.25 + 0.7 * float(u[2]))  # grey to white
            else:
                c = 0.2 + 0.75 * torch.rand(3, generator=gp)  # tinted
            return c.to(d).expand(d.shape[0], 3).clone()
    w = (0.5 + 0.5 * d[:, 2:3]).clamp(0, 1)
    n = fbm(d * 4.0, seed + 5, 3)[:, None]
    return (bot + (top - bot) * w) * (0.7 + 0.6 * n)


# ---------------------------------------------------------------------------------------------


def render(scene: Scene, rig: Rig, seed: int = 0, noise_sigma: float | None = None, plain_background_p: float = 0.0) -> Renders:
    """Render every view of rig. Lighting, exposure and noise are drawn from seed; the
    backdrop is flat with probability plain_background_p (see `background`)."""
    dev = scene.device
    gen = torch.Generator().manual_seed(int(seed) * 104729 + 3)
    V, H, W = len(rig), rig.height, rig.width
    o, d, zdir = pixel_rays(rig, dev)
    o, d, zdir = o.reshape(-1, 3), d.reshape(-1, 3), zdir.reshape(-1)
    t = sphere_trace(scene, o, d)
    hit = torch.isfinite(t)
    col = background(d, scene.seed, plain_background_p)

    el = math.radians(20 + 60 * float(torch.rand((), generator=gen)))
    az = 2 * math.pi * float(torch.rand((), generator=gen))
    light = torch.tensor([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)], device=dev, dtype=o.dtype)
    ambient = 0.15 + 0.3 * float(torch.rand((), generator=gen))
    diffuse = 0.6 + 0.5 * float(torch.rand((), generator=gen))
    light_col = 1.0 + 0.15 * (torch.rand(3, generator=gen) - 0.5).to(o)

    if hit.any():
        hi = hit.nonzero().squeeze(1)
        p = o[hi] + t[hi, None] * d[hi]
        _, prim = sdf_and_id(scene, p)
        n = sdf_gradient(scene, p, eps=1e-3)
        n = n / n.norm(dim=1, keepdim=True).clamp_min(1e-8)
        alb = albedo(scene, p, prim)
        ndl = (n @ light).clamp_min(0.0)
        lit = ndl > 0
        shadow = torch.ones_like(ndl)
        if lit.any():
            li = lit.nonzero().squeeze(1)
            so = p[li] + n[li] * 1e-2
            st = sphere_trace(scene, so, light.expand(len(li), 3).contiguous(), max_steps=40, step_scale=0.9, eps=1e-3, t_max=4.0)
            shadow[li] = torch.where(torch.isfinite(st), 0.0, 1.0)
        shade = alb * (ambient + diffuse * (ndl * shadow)[:, None] * light_col)
        spec_k, shin = scene.tex[prim, 10], scene.tex[prim, 11]
        if bool((spec_k > 0).any()):
            h = light - d[hi]
            h = h / h.norm(dim=1, keepdim=True)
            sp = (n * h).sum(1).clamp_min(0.0) ** shin * spec_k * shadow * (ndl > 0)
            shade = shade + sp[:, None]
        col[hi] = shade
    # per-view exposure and sensor noise
    col = col.view(V, H * W, 3)
    gain = 0.85 + 0.3 * torch.rand(V, 1, 1, generator=gen).to(col)
    col = col * gain
    sigma = noise_sigma if noise_sigma is not None else 0.015 * float(torch.rand((), generator=gen))
    if sigma > 0:
        col = col + sigma * torch.randn(col.shape, generator=gen).to(col)
    img = (col.clamp(0, 1) * 255 + 0.5).to(torch.uint8).view(V, H, W, 3)
    depth = (t * zdir).view(V, H, W)
    return Renders(img, depth)
