"""benchmarks.evaluation.suite_scenes in real Blender: tiny suite scenes (small photos, one
sample) build as the suite's: photo textures from scikit-image, a sparse rig of 10-16
views, a front-only facade whose cameras all stand in front of the wall, a studio object
with free space on every side against a dark backdrop, a room's corner seen from inside, a
turntable before a fixed camera and a still background, metal among matte objects; ground
truth as in cycles_scenes (reference ⊂ surface, on the meshes the truth is made of)."""
import json
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")


from benchmarks.evaluation import suite_scenes as SR  # noqa: E402  (bpy first)
from benchmarks.evaluation import suite_spec as SPEC  # noqa: E402
pytestmark = pytest.mark.slow  # suite scenes rendered in Cycles

TINY = dict(grid=16, samples=1, density=4, threads=1, image_scale=0.2)


def _spec(name):
    return next(s for s in SPEC.suite_scenes() if s["name"] == name)


def test_photo_textures_come_from_the_scikit_image_wheel():
    for name in SPEC.PHOTOS:
        path = SR.photo_path(name)
        assert os.path.isfile(path) and os.sep + os.path.join("skimage", "data") + os.sep in path
        assert "shared" not in path.split(os.sep)


def test_sparse_scene_builds_with_its_rig(tmp_path):
    out = str(tmp_path / "sparse")
    info = SR.build_suite_scene(out, _spec("sparse_test0"), **TINY)
    assert info["kind"] == "sparse" and info["split"] == "test"
    assert 10 <= info["cameras"] <= 16 and len(os.listdir(os.path.join(out, "images"))) == info["cameras"]
    with open(os.path.join(out, "job.json")) as f:
        assert len(json.load(f)["cameras"]) == info["cameras"]
    ref, surf = np.load(os.path.join(out, "reference.npy")), np.load(os.path.join(out, "surface.npy"))
    assert len(ref) > 100 and len(surf) >= len(ref)
    assert {tuple(p) for p in ref.tolist()} <= {tuple(p) for p in surf.tolist()}
    assert max(info["grid_shape"]) <= 16


def test_facade_cameras_stand_in_front_of_the_wall(tmp_path):
    out = str(tmp_path / "facade")
    info = SR.build_suite_scene(out, _spec("facade_dev0"), **TINY)
    cams = [o for o in bpy.context.scene.objects if o.type == "CAMERA"]
    assert len(cams) == info["cameras"] >= 24
    assert all(c.location.y < 0 for c in cams)  # the wall faces −y; no view from behind
    assert info["objects"][0]["material"]["photo"] == "brick"
    # the wall's back is surface no view sees: in surface.npy, not in reference.npy
    assert info["reference"]["seen_by_none"] > 0.1 * info["reference"]["surface_points"]


def test_studio_scene_has_free_space_round_the_object_and_a_dark_backdrop(tmp_path):
    out = str(tmp_path / "studio")
    info = SR.build_suite_scene(out, _spec("studio_dev0"), **TINY)
    assert info["kind"] == "studio" and 24 <= info["cameras"] <= 40
    surf = np.load(os.path.join(out, "surface.npy"))
    lo, hi = np.array(info["bbox"][:3]), np.array(info["bbox"][3:])
    extent = float((surf.max(0) - surf.min(0)).max())
    # every side of the volume has at least a tenth of the object's size of free space
    assert (surf.min(0) - lo > 0.09 * extent).all() and (hi - surf.max(0) > 0.09 * extent).all()
    assert len(info["margin"]) == 6 and all(0.1 <= m <= 0.5 for m in info["margin"])
    assert not [o for o in bpy.context.scene.objects if o.name == "Ground"]  # the object alone
    im = bpy.data.images.load(os.path.join(out, "images", "cam000.png"))
    img = np.array(im.pixels[:]).reshape(im.size[1], im.size[0], -1)[..., :3]  # sRGB in [0, 1]
    corners = np.concatenate([img[:3, :3], img[:3, -3:], img[-3:, :3], img[-3:, -3:]]).reshape(-1, 3)
    assert corners.max() < 40 / 255 and img.max() > 0.2  # a dark backdrop (Middlebury's black cloth), a lit object


def _mesh_bvh(names):
    from mathutils.bvhtree import BVHTree

    from benchmarks.evaluation import cycles_scenes as CS

    dg = bpy.context.evaluated_depsgraph_get()
    tris = CS.scene_triangles([bpy.data.objects[n] for n in names], dg)
    return BVHTree.FromPolygons(tris.reshape(-1, 3).tolist(), np.arange(len(tris) * 3).reshape(-1, 3).tolist(),
                                all_triangles=True)


