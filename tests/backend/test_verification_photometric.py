"""Verification photo-consistency: NCC and its aggregate, the choice of reference and source
views, the tangent-plane patch geometry, and scores on a rendered plane."""
import math

import numpy as np
import torch

from surfacenet_addon.verification.photometric import (best_k_mean, patch_offsets, plane_distances,
                                                       reference_patches, reference_views, source_patches,
                                                       source_views, zero_mean_ncc)
from surfacenet_addon.verification.views import view_stack

from test_verification_scene import camera_at, plane_points, plane_scene


def test_ncc_ignores_gain_and_offset_and_is_zero_on_a_flat_patch():
    ref = torch.rand(3, 49, generator=torch.Generator().manual_seed(0))
    src = torch.stack([0.5 * ref + 0.2, 1.0 - ref, torch.full_like(ref, 0.4)], 1)  # (3, S=3, 49)
    ncc = zero_mean_ncc(ref, src)
    assert torch.allclose(ncc[:, 0], torch.ones(3), atol=1e-5)
    assert torch.allclose(ncc[:, 1], -torch.ones(3), atol=1e-5)
    assert (ncc[:, 2] == 0).all()
    assert (zero_mean_ncc(torch.full((1, 49), 0.3), src[:1]) == 0).all()


def test_best_k_mean_takes_the_best_valid_views_and_needs_enough_of_them():
    scores = torch.tensor([[0.9, 0.1, 0.8, 0.95], [0.9, 0.1, 0.8, 0.95]])[:, :, None]  # (2, M=4, S=1)
    ok = torch.tensor([[True, True, True, False], [False, False, True, False]])[:, :, None]
    out = best_k_mean(scores, ok, k=2, min_views=2)
    assert torch.allclose(out[:, 0], torch.tensor([0.85, -1.0]))  # the 0.95 is not valid
    assert torch.allclose(best_k_mean(scores, ok, k=5, min_views=1)[:, 0], torch.tensor([0.6, 0.8]))


def ring_views(angles_deg, radius=4.0):
    """Cameras on a circle in the xz-plane around the origin, angle 0 on +z."""
    cams = [camera_at((radius * math.sin(math.radians(a)), 0.0, radius * math.cos(math.radians(a))), name=f"a{a}")
            for a in angles_deg]
    return view_stack(cams, [np.zeros((120, 160))] * len(cams))


def test_reference_is_the_most_head_on_view_and_sources_keep_to_the_angle_range():
    views = ring_views([40.0, -10.0, 1.0, 30.0, 80.0, -85.0])
    p = torch.zeros(1, 3)
    n = torch.tensor([[0.0, 0.0, 1.0]])
    visible = torch.ones(1, 6, dtype=torch.bool)
    ref = reference_views(views, p, n, visible)
    assert ref.tolist() == [2]  # 1° off the normal
    src, ok = source_views(views, p, n, visible, ref, count=3, angle_min_deg=3.0, angle_max_deg=75.0)
    # by head-on-ness: −10° (11° from the reference), 30° (29°), 40° (39°); 80° is 79° away
    assert src[0][ok[0]].tolist() == [1, 3, 0]
    src, ok = source_views(views, p, n, visible, ref, count=8, angle_min_deg=3.0, angle_max_deg=75.0)
    assert sorted(src[0][ok[0]].tolist()) == [0, 1, 3] and src.shape == (1, 6)
    visible[0, 2] = False
    assert reference_views(views, p, n, visible).tolist() == [1]
    assert reference_views(views, p, n, torch.zeros_like(visible)).tolist() == [-1]


def test_patch_spans_one_reference_pixel_a_sample_and_lies_on_the_moved_tangent_plane():
    views = ring_views([20.0, -15.0])
    p = torch.tensor([[0.1, 0.05, 0.0]])
    n = torch.tensor([[0.0, 0.6, 0.8]])
    ref = torch.tensor([0])
    uv, _, ok = reference_patches(views, p, ref, 7)
    centre = uv[0, 24]
    assert ok.all() and torch.allclose(uv[0] - centre, patch_offsets(7))
    offsets = torch.tensor([-0.1, 0.0, 0.25])
    rays, lam = plane_distances(views, p, n, ref, uv, offsets)
    hits = views.centres[0] + lam[0, :, :, None] * rays[0]  # (S, 49, 3)
    unit = (p[0] - views.centres[0]) / (p[0] - views.centres[0]).norm()
    assert torch.allclose(hits[1, 24], p[0], atol=1e-5)  # the centre sample is the point
    for s, delta in enumerate(offsets):
        assert torch.allclose(hits[s, 24], p[0] + delta * unit, atol=1e-5)  # moved along the ray
        assert torch.allclose((hits[s] - hits[s, 24]) @ n[0], torch.zeros(49), atol=1e-5)  # on the plane
    # projected back into the reference view, every hit is its own pixel
    x = hits.reshape(-1, 3) @ views.R[0].T + views.t[0]
    back = (x @ views.K[0].T)[:, :2] / x[:, 2:]
    assert torch.allclose(back.reshape(3, 49, 2), uv[0].expand(3, 49, 2), atol=1e-3)


def test_surface_patches_agree_across_views_and_a_displaced_patch_does_not():
    s = plane_scene()
    views = view_stack(s.cameras, s.images)
    p = torch.tensor(plane_points(s.voxel_size, half=0.25), dtype=torch.float32)  # textured part
    n = torch.tensor([[0.0, 0.0, 1.0]]).expand_as(p)
    ref = torch.zeros(len(p), dtype=torch.int64)
    uv, ref_values, ok = reference_patches(views, p, ref, 7)
    rays, lam = plane_distances(views, p, n, ref, uv, torch.tensor([0.0, 1.5 * s.voxel_size]))
    values, inside = source_patches(views, views.centres[ref], rays, lam, torch.full_like(ref, 3))
    assert ok.all() and inside.all()
    ncc = zero_mean_ncc(ref_values, values)
    assert ncc[:, 0].median() > 0.95 and ncc[:, 1].median() < 0.5
    # sampling a patch half outside its source: not inside
    far = torch.tensor([[3.0, 3.0, 0.0]])
    uv, _, ok = reference_patches(views, far, torch.tensor([0]), 7)
    assert not ok.any()
