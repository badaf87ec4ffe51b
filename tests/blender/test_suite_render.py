"""benchmarks.evaluation.suite_scenes in real Blender: one tiny suite scene of each of two kinds
builds with its photo textures from scikit-image, a sparse rig of 8-12 views, and a
front-only facade whose cameras all stand in front of the wall; ground truth as in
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
