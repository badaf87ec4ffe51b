"""Analytic scenes for the verification stage's tests (a textured plane with a flat strip, a
textured sphere seen from around), rendered in numpy by ray casting; and the tests of the
stage's view conventions: torch projection against Camera.project, grid_sample sampling of
pixel centres in the atlas, grey conversion."""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from surfacenet_addon.errors import InputError
from surfacenet_addon.geometry.camera import Camera
from surfacenet_addon.verification.views import grey_image, in_frame, project_all, sample_grey, view_stack

SIZE = (160, 120)
FOCAL = 150.0
#: x beyond which the plane scene is one flat grey (the low-texture region).
FLAT_X = 0.3


@dataclass(frozen=True)
class Scene:
    cameras: list
    images: list  # (H, W) float grey in [0, 1]
    voxel_size: float


@pytest.fixture
def one_thread():
    """torch on one thread for the test: the stage's many small passes run ~10× slower when
    their threads contend with other work for the cores (measured on a busy 2-core machine)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def camera_at(eye, target=(0.0, 0.0, 0.0), name="cam", size=SIZE, f=FOCAL) -> Camera:
    """A pinhole at eye looking at target, image up towards world +z (OpenCV axes)."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    fwd = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right) if np.linalg.norm(right) > 1e-6 else np.array([1.0, 0.0, 0.0])
    R = np.stack([right, np.cross(fwd, right), fwd])
    K = np.array([[f, 0, size[0] / 2], [0, f, size[1] / 2], [0, 0, 1.0]])
    return Camera(name, K, R, -R @ eye, size[0], size[1])


