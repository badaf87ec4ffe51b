"""The mesh from the probability field (surface_mesh.py) and its PLY (ply.write_mesh_ply)."""
from __future__ import annotations

import numpy as np
import pytest

from surfacenet_addon.job import Params
from surfacenet_addon.io.ply import read_ply, write_mesh_ply
from surfacenet_addon.io.result_cache import ResultCache
from surfacenet_addon.extraction.surface_extraction import Extractor
from surfacenet_addon.extraction.surface_mesh import MeshBuilder, MeshSettings, surface_mesh, surface_nets

CENTRE = np.array([16.3, 15.8, 16.1])
RADIUS = 9.0
SIGMA = 1.0  # the band's width: p = exp(−d² / 2σ²), about 3 voxels above 0.5 as SurfaceNet's
RED, BLUE = (200, 30, 20), (10, 40, 220)


def _closed_and_oriented(faces: np.ndarray) -> bool:
    """Every directed edge once, and its reverse too: a closed, consistently oriented surface."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
    n = int(faces.max()) + 1
    fwd, rev = e[:, 0] * n + e[:, 1], e[:, 1] * n + e[:, 0]
    return len(np.unique(fwd)) == len(fwd) and bool(np.isin(rev, fwd).all())


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    return float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6)


def _sphere_cache(blob: bool = False, voxel_size: float = 0.5) -> ResultCache:
    """One 32³ cube (margin 3) holding a spherical probability band, red above the centre and
    blue below; with blob, a lone voxel of p = 0.95 far from the sphere."""
    s, m = 32, 3
    g = np.stack(np.meshgrid(*[np.arange(s)] * 3, indexing="ij"), -1).reshape(-1, 3)
    d = np.linalg.norm(g - CENTRE, axis=1) - RADIUS
    p = np.exp(-(d**2) / (2 * SIGMA**2))
    keep = p > 0.1
    if blob:
        p[(g == [28, 5, 5]).all(1)] = 0.95
        keep |= (g == [28, 5, 5]).all(1)
    g, p = g[keep], p[keep]
    colors = np.where((g[:, 2] > CENTRE[2])[:, None], RED, BLUE).astype(np.uint8)
    M = len(g)
    return ResultCache(
        voxel_size=voxel_size, floor=0.1, origin=np.array([1.0, 2.0, 3.0]), grid_shape=np.array([s] * 3),
        cube_size=s, cube_margin=m, cube_origins=np.zeros((1, 3), np.int32),
        cube_pairs=np.array([[[0, 1]]], np.int16), cube_pair_weights=np.ones((1, 1), np.float32),
        voxel_coords=g.astype(np.int32), voxel_cube=np.zeros(M, np.int32),
        voxel_core=((g >= m) & (g < s - m)).all(1), voxel_pair_probs=p[:, None].astype(np.float16),
        voxel_rays=np.full((M, 2), -1, np.int32), voxel_colors=colors,
        camera_names=np.array(["a", "b"]), cube_done=np.ones(1, bool),
    )


def _to_voxels(cache: ResultCache, world: np.ndarray) -> np.ndarray:
    return (world - cache.origin) / cache.voxel_size


def test_surface_nets_of_a_solid_ball_is_closed_outward_and_on_the_sphere():
    g = np.stack(np.meshgrid(*[np.arange(-12, 13)] * 3, indexing="ij"), -1).reshape(-1, 3)
    r = np.linalg.norm(g - 0.3, axis=1)
    keep = r < 11
    v, f, c = surface_nets(g[keep], 8.0 - r[keep], np.full((keep.sum(), 3), 7), missing=-1.0)
    assert _closed_and_oriented(f)
    # Outward normals: the signed volume is the ball's (positive).
    assert _signed_volume(v, f) == pytest.approx(4 / 3 * np.pi * 8.0**3, rel=0.03)
    assert np.abs(np.linalg.norm(v - 0.3, axis=1) - 8.0).max() < 0.1
    assert np.all(c == 7)


def test_mesh_of_a_spherical_band_lies_on_its_iso_surface():
    cache = _sphere_cache()
    tau = 0.7
    mesh = surface_mesh(cache, Params(tau=tau, gamma=0.0, nv=1), MeshSettings(pull=0.0))
    assert len(mesh) > 1000 and mesh.faces.dtype == np.int32
    d = np.linalg.norm(_to_voxels(cache, mesh.vertices) - CENTRE, axis=1) - RADIUS
    # A surface probability's iso-surface is a shell on both sides of the band, at the
    # distance where p = τ: within a fraction of a voxel of the true surface. Where a cell
    # spans the band, its one vertex averages both sheets' crossings (the sheets pinch).
    iso = SIGMA * np.sqrt(-2 * np.log(tau))
    assert np.mean(np.abs(np.abs(d) - iso) < 0.2) > 0.97, (np.abs(d).min(), np.abs(d).max(), iso)
    assert np.abs(d).max() < 0.9
    assert (d > 0).mean() == pytest.approx(0.5, abs=0.1)  # both sheets
    assert _closed_and_oriented(mesh.faces)
    # Normals point from high to low p: the outer sheet outwards, the inner one inwards, so the
    # shell's volume is the band's (the difference of two balls), positive.
    vol = _signed_volume(_to_voxels(cache, mesh.vertices), mesh.faces)
    expect = 4 / 3 * np.pi * ((RADIUS + iso) ** 3 - (RADIUS - iso) ** 3)
    assert vol == pytest.approx(expect, rel=0.1)


def test_the_pull_lays_the_sheets_near_the_band_centre():
    cache = _sphere_cache()
    params = Params(tau=0.7, gamma=0.0, nv=1)
    iso = surface_mesh(cache, params, MeshSettings(pull=0.0))
    pulled = surface_mesh(cache, params)  # the default pull, 3/4
    assert len(iso.vertices) == len(pulled.vertices) and len(iso) == len(pulled)  # the same vertices, moved
    d_iso = np.linalg.norm(_to_voxels(cache, iso.vertices) - CENTRE, axis=1) - RADIUS
    d = np.linalg.norm(_to_voxels(cache, pulled.vertices) - CENTRE, axis=1) - RADIUS
    assert np.abs(d).mean() < 0.6 * np.abs(d_iso).mean(), (np.abs(d).mean(), np.abs(d_iso).mean())
    assert np.mean(np.sign(d) == np.sign(d_iso)) > 0.95  # the sheets stay on their sides
    # Voxel-centre points give voxel-centre meshes: no pull there.
    blocky = surface_mesh(cache, Params(tau=0.7, gamma=0.0, nv=1, subvoxel=False))
    assert np.allclose(_to_voxels(cache, blocky.vertices) % 1.0, 0.5)
    with pytest.raises(Exception, match="pull"):
        surface_mesh(cache, params, MeshSettings(pull=1.5))


def test_vertex_colours_come_from_the_voxels_beside_them():
    cache = _sphere_cache()
    mesh = surface_mesh(cache, Params(tau=0.7, gamma=0.0, nv=1))
    z = _to_voxels(cache, mesh.vertices)[:, 2]
    above, below = z > CENTRE[2] + 1.5, z < CENTRE[2] - 1.5
    assert np.all(mesh.colors[above] == RED)
    assert np.all(mesh.colors[below] == BLUE)
    mixed = ~above & ~below & np.all(mesh.colors != RED, 1) & np.all(mesh.colors != BLUE, 1)
    assert mixed.any()  # at the equator vertices average both


def test_small_islands_are_removed():
    cache = _sphere_cache(blob=True)
    params = Params(tau=0.7, gamma=0.0, nv=1)
    lone = np.array([28, 5, 5])
    kept = surface_mesh(cache, params, MeshSettings(min_island_faces=0))
    cleaned = surface_mesh(cache, params, MeshSettings(min_island_faces=100))
    near = lambda m: (np.linalg.norm(_to_voxels(cache, m.vertices) - lone, axis=1) < 1.5).sum()  # noqa: E731
    assert near(kept) == 8  # a single voxel's closed octahedron: one vertex per cell around it
    assert near(cleaned) == 0
    assert len(kept) - len(cleaned) == 12  # its 6 quads
    assert _closed_and_oriented(cleaned.faces)


def test_the_field_is_the_points_neighbourhood():
    cache = _sphere_cache()
    builder = MeshBuilder(Extractor(cache))
    row = int(np.flatnonzero(cache.voxel_core)[100])
    for r in (0, 1, 2):
        near = builder._near(np.array([row]), r)
        dist = np.abs(cache.voxel_coords[near] - cache.voxel_coords[row]).max(1)
        assert dist.max() == r and cache.voxel_core[near].all()
        # every core row of the cache within r voxels, and only those
        want = cache.voxel_core & (np.abs(cache.voxel_coords - cache.voxel_coords[row]).max(1) <= r)
        assert sorted(near) == list(np.flatnonzero(want))
    # A field with nothing inside gives no surface.
    v, f, c = surface_nets(cache.voxel_coords, -np.ones(cache.n_voxels), cache.voxel_colors, missing=-1.0)
    assert v.shape == (0, 3) and f.shape == (0, 3) and c.shape == (0, 3)


def test_voxel_centre_option_and_adaptive_threshold():
    cache = _sphere_cache()
    blocky = surface_mesh(cache, Params(tau=0.7, gamma=0.0, nv=1, subvoxel=False))
    frac = _to_voxels(cache, blocky.vertices) % 1.0
    assert np.allclose(frac, 0.5)  # cell centres
    adaptive = surface_mesh(cache, Params(tau=0.7, gamma=0.0, nv=1, beta=6.0))
    assert len(adaptive) > 1000 and _closed_and_oriented(adaptive.faces)


def test_live_builder_equals_one_shot():
    cache = _sphere_cache()
    builder = MeshBuilder(Extractor(cache))
    for tau in (0.6, 0.8):
        params = Params(tau=tau, gamma=0.0, nv=1)
        a, b = builder.build(params), surface_mesh(cache, params)
        assert np.allclose(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
        assert np.array_equal(a.colors, b.colors)


def test_settings_are_checked():
    with pytest.raises(Exception, match="neighbourhood"):
        surface_mesh(_sphere_cache(), Params(), MeshSettings(neighbourhood=9))


def test_mesh_ply_round_trip(tmp_path):
    cache = _sphere_cache()
    mesh = surface_mesh(cache, Params(tau=0.7, gamma=0.0, nv=1))
    path = str(tmp_path / "mesh.ply")
    write_mesh_ply(path, mesh.vertices, mesh.faces, mesh.colors)
    pts, cols, _ = read_ply(path)
    assert np.allclose(pts, mesh.vertices, atol=1e-5) and np.array_equal(cols, mesh.colors)
    raw = open(path, "rb").read()
    head = raw[: raw.index(b"end_header\n") + len(b"end_header\n")].decode()
    assert f"element face {len(mesh)}" in head and "property list uchar int vertex_indices" in head
    body = np.frombuffer(raw, np.uint8, offset=len(head) + len(pts) * 15)
    faces = np.frombuffer(body.tobytes(), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    assert np.all(faces["n"] == 3) and np.array_equal(faces["v"], mesh.faces)
    with pytest.raises(ValueError, match="outside"):
        write_mesh_ply(path, mesh.vertices[:3], mesh.faces)

