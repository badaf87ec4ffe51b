"""Render the validation suite: Blender scenes of ten kinds at the scale users bring, each
kind in a dev and a test half.

    .venv/bin/python benchmarks/suite_render.py [--out runs/suite] [--per-kind 6]
        [--split all|dev|test] [--kinds floating,facade,...] [--grid N] [--samples 16]
        [--threads 2] [--force]

The kinds, seeds, sizes and split are benchmarks/evaluation/suite_spec.py's (pure Python;
its DESCRIPTIONS say what each kind is), the camera rigs suite_rigs.py's. Each scene is
built with Blender meshes and materials (procedural textures, and photographs that the
scikit-image wheel ships in skimage/data: suite_spec.PHOTOS only), rendered by Cycles on the
CPU at 640×480 (a few at 1280×960), and written as benchmarks/cycles_scenes.py writes its
scenes:

    OUT/NAME/images/camNNN.png, job.json, scene.json, scene.blend
    OUT/NAME/surface.npy     every surface inside the volume (accuracy is measured against it)
    OUT/NAME/reference.npy   the part of it at least two views see (completeness), by ray casts

and OUT/manifest.json lists the scenes (name, kind, split). A scene whose scene.json exists
is kept (the command resumes); --force rebuilds. Each volume's longest side has a number of
voxels drawn in suite_spec.GRID_RANGE, and the lens is set so that a voxel spans a
footprint drawn in suite_spec.FOOTPRINT_PX at 640×480 (less where the framed meshes would
leave the photo; scene.json records both).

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

from demo.cycles_render import look_at

from benchmarks.evaluation import cycles_scenes as CS
from benchmarks.evaluation import suite_rigs as RIGS
from benchmarks.evaluation import suite_spec

ROOT = CS.ROOT
DEFAULT_OUT = os.path.join(ROOT, "runs", "suite")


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


def soft_material(name: str, rng, contrast: float, glossy: bool = False, grain: bool = False):
    """Smooth shading with little texture: a noise between two colours whose brightness
    differs by `contrast` (0: one colour). glossy: low roughness and some specular; grain: a
    faint fine noise on top (features of 1-3 cm, as a painted or glazed surface has), drawn
    after the rest. Returns (material, info)."""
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
    info = {"texture": "soft", "contrast": round(contrast, 3), "scale": round(scale, 3),
            "roughness": round(roughness, 3), "glossy": glossy}
    if not grain:
        nt.links.new(ramp.outputs["Color"], bsdf.inputs["Base Color"])
        return mat, info
    fine = nt.nodes.new("ShaderNodeTexNoise")
    fine.inputs["Scale"].default_value = float(rng.uniform(30, 80))  # repeats per metre
    fine.inputs["Detail"].default_value = 4.0
    nt.links.new(coord.outputs["Object"], fine.inputs["Vector"])
    mix = nt.nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    mix.blend_type = "OVERLAY"
    mix.inputs["Factor"].default_value = float(rng.uniform(0.15, 0.3))
    nt.links.new(ramp.outputs["Color"], mix.inputs["A"])
    nt.links.new(fine.outputs["Color"], mix.inputs["B"])
    nt.links.new(mix.outputs["Result"], bsdf.inputs["Base Color"])
    info.update(grain_scale=round(fine.inputs["Scale"].default_value, 3), grain=round(mix.inputs["Factor"].default_value, 3))
    return mat, info


def _assign(obj, mat_info) -> dict:
    obj.data.materials.append(mat_info[0])
    return mat_info[1]


# --------------------------------------------------------------------------- the kinds
# Each builder makes its meshes in the empty scene and returns a dict: "frame" (meshes the
# volume and the framing are taken from), "others" (rendered, in the ground truth, e.g. a
# ground), "floor" (z the volume starts at, or None to take the meshes' own bottom),
# "dirs" (unit directions from the volume's centre to the cameras) and "info".


def _views(kind: str, rng) -> int:
    """The scene's number of views, drawn in the kind's range (suite_spec.VIEWS)."""
    lo, hi = suite_spec.VIEWS[kind]
    return int(rng.integers(lo, hi + 1))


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
    info["material"] = _assign(obj, soft_material(obj.name, rng, contrast=float(rng.uniform(0.12, 0.3)), grain=True))
    n = _views("floating", rng)
    elevations = [float(rng.uniform(5, 20))] if rng.random() < 0.4 else [float(rng.uniform(0, 12)),
                                                                          float(rng.uniform(25, 40))]
    return {"frame": [obj], "others": [], "floor": None, "dirs": RIGS.ring_directions(n, elevations, rng),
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
    n = _views("facade", rng)
    rows = sorted(float(e) for e in rng.uniform(5, 35, size=2))
    dirs = RIGS.arc_directions(n, rows, float(rng.uniform(70, 100)), -90.0)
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
    n = _views("tabletop", rng)
    rows = [float(rng.uniform(20, 30)), float(rng.uniform(35, 45)), float(rng.uniform(50, 60))]
    dirs = RIGS.arc_directions(n, rows, float(rng.uniform(140, 180)), float(rng.uniform(0, 360)))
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
    dirs = RIGS.hemisphere_directions(_views("low_texture", rng), rng)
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
    dirs = RIGS.handheld_directions(_views("clutter", rng), rng)
    return {"frame": objs, "others": [ground], "floor": 0.0, "dirs": dirs,
            "info": {"objects": infos, "ground": ginfo, "rig": {"kind": "handheld"}}}


def build_sparse(rng) -> dict:
    kinds = [str(k) for k in rng.choice(CS.SHAPES, size=3, replace=False)]
    sizes = rng.uniform(0.25, 0.45, size=3)
    spots = CS.non_overlapping_positions(rng, sizes, disc=0.6)
    objs, infos = _placed_shapes(kinds, sizes, spots, rng, lambda obj: _photo_or_procedural(obj, rng, 0.4))
    ground, ginfo = _ground(rng)
    n = _views("sparse", rng)
    rig = "rings" if rng.random() < 0.5 else "hemisphere"
    dirs = (RIGS.ring_directions(n, [float(rng.uniform(15, 30)), float(rng.uniform(40, 60))], rng) if rig == "rings"
            else RIGS.hemisphere_directions(n, rng))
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
        info["material"] = _assign(obj, soft_material(obj.name, rng, contrast=float(rng.uniform(0.1, 0.3)), grain=True))
    n = _views("studio", rng)
    elevations = [float(rng.uniform(15, 45))] if rng.random() < 0.5 else [float(rng.uniform(10, 25)),
                                                                           float(rng.uniform(35, 55))]
    margin = [float(m) for m in rng.uniform(0.1, 0.5, size=6)]  # lo x y z, hi x y z: × the object's longest side
    return {"frame": [obj], "others": [], "floor": None, "dirs": RIGS.ring_directions(n, elevations, rng), "margin": margin,
            "info": {"objects": [info], "rig": {"kind": "rings", "elevations_deg": [round(e, 1) for e in elevations]},
                     "margin": [round(m, 3) for m in margin], "backdrop": True}}


def metal_material(name: str, rng):
    """A polished metal (metallic 1, roughness 0.05-0.3) of a silver, gold or copper tone:
    what it shows is the room it reflects, so it changes with the view. Returns (material, info)."""
    tone = str(rng.choice(["silver", "gold", "copper"]))
    colour = {"silver": (0.9, 0.9, 0.92), "gold": (0.95, 0.75, 0.35), "copper": (0.93, 0.6, 0.45)}[tone]
    roughness = float(rng.uniform(0.05, 0.3))
    mat, nt, bsdf = _principled(name, roughness)
    bsdf.inputs["Metallic"].default_value = 1.0
    bsdf.inputs["Base Color"].default_value = (*colour, 1.0)
    return mat, {"texture": "metal", "tone": tone, "roughness": round(roughness, 3)}


def _slab(name: str, centre, size):
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=tuple(float(c) for c in centre))
    obj = bpy.context.active_object
    obj.name = name
    obj.scale = tuple(float(v) for v in size)
    bpy.ops.object.transform_apply(scale=True)
    return obj


def build_indoor(rng) -> dict:
    """A room's corner seen from inside, as a user films a room: two walls (on x = 0 and
    y = 0) and a floor (z = 0), 2.6-3.2 m wide, with a table, a box and a shiny ball in
    front; the views stand on an arc about 3 m from the corner at eye height, inside the
    volume, each aimed at another part of the corner."""
    W, D = (float(v) for v in rng.uniform(2.6, 3.2, size=2))
    H = float(rng.uniform(2.2, 2.6))
    t = 0.08
    objs, infos = [], []
    wall_photos = [str(p) for p in rng.choice(["brick", "rocket", "coffee", "chelsea"], size=2, replace=False)]
    wall_x = _slab("WallX", (-t / 2, D / 2, H / 2), (t, D + t, H))
    infos.append({"kind": "wall", "plane": "x=0", "material": _assign(wall_x, photo_material("WallX", rng, wall_photos[0]))})
    wall_y = _slab("WallY", (W / 2, -t / 2, H / 2), (W + t, t, H))
    infos.append({"kind": "wall", "plane": "y=0", "material": _assign(wall_y, photo_material("WallY", rng, wall_photos[1]))})
    floor = _slab("Floor", (W / 2, D / 2, -t / 2), (W + t, D + t, t))
    infos.append({"kind": "floor", "material": _assign(floor, CS.make_material("Floor", rng,
                                                                               str(rng.choice(["checker", "brick", "noise"]))))})
    objs += [wall_x, wall_y, floor]
    # a table: a top on four legs
    tx, ty = float(rng.uniform(0.7, 1.2)), float(rng.uniform(0.7, 1.2))
    tw, td, th = float(rng.uniform(0.6, 0.9)), float(rng.uniform(0.5, 0.7)), float(rng.uniform(0.65, 0.8))
    table_mat = photo_material("Table", rng, "coffee")
    parts = [_slab("TableTop", (tx, ty, th - 0.02), (tw, td, 0.04))]
    for i, (sx, sy) in enumerate(((-1, -1), (-1, 1), (1, -1), (1, 1))):
        parts.append(_slab(f"TableLeg{i}", (tx + sx * (tw / 2 - 0.04), ty + sy * (td / 2 - 0.04), (th - 0.04) / 2),
                           (0.04, 0.04, th - 0.04)))
    for part in parts:
        part.data.materials.append(table_mat[0])
    objs += parts
    infos.append({"kind": "table", "size": [round(tw, 3), round(td, 3), round(th, 3)], "material": table_mat[1]})
    # a box on the floor, away from the table
    bs = float(rng.uniform(0.3, 0.45))
    bx, by = float(rng.uniform(0.3, 0.5)), float(rng.uniform(1.6, 2.0))
    if rng.random() < 0.5:
        bx, by = by, bx
    box = _slab("Box", (bx, by, bs / 2), (bs, bs * float(rng.uniform(0.8, 1.2)), bs))
    box.rotation_euler.z = float(rng.uniform(-0.4, 0.4))
    infos.append({"kind": "box", "size": round(bs, 3), "material": _assign(box, CS.make_material("Box", rng))})
    objs.append(box)
    # a shiny ball on the table
    r = float(rng.uniform(0.1, 0.15))
    bpy.ops.mesh.primitive_uv_sphere_add(radius=r, segments=48, ring_count=24,
                                         location=(tx + float(rng.uniform(-0.15, 0.15)), ty + float(rng.uniform(-0.1, 0.1)), th + r))
    ball = bpy.context.active_object
    ball.name = "Ball"
    bpy.ops.object.shade_smooth()
    infos.append({"kind": "ball", "radius": round(r, 3), "material": _assign(ball, metal_material("Ball", rng))})
    objs.append(ball)
    pos, targets = RIGS.corner_arc_positions(_views("indoor", rng), rng)
    bbox = np.array([-0.03, -0.03, -0.03, W, D, H], float)
    return {"frame": objs, "others": [], "floor": 0.0, "cameras": (pos, targets), "bbox": bbox, "fit": False,
            "info": {"objects": infos, "room": [round(W, 3), round(D, 3), round(H, 3)],
                     "rig": {"kind": "arc from inside", "radius_m": round(float(np.median(np.linalg.norm(pos[:, :2], axis=1))), 3)}}}


def build_turntable(rng) -> dict:
    """An object turned on a turntable before a fixed camera (one or two heights), as a user
    shoots small things at home: the room behind it (a photo-textured wall, a shelf of
    objects) stays put in every photo while the object turns, so the background obeys no
    multi-view geometry, and the light turns with respect to the object."""
    bpy.ops.object.empty_add(location=(0, 0, 0))
    pivot = bpy.context.active_object
    pivot.name = "Turntable"
    r_disc = float(rng.uniform(0.45, 0.6))
    bpy.ops.mesh.primitive_cylinder_add(radius=r_disc, depth=0.03, vertices=64, location=(0, 0, 0.015))
    disc = bpy.context.active_object
    disc.name = "Disc"
    dinfo = _assign(disc, CS.make_material("Disc", rng, str(rng.choice(["noise", "voronoi", "magic"]))))
    kind = str(rng.choice(["suzanne", "displaced_cube", "cylinder", "torus", "cone"]))
    obj, info = CS.add_shape(kind, float(rng.uniform(0.3, 0.42)), rng)
    obj.name = f"Turned_{kind}"
    obj.location.z += 0.03
    obj.rotation_euler.z = float(rng.uniform(0, 2 * math.pi))
    info["material"] = _assign(obj, photo_material(obj.name, rng) if rng.random() < 0.6 else CS.make_material(obj.name, rng))
    for o in (disc, obj):
        o.parent = pivot
    # the room behind, fixed: a wall 2-3 m behind the turntable and a shelf of things before it
    back = float(rng.uniform(2.0, 3.0))
    wall = _slab("BackWall", (0, back, 1.5), (6.0, 0.1, 4.0))
    bg_infos = [{"kind": "back wall", "distance": round(back, 3),
                 "material": _assign(wall, photo_material("BackWall", rng, str(rng.choice(["brick", "rocket"]))))}]
    shelf = _slab("Shelf", (0, back - 0.5, 0.35), (3.0, 0.4, 0.05))
    bg_infos.append({"kind": "shelf", "material": _assign(shelf, CS.make_material("Shelf", rng))})
    table = _slab("Table", (0, 0.3, -0.08), (3.0, 2.0, 0.04))
    bpy.ops.mesh.primitive_cylinder_add(radius=0.15, depth=0.06, vertices=32, location=(0, 0, -0.03))
    base = bpy.context.active_object
    base.name = "TurntableBase"
    bg_infos.append({"kind": "table", "material": _assign(table, photo_material("Table", rng, "coffee"))})
    base.data.materials.append(table.data.materials[0])
    static = [wall, shelf, table, base]
    for i, x in enumerate(np.linspace(-1.2, 1.2, int(rng.integers(4, 7)))):
        o, oi = CS.add_shape(str(rng.choice(CS.SHAPES)), float(rng.uniform(0.1, 0.18)), rng)
        o.name = f"ShelfThing{i}"
        CS.place(o, (float(x) + float(rng.uniform(-0.1, 0.1)), back - 0.5), rng.uniform(0, 2 * math.pi))
        o.location.z += 0.375
        oi["material"] = _assign(o, _photo_or_procedural(o, rng, 0.4))
        static.append(o)
        bg_infos.append(oi)
    n = _views("turntable", rng)
    elevations = [float(rng.uniform(15, 35))] if rng.random() < 0.5 else [float(rng.uniform(10, 20)),
                                                                           float(rng.uniform(30, 45))]
    # the volume stops at the disc's bottom: the fixed base and table under it are background
    return {"frame": [obj], "others": [disc], "floor": 0.0, "floor_exact": True, "fixed_camera": True,
            "dirs": RIGS.ring_directions(n, elevations, rng),
            "render": lambda scene, pos, tgt, lens, img_dir, verbose=False, log=None:
                turntable_render(scene, pivot, pos, tgt, lens, img_dir, verbose, log),
            "info": {"objects": [info], "disc": {"radius": round(r_disc, 3), "material": dinfo}, "background": bg_infos,
                     "rig": {"kind": "turntable", "elevations_deg": [round(e, 1) for e in elevations]}}}


def turntable_render(scene, pivot, cam_pos: np.ndarray, targets: np.ndarray, lens: float, img_dir: str,
                     verbose: bool = False, log=None) -> tuple[list, float]:
    """Render a turntable capture. cam_pos/targets are the views in the turntable's frame (the
    cameras the job gets); each photo is taken by one fixed camera in front of the turntable
    (at azimuth −90°) with the turntable turned so that the view lands there. Adds the job's
    cameras (with their photos as background images) and leaves the turntable as it was."""
    from mathutils import Matrix

    shooter = bpy.data.objects.new("ShootingCamera", bpy.data.cameras.new("ShootingCamera"))
    shooter.data.lens, shooter.data.sensor_width, shooter.data.clip_start, shooter.data.clip_end = lens, 36.0, 0.05, 100.0
    scene.collection.objects.link(shooter)

    def shoot(i, cam):
        bpy.context.view_layer.update()
        turn = -math.pi / 2 - math.atan2(float(cam_pos[i][1]), float(cam_pos[i][0]))
        pivot.rotation_euler.z = turn
        shooter.matrix_world = Matrix.Rotation(turn, 4, "Z") @ cam.matrix_world
        return shooter

    names, seconds = CS.render_rig(scene, cam_pos, targets, lens, img_dir, verbose, log, shoot=shoot)
    pivot.rotation_euler.z = 0.0
    bpy.data.objects.remove(shooter, do_unlink=True)
    bpy.context.view_layer.update()
    return names, seconds


def build_shiny(rng) -> dict:
    """One or two polished metal objects among three or four matte, textured ones on a
    ground: surfaces whose look changes with the view beside ones that do not."""
    n_metal, n_matte = int(rng.integers(1, 3)), int(rng.integers(3, 5))
    kinds = [str(k) for k in rng.choice(CS.SHAPES, size=n_metal + n_matte, replace=True)]
    sizes = rng.uniform(0.18, 0.32, size=len(kinds))
    spots = CS.non_overlapping_positions(rng, sizes, disc=0.55)
    metal = set(int(i) for i in rng.choice(len(kinds), size=n_metal, replace=False))
    is_metal = iter([i in metal for i in range(len(kinds))])  # _placed_shapes asks in the shapes' order

    def material(obj):
        if next(is_metal):
            bpy.ops.object.shade_smooth()
            return metal_material(obj.name, rng)
        return _photo_or_procedural(obj, rng, 0.5)

    objs, infos = _placed_shapes(kinds, sizes, spots, rng, material)
    ground, ginfo = _ground(rng)
    n = _views("shiny", rng)
    rig = "handheld" if rng.random() < 0.5 else "hemisphere"
    dirs = RIGS.handheld_directions(n, rng) if rig == "handheld" else RIGS.hemisphere_directions(n, rng)
    return {"frame": objs, "others": [ground], "floor": 0.0, "dirs": dirs,
            "info": {"objects": infos, "ground": ginfo, "metal": sorted(metal), "rig": {"kind": rig}}}


BUILDERS = {"floating": build_floating, "facade": build_facade, "tabletop": build_tabletop,
            "low_texture": build_low_texture, "clutter": build_clutter, "sparse": build_sparse,
            "studio": build_studio, "indoor": build_indoor, "turntable": build_turntable, "shiny": build_shiny}
assert set(BUILDERS) == set(suite_spec.KINDS)


# --------------------------------------------------------------------------- one scene


def voxel_of(lo, hi, grid: int) -> float:
    """The voxel size (4 significant digits) that gives the box's longest side at most grid voxels."""
    return float(f"{float((np.asarray(hi) - np.asarray(lo)).max()) / grid * 1.0005:.4g}")


