"""Verification depth search: the search grid and its sub-step peak, and on rendered scenes
the whole stage: an offset surface comes back, a flat region stays, a stray shell in front of
a sphere scores low (and mostly comes back to the surface) while the sphere scores high, and
points inside it are seen by no view."""
import functools

import numpy as np
import pytest
import torch

from surfacenet_addon.verification.refine import parabolic_peak, search_offsets
from surfacenet_addon.verification.settings import VerificationSettings
from surfacenet_addon.verification.verify import verify_points

from test_verification_scene import one_thread  # noqa: F401 (a fixture)
from test_verification_scene import FLAT_X, plane_points, plane_scene, sphere_directions, sphere_scene

pytestmark = pytest.mark.usefixtures("one_thread")
SETTINGS = VerificationSettings()


def test_search_grid_is_symmetric_around_the_given_position():
    s = search_offsets(4.0, 0.2)
    assert len(s) == 41 and s[20] == 0 and torch.allclose(s, -s.flip(0)) and abs(s[-1] - 4.0) < 1e-6
    assert torch.allclose(search_offsets(1.0, 0.3), torch.tensor([-0.9, -0.6, -0.3, 0.0, 0.3, 0.6, 0.9]))


def test_parabolic_peak_finds_the_vertex_between_steps_and_refuses_the_edges():
    x = torch.arange(11, dtype=torch.float32)
    scores = torch.stack([1 - 0.01 * (x - 6.3) ** 2, x / 10, torch.full_like(x, -1.0)])
    pos, value, interior = parabolic_peak(scores)
    assert abs(pos[0] - 6.3) < 1e-4 and abs(value[0] - scores[0, 6]) < 1e-6
    assert interior.tolist() == [True, False, False]  # rising to the end; flat (unscorable)
    assert pos[1] == 10 and pos[2] == 0


@functools.lru_cache(maxsize=None)
def offset_plane():
    """The plane scene's points moved 0.7 voxel off the plane, alternately up (towards the
    cameras) and down, and what verification makes of them."""
    s = plane_scene()
    pts = plane_points(s.voxel_size)
    sign = np.where(np.arange(len(pts)) % 2 == 0, 1.0, -1.0)
    pts[:, 2] = 0.7 * s.voxel_size * sign
    return pts, verify_points(pts, s.cameras, s.images, s.voxel_size, SETTINGS)


def test_points_off_a_textured_surface_come_back_to_it():
    pts, r = offset_plane()
    vs = plane_scene().voxel_size
    textured = pts[:, 0] < FLAT_X - 0.2  # patches wholly on the texture
    err = np.abs(r.positions[:, 2].numpy()) / vs
    assert np.median(err[textured]) < 0.15 and np.percentile(err[textured], 90) < 0.3
    assert r.moved[textured].float().mean() > 0.95
    assert (r.peak_score[textured] >= SETTINGS.ncc_min).float().mean() > 0.95
    assert (r.view_count[textured] == 8).float().mean() > 0.9  # the corners leave some frames
    print(f"\nplane: |error| median {np.median(err[textured]):.3f} voxel (was 0.7), "
          f"peak NCC median {r.peak_score[textured].median():.3f}, score at the given depth "
          f"{r.score[textured].median():.3f}")


def test_low_texture_points_keep_the_networks_position():
    pts, r = offset_plane()
    flat = pts[:, 0] > FLAT_X + 0.2
    assert flat.sum() > 50
    assert not r.moved[flat].any()
    assert (r.texture[flat] < SETTINGS.texture_min).all()
    assert torch.equal(r.positions[flat], torch.tensor(pts[flat], dtype=torch.float64))  # to the last bit
    assert (r.offset_vox[flat] == 0).all()


@functools.lru_cache(maxsize=None)
def sphere_with_strays():
    """The sphere's voxel surface (exact positions), a stray shell 2.5 voxels in front of its
    +x half, and points 10 voxels inside it; labels 0, 1, 2; and verification's result."""
    s = sphere_scene()
    d = sphere_directions(s.voxel_size)
    shell = d[d[:, 0] > 0.2] * (1 + 2.5 * s.voxel_size)
    inner = d[::8] * 0.4
    pts = np.concatenate([d, shell, inner])
    labels = np.repeat([0, 1, 2], [len(d), len(shell), len(inner)])
    return pts, labels, verify_points(pts, s.cameras, s.images, s.voxel_size, SETTINGS)


def test_a_stray_shell_scores_low_where_the_surface_scores_high():
    pts, labels, r = sphere_with_strays()
    surface, shell = labels == 0, labels == 1
    score = r.score.numpy()
    assert np.median(score[surface]) > 0.9 and (score[surface] >= SETTINGS.ncc_min).mean() > 0.7
    assert np.median(score[shell]) < 0.2 and (score[shell] >= SETTINGS.ncc_min).mean() < 0.02
    # the search finds the surface behind the shell for most of it
    vs = sphere_scene().voxel_size
    radial = np.abs(np.linalg.norm(r.positions.numpy(), axis=1) - 1.0) / vs
    moved = r.moved.numpy()
    assert (moved & shell).sum() > 0.4 * shell.sum()
    assert np.median(radial[moved & shell]) < 0.2 and np.median(radial[moved & surface]) < 0.2
    print(f"\nsphere: score median surface {np.median(score[surface]):.3f}, shell {np.median(score[shell]):.3f}; "
          f"shell moved {moved[shell].mean():.0%}, then {np.median(radial[moved & shell]):.3f} voxel off")


def test_points_inside_a_closed_object_are_seen_by_no_view():
    pts, labels, r = sphere_with_strays()
    assert (r.view_count[labels == 2] == 0).all() and not r.moved[labels == 2].any()
    assert (r.score[labels == 2] == -1).all()
    assert (r.view_count[labels == 0] >= 3).float().mean() > 0.95  # 16 views around, about 5 see each point
