"""The backdrop test: cubes that a view sees wholly on a dark, flat-coloured or transparent
backdrop are skipped (backdrop_hull.py), and nothing else is."""
import numpy as np
import pytest

from surfacenet_addon.backdrop_hull import (ALPHA_LEVEL, DARK_LEVEL, FLAT_SPREAD, FOREGROUND_MARGIN, GROW_PX,
                                            backdrop_of, backdrop_views, cubes_outside_hull, foreground, grow,
                                            silhouette_in_alpha)
from surfacenet_addon.geometry.camera import Camera
from surfacenet_addon.geometry.volume import cube_margin, make_grid, tile_cubes
from surfacenet_addon.job import Job
from surfacenet_addon.memory_budget import estimate_memory
from surfacenet_addon.pipeline import reconstruct
from surfacenet_addon.run_config import Params, RunConfig

from e2e_fixtures import ring_cameras as fixture_ring, tiny_scene

W, H = 160, 120


def ring_cameras(n=6, dist=10.0):
    """n cameras on a ring around the origin, 1.5 above it, looking at it."""
    return fixture_ring(n, dist, 1.5, 150, W, H)


def photos_of(points, cams, backdrop=8, radius=2, rng=None):
    """Each camera's picture: the backdrop level everywhere, bright texture where the object's
    points (N, 3) project (splatted `radius` pixels wide)."""
    rng = rng or np.random.default_rng(0)
    out = []
    for c in cams:
        img = np.full((H, W, 3), backdrop, np.uint8)
        uv, d = c.project(points)
        for (u, v) in uv[d > 0].astype(int):
            img[max(0, v - radius):v + radius + 1, max(0, u - radius):u + radius + 1] = rng.integers(90, 255, 3)
        out.append(img)
    return out


def sphere_points(centre, r, n=4000, seed=1):
    p = np.random.default_rng(seed).normal(size=(n, 3))
    return np.asarray(centre) + r * p / np.linalg.norm(p, axis=1, keepdims=True)


def cube_of_point(grid, origins, pts, s=32):
    """Index of the cube whose core holds each point (−1 when none does)."""
    m = cube_margin(s)
    v = np.floor((pts - grid.origin) / grid.voxel_size + 0.5).astype(int)
    lo = origins + m
    inside = ((v[:, None] >= lo[None]) & (v[:, None] < lo[None] + s - 2 * m)).all(-1)
    return np.where(inside.any(1), inside.argmax(1), -1)


@pytest.mark.parametrize("grain", [0, 20])
def test_the_cubes_around_an_object_on_a_dark_backdrop_are_skipped_and_its_own_are_kept(grain):
    """Black velvet, one flat level (read by the flat rule) or grainy (by the dark rule)."""
    cams = ring_cameras()
    grid = make_grid([-2, -2, -2, 2, 2, 2], 0.05)  # 80³ voxels: 4³ cubes of 26-voxel cores
    origins = tile_cubes(grid, 32)
    obj = sphere_points([0.3, -0.2, 0.1], 0.5)
    rng = np.random.default_rng(6)
    photos = [np.where(p == 8, rng.integers(0, grain + 1, p.shape), p).astype(np.uint8) if grain else p
              for p in photos_of(obj, cams)]
    assert backdrop_of(photos[0]).kind == ("dark" if grain else "flat")
    views = backdrop_views(cams, photos)
    assert views is not None and len(views.cameras) == views.views == len(cams)
    outside = cubes_outside_hull(views, grid, origins, 32)
    holding = np.unique(cube_of_point(grid, origins, obj))
    assert not outside[holding].any()  # the object's cubes are never skipped
    assert not views.on_backdrop(obj).any()  # nor its points dropped
    air = np.random.default_rng(2).uniform(-2, 2, (2000, 3))
    far = np.linalg.norm(air - [0.3, -0.2, 0.1], axis=1) > 1.5
    assert views.on_backdrop(air[far]).mean() > 0.9
    assert outside.sum() >= len(origins) // 2  # most of a loose box is air on the backdrop


