"""Render the validation suite: Blender scenes of seven kinds, each in a dev and a test half.

    .venv/bin/python benchmarks/suite_render.py [--out runs/suite] [--per-kind 4]
        [--split all|dev|test] [--kinds floating,facade,...] [--grid 52] [--samples 16]
        [--threads 2] [--force]

The kinds, seeds and split are benchmarks/suite_spec.py's (pure Python): floating object on
rings of constant elevation, front-only facade, photo-textured tabletop with thin parts,
low-texture smooth objects, occluding clutter, a sparse rig (8-12 views), one object on a
dark backdrop in a loose volume (studio). Each scene is
built with Blender meshes and materials (procedural textures, and photographs that the
scikit-image wheel ships in skimage/data: suite_spec.PHOTOS only), rendered by Cycles on the
CPU, and written as benchmarks/cycles_scenes.py writes its scenes:

    OUT/NAME/images/camNNN.png, job.json, scene.json, scene.blend
    OUT/NAME/surface.npy     every surface inside the volume (accuracy is measured against it)
    OUT/NAME/reference.npy   the part of it at least two views see (completeness), by ray casts

and OUT/manifest.json lists the scenes (name, kind, split). A scene whose scene.json exists
is kept (the command resumes); --force rebuilds. Sizes are chosen for the 2-core machine:
the volume's longest side has `grid` voxels (52: two cube cores of 26 per axis, at most
8 cubes per run), and each scene's image width is set so that a voxel spans a footprint drawn
in 2.2-3.6 px, as in the measurements of issue 16.

scikit-image must be installed in the Blender venv (requirements-blender.txt).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import bpy
import numpy as np
from mathutils import Vector

from benchmarks.evaluation import cycles_scenes as CS
from benchmarks.evaluation import suite_spec

ROOT = CS.ROOT
DEFAULT_OUT = os.path.join(ROOT, "runs", "suite")
#: Voxels along the longest side of every volume (two cube cores of 26 at s = 32).
GRID = 52
#: Range the voxel footprint (pixels at the volume's centre) is drawn from, per scene.
FOOTPRINT_PX = (2.2, 3.6)


# --------------------------------------------------------------------------- materials


def photo_path(name: str) -> str:
    """The file of scikit-image's photo `name` (skimage/data), without importing skimage."""
    import importlib.util

    spec = importlib.util.find_spec("skimage")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("scikit-image is not installed in this Python: pip install -r requirements-blender.txt")
    folder = os.path.join(list(spec.submodule_search_locations)[0], "data")
    for ext in (".png", ".jpg"):
        path = os.path.join(folder, name + ext)
        if os.path.isfile(path):
            return path
    raise RuntimeError(f"scikit-image ships no photo {name!r} in {folder}")


def _principled(name: str, roughness: float):
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True
    nt = mat.node_tree
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Roughness"].default_value = roughness
    return mat, nt, bsdf


def photo_material(name: str, rng, photo: str | None = None, scale: float | None = None):
    """A photograph as the base colour, box-projected in object coordinates (every side of a
    mesh gets the photo) with a random scale and tint. Returns (material, info)."""
    photo = photo or str(rng.choice(suite_spec.PHOTOS))
    roughness = float(rng.uniform(0.4, 0.9))
    mat, nt, bsdf = _principled(name, roughness)
    coord = nt.nodes.new("ShaderNodeTexCoord")
    mapping = nt.nodes.new("ShaderNodeMapping")
    scale = float(scale if scale is not None else rng.uniform(1.5, 4.0))  # repeats per metre
    mapping.inputs["Scale"].default_value = (scale, scale, scale)
    mapping.inputs["Location"].default_value = tuple(float(v) for v in rng.uniform(0, 1, 3))
    nt.links.new(coord.outputs["Object"], mapping.inputs["Vector"])
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = bpy.data.images.load(photo_path(photo), check_existing=True)
    tex.projection = "BOX"
    tex.projection_blend = 0.2
    tex.extension = "MIRROR"
    nt.links.new(mapping.outputs["Vector"], tex.inputs["Vector"])
    tint = nt.nodes.new("ShaderNodeMix")
    tint.data_type = "RGBA"
    tint.blend_type = "MULTIPLY"
    tint.inputs["Factor"].default_value = float(rng.uniform(0.2, 0.6))
    tint.inputs["B"].default_value = CS._colour(rng, value=1.0)
    nt.links.new(tex.outputs["Color"], tint.inputs["A"])
    nt.links.new(tint.outputs["Result"], bsdf.inputs["Base Color"])
    return mat, {"texture": "photo", "photo": photo, "scale": round(scale, 3), "roughness": round(roughness, 3)}


