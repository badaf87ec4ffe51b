"""Ray pooling and thresholding against a brute-force loop, plus hand-made cases."""
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from synthetic_cache import synthetic_cache  # noqa: E402

from surfacenet_addon.extraction import ray_pooling  # noqa: E402
from surfacenet_addon.extraction.fusion import fuse  # noqa: E402
from surfacenet_addon.extraction.ray_pooling import (
    cube_views,
    pooled_votes,
    ray_groups,
    ray_votes,
    surface_mask,
    threshold_and_pool,
    vote_fraction,
)


def brute_votes(probs, voxel_cube, voxel_rays, cube_pairs, nv):
    """Reference: loop over cubes, their distinct views (first column) and pixels.

    Ties (equal float32 probability on one ray) go to the lowest row index."""
    p = np.asarray(probs, dtype=np.float32)
    C, P = cube_pairs.shape[:2]
    k = min(nv, P)
    votes = np.zeros(len(p), dtype=int)
    n_views = np.zeros(C, dtype=int)
    for c in range(C):
        rows = [m for m in range(len(p)) if voxel_cube[m] == c]
        columns = {}
        for slot in range(k):
            for a in range(2):
                v = int(cube_pairs[c, slot, a])
                if v >= 0 and v not in columns:
                    columns[v] = 2 * slot + a
        n_views[c] = len(columns)
        for col in columns.values():
            winner = {}
            for m in rows:  # ascending rows: a later row must be strictly better to win
                r = int(voxel_rays[m, col])
                if r < 0:
                    continue
                if r not in winner or p[m] > p[winner[r]]:
                    winner[r] = m
            for m in winner.values():
                votes[m] += 1
    return votes, n_views


def brute_surface(probs, votes, n_views, voxel_cube, tau, gamma):
    out = np.zeros(len(probs), dtype=bool)
    for m in range(len(probs)):
        c = voxel_cube[m]
        t = tau[c] if np.ndim(tau) else tau
        if gamma > 0:
            ok = n_views[c] > 0 and votes[m] / n_views[c] >= gamma - 1e-9
        else:
            ok = True
        out[m] = probs[m] > t and ok
    return out


def _masked_pairs(cache):
    pairs = cache.cube_pairs.copy()
    pairs[~(cache.cube_pair_weights > 0)] = -1
    return pairs


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("ties", [None, 4])
def test_votes_match_brute_force(seed, ties):
    cache = synthetic_cache(seed, cubes=(2, 2, 1), s=6, m=1, P=3, V=5, ties=ties, keep=0.7)
    pairs = _masked_pairs(cache)
    for nv in (1, 2, 3):
        p = fuse(cache.voxel_pair_probs, cache.cube_pair_weights, nv, voxel_cube=cache.voxel_cube)
        votes, n_views = ray_votes(p, cache.voxel_cube, cache.voxel_rays, pairs, nv)
        ref_votes, ref_n = brute_votes(p, cache.voxel_cube, cache.voxel_rays, pairs, nv)
        np.testing.assert_array_equal(n_views, ref_n)
        np.testing.assert_array_equal(votes, ref_votes)
        assert votes.max() > 0
        slow = ray_groups(cache.voxel_cube, cache.voxel_rays, pairs, _force_stable=True)
        np.testing.assert_array_equal(pooled_votes(p, slow, nv)[0], votes)


@pytest.mark.parametrize("block_rows", [1, 5, 64])
@pytest.mark.parametrize("vote_block", [1, 3, 1 << 14])
def test_blocked_groups_and_votes_match_brute_force(block_rows, vote_block, monkeypatch):
    # ray_groups cuts the rows into blocks of whole cubes and pooled_votes its rays into
    # blocks of entries; any cut must give the votes of the brute force, shuffled rows too
    # (their cubes are not contiguous: one block).
    monkeypatch.setattr(ray_pooling, "VOTE_BLOCK", vote_block)
    cache = synthetic_cache(7, cubes=(3, 2, 1), s=6, m=1, P=3, V=5, ties=4, keep=0.8)
    pairs = _masked_pairs(cache)
    perm = np.random.default_rng(7).permutation(len(cache.voxel_cube))
    for order in (np.arange(len(perm)), perm):
        cube, rays = cache.voxel_cube[order], cache.voxel_rays[order]
        groups = ray_groups(cube, rays, pairs, _block_rows=block_rows)
        for nv in (1, 2, 3):
            p = fuse(cache.voxel_pair_probs[order], cache.cube_pair_weights, nv, voxel_cube=cube)
            want, _ = brute_votes(p, cube, rays, pairs, nv)
            np.testing.assert_array_equal(pooled_votes(p, groups, nv)[0], want)