@pytest.mark.parametrize("what", ["shaded", "grainy", "textured", "object on the border", "nothing in view"])
def test_views_without_a_dark_or_flat_backdrop_skip_nothing(what):
    cams = ring_cameras()
    grid = make_grid([-2, -2, -2, 2, 2, 2], 0.05)
    origins = tile_cubes(grid, 32)
    obj = sphere_points([0.3, -0.2, 0.1], 0.5)
    rng = np.random.default_rng(3)
    if what == "shaded":  # a lit grey sweep: brighter towards the top, by more than FLAT_SPREAD
        ramp = np.linspace(170, 140, H).astype(np.uint8)[:, None, None]
        photos = [np.where(p == 8, ramp, p) for p in photos_of(obj, cams)]
    elif what == "grainy":  # a photographed wall: one colour, with a camera's grain
        photos = [np.where(p == 8, rng.integers(140, 150 + FLAT_SPREAD, p.shape), p).astype(np.uint8)
                  for p in photos_of(obj, cams)]
    elif what == "textured":  # a dim room: dark on average, brighter things in the border
        photos = [np.maximum(p, rng.integers(0, 2 * DARK_LEVEL, p.shape).astype(np.uint8)) for p in photos_of(obj, cams)]
    elif what == "object on the border":  # the object fills the picture and crosses its border
        photos = photos_of(sphere_points([0, 0, 0], 5.0, n=40000), cams, radius=4)
    else:  # a black picture: nothing in it can be told from the backdrop
        photos = [np.full((H, W, 3), 5, np.uint8) for _ in cams]
    assert backdrop_views(cams, photos) is None
    assert not backdrop_of(photos[0]).usable


def assert_clears_what_the_dark_photos_do(views, cams, dark, obj):
    """views (read from other photos of obj) skip the cubes of a loose 4³-cube box that the
    black-backdrop photos `dark` skip, at least half of them, none of the object's, and drop
    none of its points."""
    grid = make_grid([-2, -2, -2, 2, 2, 2], 0.05)
    origins = tile_cubes(grid, 32)
    outside = cubes_outside_hull(views, grid, origins, 32)
    assert np.array_equal(outside, cubes_outside_hull(backdrop_views(cams, dark), grid, origins, 32))
    assert outside.sum() >= len(origins) // 2
    assert not outside[np.unique(cube_of_point(grid, origins, obj))].any()
    assert not views.on_backdrop(obj).any()


def test_a_flat_world_colour_clears_what_a_dark_backdrop_does():
    """A render against Blender's world colour (one flat colour, a level of noise at most):
    the same cubes are skipped as on a black backdrop, none of the object's, and the views
    are counted as flat."""
    cams = ring_cameras()
    obj = sphere_points([0.3, -0.2, 0.1], 0.5)
    dark = photos_of(obj, cams)
    rng = np.random.default_rng(4)
    world = np.array([150, 160, 120], np.uint8)
    flat = [np.where(p == 8, world + rng.integers(0, 2, p.shape).astype(np.uint8), p) for p in dark]
    assert backdrop_of(flat[0]).kind == "flat"
    views = backdrop_views(cams, flat)
    assert views is not None and views.flat == len(views.cameras) == len(cams)
    assert_clears_what_the_dark_photos_do(views, cams, dark, obj)


def test_a_flat_dark_world_keeps_a_shadow_darker_than_itself():
    """A dark world of one colour is read by the flat rule: an object's shadow darker than the
    world (by more than FOREGROUND_MARGIN) is object, where the dark rule (everything no
    brighter than the border) would carve it; in a dark but uneven border the dark rule reads."""
    img = np.full((H, W, 3), 30, np.uint8)
    img[40:80, 60:100] = 200  # the lit side
    img[40:80, 40:60] = 30 - FOREGROUND_MARGIN - 5  # the shadowed side, darker than the world
    bd = backdrop_of(img)
    assert bd.kind == "flat"
    fg = foreground(img, bd)
    assert fg[50, 45] and fg[50, 70] and not fg[10, 10]
    uneven = img.copy()
    uneven[:, :20] = np.linspace(10, 50, 20).astype(np.uint8)[None, :, None]  # a dim gradient
    bd = backdrop_of(uneven)
    assert bd.kind == "dark" and not foreground(uneven, bd)[50, 45] and foreground(uneven, bd)[50, 70]


