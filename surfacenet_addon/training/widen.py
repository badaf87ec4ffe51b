"""A wider SurfaceNet that starts as exactly a trained narrower one (a width experiment that
does not begin from scratch).

Every channel of the narrow network keeps its place (the side outputs' concatenation, which
l5 reads, is the one place where the narrow channels do not form a prefix) and its weights.
A new channel gets the wide network's fresh initialisation on its inputs and zero weight in
every convolution that reads it, so at the start nothing downstream of it changes and the
wide network gives the narrow one's probabilities; training then grows those zero weights.
New BatchNorm channels start as the identity (running mean 0, variance 1), which is harmless
because nothing reads them until the weights after them move.
"""
from __future__ import annotations

import torch
from torch import nn

from ..network.surfacenet import SurfaceNet

# The modules that read the four side outputs, concatenated (SurfaceNet.side_outputs).
_READS_SIDES = "l5.0."


def _in_index(name: str, narrow: SurfaceNet, wide: SurfaceNet, n_in: int) -> torch.Tensor:
    """Where the narrow module's n_in input channels sit among the wide module's inputs."""
    if name.startswith(_READS_SIDES):
        side_n, side_w = narrow.config.channels()["side"], wide.config.channels()["side"]
        return torch.cat([k * side_w + torch.arange(side_n) for k in range(4)])
    return torch.arange(n_in)


def widen(narrow: SurfaceNet, wide: SurfaceNet) -> SurfaceNet:
    """Copy `narrow` into `wide` (modified in place and returned) so that, in eval mode, both
    give the same output; `wide` must have at least the narrow channel count in every layer."""
    cn, cw = narrow.config.channels(), wide.config.channels()
    if any(cw[k] < cn[k] for k in cn):
        raise ValueError(f"cannot widen {cn} into the narrower {cw}")
    wide_modules = dict(wide.named_modules())
    with torch.no_grad():
        for name, mod in narrow.named_modules():
            if not isinstance(mod, (nn.Conv3d, nn.BatchNorm3d)):
                continue
            target = wide_modules[name]
            if isinstance(mod, nn.BatchNorm3d):
                idx = _in_index(name, narrow, wide, mod.num_features)
                for attr in ("weight", "bias", "running_mean", "running_var"):
                    getattr(target, attr)[idx] = getattr(mod, attr)
                target.num_batches_tracked.copy_(mod.num_batches_tracked)
                continue
            n_out, n_in = mod.weight.shape[:2]
            idx = _in_index(name, narrow, wide, n_in)
            w = target.weight
            w[:n_out] = 0  # an old channel reads nothing new ...
            w[:n_out, idx] = mod.weight  # ... and what it read before, as before
            target.bias[:n_out] = mod.bias
            # New output rows keep their fresh initialisation; every later module zeroes the
            # columns that read them (the loop above, one module on), so they change nothing.
    return wide
