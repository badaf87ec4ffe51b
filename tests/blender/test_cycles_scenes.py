"""benchmarks.evaluation.cycles_scenes in real Blender: a tiny validation scene builds, its reference
points lie on the meshes and are seen by two cameras, its job.json cameras project like
Blender's own world_to_camera_view, and the same seed builds the same scene."""
import importlib
import json
import math
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
from bpy_extras.object_utils import world_to_camera_view  # noqa: E402
from mathutils import Vector  # noqa: E402
from mathutils.bvhtree import BVHTree  # noqa: E402

pytestmark = pytest.mark.slow  # a validation scene rendered in Cycles

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY = dict(n_cameras=6, width=96, height=72, samples=8, grid=40, threads=1)

from benchmarks.evaluation import cycles_scenes as CS  # noqa: E402  (bpy first)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A tiny scene built once; the Blender file stays open for the checks."""
    out = str(tmp_path_factory.mktemp("cycles") / "scene")
    info = CS.build_scene(out, seed=7, index=1, **TINY)
    _, job_mod = CS.addon_modules()
    return {"dir": out, "info": info, "job": job_mod.load_job(out), "ref": np.load(os.path.join(out, "reference.npy")),
            "surface": np.load(os.path.join(out, "surface.npy"))}


def _scene_bvh():
    """One BVH of every rendered mesh of the open file, in world space."""
    dg = bpy.context.evaluated_depsgraph_get()
    objs = [o for o in bpy.context.scene.objects if o.type == "MESH" and not o.hide_render]
    tris = CS.scene_triangles(objs, dg)
    return BVHTree.FromPolygons(tris.reshape(-1, 3).tolist(), np.arange(len(tris) * 3).reshape(-1, 3).tolist(),
                                all_triangles=True)


def test_scene_folder_is_complete(tiny):
    d, info, job = tiny["dir"], tiny["info"], tiny["job"]
    for f in ("job.json", "reference.npy", "surface.npy", "scene.json", "scene.blend"):
        assert os.path.isfile(os.path.join(d, f)), f
    assert len(job.cameras) == 6
    for cam in job.cameras:
        assert os.path.isfile(cam.image_path) and cam.image_path.startswith(os.path.join(d, "images"))
        assert (cam.width, cam.height) == (96, 72)
        img = bpy.data.images.load(cam.image_path, check_existing=True)
        assert tuple(img.size) == (96, 72)
    with open(os.path.join(d, "job.json")) as f:
        raw = json.load(f)
    assert all(not os.path.isabs(c["image"]) for c in raw["cameras"])  # the folder can move
    assert max(info["grid_shape"]) <= 40 and job.voxel_size == info["voxel_size"]
    lo, hi = job.bbox[:3], job.bbox[3:]
    assert lo[2] < 0 < hi[2]  # a slab of ground is in the volume
    assert info["voxel_footprint_px"]["min"] > 0
    assert len(tiny["ref"]) > 1000 and tiny["ref"].dtype == np.float64


def _on_a_triangle(p: np.ndarray, tris: np.ndarray, tol: float = 1e-7) -> bool:
    """Whether p lies (within tol) on one of tris (T, 3, 3): in its plane and inside it."""
    lo, hi = tris.min(axis=1) - tol, tris.max(axis=1) + tol
    cand = tris[np.all((p >= lo) & (p <= hi), axis=1)]
    for a, b, c in cand:
        n = np.cross(b - a, c - a)
        n /= np.linalg.norm(n)
        dist = (p - a) @ n
        q = p - dist * n
        v0, v1, v2 = b - a, c - a, q - a
        d00, d01, d11, d20, d21 = v0 @ v0, v0 @ v1, v1 @ v1, v2 @ v0, v2 @ v1
        den = d00 * d11 - d01 * d01
        v, w = (d11 * d20 - d01 * d21) / den, (d00 * d21 - d01 * d20) / den
        if abs(dist) < tol and v >= -1e-9 and w >= -1e-9 and v + w <= 1 + 1e-9:
            return True
    return False