def test_a_cube_partly_outside_a_view_is_not_skipped_by_that_view():
    """A view that sees only part of a cube's core cannot say the rest is empty."""
    cams = ring_cameras(n=1, dist=4.0)  # close: the box's far corners leave the picture
    grid = make_grid([-2, -2, -2, 2, 2, 2], 0.05)
    origins = tile_cubes(grid, 32)
    photos = photos_of(sphere_points([0, 0, 0], 0.2), cams)
    outside = cubes_outside_hull(backdrop_views(cams, photos), grid, origins, 32)
    m = cube_margin(32)
    corners = grid.origin + (origins[:, None] + m - 0.5 + 26 * np.array(
        [[(k >> a) & 1 for a in range(3)] for k in range(8)])[None]) * grid.voxel_size
    uv, d = cams[0].project(corners.reshape(-1, 3))
    uv, d = uv.reshape(-1, 8, 2), d.reshape(-1, 8)
    wholly_in = (d > 0).all(1) & (uv[..., 0] >= 0).all(1) & (uv[..., 0] <= W).all(1) & \
        (uv[..., 1] >= 0).all(1) & (uv[..., 1] <= H).all(1)
    assert (~wholly_in).any() and not outside[~wholly_in].any()
    assert outside.any()


def test_views_that_each_frame_part_of_a_cube_clear_it_together():
    """Close cameras frame few cubes whole: the blocks of a core are cleared by different
    views, so more cubes are skipped than by one view at a time, never the object's, and
    every voxel of a skipped core is one that some view shows on its backdrop."""
    cams = ring_cameras(n=6, dist=4.0)
    grid = make_grid([-2, -2, -2, 2, 2, 2], 0.05)
    origins = tile_cubes(grid, 32)
    obj = sphere_points([0.2, 0.1, 0.0], 0.3)
    views = backdrop_views(cams, photos_of(obj, cams))
    whole = cubes_outside_hull(views, grid, origins, 32, splits=1)  # a core only as one block
    blocks = cubes_outside_hull(views, grid, origins, 32)
    assert np.all(blocks >= whole) and blocks.sum() > whole.sum()
    assert not blocks[np.unique(cube_of_point(grid, origins, obj))].any()
    m, core = cube_margin(32), 32 - 2 * cube_margin(32)
    lattice = np.stack(np.meshgrid(*[np.arange(0, core, 5)] * 3, indexing="ij"), -1).reshape(-1, 3)
    for c in np.flatnonzero(blocks):
        assert views.on_backdrop(grid.centers(origins[c] + m + lattice)).all()


