"""Training configuration: one dataclass, read from / written to JSON.

Choices (see docs/MODEL_CARD.md for the run that produced the shipped weights):
- pos_weight 0.96: the authors' fixed class balance (positives weigh 0.96, empty voxels
  0.04). Surface voxels are ~3–5 % of a 32³ cube, so this is close to the paper's
  α = mean fraction of empty voxels, and it does not jitter from batch to batch.
- n_pairs 2 on a CPU: the paper averages N_v^train = 6 pairs before the loss, but every pair
  is a full forward and backward pass. With ~2 CPU cores, 2 pairs per cube sees 3× more
  distinct cubes per hour while still teaching the network that its outputs are fused over
  pairs (and one occluded pair does not have to carry a voxel alone). Use 6 on a GPU.
- width 0.5 on a CPU: a probe found half width learning as well per
  sample at 2.8× the speed. 1.0 is the paper's network.
- SGD with Nesterov momentum 0.9, L2 1e-4 (the paper), linear warm-up then cosine decay.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields

from .samples import SampleConfig
from ..run_config import Params


@dataclass
class TrainConfig:
    """Everything a training run needs; stored in every checkpoint."""

    width: float = 0.5
    """SurfaceNet width multiplier (1.0 = paper)."""
    l5_channels: int | None = None
    """Channels of l5 (None: the width's own); 24 trains a network shaped like the shipped
    file, whose l5 was distilled to 24, so that it can be fine-tuned as it is."""
    batch: int = 4
    """Cubes per step (each with n_pairs view pairs, so batch·n_pairs network inputs)."""
    steps: int = 20000
    """Total optimiser steps (the cosine schedule ends here)."""
    lr: float = 0.05
    """Peak learning rate."""
    lr_min_ratio: float = 0.05
    """Final learning rate as a fraction of lr."""
    lr_hours: float = 0.0
    """> 0: run the cosine schedule over this many training hours instead of `steps`, and
    stop when they are spent (steps is then only a cap)."""
    lr_start_hours: float = 0.0
    """With lr_hours: the training hours at which the cosine starts (from lr). A resumed run
    that sets it to the hours already spent gets a whole cosine of its own (a warm restart
    from the peak) however short it is, e.g. a few minutes on a GPU."""
    warmup: int = 100
    """Linear warm-up steps."""
    momentum: float = 0.9
    """Nesterov momentum."""
    weight_decay: float = 1e-4
    """L2 penalty."""
    optimizer: str = "sgd"
    """sgd (Nesterov) or adam."""
    pos_weight: float = 0.96
    """Class balance α: weight of surface voxels; empty voxels weigh 1 − α."""
    seed: int = 0
    """Training scenes are seeds seed·10⁷ + rank·10⁶ + i; validation scenes 10⁹ + i."""
    pool: int = 4
    """Rendered scenes held at once; batches draw cubes from all of them."""
    refresh: int = 8
    """Steps between replacing the oldest scene of the pool by a new one."""
    val_cubes: int = 48
    """Fixed held-out validation cubes."""
    val_pairs: int = 3
    """View pairs fused per validation cube."""
    val_every: int = 100
    """Steps between validations."""
    ckpt_minutes: float = 3.0
    """Minutes between checkpoints (also written after every validation)."""
    log_every: int = 10
    """Steps between progress lines."""
    tau: float = Params.tau
    """Probability threshold of the validation metrics (the reconstruction's default τ)."""
    blender_data: str = ""
    """Folder of Blender/Cycles training scenes (datagen/render_dataset.py); "" = none."""
    blender_mix: float = 0.0
    """Fraction of the training cubes drawn from blender_data (each cube of a batch is a
    Blender cube with this probability; 0 = torch renderer only, 1 = Blender only)."""
    blender_held_out: int = 10
    """Every n-th Blender scene (by the number in its folder's name, scene_NNNNNN with
    NNNNNN % n == n − 1) is held out: never a training scene. When blender_mix > 0 and some
    are rendered, the validation cubes come from them instead of the renderer's, so the
    trainer's metrics and best.pt speak of the users' domain. 0: none held out."""
    bn_frozen: bool = False
    """BatchNorm normalises with its running statistics and keeps them while the rest learns
    (a fine-tune: the few cubes of a batch from another domain then do not replace the
    statistics the network was trained with, whatever the learning rate)."""
    hard_per_step: int = 0
    """Hard examples (hard_cubes.py): cubes of the hard pool added to each step's fresh
    batch (0: none, the plain stream)."""
    hard_pool: int = 16
    """Highest-loss cubes the hard pool keeps (with hard_per_step > 0)."""
    sample: SampleConfig = field(default_factory=SampleConfig)
    """How cubes and view pairs are drawn."""

    def to_dict(self) -> dict:
        d = asdict(self)
        d["sample"]["image_sizes"] = [list(x) for x in self.sample.image_sizes]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        d = dict(d)
        sample = dict(d.pop("sample", {}))
        if "image_sizes" in sample:
            sample["image_sizes"] = tuple(tuple(x) for x in sample["image_sizes"])
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown training config keys: {sorted(unknown)}")
        sknown = {f.name for f in fields(SampleConfig)}
        if set(sample) - sknown:
            raise ValueError(f"unknown sample config keys: {sorted(set(sample) - sknown)}")
        cfg = cls(**d, sample=SampleConfig(**sample))
        if not 0.0 <= cfg.blender_mix <= 1.0:
            raise ValueError(f"blender_mix must be in [0, 1], not {cfg.blender_mix}")
        if cfg.hard_per_step < 0 or (cfg.hard_per_step > 0 and cfg.hard_pool < cfg.hard_per_step):
            raise ValueError(f"hard_per_step must be ≥ 0 and at most hard_pool, not {cfg.hard_per_step} "
                             f"(pool {cfg.hard_pool})")
        if cfg.blender_held_out < 0:
            raise ValueError(f"blender_held_out must be ≥ 0, not {cfg.blender_held_out}")
        if cfg.blender_mix > 0 and not cfg.blender_data:
            raise ValueError("blender_mix > 0 needs blender_data (a folder of datagen/render_dataset.py scenes)")
        return cfg

    @classmethod
    def load(cls, path: str) -> "TrainConfig":
        with open(path) as f:
            return cls.from_dict(json.load(f))
