"""Adaptive threshold: overlaps, energy and the red/black descent against brute force."""
import itertools
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from synthetic_cache import synthetic_cache  # noqa: E402

from surfacenet_addon.extraction import adaptive_threshold as at  # noqa: E402
from surfacenet_addon.extraction.fusion import fuse  # noqa: E402


def _setup(seed, cubes=(3, 2, 2), keep=0.8, gamma_passes=0.8):
    cache = synthetic_cache(seed, cubes=cubes, s=6, m=1, P=3, V=5, keep=keep, ties=10)
    p = fuse(cache.voxel_pair_probs, cache.cube_pair_weights, 3, voxel_cube=cache.voxel_cube)
    passes = np.random.default_rng(seed).random(len(p)) < gamma_passes  # stands in for ray pooling
    return cache, p, passes


def brute_overlaps(cache):
    """{(cube_a, cube_b, coord): (row_a, row_b)} for face neighbours a < b, any row present."""
    rows = {(int(c), tuple(x)): m for m, (c, x) in enumerate(zip(cache.voxel_cube, cache.voxel_coords.tolist()))}
    o = cache.cube_origins.astype(int)
    s, stride = cache.cube_size, cache.cube_stride
    out = {}
    for a, b in itertools.combinations(range(cache.n_cubes), 2):
        d = np.abs(o[a] - o[b])
        if sorted(d.tolist()) != [0, 0, stride]:
            continue
        lo, hi = np.maximum(o[a], o[b]), np.minimum(o[a], o[b]) + s
        for x in itertools.product(*[range(lo[i], hi[i]) for i in range(3)]):
            ra, rb = rows.get((a, x), -1), rows.get((b, x), -1)
            if ra >= 0 or rb >= 0:
                out[(a, b, x)] = (ra, rb)
    return out


def brute_energy(ov_brute, p, passes, cube_tau, beta):
    def s(row, cube):
        return 0 if row < 0 else int(p[row] > cube_tau[cube] and passes[row])

    e = 0.0
    for (a, b, _), (ra, rb) in ov_brute.items():
        sa, sb = s(ra, a), s(rb, b)
        e += (1 - sa) * sb + sa * (1 - sb) - beta * sa * sb
    return e


@pytest.mark.parametrize("seed", [0, 1])
def test_overlap_pairs_match_brute_force(seed):
    cache, _, _ = _setup(seed)
    ov = at.overlap_pairs(cache.cube_origins, cache.cube_size, cache.cube_margin, cache.voxel_coords, cache.voxel_cube)
    want = brute_overlaps(cache)
    got = {}
    for rc, bc, rr, br in zip(ov.red_cube, ov.black_cube, ov.red_row, ov.black_row):
        a, b = (rc, bc) if rc < bc else (bc, rc)
        ra, rb = (rr, br) if rc < bc else (br, rr)
        x = tuple(cache.voxel_coords[ra if ra >= 0 else rb].tolist())
        key = (int(a), int(b), x)
        assert key not in got, "pair listed twice"
        got[key] = (int(ra), int(rb))
    assert got == want
    assert len(want) > 100
    # colours: every pair joins a red and a black cube
    assert (ov.colour[ov.red_cube] == 0).all() and (ov.colour[ov.black_cube] == 1).all()


def test_face_neighbours_and_colours():
    origins = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0], [4, 4, 0], [8, 0, 0], [0, 0, 4], [13, 0, 0]])
    nb = at.face_neighbours(origins, 4)
    assert nb[0].tolist() == [1, -1, 2, -1, 5, -1]
    assert nb[1].tolist() == [4, 0, 3, -1, -1, -1]
    assert nb[6].tolist() == [-1] * 6  # off the lattice: no neighbour
    col = at.cube_colours(origins, 4)
    for c in range(len(origins)):
        for n in nb[c]:
            if n >= 0:
                assert col[c] != col[n]
    # also for negative origins and floor division
    col = at.cube_colours(np.array([[-4, 0, 0], [0, 0, 0], [-8, 0, 0]]), 4)
    assert col[0] != col[1] and col[0] != col[2]


@pytest.mark.parametrize("seed", [0, 2])
def test_total_energy_matches_definition(seed):
    cache, p, passes = _setup(seed)
    ov = at.overlap_pairs(cache.cube_origins, cache.cube_size, cache.cube_margin, cache.voxel_coords, cache.voxel_cube)
    brute = brute_overlaps(cache)
    counts = at.level_counts(p, passes)
    cr, cb = at._pair_counts(counts, ov)
    rng = np.random.default_rng(seed)
    for beta in (0.0, 2.5, 6.0):
        level = rng.integers(0, len(at.LEVELS), cache.n_cubes)
        got = at.total_energy(level, cr, cb, ov, beta)
        want = brute_energy(brute, p, passes, at.LEVELS[level], beta)
        assert got == pytest.approx(want, abs=1e-9)


def brute_descent(ov, counts, n_cubes, beta, iterations):
    """Sequential reference: each cube of one colour in turn tries stay / up / down on the
    full total energy (terms of same-coloured cubes never interact, so this equals the
    simultaneous half step)."""
    L = len(at.LEVELS)
    cr, cb = at._pair_counts(counts, ov)
    level = np.zeros(n_cubes, dtype=np.int64)
    for _ in range(iterations):
        for colour in (0, 1):
            for c in np.flatnonzero(ov.colour == colour):
                best, best_e = level[c], None
                for cand in (level[c], min(level[c] + 1, L - 1), max(level[c] - 1, 0)):
                    trial = level.copy()
                    trial[c] = cand
                    e = at.total_energy(trial, cr, cb, ov, beta)
                    if best_e is None or e < best_e:
                        best, best_e = cand, e
                level[c] = best
    return level