def solid_texture(p: np.ndarray, seed: int = 3) -> np.ndarray:
    """(N, 3) → (N,) grey: a sum of 16 sines of random directions and wavelengths 0.1–0.3
    (1.5–4.5 voxels of the scenes below), not periodic along any line."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(16, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    k = 2 * np.pi / rng.uniform(0.1, 0.3, 16)
    phase = rng.uniform(0, 2 * np.pi, 16)
    return np.clip(0.5 + 0.09 * np.sin(p @ (d * k[:, None]).T + phase).sum(1), 0.0, 1.0)


def render(cam: Camera, hit, shade, background=0.3, supersample=2, noise=0.005, seed=0) -> np.ndarray:
    """(H, W) grey image of the surface hit(origins, dirs) → distance (inf: miss), coloured by
    shade(points), supersample² rays a pixel, plus a little Gaussian noise."""
    W, H = cam.width, cam.height
    s = (np.arange(supersample) + 0.5) / supersample
    u = (np.arange(W)[None, :, None, None] + s[None, None, None, :]).repeat(H, 0).repeat(supersample, 2)
    v = (np.arange(H)[:, None, None, None] + s[None, None, :, None]).repeat(W, 1).repeat(supersample, 3)
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1)
    dirs = pix @ np.linalg.inv(cam.K).T @ cam.R  # R^T K^-1 (u, v, 1), row form
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = np.broadcast_to(cam.center, dirs.shape)
    t = hit(origins, dirs)
    grey = np.full(len(dirs), background)
    ok = np.isfinite(t)
    grey[ok] = shade(origins[ok] + t[ok, None] * dirs[ok])
    img = grey.reshape(H, W, supersample * supersample).mean(2)
    img += np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.clip(img, 0.0, 1.0)


def hit_plane_z0(o, d):
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[:, 2] / d[:, 2]
    return np.where(t > 0, t, np.inf)


def hit_unit_sphere(o, d):
    b = (o * d).sum(1)
    disc = b * b - ((o * o).sum(1) - 1.0)
    t = -b - np.sqrt(np.maximum(disc, 0))
    return np.where((disc > 0) & (t > 0), t, np.inf)


def plane_shade(p):
    return np.where(p[:, 0] > FLAT_X, 0.55, solid_texture(p))


@functools.lru_cache(maxsize=None)
def plane_scene() -> Scene:
    """The plane z = 0 (flat grey where x > FLAT_X) seen by 8 cameras 3.3 above it, 20–35°
    off vertical; a voxel of 0.066 spans about 3 px."""
    cams = []
    for i in range(8):
        a = 2 * np.pi * i / 8
        r = 1.2 if i % 2 else 1.9
        cams.append(camera_at((r * np.cos(a), r * np.sin(a), 3.0), name=f"p{i}"))
    images = [render(c, hit_plane_z0, plane_shade, seed=i) for i, c in enumerate(cams)]
    return Scene(cams, images, 0.066)


@functools.lru_cache(maxsize=None)
def sphere_scene() -> Scene:
    """A textured unit sphere seen from around by 16 cameras at distance 4 (two rings of 8,
    at ±20° elevation, the lower turned by half a step); a voxel of 0.06 spans about 3 px on
    its near side."""
    cams = []
    for i in range(16):
        a = 2 * np.pi * (i % 8 + 0.5 * (i >= 8)) / 8
        e = np.radians(-20.0 if i >= 8 else 20.0)
        cams.append(camera_at(4.0 * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)]), name=f"s{i}"))
    images = [render(c, hit_unit_sphere, solid_texture, seed=i) for i, c in enumerate(cams)]
    return Scene(cams, images, 0.06)


def plane_points(voxel_size: float, half: float = 0.8, z: float = 0.0) -> np.ndarray:
    """Voxel-spaced points of the plane at height z over [−half, half]²."""
    g = np.arange(-half, half + 1e-9, voxel_size)
    x, y = np.meshgrid(g, g, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1)


def sphere_directions(voxel_size: float) -> np.ndarray:
    """Unit directions of the voxel centres (a grid of voxel_size) within half a voxel of the
    unit sphere: the sphere as a voxel surface, about one point a voxel."""
    g = np.arange(-1.2, 1.2 + 1e-9, voxel_size)
    c = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    r = np.linalg.norm(c, axis=1)
    c = c[np.abs(r - 1.0) < voxel_size / 2]
    return c / np.linalg.norm(c, axis=1, keepdims=True)


def test_torch_projection_matches_camera_project():
    cams = [camera_at((3.0, 1.0, 2.0)), camera_at((-2.0, 2.5, 0.5), size=(100, 80))]
    pts = np.random.default_rng(0).uniform(-0.5, 0.5, (20, 3))
    views = view_stack(cams, [np.zeros((c.height, c.width)) for c in cams])
    uv, depth = project_all(views, torch.tensor(pts, dtype=torch.float32))
    for v, c in enumerate(cams):
        ref_uv, ref_depth = c.project(pts)
        assert np.allclose(uv[v].numpy(), ref_uv, atol=1e-3) and np.allclose(depth[v].numpy(), ref_depth, atol=1e-5)
    # the principal point (W/2, H/2) is on the optical axis: a point straight ahead lands there
    ahead = torch.tensor(np.array([cams[0].center + 2.0 * cams[0].R[2]]), dtype=torch.float32)
    uv, depth = project_all(views, ahead)
    assert torch.allclose(uv[0, 0], torch.tensor([80.0, 60.0]), atol=1e-4) and abs(depth[0, 0] - 2.0) < 1e-5
    assert in_frame(views, uv, depth)[0, 0]


def test_sampling_reads_pixel_centres_of_each_view_in_the_atlas():
    # three views of different sizes, tiled in a 2 × 2 atlas: pixel (i, j) of view v is read
    # at (j + 0.5, i + 0.5); half-way between two centres is their mean
    rng = np.random.default_rng(1)
    imgs = [rng.uniform(size=(12, 16)), rng.uniform(size=(9, 7)), rng.uniform(size=(12, 16))]
    cams = [camera_at((3.0, 0, 0), size=(im.shape[1], im.shape[0])) for im in imgs]
    views = view_stack(cams, imgs)
    for v, im in enumerate(imgs):
        i, j = np.meshgrid(np.arange(im.shape[0]), np.arange(im.shape[1]), indexing="ij")
        uv = torch.tensor(np.stack([j.ravel() + 0.5, i.ravel() + 0.5], 1), dtype=torch.float32)
        val, inside = sample_grey(views, uv, torch.tensor(v))
        assert inside.all() and np.allclose(val.numpy(), im.ravel(), atol=1e-5)
    val, inside = sample_grey(views, torch.tensor([[2.0, 3.5], [0.2, 3.5], [7.0, 1.0]]), torch.tensor([1, 1, 1]))
    assert abs(val[0] - (imgs[1][3, 1] + imgs[1][3, 2]) / 2) < 1e-5
    assert inside.tolist() == [True, False, False]  # within half a pixel of the edge: not inside
    assert val[1] == 0 and val[2] == 0


def test_grey_image_takes_rgb_uint8_and_refuses_a_wrong_size():
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 1] = 255
    assert torch.allclose(grey_image(rgb), torch.full((4, 5), 0.587))
    with pytest.raises(InputError, match="expects 16×12"):
        view_stack([camera_at((3.0, 0, 0), size=(16, 12))], [np.zeros((10, 16))])


def test_rendered_plane_shows_the_texture_where_a_point_projects():
    s = plane_scene()
    p = np.array([[-0.2, 0.1, 0.0]])
    for cam, img in zip(s.cameras, s.images):
        uv, _ = cam.project(p)
        j, i = np.floor(uv[0]).astype(int)
        assert abs(img[i, j] - solid_texture(p)[0]) < 0.12  # a pixel averages ~0.02 of texture
