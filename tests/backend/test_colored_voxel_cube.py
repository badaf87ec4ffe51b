"""Colored voxel cubes against a naive per-voxel loop."""
import numpy as np
import torch

from surfacenet_addon.network.colored_voxel_cube import ViewStack, build_cvcs, cube_centers, subtract_cube_mean


def _bilinear(img, u, v):
    """Reference bilinear sample of img (H, W, 3) in [0, 1] at continuous pixel (u, v),
    image spanning [0, W] x [0, H] with pixel centres at +0.5; border pixels clamp."""
    H, W = img.shape[:2]
    x, y = u - 0.5, v - 0.5
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    fx, fy = x - x0, y - y0
    out = np.zeros(3)
    for dx, wx in ((0, 1 - fx), (1, fx)):
        for dy, wy in ((0, 1 - fy), (1, fy)):
            xi = min(max(x0 + dx, 0), W - 1)
            yi = min(max(y0 + dy, 0), H - 1)
            out += wx * wy * img[yi, xi]
    return out


def _views(rng):
    imgs = [rng.integers(0, 256, (30, 40, 3), dtype=np.uint8), rng.integers(0, 256, (24, 36, 3), dtype=np.uint8)]
    K = np.array([[[40.0, 0, 20], [0, 40, 15], [0, 0, 1]], [[30.0, 0, 18], [0, 32, 12], [0, 0, 1]]])
    a = 0.3
    R = np.stack([np.eye(3), np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])])
    t = np.array([[0.0, 0, 2.0], [0.2, -0.1, 2.2]])
    return imgs, K, R, t


def test_cvc_matches_naive_loop():
    rng = np.random.default_rng(0)
    imgs, K, R, t = _views(rng)
    views = ViewStack(imgs, K, R, t)
    s = 6
    # Cube big enough that some voxels fall outside an image, one cube partly behind camera 0.
    origins = torch.tensor([[-3, -3, -2], [-2, -2, -40]])
    centers = cube_centers(np.array([0.0, 0.0, 0.0]), 0.12, origins, s)
    view_index = torch.tensor([0, 1, 1, 0])
    cube_of = [0, 0, 1, 1]
    cvc, valid = build_cvcs(views, centers[cube_of], view_index, subtract_mean=False)
    assert cvc.shape == (4, 3, s, s, s) and valid.shape == (4, s, s, s)
    n_invalid = 0
    for b in range(4):
        v = int(view_index[b])
        img = imgs[v].astype(np.float64) / 255
        H, W = img.shape[:2]
        for i in range(s):
            for j in range(s):
                for k in range(s):
                    X = centers[cube_of[b], i, j, k].numpy()
                    xc = R[v] @ X + t[v]
                    ok = xc[2] > 0
                    if ok:
                        u, vv = (K[v] @ xc)[:2] / xc[2]
                        ok = 0 <= u <= W and 0 <= vv <= H
                    assert bool(valid[b, i, j, k]) == ok
                    if ok:
                        np.testing.assert_allclose(cvc[b, :, i, j, k].numpy(), _bilinear(img, u, vv), atol=1e-4)
                    else:
                        n_invalid += 1
                        assert np.all(cvc[b, :, i, j, k].numpy() == 0)
    assert n_invalid > 0, "the test must exercise voxels outside the image / behind the camera"
    assert valid.any()


def test_mean_subtraction_zeroes_mean_over_valid_voxels():
    rng = np.random.default_rng(1)
    imgs, K, R, t = _views(rng)
    views = ViewStack(imgs, K, R, t)
    centers = cube_centers(np.zeros(3), 0.1, torch.tensor([[-4, -4, -4]]), 8)
    raw, valid = build_cvcs(views, centers[[0, 0]], torch.tensor([0, 1]), subtract_mean=False)
    sub = subtract_cube_mean(raw, valid)
    for b in range(2):
        m = valid[b]
        assert m.sum() > 10
        np.testing.assert_allclose(sub[b][:, m].mean(1).numpy(), 0, atol=1e-5)
        assert torch.all(sub[b][:, ~m] == 0)


def test_grid_fast_path_matches_general_path():
    from surfacenet_addon.network.colored_voxel_cube import build_grid_cvcs

    rng = np.random.default_rng(2)
    imgs, K, R, t = _views(rng)
    views = ViewStack(imgs, K, R, t)
    origins = torch.tensor([[-3, -3, -2], [-2, -2, -40], [0, -5, 1]])
    origin = np.array([0.01, -0.02, 0.03])
    cube_of = torch.tensor([0, 0, 1, 2, 2])
    view_index = torch.tensor([0, 1, 1, 0, 1])
    centers = cube_centers(origin, 0.12, origins, 6)
    a = build_cvcs(views, centers[cube_of], view_index, subtract_mean=True)
    b = build_grid_cvcs(views, origin, 0.12, origins[cube_of], 6, view_index, subtract_mean=True)
    torch.testing.assert_close(b[0], a[0], atol=1e-4, rtol=0)
    # Validity may differ only for voxels within rounding error of an image edge.
    assert (a[1] != b[1]).float().mean() < 2e-3
