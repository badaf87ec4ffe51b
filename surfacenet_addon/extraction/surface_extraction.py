"""From a result cache and parameters (τ, γ, β, N_v) to surface points.

    fusion (fusion.py) → ray-pooling votes (ray_pooling.py) → threshold: τ, or τ_C per cube
    with β (adaptive_threshold.py) → the core voxels that pass become points, moved to
    sub-voxel positions unless params.subvoxel is off (subvoxel.py) → where the run verified
    them, the verification threshold keeps those the photos confirm, the moved ones at their
    refined positions (verified.py).

Only `voxel_core` rows become points, so each grid voxel is reported at most once; the
other rows still take part in ray pooling (within their cube) and in the adaptive
threshold (the overlaps). Points come in cache row order.

The add-on calls this while the user drags a slider, so `Extractor` keeps what each change
can reuse: the rays grouped for pooling and the cube overlaps once per cache, fused
probabilities, votes and sub-voxel offsets per N_v (a τ or γ change is then a comparison),
level counts per (N_v, γ), the adaptive result per (N_v, γ, β, iterations).
`extract_surface(cache, params)` is the one-shot form.

numpy only: Blender's Python imports this module too.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from . import adaptive_threshold as adaptive
from ..errors import InputError
from .fusion import fuse
from ..job import Params
from ..io.result_cache import ResultCache
from .subvoxel import centroid_offsets
from .verified import kept_rows, refined_index
from .ray_pooling import RayGroups, above, pooled_votes, ray_groups, vote_fraction, vote_passes


@dataclass
class SurfacePoints:
    """The extracted surface: one point per surface voxel."""

    points: np.ndarray
    """(N, 3) float64 world positions: origin + (voxel_coords + sub-voxel offset) · voxel_size."""
    colors: np.ndarray
    """(N, 3) uint8 voxel colours."""
    probs: np.ndarray
    """(N,) float32 fused probabilities."""
    rows: np.ndarray
    """(N,) int64 cache rows the points come from."""
    thresholds: np.ndarray | None = None
    """(C,) float64 per-cube τ_C when the adaptive threshold ran (β given), else None."""
    energies: np.ndarray | None = None
    """(iterations + 1,) float64 adaptive energy at the start and after each iteration, else None."""

    def __len__(self) -> int:
        return int(self.points.shape[0])


class _NvState:
    """What depends on N_v only."""

    def __init__(self, probs: np.ndarray):
        self.probs = probs
        self.fraction: np.ndarray | None = None  # vote fraction, computed on the first γ > 0
        self.passes: dict[float, np.ndarray] = {}
        self.counts: dict[float, np.ndarray] = {}
        self.adaptive: dict[tuple, adaptive.AdaptiveResult] = {}
        self.offsets: np.ndarray | None = None  # (M, 3) float16 sub-voxel offsets, see Extractor._offsets


class Extractor:
    """Repeated extraction from one cache, reusing intermediate arrays between calls.

    The cache must not change while an Extractor uses it (make a new Extractor instead).
    """

    #: How many N_v values keep their arrays (each holds a few bytes per candidate voxel).
    KEEP_NV = 2

    def __init__(self, cache: ResultCache, one_shot: bool = False):
        cache.validate()
        self.cache = cache
        # A live Extractor computes every row's sub-voxel offset once per N_v, so that a
        # later τ, γ or β change only indexes them; a one-shot extraction needs its rows' only.
        self._one_shot = one_shot
        # Slots of weight 0 (or padding) are neither fused nor counted as views.
        pairs = cache.cube_pairs.astype(np.int16, copy=True)
        pairs[~(cache.cube_pair_weights > 0)] = -1
        self._pairs = pairs
        self._states: OrderedDict[int, _NvState] = OrderedDict()
        self._overlaps: adaptive.Overlaps | None = None
        self._groups: RayGroups | None = None

    # -- cached stages -------------------------------------------------------------------
    def _state(self, nv: int) -> _NvState:
        st = self._states.get(nv)
        if st is None:
            c = self.cache
            st = _NvState(fuse(c.voxel_pair_probs, c.cube_pair_weights, nv, voxel_cube=c.voxel_cube))
            self._states[nv] = st
            while len(self._states) > self.KEEP_NV:
                self._states.popitem(last=False)
        else:
            self._states.move_to_end(nv)
        return st

    def _passes(self, st: _NvState, nv: int, gamma: float) -> np.ndarray:
        out = st.passes.get(gamma)
        if out is None:
            if gamma > 0 and st.fraction is None:
                votes, n_views = pooled_votes(st.probs, self.groups(), nv)
                st.fraction = vote_fraction(votes, n_views, self.cache.voxel_cube)
            out = vote_passes(st.fraction, gamma) if gamma > 0 else np.ones(len(st.probs), dtype=bool)
            if len(st.passes) >= 8:
                st.passes.clear()
            st.passes[gamma] = out
        return out

    def fused(self, nv: int) -> np.ndarray:
        """(M,) fused probabilities of every row for N_v (kept per N_v, see KEEP_NV)."""
        return self._state(int(nv)).probs

    def subvoxel_offsets(self, nv: int, rows: np.ndarray) -> np.ndarray:
        """(len(rows), 3) float32 sub-voxel offsets (voxels) of `rows` for N_v, as the points get them."""
        return self._offsets(self._state(int(nv)), np.asarray(rows))

    def groups(self) -> RayGroups:
        """The cache's rays, grouped for pooling (computed once per cache)."""
        if self._groups is None:
            self._groups = ray_groups(self.cache.voxel_cube, self.cache.voxel_rays, self._pairs)
        return self._groups

    def overlaps(self) -> adaptive.Overlaps:
        """Voxel pairs shared by face-neighbour cubes (computed once per cache)."""
        if self._overlaps is None:
            c = self.cache
            self._overlaps = adaptive.overlap_pairs(
                c.cube_origins, c.cube_size, c.cube_margin, c.voxel_coords, c.voxel_cube
            )
        return self._overlaps

    def _adaptive(self, st: _NvState, passes: np.ndarray, gamma: float, beta: float, iterations: int):
        counts = st.counts.get(gamma)
        if counts is None:
            if len(st.counts) >= 4:
                st.counts.clear()
            counts = st.counts[gamma] = adaptive.level_counts(st.probs, passes)
        key = (gamma, float(beta), int(iterations))
        res = st.adaptive.get(key)
        if res is None:
            res = adaptive.adaptive_levels(counts, self.overlaps(), float(beta), int(iterations))
            if len(st.adaptive) >= 16:
                st.adaptive.clear()
            st.adaptive[key] = res
        return res, counts

    def _offsets(self, st: _NvState, rows: np.ndarray) -> np.ndarray:
        """Sub-voxel offsets (voxels) of `rows`, rounded through float16 (6 B a row when kept),
        so that a one-shot and a live extraction give the same points."""
        c = self.cache
        if st.offsets is None:
            some = rows if self._one_shot else None
            off = centroid_offsets(c.voxel_coords, c.voxel_cube, c.cube_origins, c.cube_size, st.probs, some)
            off = off.astype(np.float16)
            if some is not None:
                return off.astype(np.float32)
            st.offsets = off
        return st.offsets[rows].astype(np.float32)

    # -- the public call -----------------------------------------------------------------
    def surface_rows(self, params: Params) -> tuple[np.ndarray, adaptive.AdaptiveResult | None]:
        """Cache rows that become points for `params`, and the adaptive result (or None); the
        verification threshold applies after τ (or τ_C) and γ, so it never changes β's levels."""
        params.validate()
        c = self.cache
        nv = int(params.nv)
        if nv > c.n_pairs:
            raise InputError(
                f"N_v = {nv} needs {nv} view pairs per cube but the result cache holds {c.n_pairs}: "
                f"reconstruct again with N_v = {nv}"
            )
        gamma = float(params.gamma)
        st = self._state(nv)
        passes = self._passes(st, nv, gamma)
        if params.beta is None:
            mask, res = c.voxel_core & passes & above(st.probs, params.tau), None
        else:
            res, counts = self._adaptive(st, passes, gamma, params.beta, params.adaptive_iterations)
            # counts > level is exactly p > τ_C and passes, as the energy saw it.
            mask = c.voxel_core & (counts > res.levels[c.voxel_cube])
        rows = np.flatnonzero(mask)
        return rows[kept_rows(c, rows, params.verify_min, params.verify_share)], res

    def extract(self, params: Params) -> SurfacePoints:
        """The surface points for `params`."""
        rows, res = self.surface_rows(params)
        c = self.cache
        st = self._states[int(params.nv)]
        idx = c.voxel_coords[rows].astype(np.float64)
        if params.subvoxel:
            idx += self._offsets(st, rows)
            # Candidates beyond the grid (in a cube's margin) may pull an edge voxel outwards:
            # points stay inside the volume, whose faces lie half a voxel past the outer centres.
            np.clip(idx, -0.5, c.grid_shape.astype(np.float64) - 0.5, out=idx)
            idx = refined_index(c, rows, idx)  # voxel centres (subvoxel off) stay voxel centres
        pts = c.origin[None, :] + idx * c.voxel_size
        return SurfacePoints(
            points=pts,
            colors=c.voxel_colors[rows],
            probs=st.probs[rows],
            rows=rows.astype(np.int64),
            thresholds=None if res is None else res.thresholds.copy(),
            energies=None if res is None else res.energies.copy(),
        )


def extract_surface(cache: ResultCache, params: Params) -> SurfacePoints:
    """Surface points of `cache` for `params` (τ, γ, β, N_v), in one call."""
    return Extractor(cache, one_shot=True).extract(params)
