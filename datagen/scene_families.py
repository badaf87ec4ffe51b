"""Random training scenes for Blender/Cycles, in families like the scenes users bring.

- object: one composed object (a primitive with booleans, bevels, subdivision, displacement;
  Suzanne; a cup with a handle; a concave bracket), floating or on a ground, seen by rings,
  two rings, a hemisphere or a sparse set;
- tabletop: a ground with several objects, thin rods and cups, seen by DTU-like arcs, a
  hemisphere, a ring, a front arc or a sparse set;
- facade: a wall with windows, niches and relief, maybe things in front of it, seen from the
  front only;
- clutter: an object hidden behind rods and boxes that occlude it from many views.

Materials come from datagen/materials.py (procedural, photographs, low-texture, glossy,
dark, smooth; the dataset's mix of them), the lights are a sun, area lights and the world's
colour, the background flat or busy. Scene `index` of `seed` is a pure function of (seed,
mix, index): every random draw comes from one numpy generator seeded by seed and index. These families are for training only; the
validation suite (benchmarks/) has scene families of its own.
"""
from __future__ import annotations

import math

import bmesh
import bpy
import numpy as np
from mathutils import Euler, Vector

from . import materials, rigs, shapes

FAMILIES = ("object", "tabletop", "facade", "clutter")
FAMILY_P = (0.32, 0.3, 0.18, 0.2)
#: Rigs each family draws from, with their probabilities.
FAMILY_RIGS = {
    "object": (("ring", "two_rings", "hemisphere", "sparse"), (0.3, 0.3, 0.2, 0.2)),
    "tabletop": (("dtu_arcs", "hemisphere", "ring", "front_arc", "sparse"), (0.3, 0.2, 0.2, 0.15, 0.15)),
    "facade": (("front_arc", "dtu_arcs", "sparse"), (0.65, 0.2, 0.15)),
    "clutter": (("ring", "two_rings", "hemisphere", "sparse"), (0.3, 0.25, 0.3, 0.15)),
}
WIDTHS = (192, 224, 256, 288, 320)


def scene_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index), 16]))


class _Builder:
    """Collects the scene's objects and gives each a material."""

    def __init__(self, rng, scene, photos, material_p=materials.KIND_P):
        self.rng, self.scene, self.photos, self.material_p = rng, scene, photos, material_p
        self.kinds: list[str] = []
        self.n = 0

    def name(self, base: str) -> str:
        self.n += 1
        return f"{base}{self.n:02d}"

    def material(self, obj, size: float, kind: str | None = None) -> None:
        mat, k = materials.random_material(self.rng, obj.name + "_mat", self.photos, size, kind, self.material_p)
        obj.data.materials.append(mat)
        self.kinds.append(k)

    def thing(self, size: float, allow=("primitive", "cup", "bracket", "rod")):
        """One object of a random kind about `size` across → its root object."""
        rng = self.rng
        p = np.array([{"primitive": 0.6, "cup": 0.15, "bracket": 0.15, "rod": 0.1}[a] for a in allow])
        kind = allow[int(rng.choice(len(allow), p=p / p.sum()))]
        if kind == "primitive":
            obj, _ = shapes.primitive(rng, self.scene, self.name("prim"), size)
            self.material(obj, size)
        elif kind == "cup":
            obj, parts = shapes.cup(rng, self.scene, self.name("cup"), size)
            for part in parts:  # the cup and its handle
                self.material(part, size)
        elif kind == "bracket":
            obj = shapes.bracket(rng, self.scene, self.name("bracket"), size)
            self.material(obj, size)
        else:
            obj = shapes.rod(rng, self.scene, self.name("rod"), size * rng.uniform(0.8, 2.0), size * rng.uniform(0.01, 0.05))
            self.material(obj, size)
        return obj

    def ground(self, extent: float) -> None:
        rng = self.rng
        bm = bmesh.new()
        if rng.random() < 0.3:  # gently uneven ground
            bmesh.ops.create_grid(bm, x_segments=48, y_segments=48, size=extent * 0.6)
            obj = shapes.mesh_object(self.name("ground"), bm, self.scene)
            shapes.add_displace(obj, rng, extent * rng.uniform(0.005, 0.02))
        else:
            bmesh.ops.create_grid(bm, x_segments=1, y_segments=1, size=extent * 4)
            obj = shapes.mesh_object(self.name("ground"), bm, self.scene)
        self.material(obj, extent * 0.5, kind=str(rng.choice(["procedural", "photo", "low_texture"], p=[0.45, 0.45, 0.1])))