def test_threaded_grouping_equals_one_thread(monkeypatch):
    # Blocks are grouped on several threads; their parts must come back in block order.
    cache = synthetic_cache(8, cubes=(4, 3, 1), s=6, m=1, P=3, V=5, ties=4)
    pairs = _masked_pairs(cache)
    out = {}
    for threads in (1, 4):
        monkeypatch.setattr(ray_pooling, "MAX_GROUP_THREADS", threads)
        monkeypatch.setattr(ray_pooling.os, "cpu_count", lambda: 4)
        out[threads] = ray_groups(cache.voxel_cube, cache.voxel_rays, pairs, _block_rows=20)
    for j in range(len(out[1].rows)):
        np.testing.assert_array_equal(out[1].rows[j], out[4].rows[j])
        np.testing.assert_array_equal(out[1].starts[j], out[4].starts[j])
    np.testing.assert_array_equal(out[1].single_votes, out[4].single_votes)
    assert sum(len(r) for r in out[4].rows) > 0


@pytest.mark.parametrize("seed", [5, 6])
def test_thin_matches_brute_force_with_per_cube_tau(seed):
    cache = synthetic_cache(seed, cubes=(2, 1, 2), s=6, m=1, P=3, V=4, ties=8)
    pairs = _masked_pairs(cache)
    rng = np.random.default_rng(seed)
    nv = 3
    p = fuse(cache.voxel_pair_probs, cache.cube_pair_weights, nv, voxel_cube=cache.voxel_cube)
    ref_votes, ref_n = brute_votes(p, cache.voxel_cube, cache.voxel_rays, pairs, nv)
    for tau in (0.5, rng.uniform(0.3, 0.8, cache.n_cubes)):
        for gamma in (0.0, 0.25, 0.5, 0.8, 1.0):
            got = threshold_and_pool(p, cache.voxel_cube, cache.voxel_rays, pairs, nv, tau, gamma)
            want = brute_surface(p, ref_votes, ref_n, cache.voxel_cube, tau, gamma)
            np.testing.assert_array_equal(got, want)


def test_one_ray_hand_made():
    # One cube, one pair (views 0, 1). Rows 0..3 lie on pixel 7 of view 0; in view 1 rows 0
    # and 1 share pixel 3, the others have their own pixels (row 3 is outside view 1).
    probs = np.array([0.6, 0.9, 0.9, 0.8], dtype=np.float32)
    cube = np.zeros(4, dtype=np.int32)
    rays = np.array([[7, 3], [7, 3], [7, 5], [7, -1]], dtype=np.int32)
    pairs = np.array([[[0, 1]]], dtype=np.int16)
    votes, n_views = ray_votes(probs, cube, rays, pairs, 1)
    # view 0: rows 1 and 2 tie at 0.9, the lower row (1) wins; view 1: row 1 beats row 0 on
    # pixel 3, row 2 alone on pixel 5.
    np.testing.assert_array_equal(votes, [0, 2, 1, 0])
    np.testing.assert_array_equal(n_views, [2])
    frac = vote_fraction(votes, n_views, cube)
    np.testing.assert_allclose(frac, [0, 1, 0.5, 0])
    np.testing.assert_array_equal(surface_mask(probs, frac, 0.7, 1.0), [False, True, False, False])
    np.testing.assert_array_equal(surface_mask(probs, frac, 0.7, 0.5), [False, True, True, False])
    np.testing.assert_array_equal(surface_mask(probs, frac, 0.7, 0.0), [False, True, True, True])
    # τ above the winner: nothing, even though the votes stay.
    assert not surface_mask(probs, frac, 0.95, 0.5).any()


