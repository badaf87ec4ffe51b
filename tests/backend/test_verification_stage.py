"""The verification stage as a run uses it: a cache's candidates checked in the photos, the
outcome stored in the cache (and through save and load), and the extraction's verification
threshold turning it into points."""
import functools

import numpy as np
import pytest

from surfacenet_addon.extraction.surface_extraction import Extractor, extract_surface
from surfacenet_addon.extraction.verified import kept_rows
from surfacenet_addon.io.result_cache import ResultCache, load_cache, save_cache
from surfacenet_addon.job import Params
from surfacenet_addon.verification.stage import GAMMA_FLOOR, candidate_rows, verify_cache

from test_verification_scene import one_thread  # noqa: F401 (a fixture)
from test_verification_scene import sphere_scene

pytestmark = pytest.mark.usefixtures("one_thread")

LOW = -1.3
#: Every candidate a point: τ below the rows' probability, no ray pooling.
ALL = Params(tau=0.5, gamma=0.0, nv=1)


def sphere_cache() -> tuple[ResultCache, np.ndarray]:
    """A one-cube cache over the sphere scene whose candidates are the voxels of a surface
    0.2–1.2 voxels outside the sphere (label 0) and of a stray shell 2–3 voxels in front of its
    +x side (label 1), all at probability 0.9; and the labels. The shell stays within 30° of
    the cameras' rings: nearer the poles its points are seen against the flat background,
    where NCC has nothing to judge (the low-texture rule keeps them; the backdrop test is
    what drops such points in a run)."""
    vs = sphere_scene().voxel_size
    n = int(np.ceil(2 * -LOW / vs)) + 1
    g = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    centres = LOW + g * vs
    r = (np.linalg.norm(centres, axis=1) - 1.0) / vs
    surface = np.abs(r - 0.7) < 0.5
    shell = (r >= 2.0) & (r <= 3.0) & (centres[:, 0] > 0.2) & (np.abs(centres[:, 2]) < 0.5)
    rows = surface | shell
    M = int(rows.sum())
    cache = ResultCache(
        voxel_size=vs, floor=0.46, origin=np.full(3, LOW), grid_shape=np.full(3, n), cube_size=n, cube_margin=0,
        cube_origins=np.zeros((1, 3)), cube_pairs=np.array([[[0, 1]]]), cube_pair_weights=np.ones((1, 1)),
        voxel_coords=g[rows], voxel_cube=np.zeros(M), voxel_core=np.ones(M, bool),
        voxel_pair_probs=np.full((M, 1), 0.9), voxel_rays=np.arange(2 * M).reshape(M, 2), voxel_colors=np.zeros((M, 3)),
        camera_names=np.array([c.name for c in sphere_scene().cameras]))
    return cache, shell[rows].astype(int)


@functools.lru_cache(maxsize=None)
def verified_sphere():
    s = sphere_scene()
    cache, labels = sphere_cache()
    before = extract_surface(cache, ALL)  # the run's points: the offset surface and the shell
    report = verify_cache(cache, before.points, s.cameras, s.images, nv=1)
    return cache, labels, before, report


def radial_vox(points):
    return (np.linalg.norm(points, axis=1) - 1.0) / sphere_scene().voxel_size


def test_the_stage_puts_the_surface_back_and_removes_the_shell():
    cache, labels, before, report = verified_sphere()
    assert cache.verified and report["candidates"] == cache.n_voxels == len(before.points)
    after = Extractor(cache).extract(ALL)
    kept = labels[after.rows]
    r = radial_vox(after.points)
    assert np.median(np.abs(radial_vox(before.points[labels == 0]))) > 0.6  # the given surface: 0.7 voxel off
    assert np.median(np.abs(r[kept == 0])) < 0.15  # back on the sphere
    # What is left of the shell lies on the sphere (moved there), not 2–3 voxels in front,
    # except where its patch is flat: at the shell's rim some reference patches see only the
    # flat background, NCC judges nothing there and the point keeps its place (by design).
    textured = cache.voxel_textured[after.rows]
    shell_left = (kept == 1) & (r > 1.0)
    assert (shell_left & textured).sum() < 0.05 * (labels == 1).sum()
    assert shell_left.sum() < 0.08 * (labels == 1).sum()
    flat = after.rows[shell_left & ~textured]
    assert np.array_equal(after.points[shell_left & ~textured], before.points[flat])
    assert (kept == 0).sum() > 0.8 * (labels == 0).sum()  # the surface stays
    print(f"\nsurface kept {(kept == 0).sum() / (labels == 0).sum():.0%}, median {np.median(np.abs(r[kept == 0])):.3f} "
          f"voxel off; shell left in front {shell_left.sum()} of {(labels == 1).sum()} "
          f"({len(flat)} with a flat patch)")


def test_the_threshold_is_live_and_minus_one_keeps_every_seen_point():
    cache, labels, _, _ = verified_sphere()
    ex = Extractor(cache)
    counts = [len(ex.extract(Params(tau=0.5, gamma=0.0, nv=1, verify_min=t, verify_share=0.0)))
              for t in (-1.0, 0.3, 0.9)]
    assert counts[0] >= counts[1] >= counts[2] and counts[0] > counts[2]
    seen = cache.voxel_views > 0
    assert counts[0] == int(seen.sum())
    rows = np.arange(cache.n_voxels)
    rule = seen & (~cache.voxel_textured | cache.voxel_moved | (cache.voxel_ncc == -1) | (cache.voxel_ncc >= np.float16(0.9)))
    assert np.array_equal(kept_rows(cache, rows, 0.9), rule)
    # the share: views that see a point over the views that frame it (16 cameras around: about
    # a third of them see a point of the sphere, all 16 frame it)
    assert (cache.voxel_frames == 16).mean() > 0.95 and 3 <= np.median(cache.voxel_views) <= 8
    share = cache.voxel_views.astype(float) / cache.voxel_frames
    for t in (0.2, 0.4):
        want = rule & (share >= t - 1e-6)
        assert np.array_equal(kept_rows(cache, rows, 0.9, t), want) and want.sum() < rule.sum()


def test_verification_survives_save_and_load_and_an_unverified_cache_is_unchanged(tmp_path):
    cache, _, before, _ = verified_sphere()
    path = str(tmp_path / "result.npz")
    save_cache(cache, path)
    back = load_cache(path)
    assert back.verified and back.version == 2
    for k in ("voxel_verified", "voxel_views", "voxel_frames", "voxel_ncc", "voxel_textured", "voxel_moved", "voxel_refined"):
        assert np.array_equal(getattr(back, k), getattr(cache, k)), k
    assert np.allclose(extract_surface(back, ALL).points, Extractor(cache).extract(ALL).points)
    plain, _ = sphere_cache()
    assert not plain.verified and np.array_equal(extract_surface(plain, ALL).points, before.points)
    save_cache(plain, path)
    assert not load_cache(path).verified


def test_candidates_are_the_core_rows_at_the_floor_and_the_smallest_gamma():
    cache, _ = sphere_cache()
    cache.voxel_pair_probs[:5] = 0.3  # below the floor
    cache.voxel_core[5:10] = False
    rows = candidate_rows(Extractor(cache), 1)
    want, _ = Extractor(cache).surface_rows(Params(tau=cache.floor, gamma=GAMMA_FLOOR, nv=1))
    assert np.array_equal(rows, want) and rows.min() >= 10 and len(rows) <= cache.n_voxels - 10