def soft_material(name: str, rng, contrast: float, glossy: bool = False):
    """Smooth shading with little texture: a noise between two colours whose brightness
    differs by `contrast` (0: one colour). glossy: low roughness and some specular.
    Returns (material, info)."""
    roughness = float(rng.uniform(0.15, 0.35) if glossy else rng.uniform(0.5, 0.9))
    mat, nt, bsdf = _principled(name, roughness)
    coord = nt.nodes.new("ShaderNodeTexCoord")
    noise = nt.nodes.new("ShaderNodeTexNoise")
    scale = float(rng.uniform(2.0, 6.0))
    noise.inputs["Scale"].default_value = scale
    noise.inputs["Detail"].default_value = float(rng.uniform(1, 4))
    nt.links.new(coord.outputs["Object"], noise.inputs["Vector"])
    ramp = nt.nodes.new("ShaderNodeValToRGB")
    h, s = float(rng.random()), float(rng.uniform(0.2, 0.7))
    v = float(rng.uniform(0.35, 0.8))
    import colorsys

    els = ramp.color_ramp.elements
    els[0].color = (*colorsys.hsv_to_rgb(h, s, max(0.05, v - contrast / 2)), 1.0)
    els[1].color = (*colorsys.hsv_to_rgb((h + rng.uniform(-0.05, 0.05)) % 1, s, min(1.0, v + contrast / 2)), 1.0)
    els[0].position, els[1].position = 0.3, 0.7
    nt.links.new(noise.outputs["Fac"], ramp.inputs["Fac"])
    nt.links.new(ramp.outputs["Color"], bsdf.inputs["Base Color"])
    return mat, {"texture": "soft", "contrast": round(contrast, 3), "scale": round(scale, 3),
                 "roughness": round(roughness, 3), "glossy": glossy}


def _assign(obj, mat_info) -> dict:
    obj.data.materials.append(mat_info[0])
    return mat_info[1]


# --------------------------------------------------------------------------- camera rigs


