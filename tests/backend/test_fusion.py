"""Fusion of pair probabilities against a naive loop."""
import numpy as np
import pytest

from surfacenet_addon.extraction.fusion import fuse


def naive_fuse(probs, weights, nv):
    out = np.zeros(len(probs))
    for m in range(len(probs)):
        num = den = 0.0
        for k in range(min(nv, probs.shape[1])):
            w = float(weights[m, k])
            if w > 0:
                num += w * float(probs[m, k])
                den += w
        out[m] = num / den if den > 0 else 0.0
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_naive_loop_per_row_and_per_cube(seed):
    rng = np.random.default_rng(seed)
    M, P, C = 400, 5, 17
    probs = rng.random((M, P)).astype(np.float16)
    cube_w = rng.uniform(0.05, 1.0, (C, P)).astype(np.float32)
    cube_w[rng.random((C, P)) < 0.3] = 0.0  # padding / unused slots
    cube_w[3] = 0.0  # a cube with no usable pair
    cube = rng.integers(0, C, M).astype(np.int32)
    probs[cube_w[cube] == 0] = np.nan  # whatever a padded slot holds must not leak in
    for nv in (1, 2, 3, 5, 9):
        want = naive_fuse(np.nan_to_num(probs.astype(np.float64)), cube_w[cube], nv)
        got_cube = fuse(probs, cube_w, nv, voxel_cube=cube)
        got_row = fuse(probs, cube_w[cube], nv)
        assert got_cube.dtype == np.float32 and got_cube.shape == (M,)
        np.testing.assert_allclose(got_cube, want, atol=2e-6)
        np.testing.assert_allclose(got_row, want, atol=2e-6)
    assert (fuse(probs, cube_w, 5, voxel_cube=cube)[cube == 3] == 0).all()


def test_hand_computed_weighted_mean():
    probs = np.array([[0.2, 0.8, 0.5], [1.0, 1.0, 1.0]], dtype=np.float16)
    w = np.array([[1.0, 3.0, 100.0], [0.0, 0.0, 2.0]], dtype=np.float32)
    np.testing.assert_allclose(fuse(probs, w, 2), [(0.2 + 3 * 0.8) / 4, 0.0], atol=1e-3)
    np.testing.assert_allclose(fuse(probs, w, 3), [(0.2 + 2.4 + 50) / 104, 1.0], atol=1e-3)
    np.testing.assert_allclose(fuse(probs, w, 1), [0.2, 0.0], atol=1e-3)


def test_negative_weights_are_ignored_and_result_in_unit_interval():
    probs = np.array([[0.9, 0.1]], dtype=np.float16)
    w = np.array([[-1.0, 1.0]], dtype=np.float32)
    np.testing.assert_allclose(fuse(probs, w, 2), [0.1], atol=1e-3)
    ones = np.ones((10, 3), dtype=np.float16)
    w = np.random.default_rng(0).random((10, 3)).astype(np.float32) + 0.1
    assert (fuse(ones, w, 3) <= 1.0).all()


def test_bad_arguments():
    with pytest.raises(ValueError):
        fuse(np.zeros((2, 2)), np.ones((2, 2)), 0)
    with pytest.raises(ValueError):
        fuse(np.zeros((2, 2)), np.ones((3, 2)), 1)  # per-cube weights without voxel_cube
    with pytest.raises(ValueError):
        fuse(np.zeros((2, 2)), np.ones((2, 3)), 1)
