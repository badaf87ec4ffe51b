"""The verification stage of a run: every candidate the τ slider can reach, checked in the
photos and stored in the result cache (ResultCache.voxel_verified … voxel_refined).

The candidates are the cache's core rows that some τ down to the cache's floor and some γ
from GAMMA_FLOOR up make points at the run's N_v (rows that only another N_v, or a γ below
GAMMA_FLOOR, makes points stay unverified and are kept as extracted). Each is checked at its
sub-voxel position against the run's own points (their z-buffers and normals: verify_points'
surface), in the job's photos at full resolution (held as one grey atlas: 4 bytes a pixel, not
counted in the run's memory budget). The threshold that turns the result into points is the
extraction's (extraction/verified.py), so the panel's sliders need no second run.
"""
from __future__ import annotations

import time

import numpy as np

from ..extraction.surface_extraction import Extractor
from ..io.result_cache import ResultCache
from ..run_config import Params
from .settings import VerificationSettings
from .verify import verify_points


#: The smallest γ whose points are verified. Below it ray pooling keeps most of the band a
#: cube's pairs see (on a facade of the dev half 2.5× the candidates at γ 0.2), and the
#: stage's time follows the candidates.
GAMMA_FLOOR = 0.2


def candidate_rows(ex: Extractor, nv: int) -> np.ndarray:
    """The rows the stage checks: the points of τ = the cache's floor, γ = GAMMA_FLOOR."""
    c = ex.cache
    if c.verified:
        raise ValueError("the cache is verified already")
    return ex.surface_rows(Params(tau=c.floor, gamma=GAMMA_FLOOR, nv=nv))[0]


def verify_cache(cache: ResultCache, surface_points: np.ndarray, cameras, images, nv: int, subvoxel: bool = True,
                 settings: VerificationSettings = VerificationSettings(), device: str = "cpu",
                 progress=None, log=None, cancel=None) -> dict:
    """Verify the cache's candidates (candidate_rows) against surface_points (the run's points
    at its parameters) in the photos (images: one per camera, at the camera's full size, as
    verify_points takes them), and store the outcome in the cache. Returns what the report
    says of it."""
    t0 = time.perf_counter()
    log = log or (lambda m: None)
    ex = Extractor(cache)
    rows = candidate_rows(ex, nv)
    index = cache.voxel_coords[rows].astype(np.float64)
    if subvoxel:
        index += ex.subvoxel_offsets(nv, rows)
    world = cache.origin[None, :] + index * cache.voxel_size
    v = verify_points(world, cameras, images, cache.voxel_size, settings, device=device, surface=surface_points,
                      progress=progress, cancel=cancel)
    M = cache.n_voxels
    moved = v.moved.cpu().numpy()
    score = np.where(moved, v.peak_score.cpu().numpy(), v.score.cpu().numpy())
    refined = (v.positions.cpu().double().numpy() - cache.origin[None, :]) / cache.voxel_size - cache.voxel_coords[rows]
    full = {
        "voxel_verified": np.zeros(M, bool),
        "voxel_views": np.zeros(M, np.uint8),
        "voxel_frames": np.zeros(M, np.uint8),
        "voxel_ncc": np.full(M, -1.0, np.float16),
        "voxel_textured": np.zeros(M, bool),
        "voxel_moved": np.zeros(M, bool),
        "voxel_refined": np.zeros((M, 3), np.float16),
    }
    full["voxel_verified"][rows] = True
    full["voxel_views"][rows] = np.minimum(v.view_count.cpu().numpy(), 255)
    full["voxel_frames"][rows] = np.minimum(v.frame_count.cpu().numpy(), 255)
    full["voxel_ncc"][rows] = score
    full["voxel_textured"][rows] = v.texture.cpu().numpy() >= settings.texture_min
    full["voxel_moved"][rows] = moved
    full["voxel_refined"][rows] = np.where(moved[:, None], refined, 0.0)
    cache.set_verification(**full)
    seconds = time.perf_counter() - t0
    report = {"candidates": int(len(rows)), "moved": int(moved.sum()),
              "unseen": int((full["voxel_views"][rows] == 0).sum()),
              "untextured": int((~full["voxel_textured"][rows]).sum()), "seconds": round(seconds, 3)}
    log(f"verification: {len(rows):,} candidates checked in the photos in {seconds:.1f} s, "
        f"{report['moved']:,} moved, {report['unseen']:,} seen by no view")
    return report
