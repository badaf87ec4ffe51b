"""A classical baseline with SurfaceNet's interface: photo-consistency of a CVC pair.

A voxel on the surface gets the same colour from both views; one off the surface usually
does not. The score exp(−‖c_i − c_j‖² / σ²) of the two mean-subtracted colours, smoothed
over a small neighbourhood (a single voxel's colour is noisy), is a per-voxel "probability"
that the rest of the pipeline (fusion, ray pooling, thresholds) treats like SurfaceNet's.
Used for comparisons only (`reconstruct --method photo-consistency`).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class PhotoConsistency(nn.Module):
    def __init__(self, sigma: float = 0.1, window: int = 3):
        super().__init__()
        self.sigma = sigma
        self.window = window

    def forward(self, x: torch.Tensor, logits: bool = False) -> torch.Tensor:
        """x: (B, 6, s, s, s) two mean-subtracted CVCs → (B, 1, s, s, s) in (0, 1)."""
        x = x.float()
        a, b = x[:, :3], x[:, 3:]
        seen = ((a != 0).any(1, keepdim=True) & (b != 0).any(1, keepdim=True)).float()
        d2 = ((a - b) ** 2).sum(1, keepdim=True)
        if self.window > 1:
            d2 = F.avg_pool3d(d2, self.window, stride=1, padding=self.window // 2, count_include_pad=False)
        p = torch.exp(-d2 / self.sigma**2) * seen
        p = p.clamp(1e-4, 1 - 1e-4)
        return torch.logit(p) if logits else p
