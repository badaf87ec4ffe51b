"""The triplet embedding e(·) of paper sec. 4.1: a 64×64 patch around the projection of a
cube's centre in one view → a 128-D, L2-normalised vector; the distance d of two views'
embeddings says whether the two views see the same thing at the cube's centre.

Patch: a square centred on the projected cube centre whose side is the projected length of
the cube's edge (s · voxel · f / depth, times `PatchConfig.scale`), resampled to 64×64. On
DTU (s = 32, 0.4 mm voxels) that square is about 64 pixels, the paper's fixed patch; making
it relative keeps its meaning at any image resolution and voxel size. Large squares sample
an image pyramid (2× box filtered levels), so they do not alias. Each patch is normalised
(mean colour of its in-image pixels subtracted, divided by its contrast, at least
`min_contrast`), carries a fourth channel that is 1 inside the image and 0 outside, and
pixels outside the image are 0.

The file that holds e with r and the rejection model: models.py.

Backend only (torch).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F


@dataclass(frozen=True)
class PatchConfig:
    """How a patch is cut around a cube centre's projection."""

    size: int = 64
    """Patch side in samples (the paper's 64)."""
    scale: float = 1.0
    """Patch side as a multiple of the projected cube edge."""
    min_contrast: float = 0.05
    """Floor of the contrast a patch is divided by (colour units 0..1), so that the noise of
    a uniform patch is not blown up."""


@dataclass(frozen=True)
class EmbeddingConfig:
    """Shape of the embedding network."""

    channels: tuple = (16, 32, 48, 64)
    """Channels of the four stride-2 convolutions (64 → 32 → 16 → 8 → 4)."""
    dim: int = 128
    """Embedding dimension."""
    patch: PatchConfig = PatchConfig()

    def to_dict(self) -> dict:
        d = asdict(self)
        d["channels"] = list(self.channels)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "EmbeddingConfig":
        d = dict(d)
        patch = PatchConfig(**d.pop("patch", {}))
        return cls(channels=tuple(d.pop("channels", cls.channels)), patch=patch, **d)


