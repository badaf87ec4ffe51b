"""The learned parts of view selection as one loaded thing (ViewPairModels), and its file.

Weights (e, r and the logistic rejection model in one file, `weights/view_pairs.pt`):
`torch.save` of a plain dict {"format": "surfacenet-view-pairs", "version": 1, "embedding":
{"config", "state_dict"}, "pair_weight": {"config", "state_dict"}, "rejection": {...},
"meta": {...}}, fp16 tensors, read with `torch.load(weights_only=True)`; every failure is a
WeightsError with a readable message.

Backend only (torch).
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.nn as nn

from ..errors import WeightsError
from ..network.weights import read_weights_file
from .embedding import EmbeddingConfig, ViewEmbedding
from .rejection import RejectionModel
from .weighting import PairWeightConfig, PairWeightNet

FORMAT = "surfacenet-view-pairs"
VERSION = 1
SHIPPED_VIEW_PAIRS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "weights", "view_pairs.pt")


@dataclass
class ViewPairModels:
    """The three learned parts of view selection, as loaded from one weights file."""

    embedding: ViewEmbedding
    """e(·)."""
    pair_weight: object
    """r(θ, d, e_i, e_j) (weighting.PairWeightNet)."""
    rejection: object
    """The logistic model on d (rejection.RejectionModel)."""
    meta: dict
    """What the training recorded (data, figures)."""

    def to(self, device) -> "ViewPairModels":
        self.embedding.to(device)
        self.pair_weight.to(device)
        return self


def _state(module: nn.Module, half: bool) -> dict:
    return {k: (v.half() if half and v.is_floating_point() else v).detach().cpu().clone() for k, v in module.state_dict().items()}


def save_view_pair_weights(path: str, models: ViewPairModels, half: bool = True) -> None:
    """Write e, r and the logistic model to one file (atomic: temp file + rename)."""
    blob = {
        "format": FORMAT,
        "version": VERSION,
        "embedding": {"config": models.embedding.config.to_dict(), "state_dict": _state(models.embedding, half)},
        "pair_weight": {"config": models.pair_weight.config.to_dict(), "state_dict": _state(models.pair_weight, half)},
        "rejection": models.rejection.to_dict(),
        "meta": dict(models.meta),
    }
    tmp = path + ".tmp"
    torch.save(blob, tmp)
    os.replace(tmp, path)


def default_view_pair_weights() -> str | None:
    return SHIPPED_VIEW_PAIRS if os.path.exists(SHIPPED_VIEW_PAIRS) else None


def load_view_pair_weights(path: str | None = None, device="cpu") -> ViewPairModels:
    """Load e, r and the logistic model (eval mode). path None: the shipped file.

    Raises WeightsError for a missing, corrupt or mismatched file, never falls back to
    random weights (the caller decides whether to fall back to the geometric rule)."""
    if path is None:
        path = default_view_pair_weights()
        if path is None:
            raise WeightsError("no view-pair weights are shipped with this build (weights/view_pairs.pt)")
    blob = read_weights_file(path, FORMAT, VERSION, "view-pair weights",
                             "a view-pair weights file (e, r and the rejection model)")
    try:
        emb = ViewEmbedding(EmbeddingConfig.from_dict(blob["embedding"]["config"]))
        emb.load_state_dict(_float(blob["embedding"]["state_dict"]), strict=True)
        pw = PairWeightNet(PairWeightConfig.from_dict(blob["pair_weight"]["config"]))
        pw.load_state_dict(_float(blob["pair_weight"]["state_dict"]), strict=True)
        rej = RejectionModel.from_dict(blob["rejection"])
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise WeightsError(f"view-pair weights in {path} do not fit this build: {first}") from None
    models = ViewPairModels(emb.eval(), pw.eval(), rej, dict(blob.get("meta", {})))
    return models.to(device)


def _float(state: dict) -> dict:
    return {k: v.float() if v.is_floating_point() else v for k, v in state.items()}