def test_a_run_on_a_dark_backdrop_skips_the_air_before_the_network(tmp_path):
    """A ball in one corner of a 27-cube box, on a black backdrop: the cubes of air that a
    view sees wholly on the backdrop never reach the network, the ball's cubes do, and every
    kept cube's points are those of the run without the test."""
    import cv2

    cams = ring_cameras()
    ball = sphere_points([-1.1, -1.1, -1.1], 0.4)
    for cam, img in zip(cams, photos_of(ball, cams)):
        cam.image_path = str(tmp_path / f"{cam.name}.png")
        cv2.imwrite(cam.image_path, img)
    job = Job(cameras=cams, bbox=[-2, -2, -2, 2, 2, 2], voxel_size=0.06,
              config=RunConfig(params=Params(nv=2), visibility_pass=False, rejection=False, threads=1))
    full = reconstruct(job.with_config(backdrop_hull=False))
    fast = reconstruct(job)
    skipped = fast.report["cubes_outside_hull"]
    assert "cubes_outside_hull" not in full.report and fast.report["backdrop_views"] == len(cams)
    assert fast.report["backdrop_views_flat"] == len(cams)  # black of one level: read as flat
    assert skipped > 0 and fast.report["cubes_processed"] + skipped == full.report["cubes_processed"]
    # The candidates are the full run's, voxel for voxel, less those a view shows on the backdrop.
    views = backdrop_views(cams, [cv2.imread(c.image_path)[:, :, ::-1] for c in cams])

    def rows(c):  # (cube origin, voxel) → first pair's probability
        org = c.cube_origins[c.voxel_cube]
        return {(tuple(o), tuple(v)): p for o, v, p in zip(org.tolist(), c.voxel_coords.tolist(),
                                                            c.voxel_pair_probs[:, 0].tolist())}

    a, b = rows(full.cache), rows(fast.cache)
    assert b and set(b) <= set(a) and all(abs(a[k] - p) < 1e-6 for k, p in b.items())
    ran = {tuple(o) for o in fast.cache.cube_origins.tolist()}
    grid = make_grid(job.bbox, job.voxel_size)
    assert {tuple(o) for o in tile_cubes(grid, 32)[np.unique(cube_of_point(grid, tile_cubes(grid, 32), ball))]} <= ran
    dropped = np.array([v for (o, v) in set(a) - set(b) if o in ran])
    assert views.on_backdrop(grid.centers(dropped)).all()
    assert not views.on_backdrop(grid.centers(fast.cache.voxel_coords)).any()
    assert fast.report["candidates_on_backdrop"] == len(dropped) > 0
    # the masks are part of what the run needs whatever the surface
    image_bytes = sum(c.width * c.height * 3 * 4 for c in cams)
    masks = sum(m.nbytes for m in views.seen)
    assert fast.report["memory_bytes"]["fixed"] == estimate_memory(len(ran), 32, 2, image_bytes) + masks


def test_a_run_whose_photos_have_no_backdrop_skips_nothing(tmp_path):
    """The generated test scene (a noisy sky behind it): no view has a dark border, so
    the test uses none and the run is the one without it."""
    job = tiny_scene(tmp_path, voxel_size=0.06)
    plain = reconstruct(job.with_config(threads=1, backdrop_hull=False))
    default = reconstruct(job.with_config(threads=1))
    assert default.report["backdrop_views"] == 0 and default.report["cubes_outside_hull"] == 0
    assert default.report["candidates_on_backdrop"] == 0
    assert np.array_equal(default.surface.points, plain.surface.points)


def with_alpha(photos, backdrop_colour=None, rng=None):
    """RGBA versions of photos_of's pictures: alpha 255 on the object, 0 on the backdrop,
    and the backdrop's colour replaced by bright noise (the dark test cannot tell then)."""
    rng = rng or np.random.default_rng(5)
    out = []
    for p in photos:
        obj = p.max(axis=2) > 8
        rgb = p.copy()
        if backdrop_colour is None:
            rgb[~obj] = rng.integers(100, 256, (int((~obj).sum()), 3))
        else:
            rgb[~obj] = backdrop_colour
        out.append(np.dstack([rgb, np.where(obj, 255, 0).astype(np.uint8)]))
    return out


def test_a_transparent_backdrop_clears_what_a_dark_one_does_whatever_its_colour():
    """Alpha tells the backdrop exactly: on a bright, noisy background that the dark test
    cannot read, the same cubes are skipped as on a black one, and the object's are kept."""
    cams = ring_cameras()
    obj = sphere_points([0.3, -0.2, 0.1], 0.5)
    dark = photos_of(obj, cams)
    rgba = with_alpha(dark)
    assert backdrop_views(cams, [p[..., :3] for p in rgba]) is None  # the colours alone tell nothing
    views = backdrop_views(cams, rgba)
    assert views is not None and views.from_alpha == len(views.cameras) == len(cams)
    assert_clears_what_the_dark_photos_do(views, cams, dark, obj)


