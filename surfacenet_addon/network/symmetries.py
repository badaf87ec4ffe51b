"""Test-time symmetry averaging: the network's probability averaged over turned copies of its input.

A cube pair's CVCs can be turned a quarter at a time about the network's z (the scene's up:
network_frame.py) and its two views swapped, and the surface is the same surface turned. The
network was trained on such copies (random grid rotations and a random view order,
training/samples.py), but it is not exactly invariant to them, so averaging the probabilities
of n copies, each turned back, gives an estimate with less of the network's own noise, at n
times the network's work. The turns about z keep the cube's centre, so the core the pipeline
keeps stays in place; turns that tip the up are left out (the network has a strong sense of up).

torch only.
"""
from __future__ import annotations

import torch
from torch import nn

#: The copies in the order they are added: (quarter turns about z, views swapped). The first
#: n are used; 2 pairs the identity with its opposite (a half turn, the views swapped).
TRANSFORMS = ((0, False), (2, True), (1, False), (3, True), (0, True), (2, False), (1, True), (3, False))
CHOICES = (1, 2, 4, 8)


class SymmetryAveraged(nn.Module):
    """model's probability (B, 1, s, s, s) averaged over the first n of TRANSFORMS of x (B, 6, s, s, s)."""

    def __init__(self, model: nn.Module, n: int):
        super().__init__()
        if n not in CHOICES:
            raise ValueError(f"symmetries must be one of {CHOICES}, got {n}")
        self.model, self.transforms = model, TRANSFORMS[:n]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        total = None
        for quarters, swap in self.transforms:
            xi = torch.cat([x[:, 3:], x[:, :3]], 1) if swap else x
            if quarters:
                xi = torch.rot90(xi, quarters, dims=(2, 3))
            p = self.model(xi)
            if quarters:
                p = torch.rot90(p, -quarters, dims=(2, 3))
            total = p.float() if total is None else total + p.float()
        return (total / len(self.transforms)).to(p.dtype)
