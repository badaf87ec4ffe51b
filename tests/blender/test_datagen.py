"""The Blender training-data generator (datagen/) in real Blender: a tiny hand-made scene
(a cube of known size and a plane that hides it from one camera) rendered by the generator's
own path, its labels checked against the mesh and its depth maps against the occluder and
against Cycles' own picture; the random scenes are a pure function of (seed, index); a rerun
skips finished scenes."""
from __future__ import annotations

import json
import os
import shutil

import bmesh
import bpy
import numpy as np
import pytest

from datagen import labels, render_dataset, rigs, scene_families, shapes

SIDE, CENTRE = 0.8, np.array([0.2, -0.1, 0.4])
pytestmark = pytest.mark.slow  # scenes rendered in Cycles

EYES = np.array([[3.0, 0.0, 0.6], [2.2, 2.2, 0.6]])  # camera 0 looks along −x, camera 1 from 45° aside
W, H = 64, 48


def _emitter(name: str, rgb) -> bpy.types.Material:
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True
    bsdf = next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (0, 0, 0, 1)
    bsdf.inputs["Emission Color"].default_value = (*rgb, 1)
    bsdf.inputs["Emission Strength"].default_value = 1.0
    return mat


def cube_and_occluder(scene) -> dict:
    """A cube of side 0.8 at CENTRE (moved and scaled as an object), a 1 × 1 plane halfway
    between camera 0 and the cube, facing it; black world, emissive surfaces."""
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=1.0)
    cube = shapes.mesh_object("Cube", bm, scene)
    cube.location, cube.scale = tuple(CENTRE), (SIDE, SIDE, SIDE)
    cube.data.materials.append(_emitter("white", (1, 1, 1)))
    bm = bmesh.new()
    bmesh.ops.create_grid(bm, x_segments=1, y_segments=1, size=0.5)
    plane = shapes.mesh_object("Occluder", bm, scene)
    plane.location = tuple((EYES[0] + CENTRE) / 2)
    plane.rotation_euler = (0.0, np.pi / 2, 0.0)  # its normal along x, towards camera 0
    plane.data.materials.append(_emitter("red", (1, 0, 0)))
    world = bpy.data.worlds.new("World")
    scene.world = world
    world.color = (0, 0, 0)
    if world.node_tree is None:
        world.use_nodes = True
    next(n for n in world.node_tree.nodes if n.type == "BACKGROUND").inputs["Strength"].default_value = 0.0
    cams = rigs.add_cameras(scene, EYES, np.tile(CENTRE, (2, 1)), lens=35.0)
    bpy.context.view_layer.update()
    return {"width": W, "height": H, "samples": 4, "bounces": 1, "cameras": [c.name for c in cams], "family": "test",
            "rig": "test"}


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    folder = str(tmp_path_factory.mktemp("datagen") / "scene_000000")
    meta = render_dataset.render_scene(0, 0, folder, photos=[], threads=2, builder=cube_and_occluder)
    with np.load(os.path.join(folder, "scene.npz")) as z:
        data = {k: z[k] for k in z.files}
    return folder, meta, data


def _project(K, R, t, p):
    x = R @ p + t
    uv = K @ x
    return uv[:2] / uv[2], x[2]


def test_files_and_shapes(rendered):
    folder, meta, d = rendered
    assert sorted(os.listdir(folder)) == ["meta.json", "scene.npz", "view_00.png", "view_01.png"]
    assert d["depth"].shape == (2, H, W) and d["depth"].dtype == np.float16
    assert d["triangles"].dtype == np.float32 and d["K"].shape == (2, 3, 3)
    assert meta["views"] == 2 and meta["format"] == render_dataset.FORMAT