def test_alpha_that_tells_nothing_leaves_the_colours_to_decide():
    """An opaque picture saved with alpha, or one whose alpha hides everything, is read by
    its colours: on a dark backdrop the dark test still works, on a bright one nothing is cut."""
    cams = ring_cameras(n=2)
    obj = sphere_points([0, 0, 0], 0.5)
    dark = photos_of(obj, cams)
    opaque = [np.dstack([p, np.full(p.shape[:2], 255, np.uint8)]) for p in dark]
    views = backdrop_views(cams, opaque)
    assert views is not None and views.from_alpha == 0 and len(views.cameras) == 2
    hidden = [np.dstack([p, np.zeros(p.shape[:2], np.uint8)]) for p in with_alpha(dark)]
    assert backdrop_views(cams, hidden) is None
    assert silhouette_in_alpha(np.full((H, W), 255, np.uint8)) is None


def test_a_soft_silhouette_edge_is_object():
    """Anti-aliased or blurred edges (alpha between ALPHA_LEVEL and 255) are not backdrop."""
    alpha = np.zeros((H, W), np.uint8)
    alpha[40:80, 60:100] = 255
    alpha[40:80, 58:60] = ALPHA_LEVEL  # a faint edge two pixels wide
    alpha[40:80, 56:58] = ALPHA_LEVEL - 1
    fg = silhouette_in_alpha(alpha)
    assert fg[50, 58] and fg[50, 59] and not fg[50, 57] and fg.sum() == 40 * 42


def test_a_run_on_transparent_photos_skips_the_air_whatever_the_colour_behind(tmp_path):
    """RGBA files (a render with a transparent film) on disk: the run reads their alpha, every
    view is told by it, the air's cubes are skipped and the ball's are run."""
    import cv2

    cams = ring_cameras()
    ball = sphere_points([-1.1, -1.1, -1.1], 0.4)
    for cam, img in zip(cams, with_alpha(photos_of(ball, cams), backdrop_colour=(180, 190, 200))):
        cam.image_path = str(tmp_path / f"{cam.name}.png")
        cv2.imwrite(cam.image_path, img[..., [2, 1, 0, 3]])  # OpenCV writes BGRA
    job = Job(cameras=cams, bbox=[-2, -2, -2, 2, 2, 2], voxel_size=0.06,
              config=RunConfig(params=Params(nv=2), visibility_pass=False, rejection=False, threads=1))
    out = reconstruct(job)
    rep = out.report
    assert rep["backdrop_views"] == rep["backdrop_views_alpha"] == len(cams)
    assert rep["cubes_outside_hull"] >= 14  # of the box's 27 cubes, the ball fills one corner
    grid = make_grid(job.bbox, job.voxel_size)
    origins = tile_cubes(grid, 32)
    ran = {tuple(o) for o in out.cache.cube_origins.tolist()}
    assert {tuple(o) for o in origins[np.unique(cube_of_point(grid, origins, ball))]} <= ran


def test_grow_sets_every_pixel_within_the_radius():
    m = np.zeros((9, 11), bool)
    m[4, 5] = m[0, 0] = True
    g = grow(m, 2)
    v, u = np.mgrid[:9, :11]
    want = ((abs(v - 4) <= 2) & (abs(u - 5) <= 2)) | ((v <= 2) & (u <= 2))
    assert np.array_equal(g, want) and np.array_equal(grow(m, 0), m)


def test_a_point_next_to_the_object_in_the_picture_is_kept():
    """A point projecting within GROW_PX pixels of a bright pixel is not on the backdrop."""
    cams = ring_cameras(n=1)
    img = np.full((H, W, 3), 8, np.uint8)
    img[60, 80] = 200
    img[:, :2] = 8
    views = backdrop_views(cams, [img])
    assert views is None  # one bright pixel is less than MIN_FOREGROUND of the picture
    img[50:70, 70:90] = 200
    views = backdrop_views(cams, [img])
    c = cams[0]
    ray = lambda u, v: c.center + 5.0 * (c.R.T @ np.linalg.solve(c.K, [u, v, 1.0]))
    pts = np.array([ray(80.5, 60.5), ray(70.5 - GROW_PX, 60.5), ray(70.5 - GROW_PX - 2, 60.5), ray(10.5, 10.5)])
    assert views.on_backdrop(pts).tolist() == [False, False, True, True]