def _camera_axes(pos, target):
    fwd = target - pos
    fwd = fwd / np.linalg.norm(fwd)
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    return fwd, right, np.cross(right, fwd)


def _median_depth(points: np.ndarray, cam_pos: np.ndarray, targets: np.ndarray, f_px: float, w: int, h: int) -> float:
    """Median depth of the points that fall in the photos of cameras at cam_pos looking at
    targets with focal length f_px (Blender's up = +z): the distance a footprint is set at."""
    depths = []
    for c, t in zip(cam_pos, targets):
        fwd, right, up = _camera_axes(c, t)
        d = points - c
        z = d @ fwd
        front = z > 1e-6
        x, y = f_px * (d[front] @ right) / z[front], f_px * (d[front] @ up) / z[front]
        depths.append(z[front][(np.abs(x) < w / 2) & (np.abs(y) < h / 2)])
    depths = np.concatenate(depths)
    return float(np.median(depths)) if len(depths) else float(np.median(np.linalg.norm(targets - cam_pos, axis=1)))


def build_suite_scene(out_dir: str, spec: dict, grid: int | None = None, samples: int = 16, density: float = 8.0,
                      threads: int = 2, verbose: bool = False, log=None, image_scale: float = 1.0) -> dict:
    """Build, render and save the suite scene `spec` (one of suite_spec.suite_scenes()) into
    out_dir. Returns the scene.json dict.

    grid: voxels along the volume's longest side (None: the scene's own draw in
    suite_spec.GRID_RANGE); image_scale: photos this much smaller than the scene's size, with
    the lens scaled alike (tests render tiny scenes; the suite renders at 1). Either changes
    only sizes: the scene's objects, lights and cameras are drawn alike.
    """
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
    drawn_grid = int(rng.integers(suite_spec.GRID_RANGE[0], suite_spec.GRID_RANGE[1] + 1))
    grid = int(grid or drawn_grid)
    footprint = float(rng.uniform(*suite_spec.FOOTPRINT_PX))
    bpy.context.view_layer.update()
    dg = bpy.context.evaluated_depsgraph_get()

    # the volume: the builder's, or the framed meshes' bounds with a margin (and a slab of the floor)
    tris_frame = CS.scene_triangles(built["frame"], dg)
    if "bbox" in built:
        lo, hi = np.asarray(built["bbox"][:3], float), np.asarray(built["bbox"][3:], float)
    else:
        lo, hi = tris_frame.reshape(-1, 3).min(axis=0), tris_frame.reshape(-1, 3).max(axis=0)
        if built["floor"] is not None:
            lo[2] = built["floor"]
        extent = float((hi - lo).max())
        if "margin" in built:  # a loose box: its own margin per side
            lo, hi = lo - extent * np.asarray(built["margin"][:3]), hi + extent * np.asarray(built["margin"][3:])
        else:
            lo, hi = lo - 0.04 * extent, hi + 0.04 * extent
        if built.get("floor_exact"):
            lo[2] = built["floor"] - 0.1 * voxel_of(lo, hi, grid)
    voxel = voxel_of(lo, hi, grid)
    bbox = np.concatenate([lo, hi])

    # cameras: the builder's, or round the volume's centre; the lens gives the drawn voxel
    # footprint at the views' distance, unless the framed meshes would leave the photo
    centre = (lo + hi) / 2
    radius_b = 0.5 * float(np.linalg.norm(hi - lo))
    distance = float(rng.uniform(2.0, 2.8)) * radius_b
    if "cameras" in built:
        cam_pos, targets = (np.asarray(a, float) for a in built["cameras"])
    else:
        n = len(built["dirs"])
        # aimed about the centre, as a hand aims; a turntable's camera does not move at all
        targets = centre + rng.normal(scale=0.02 * radius_b, size=(n, 3)) * (0.0 if built.get("fixed_camera") else 1.0)
        cam_pos = targets + distance * built["dirs"]
    n = len(cam_pos)
    w0, h0 = suite_spec.IMAGE_SIZE
    # the meshes' median depth in the views (a first lens from the targets' distance says
    # what is in the frame); the drawn grid's voxel, so that a test's small grid keeps the lens
    voxel_drawn = voxel * grid / drawn_grid
    view_dist = float(np.median(np.linalg.norm(targets - cam_pos, axis=1)))
    tris_vol = np.concatenate([tris_frame] + [CS._evaluated_triangles(o, dg) for o in built["others"]])
    area = 0.5 * float(np.linalg.norm(np.cross(tris_vol[:, 1] - tris_vol[:, 0], tris_vol[:, 2] - tris_vol[:, 0]), axis=1).sum())
    in_volume = CS.sample_surface(tris_vol, 20_000 / area, np.random.default_rng(0), bbox)[0]  # its own stream
    view_dist = _median_depth(in_volume, cam_pos, targets, footprint * view_dist / voxel_drawn, *suite_spec.IMAGE_SIZE)
    f0 = footprint * view_dist / voxel_drawn
    fitted = False
    if built.get("fit", True):
        f_fit = CS._focal_to_fit(tris_frame.reshape(-1, 3)[::5], cam_pos, targets, w0, h0, fill=0.95)
        fitted = f_fit < f0
        f0 = min(f0, f_fit)
    width, height = (max(16, int(round(v * image_scale / 8)) * 8) for v in spec["image_size"])
    f_px = f0 * width / w0
    lens = f_px * 36.0 / width
    CS.cycles_settings(scene, width, height, samples, threads, bounces=3)
    render = built.get("render", CS.render_rig)
    names, render_s = render(scene, cam_pos, targets, lens, img_dir, verbose=verbose, log=log)
    tris = np.concatenate([tris_frame] + [CS._evaluated_triangles(o, dg) for o in built["others"]])
    truth = CS.write_job_and_truth(out_dir, scene, tris, bbox, voxel, rng, density)
    CS.save_blend(out_dir, scene, bbox, voxel, names[0], verbose=verbose)
    counts, fp = truth["counts"], truth["footprint"]
    cams = CS.addon_modules()[1].load_job(out_dir).cameras
    at_centre = [float(c.K[0, 0] * voxel / d) for c in cams for d in [float((c.R @ centre + c.t)[2])] if d > 0]
    info = {
        **{k: spec[k] for k in ("name", "kind", "split", "variant", "seed")},
        "description": suite_spec.DESCRIPTIONS[spec["kind"]],
        "cameras": n, "width": width, "height": height, "samples": samples, "lens_mm": round(lens, 3),
        "focal_px": round(f_px, 2), "camera_distance": round(view_dist, 3),
        "bbox": [round(float(v), 6) for v in bbox], "voxel_size": voxel,
        "grid_shape": [int(math.ceil(float(e) / voxel - 1e-9)) for e in hi - lo],
        "voxel_footprint_px": {"target_640": round(footprint, 3), "lens_fitted_to_frame": bool(fitted),
                               "min": round(float(fp.min()), 3), "median": round(float(np.median(fp)), 3),
                               "max": round(float(fp.max()), 3),
                               "at_volume_centre_median": round(float(np.median(at_centre)), 3)},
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
    p.add_argument("--grid", type=int, default=None,
                   help=f"voxels along every volume's longest side (default: each scene's own, drawn in "
                        f"{suite_spec.GRID_RANGE[0]}-{suite_spec.GRID_RANGE[1]})")
    p.add_argument("--samples", type=int, default=16, help="Cycles samples per pixel")
    p.add_argument("--density", type=float, default=8.0, help="ground-truth points per voxel face area")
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
    manifest = {"suite_seed": suite_spec.SUITE_SEED, "scenes": []}
    for spec in suite_spec.suite_scenes(a.per_kind, "all"):
        if os.path.isfile(os.path.join(a.out, spec["name"], "scene.json")):
            manifest["scenes"].append({k: spec[k] for k in ("name", "kind", "split", "variant")})
    with open(os.path.join(a.out, "manifest.json"), "w") as f:
        json.dump(manifest, f, indent=1)
    return 0


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    sys.exit(main(argv))
