"""Random Blender meshes for training scenes: primitives with subdivision, displacement,
bevels and booleans; Suzanne; thin rods and handles; cups and other concave parts; walls
with windows and relief. Every shape is a real mesh object with modifiers, so Cycles renders
and the labels (datagen/labels.py, from the evaluated mesh) see the same surface.

Objects are built with bmesh (no operators, no context needed); z is up, sizes in world
units (a shape is about `size` across).
"""
from __future__ import annotations

import math

import bmesh
import bpy
import numpy as np
from mathutils import Euler

#: Boolean cutters live here and are never rendered.
CUTTERS = "cutters"


def _link(obj, scene) -> None:
    scene.collection.objects.link(obj)


def mesh_object(name: str, bm: bmesh.types.BMesh, scene, smooth: bool = False):
    me = bpy.data.meshes.new(name)
    bm.to_mesh(me)
    bm.free()
    if smooth:
        me.shade_smooth()
    obj = bpy.data.objects.new(name, me)
    _link(obj, scene)
    return obj


def _bm_primitive(kind: str, rng, size: float) -> tuple[bmesh.types.BMesh, bool]:
    """A bmesh primitive about `size` across → (bmesh, smooth shading)."""
    bm = bmesh.new()
    r = size / 2
    if kind == "cube":
        bmesh.ops.create_cube(bm, size=1.0)
        bmesh.ops.scale(bm, vec=tuple(size * rng.uniform(0.5, 1.0, 3)), verts=bm.verts)
        return bm, False
    if kind == "sphere":
        bmesh.ops.create_uvsphere(bm, u_segments=32, v_segments=16, radius=r)
        bmesh.ops.scale(bm, vec=tuple(rng.uniform(0.6, 1.0, 3)), verts=bm.verts)
        return bm, True
    if kind == "ico":
        bmesh.ops.create_icosphere(bm, subdivisions=int(rng.integers(1, 4)), radius=r)
        return bm, bool(rng.random() < 0.5)
    if kind in ("cylinder", "cone"):
        r2 = r * (rng.uniform(0.0, 0.7) if kind == "cone" else 1.0)
        bmesh.ops.create_cone(bm, cap_ends=True, segments=int(rng.integers(6, 40)), radius1=r * rng.uniform(0.5, 1.0),
                              radius2=r2, depth=size * rng.uniform(0.5, 1.2))
        return bm, True
    if kind == "torus":
        _torus(bm, r * rng.uniform(0.6, 0.9), r * rng.uniform(0.1, 0.35), 40, 16)
        return bm, True
    if kind == "monkey":
        bmesh.ops.create_monkey(bm)
        bmesh.ops.scale(bm, vec=(r, r, r), verts=bm.verts)
        return bm, True
    raise ValueError(f"unknown primitive {kind!r}")


def _torus(bm, R: float, r: float, n_major: int, n_minor: int, arc: float = 2 * math.pi) -> None:
    """A torus (or, with arc < 2π, an open tube bent along an arc: a handle) in the xz…xy plane."""
    closed = arc >= 2 * math.pi - 1e-6
    n_rings = n_major if closed else n_major + 1
    rings = []
    for i in range(n_rings):
        a = arc * i / n_major
        ring = []
        for j in range(n_minor):
            b = 2 * math.pi * j / n_minor
            rho = R + r * math.cos(b)
            ring.append(bm.verts.new((rho * math.cos(a), rho * math.sin(a), r * math.sin(b))))
        rings.append(ring)
    for i in range(n_major if closed else n_major):
        a, b = rings[i], rings[(i + 1) % n_rings]
        for j in range(n_minor):
            bm.faces.new((a[j], a[(j + 1) % n_minor], b[(j + 1) % n_minor], b[j]))
    if not closed:  # cap the two ends
        bm.faces.new(rings[0][::-1])
        bm.faces.new(rings[-1])


def add_subsurf(obj, levels: int) -> None:
    m = obj.modifiers.new("Subdivision", "SUBSURF")
    m.levels = m.render_levels = levels  # the same in the depsgraph the labels read


def add_bevel(obj, width: float, segments: int) -> None:
    m = obj.modifiers.new("Bevel", "BEVEL")
    m.width = width
    m.segments = segments
    m.limit_method = "ANGLE"


def add_displace(obj, rng, strength: float) -> None:
    tex = bpy.data.textures.new(obj.name + "_disp", str(rng.choice(["CLOUDS", "VORONOI", "MARBLE", "STUCCI", "DISTORTED_NOISE"])))
    tex.noise_scale = float(rng.uniform(0.1, 0.6))
    m = obj.modifiers.new("Displace", "DISPLACE")
    m.texture = tex
    m.texture_coords = "LOCAL"
    m.strength = strength
    m.mid_level = 0.5


