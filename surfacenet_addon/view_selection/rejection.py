"""Early rejection of empty cubes (paper sec. 5): before any colored voxel cube is built, a
logistic regression on the embedding distance d of each candidate view pair says whether the
two views see similar patches at the cube's centre, p = σ(a·d + b); a cube is skipped when
fewer than N_min of its candidate pairs have p ≥ 0.5 — or, for a cube with fewer than N_min
candidate pairs at all (at the edge of the views' fields), when not all of them do: such a
cube has too little evidence to be called empty by the count alone.

A surface point seen by both views looks alike in both (small d); in front of or behind the
surface the two views see different places (parallax), or one view is occluded, and d is
large. The model is fitted with a heavy weight on the positive class (see training/rejection_fit.fit_logistic), so
that the p = 0.5 boundary lies far into the negatives' side: rejection is meant to be
conservative, keeping every cube that holds surface and skipping most of the empty ones.

Two flat patches (a uniform sky, a studio backdrop, an overexposed wall) also look alike,
whatever lies in the cube: such a pair is no evidence of surface, so only pairs whose two
patches both have some contrast (`min_pair_contrast`) can keep a cube; a cube whose every
candidate pair has a flat patch is skipped ("rejected_flat"). The floor is about one grey
level: Blender's uniform world renders at ~0.001 RMS, while the faint textures of the
generated low-texture surfaces lose cubes from 0.01 up (docs/VIEW_PAIRS.md).

numpy and torch tensors both accepted; the model is two numbers, the cube rule's N_min and
the contrast floor.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


#: Default RMS contrast (colour units 0..1, ≈ 1.3 grey levels) a patch needs to be evidence.
MIN_PAIR_CONTRAST = 0.005


@dataclass
class RejectionModel:
    """p(similar | d) = σ(coef · d + bias), and the cube rule on top."""

    coef: float
    """Slope on d (negative: far embeddings are dissimilar)."""
    bias: float
    """Intercept."""
    n_min: int = 1
    """A cube needs at least this many candidate pairs with p ≥ 0.5."""
    pos_weight: float = 0.5
    """Weight of the similar class when the model was fitted (recorded, not used)."""
    min_pair_contrast: float = MIN_PAIR_CONTRAST
    """A pair counts as similar only if both its patches have at least this RMS contrast
    (at most the patches' min_contrast, up to which it is measured). Files written before
    it existed get this default: it depends on the images, not on anything fitted."""

    def probability(self, d):
        """d: array or tensor of distances → p(similar), same shape and type."""
        if isinstance(d, torch.Tensor):
            return torch.sigmoid(self.coef * d + self.bias)
        return 1.0 / (1.0 + np.exp(-(self.coef * np.asarray(d, dtype=np.float64) + self.bias)))

    @property
    def d_max(self) -> float:
        """The distance at which p = 0.5 (pairs closer than this count as similar)."""
        return -self.bias / self.coef if self.coef != 0 else float("inf")

    def to_dict(self) -> dict:
        return {"coef": float(self.coef), "bias": float(self.bias), "n_min": int(self.n_min), "pos_weight": float(self.pos_weight),
                "min_pair_contrast": float(self.min_pair_contrast)}

    @classmethod
    def from_dict(cls, d: dict) -> "RejectionModel":
        return cls(float(d["coef"]), float(d["bias"]), int(d.get("n_min", 1)), float(d.get("pos_weight", 0.5)),
                   float(d.get("min_pair_contrast", MIN_PAIR_CONTRAST)))


def similar_pairs(model: RejectionModel, d: torch.Tensor, candidate: torch.Tensor) -> torch.Tensor:
    """d: (C, Q) pair distances; candidate: (C, Q) bool → (C, Q) bool p ≥ 0.5 and candidate."""
    return candidate & (model.probability(d) >= 0.5)


def informative_pairs(contrast: torch.Tensor, iu: torch.Tensor, ju: torch.Tensor,
                      min_contrast: float = MIN_PAIR_CONTRAST) -> torch.Tensor:
    """contrast: (C, V) patch contrast (embedding.cube_view_embeddings); iu, ju: (Q,)
    the pairs' views → (C, Q) bool: both patches have at least min_contrast."""
    ok = contrast >= min_contrast
    return ok[:, iu] & ok[:, ju]


def reject_cubes(model: RejectionModel, d: torch.Tensor, candidate: torch.Tensor, n_min: int | None = None,
                 informative: torch.Tensor | None = None):
    """The cube rule.

    d: (C, Q) distance of each candidate pair (any value where candidate is False);
    candidate: (C, Q) bool; n_min: None for the model's; informative: (C, Q) bool
    (informative_pairs) or None (every pair is).
    Returns keep (C,) bool numpy and counts {"cubes_rejected", "rejected_dissimilar" (at
    least n_min candidate pairs, fewer than n_min similar), "rejected_few_pairs" (fewer than
    n_min candidate pairs, not all similar), "rejected_flat" (of the rejected, those where
    no candidate pair has contrast in both patches), "similar_pairs_median" (over kept cubes)}.
    """
    n_min = model.n_min if n_min is None else int(n_min)
    similar = similar_pairs(model, d, candidate)
    if informative is not None:
        similar = similar & informative
    sim = similar.sum(1)
    n_cand = candidate.sum(1)
    keep = (sim >= torch.clamp(n_cand, max=n_min)) & (n_cand > 0)
    few = (~keep) & (n_cand < n_min)
    flat = (~keep) & ~(candidate & informative).any(1) if informative is not None else torch.zeros_like(keep)
    counts = {
        "cubes_rejected": int((~keep).sum()),
        "rejected_dissimilar": int(((~keep) & ~few).sum()),
        "rejected_few_pairs": int(few.sum()),
        "rejected_flat": int(flat.sum()),
        "similar_pairs_median": float(sim[keep].float().median()) if bool(keep.any()) else 0.0,
    }
    return keep.cpu().numpy(), counts
