"""Random training scenes: unions of SDF primitives with procedural solid textures, and the
camera rigs that look at them.

A scene is a handful of primitives (spheres, rounded boxes, capsules including thin rods,
capped cylinders, tori) standing on or floating above an optional ground (a plane or a gentle
height field). Each primitive may carry small sinusoidal displacement bumps that are part of
its signed distance function, so the renders and the ground-truth labels see the same surface.
Every primitive has its own solid 3D texture (value-noise fBm, stripes, checkers, spots, or a
nearly uniform low-texture colour) and reflectance. World units: the objects fit in a disc of
radius ~1 around the origin, z is up.

Everything is a torch tensor on `device`; the random draws come from a CPU torch.Generator, so
a scene is a pure function of its seed, whatever the device.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

SPHERE, BOX, CAPSULE, CYLINDER, TORUS, GROUND = range(6)
N_TEXTURES = 6  # fbm, stripes, checker, spots, low texture, fbm-warped stripes


@dataclass
class Scene:
    """A union of SDF primitives with per-primitive texture and material parameters.

    P primitives; every tensor's first dimension is P.
    """

    kind: torch.Tensor
    """(P,) long: SPHERE, BOX, CAPSULE, CYLINDER, TORUS or GROUND."""
    center: torch.Tensor
    """(P, 3) primitive centre (world)."""
    rot: torch.Tensor
    """(P, 3, 3) local-to-world rotation; local = (p - center) @ rot."""
    size: torch.Tensor
    """(P, 4) shape parameters: sphere (r), box (hx, hy, hz, rounding), capsule (r, h),
    cylinder (r, h), torus (R, r), ground (amplitude, frequency)."""
    bump: torch.Tensor
    """(P, 7) displacement amplitude, 3 frequencies, 3 phases (amplitude 0 = smooth)."""
    tex: torch.Tensor
    """(P, 12): texture kind, frequency, colour A (3), colour B (3), seed, contrast,
    specular strength, shininess."""
    seed: int = 0
    """The seed this scene was drawn from."""

    @property
    def device(self):
        return self.center.device

    def to(self, device) -> "Scene":
        f = lambda x: x.to(device)  # noqa: E731
        return Scene(f(self.kind), f(self.center), f(self.rot), f(self.size), f(self.bump), f(self.tex), self.seed)


# ---------------------------------------------------------------------------------------------
# Signed distance


def _sdf_columns(p: torch.Tensor, scene: Scene, idx: torch.Tensor, kind: int) -> torch.Tensor:
    """Distances of points p (N, 3) to the primitives idx (all of one kind) → (N, len(idx))."""
    c, R, sz, bp = scene.center[idx], scene.rot[idx], scene.size[idx], scene.bump[idx]
    q = torch.einsum("nj,kjl->nkl", p, R) - torch.einsum("kj,kjl->kl", c, R)  # (N, k, 3) local
    if kind == SPHERE:
        d = q.norm(dim=-1) - sz[:, 0]
    elif kind == BOX:
        rr = sz[:, 3]
        e = sz[:, :3] - rr[:, None]
        a = q.abs() - e
        d = a.clamp_min(0).norm(dim=-1) + a.amax(-1).clamp_max(0) - rr
    elif kind == CAPSULE:
        h = sz[:, 1]
        z = q[..., 2] - q[..., 2].clamp(-h, h)
        d = torch.sqrt(q[..., 0] ** 2 + q[..., 1] ** 2 + z**2) - sz[:, 0]
    elif kind == CYLINDER:
        dx = torch.sqrt(q[..., 0] ** 2 + q[..., 1] ** 2) - sz[:, 0]
        dz = q[..., 2].abs() - sz[:, 1]
        d = torch.maximum(dx, dz).clamp_max(0) + torch.sqrt(dx.clamp_min(0) ** 2 + dz.clamp_min(0) ** 2)
    elif kind == TORUS:
        dx = torch.sqrt(q[..., 0] ** 2 + q[..., 1] ** 2) - sz[:, 0]
        d = torch.sqrt(dx**2 + q[..., 2] ** 2) - sz[:, 1]
    elif kind == GROUND:
        amp, fr = sz[:, 0], sz[:, 1]
        h = amp * torch.sin(fr * q[..., 0] + 1.3) * torch.sin(0.7 * fr * q[..., 1] + 0.4)
        d = q[..., 2] - h
    else:
        raise ValueError(kind)
    amp = bp[:, 0]
    if bool((amp > 0).any()):
        b = torch.sin(bp[:, 1] * q[..., 0] + bp[:, 4]) * torch.sin(bp[:, 2] * q[..., 1] + bp[:, 5])
        b = b * torch.sin(bp[:, 3] * q[..., 2] + bp[:, 6])
        d = d + amp * b
    return d


def sdf_all(scene: Scene, p: torch.Tensor) -> torch.Tensor:
    """p: (N, 3) → (N, P) signed distance to every primitive (negative inside)."""
    out = torch.empty(p.shape[0], scene.kind.shape[0], dtype=p.dtype, device=p.device)
    kinds = scene.kind.tolist()
    for k in sorted(set(kinds)):
        idx = torch.tensor([i for i, kk in enumerate(kinds) if kk == k], device=p.device)
        out[:, idx] = _sdf_columns(p, scene, idx, k)
    return out


def sdf(scene: Scene, p: torch.Tensor) -> torch.Tensor:
    """p: (..., 3) → (...) signed distance of the union (min over primitives)."""
    shape = p.shape[:-1]
    d = sdf_all(scene, p.reshape(-1, 3)).amin(1)
    return d.view(shape)


def sdf_and_id(scene: Scene, p: torch.Tensor):
    """p: (N, 3) → (distance (N,), index of the nearest primitive (N,))."""
    d, i = sdf_all(scene, p).min(1)
    return d, i


def sdf_gradient(scene: Scene, p: torch.Tensor, eps: float = 1e-3) -> torch.Tensor:
    """Central-difference gradient of the union SDF: p (N, 3) → (N, 3)."""
    g = []
    for a in range(3):
        e = torch.zeros(3, dtype=p.dtype, device=p.device)
        e[a] = eps
        g.append((sdf(scene, p + e) - sdf(scene, p - e)) / (2 * eps))
    return torch.stack(g, -1)


def distance_estimate(scene: Scene, p: torch.Tensor, band: float = math.inf) -> torch.Tensor:
    """|sdf| / |∇sdf| — the first-order distance to the surface, exact for exact SDFs and
    corrected for the (non-exact) bump displacement and height field. The gradient is only
    evaluated where |sdf| < band (elsewhere |sdf| is returned). p: (N, 3) → (N,)."""
    d = sdf(scene, p).abs()
    near = (d < band).nonzero().squeeze(1)
    if near.numel():
        g = sdf_gradient(scene, p[near]).norm(dim=-1).clamp(0.5, 4.0)
        d[near] = d[near] / g
    return d


# ---------------------------------------------------------------------------------------------
# Random scenes


def random_rotation(gen: torch.Generator, n: int = 1) -> torch.Tensor:
    """n uniformly random rotations (n, 3, 3) float64 from unit quaternions."""
    q = torch.randn(n, 4, generator=gen, dtype=torch.float64)
    q = q / q.norm(dim=1, keepdim=True)
    w, x, y, z = q.unbind(1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ],
        1,
    ).view(n, 3, 3)


def _u(gen, lo=0.0, hi=1.0, n=None):
    if n is None:
        return float(lo + (hi - lo) * torch.rand((), generator=gen, dtype=torch.float64))
    return lo + (hi - lo) * torch.rand(n, generator=gen, dtype=torch.float64)


def _random_colour(gen) -> list[float]:
    """A random albedo: mostly saturated hues, some greys, never pure black or white."""
    if _u(gen) < 0.2:
        g = _u(gen, 0.15, 0.9)
        return [g, g, g]
    h, s, v = _u(gen), _u(gen, 0.2, 1.0), _u(gen, 0.25, 0.95)
    i = int(h * 6) % 6
    f = h * 6 - int(h * 6)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    return [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]


def _random_texture(gen, low_texture_p: float) -> list[float]:
    kind = 4 if _u(gen) < low_texture_p else int(torch.randint(0, N_TEXTURES, (1,), generator=gen))
    a = _random_colour(gen)
    if kind == 4:  # low texture: B is A slightly perturbed
        b = [min(1.0, max(0.0, x + _u(gen, -0.08, 0.08))) for x in a]
    else:
        b = _random_colour(gen)
    freq = math.exp(_u(gen, math.log(3.0), math.log(30.0)))
    spec = _u(gen, 0.05, 0.4) if _u(gen) < 0.3 else 0.0
    return [kind, freq, *a, *b, float(torch.randint(0, 2**20, (1,), generator=gen)), _u(gen, 0.5, 1.0), spec, _u(gen, 10, 60)]


def random_scene(seed: int, device="cpu", dtype=torch.float32) -> Scene:
    """A random scene, a pure function of seed."""
    gen = torch.Generator().manual_seed(int(seed))
    kinds, centers, rots, sizes, bumps, texs = [], [], [], [], [], []
    has_ground = _u(gen) < 0.75
    n_obj = int(torch.randint(3, 9, (1,), generator=gen))
    low_tex_p = 0.1
    for _ in range(n_obj):
        k = int(torch.multinomial(torch.tensor([0.22, 0.26, 0.2, 0.16, 0.16]), 1, generator=gen))
        scale = math.exp(_u(gen, math.log(0.15), math.log(0.6)))
        if k == SPHERE:
            sz = [scale, 0, 0, 0]
            ext = scale
        elif k == BOX:
            e = [scale * _u(gen, 0.3, 1.0) for _ in range(3)]
            sz = [*e, min(e) * _u(gen, 0.0, 0.5) ** 2]
            ext = max(e)
        elif k == CAPSULE:
            r = scale * _u(gen, 0.08, 0.5) if _u(gen) < 0.5 else _u(gen, 0.015, 0.05)  # thin rods
            sz = [r, scale * _u(gen, 0.5, 2.0), 0, 0]
            ext = sz[1] + r
        elif k == CYLINDER:
            sz = [scale * _u(gen, 0.3, 1.0), scale * _u(gen, 0.2, 1.2), 0, 0]
            ext = max(sz[0], sz[1])
        else:
            R = scale
            sz = [R, R * _u(gen, 0.12, 0.45), 0, 0]
            ext = R + sz[1]
        rad = math.sqrt(_u(gen)) * 0.9
        ang = _u(gen, 0, 2 * math.pi)
        z = ext * _u(gen, 0.3, 1.0) if has_ground and _u(gen) < 0.8 else _u(gen, -0.3, 0.8)
        kinds.append(k)
        centers.append([rad * math.cos(ang), rad * math.sin(ang), z])
        rots.append(random_rotation(gen)[0] if _u(gen) < 0.7 else torch.eye(3, dtype=torch.float64))
        sizes.append(sz)
        if _u(gen) < 0.4:
            f = _u(gen, 8.0, 30.0, 3)
            amp = min(0.3 / float(f.max()), _u(gen, 0.002, 0.02), 0.15 * min(x for x in sz if x > 0))
            bumps.append([amp, *f.tolist(), *_u(gen, 0, 2 * math.pi, 3).tolist()])
        else:
            bumps.append([0.0] * 7)
        texs.append(_random_texture(gen, low_tex_p))
    if has_ground:
        kinds.append(GROUND)
        centers.append([0.0, 0.0, _u(gen, -0.05, 0.05)])
        rots.append(torch.eye(3, dtype=torch.float64))
        hf = _u(gen) < 0.4
        sizes.append([_u(gen, 0.02, 0.08) if hf else 0.0, _u(gen, 1.5, 4.0), 0, 0])
        bumps.append([0.0] * 7)
        texs.append(_random_texture(gen, 0.15))
    return Scene(
        kind=torch.tensor(kinds, dtype=torch.long, device=device),
        center=torch.tensor(centers, dtype=dtype, device=device),
        rot=torch.stack(rots).to(device, dtype),
        size=torch.tensor(sizes, dtype=dtype, device=device),
        bump=torch.tensor(bumps, dtype=dtype, device=device),
        tex=torch.tensor(texs, dtype=dtype, device=device),
        seed=int(seed),
    )


# ---------------------------------------------------------------------------------------------
# Cameras


@dataclass
class Rig:
    """V pinhole cameras (OpenCV convention, see camera.py) sharing one image size."""

    K: torch.Tensor
    """(V, 3, 3) intrinsics (float64)."""
    R: torch.Tensor
    """(V, 3, 3) world-to-camera rotations (float64)."""
    t: torch.Tensor
    """(V, 3) world-to-camera translations (float64)."""
    width: int
    height: int
    name: str = ""
    """Which kind of rig: ring, hemisphere, dtu_arcs or sparse."""

    def __len__(self):
        return self.K.shape[0]

    @property
    def centers(self) -> torch.Tensor:
        """(V, 3) camera centres C = -Rᵀ t."""
        return -torch.einsum("vji,vj->vi", self.R, self.t)


def look_at(eye: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """eye, target: (V, 3) float64 → R (V, 3, 3), t (V, 3) with +z looking at target, image
    up (−y) towards world +z."""
    f = target - eye
    f = f / f.norm(dim=1, keepdim=True)
    up = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand_as(f)
    right = torch.cross(f, up, dim=1)
    bad = right.norm(dim=1) < 1e-6
    right[bad] = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    right = right / right.norm(dim=1, keepdim=True)
    down = torch.cross(f, right, dim=1)
    R = torch.stack([right, down, f], 1)
    t = -torch.einsum("vij,vj->vi", R, eye)
    return R, t


def _sph(az, el, r):
    return torch.stack([r * torch.cos(el) * torch.cos(az), r * torch.cos(el) * torch.sin(az), r * torch.sin(el)], -1)


def random_rig(seed: int, max_views: int = 10, sizes=((128, 128), (160, 160), (192, 144), (160, 120))) -> Rig:
    """A random capture rig around the origin; at most max_views of its cameras are kept
    (a random subset, so a 49-view DTU-like arc keeps its baselines but renders quickly)."""
    gen = torch.Generator().manual_seed(int(seed) * 7919 + 17)
    W, H = sizes[int(torch.randint(0, len(sizes), (1,), generator=gen))]
    fov = math.radians(_u(gen, 30.0, 60.0))
    f = W / 2 / math.tan(fov / 2)
    dist = 1.25 / math.tan(fov / 2) * _u(gen, 0.75, 1.3)
    kind = ["ring", "hemisphere", "dtu_arcs", "sparse"][int(torch.multinomial(torch.tensor([0.3, 0.25, 0.3, 0.15]), 1, generator=gen))]
    az0 = _u(gen, 0, 2 * math.pi)
    if kind == "ring":
        n = int(torch.randint(12, 40, (1,), generator=gen))
        az = az0 + torch.arange(n, dtype=torch.float64) * (2 * math.pi / n)
        el = torch.full((n,), math.radians(_u(gen, 12, 50)), dtype=torch.float64)
    elif kind == "hemisphere":
        n = int(torch.randint(20, 60, (1,), generator=gen))
        i = torch.arange(n, dtype=torch.float64) + 0.5
        el = torch.asin(math.sin(math.radians(8)) + (1 - math.sin(math.radians(8))) * i / n * 0.95)
        az = az0 + i * math.pi * (3 - math.sqrt(5))
    elif kind == "dtu_arcs":
        rows = [(math.radians(e), m) for e, m in ((20, 11), (30, 10), (40, 10), (50, 9), (60, 9))]
        span = math.radians(_u(gen, 80, 120))
        az_l, el_l = [], []
        for e, m in rows:
            az_l.append(az0 + torch.linspace(-span / 2, span / 2, m, dtype=torch.float64))
            el_l.append(torch.full((m,), e, dtype=torch.float64))
        az, el = torch.cat(az_l), torch.cat(el_l)
    else:
        n = int(torch.randint(5, 11, (1,), generator=gen))
        az = az0 + _u(gen, 0, 2 * math.pi, n)
        el = torch.asin(_u(gen, math.sin(math.radians(10)), math.sin(math.radians(70)), n))
    r = dist * _u(gen, 0.95, 1.05, len(az))
    eye = _sph(az, el, r)
    target = (_u(gen, -0.25, 0.25, (len(az), 3)) * torch.tensor([1.0, 1.0, 0.4], dtype=torch.float64)) + torch.tensor([0, 0, 0.15], dtype=torch.float64)
    keep = torch.randperm(len(az), generator=gen)[:max_views].sort().values
    R, t = look_at(eye[keep], target[keep])
    V = len(keep)
    K = torch.tensor([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]], dtype=torch.float64).expand(V, 3, 3).clone()
    K[:, 0, 0] *= _u(gen, 0.97, 1.03, V)  # per-view focal jitter (zoom variations)
    K[:, 1, 1] = K[:, 0, 0]
    return Rig(K, R, t, W, H, kind)


