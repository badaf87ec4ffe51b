"""Learned view-pair weighting (paper sec. 4.1, eq. 4–5): for each cube, every candidate view
pair (i, j) gets a score r(θ, d, e_i, e_j) from a small network, a softmax over the cube's
candidates turns the scores into weights w, and the N_v pairs of highest weight are fused by
the weighted mean p_x = Σ w p_x^(i,j) / Σ w.

- θ: angle between the rays from the two camera centres to the cube centre (radians);
  e_i, e_j: the views' patch embeddings (embedding.py); d = |e_i − e_j|.
- r: 100 sigmoid hidden units, one linear output (the paper's); made symmetric in the two
  views by averaging r(θ, d, e_i, e_j) and r(θ, d, e_j, e_i).
- Candidates: the pairs the geometric rule (geometric.py) would consider at all: both
  views see at least `min_coverage` of the cube, θ within [min_angle, max_angle], among at
  most `max_learned_views` views per cube spread over its directions (geometric.spread_views:
  the embeddings are the expensive part, and 16 well-spread views of 49 still leave
  pairs near every useful angle). The
  learned weights only reorder and weigh them, and each view appears in at most
  `max_pairs_per_view` of a cube's chosen pairs, as with the geometric rule.

planner.py puts these weights, the embedding and early rejection together for the cubes of
a job.

Backend only (torch).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn as nn

from .geometric import PairRule, greedy_pairs


@dataclass(frozen=True)
class PairWeightConfig:
    dim: int = 128
    """Embedding dimension."""
    hidden: int = 100
    """Sigmoid hidden units."""
    temperature: float = 1.0
    """Softmax temperature of the fusion weights. r is trained at 1; the temperature is
    chosen afterwards on held-out cubes (view_pairs_training.calibrate_temperature). Above
    1 the weights are flatter: the ranking of the pairs is the same, but one confident pair
    no longer outvotes the others, which on held-out cubes fuses better (fewer surfaces
    that a single pair puts in free space)."""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PairWeightConfig":
        return cls(**d)


class PairWeightNet(nn.Module):
    """r(θ, d, e_i, e_j) → a scalar score (before the cube's softmax)."""

    def __init__(self, config: PairWeightConfig = PairWeightConfig()):
        super().__init__()
        self.config = config
        self.hidden = nn.Linear(2 + 2 * config.dim, config.hidden)
        self.out = nn.Linear(config.hidden, 1)

    def forward(self, theta: torch.Tensor, d: torch.Tensor, ei: torch.Tensor, ej: torch.Tensor) -> torch.Tensor:
        """theta, d: (...,); ei, ej: (..., dim) → (...,), symmetric in (ei, ej)."""
        D = self.config.dim
        W = self.hidden.weight  # (H, 2 + 2D)
        base = theta[..., None] * W[:, 0] + d[..., None] * W[:, 1] + self.hidden.bias
        a_i, b_i = ei @ W[:, 2 : 2 + D].T, ei @ W[:, 2 + D :].T
        a_j, b_j = ej @ W[:, 2 : 2 + D].T, ej @ W[:, 2 + D :].T
        h1 = torch.sigmoid(base + a_i + b_j)
        h2 = torch.sigmoid(base + a_j + b_i)
        return (self.out(h1) + self.out(h2))[..., 0] / 2


def cube_softmax(scores: torch.Tensor, candidate: torch.Tensor, temperature: float = 1.0) -> torch.Tensor:
    """scores, candidate: (C, Q) → (C, Q) softmax of scores / temperature over each cube's
    candidates (0 elsewhere; a cube without candidates gets all zeros)."""
    s = (scores / temperature).masked_fill(~candidate, float("-inf"))
    w = torch.softmax(s, dim=1)
    return torch.nan_to_num(w, nan=0.0) * candidate


def pair_scores(net: PairWeightNet, emb: torch.Tensor, theta: torch.Tensor, d: torch.Tensor,
                candidate: torch.Tensor, iu: torch.Tensor, ju: torch.Tensor, chunk: int = 65536) -> torch.Tensor:
    """r for every candidate pair of every cube.

    emb: (C, V, dim); theta, d: (C, Q) per pair q = (iu[q], ju[q]); candidate: (C, Q) bool.
    Returns (C, Q) scores (−inf where not a candidate)."""
    C, Q = candidate.shape
    out = torch.full((C, Q), float("-inf"), device=emb.device)
    cc, qq = candidate.nonzero(as_tuple=True)
    with torch.no_grad():
        for a in range(0, len(cc), chunk):
            c, q = cc[a : a + chunk], qq[a : a + chunk]
            out[c, q] = net(theta[c, q], d[c, q], emb[c, iu[q]], emb[c, ju[q]])
    return out


def top_pairs(weights: np.ndarray, candidate: np.ndarray, iu: np.ndarray, ju: np.ndarray, nv: int, V: int,
              max_pairs_per_view: int):
    """Greedy choice of up to nv pairs per cube in decreasing weight, each view in at most
    max_pairs_per_view chosen pairs. weights, candidate: (C, Q) → pairs (C, nv, 2) int16
    (−1 padding) and their weights (C, nv) float32."""
    values = np.where(candidate, weights, -1.0)
    pairs, out_w = greedy_pairs(values, candidate, iu, ju, nv, V, max_pairs_per_view)
    return pairs, out_w



def candidate_pairs(coverage: torch.Tensor, angles: torch.Tensor, rule: PairRule, usable: torch.Tensor | None = None):
    """coverage: (C, V); angles: (C, V, V) degrees; usable: (C, V) bool views that may pair
    (default: coverage ≥ min_coverage) → candidate (C, Q) bool, θ (C, Q) radians and the
    pair index iu, ju (Q,) of the upper triangle."""
    V = coverage.shape[1]
    iu, ju = torch.triu_indices(V, V, 1, device=coverage.device)
    if usable is None:
        usable = coverage >= rule.min_coverage
    ang = angles[:, iu, ju]
    cand = usable[:, iu] & usable[:, ju] & (ang >= rule.min_angle) & (ang <= rule.max_angle)
    return cand, torch.deg2rad(ang).float(), iu, ju


def pair_distances(emb: torch.Tensor, iu: torch.Tensor, ju: torch.Tensor) -> torch.Tensor:
    """emb: (C, V, D) embeddings; iu, ju: (Q,) the views of each pair → (C, Q) float32
    distances |e_i − e_j|, from each cube's (V, V) Gram matrix in float64: the same values as
    gathering both embeddings of every pair (to a float32 rounding) without the two (C, Q, D)
    temporaries, 15× faster on 49 views."""
    e = emb.double()
    gram = e @ e.transpose(1, 2)
    sq = gram.diagonal(dim1=1, dim2=2)
    return (sq[:, iu] + sq[:, ju] - 2 * gram[:, iu, ju]).clamp_min(0).sqrt().float()