def add_boolean(obj, cutter, operation: str = "DIFFERENCE") -> None:
    m = obj.modifiers.new("Boolean", "BOOLEAN")
    m.object = cutter
    m.operation = operation
    m.solver = "EXACT"


def cutter_object(name: str, bm, scene, location, rotation=(0, 0, 0)):
    """A boolean cutter: hidden from renders and from the labels (collection CUTTERS)."""
    coll = bpy.data.collections.get(CUTTERS)
    if coll is None:
        coll = bpy.data.collections.new(CUTTERS)
        scene.collection.children.link(coll)
    me = bpy.data.meshes.new(name)
    bm.to_mesh(me)
    bm.free()
    obj = bpy.data.objects.new(name, me)
    coll.objects.link(obj)
    obj.location = location
    obj.rotation_euler = rotation
    obj.hide_render = True
    obj.display_type = "WIRE"
    return obj


def _random_cutter_bm(rng, size: float):
    bm = bmesh.new()
    k = rng.choice(["cube", "sphere", "cylinder"])
    if k == "cube":
        bmesh.ops.create_cube(bm, size=size)
    elif k == "sphere":
        bmesh.ops.create_uvsphere(bm, u_segments=24, v_segments=12, radius=size / 2)
    else:
        bmesh.ops.create_cone(bm, cap_ends=True, segments=24, radius1=size / 4, radius2=size / 4, depth=size * 2)
    return bm


def primitive(rng, scene, name: str, size: float):
    """A primitive, possibly with a boolean cut, bevel, subdivision and displacement."""
    kind = str(rng.choice(["cube", "sphere", "ico", "cylinder", "cone", "torus", "monkey"], p=[0.22, 0.14, 0.1, 0.16, 0.1, 0.1, 0.18]))
    bm, smooth = _bm_primitive(kind, rng, size)
    obj = mesh_object(name, bm, scene, smooth)
    if kind in ("cube", "cylinder", "cone") and rng.random() < 0.45:
        cut = cutter_object(name + "_cut", _random_cutter_bm(rng, size * rng.uniform(0.3, 0.7)), scene,
                            location=tuple(rng.uniform(-0.4, 0.4, 3) * size), rotation=tuple(rng.uniform(0, 3.14, 3)))
        add_boolean(obj, cut)
    if kind in ("cube", "cylinder", "cone") and rng.random() < 0.6:
        add_bevel(obj, size * rng.uniform(0.01, 0.08), int(rng.integers(1, 4)))
    if kind == "monkey" or (smooth and rng.random() < 0.5):
        add_subsurf(obj, int(rng.integers(1, 3)))
    if kind in ("sphere", "ico", "cube", "torus") and rng.random() < 0.4:
        if kind in ("cube", "ico"):
            add_subsurf(obj, 3 if kind == "cube" else 1)
        add_displace(obj, rng, size * rng.uniform(0.02, 0.12))
    return obj, kind


def rod(rng, scene, name: str, length: float, radius: float):
    """A thin rod (a capped cylinder), possibly thinner than a voxel."""
    bm = bmesh.new()
    bmesh.ops.create_cone(bm, cap_ends=True, segments=int(rng.integers(6, 16)), radius1=radius, radius2=radius, depth=length)
    return mesh_object(name, bm, scene, smooth=True)


def cup(rng, scene, name: str, size: float):
    """A cup or bowl: a cylinder (or half sphere) hollowed by a boolean, maybe with a handle."""
    r, h = size / 2 * rng.uniform(0.5, 1.0), size * rng.uniform(0.5, 1.1)
    wall = r * rng.uniform(0.08, 0.2)
    bm = bmesh.new()
    bmesh.ops.create_cone(bm, cap_ends=True, segments=40, radius1=r * rng.uniform(0.7, 1.0), radius2=r, depth=h)
    obj = mesh_object(name, bm, scene, smooth=True)
    inner = bmesh.new()
    bmesh.ops.create_cone(inner, cap_ends=True, segments=40, radius1=r - wall, radius2=r - wall, depth=h)
    cut = cutter_object(name + "_hollow", inner, scene, location=(0, 0, wall))
    add_boolean(obj, cut)
    add_bevel(obj, wall * 0.3, 2)
    parts = [obj]
    if rng.random() < 0.6:
        hb = bmesh.new()
        _torus(hb, h * 0.3, wall * rng.uniform(0.4, 0.9), 16, 10, arc=math.pi)
        handle = mesh_object(name + "_handle", hb, scene, smooth=True)
        # the half tube turned into the xz plane, bulging to +x
        handle.rotation_euler = (Euler((math.pi / 2, 0, 0)).to_matrix() @ Euler((0, 0, -math.pi / 2)).to_matrix()).to_euler()
        handle.location = (r * 0.95, 0, 0)
        handle.parent = obj
        parts.append(handle)
    return obj, parts


