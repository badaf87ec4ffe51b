"""benchmarks.evaluation.suite_scenes in real Blender: one tiny suite scene of each of three kinds
builds with its photo textures from scikit-image, a sparse rig of 8-12 views, and a
front-only facade whose cameras all stand in front of the wall, a studio object with free
space on every side against a dark backdrop; ground truth as in
cycles_scenes (reference ⊂ surface)."""
import json
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")


from benchmarks.evaluation import suite_scenes as SR  # noqa: E402  (bpy first)
from benchmarks.evaluation import suite_spec as SPEC  # noqa: E402
pytestmark = pytest.mark.slow  # suite scenes rendered in Cycles

TINY = dict(grid=16, samples=1, density=4, threads=1)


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
    assert 8 <= info["cameras"] <= 12 and len(os.listdir(os.path.join(out, "images"))) == info["cameras"]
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
    assert len(cams) == info["cameras"] >= 12
    assert all(c.location.y < 0 for c in cams)  # the wall faces −y; no view from behind
    assert info["objects"][0]["material"]["photo"] == "brick"
    # the wall's back is surface no view sees: in surface.npy, not in reference.npy
    assert info["reference"]["seen_by_none"] > 0.1 * info["reference"]["surface_points"]


def test_studio_scene_has_free_space_round_the_object_and_a_dark_backdrop(tmp_path):
    out = str(tmp_path / "studio")
    info = SR.build_suite_scene(out, _spec("studio_dev0"), **TINY)
    assert info["kind"] == "studio" and 12 <= info["cameras"] <= 16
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
