import numpy as np

from surfacenet_addon.view_pairs import PairRule, pair_angles, select_pairs, view_coverage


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
