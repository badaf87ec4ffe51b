"""Hard examples: the training cubes the network fails on most, shown to it again.

Most cubes of a scene are easy (free space far from anything, plain walls); the network
fails on a few (a thin part, an occluder's edge, free space that looks photo-consistent). A
HardCubes pool keeps the `capacity` cubes of highest loss among those trained on lately;
each step adds `per_step` of them to the fresh batch, and a replayed cube goes back in with
its new loss until it has been replayed `max_replays` times. The fresh batches stay the
pure function of the step that train.py's resumable stream relies on; the pool is part of
the checkpoint.

Loss per cube: the balanced cross-entropy of train.balanced_bce over that cube's voxels
(a cube whose masked voxels are all empty still ranks by its false surface).
"""
from __future__ import annotations

import torch


def per_cube_loss(p: torch.Tensor, label: torch.Tensor, mask: torch.Tensor, pos_weight: float) -> torch.Tensor:
    """p, label, mask: (B, s, s, s) → (B,) balanced cross-entropy of each cube (no gradient)."""
    with torch.no_grad():
        p = p.detach().clamp(1e-6, 1 - 1e-6)
        y, m = label.float(), mask.float()
        w = (pos_weight * y + (1 - pos_weight) * (1 - y)) * m
        ll = -(y * torch.log(p) + (1 - y) * torch.log1p(-p))
        return (ll * w).flatten(1).sum(1) / w.flatten(1).sum(1).clamp_min(1e-12)


class HardCubes:
    """The highest-loss cubes trained on lately (x stored as float16)."""

    def __init__(self, capacity: int, per_step: int, max_replays: int = 2):
        self.capacity, self.per_step, self.max_replays = capacity, per_step, max_replays
        self.loss = torch.zeros(0)
        self.x = self.label = self.mask = None
        self.replays = torch.zeros(0, dtype=torch.long)

    def __len__(self) -> int:
        return len(self.loss)

    def take(self):
        """Up to per_step of the hardest cubes, removed from the pool → (x float32, label,
        mask, replays so far) or None when the pool is empty."""
        n = min(self.per_step, len(self))
        if n == 0:
            return None
        top = torch.topk(self.loss, n).indices
        rest = torch.ones(len(self), dtype=torch.bool)
        rest[top] = False
        out = (self.x[top].float(), self.label[top], self.mask[top], self.replays[top])
        self.loss, self.replays = self.loss[rest], self.replays[rest]
        self.x, self.label, self.mask = self.x[rest], self.label[rest], self.mask[rest]
        return out

    def offer(self, x, label, mask, loss, replays=None) -> None:
        """Cubes just trained on with their losses (B,); replays (B,): for cubes that came from
        take(), how often they had been replayed before (None: fresh cubes). A cube replayed
        max_replays times is dropped; the pool keeps the capacity highest losses."""
        replays = torch.zeros(len(loss), dtype=torch.long) if replays is None else replays + 1
        ok = replays < self.max_replays
        x, label, mask, loss, replays = x[ok].detach().half().cpu(), label[ok].cpu(), mask[ok].cpu(), loss[ok].cpu(), replays[ok]
        if self.x is None:
            self.x, self.label, self.mask = x[:0], label[:0], mask[:0]
        self.x, self.label, self.mask = torch.cat([self.x, x]), torch.cat([self.label, label]), torch.cat([self.mask, mask])
        self.loss, self.replays = torch.cat([self.loss, loss.float()]), torch.cat([self.replays, replays])
        if len(self) > self.capacity:
            keep = torch.topk(self.loss, self.capacity).indices
            self.loss, self.replays = self.loss[keep], self.replays[keep]
            self.x, self.label, self.mask = self.x[keep], self.label[keep], self.mask[keep]

    def state_dict(self) -> dict:
        return {"loss": self.loss, "replays": self.replays, "x": self.x, "label": self.label, "mask": self.mask}

    def load_state_dict(self, st: dict) -> None:
        self.loss, self.replays = st["loss"], st["replays"]
        self.x, self.label, self.mask = st["x"], st["label"], st["mask"]