def test_reference_points_lie_on_the_meshes_inside_the_volume(tiny):
    ref, job = tiny["ref"], tiny["job"]
    bvh = _scene_bvh()
    d = np.array([(bvh.find_nearest(Vector(p))[3]) for p in ref.tolist()])
    assert np.median(d) < 1e-6
    # BVHTree.find_nearest works in float32 and misses by up to ~2e-4 on the posts' long thin
    # triangles: check those few points against the triangles exactly.
    far = np.flatnonzero(d >= 1e-4)
    assert len(far) < 0.01 * len(ref)
    if len(far):
        dg = bpy.context.evaluated_depsgraph_get()
        tris = CS.scene_triangles([o for o in bpy.context.scene.objects if o.type == "MESH" and not o.hide_render], dg)
        assert all(_on_a_triangle(ref[i], tris) for i in far)
    assert np.all(ref > job.bbox[:3]) and np.all(ref < job.bbox[3:])


def test_surface_holds_the_seen_reference_and_what_no_view_sees(tiny):
    """surface.npy (accuracy's reference) is every sample inside the volume; reference.npy
    (completeness') the ones two views see, so a subset of it, and the ground under the
    objects makes some samples unseen."""
    ref, surf, job, info = tiny["ref"], tiny["surface"], tiny["job"], tiny["info"]
    assert np.all(surf > job.bbox[:3]) and np.all(surf < job.bbox[3:])
    assert len(surf) == info["reference"]["sampled"] > len(ref)
    assert info["reference"]["seen_by_none"] > 0
    seen = {tuple(p) for p in ref.tolist()}
    assert seen <= {tuple(p) for p in surf.tolist()}