@pytest.mark.parametrize("seed,beta", [(0, 0.0), (1, 6.0), (2, 2.5), (3, 20.0)])
def test_descent_matches_sequential_reference(seed, beta):
    cache, p, passes = _setup(seed)
    ov = at.overlap_pairs(cache.cube_origins, cache.cube_size, cache.cube_margin, cache.voxel_coords, cache.voxel_cube)
    counts = at.level_counts(p, passes)
    res = at.adaptive_levels(counts, ov, beta, iterations=8)
    np.testing.assert_array_equal(res.levels, brute_descent(ov, counts, cache.n_cubes, beta, 8))
    np.testing.assert_allclose(res.thresholds, at.LEVELS[res.levels])


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("beta", [0.0, 1.0, 6.0, 15.0])
def test_energy_never_rises(seed, beta):
    cache, p, passes = _setup(seed, cubes=(3, 3, 2), keep=0.6)
    res = at.adaptive_threshold(
        p, passes, cache.voxel_coords, cache.voxel_cube, cache.cube_origins, cache.cube_size, cache.cube_margin, beta
    )
    e = res.energies
    assert e.shape == (at.ITERATIONS + 1,)
    assert (np.diff(e) <= 1e-9).all(), e
    assert set(np.round(res.thresholds, 6)) <= set(np.round(at.LEVELS, 6))
    # the recorded energy is the energy of the returned thresholds
    ov = at.overlap_pairs(cache.cube_origins, cache.cube_size, cache.cube_margin, cache.voxel_coords, cache.voxel_cube)
    cr, cb = at._pair_counts(at.level_counts(p, passes), ov)
    assert e[-1] == pytest.approx(at.total_energy(res.levels, cr, cb, ov, beta))


def test_converged_levels_are_a_local_minimum():
    cache, p, passes = _setup(4, cubes=(3, 3, 2), keep=0.7)
    ov = at.overlap_pairs(cache.cube_origins, cache.cube_size, cache.cube_margin, cache.voxel_coords, cache.voxel_cube)
    counts = at.level_counts(p, passes)
    cr, cb = at._pair_counts(counts, ov)
    res = at.adaptive_levels(counts, ov, 6.0, iterations=100)
    e0 = at.total_energy(res.levels, cr, cb, ov, 6.0)
    for c in range(cache.n_cubes):
        for d in (-1, 1):
            trial = res.levels.copy()
            trial[c] = np.clip(trial[c] + d, 0, len(at.LEVELS) - 1)
            assert at.total_energy(trial, cr, cb, ov, 6.0) >= e0 - 1e-9


def test_beta_trades_accuracy_for_completeness():
    cache, p, passes = _setup(5, cubes=(3, 3, 2), keep=0.9)
    args = (p, passes, cache.voxel_coords, cache.voxel_cube, cache.cube_origins, cache.cube_size, cache.cube_margin)
    surf = {}
    for beta in (0.0, 50.0):
        res = at.adaptive_threshold(*args, beta)
        surf[beta] = int(((p > res.thresholds[cache.voxel_cube]) & passes).sum())
    assert surf[50.0] > surf[0.0]
    # β = 0 rewards empty overlaps: thresholds climb; a huge β keeps them low.
    assert at.adaptive_threshold(*args, 0.0).thresholds.mean() > at.adaptive_threshold(*args, 50.0).thresholds.mean()


def test_level_counts():
    p = np.array([0.4, 0.5, 0.55, 0.7, np.float32(0.7), 0.95])
    c = at.level_counts(p, np.array([True, True, True, True, True, False]))
    # strictly above: 0.5 is not above 0.5; float32(0.7) < 0.7 (float64)
    assert c.tolist() == [0, 0, 1, 2, 2, 0]
    assert at.level_counts(np.array([0.95]), np.array([True])).tolist() == [5]


def test_isolated_cubes_keep_the_start_threshold():
    cache, p, passes = _setup(0, cubes=(1, 1, 1))
    res = at.adaptive_threshold(
        p, passes, cache.voxel_coords, cache.voxel_cube, cache.cube_origins, cache.cube_size, cache.cube_margin, 6.0
    )
    assert res.thresholds.tolist() == [0.5]
    assert res.energies.tolist() == [0.0] * (at.ITERATIONS + 1)


def test_neighbours_never_move_together():
    # Cube 0 (red) at τ 0.5, cube 1 (black) at τ 0.7. Voxel x: on in cube 0 (p 0.55), off in
    # cube 1 (p 0.65 < 0.7). Voxel y: only cube 1 stored it (p 0.65). With β = 6, cube 0 alone
    # moving up lowers the energy by 1 (to 0), cube 1 alone moving down by 6 (to −5), but
    # both moving at once (a Jacobi step) would raise it to 2. Red/black must never do that.
    ov = at.Overlaps(
        red_cube=np.array([0, 0]),
        black_cube=np.array([1, 1]),
        red_row=np.array([0, -1]),
        black_row=np.array([1, 2]),
        colour=np.array([0, 1], dtype=np.int8),
    )
    counts = at.level_counts(np.array([0.55, 0.65, 0.65]), np.ones(3, bool))
    res = at.adaptive_levels(counts, ov, 6.0, iterations=3, start=np.array([0, 2]))
    assert res.energies[0] == 1.0  # x disagrees; y is off on both sides (cube 0 lacks it)
    assert (np.diff(res.energies) <= 0).all()
    # red moves first (up: x off), then black sees x off and keeps τ 0.7
    assert res.levels.tolist() == [1, 2]
    assert res.energies[1] == 0.0