def test_triangles_are_the_cube_faces_and_the_plane(rendered):
    _, _, d = rendered
    tris = d["triangles"].astype(np.float64)
    assert len(tris) == 14  # 6 faces and the plane, two triangles each
    local = (tris - CENTRE) / SIDE  # the cube's own frame: faces at ±½

    def on_a_face(tr):  # all three corners on one face plane, and inside the cube
        return np.all(np.abs(tr) <= 0.5 + 1e-5) and any(np.allclose(tr[:, a], sign * 0.5, atol=1e-5)
                                                          for a in range(3) for sign in (-1, 1))

    cube = np.array([on_a_face(tr) for tr in local])
    area = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    assert cube.sum() == 12
    assert abs(area[cube].sum() - 6 * SIDE**2) < 1e-5
    assert abs(area[~cube].sum() - 1.0) < 1e-5  # the 1 × 1 plane
    assert np.allclose(tris[~cube][..., 0], (EYES[0][0] + CENTRE[0]) / 2, atol=1e-5)


def test_depth_sees_the_occluder_in_view_0_and_the_cube_in_view_1(rendered):
    _, _, d = rendered
    depth = d["depth"].astype(np.float64)
    face_x = CENTRE + [SIDE / 2, 0, 0]  # the centre of the face towards camera 0
    for v, expect_visible in ((0, False), (1, True)):
        uv, z = _project(d["K"][v], d["R"][v], d["t"][v], face_x)
        j, i = int(uv[0]), int(uv[1])
        assert 0 <= j < W and 0 <= i < H
        visible = z <= depth[v, i, j] + 0.02
        assert visible == expect_visible, (v, z, depth[v, i, j])
    # in view 0 the depth there is the plane's, in view 1 the cube's nearest face (y = +side/2)
    uv, _ = _project(d["K"][0], d["R"][0], d["t"][0], face_x)
    plane_z = (d["R"][0] @ ((EYES[0] + CENTRE) / 2) + d["t"][0])[2]
    assert abs(depth[0, int(uv[1]), int(uv[0])] - plane_z) < 0.05
    face_y = CENTRE + [0, SIDE / 2, 0]
    uv, z = _project(d["K"][1], d["R"][1], d["t"][1], face_y)
    assert abs(depth[1, int(uv[1]), int(uv[0])] - z) < 0.05  # the pixel centre is not the point


def test_depth_silhouettes_match_the_cycles_renders(rendered):
    """Cameras, depth and render agree: away from silhouette edges, a pixel is lit in the
    Cycles picture exactly where the depth map has a surface."""
    folder, _, d = rendered
    depth = d["depth"].astype(np.float32)
    for v in range(2):
        img = bpy.data.images.load(os.path.join(folder, f"view_{v:02d}.png"))
        px = np.empty(W * H * 4, np.float32)
        img.pixels.foreach_get(px)
        lit = px.reshape(H, W, 4)[::-1, :, :3].max(-1) > 0.3  # Blender's rows start at the bottom
        hit = np.isfinite(depth[v])
        pad = np.pad(hit, 1, mode="edge")
        stack = np.stack([pad[a:a + H, b:b + W] for a in range(3) for b in range(3)])
        interior = stack.all(0) | (~stack).all(0)
        assert hit.mean() > 0.05 and (~hit).mean() > 0.05
        assert (lit[interior] == hit[interior]).mean() > 0.995, v


@pytest.fixture(scope="module")
def photo(tmp_path_factory) -> str:
    """A small picture standing in for the photographs (the test needs no scikit-image)."""
    path = str(tmp_path_factory.mktemp("photo") / "stripes.png")
    img = bpy.data.images.new("stripes", 16, 16)
    px = np.zeros((16, 16, 4), np.float32)
    px[:, ::2] = (0.9, 0.6, 0.2, 1.0)
    px[:, 1::2] = (0.1, 0.2, 0.5, 1.0)
    img.pixels.foreach_set(px.ravel())
    img.filepath_raw, img.file_format = path, "PNG"
    img.save()
    return path


def test_random_scene_is_a_function_of_seed_and_index(photo):
    photos = [photo]

    def build(seed, index):
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
        meta = scene_families.build_scene(seed, index, bpy.context.scene, photos)
        return meta, labels.evaluated_triangles(bpy.context.scene)

    m1, t1 = build(5, 2)
    m2, t2 = build(5, 2)
    m3, _ = build(5, 3)
    assert m1 == m2 and t1.shape == t2.shape and np.array_equal(t1, t2)
    assert len(t1) > 12 and np.isfinite(t1).all()
    assert m1 != m3


