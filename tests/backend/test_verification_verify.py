"""The verification stage's entry point: its settings, its inputs, chunking that changes
nothing, and a throughput figure (printed, not asserted)."""
import dataclasses
import time

import numpy as np
import pytest
import torch

from surfacenet_addon.errors import InputError
from surfacenet_addon.geometry.camera import Camera
from surfacenet_addon.verification.settings import VerificationSettings
from surfacenet_addon.verification.verify import Verification, verify_points

from test_verification_scene import one_thread  # noqa: F401 (a fixture)
from test_verification_scene import plane_points, plane_scene, sphere_directions, sphere_scene

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.mark.parametrize("change", [dict(patch_size=6), dict(patch_size=1), dict(step_vox=0), dict(step_vox=5.0),
                                    dict(ncc_min=1.5), dict(min_source_views=9), dict(top_k=0),
                                    dict(angle_min_deg=80.0), dict(zbuffer_scale=0), dict(chunk_size=0)])
def test_unusable_settings_are_refused(change):
    s = plane_scene()
    with pytest.raises(InputError):
        verify_points(np.zeros((1, 3)), s.cameras, s.images, s.voxel_size, VerificationSettings(**change))


def test_settings_are_frozen_and_default_valid():
    settings = VerificationSettings()
    settings.validate()
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.patch_size = 5


def test_no_points_give_an_empty_result_and_a_bad_voxel_is_refused():
    s = plane_scene()
    r = verify_points(np.zeros((0, 3)), s.cameras, s.images, s.voxel_size)
    assert r.positions.shape == (0, 3) and r.moved.shape == (0,) and r.view_count.dtype == torch.int64
    with pytest.raises(InputError, match="voxel_size"):
        verify_points(np.zeros((1, 3)), s.cameras, s.images, 0.0)
    with pytest.raises(InputError, match="8 cameras but 7 images"):
        verify_points(np.zeros((0, 3)), s.cameras, s.images[:7], s.voxel_size)


def test_rgb_uint8_photos_and_torch_points_give_the_grey_float_result():
    s = plane_scene()
    pts = plane_points(s.voxel_size, half=0.2, z=0.5 * s.voxel_size)
    rgb = [np.repeat((im * 255 + 0.5).astype(np.uint8)[..., None], 3, axis=2) for im in s.images]
    a = verify_points(torch.tensor(pts), s.cameras, rgb, s.voxel_size)
    b = verify_points(pts, s.cameras, s.images, s.voxel_size)
    assert a.positions.dtype == torch.float64 and a.moved.all() and b.moved.all()
    assert torch.allclose(a.positions, b.positions, atol=0.05 * s.voxel_size)  # 8-bit rounding apart
    out = a.to_numpy()
    assert set(out) == {f.name for f in dataclasses.fields(Verification)} and out["positions"].shape == pts.shape


def test_a_scene_far_from_the_world_origin_refines_as_well():
    # the plane scene moved by 10⁵: float32 world coordinates would have a 0.1-voxel grain there;
    # the positions come back in float64
    s = plane_scene()
    shift = np.array([1.0e5, -2.0e5, 3.0e4])
    cams = [Camera(c.name, c.K, c.R, c.t - c.R @ shift, c.width, c.height) for c in s.cameras]
    pts = plane_points(s.voxel_size, half=0.25, z=0.6 * s.voxel_size)
    near = verify_points(pts, s.cameras, s.images, s.voxel_size)
    far = verify_points(pts + shift, cams, s.images, s.voxel_size)
    assert torch.equal(near.moved, far.moved) and near.moved.all()
    err = np.abs(far.positions.double().numpy() - shift - near.positions.double().numpy())
    assert err.max() < 0.05 * s.voxel_size


def test_chunking_gives_the_same_result_as_one_chunk():
    s = plane_scene()
    pts = plane_points(s.voxel_size)
    pts[:, 2] = np.random.default_rng(0).uniform(-1.0, 1.0, len(pts)) * s.voxel_size
    rng = np.random.default_rng(1)
    above = rng.uniform([-0.5, -0.5, 0.2], [0.5, 0.5, 0.6], (20, 3))
    below = rng.uniform([-0.3, -0.3, -1.0], [0.3, 0.3, -0.7], (20, 3))  # > 10 voxels under the points
    strays = np.concatenate([above, below])
    pts = np.concatenate([pts, strays])
    one = verify_points(pts, s.cameras, s.images, s.voxel_size, VerificationSettings(chunk_size=100_000))
    many = verify_points(pts, s.cameras, s.images, s.voxel_size, VerificationSettings(chunk_size=97))
    assert torch.equal(one.moved, many.moved) and torch.equal(one.view_count, many.view_count)
    assert torch.equal(one.reference, many.reference)
    for name in ("positions", "score", "peak_score", "texture", "normals"):
        assert torch.allclose(getattr(one, name), getattr(many, name), atol=1e-5), name
    assert one.moved.sum() > 0.3 * len(pts) and (one.view_count[-20:] == 0).all()  # something to compare


def test_throughput_on_one_thread():
    # 8 views (the sphere's upper ring) and its ~3500 surface points plus a ~1400-point shell
    s = sphere_scene()
    d = sphere_directions(s.voxel_size)
    pts = np.concatenate([d, d[d[:, 0] > 0.2] * (1 + 2.5 * s.voxel_size)])
    rates = {}
    for label, settings in (("default (step 0.2 voxel)", VerificationSettings()),
                            ("step 0.5 voxel", VerificationSettings(step_vox=0.5))):
        t0 = time.perf_counter()
        r = verify_points(pts, s.cameras[:8], s.images[:8], s.voxel_size, settings)
        rates[label] = len(pts) / (time.perf_counter() - t0)
        assert r.moved.any()
    print(f"\nverification throughput, 1 thread, {len(pts)} points, 8 views, 160×120: "
          + ", ".join(f"{k}: {v:.0f} points/s" for k, v in rates.items()))