class ViewEmbedding(nn.Module):
    """e(·): (N, 4, 64, 64) normalised patches (RGB + in-image mask) → (N, dim) unit vectors.

    Four 3×3 stride-2 convolutions (the first 5×5) with BatchNorm and ReLU, then a linear
    layer over the 4×4 map (not a global pool: where things are in the patch is the point)."""

    def __init__(self, config: EmbeddingConfig = EmbeddingConfig()):
        super().__init__()
        self.config = config
        layers, c_in = [], 4
        for i, c in enumerate(config.channels):
            k = 5 if i == 0 else 3
            layers += [nn.Conv2d(c_in, c, k, 2, k // 2, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True)]
            c_in = c
        self.features = nn.Sequential(*layers)
        side = config.patch.size // 2 ** len(config.channels)
        self.head = nn.Linear(c_in * side * side, config.dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.head(self.features(x).flatten(1)), dim=1)


# ---------------------------------------------------------------------------------------------
# Patches


class PatchSampler:
    """Cuts normalised patches out of a ViewStack (colored_voxel_cube.ViewStack), with an
    image pyramid per view built on first use."""

    def __init__(self, views, config: PatchConfig = PatchConfig(), max_levels: int = 6):
        self.views = views
        self.config = config
        self.max_levels = max_levels
        self._pyramids: dict[int, list[torch.Tensor]] = {}

    def _level(self, v: int, level: int) -> torch.Tensor:
        pyr = self._pyramids.setdefault(v, [self.views.images[v]])
        while len(pyr) <= level:
            prev = pyr[-1]
            if min(prev.shape[-2:]) < 8:
                break
            pyr.append(F.avg_pool2d(prev, 2, ceil_mode=True))
        return pyr[min(level, len(pyr) - 1)]

    def project(self, centers: torch.Tensor, view: torch.Tensor):
        """centers: (N, 3) world points; view: (N,) long → uv (N, 2) pixels, depth (N,),
        focal (N,) (fx of each view)."""
        vs = self.views
        dev = vs.device
        c = centers.to(dev, torch.float64)
        view = torch.as_tensor(view, device=dev, dtype=torch.long)
        x = torch.einsum("nij,nj->ni", vs.R[view], c) + vs.t[view]
        z = x[:, 2]
        uvw = torch.einsum("nij,nj->ni", vs.K[view], x)
        uv = uvw[:, :2] / z.clamp_min(1e-12)[:, None]
        return uv, z, vs.K[view, 0, 0]

    def patches(self, centers: torch.Tensor, view: torch.Tensor, edge: torch.Tensor | float,
                shift: torch.Tensor | None = None, angle: torch.Tensor | None = None,
                scale: torch.Tensor | None = None, augment=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Patches of N (point, view) samples.

        centers: (N, 3) world points (cube centres); view: (N,) long; edge: (N,) or scalar
        world length of the cube's edge (s · voxel). Training only: shift (N, 2) offset of the
        patch centre in patch sides, angle (N,) rotation (radians), scale (N,) factor on the
        side, augment(raw (N, 3, P, P)) → raw, applied before normalisation.
        Returns x (N, 4, P, P) float32 and in_front (N,) bool (the point is in front of the
        camera and projects inside the image).
        """
        cfg = self.config
        P = cfg.size
        dev = self.views.device
        N = len(view)
        view = torch.as_tensor(view, dtype=torch.long)
        uv, z, f = self.project(centers, view)
        edge = torch.as_tensor(edge, dtype=torch.float64, device=dev).expand(N)
        side = (edge * f / z.clamp_min(1e-9) * cfg.scale).float()
        if scale is not None:
            side = side * scale.to(dev)
        uv = uv.float()
        if shift is not None:
            uv = uv + shift.to(dev).float() * side[:, None]
        sizes = self.views.sizes.to(dev)[view.to(dev)].float()  # (N, 2) W, H
        in_front = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= sizes[:, 0]) & (uv[:, 1] >= 0) & (uv[:, 1] <= sizes[:, 1])
        lin = (torch.arange(P, device=dev, dtype=torch.float32) + 0.5) / P - 0.5  # (P,) in (-1/2, 1/2)
        gy, gx = torch.meshgrid(lin, lin, indexing="ij")
        offs = torch.stack([gx, gy], -1).view(1, P * P, 2)
        if angle is not None:
            a = angle.to(dev).float()
            cos, sin = torch.cos(a), torch.sin(a)
            rot = torch.stack([torch.stack([cos, -sin], -1), torch.stack([sin, cos], -1)], -2)  # (N, 2, 2)
            offs = torch.einsum("nij,npj->npi", rot, offs.expand(N, -1, -1))
        pix = uv[:, None, :] + offs * side[:, None, None]  # (N, P·P, 2)
        inside = (pix[..., 0] >= 0) & (pix[..., 0] <= sizes[:, None, 0]) & (pix[..., 1] >= 0) & (pix[..., 1] <= sizes[:, None, 1])
        inside &= (z > 0)[:, None]
        raw = torch.empty(N, 3, P * P, device=dev)  # every sample is written below (one key per sample)
        spacing = side / P  # image pixels per patch sample
        level = torch.floor(torch.log2(spacing.clamp_min(1.0))).long().clamp(0, self.max_levels - 1)
        keys = view.to(dev) * self.max_levels + level
        for key in torch.unique(keys).tolist():
            rows = (keys == key).nonzero().squeeze(1)
            v, lv = divmod(int(key), self.max_levels)
            img = self._level(v, lv)
            W, H = float(sizes[rows[0], 0]), float(sizes[rows[0], 1])
            # grid_sample (align_corners=False) maps ±1 to the outer edges of the image, which
            # is the [0, W] × [0, H] convention at every pyramid level.
            g = pix[rows] * torch.tensor([2 / W, 2 / H], device=dev) - 1
            g = torch.where(inside[rows, :, None], g, torch.zeros((), device=dev))
            col = F.grid_sample(img, g.view(1, 1, -1, 2), mode="bilinear", padding_mode="border", align_corners=False)
            raw[rows] = col.view(3, len(rows), P * P).permute(1, 0, 2)
        raw = raw.view(N, 3, P, P)
        mask = inside.view(N, 1, P, P).float()
        if augment is not None:
            raw = augment(raw)
        return normalise_patches(raw, mask, cfg.min_contrast), in_front


def normalise_patches(raw: torch.Tensor, mask: torch.Tensor, min_contrast: float) -> torch.Tensor:
    """raw: (N, 3, P, P) colours, mask: (N, 1, P, P) in-image → (N, 4, P, P): colours minus
    their in-image mean, divided by max(contrast, min_contrast), 0 outside; then the mask."""
    N, C, P, Q = raw.shape
    out = torch.empty(N, C + 1, P, Q, dtype=raw.dtype, device=raw.device)
    x = out[:, :C]  # written in place: these patches are the select stage's largest arrays
    cnt = mask.sum((1, 2, 3), keepdim=True).clamp_min(1)
    mean = torch.mul(raw, mask, out=x).sum((2, 3), keepdim=True) / cnt
    torch.sub(raw, mean, out=x).mul_(mask)
    std = torch.linalg.vector_norm(x, dim=(1, 2, 3), keepdim=True) / torch.sqrt(C * cnt)
    x.div_(std.clamp_min(min_contrast))
    out[:, C:] = mask
    return out


def patch_contrast(x: torch.Tensor, min_contrast: float) -> torch.Tensor:
    """x: (N, 4, P, P) normalised patches → (N,) RMS contrast of the raw colours.

    Exact below min_contrast (where normalise_patches divided by min_contrast); at or above
    it, min_contrast is returned (the patch was scaled to unit RMS, so more is not known)."""
    mask = x[:, 3:4]
    cnt = mask.sum((1, 2, 3)).clamp_min(1)
    rms = torch.sqrt((x[:, :3] ** 2).sum((1, 2, 3)) / (3 * cnt))
    return rms.clamp(max=1.0) * min_contrast


@torch.no_grad()
def embed(net: ViewEmbedding, x: torch.Tensor, batch: int = 1024) -> torch.Tensor:
    """x: (N, 4, P, P) patches → (N, dim) embeddings, in batches (eval mode)."""
    was = net.training
    net.eval()
    # channels_last lets oneDNN's convolutions run ~1.3× faster on the CPU, to ~1e-7.
    out = [net(x[a : a + batch].contiguous(memory_format=torch.channels_last)) for a in range(0, len(x), batch)]
    net.train(was)
    return torch.cat(out) if out else torch.zeros(0, net.config.dim, device=x.device)


def cube_view_embeddings(net: ViewEmbedding, views, centers: torch.Tensor, edge: float, usable: torch.Tensor,
                         chunk: int = 4096, sampler: PatchSampler | None = None):
    """Embeddings of every usable (cube, view).

    centers: (C, 3) world cube centres; edge: cube edge length (s · voxel); usable: (C, V)
    bool. Returns emb (C, V, dim) float32 (0 where not usable), in_front (C, V) bool and
    contrast (C, V) float32, each patch's raw RMS contrast up to the patch config's
    min_contrast (patch_contrast; 0 where not usable). sampler: a PatchSampler of these
    views and the net's patch config to reuse (its image pyramids cost about as much as
    embedding a thousand patches), else a new one.
    """
    sampler = sampler or PatchSampler(views, net.config.patch)
    C, V = usable.shape
    dev = views.device
    emb = torch.zeros(C, V, net.config.dim, device=dev)
    front = torch.zeros(C, V, dtype=torch.bool, device=dev)
    contrast = torch.zeros(C, V, device=dev)
    cc, vv = usable.nonzero(as_tuple=True)
    centers = torch.as_tensor(centers, dtype=torch.float64, device=dev)
    for a in range(0, len(cc), chunk):
        c, v = cc[a : a + chunk].to(dev), vv[a : a + chunk].to(dev)
        x, ok = sampler.patches(centers[c], v, edge)
        emb[c, v] = embed(net, x)
        front[c, v] = ok
        contrast[c, v] = patch_contrast(x, net.config.patch.min_contrast)
    return emb, front, contrast