def _bounds(objs) -> tuple[np.ndarray, np.ndarray]:
    """World-space bounding box (lo, hi) of the evaluated objects (and their children)."""
    dg = bpy.context.evaluated_depsgraph_get()
    pts = []
    for o in objs:
        for oo in [o, *o.children_recursive]:
            ev = oo.evaluated_get(dg)
            M = ev.matrix_world
            pts += [tuple(M @ Vector(c)) for c in ev.bound_box]
    p = np.array(pts)
    return p.min(0), p.max(0)


def _stand_on_ground(obj) -> None:
    bpy.context.view_layer.update()
    lo, _hi = _bounds([obj])
    obj.location.z -= lo[2]


def _lights(rng, scene) -> dict:
    info = {}
    if rng.random() < 0.75:
        sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
        sun.data.energy = float(rng.uniform(1.0, 3.5))
        sun.data.angle = float(rng.uniform(0.01, 0.2))
        sun.rotation_euler = Euler((math.radians(rng.uniform(10, 70)), 0, rng.uniform(0, 2 * math.pi)), "XYZ")
        scene.collection.objects.link(sun)
        info["sun"] = sun.data.energy
    n_area = int(rng.integers(0 if "sun" in info else 1, 3))
    for k in range(n_area):
        light = bpy.data.objects.new(f"Area{k}", bpy.data.lights.new(f"Area{k}", "AREA"))
        light.data.energy = float(rng.uniform(100, 500))
        light.data.size = float(rng.uniform(0.5, 3.0))
        az, el = rng.uniform(0, 2 * math.pi), rng.uniform(0.3, 1.3)
        light.location = Vector((4 * math.cos(el) * math.cos(az), 4 * math.cos(el) * math.sin(az), 4 * math.sin(el)))
        light.rotation_euler = (Vector((0, 0, 0.5)) - light.location).to_track_quat("-Z", "Y").to_euler()
        scene.collection.objects.link(light)
    info["area_lights"] = n_area
    return info


def _family_object(b: _Builder) -> tuple[list, bool, float | None]:
    rng = b.rng
    size = 1.6
    obj = b.thing(size, allow=("primitive", "cup", "bracket"))
    objs = [obj]
    on_ground = rng.random() < 0.5
    if rng.random() < 0.3:  # a second part touching the first (a composed object)
        o2 = b.thing(size * rng.uniform(0.3, 0.6), allow=("primitive", "rod"))
        o2.location = tuple(rng.uniform(-0.5, 0.5, 3))
        o2.rotation_euler = tuple(rng.uniform(0, 6.28, 3))
        objs.append(o2)
    if on_ground:
        obj.rotation_euler = (0, 0, rng.uniform(0, 6.28))
        for o in objs:
            _stand_on_ground(o)
        b.ground(3.0)
    else:
        obj.rotation_euler = tuple(rng.uniform(0, 6.28, 3))
    return objs, on_ground, None


def _family_tabletop(b: _Builder) -> tuple[list, bool, float | None]:
    rng = b.rng
    objs = []
    n = int(rng.integers(3, 7))
    for k in range(n):
        size = rng.uniform(0.35, 0.9)
        o = b.thing(size)
        a, r = rng.uniform(0, 2 * math.pi), rng.uniform(0, 1.1)
        o.location = (r * math.cos(a), r * math.sin(a), 0)
        if o.name.startswith("rod") and rng.random() < 0.5:  # leaning or lying rods
            o.rotation_euler = (rng.uniform(0.3, 1.57), 0, rng.uniform(0, 6.28))
        else:
            o.rotation_euler = (0, 0, rng.uniform(0, 6.28))
        _stand_on_ground(o)
        objs.append(o)
    b.ground(3.0)
    return objs, True, None


