"""Camera maths against a case worked out by hand."""
import numpy as np
import pytest

from surfacenet_addon.geometry.camera import Camera, project
from surfacenet_addon.errors import InputError

# Hand-made camera: fx = 100, fy = 200, principal point (50, 40); R turns 90° about z
# (x_cam = -Y, y_cam = X, z_cam = Z); t = (1, 2, 3).
K = np.array([[100.0, 0.0, 50.0], [0.0, 200.0, 40.0], [0.0, 0.0, 1.0]])
R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
t = np.array([1.0, 2.0, 3.0])


def make(**changes):
    args = dict(name="cam", K=K, R=R, t=t, width=100, height=80)
    args.update(changes)
    return Camera(**args)


def test_projection_by_hand():
    # X = (1, 0, 2): R X = (-0, 1, 2), + t = (1, 3, 5)
    #   u = 100 * 1/5 + 50 = 70,  v = 200 * 3/5 + 40 = 160,  depth 5
    # X = (0, 0, 0): x_cam = t = (1, 2, 3): u = 100/3 + 50 = 83.333, v = 400/3 + 40 = 173.333
    # X = (0, 0, -5): x_cam = (1, 2, -2): behind the camera, depth -2
    uv, depth = make().project(np.array([[1.0, 0.0, 2.0], [0.0, 0.0, 0.0], [0.0, 0.0, -5.0]]))
    np.testing.assert_allclose(uv[:2], [[70.0, 160.0], [50.0 + 100.0 / 3.0, 40.0 + 400.0 / 3.0]])
    np.testing.assert_allclose(depth, [5.0, 3.0, -2.0])
    # the free function and P agree
    uv2, _ = project(np.array([[1.0, 0.0, 2.0]]), K, R, t)
    np.testing.assert_allclose(uv2, [[70.0, 160.0]])
    x = make().P @ np.array([1.0, 0.0, 2.0, 1.0])
    np.testing.assert_allclose(x[:2] / x[2], [70.0, 160.0])


def test_center():
    # C = -Rᵀ t: Rᵀ t = (2, -1, 3), so C = (-2, 1, -3); it maps to x_cam = 0.
    cam = make()
    np.testing.assert_allclose(cam.center, [-2.0, 1.0, -3.0])
    np.testing.assert_allclose(cam.R @ cam.center + cam.t, 0.0, atol=1e-12)


def test_scaled():
    # 100×80 → 200×40: sx = 2, sy = 0.5, so K' = [[200, 0, 100], [0, 100, 20], [0, 0, 1]];
    # the point above moves from (70, 160) to (140, 80); R and t stay.
    cam = make(meta={"alpha": True})
    s = cam.scaled(200, 40)
    np.testing.assert_allclose(s.K, [[200.0, 0.0, 100.0], [0.0, 100.0, 20.0], [0.0, 0.0, 1.0]])
    uv, depth = s.project(np.array([[1.0, 0.0, 2.0]]))
    np.testing.assert_allclose(uv, [[140.0, 80.0]])
    np.testing.assert_allclose(depth, [5.0])
    assert (s.width, s.height) == (200, 40)
    assert s.meta == {"alpha": True} and s.meta is not cam.meta
    np.testing.assert_allclose(s.center, cam.center)


def test_ray_direction():
    # From C = (-2, 1, -3) to X = (1, 0, 2): d = (3, -1, 5), |d| = √35.
    d = make().ray_direction(np.array([[1.0, 0.0, 2.0]]))
    np.testing.assert_allclose(d, [[3.0, -1.0, 5.0]] / np.sqrt(35.0))
    # A point on the optical axis lies along the third row of R (the camera's +z).
    cam = make()
    d = cam.ray_direction((cam.center + 7.0 * cam.R[2])[None])
    np.testing.assert_allclose(d, [cam.R[2]])


def test_json_round_trip():
    cam = make(image_path="a.png")
    back = Camera.from_json(cam.to_json())
    for key in ("K", "R", "t"):
        np.testing.assert_array_equal(getattr(back, key), getattr(cam, key))
    assert (back.name, back.width, back.height, back.image_path) == ("cam", 100, 80, "a.png")
    d = cam.to_json()
    del d["K"]
    with pytest.raises(InputError, match="'K'"):
        Camera.from_json(d)


@pytest.mark.parametrize("field", ["K", "R", "t"])
def test_nan_rejected(field):
    bad = {"K": K, "R": R, "t": t}[field].copy()
    bad.flat[0] = np.nan
    with pytest.raises(InputError, match=f"'cam'.*{field} contains NaN"):
        make(**{field: bad})


def test_infinite_rejected():
    with pytest.raises(InputError, match="infinite"):
        make(t=[1.0, np.inf, 3.0])


def test_non_orthonormal_rejected():
    with pytest.raises(InputError, match="'cam'.*not a rotation"):
        make(R=1.1 * R)
    shear = R.copy()
    shear[0, 2] = 0.01
    with pytest.raises(InputError, match="not a rotation"):
        make(R=shear)


def test_reflection_rejected():
    # Orthonormal but det = -1: a mirror, not a camera rotation.
    with pytest.raises(InputError, match="det = -1"):
        make(R=np.diag([1.0, 1.0, -1.0]))


def test_rounded_rotation_accepted():
    # Middlebury's files are rounded to about 1.5e-6; that must pass.
    make(R=R + 1.5e-6)


def test_bad_intrinsics_and_size_rejected():
    with pytest.raises(InputError, match="focal"):
        make(K=np.diag([-100.0, 200.0, 1.0]))
    with pytest.raises(InputError, match="empty"):
        make(width=0)