def bracket(rng, scene, name: str, size: float):
    """A concave part: an L, U or box with a spherical crater."""
    bm = bmesh.new()
    kind = rng.choice(["L", "U", "crater"])
    t = size * rng.uniform(0.12, 0.3)
    blocks = {
        "L": [((0, 0, -size / 2 + t / 2), (size, size * 0.6, t)), ((-size / 2 + t / 2, 0, 0), (t, size * 0.6, size))],
        "U": [((0, 0, -size / 2 + t / 2), (size, size * 0.6, t)), ((-size / 2 + t / 2, 0, 0), (t, size * 0.6, size)),
              ((size / 2 - t / 2, 0, 0), (t, size * 0.6, size))],
        "crater": [((0, 0, 0), (size, size, size * 0.6))],
    }[kind]
    for loc, dims in blocks:
        ret = bmesh.ops.create_cube(bm, size=1.0)
        bmesh.ops.scale(bm, vec=dims, verts=ret["verts"])
        bmesh.ops.translate(bm, vec=loc, verts=ret["verts"])
    obj = mesh_object(name, bm, scene)
    if len(blocks) > 1:  # overlapping blocks → one closed surface
        m = obj.modifiers.new("Weld", "REMESH")
        m.mode = "SHARP"
        m.octree_depth = 6
        m.use_remove_disconnected = False
    if kind == "crater":
        sb = bmesh.new()
        bmesh.ops.create_uvsphere(sb, u_segments=32, v_segments=16, radius=size * 0.45)
        add_boolean(obj, cutter_object(name + "_crater", sb, scene, location=(0, 0, size * 0.35)))
    add_bevel(obj, size * 0.02, 2)
    return obj


def wall(rng, scene, name: str, width: float, height: float, thickness: float):
    """A wall standing on z = 0 facing −y, with windows or niches cut by booleans, relief
    blocks (ledges, pilasters, steps) and an optional stone-like displacement."""
    bm = bmesh.new()
    ret = bmesh.ops.create_cube(bm, size=1.0)
    bmesh.ops.scale(bm, vec=(width, thickness, height), verts=ret["verts"])
    bmesh.ops.translate(bm, vec=(0, 0, height / 2), verts=ret["verts"])
    # relief: boxes on the front face
    for _ in range(int(rng.integers(0, 6))):
        w = rng.uniform(0.05, 0.5) * width
        h = rng.uniform(0.03, 0.6) * height
        d = rng.uniform(0.03, 0.25) * height
        x = rng.uniform(-width / 2 + w / 2, width / 2 - w / 2)
        z = rng.uniform(h / 2, height - h / 2)
        r = bmesh.ops.create_cube(bm, size=1.0)
        bmesh.ops.scale(bm, vec=(w, d + thickness / 2, h), verts=r["verts"])
        bmesh.ops.translate(bm, vec=(x, -(d + thickness / 2) / 2, z), verts=r["verts"])
    obj = mesh_object(name, bm, scene)
    m = obj.modifiers.new("Weld", "REMESH")  # the overlapping blocks become one surface
    m.mode = "SHARP"
    m.octree_depth = 7
    m.use_remove_disconnected = False
    n_win = int(rng.integers(0, 5))
    for k in range(n_win):
        cb = bmesh.new()
        bmesh.ops.create_cube(cb, size=1.0)
        ww, wh = rng.uniform(0.08, 0.25) * width, rng.uniform(0.15, 0.35) * height
        depth = thickness * (3.0 if rng.random() < 0.5 else 1.2)  # through (window) or a niche
        bmesh.ops.scale(cb, vec=(ww, depth, wh), verts=cb.verts)
        x = rng.uniform(-width / 2 + ww, width / 2 - ww)
        z = rng.uniform(wh, height - wh / 2)
        add_boolean(obj, cutter_object(f"{name}_win{k}", cb, scene, location=(x, -thickness / 2, z)))
    if rng.random() < 0.35:
        add_displace(obj, rng, height * rng.uniform(0.005, 0.02))
    return obj
