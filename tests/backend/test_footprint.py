"""Shrinking photos whose voxels span more pixels than the network was trained on."""
import dataclasses

import numpy as np
import pytest

from e2e_fixtures import tiny_scene, untrained_weights
from surfacenet_addon.geometry.camera import Camera, pixel_ids, project
from surfacenet_addon.geometry.footprint import (
    TRAINED_FOOTPRINT_MAX,
    match_footprints,
    scaled_camera,
    shrink_factor,
    shrink_image,
    voxel_footprint,
)
from surfacenet_addon.pipeline import reconstruct


def _camera(f=100.0, W=160, H=120):
    return Camera("c", [[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]], np.eye(3), [0, 0, 0], W, H)


def test_footprint_is_focal_times_voxel_over_depth():
    cam = _camera(f=100.0)
    assert voxel_footprint(cam, [0.3, 0.1, 2.0], 0.1) == pytest.approx(5.0)
    assert voxel_footprint(cam, [0, 0, -1.0], 0.1) == 0.0  # behind the camera


def test_shrink_factor_is_the_smallest_that_fits_the_trained_range():
    assert TRAINED_FOOTPRINT_MAX == 5.0
    assert [shrink_factor(f) for f in (0.5, 4.9, 5.0, 5.1, 10.0, 11.4, 0.0)] == [1, 1, 1, 2, 2, 3, 1]


def test_a_shrunk_camera_projects_to_the_same_place_in_the_smaller_image():
    cam = _camera(f=300.0, W=161, H=121)
    small = scaled_camera(cam, 3)
    assert (small.width, small.height) == (54, 40)
    pts = np.random.default_rng(0).uniform([-0.5, -0.4, 1.5], [0.5, 0.4, 3.0], (500, 3))
    uv, _ = project(pts, cam.K, cam.R, cam.t)
    uv_s, _ = project(pts, small.K, small.R, small.t)
    np.testing.assert_allclose(uv_s, uv * [54 / 161, 40 / 121], rtol=1e-12, atol=1e-9)
    ids = pixel_ids(pts, small.K, small.R, small.t, small.width, small.height)
    assert ids.max() < 54 * 40 and (ids >= 0).mean() > 0.5
    assert scaled_camera(cam, 1) is cam


def test_shrinking_averages_the_pixels_a_new_pixel_covers():
    cam = scaled_camera(_camera(W=8, H=6), 2)
    img = np.zeros((6, 8, 3), np.uint8)
    img[:, ::2] = 200  # columns alternate 200, 0: every 2×2 block averages to 100
    out = shrink_image(img, cam)
    assert out.shape == (3, 4, 3) and np.all(out == 100)


def test_match_footprints_summarises_what_it_changed():
    cams = [_camera(f=100.0), _camera(f=400.0)]
    used, summary = match_footprints(cams, [0, 0, 2.0], 0.1)  # 5 px and 20 px
    assert used[0] is cams[0] and used[1].width == 40
    assert voxel_footprint(used[1], [0, 0, 2.0], 0.1) == pytest.approx(5.0)
    assert summary["views_shrunk"] == 1 and summary["shrink_factors"] == [1, 4]


def test_a_coarse_voxel_runs_on_shrunk_photos(tmp_path):
    job = tiny_scene(tmp_path, size=(192, 144))  # twice the usual resolution: voxels span ~5.9 px
    job = job.with_config(weights=untrained_weights(tmp_path))
    rec = reconstruct(job.with_config(threads=1))
    fp = rec.report["footprint"]
    assert fp["views_shrunk"] == len(job.cameras) and fp["shrink_factors"] == [2]
    assert fp["footprint_px_median"] > TRAINED_FOOTPRINT_MAX >= fp["footprint_px_median_used"]
    # the candidates' rays are pixels of the shrunk photos
    W, H = round(job.cameras[0].width / 2), round(job.cameras[0].height / 2)
    assert rec.cache.voxel_rays.max() < W * H
    full = reconstruct(job.with_config(threads=1, match_footprint=False))
    assert full.report["footprint"]["views_shrunk"] == 0
    assert full.report["footprint"]["footprint_px_median_used"] == fp["footprint_px_median"]
    assert full.cache.voxel_rays.max() >= W * H


def test_the_panel_note_says_the_footprint_and_warns_below_a_pixel():
    from surfacenet_addon.geometry.footprint import footprint_note

    cams = [_camera(f=100.0), _camera(f=120.0), _camera(f=400.0)]
    line, warning = footprint_note(cams, [0, 0, 2.0], 0.1)  # 5, 6 and 20 px: median 6
    assert line == "A voxel spans 6.0 px in the photos (shrunk 2× to fit)" and warning == ""
    line, warning = footprint_note(cams, [0, 0, 2.0], 0.005)  # median 0.3 px
    assert line == "A voxel spans 0.3 px in the photos" and "smaller than a pixel" in warning
    assert footprint_note(cams, [0, 0, -2.0], 0.1) == ("", "")  # behind every camera