def test_reference_points_are_seen_by_two_cameras(tiny):
    ref, job = tiny["ref"], tiny["job"]
    inside = np.zeros(len(ref), int)
    for cam in job.cameras:
        uv, depth = cam.project(ref)
        inside += (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    assert inside.min() >= 2
    # and nothing blocks two of those lines of sight (re-checked here on a sample)
    bvh = _scene_bvh()
    sample = ref[:: max(1, len(ref) // 300)]
    eps = 0.01 * job.voxel_size
    for p in sample:
        clear = 0
        for cam in job.cameras:
            uv, depth = cam.project(p[None])
            if not (depth[0] > 0 and 0 <= uv[0, 0] < cam.width and 0 <= uv[0, 1] < cam.height):
                continue
            to = cam.center - p
            dist = float(np.linalg.norm(to))
            hit = bvh.ray_cast(Vector(p + eps * to / dist), Vector(to / dist), dist - 2 * eps)
            clear += hit[0] is None
        assert clear >= 2


def test_job_cameras_agree_with_world_to_camera_view(tiny):
    job, ref = tiny["job"], tiny["ref"]
    scene = bpy.context.scene
    pts = ref[:: max(1, len(ref) // 50)]
    by_name = {c.name: c for c in job.cameras}
    for obj in (o for o in scene.objects if o.type == "CAMERA"):
        cam = by_name[obj.name]
        uv, depth = cam.project(pts)
        for p, (u, v), z in zip(pts, uv, depth):
            q = world_to_camera_view(scene, obj, Vector(p))
            assert abs(q.x * cam.width - u) < 1e-3 and abs((1 - q.y) * cam.height - v) < 1e-3
            assert abs(q.z - z) < 1e-4


def test_same_seed_same_scene(tiny, tmp_path):
    again = str(tmp_path / "again")
    CS.build_scene(again, seed=7, index=1, **TINY)
    with open(os.path.join(tiny["dir"], "job.json")) as f:
        a = json.load(f)
    with open(os.path.join(again, "job.json")) as f:
        b = json.load(f)
    assert a == b
    assert np.array_equal(np.load(os.path.join(again, "reference.npy")), tiny["ref"])
    other = CS.scene_rng(7, 2).random(4)
    assert not np.allclose(other, CS.scene_rng(7, 1).random(4))


def test_visibility_drops_what_an_occluder_hides():
    """Points on a ground plane under a box are seen by no camera; far ones by all."""
    CS.addon_modules()
    cam_mod = importlib.import_module(f"{CS._PKG}.surfacenet_addon.geometry.camera")
    ground = np.array([[[-2, -2, 0], [2, -2, 0], [2, 2, 0]], [[-2, -2, 0], [2, 2, 0], [-2, 2, 0]]], float)
    # the box's top face at z = 0.5 over |x|, |y| < 0.3 (its sides do not matter from above)
    top = np.array([[[-0.3, -0.3, 0.5], [0.3, -0.3, 0.5], [0.3, 0.3, 0.5]],
                    [[-0.3, -0.3, 0.5], [0.3, 0.3, 0.5], [-0.3, 0.3, 0.5]]], float)
    tris = np.concatenate([ground, top])
    bvh = BVHTree.FromPolygons(tris.reshape(-1, 3).tolist(), np.arange(12).reshape(-1, 3).tolist(), all_triangles=True)
    cams = []
    for i, (x, y) in enumerate([(0.2, 0.1), (-0.1, 0.2), (0.1, -0.2)]):  # nearly straight down
        c = np.array([x, y, 5.0])
        fwd = np.array([0, 0, -1.0])
        R = np.stack([[1.0, 0, 0], np.cross(fwd, [1.0, 0, 0]), fwd])
        cams.append(cam_mod.Camera(f"c{i}", [[200, 0, 200], [0, 200, 200], [0, 0, 1]], R, -R @ c, 400, 400))
    pts = np.array([[0.0, 0.0, 0.0], [0.1, -0.1, 0.0], [1.0, 1.0, 0.0], [-1.2, 0.5, 0.0], [0.0, 0.0, 0.5]])
    nrm = np.tile([0, 0, 1.0], (len(pts), 1))
    counts = CS.visible_counts(pts, nrm, cams, bvh, need=3, eps=1e-4)
    assert counts.tolist() == [0, 0, 3, 3, 3]
    # a surface facing away is not seen either, and counting stops at `need`
    assert CS.visible_counts(pts[2:3], -nrm[:1], cams, bvh, need=3).tolist() == [0]
    assert CS.visible_counts(pts[2:3], nrm[:1], cams, bvh, need=2).tolist() == [2]


def test_sample_surface_is_area_weighted_and_cropped():
    rng = np.random.default_rng(0)
    big = np.array([[[0, 0, 0], [2, 0, 0], [0, 2, 0]]], float)  # area 2
    small = np.array([[[0, 0, 1], [1, 0, 1], [0, 1, 1]]], float)  # area 0.5
    pts, nrm = CS.sample_surface(np.concatenate([big, small]), 4000.0, rng)
    assert len(pts) == 10000
    frac_top = float((pts[:, 2] == 1).mean())
    assert frac_top == pytest.approx(0.2, abs=0.02)
    assert np.allclose(np.abs(nrm[:, 2]), 1)
    box = np.array([0.0, 0.0, -0.5, 1.0, 1.0, 0.5])
    cropped, _ = CS.sample_surface(big, 4000.0, rng, box)
    assert np.all(cropped[:, :2] < 1) and len(cropped) == pytest.approx(4000 * 1.0, rel=0.05)


def test_rigs():
    rng = np.random.default_rng(0)
    for rig in ("rings", "hemisphere"):
        d = CS.rig_directions(rig, 40, rng)
        assert d.shape == (40, 3) and np.allclose(np.linalg.norm(d, axis=1), 1)
        el = np.degrees(np.arcsin(d[:, 2]))
        assert el.min() >= 10 - 1e-6 and el.max() <= 75 + 1e-6
        az = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
        assert np.ptp(np.sort(az)) > 300  # all the way round
    assert math.isclose(len(set(np.round(np.degrees(np.arcsin(CS.rig_directions("rings", 10, rng)[:, 2])), 6))), 2)
