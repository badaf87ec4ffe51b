"""The verification threshold: which of a verified cache's rows stay points, and where.

The verification stage (verification/stage.py) stores per candidate row how many views see
its point, its patch's NCC in the photos, whether the patch is textured and whether the point
moved to its photo-consistent depth. The rule, live with the τ slider:

    a verified row stays a point iff some view sees it, and at least verify_share of the views
    whose frame holds it see it (not hidden behind the run's own surface, facing them), and the
    photos cannot judge it (its patch is untextured, or fewer than the stage's
    min_source_views source views could score it: NCC −1), or it moved (its peak scored at least
    the stage's ncc_min), or its NCC is at least verify_min.

Where the photos cannot judge, the network's point stands: on the dev half, dropping the
unscorable textured points cost 0.05 recall for 0.06 precision (F 0.574 against 0.581), most on
the sparse rig and the room seen from inside, where few views frame a point at a useful angle.

Unverified rows (another N_v's, or a cache without verification) are kept as extracted. The
moved rows' refined positions apply with sub-voxel points (Params.subvoxel); without them every
point stays at its voxel's centre.

numpy only: Blender's Python imports this module too.
"""
from __future__ import annotations

import numpy as np

from ..io.result_cache import ResultCache


def kept_rows(cache: ResultCache, rows: np.ndarray, verify_min: float, verify_share: float = 0.0) -> np.ndarray:
    """(len(rows),) bool: the rows the verification thresholds keep (all of them where the
    cache has no verification)."""
    if not cache.verified:
        return np.ones(len(rows), bool)
    views = cache.voxel_views[rows]
    # views ≥ share · frames in float32 (uint8 counts, exact), at least one view
    seen = (views > 0) & (views.astype(np.float32) >= np.float32(verify_share) * cache.voxel_frames[rows])
    ncc = cache.voxel_ncc[rows]
    good = ~cache.voxel_textured[rows] | cache.voxel_moved[rows] | (ncc == -1) | (ncc >= np.float16(verify_min))
    return ~cache.voxel_verified[rows] | (seen & good)


def refined_index(cache: ResultCache, rows: np.ndarray, index: np.ndarray) -> np.ndarray:
    """index: (len(rows), 3) float64 grid positions of the rows' points (voxel units) →
    the same with the moved rows at their refined positions."""
    if not cache.verified:
        return index
    moved = cache.voxel_moved[rows] & cache.voxel_verified[rows]
    if moved.any():
        index = index.copy()
        index[moved] = cache.voxel_coords[rows[moved]] + cache.voxel_refined[rows[moved]].astype(np.float64)
    return index