def test_duplicate_view_counts_once_and_uses_first_column():
    # Pairs (0, 1) and (1, 2): view 1 appears at columns 1 and 2; column 2 must be ignored.
    pairs = np.array([[[0, 1], [1, 2]]], dtype=np.int16)
    first, n = cube_views(pairs, 2)
    np.testing.assert_array_equal(first, [[True, True, False, True]])
    np.testing.assert_array_equal(n, [3])
    probs = np.array([0.9, 0.8], dtype=np.float32)
    # Columns: view0, view1 (first), view1 (again, deliberately different), view2.
    rays = np.array([[1, 4, 9, 2], [1, 5, 9, 2]], dtype=np.int32)
    votes, _ = ray_votes(probs, np.zeros(2, np.int32), rays, pairs, 2)
    np.testing.assert_array_equal(votes, [3, 1])  # row 1 wins view 1 alone (pixel 5)
    first1, n1 = cube_views(pairs, 1)
    np.testing.assert_array_equal(n1, [2])
    assert first1.shape == (1, 2)


def test_padding_and_cubes_without_views():
    pairs = np.array([[[0, 1], [-1, -1]], [[-1, -1], [-1, -1]]], dtype=np.int16)
    probs = np.array([0.9, 0.9], dtype=np.float32)
    cube = np.array([0, 1], dtype=np.int32)
    rays = np.array([[1, 1, 5, 5], [1, 1, 5, 5]], dtype=np.int32)
    votes, n = ray_votes(probs, cube, rays, pairs, 2)
    np.testing.assert_array_equal(n, [2, 0])
    np.testing.assert_array_equal(votes, [2, 0])  # rays are pooled per cube: no competition
    frac = vote_fraction(votes, n, cube)
    np.testing.assert_array_equal(surface_mask(probs, frac, 0.5, 0.5), [True, False])
    np.testing.assert_array_equal(surface_mask(probs, frac, 0.5, 0.0), [True, True])


def test_gamma_fraction_rounding():
    # 7 of 10 views with γ = 0.7: 0.7 · 10 is 7.000000000000001 in floating point.
    frac = vote_fraction(np.array([7]), np.array([10]), np.array([0]))
    assert surface_mask(np.array([0.9]), frac, 0.5, 0.7)[0]
    assert not surface_mask(np.array([0.9]), frac, 0.5, 0.71)[0]


def test_row_order_does_not_matter_without_ties():
    cache = synthetic_cache(11, cubes=(2, 1, 1), s=6, m=1, P=2, V=4, ties=None, noise=0.3)
    pairs = _masked_pairs(cache)
    p = fuse(cache.voxel_pair_probs, cache.cube_pair_weights, 2, voxel_cube=cache.voxel_cube)
    # make all probabilities distinct, then shuffle the rows
    p = p + np.arange(len(p), dtype=np.float32) * np.float32(1e-7)
    perm = np.random.default_rng(0).permutation(len(p))
    v1, _ = ray_votes(p, cache.voxel_cube, cache.voxel_rays, pairs, 2)
    v2, _ = ray_votes(p[perm], cache.voxel_cube[perm], cache.voxel_rays[perm], pairs, 2)
    np.testing.assert_array_equal(v1[perm], v2)


def test_each_ray_has_exactly_one_winner():
    cache = synthetic_cache(3, cubes=(2, 2, 2), s=6, m=1, P=3, V=6, ties=3)
    pairs = _masked_pairs(cache)
    p = fuse(cache.voxel_pair_probs, cache.cube_pair_weights, 3, voxel_cube=cache.voxel_cube)
    votes, _ = ray_votes(p, cache.voxel_cube, cache.voxel_rays, pairs, 3)
    first, _ = cube_views(pairs, 3)
    n_rays = 0
    for j in range(first.shape[1]):
        sel = first[cache.voxel_cube, j] & (cache.voxel_rays[:, j] >= 0)
        n_rays += len(np.unique(np.stack([cache.voxel_cube[sel], cache.voxel_rays[sel, j]], 1), axis=0))
    assert votes.sum() == n_rays


def test_threshold_is_compared_in_float64():
    # float32(0.6) is 0.6000000238...: above τ = 0.6 in float64, equal to it in float32.
    p = np.array([0.6, 0.7], dtype=np.float32)
    assert surface_mask(p, np.zeros(2), 0.6, 0.0).tolist() == [True, True]
    assert surface_mask(p, np.zeros(2), np.array([0.6]), 0.0, voxel_cube=np.zeros(2, int)).tolist() == [True, True]
    # float32(0.7) is 0.6999999880...: not above τ = 0.7
    assert surface_mask(p, np.zeros(2), 0.7, 0.0).tolist() == [False, False]
