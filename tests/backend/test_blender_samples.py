"""The reader of Blender training scenes (training/blender_samples.py) on a small scene folder
this test writes itself: a unit cube seen by a ring of cameras, with a plane that hides it
from view 0. Labels must match the cube's exact distance function, the loss mask must follow
the depth maps, and the trainer's pool must mix Blender cubes in at blender_mix."""
import json
import math
import os

import numpy as np
import pytest
import torch

from surfacenet_addon.training import samples as S
from surfacenet_addon.training.blender_samples import BlenderPool, load_scene, point_triangle_distance, surface_voxels
from surfacenet_addon.training.config import TrainConfig
from surfacenet_addon.training.scene_generator import look_at, random_rotation

pytestmark = pytest.mark.slow  # training samples rendered through Blender

HALF = 0.5  # the cube spans [-0.5, 0.5]³
W, H, F, N_VIEWS, DIST = 80, 60, 70.0, 6, 3.0


@pytest.fixture(autouse=True)
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def box_triangles(lo, hi) -> np.ndarray:
    """(12, 3, 3) triangles of an axis-aligned box."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = []
    for a, b, cc, d in quads:
        tris += [[c[a], c[b], c[cc]], [c[a], c[cc], c[d]]]
    return np.array(tris)


def box_sdf(p: torch.Tensor) -> torch.Tensor:
    q = p.abs() - HALF
    return q.clamp_min(0).norm(dim=-1) + q.amax(-1).clamp_max(0)


def ray_depth(tris: np.ndarray, K, R, t) -> np.ndarray:
    """z-depth (H, W) of the first triangle through each pixel centre (Möller–Trumbore)."""
    j, i = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    d_cam = np.stack([j, i, np.ones_like(j)], -1).reshape(-1, 3) @ np.linalg.inv(K).T
    d = d_cam @ R  # world directions (not normalised: the hit parameter is then the z-depth)
    o = -R.T @ t
    a, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    pv = np.cross(d[:, None], e2[None])
    det = (pv * e1[None]).sum(-1)
    inv = 1 / np.where(np.abs(det) < 1e-12, np.nan, det)
    tv = o - a
    u = (tv[None] * pv).sum(-1) * inv
    qv = np.cross(tv[None], e1[None])
    v = (qv * d[:, None]).sum(-1) * inv
    z = (qv * e2[None]).sum(-1) * inv
    ok = (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9) & (z > 1e-6)  # no cracks along shared edges
    return np.where(ok, z, np.inf).min(1).reshape(H, W)


def write_scene(folder: str, occluder: bool = True) -> dict:
    """A scene folder in the layout of datagen/render_dataset.py: the cube, and a plane
    between camera 0 and the cube."""
    import cv2

    az = np.arange(N_VIEWS) * 2 * math.pi / N_VIEWS
    eye = np.stack([DIST * np.cos(az) * np.cos(0.3), DIST * np.sin(az) * np.cos(0.3), DIST * np.full(N_VIEWS, np.sin(0.3))], 1)
    R, t = (x.numpy() for x in look_at(torch.from_numpy(eye), torch.zeros(N_VIEWS, 3, dtype=torch.float64)))
    K = np.tile(np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]]), (N_VIEWS, 1, 1))
    tris = box_triangles([-HALF] * 3, [HALF] * 3)
    if occluder:  # a 1.6 × 1.6 plane facing camera 0, halfway between it and the cube
        c, n = eye[0] / 2, eye[0] / np.linalg.norm(eye[0])
        u = np.cross(n, [0, 0, 1.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        q = [c + 0.8 * (su * u + sv * v) for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        tris = np.concatenate([tris, np.array([[q[0], q[1], q[2]], [q[0], q[2], q[3]]])])
    depth = np.stack([ray_depth(tris, K[v], R[v], t[v]) for v in range(N_VIEWS)])
    os.makedirs(folder)
    rng = np.random.default_rng(0)
    for v in range(N_VIEWS):
        cv2.imwrite(os.path.join(folder, f"view_{v:02d}.png"), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    np.savez_compressed(os.path.join(folder, "scene.npz"), K=K, R=R, t=t, depth=depth.astype(np.float16),
                        triangles=tris.astype(np.float32))
    with open(os.path.join(folder, "meta.json"), "w") as f:
        json.dump({"family": "test", "rig": "ring", "width": W, "height": H}, f)
    return {"eye": eye, "tris": tris}


@pytest.fixture
def dataset(tmp_path):
    root = tmp_path / "data"
    info = write_scene(str(root / "scene_000000"))
    write_scene(str(root / "scene_000001"), occluder=False)
    os.makedirs(root / ".scene_000002.tmp1")  # an unfinished scene: never read
    return str(root), info


def test_point_triangle_distance_regions():
    a, b, c = (torch.tensor([[0.0, 0, 0]]), torch.tensor([[1.0, 0, 0]]), torch.tensor([[0.0, 1, 0]]))
    p = torch.tensor([[0.2, 0.2, 0.5], [-1.0, -1.0, 0.0], [2.0, 0.0, 1.0], [1.0, 1.0, 0.0]])
    d = point_triangle_distance(p, a.expand(4, 3), b.expand(4, 3), c.expand(4, 3))
    assert torch.allclose(d, torch.tensor([0.5, math.sqrt(2), math.sqrt(2), math.sqrt(0.5)]))


@pytest.mark.parametrize("rotated", [False, True])
def test_surface_voxels_are_the_cube_faces(rotated):
    """Any grid, any voxel size: surface ⇔ |sdf of the box| < vox/2 (to float precision)."""
    s, vox = 16, 0.07
    gen = torch.Generator().manual_seed(3)
    g = S._local_grid(s) * vox
    if rotated:
        g = g @ random_rotation(gen)[0].T
    centers = torch.tensor([0.45, -0.2, 0.1], dtype=torch.float64) + g
    tris = torch.from_numpy(box_triangles([-HALF] * 3, [HALF] * 3))
    label = surface_voxels(centers, vox, tris)
    d = box_sdf(centers).abs()
    clear = (d - vox / 2).abs() > 1e-9
    assert label.sum() > 100
    assert torch.equal(label[clear], (d < vox / 2)[clear])


def test_reader_yields_cubes_whose_labels_and_masks_follow_mesh_and_depth(dataset):
    root, info = dataset
    rs = load_scene(os.path.join(root, "scene_000000"))
    assert rs.renders.images.shape == (N_VIEWS, H, W, 3) and rs.renders.images.dtype == torch.uint8
    assert torch.isinf(rs.renders.depth).any() and torch.isfinite(rs.renders.depth).any()
    cfg = S.SampleConfig(s=16, n_pairs=2, occluded_pair_p=0.5)
    gen = torch.Generator().manual_seed(0)
    cubes = [c for c in (S.sample_cube(rs, cfg, gen) for _ in range(12)) if c is not None]
    assert len(cubes) >= 10
    n_masked = 0
    for c in cubes:
        # labels: the exact distance to the box (the occluder plane is far from the cube)
        d = box_sdf(c.centers).abs()
        clear = (d - c.voxel / 2).abs() > 1e-9
        near_plane = torch.zeros_like(d, dtype=torch.bool)
        tri = torch.from_numpy(info["tris"][12:])
        if len(tri):
            near_plane = surface_voxels(c.centers, c.voxel, tri)
        assert torch.equal((c.label & ~near_plane)[clear], ((d < c.voxel / 2) & ~near_plane)[clear])
        # masks: a surface voxel counts iff both views of some pair see it in the depth maps
        pts = c.centers.reshape(-1, 3)
        vis = S.visibility(rs, pts, cfg.vis_tol * c.voxel)
        seen = (vis[c.pairs[:, 0]] & vis[c.pairs[:, 1]]).any(0).view(c.label.shape)
        assert torch.equal(c.mask, ~c.label | seen)
        n_masked += int((c.label & ~c.mask).sum())
    assert n_masked > 0, "no surface voxel was ever left out of the loss: the occluder did not count"


def test_occluder_hides_the_cube_from_view_0_only(dataset):
    root, info = dataset
    rs = load_scene(os.path.join(root, "scene_000000"))
    e = info["eye"][0]
    p = torch.tensor([[HALF, 0.0, HALF * e[2] / e[0]]], dtype=torch.float64)  # on the face x = ½, towards view 0
    vis = S.visibility(rs, p, 0.01)[:, 0]
    assert not vis[0] and vis[1] and vis[N_VIEWS - 1]
    free = load_scene(os.path.join(root, "scene_000001"))
    assert S.visibility(free, p, 0.01)[0, 0]


def test_cube_inputs_from_blender_scene(dataset):
    root, _ = dataset
    rs = load_scene(os.path.join(root, "scene_000001"))
    cfg = S.SampleConfig(s=16, n_pairs=2)
    gen = torch.Generator().manual_seed(1)
    cubes = [c for c in (S.sample_cube(rs, cfg, gen) for _ in range(3)) if c is not None]
    x = S.cube_inputs(S.augmented_views(rs, cfg, gen), cubes, cfg, gen)
    assert x.shape == (len(cubes), 2, 6, 16, 16, 16) and torch.isfinite(x).all() and x.abs().sum() > 0


def test_the_illumination_change_is_the_per_pixel_formula(dataset):
    """augmented_views looks each level up in a table: the same bytes as the gain-and-gamma
    arithmetic on every pixel, from the same draws of the generator."""
    root, _ = dataset
    rs = load_scene(os.path.join(root, "scene_000001"))
    cfg = S.SampleConfig(s=16, n_pairs=2)
    views = S.augmented_views(rs, cfg, torch.Generator().manual_seed(5))
    gen, a, V = torch.Generator().manual_seed(5), cfg.illum, N_VIEWS
    gain = (1 + a * (torch.rand(V, 1, 1, 1, generator=gen) * 2 - 1)) * (1 + 0.5 * a * (torch.rand(V, 1, 1, 3, generator=gen) * 2 - 1))
    gamma = torch.exp(a * (torch.rand(V, 1, 1, 1, generator=gen) * 2 - 1))
    want = (((rs.renders.images.float() / 255) ** gamma * gain).clamp(0, 1) * 255 + 0.5).to(torch.uint8)
    got = torch.stack([(im[0].permute(1, 2, 0) * 255).round().to(torch.uint8) for im in views.images])
    assert torch.equal(got, want)
    assert not torch.equal(got, rs.renders.images)  # the change did something


@pytest.mark.parametrize("opencv", [True, False])
def test_level_tables_apply_per_view_and_channel(opencv):
    """Both ways of applying the tables (OpenCV on the CPU, the gather a GPU uses) give
    lut[v, level, c] for every pixel."""
    gen = torch.Generator().manual_seed(1)
    imgs = torch.randint(0, 256, (5, 9, 13, 3), generator=gen, dtype=torch.uint8)
    lut = torch.randint(0, 256, (5, 256, 3), generator=gen, dtype=torch.uint8)
    want = torch.stack([torch.stack([lut[v, imgs[v, ..., c].long(), c] for c in range(3)], -1) for v in range(5)])
    assert torch.equal(S.apply_levels(imgs, lut, opencv=opencv), want)


def test_visibility_of_some_views_is_those_rows(dataset):
    root, _ = dataset
    rs = load_scene(os.path.join(root, "scene_000000"))
    pts = torch.rand(500, 3, generator=torch.Generator().manual_seed(2), dtype=torch.float64) * 2 - 1
    full = S.visibility(rs, pts, 0.01)
    some = torch.tensor([0, 3, 4])
    assert torch.equal(S.visibility(rs, pts, 0.01, some), full[some])
    assert 0 < int(full[some].sum()) < full[some].numel()  # some seen, some hidden or outside


def test_training_pool_mixes_blender_cubes(dataset):
    from surfacenet_addon.training.train import ScenePool, batch_generator

    root, _ = dataset
    cfg = TrainConfig(batch=2, pool=2, refresh=4, blender_data=root, blender_mix=1.0)
    cfg.sample = S.SampleConfig(s=16, n_pairs=2)
    pool = ScenePool(cfg, 0)
    assert len(pool.blender.folders) == 2  # the unfinished folder is not listed
    x, label, mask = pool.batch(0, batch_generator(cfg, 0, 0), "cpu")
    assert x.shape == (2, 2, 6, 16, 16, 16) and label.shape == mask.shape == (2, 16, 16, 16)
    assert not pool.cache, "blender_mix 1 must not render torch-renderer scenes"
    assert {s.folder for s in pool.blender.at(0)} <= set(pool.blender.folders)
    again = BlenderPool(root, cfg.seed, 0, cfg.pool, cfg.refresh)
    assert [again.folder(k) for k in range(5)] == [pool.blender.folder(k) for k in range(5)]  # a pure function of k


def test_config_checks_the_mix():
    with pytest.raises(ValueError, match="blender_data"):
        TrainConfig.from_dict({**TrainConfig().to_dict(), "blender_mix": 0.5})
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        TrainConfig.from_dict({**TrainConfig().to_dict(), "blender_mix": 1.5, "blender_data": "x"})
    with pytest.raises(FileNotFoundError, match="does not exist"):
        BlenderPool("/nonexistent/blender_data", 0, 0, 2, 4)


def test_held_out_scenes_are_never_trained_on_and_are_what_the_validation_draws(dataset):
    from surfacenet_addon.training.blender_samples import list_scenes
    from surfacenet_addon.training.train import ScenePool, held_out_blender_scenes, validation_set

    root, _ = dataset
    cfg = TrainConfig(batch=2, pool=2, refresh=4, blender_data=root, blender_mix=1.0, blender_held_out=2,
                      val_cubes=6, val_pairs=2)
    cfg.sample = S.SampleConfig(s=16, n_pairs=2)
    # scene_000001 (1 % 2 == 1) is held out, scene_000000 trains.
    assert [os.path.basename(f) for f in list_scenes(root, 2)] == ["scene_000000"]
    assert held_out_blender_scenes(cfg) == [os.path.join(root, "scene_000001")]
    pool = ScenePool(cfg, 0)
    assert pool.blender.folders == [os.path.join(root, "scene_000000")]
    assert {pool.blender.folder(k) for k in range(20)} == {os.path.join(root, "scene_000000")}
    x, label, mask = validation_set(cfg)
    assert x.shape == (6, 2, 6, 16, 16, 16) and label.shape == mask.shape == (6, 16, 16, 16)
    # Without Blender cubes in the run, or with nothing held out, the renderer's scenes validate.
    assert held_out_blender_scenes(TrainConfig(blender_data=root, blender_mix=0.0, blender_held_out=2)) == []
    assert held_out_blender_scenes(TrainConfig(blender_data=root, blender_mix=1.0, blender_held_out=0)) == []
    with pytest.raises(FileNotFoundError, match="held out"):
        BlenderPool(root, 0, 0, 2, 4, held_out=1)  # every scene held out: nothing to train on
