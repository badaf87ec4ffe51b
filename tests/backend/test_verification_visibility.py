"""Verification visibility: the points' own z-buffer, occlusion within a depth tolerance,
the facing test; the far side and the inside of a closed object."""
import numpy as np
import torch

from surfacenet_addon.verification.views import view_stack
from surfacenet_addon.verification.visibility import depth_buffers, facing, mean_view_direction, unoccluded

from test_verification_scene import camera_at, sphere_directions, sphere_scene

VOXEL = 0.06


def test_buffer_keeps_the_nearest_depth_and_spreads_it_one_bin():
    # camera on −x looking at the origin, 160 × 120: the principal point is pixel (80, 60),
    # bin (15, 20) of a quarter-resolution buffer
    cam = camera_at((-4.0, 0.0, 0.0))
    views = view_stack([cam], [np.zeros((120, 160))])
    pts = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # the origin hides the point behind it
    buf = depth_buffers(views, pts, scale=0.25)[0]
    assert buf.shape == (30, 40)
    assert buf[15, 20] == 4.0 and buf[14, 21] == 4.0 and buf[16, 19] == 4.0  # its 3 × 3 neighbours
    assert torch.isinf(buf[15, 22]) and torch.isinf(buf[13, 20])
    seen = unoccluded(views, pts, depth_buffers(views, pts), voxel_size=0.1, tol_vox=8.0)
    assert seen[:, 0].tolist() == [False, True]  # 10 voxels behind: occluded
    seen = unoccluded(views, pts, depth_buffers(views, pts), voxel_size=0.1, tol_vox=12.0)
    assert seen[:, 0].tolist() == [True, True]  # within a 12-voxel tolerance: one surface


def test_far_side_and_inside_of_a_sphere_are_not_seen():
    scene = sphere_scene()
    views = view_stack(scene.cameras, scene.images)
    d = sphere_directions(VOXEL)
    inner = d[::8] * 0.4  # 10 voxels inside the surface
    shell = d[d[:, 0] > 0.2] * (1 + 2.5 * VOXEL)  # a stray shell 2.5 voxels in front
    pts = torch.tensor(np.concatenate([d, inner, shell]), dtype=torch.float32)
    seen = unoccluded(views, pts, depth_buffers(views, pts), VOXEL)
    surface, inside = seen[: len(d)], seen[len(d) : len(d) + len(inner)]
    n = torch.tensor(d, dtype=torch.float32)  # the true normals
    to_cam = views.centres[None] - n[:, None]
    cos = (to_cam * n[:, None]).sum(-1) / to_cam.norm(dim=-1)  # (N, V) of the viewing angle
    # the far side, in every view; just past the silhouette it lies within the tolerance of
    # the near side, which the facing test takes care of
    assert not surface[cos < -0.2].any()
    assert surface[cos > 0.3].all()  # the near side up to 72° off the normal, even beneath the shell
    assert surface[cos > 0.05].float().mean() > 0.85  # grazing views lose some to the min filter
    assert not inside.any()
    shell_cos = cos[d[:, 0] > 0.2]
    assert seen[len(d) + len(inner) :][shell_cos > 0.3].all()  # the shell is a near surface too
    # the facing test (here with the true normals) leaves the z-buffer's grazing extras out
    visible = surface & facing(views, n, n, margin=0.05)
    assert not visible[cos <= 0.05].any() and visible[cos > 0.3].all()


def test_mean_view_direction_points_to_the_cameras_that_see():
    cams = [camera_at((0.0, 0.0, 4.0)), camera_at((4.0, 0.0, 0.0))]
    views = view_stack(cams, [np.zeros((120, 160))] * 2)
    pts = torch.zeros(2, 3)
    seen = torch.tensor([[True, False], [True, True]])
    d = mean_view_direction(views, pts, seen, chunk_size=1)
    assert torch.allclose(d, torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]]), atol=1e-6)