def _distances(bvh, points):
    from mathutils import Vector

    return np.array([(Vector(p) - bvh.find_nearest(Vector(p))[0]).length for p in points])


def _meshes():
    return [o.name for o in bpy.context.scene.objects if o.type == "MESH" and o.name != "Volume"]


def test_indoor_corner_is_seen_from_inside_with_walls_and_floor_in_the_truth(tmp_path):
    out = str(tmp_path / "indoor")
    info = SR.build_suite_scene(out, _spec("indoor_dev0"), **TINY)
    assert info["kind"] == "indoor" and 28 <= info["cameras"] <= 40
    lo, hi = np.array(info["bbox"][:3]), np.array(info["bbox"][3:])
    cams = np.array([o.location[:] for o in bpy.context.scene.objects if o.type == "CAMERA"])
    assert (np.all((cams > lo) & (cams < hi), axis=1)).mean() > 0.5  # the views stand inside the volume
    ref = np.load(os.path.join(out, "reference.npy"))
    voxel = info["voxel_size"]
    for axis in range(3):  # both walls (x = 0, y = 0) and the floor (z = 0) are seen
        assert (np.abs(ref[:, axis]) < 0.1 * voxel).mean() > 0.1
    assert _distances(_mesh_bvh(_meshes()), ref[::7]).max() < 0.01 * info["voxel_size"]  # the reference lies on the meshes
    assert {o["kind"] for o in info["objects"]} >= {"wall", "floor", "table", "box", "ball"}


def test_turntable_turns_the_object_before_a_fixed_camera_and_a_still_background(tmp_path):
    out = str(tmp_path / "turntable")
    info = SR.build_suite_scene(out, _spec("turntable_dev0"), **dict(TINY, samples=4))
    assert info["kind"] == "turntable" and 24 <= info["cameras"] <= 36
    assert "ShootingCamera" not in bpy.data.objects and bpy.data.objects["Turntable"].rotation_euler.z == 0
    # the job's cameras go round the turntable's axis; every photo was taken from one place
    cams = [o for o in bpy.context.scene.objects if o.type == "CAMERA"]
    radius = np.array([np.hypot(c.location.x, c.location.y) for c in cams])
    assert radius.std() < 0.05 * radius.mean()
    az = np.degrees(np.arctan2([c.location.y for c in cams], [c.location.x for c in cams]))
    assert np.ptp(az) > 300

    def photo(i):
        im = bpy.data.images.load(os.path.join(out, "images", f"cam{i:03d}.png"))
        return np.array(im.pixels[:]).reshape(im.size[1], im.size[0], -1)[::-1, :, :3]  # top row first

    def blocks(img):  # 4×4 means: the render noise averaged out
        h, w = img.shape[0] // 4 * 4, img.shape[1] // 4 * 4
        return img[:h, :w].reshape(h // 4, 4, w // 4, 4, 3).mean(axis=(1, 3))

    a, b = blocks(photo(0)), blocks(photo(len(cams) // 2))
    top = slice(0, a.shape[0] // 6)  # the room above the turned object: the same in both photos
    h, w = a.shape[:2]
    middle = (slice(h // 3, 2 * h // 3), slice(w // 3, 2 * w // 3))  # the object, turned
    assert np.abs(a[top] - b[top]).mean() < 0.005 and np.abs(a[middle] - b[middle]).mean() > 0.03
    # the truth is the turned object and its disc, not the room behind
    ref = np.load(os.path.join(out, "reference.npy"))
    turned = [o.name for o in bpy.data.objects["Turntable"].children]
    assert _distances(_mesh_bvh(turned), ref[::5]).max() < 0.01 * info["voxel_size"]
    assert info["background"][0]["kind"] == "back wall"


def test_shiny_scene_has_metal_among_matte_objects(tmp_path):
    out = str(tmp_path / "shiny")
    info = SR.build_suite_scene(out, _spec("shiny_dev0"), **TINY)
    kinds = [o["material"]["texture"] for o in info["objects"]]
    assert 1 <= kinds.count("metal") <= 2 and len(kinds) - kinds.count("metal") >= 3
    metallic = [bpy.data.objects[n].active_material.node_tree.nodes["Principled BSDF"].inputs["Metallic"].default_value
                for n in _meshes() if n.startswith("Object")]
    assert sorted(metallic)[-kinds.count("metal"):] == [1.0] * kinds.count("metal")
    ref = np.load(os.path.join(out, "reference.npy"))
    assert _distances(_mesh_bvh(_meshes()), ref[::7]).max() < 0.01 * info["voxel_size"]
