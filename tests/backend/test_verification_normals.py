"""Verification normals: the voxel-hash neighbours, PCA normals on a plane and a voxelised
sphere, and their orientation towards the views."""
import numpy as np
import torch

from surfacenet_addon.verification.normals import estimate_normals, neighbour_offsets, orient_normals, voxel_neighbours

from test_verification_scene import sphere_directions


def lattice(n=5, spacing=0.1):
    """An n × n square of points in the plane z = 0.3, spacing apart."""
    g = np.arange(n) * spacing
    x, y = np.meshgrid(g, g, indexing="ij")
    return torch.tensor(np.stack([x.ravel(), y.ravel(), np.full(x.size, 0.3)], 1), dtype=torch.float32)


def test_offsets_fill_the_ball_of_the_radius():
    offs = neighbour_offsets(2)
    assert len(offs) == 33  # 1 + 6 + 12 + 8 + 6: |o|² ≤ 4
    assert (offs == 0).all(1).sum() == 1 and ((offs**2).sum(1) <= 4).all()


def test_neighbours_are_the_lattice_points_within_the_radius():
    pts = lattice()
    nbr = voxel_neighbours(pts, 0.1, radius_vox=2)
    centre, corner = 12, 0  # (2, 2) and (0, 0) of the 5 × 5 square
    assert (nbr[centre] >= 0).sum() == 13  # in-plane offsets with dx² + dy² ≤ 4
    assert (nbr[corner] >= 0).sum() == 6  # (0,0) (1,0) (2,0) (0,1) (1,1) (0,2)
    found = pts[nbr[centre][nbr[centre] >= 0]]
    assert ((found - pts[centre]).norm(dim=1) <= 0.2 + 1e-6).all()


def test_plane_normals_are_exact_and_an_isolated_point_has_none():
    tilt = torch.tensor([[1.0, 0, 0], [0, 0.8, -0.6], [0, 0.6, 0.8]])  # a rotation about x
    pts = torch.cat([lattice(7) @ tilt.T, torch.tensor([[5.0, 5.0, 5.0]])])
    n = estimate_normals(pts, 0.1)
    expected = tilt @ torch.tensor([0.0, 0.0, 1.0])
    assert torch.allclose((n[:-1] @ expected).abs(), torch.ones(49), atol=1e-4)
    assert (n[-1] == 0).all()


def test_sphere_normals_are_radial_within_a_few_degrees():
    d = sphere_directions(0.06)
    pts = torch.tensor(d, dtype=torch.float32)
    n = estimate_normals(pts, 0.06, radius_vox=2)
    err = np.degrees(np.arccos(np.clip(np.abs((n * pts).sum(1).numpy()), 0, 1)))
    assert np.median(err) < 2.0 and np.percentile(err, 99) < 6.0


def test_normals_chunked_equal_one_chunk():
    pts = torch.tensor(sphere_directions(0.1), dtype=torch.float32)
    assert torch.allclose(estimate_normals(pts, 0.1, chunk_size=37), estimate_normals(pts, 0.1), atol=1e-6)


def test_orientation_follows_the_viewing_side_and_fills_undetermined_normals():
    normals = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    towards = torch.tensor([[0.0, 0.3, 2.0], [0.0, 0.3, -2.0], [0.0, 3.0, 4.0], [0.0, 0.0, 0.0]])
    out = orient_normals(normals, towards)
    assert torch.allclose(out, torch.tensor([[0, 0, 1.0], [0, 0, -1], [0, 0.6, 0.8], [1, 0, 0]]))