def _family_facade(b: _Builder) -> tuple[list, bool, float | None]:
    rng = b.rng
    w, h = rng.uniform(2.0, 3.5), rng.uniform(1.5, 2.8)
    wall = shapes.wall(rng, b.scene, b.name("wall"), w, h, rng.uniform(0.15, 0.4))
    b.material(wall, max(w, h), kind=str(rng.choice(["photo", "procedural", "low_texture"], p=[0.55, 0.35, 0.1])))
    objs = [wall]
    for k in range(int(rng.integers(0, 4))):  # columns, steps, things in front of the wall
        if rng.random() < 0.5:
            o = shapes.rod(rng, b.scene, b.name("column"), h * rng.uniform(0.5, 1.0), rng.uniform(0.05, 0.15))
            b.material(o, 0.5)
            o.location = (rng.uniform(-w / 2, w / 2), -rng.uniform(0.3, 0.8), 0)
        else:
            o = b.thing(rng.uniform(0.3, 0.7), allow=("primitive", "bracket", "cup"))
            o.location = (rng.uniform(-w / 2, w / 2), -rng.uniform(0.3, 1.0), 0)
            o.rotation_euler = (0, 0, rng.uniform(0, 6.28))
        _stand_on_ground(o)
        objs.append(o)
    b.ground(max(w, h))
    return objs, True, -math.pi / 2  # the wall faces −y


def _family_clutter(b: _Builder) -> tuple[list, bool, float | None]:
    rng = b.rng
    main = b.thing(1.0, allow=("primitive", "cup", "bracket"))
    main.rotation_euler = (0, 0, rng.uniform(0, 6.28))
    _stand_on_ground(main)
    objs = [main]
    for k in range(int(rng.integers(3, 8))):  # occluders on a ring around the main object
        a, r = rng.uniform(0, 2 * math.pi), rng.uniform(0.8, 1.4)
        if rng.random() < 0.5:
            o = shapes.rod(rng, b.scene, b.name("rod"), rng.uniform(0.6, 1.6), rng.uniform(0.01, 0.08))
            b.material(o, 0.3)
        else:
            o = b.thing(rng.uniform(0.25, 0.6), allow=("primitive", "bracket"))
        o.location = (r * math.cos(a), r * math.sin(a), 0)
        o.rotation_euler = (0, 0, rng.uniform(0, 6.28))
        _stand_on_ground(o)
        objs.append(o)
    b.ground(3.0)
    return objs, True, None


_FAMILY_BUILDERS = {"object": _family_object, "tabletop": _family_tabletop, "facade": _family_facade,
                    "clutter": _family_clutter}


def build_scene(seed: int, index: int, scene, photos: list[str], family: str | None = None,
                material_p: tuple[float, ...] = materials.KIND_P) -> dict:
    """Fill the (empty) bpy scene with scene `index` of `seed`: objects, materials (their kinds
    drawn with probabilities material_p, materials.KINDS' order), lights, world and cameras
    (not rendered). → meta: family, rig, image size, samples, cameras, …"""
    rng = scene_rng(seed, index)
    fam = family or FAMILIES[int(rng.choice(len(FAMILIES), p=FAMILY_P))]
    if fam not in _FAMILY_BUILDERS:
        raise ValueError(f"unknown scene family {fam!r}; expected one of {FAMILIES}")
    b = _Builder(rng, scene, photos, material_p)
    objs, has_ground, front = _FAMILY_BUILDERS[fam](b)
    light = _lights(rng, scene)
    world = materials.world_background(rng, scene, busy=bool(rng.random() < 0.5), photos=photos)

    bpy.context.view_layer.update()
    lo, hi = _bounds(objs)
    centre = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo) / 2)
    names, p = FAMILY_RIGS[fam]
    rig_kind = str(names[int(rng.choice(len(names), p=p))])
    W = int(rng.choice(WIDTHS))
    H = W * 3 // 4
    lens = float(rng.uniform(28, 60))
    half_fov_v = math.atan(rigs.SENSOR_WIDTH / 2 / lens * H / W)
    dist = radius / math.tan(half_fov_v) * float(rng.uniform(0.7, 1.3))
    eyes = rigs.rig_eyes(rig_kind, rng, centre, dist, front)
    if has_ground:
        eyes[:, 2] = np.maximum(eyes[:, 2], 0.05 * radius)  # never below the ground
    targets = centre + rng.normal(0, 0.08 * radius, eyes.shape)
    cams = rigs.add_cameras(scene, eyes, targets, lens, roll_deg=float(rng.normal(0, 2)))
    bpy.context.view_layer.update()
    return {
        "family": fam, "rig": rig_kind, "width": W, "height": H, "lens": lens,
        "samples": int(rng.integers(10, 25)), "bounces": int(rng.integers(2, 4)),
        "ground": has_ground, "materials": b.kinds, "lights": light, **world,
        "centre": centre.tolist(), "radius": radius, "cameras": [c.name for c in cams],
        # the voxel size whose footprint is 1 px at the rig's distance (training draws 1–5 px)
        "voxel_1px": dist / (lens / rigs.SENSOR_WIDTH * W),
    }