def ring_directions(n: int, elevations_deg, rng) -> np.ndarray:
    """(n, 3) directions on rings of constant elevation (views split evenly over the rings,
    each ring offset by a fraction of a step)."""
    az0 = rng.uniform(0, 2 * math.pi)
    per = [n // len(elevations_deg) + (i < n % len(elevations_deg)) for i in range(len(elevations_deg))]
    out = []
    for r, (e, count) in enumerate(zip(elevations_deg, per)):
        el = math.radians(e)
        for i in range(count):
            az = az0 + 2 * math.pi * (i + r / len(elevations_deg)) / count
            out.append([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return np.array(out)


def arc_directions(n: int, rows_deg, azimuth_span_deg: float, facing_deg: float) -> np.ndarray:
    """(n, 3) directions on rows of constant elevation (rows_deg), each spread evenly over
    azimuth_span_deg centred on facing_deg: a front-only arc or DTU-like arcs."""
    per = [n // len(rows_deg) + (i < n % len(rows_deg)) for i in range(len(rows_deg))]
    out = []
    for e, count in zip(rows_deg, per):
        el = math.radians(e)
        for a in np.linspace(-azimuth_span_deg / 2, azimuth_span_deg / 2, count):
            az = math.radians(facing_deg + a)
            out.append([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return np.array(out)


# --------------------------------------------------------------------------- the kinds
# Each builder makes its meshes in the empty scene and returns a dict: "frame" (meshes the
# volume and the framing are taken from), "others" (rendered, in the ground truth, e.g. a
# ground), "floor" (z the volume starts at, or None to take the meshes' own bottom),
# "dirs" (unit directions from the volume's centre to the cameras) and "info".


def _ground(rng, size: float = 8.0, material=None):
    bpy.ops.mesh.primitive_plane_add(size=size, location=(0, 0, 0))
    ground = bpy.context.active_object
    ground.name = "Ground"
    info = _assign(ground, material or CS.make_material("Ground", rng))
    return ground, info


def build_floating(rng) -> dict:
    kind = str(rng.choice(["uv_sphere", "suzanne", "displaced_cube", "torus"]))
    obj, info = CS.add_shape(kind, 0.5, rng)
    obj.name = f"Floating_{kind}"
    obj.location.z += float(rng.uniform(0.8, 1.2))  # in the air, nothing under it
    obj.rotation_euler.z = float(rng.uniform(0, 2 * math.pi))
    if kind in ("uv_sphere", "torus", "displaced_cube"):
        bpy.ops.object.shade_smooth()
    info["material"] = _assign(obj, soft_material(obj.name, rng, contrast=float(rng.uniform(0.12, 0.3))))
    n = int(rng.integers(14, 19))
    elevations = [float(rng.uniform(5, 20))] if rng.random() < 0.4 else [float(rng.uniform(0, 12)),
                                                                          float(rng.uniform(25, 40))]
    return {"frame": [obj], "others": [], "floor": None, "dirs": ring_directions(n, elevations, rng),
            "info": {"objects": [info], "rig": {"kind": "rings", "elevations_deg": [round(e, 1) for e in elevations]},
                     "world_only": True}}


def build_facade(rng) -> dict:
    width, height, depth = float(rng.uniform(1.4, 1.8)), float(rng.uniform(0.9, 1.2)), 0.12
    objs, infos = [], []
    # the wall: a thick slab at y = 0 facing −y, its front subdivided and displaced (relief)
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0, depth / 2, height / 2))
    wall = bpy.context.active_object
    wall.name = "Wall"
    wall.scale = (width, depth, height)
    bpy.ops.object.transform_apply(scale=True)
    CS._add_modifier_subsurf(wall, 6, simple=True)
    tex = bpy.data.textures.new("WallRelief", str(rng.choice(["CLOUDS", "VORONOI"])))
    tex.noise_scale = float(rng.uniform(0.08, 0.2))
    disp = wall.modifiers.new("Displace", "DISPLACE")
    disp.texture = tex
    disp.texture_coords = "GLOBAL"
    disp.strength = float(rng.uniform(0.03, 0.06))
    infos.append({"kind": "relief wall", "width": round(width, 3), "height": round(height, 3),
                  "relief": tex.type, "material": _assign(wall, photo_material("Wall", rng, "brick"))})
    objs.append(wall)
    # steps in front of the wall, and a column beside them
    n_steps = int(rng.integers(2, 5))
    step_w, step_d, step_h = float(rng.uniform(0.5, 0.8)), float(rng.uniform(0.1, 0.16)), float(rng.uniform(0.06, 0.1))
    x_steps = float(rng.uniform(-0.25, 0.25)) * width
    step_mat = photo_material("Steps", rng, str(rng.choice(["brick", "rocket"])))
    for i in range(n_steps):
        d = step_d * (n_steps - i)
        bpy.ops.mesh.primitive_cube_add(size=1.0, location=(x_steps, -d / 2, step_h * (i + 0.5)))
        st = bpy.context.active_object
        st.name = f"Step{i}"
        st.scale = (step_w, d, step_h)
        st.data.materials.append(step_mat[0])
        objs.append(st)
    infos.append({"kind": "steps", "count": n_steps, "material": step_mat[1]})
    side = 1 if x_steps < 0 else -1
    r = float(rng.uniform(0.05, 0.09))
    h = float(rng.uniform(0.7, 0.95)) * height
    bpy.ops.mesh.primitive_cylinder_add(radius=r, depth=h, vertices=32,
                                        location=(side * 0.33 * width, -float(rng.uniform(0.15, 0.3)), h / 2))
    col = bpy.context.active_object
    col.name = "Column"
    bpy.ops.object.shade_smooth()
    infos.append({"kind": "column", "radius": round(r, 3), "height": round(h, 3),
                  "material": _assign(col, photo_material("Column", rng, str(rng.choice(["rocket", "coffee"]))))})
    objs.append(col)
    ground, ginfo = _ground(rng)
    n = int(rng.integers(12, 17))
    rows = sorted(float(e) for e in rng.uniform(5, 35, size=2))
    dirs = arc_directions(n, rows, float(rng.uniform(70, 100)), -90.0)
    return {"frame": objs, "others": [ground], "floor": 0.0, "dirs": dirs,
            "info": {"objects": infos, "ground": ginfo,
                     "rig": {"kind": "front arc", "elevations_deg": [round(e, 1) for e in rows]}}}


def build_tabletop(rng) -> dict:
    objs, infos = [], []
    # the table top: a slab whose top face is z = 0
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0, 0, -0.03))
    table = bpy.context.active_object
    table.name = "Table"
    table.scale = (2.4, 2.4, 0.06)
    table_mat = (photo_material("Table", rng, "coffee", scale=float(rng.uniform(0.6, 1.2))) if rng.random() < 0.5
                 else CS.make_material("Table", rng, "checker"))
    tinfo = _assign(table, table_mat)
    sizes = rng.uniform(0.13, 0.2, size=4)
    spots = CS.non_overlapping_positions(rng, list(sizes * 1.1) + [0.1], disc=0.45)
    for i, (kind, size) in enumerate(zip(["cube", "cylinder", "torus", "uv_sphere"], sizes)):
        if kind == "cube":
            bpy.ops.mesh.primitive_cube_add(size=1.3 * size, location=(0, 0, 0.65 * size))
            obj = bpy.context.active_object
            info = {"kind": "box"}
        else:
            obj, info = CS.add_shape(kind, float(size), rng)
        obj.name = f"Object{i}_{kind}"
        CS.place(obj, spots[i], rng.uniform(0, 2 * math.pi))
        info["material"] = _assign(obj, photo_material(obj.name, rng))
        objs.append(obj)
        infos.append(info)
    # a mug: a cylinder with a thin handle (minor radius 0.01)
    mx, my = spots[4]
    bpy.ops.mesh.primitive_cylinder_add(radius=0.07, depth=0.16, vertices=32, location=(mx, my, 0.08))
    mug = bpy.context.active_object
    mug.name = "Mug"
    mug_mat = photo_material("Mug", rng, "chelsea")
    mug.data.materials.append(mug_mat[0])
    bpy.ops.mesh.primitive_torus_add(major_radius=0.045, minor_radius=0.01, major_segments=32, minor_segments=8,
                                     location=(mx + 0.085, my, 0.085), rotation=(math.pi / 2, 0, 0))
    handle = bpy.context.active_object
    handle.name = "MugHandle"
    handle.data.materials.append(mug_mat[0])
    objs += [mug, handle]
    infos.append({"kind": "mug", "handle_minor_radius": 0.01, "material": mug_mat[1]})
    # thin parts: two pencils lying on the table and an upright rod
    for i in range(2):
        a = float(rng.uniform(0, math.pi))
        r = float(rng.uniform(0.008, 0.012))
        length = float(rng.uniform(0.3, 0.45))
        c = rng.uniform(-0.4, 0.4, size=2)
        bpy.ops.mesh.primitive_cylinder_add(radius=r, depth=length, vertices=12, location=(c[0], c[1], r),
                                            rotation=(0, math.pi / 2, a))
        pen = bpy.context.active_object
        pen.name = f"Pencil{i}"
        infos.append({"kind": "pencil", "radius": round(r, 4), "length": round(length, 3),
                      "material": _assign(pen, CS.make_material(pen.name, rng))})
        objs.append(pen)
    c = rng.uniform(-0.45, 0.45, size=2)
    h = float(rng.uniform(0.35, 0.5))
    bpy.ops.mesh.primitive_cylinder_add(radius=0.012, depth=h, vertices=12, location=(c[0], c[1], h / 2))
    rod = bpy.context.active_object
    rod.name = "Rod"
    infos.append({"kind": "rod", "radius": 0.012, "height": round(h, 3),
                  "material": _assign(rod, CS.make_material("Rod", rng))})
    objs.append(rod)
    n = int(rng.integers(14, 19))
    rows = [float(rng.uniform(20, 30)), float(rng.uniform(35, 45)), float(rng.uniform(50, 60))]
    dirs = arc_directions(n, rows, float(rng.uniform(140, 180)), float(rng.uniform(0, 360)))
    return {"frame": objs, "others": [table], "floor": 0.0, "dirs": dirs,
            "info": {"objects": infos, "table": tinfo, "rig": {"kind": "DTU-like arcs",
                                                               "elevations_deg": [round(e, 1) for e in rows]}}}


def _placed_shapes(kinds, sizes, spots, rng, material) -> tuple[list, list]:
    """Shapes of cycles_scenes.add_shape placed at spots (xy) with a random yaw, each given
    material(obj) (drawn after the placement, so the random stream is the scenes' own)."""
    objs, infos = [], []
    for i, (kind, size, xy) in enumerate(zip(kinds, sizes, spots)):
        obj, info = CS.add_shape(kind, float(size), rng)
        obj.name = f"Object{i}_{kind}"
        CS.place(obj, xy, rng.uniform(0, 2 * math.pi))
        info["material"] = _assign(obj, material(obj))
        objs.append(obj)
        infos.append(info)
    return objs, infos


def _photo_or_procedural(obj, rng, photo_p: float):
    return photo_material(obj.name, rng) if rng.random() < photo_p else CS.make_material(obj.name, rng)


def build_low_texture(rng) -> dict:
    n_obj = int(rng.integers(1, 4))
    kinds = [str(k) for k in rng.choice(["uv_sphere", "suzanne", "cylinder", "torus"], size=n_obj, replace=False)]
    sizes = rng.uniform(0.3, 0.5, size=n_obj)
    spots = CS.non_overlapping_positions(rng, sizes, disc=0.5)
    def smooth_soft(obj):
        bpy.ops.object.shade_smooth()
        return soft_material(obj.name, rng, contrast=float(rng.uniform(0.0, 0.06)), glossy=bool(rng.random() < 0.5))

    objs, infos = _placed_shapes(kinds, sizes, spots, rng, smooth_soft)
    ground, ginfo = _ground(rng, material=soft_material("Ground", rng, contrast=float(rng.uniform(0.1, 0.2))))
    dirs = CS.rig_directions("hemisphere", int(rng.integers(14, 19)), rng)
    return {"frame": objs, "others": [ground], "floor": 0.0, "dirs": dirs,
            "info": {"objects": infos, "ground": ginfo, "rig": {"kind": "hemisphere"}}}


def build_clutter(rng) -> dict:
    n_obj = int(rng.integers(6, 10))
    kinds = [str(k) for k in rng.choice(CS.SHAPES, size=n_obj, replace=True)]
    sizes = rng.uniform(0.12, 0.25, size=n_obj)
    spots = CS.non_overlapping_positions(rng, sizes * 0.8, disc=0.5)  # allowed to touch and overlap a little
    objs, infos = _placed_shapes(kinds, sizes, spots, rng, lambda obj: _photo_or_procedural(obj, rng, 0.3))
    bpy.context.view_layer.update()
    top = max(max(v[2] for v in (o.matrix_world @ Vector(c) for c in o.bound_box)) for o in objs)
    for i in range(int(rng.integers(2, 4))):
        obj, info = CS.add_occluder(rng, i, ring=float(rng.uniform(0.55, 0.7)), top=top)
        info["material"] = _assign(obj, CS.make_material(obj.name, rng))
        objs.append(obj)
        infos.append(info)
    ground, ginfo = _ground(rng)
    dirs = CS.rig_directions("hemisphere", int(rng.integers(16, 21)), rng)
    return {"frame": objs, "others": [ground], "floor": 0.0, "dirs": dirs,
            "info": {"objects": infos, "ground": ginfo, "rig": {"kind": "hemisphere"}}}


def build_sparse(rng) -> dict:
    kinds = [str(k) for k in rng.choice(CS.SHAPES, size=3, replace=False)]
    sizes = rng.uniform(0.25, 0.45, size=3)
    spots = CS.non_overlapping_positions(rng, sizes, disc=0.6)
    objs, infos = _placed_shapes(kinds, sizes, spots, rng, lambda obj: _photo_or_procedural(obj, rng, 0.4))
    ground, ginfo = _ground(rng)
    n = int(rng.integers(8, 13))
    rig = "rings" if rng.random() < 0.5 else "hemisphere"
    dirs = CS.rig_directions(rig, n, rng)
    return {"frame": objs, "others": [ground], "floor": 0.0, "dirs": dirs,
            "info": {"objects": infos, "ground": ginfo, "rig": {"kind": f"sparse {rig}"}}}


def build_studio(rng) -> dict:
    """One object against a dark backdrop in a loose volume, as photos taken on a turntable
    are given (Middlebury's dino and temple): a box with a margin of free space on every
    side, whose backdrop is as dark as the objects' shadows, so points invented in free space
    cost precision here as they do on real photos."""
    kind = str(rng.choice(["suzanne", "displaced_cube", "torus", "ico_sphere", "cone"]))
    obj, info = CS.add_shape(kind, 0.5, rng)
    obj.name = f"Studio_{kind}"
    obj.location.z += float(rng.uniform(0.8, 1.2))
    obj.rotation_euler = (float(rng.uniform(-0.4, 0.4)), float(rng.uniform(-0.4, 0.4)), float(rng.uniform(0, 2 * math.pi)))
    if rng.random() < 0.5:
        info["material"] = _assign(obj, photo_material(obj.name, rng))
    else:
        info["material"] = _assign(obj, soft_material(obj.name, rng, contrast=float(rng.uniform(0.1, 0.3))))
    n = int(rng.integers(12, 17))
    elevations = [float(rng.uniform(15, 45))] if rng.random() < 0.5 else [float(rng.uniform(10, 25)),
                                                                           float(rng.uniform(35, 55))]
    margin = [float(m) for m in rng.uniform(0.1, 0.5, size=6)]  # lo x y z, hi x y z: × the object's longest side
    return {"frame": [obj], "others": [], "floor": None, "dirs": ring_directions(n, elevations, rng), "margin": margin,
            "info": {"objects": [info], "rig": {"kind": "rings", "elevations_deg": [round(e, 1) for e in elevations]},
                     "margin": [round(m, 3) for m in margin], "backdrop": True}}


BUILDERS = {"floating": build_floating, "facade": build_facade, "tabletop": build_tabletop,
            "low_texture": build_low_texture, "clutter": build_clutter, "sparse": build_sparse,
            "studio": build_studio}
assert set(BUILDERS) == set(suite_spec.KINDS)


# --------------------------------------------------------------------------- one scene


def build_suite_scene(out_dir: str, spec: dict, grid: int = GRID, samples: int = 16, density: float = 10.0,
                      threads: int = 2, verbose: bool = False, log=None) -> dict:
    """Build, render and save the suite scene `spec` (one of suite_spec.suite_scenes()) into
    out_dir. Returns the scene.json dict."""
    t_build = time.perf_counter()
    rng = np.random.default_rng(spec["seed"])
    out_dir = os.path.abspath(out_dir)
    img_dir = os.path.join(out_dir, "images")
    os.makedirs(img_dir, exist_ok=True)
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    scene = bpy.context.scene
    scene.name = f"Suite {spec['name']}"
    built = BUILDERS[spec["kind"]](rng)
    info_lights = CS._lights(scene, rng)
    if built["info"].get("world_only"):  # a floating object: a flat world behind it, no shadow catcher
        bg = next(n for n in scene.world.node_tree.nodes if n.type == "BACKGROUND")
        bg.inputs["Color"].default_value = CS._colour(rng, value=float(rng.uniform(0.3, 0.8)))
    if built["info"].get("backdrop"):  # a dark backdrop: no world light; a fill lamp opposite the sun
        bg = next(n for n in scene.world.node_tree.nodes if n.type == "BACKGROUND")
        bg.inputs["Color"].default_value = CS._colour(rng, value=float(rng.uniform(0.0, 0.008)))  # linear: ≤ 10 % grey in sRGB
        bg.inputs["Strength"].default_value = 1.0
        fill = bpy.data.objects.new("Fill", bpy.data.lights.new("Fill", "SUN"))
        fill.data.energy = float(rng.uniform(0.8, 1.6))
        fill.data.use_shadow = False
        fill.rotation_euler = (math.radians(float(rng.uniform(50, 70))), 0,
                               math.radians(info_lights["sun_azimuth"] + 180 + float(rng.uniform(-40, 40))))
        scene.collection.objects.link(fill)
        info_lights["fill_energy"] = round(fill.data.energy, 3)
    bpy.context.view_layer.update()
    dg = bpy.context.evaluated_depsgraph_get()

    # the volume: the framed meshes' bounds with a margin (and a slab of the floor)
    tris_frame = CS.scene_triangles(built["frame"], dg)
    lo, hi = tris_frame.reshape(-1, 3).min(axis=0), tris_frame.reshape(-1, 3).max(axis=0)
    if built["floor"] is not None:
        lo[2] = built["floor"]
    extent = float((hi - lo).max())
    if "margin" in built:  # a loose box: its own margin per side
        lo, hi = lo - extent * np.asarray(built["margin"][:3]), hi + extent * np.asarray(built["margin"][3:])
    else:
        lo, hi = lo - 0.04 * extent, hi + 0.04 * extent
    voxel = float(f"{float((hi - lo).max()) / grid * 1.0005:.4g}")
    bbox = np.concatenate([lo, hi])

    # cameras: around the volume's centre; the lens frames the meshes, the image width gives
    # the drawn voxel footprint at the centre's distance
    n = len(built["dirs"])
    centre = (lo + hi) / 2
    radius_b = 0.5 * float(np.linalg.norm(hi - lo))
    distance = float(rng.uniform(2.0, 2.8)) * radius_b
    targets = centre + rng.normal(scale=0.02 * radius_b, size=(n, 3))
    cam_pos = targets + distance * built["dirs"]
    w0, h0 = 320, 240
    f0 = CS._focal_to_fit(tris_frame.reshape(-1, 3)[::5], cam_pos, targets, w0, h0, fill=0.95)
    footprint = float(rng.uniform(*FOOTPRINT_PX))
    width = int(np.clip(8 * round(w0 * footprint / (f0 * voxel / distance) / 8), 128, 640))
    height = width * 3 // 4
    f_px = f0 * width / w0
    lens = f_px * 36.0 / width
    CS.cycles_settings(scene, width, height, samples, threads, bounces=3)
    names, render_s = CS.render_rig(scene, cam_pos, targets, lens, img_dir, verbose=verbose, log=log)
    tris = np.concatenate([tris_frame] + [CS._evaluated_triangles(o, dg) for o in built["others"]])
    truth = CS.write_job_and_truth(out_dir, scene, tris, bbox, voxel, rng, density)
    CS.save_blend(out_dir, scene, bbox, voxel, names[0], verbose=verbose)
    counts, fp = truth["counts"], truth["footprint"]
    info = {
        **{k: spec[k] for k in ("name", "kind", "split", "variant", "seed")},
        "description": suite_spec.DESCRIPTIONS[spec["kind"]],
        "cameras": n, "width": width, "height": height, "samples": samples, "lens_mm": round(lens, 3),
        "focal_px": round(f_px, 2), "camera_distance": round(distance, 3),
        "bbox": [round(float(v), 6) for v in bbox], "voxel_size": voxel,
        "grid_shape": [int(math.ceil(float(e) / voxel - 1e-9)) for e in hi - lo],
        "voxel_footprint_px": {"target": round(footprint, 3), "min": round(float(fp.min()), 3),
                               "median": round(float(np.median(fp)), 3), "max": round(float(fp.max()), 3)},
        **{k: v for k, v in built["info"].items() if k not in ("world_only", "backdrop")}, "lights": info_lights,
        "reference": {"surface_points": int(len(counts)), "seen_by_two": int((counts >= 2).sum()),
                      "seen_by_one": int((counts == 1).sum()), "seen_by_none": int((counts == 0).sum()),
                      "density_per_voxel_face": density},
        "seconds": {"render": round(render_s, 2), "reference": round(truth["seconds"], 2),
                    "total": round(time.perf_counter() - t_build, 2)},
    }
    with open(os.path.join(out_dir, "scene.json"), "w") as f:
        json.dump(info, f, indent=1)
    return info


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=DEFAULT_OUT, help="suite folder (default: runs/suite)")
    p.add_argument("--per-kind", type=int, default=suite_spec.PER_KIND,
                   help=f"variants per kind (even: dev, odd: test; default {suite_spec.PER_KIND})")
    p.add_argument("--split", choices=["all", "dev", "test"], default="all")
    p.add_argument("--kinds", default=",".join(suite_spec.KINDS), help="comma-separated kinds")
    p.add_argument("--grid", type=int, default=GRID, help="voxels along the volume's longest side")
    p.add_argument("--samples", type=int, default=16, help="Cycles samples per pixel")
    p.add_argument("--density", type=float, default=10.0, help="ground-truth points per voxel face area")
    p.add_argument("--threads", type=int, default=2, help="Cycles render threads")
    p.add_argument("--force", action="store_true", help="rebuild scenes that exist")
    p.add_argument("--verbose", action="store_true")
    a = p.parse_args(argv)
    try:
        specs = suite_spec.suite_scenes(a.per_kind, a.split, [k.strip() for k in a.kinds.split(",") if k.strip()])
    except ValueError as e:
        p.error(str(e))
    os.makedirs(a.out, exist_ok=True)
    log = (lambda m: print(m, file=sys.stderr)) if a.verbose else None
    for spec in specs:
        d = os.path.join(a.out, spec["name"])
        if os.path.isfile(os.path.join(d, "scene.json")) and not a.force:
            print(f"{spec['name']}: kept (scene.json exists; --force rebuilds)", file=sys.stderr)
            continue
        info = build_suite_scene(d, spec, a.grid, a.samples, a.density, a.threads, a.verbose, log)
        fp = info["voxel_footprint_px"]
        print(f"{spec['name']}: {info['cameras']} views {info['width']}×{info['height']}, grid "
              f"{'×'.join(map(str, info['grid_shape']))}, footprint {fp['min']:.1f}–{fp['max']:.1f} px "
              f"(median {fp['median']:.1f}); {info['reference']['seen_by_two']:,} of "
              f"{info['reference']['surface_points']:,} surface points seen twice; render "
              f"{info['seconds']['render']:.0f} s, reference {info['seconds']['reference']:.0f} s", file=sys.stderr,
              flush=True)
    manifest = {"suite_seed": suite_spec.SUITE_SEED, "grid": a.grid, "scenes": []}
    for spec in suite_spec.suite_scenes(a.per_kind, "all"):
        if os.path.isfile(os.path.join(a.out, spec["name"], "scene.json")):
            manifest["scenes"].append({k: spec[k] for k in ("name", "kind", "split", "variant")})
    with open(os.path.join(a.out, "manifest.json"), "w") as f:
        json.dump(manifest, f, indent=1)
    return 0


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    sys.exit(main(argv))