def test_generate_skips_finished_scenes(rendered, tmp_path):
    folder, _, _ = rendered
    out = str(tmp_path / "data")
    os.makedirs(out)
    shutil.copytree(folder, os.path.join(out, "scene_000000"))
    assert render_dataset.generate(out, seed=0, start=0, count=1, log=lambda m: None) == []
    assert sorted(os.listdir(out)) == ["dataset.json", "scene_000000"]
    with open(os.path.join(out, "dataset.json")) as f:
        assert json.load(f)["seed"] == 0
    with pytest.raises(SystemExit, match="seed 0"):
        render_dataset.generate(out, seed=1, start=0, count=1, log=lambda m: None)


def test_sigterm_leaves_no_half_rendered_scene(tmp_path):
    """A long data-generation run stopped by SIGTERM mid-scene exits and removes the scene's
    unfinished folder (before, the folder stayed until a later run reached that scene)."""
    import glob
    import subprocess
    import sys
    import time

    out = str(tmp_path / "data")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    proc = subprocess.Popen([sys.executable, os.path.join(root, "datagen", "render_dataset.py"), "--out", out,
                             "--seed", "0", "--start", "0", "--count", "1", "--threads", "1"],
                            cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while not glob.glob(os.path.join(out, ".scene_000000.tmp*", "view_00.png")):
            assert proc.poll() is None and time.time() < deadline, "no view rendered"
            time.sleep(0.05)
        proc.terminate()
        assert proc.wait(timeout=60) == 128 + 15
    finally:
        proc.kill()
    assert sorted(os.listdir(out)) == ["dataset.json"]


def test_material_mix_is_parsed_checked_and_kept_with_its_folder(tmp_path):
    """A dataset's own mix of material kinds (--materials): normalised weights in KINDS order,
    a clear error for a wrong entry, kept in dataset.json so that one folder never holds two mixes."""
    from datagen import materials

    p = dict(zip(materials.KINDS, materials.material_mix("photo=1, smooth=3")))
    assert p["photo"] == 0.25 and p["smooth"] == 0.75 and sum(p.values()) == 1.0
    for bad, words in (("shiny=1", "kind one of"), ("photo", "kind one of"), ("photo=x", "not a number"),
                       ("photo=-1", "≥ 0"), ("photo=0", "no kind")):
        with pytest.raises(ValueError, match=words):
            materials.material_mix(bad)
    out = str(tmp_path / "data")
    assert render_dataset.generate(out, seed=3, start=0, count=0, log=lambda m: None, material_mix="smooth=1,photo=1") == []
    with open(os.path.join(out, "dataset.json")) as f:
        assert json.load(f)["materials"] == {"photo": 0.5, "smooth": 0.5}
    for other in ("smooth=1", None):
        with pytest.raises(SystemExit, match="material mix"):
            render_dataset.generate(out, seed=3, start=0, count=0, log=lambda m: None, material_mix=other)


def test_smooth_materials_are_drawn_only_when_a_mix_asks_for_them(photo):
    """The default mix never draws `smooth` (so the datasets made before it keep their scenes);
    a mix of smooth only gives shiny, nearly uniform objects (grounds draw their own kinds)."""
    from datagen import materials

    def kinds(material_p, index):
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
        meta = scene_families.build_scene(4, index, bpy.context.scene, [photo], "object", material_p)
        return meta["materials"]

    assert all("smooth" not in kinds(materials.KIND_P, i) for i in range(6))
    only = materials.material_mix("smooth=1")
    got = kinds(only, 0)
    assert "smooth" in got and not set(got) & {"glossy", "dark"}
    objects = [m for m in bpy.data.materials if m.name.endswith("_mat") and not m.name.startswith("ground")]
    assert len(objects) == got.count("smooth")
    for m in objects:
        assert next(n for n in m.node_tree.nodes if n.type == "BSDF_PRINCIPLED").inputs["Roughness"].default_value <= 0.45
