"""SurfaceNet, exactly as the paper's Table 1, at any cube size s and with a width multiplier.

Input: a pair of colored voxel cubes, (B, 6, s, s, s). Output: per-voxel surface probability
(B, 1, s, s, s). Every convolution is preceded by BatchNorm; l-layers are followed by ReLU,
side layers and y by a sigmoid. Layer names follow the paper (l1_1 = l_{1.1}, s1 = s_1).

Paper widths (width = 1): l1 32, l2 80, l3 160, l4 300 (dilation 2), side 16 each, l5 100:
8.85 M parameters.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class SurfaceNetConfig:
    """Network hyper-parameters; stored with the weights."""

    width: float = 1.0
    """Multiplier on every layer's channel count (0.5 = the lighter variant)."""
    l5_channels: int | None = None
    """Channels of the two l5 layers when not width × 100. l5 runs at full resolution and is
    about two thirds of the network's work, so a slimmer l5 (distilled from the full one,
    training/distill_l5.py) is the cheapest place to save time."""

    def channels(self) -> dict:
        def w(c):
            return max(4, int(round(c * self.width)))

        return {"l1": w(32), "l2": w(80), "l3": w(160), "l4": w(300), "side": w(16),
                "l5": self.l5_channels or w(100)}

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SurfaceNetConfig":
        l5 = d.get("l5_channels")
        return cls(width=float(d.get("width", 1.0)), l5_channels=int(l5) if l5 else None)


def _bn_conv(cin: int, cout: int, k: int, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.BatchNorm3d(cin),
        nn.Conv3d(cin, cout, k, padding=dilation * (k // 2), dilation=dilation),
    )


class _Group(nn.Sequential):
    """n BN → conv3 → ReLU layers."""

    def __init__(self, cin: int, cout: int, n: int, dilation: int = 1):
        layers = []
        for i in range(n):
            layers += [_bn_conv(cin if i == 0 else cout, cout, 3, dilation), nn.ReLU(inplace=True)]
        super().__init__(*layers)


class SurfaceNet(nn.Module):
    def __init__(self, config: SurfaceNetConfig = SurfaceNetConfig()):
        super().__init__()
        self.config = config
        c = config.channels()
        self.l1 = _Group(6, c["l1"], 3)
        self.l2 = _Group(c["l1"], c["l2"], 3)
        self.l3 = _Group(c["l2"], c["l3"], 3)
        self.l4 = _Group(c["l3"], c["l4"], 3, dilation=2)
        self.s1 = _bn_conv(c["l1"], c["side"], 1)
        self.s2 = _bn_conv(c["l2"], c["side"], 1)
        self.s3 = _bn_conv(c["l3"], c["side"], 1)
        self.s4 = _bn_conv(c["l4"], c["side"], 1)
        self.l5 = _Group(4 * c["side"], c["l5"], 2)
        self.y = _bn_conv(c["l5"], 1, 1)

    def forward(self, x: torch.Tensor, logits: bool = False) -> torch.Tensor:
        """x: (B, 6, s, s, s), s divisible by 4 → (B, 1, s, s, s) probabilities (or logits)."""
        out = self.y(self.l5(self.side_outputs(x)))
        return out if logits else torch.sigmoid(out)

    def side_outputs(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, 6, s, s, s) → the four side outputs at full resolution, (B, 4·side, s, s, s):
        what l5 reads."""
        size = x.shape[-3:]
        f1 = self.l1(x)
        f2 = self.l2(F.max_pool3d(f1, 2))
        f3 = self.l3(F.max_pool3d(f2, 2))
        f4 = self.l4(f3)

        def side(layer, f):
            out = layer(f)
            if out.shape[-3:] != size:
                out = F.interpolate(out, size=size, mode="trilinear", align_corners=False)
            return torch.sigmoid(out)

        return torch.cat([side(self.s1, f1), side(self.s2, f2), side(self.s3, f3), side(self.s4, f4)], 1)


def layer_shapes(model: SurfaceNet, s: int) -> dict:
    """Output shape (C, D, H, W) of each named layer group for an s³ input (for Table 1 checks)."""
    shapes = {}
    hooks = []
    for name in ("l1", "s1", "l2", "s2", "l3", "s3", "l4", "s4", "l5", "y"):
        mod = getattr(model, name)
        hooks.append(mod.register_forward_hook(lambda m, i, o, n=name: shapes.__setitem__(n, tuple(o.shape[1:]))))
    try:
        with torch.no_grad():
            was = model.training
            model.eval()
            model(torch.zeros(1, 6, s, s, s))
            model.train(was)
    finally:
        for h in hooks:
            h.remove()
    return shapes
