import numpy as np

from surfacenet_addon.view_selection.geometric import PairRule, pair_angles, select_pairs, spread_views, view_coverage


def _ring(n, radius=3.0):
    """n cameras on a ring around the origin, looking at it (OpenCV convention)."""
    K, R, t, C = [], [], [], []
    for i in range(n):
        a = 2 * np.pi * i / n
        c = np.array([radius * np.cos(a), radius * np.sin(a), 0.0])
        z = -c / np.linalg.norm(c)
        x = np.cross(z, [0, 0, 1.0]); x /= np.linalg.norm(x)
        y = np.cross(z, x)
        Ri = np.stack([x, y, z])
        K.append([[100, 0, 50], [0, 100, 50], [0, 0, 1]]); R.append(Ri); t.append(-Ri @ c); C.append(c)
    return np.array(K, float), np.array(R), np.array(t), np.array(C)


def test_angles_and_pairs_on_a_ring():
    K, R, t, C = _ring(12)
    centers = np.zeros((1, 3))
    ang = pair_angles(centers, C)
    np.testing.assert_allclose(ang[0, 0, 1], 30.0, atol=1e-6)
    np.testing.assert_allclose(ang[0, 0, 6], 180.0, atol=1e-6)
    cov = view_coverage(centers[:, None, :] + np.zeros((1, 9, 3)), K, R, t, np.full((12, 2), 100.0))
    assert np.all(cov == 1)
    pairs, w, score = select_pairs(cov, ang, 5, PairRule())
    assert pairs.shape == (1, 5, 2) and np.all(w == 1)
    # Neighbours on the ring (30 degrees) are the best pairs; no opposite views.
    for i, j in pairs[0]:
        assert ang[0, i, j] <= 60
    counts = np.bincount(pairs[0].ravel(), minlength=12)
    assert counts.max() <= PairRule().max_pairs_per_view
    assert np.all(np.diff(score[0]) <= 1e-7)


def test_cube_behind_cameras_gets_no_pairs():
    K, R, t, C = _ring(6)
    far = np.array([[0.0, 0, 100.0]])  # straight above a horizontal ring: outside every image
    pts = far[:, None, :] + np.zeros((1, 9, 3))
    cov = view_coverage(pts, K, R, t, np.full((6, 2), 100.0))
    pairs, w, _ = select_pairs(cov, pair_angles(far, C), 3)
    assert cov[0].max() < 0.5 and np.all(pairs == -1) and np.all(w == 0)


def test_spread_views_keeps_a_spread_subset_of_the_usable_views():
    K, R, t, C = _ring(48)
    centers = np.zeros((2, 3))
    ang = pair_angles(centers, C)
    cov = np.ones((2, 48))
    cov[0, 5] = 1.5  # the first view kept is the one of highest coverage
    usable = np.ones((2, 48), bool)
    usable[1, ::2] = False  # the second cube: only the odd views may be kept
    keep = spread_views(usable, cov, ang, 12)
    assert keep.sum(1).tolist() == [12, 12]
    assert not (keep & ~usable).any()
    assert keep[0, 5]
    # Farthest-point sampling: the kept views are at least 3 ring steps apart (22.5° on the
    # full ring, 2 usable steps of 15° on the odd one), and no usable view is farther from the
    # kept ones than the closest two kept views are from each other.
    for c, min_gap in ((0, 22.5), (1, 15.0)):
        kept = np.flatnonzero(keep[c])
        gaps = ang[c][np.ix_(kept, kept)] + np.eye(len(kept)) * 999
        cover = ang[c][:, kept][usable[c]].min(1).max()
        assert gaps.min() >= min_gap - 1e-6
        assert cover <= gaps.min() + 1e-6


def test_spread_views_keeps_all_views_of_a_sparse_capture():
    K, R, t, C = _ring(8)
    ang = pair_angles(np.zeros((1, 3)), C)
    usable = np.ones((1, 8), bool)
    usable[0, 3] = False
    np.testing.assert_array_equal(spread_views(usable, np.ones((1, 8)), ang, 16), usable)
    keep = spread_views(usable, np.ones((1, 8)), ang, 8)  # max_views ≥ usable views: all usable ones
    np.testing.assert_array_equal(keep, usable)
