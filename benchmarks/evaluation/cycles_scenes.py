"""Validation scenes nobody trained on: Blender primitives rendered by Cycles, with exact
ground truth.

    .venv/bin/python benchmarks/cycles_scenes.py [--out runs/cycles_val] [--seed 0] [--scenes 3]
        [--cameras 40] [--width 320 --height 240] [--samples 16] [--grid 96] [--threads 2]

The training data comes from the project's own torch renderer (SDF primitives, its own solid
textures, Lambertian shading); these scenes differ in kind: Blender meshes and modifiers
(faceted UV and ico spheres, Suzanne, subdivided and displaced cubes, cylinders, cones, tori)
on a ground plane with thin posts and low walls that occlude, Blender's procedural shader
textures (Noise, Voronoi, Wave, Brick, Checker, Magic) driving the base colour with varied
roughness, a sun with shadows plus world light, path traced by Cycles on the CPU.

Each scene `OUT/scene_NN/` holds
    images/camNNN.png   the Cycles renders (one per camera, W×H)
    job.json            cameras (read by operators/scene_reader, as the add-on reads them),
                        bbox = the objects' bounds with a slab of ground, voxel_size such that
                        the longest side has `grid` voxels, cube_size 32
    surface.npy         (S, 3) float64 ground truth: points sampled area-weighted on every mesh
                        surface inside the bbox (`density` points per voxel face area), seen or
                        not: accuracy is measured against these
    reference.npy       (R, 3) those of them at least 2 cameras see (BVHTree ray casts):
                        completeness is measured against these, as DTU restricts it to the
                        surface its cameras observe
    scene.json          what was built: seed, objects, rig, voxel footprint in pixels, timings
    scene.blend         the scene, cameras with their renders as background images and a
                        Volume cube, so the add-on or batch_reconstruct.py can run on it
and OUT/manifest.json lists the scenes. Scene i is a pure function of (seed, i) and the
settings. Renders are git-ignored (runs/); never commit them.
"""
from __future__ import annotations

import argparse
import colorsys
import contextlib
import json
import math
import os
import sys
import time
import types

import bpy
import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree

from demo.cycles_render import cycles_settings, look_at  # shared with the demo scene

#: The repository root (the extension's package folder).
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DEFAULT_OUT = os.path.join(ROOT, "runs", "cycles_val")
#: Package name under which the repository (the extension's root) is imported here.
_PKG = "_surfacenet_repo"

TEXTURES = ("noise", "voronoi", "wave", "brick", "checker", "magic")
SHAPES = ("uv_sphere", "ico_sphere", "suzanne", "displaced_cube", "cylinder", "cone", "torus")


# --------------------------------------------------------------------------- the add-on's code


def addon_modules():
    """(scene_reader, job) from the repository, imported as a package without running its
    __init__ (which registers nothing but would import the panels too)."""
    if _PKG not in sys.modules:
        pkg = types.ModuleType(_PKG)
        pkg.__path__ = [ROOT]
        sys.modules[_PKG] = pkg
    import importlib

    scene_reader = importlib.import_module(f"{_PKG}.operators.scene_reader")
    job = importlib.import_module(f"{_PKG}.surfacenet_addon.job")
    return scene_reader, job


# --------------------------------------------------------------------------- materials


def _colour(rng, value=None) -> tuple:
    """A random RGBA colour; value (HSV brightness) random in [0.2, 0.95] unless given."""
    h = rng.random()
    s = rng.uniform(0.25, 0.95)
    v = rng.uniform(0.2, 0.95) if value is None else value
    return (*colorsys.hsv_to_rgb(h, s, v), 1.0)


def _dark_bright(rng) -> tuple:
    """Two colours of clearly different brightness (in random order), so textures have contrast."""
    pair = [_colour(rng, rng.uniform(0.1, 0.4)), _colour(rng, rng.uniform(0.6, 1.0))]
    return tuple(pair[::-1]) if rng.random() < 0.5 else tuple(pair)


def make_material(name: str, rng, kind: str | None = None):
    """A Principled BSDF whose base colour is a procedural texture of `kind` (random if None)
    in object coordinates, with random colours, scale and roughness. Returns (material, info)."""
    kind = kind or str(rng.choice(TEXTURES))
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:  # Blender < 5.0 makes node trees on request
        mat.use_nodes = True
    nt = mat.node_tree
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    roughness = float(rng.uniform(0.3, 0.95))
    bsdf.inputs["Roughness"].default_value = roughness
    coord = nt.nodes.new("ShaderNodeTexCoord")
    scale = float(rng.uniform(8.0, 30.0))  # features of 3–12 cm on objects of ~0.5 m
    node_type = {"noise": "ShaderNodeTexNoise", "voronoi": "ShaderNodeTexVoronoi", "wave": "ShaderNodeTexWave",
                 "brick": "ShaderNodeTexBrick", "checker": "ShaderNodeTexChecker", "magic": "ShaderNodeTexMagic"}[kind]
    tex = nt.nodes.new(node_type)
    tex.inputs["Scale"].default_value = scale
    nt.links.new(coord.outputs["Object"], tex.inputs["Vector"])
    if kind in ("brick", "checker"):
        tex.inputs["Color1"].default_value, tex.inputs["Color2"].default_value = _dark_bright(rng)
        if kind == "brick":
            tex.inputs["Mortar"].default_value = _colour(rng, value=rng.uniform(0.1, 0.9))
        colour = tex.outputs["Color"]
    else:
        if kind == "noise":
            tex.inputs["Detail"].default_value = float(rng.uniform(2, 8))
        elif kind == "wave":
            tex.inputs["Distortion"].default_value = float(rng.uniform(0, 8))
            tex.inputs["Detail"].default_value = float(rng.uniform(1, 4))
        elif kind == "magic":
            tex.inputs["Distortion"].default_value = float(rng.uniform(0.5, 2.5))
        ramp = nt.nodes.new("ShaderNodeValToRGB")
        els = ramp.color_ramp.elements
        els[0].color, els[1].color = _dark_bright(rng)
        if kind != "voronoi":  # these textures' Fac stays near 0.5: spread it over the ramp
            els[0].position, els[1].position = 0.3, 0.7
        mid = els.new(float(rng.uniform(0.4, 0.6)))
        mid.color = _colour(rng)
        fac = tex.outputs["Distance"] if kind == "voronoi" else tex.outputs["Fac"]
        nt.links.new(fac, ramp.inputs["Fac"])
        colour = ramp.outputs["Color"]
    # Fine grain on top, so large uniform patches (bricks, checkers) are not textureless.
    grain = nt.nodes.new("ShaderNodeTexNoise")
    grain.inputs["Scale"].default_value = float(rng.uniform(20, 60))
    nt.links.new(coord.outputs["Object"], grain.inputs["Vector"])
    mix = nt.nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    mix.blend_type = "OVERLAY"
    grain_amount = float(rng.uniform(0.1, 0.4))
    mix.inputs["Factor"].default_value = grain_amount
    nt.links.new(colour, mix.inputs["A"])
    nt.links.new(grain.outputs["Color"], mix.inputs["B"])
    nt.links.new(mix.outputs["Result"], bsdf.inputs["Base Color"])
    info = {"texture": kind, "scale": round(scale, 3), "roughness": round(roughness, 3), "grain": round(grain_amount, 3)}
    return mat, info


# --------------------------------------------------------------------------- objects


def _add_modifier_subsurf(obj, levels: int, simple: bool = False):
    mod = obj.modifiers.new("Subdivision", "SUBSURF")
    mod.levels = mod.render_levels = levels  # the reference samples what Cycles renders
    if simple:
        mod.subdivision_type = "SIMPLE"
    return mod


def add_shape(kind: str, size: float, rng):
    """A mesh object of `kind` whose bounding radius is about `size`, resting on z = 0 at the
    origin (placed later). Returns (object, info)."""
    info = {"kind": kind}
    if kind == "uv_sphere":
        bpy.ops.mesh.primitive_uv_sphere_add(radius=size, segments=48, ring_count=24, location=(0, 0, size))
    elif kind == "ico_sphere":
        bpy.ops.mesh.primitive_ico_sphere_add(radius=size, subdivisions=int(rng.integers(1, 4)), location=(0, 0, size))
    elif kind == "suzanne":
        bpy.ops.mesh.primitive_monkey_add(size=1.6 * size, location=(0, 0, 0.8 * size))
        obj = bpy.context.active_object
        obj.rotation_euler = (math.radians(rng.uniform(-10, 25)), 0, 0)
        _add_modifier_subsurf(obj, 2)
        bpy.ops.object.shade_smooth()
    elif kind == "displaced_cube":
        half = size / math.sqrt(3) * 1.2
        bpy.ops.mesh.primitive_cube_add(size=2 * half, location=(0, 0, half))
        obj = bpy.context.active_object
        simple = bool(rng.random() < 0.5)
        _add_modifier_subsurf(obj, 5 if simple else 4, simple=simple)
        tex = bpy.data.textures.new(f"{obj.name}_displace", str(rng.choice(["CLOUDS", "VORONOI", "DISTORTED_NOISE"])))
        tex.noise_scale = float(rng.uniform(0.2, 0.5)) * half
        disp = obj.modifiers.new("Displace", "DISPLACE")
        disp.texture = tex
        disp.texture_coords = "LOCAL"
        disp.strength = float(rng.uniform(0.08, 0.2)) * half
        info.update(subdivision="simple" if simple else "catmull-clark", displace=tex.type)
    elif kind == "cylinder":
        h = float(rng.uniform(1.0, 1.8)) * size
        bpy.ops.mesh.primitive_cylinder_add(radius=0.55 * size, depth=h, vertices=40, location=(0, 0, h / 2))
    elif kind == "cone":
        h = float(rng.uniform(1.2, 1.8)) * size
        bpy.ops.mesh.primitive_cone_add(radius1=0.7 * size, radius2=float(rng.uniform(0, 0.3)) * size, depth=h,
                                        vertices=40, location=(0, 0, h / 2))
    elif kind == "torus":
        minor = float(rng.uniform(0.15, 0.3)) * size
        major = size - minor
        standing = bool(rng.random() < 0.5)
        z = size if standing else minor
        bpy.ops.mesh.primitive_torus_add(major_radius=major, minor_radius=minor, major_segments=48, minor_segments=16,
                                         location=(0, 0, z), rotation=(math.pi / 2 if standing else 0, 0, 0))
        info["standing"] = standing
    else:
        raise ValueError(f"unknown shape {kind!r}")
    obj = bpy.context.active_object
    return obj, info


def place(obj, xy, yaw: float) -> None:
    """Move an object (made at the origin) to xy and turn it about z by yaw."""
    obj.location.x += float(xy[0])
    obj.location.y += float(xy[1])
    obj.rotation_euler.z += float(yaw)


def add_occluder(rng, index: int, ring: float, top: float):
    """A thin post (up to 1.4 × top high) or a low wall on a ring around the objects.
    Returns (object, info)."""
    a = float(rng.uniform(0, 2 * math.pi))
    x, y = ring * math.cos(a), ring * math.sin(a)
    if rng.random() < 0.6:
        r = float(rng.uniform(0.025, 0.06))
        h = float(rng.uniform(0.8, 1.4)) * top
        bpy.ops.mesh.primitive_cylinder_add(radius=r, depth=h, vertices=16, location=(x, y, h / 2))
        info = {"kind": "post", "radius": round(r, 4), "height": round(h, 3)}
    else:
        length, thick, h = float(rng.uniform(0.4, 0.8)), float(rng.uniform(0.04, 0.08)), float(rng.uniform(0.3, 0.7)) * top
        bpy.ops.mesh.primitive_cube_add(size=1.0, location=(x, y, h / 2))
        obj = bpy.context.active_object
        obj.scale = (thick, length, h)
        obj.rotation_euler.z = a
        info = {"kind": "wall", "length": round(length, 3), "height": round(h, 3)}
    obj = bpy.context.active_object
    obj.name = f"Occluder{index}"
    return obj, info


def _evaluated_triangles(obj, depsgraph) -> np.ndarray:
    """(T, 3, 3) world-space triangles of the object's evaluated (modified) mesh, in a fixed
    (sorted) order."""
    ev = obj.evaluated_get(depsgraph)
    me = ev.to_mesh()
    try:
        me.calc_loop_triangles()
        n_v, n_t = len(me.vertices), len(me.loop_triangles)
        co = np.empty(n_v * 3, np.float32)
        me.vertices.foreach_get("co", co)
        tri = np.empty(n_t * 3, np.int32)
        me.loop_triangles.foreach_get("vertices", tri)
    finally:
        ev.to_mesh_clear()
    M = np.array(ev.matrix_world, dtype=np.float64)
    world = co.reshape(-1, 3).astype(np.float64) @ M[:3, :3].T + M[:3, 3]
    tris = world[tri.reshape(-1, 3)]
    # Blender's triangulation order varies from run to run (the triangles do not): sort them,
    # so the samples drawn on them are reproducible.
    return tris[np.lexsort(tris.reshape(len(tris), 9).T[::-1])]


def scene_triangles(objects, depsgraph) -> np.ndarray:
    """(T, 3, 3) world triangles of all the given mesh objects."""
    return np.concatenate([_evaluated_triangles(o, depsgraph) for o in objects])


def non_overlapping_positions(rng, radii, disc: float, tries: int = 200) -> list:
    """xy positions in a disc for circles of the given radii that do not overlap (best effort:
    after `tries` draws the position with the largest gap is taken)."""
    placed = []
    for r in radii:
        best, best_gap = None, -np.inf
        for _ in range(tries):
            a, d = rng.uniform(0, 2 * math.pi), disc * math.sqrt(rng.random())
            p = np.array([d * math.cos(a), d * math.sin(a)])
            gap = min((float(np.linalg.norm(p - q)) - r - rq for q, rq in placed), default=1.0)
            if gap > best_gap:
                best, best_gap = p, gap
            if gap > 0.02:
                break
        placed.append((best, r))
    return [p for p, _ in placed]


# --------------------------------------------------------------------------- cameras


def rig_directions(rig: str, n: int, rng) -> np.ndarray:
    """(n, 3) unit vectors from the look-at point to the cameras.

    rings: two rings (low 15–30°, high 40–60° elevation), the second offset by half a step;
    hemisphere: a Fibonacci spiral between 10° and 75° elevation.
    """
    az0 = rng.uniform(0, 2 * math.pi)
    if rig == "rings":
        n1 = n // 2
        e = [math.radians(rng.uniform(15, 30)), math.radians(rng.uniform(40, 60))]
        az, el = [], []
        for ring, count in enumerate((n1, n - n1)):
            for i in range(count):
                az.append(az0 + 2 * math.pi * (i + 0.5 * ring) / count)
                el.append(e[ring])
        az, el = np.array(az), np.array(el)
    elif rig == "hemisphere":
        i = np.arange(n) + 0.5
        s_lo, s_hi = math.sin(math.radians(10)), math.sin(math.radians(75))
        el = np.arcsin(s_lo + (s_hi - s_lo) * i / n)
        az = az0 + i * math.pi * (3 - math.sqrt(5))
    else:
        raise ValueError(f"unknown rig {rig!r}")
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)


def _focal_to_fit(points: np.ndarray, positions: np.ndarray, targets: np.ndarray, W: int, H: int, fill: float) -> float:
    """The largest focal length (pixels) with which every camera (at positions, looking at
    targets, Blender's up = +z) sees all points inside `fill` of its half image."""
    best = np.inf
    for c, tgt in zip(positions, targets):
        fwd = tgt - c
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        d = points - c
        z = d @ fwd
        x = np.abs(d @ right) / z
        y = np.abs(d @ up) / z
        best = min(best, fill * (W / 2) / x.max(), fill * (H / 2) / y.max())
    return float(best)


# --------------------------------------------------------------------------- ground truth


def sample_surface(triangles: np.ndarray, density: float, rng, bbox: np.ndarray | None = None):
    """Area-weighted uniform samples on triangles.

    triangles: (T, 3, 3); density: points per unit area. Returns (points (N, 3), normals
    (N, 3) unit geometric normals), cropped to bbox (6,) when given.
    """
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    cross = np.cross(b - a, c - a)
    area2 = np.linalg.norm(cross, axis=1)
    keep = area2 > 0
    if bbox is not None:
        lo_t, hi_t = triangles.min(axis=1), triangles.max(axis=1)
        keep &= np.all(hi_t >= bbox[:3], axis=1) & np.all(lo_t <= bbox[3:], axis=1)
    a, b, c, cross, area2 = a[keep], b[keep], c[keep], cross[keep], area2[keep]
    normals = cross / area2[:, None]
    n = int(math.ceil(0.5 * area2.sum() * density))
    pts, nrm = [], []
    chunk = 2_000_000
    p = area2 / area2.sum()
    for start in range(0, n, chunk):
        m = min(chunk, n - start)
        t = rng.choice(len(p), size=m, p=p)
        r1, r2 = rng.random(m), rng.random(m)
        s = np.sqrt(r1)
        w = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
        q = w[:, :1] * a[t] + w[:, 1:2] * b[t] + w[:, 2:] * c[t]
        if bbox is not None:
            inside = np.all((q > bbox[:3]) & (q < bbox[3:]), axis=1)
            q, t = q[inside], t[inside]
        pts.append(q)
        nrm.append(normals[t])
    return np.concatenate(pts), np.concatenate(nrm)


def visible_counts(points: np.ndarray, normals: np.ndarray, cameras, bvh: BVHTree, need: int = 2,
                   eps: float = 1e-4, order=None) -> np.ndarray:
    """(N,) how many cameras see each point, counted up to `need` (counting stops there).

    A camera sees a point when it projects inside the image in front of the camera, the
    surface faces the camera, and a ray cast from the point (offset by eps towards the
    camera) reaches the camera centre without hitting any triangle of bvh.
    cameras: Camera objects (OpenCV convention); order: the order cameras are tried in.
    """
    n = len(points)
    count = np.zeros(n, np.int32)
    order = range(len(cameras)) if order is None else order
    for v in order:
        cam = cameras[v]
        todo = np.flatnonzero(count < need)
        if todo.size == 0:
            break
        p = points[todo]
        to_cam = cam.center - p
        dist = np.linalg.norm(to_cam, axis=1)
        d = to_cam / dist[:, None]
        uv, depth = cam.project(p)
        ok = ((depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
              & (np.einsum("ij,ij->i", normals[todo], d) > 0))
        idx = np.flatnonzero(ok)
        origins = (p[idx] + eps * d[idx]).tolist()
        dirs = d[idx].tolist()
        dmax = (dist[idx] - 2 * eps).tolist()
        ray_cast = bvh.ray_cast
        seen = np.fromiter((ray_cast(Vector(o), Vector(r), m)[0] is None for o, r, m in zip(origins, dirs, dmax)),
                           dtype=bool, count=len(idx))
        count[todo[idx[seen]]] += 1
    return count


# --------------------------------------------------------------------------- the scene


@contextlib.contextmanager
def _quiet(enabled: bool = True):
    """Silence what Blender writes to stdout/stderr at the C level (its render log)."""
    if not enabled:
        yield
        return
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved + [devnull]:
            os.close(fd)


def _lights(scene, rng) -> dict:
    sun_data = bpy.data.lights.new("Sun", "SUN")
    sun_data.energy = float(rng.uniform(2.5, 4.5))
    sun_data.angle = math.radians(float(rng.uniform(0.5, 3)))
    sun_data.use_shadow = True
    sun = bpy.data.objects.new("Sun", sun_data)
    el, az = float(rng.uniform(35, 70)), float(rng.uniform(0, 360))
    sun.rotation_euler = (math.radians(90 - el), 0, math.radians(az))
    scene.collection.objects.link(sun)
    world = bpy.data.worlds.new("World")
    scene.world = world
    if world.node_tree is None:
        world.use_nodes = True
    strength = float(rng.uniform(0.25, 0.6))
    tint = (*colorsys.hsv_to_rgb(rng.random(), rng.uniform(0, 0.2), 1.0), 1.0)
    bg = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
    bg.inputs["Color"].default_value = tint
    bg.inputs["Strength"].default_value = strength
    return {"sun_energy": round(sun_data.energy, 3), "sun_elevation": round(el, 1), "sun_azimuth": round(az, 1),
            "world_strength": round(strength, 3)}


def render_rig(scene, cam_pos: np.ndarray, targets: np.ndarray, lens: float, img_dir: str, verbose: bool = False,
               log=None, shoot=None) -> tuple[list, float]:
    """Add one camera per position (looking at its target, `lens` mm on a 36 mm sensor), render
    each into img_dir/camNNN.png and show it as the camera's background image. Returns (camera
    names, render seconds).

    shoot(i, cam): the camera object that takes photo i, set up for it (default: cam itself),
    e.g. a fixed camera before a turntable turned so that view i lands there."""
    log = log or (lambda m: None)
    names = []
    t0 = time.perf_counter()
    for i in range(len(cam_pos)):
        name = f"cam{i:03d}"
        data = bpy.data.cameras.new(name)
        data.lens = lens
        data.sensor_width = 36.0
        data.clip_start = 0.05
        data.clip_end = 100.0
        data.display_size = 0.15
        cam = bpy.data.objects.new(name, data)
        scene.collection.objects.link(cam)
        cam.location = tuple(cam_pos[i])
        look_at(cam, tuple(targets[i]))
        scene.camera = cam if shoot is None else shoot(i, cam)
        path = os.path.join(img_dir, f"{name}.png")
        scene.render.filepath = path
        with _quiet(not verbose):
            bpy.ops.render.render(write_still=True)
        img = bpy.data.images.load(path, check_existing=True)
        img.name = name
        bg = data.background_images.new()
        bg.image = img
        data.show_background_images = True
        names.append(name)
        log(f"rendered {name} ({i + 1}/{len(cam_pos)})")
    return names, time.perf_counter() - t0


def write_job_and_truth(out_dir: str, scene, tris: np.ndarray, bbox: np.ndarray, voxel: float, rng,
                        density: float = 20.0) -> dict:
    """Write job.json (the scene's cameras as the add-on reads them, image paths relative to
    out_dir), surface.npy (every surface inside bbox: what accuracy is measured against) and
    reference.npy (the part of it at least two cameras see: what completeness is measured
    against, as DTU restricts completeness to its observed region).

    tris: (T, 3, 3) world triangles of everything rendered. Returns {"counts" (views that see
    each surface sample, up to 2), "reference", "footprint" (a voxel's edge in pixels over
    sampled reference points and cameras), "seconds"}.
    """
    scene_reader, job_mod = addon_modules()
    cameras = scene_reader.read_cameras(scene, None)
    for c in cameras:
        c.image_path = os.path.relpath(c.image_path, out_dir)
    job = job_mod.Job(cameras=cameras, bbox=bbox, voxel_size=voxel)
    job.save(os.path.join(out_dir, "job.json"))
    for c in cameras:
        c.image_path = os.path.join(out_dir, c.image_path)
    t0 = time.perf_counter()
    bvh = BVHTree.FromPolygons(tris.reshape(-1, 3).tolist(), np.arange(len(tris) * 3).reshape(-1, 3).tolist(),
                               all_triangles=True)
    pts, nrm = sample_surface(tris, density / voxel**2, rng, bbox)
    order = rng.permutation(len(cameras))
    counts = visible_counts(pts, nrm, cameras, bvh, need=2, eps=0.01 * voxel, order=order)
    ref = pts[counts >= 2]
    np.save(os.path.join(out_dir, "reference.npy"), ref)
    np.save(os.path.join(out_dir, "surface.npy"), pts)
    fp = []
    for c in cameras:
        uv, depth = c.project(ref[:: max(1, len(ref) // 2000)])
        fp.append(c.K[0, 0] * voxel / depth[depth > 0])
    return {"counts": counts, "reference": ref, "footprint": np.concatenate(fp),
            "seconds": time.perf_counter() - t0}


def save_blend(out_dir: str, scene, bbox: np.ndarray, voxel: float, camera_name: str, verbose: bool = False) -> None:
    """Add the Volume cube (bbox) for the add-on and save out_dir/scene.blend."""
    scene_reader, _ = addon_modules()
    lo, hi = np.asarray(bbox[:3]), np.asarray(bbox[3:])
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=tuple((lo + hi) / 2))
    vol = bpy.context.active_object
    vol.name = scene_reader.DEFAULT_VOLUME_NAME
    vol.scale = tuple(hi - lo)
    vol.display_type = "WIRE"
    vol.hide_render = True
    scene.camera = bpy.data.objects[camera_name]
    if hasattr(scene, "surfacenet"):
        scene.surfacenet.voxel_size = voxel
    bpy.data.use_autopack = False
    blend = os.path.join(out_dir, "scene.blend")
    for old in (blend, blend + "1"):  # no scene.blend1 backup of an earlier build
        if os.path.exists(old):
            os.remove(old)
    with _quiet(not verbose):
        bpy.ops.wm.save_as_mainfile(filepath=blend, relative_remap=True, compress=True)


def scene_rng(seed: int, index: int) -> np.random.Generator:
    """The one random stream scene `index` of `seed` draws everything from, in build order."""
    return np.random.default_rng([int(seed), int(index)])


def build_scene(out_dir: str, seed: int = 0, index: int = 0, n_cameras: int = 40, width: int = 320, height: int = 240,
                samples: int = 16, grid: int | None = 96, rig: str | None = None, density: float = 20.0,
                threads: int = 2, log=None, verbose: bool = False) -> dict:
    """Build, render and save validation scene `index` of `seed` into out_dir.

    grid: voxels along the bbox's longest side (None: 64, 80 or 96 drawn per scene);
    rig: "rings", "hemisphere" or None (alternating with the index); density: reference
    points per voxel face area; verbose: let Blender print its render log. Returns the
    scene.json dict.
    """
    log = log or (lambda m: None)
    scene_reader, job_mod = addon_modules()
    t_build = time.perf_counter()
    rng = scene_rng(seed, index)
    out_dir = os.path.abspath(out_dir)
    img_dir = os.path.join(out_dir, "images")
    os.makedirs(img_dir, exist_ok=True)
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    scene = bpy.context.scene
    scene.name = f"Validation {seed}-{index}"
    rig = rig or ("rings" if index % 2 == 0 else "hemisphere")
    grid = int(grid) if grid else int(rng.choice([64, 80, 96]))

    # objects: 2–4 shapes in a disc, 1–3 occluders on a ring around them, a ground plane
    n_obj = int(rng.integers(2, 5))
    kinds = [str(k) for k in rng.choice(SHAPES, size=n_obj, replace=n_obj > len(SHAPES))]
    sizes = rng.uniform(0.25, 0.5, size=n_obj)
    positions = non_overlapping_positions(rng, sizes, disc=0.7)
    meshes, info_objects = [], []
    for i, (kind, size, xy) in enumerate(zip(kinds, sizes, positions)):
        obj, info = add_shape(kind, float(size), rng)
        obj.name = f"Object{i}_{kind}"
        place(obj, xy, rng.uniform(0, 2 * math.pi))
        mat, minfo = make_material(obj.name, rng)
        obj.data.materials.append(mat)
        info.update(name=obj.name, size=round(float(size), 3), location=[round(float(v), 3) for v in obj.location],
                    material=minfo)
        meshes.append(obj)
        info_objects.append(info)
    bpy.context.view_layer.update()
    top = max(max(v[2] for v in (o.matrix_world @ Vector(c) for c in o.bound_box)) for o in meshes)
    for i in range(int(rng.integers(1, 4))):
        obj, info = add_occluder(rng, i, ring=float(rng.uniform(0.9, 1.15)), top=top)
        mat, minfo = make_material(obj.name, rng)
        obj.data.materials.append(mat)
        info.update(name=obj.name, material=minfo)
        meshes.append(obj)
        info_objects.append(info)
    bpy.ops.mesh.primitive_plane_add(size=8.0, location=(0, 0, 0))
    ground = bpy.context.active_object
    ground.name = "Ground"
    gmat, ginfo = make_material("Ground", rng)
    ground.data.materials.append(gmat)
    info_lights = _lights(scene, rng)
    bpy.context.view_layer.update()
    depsgraph = bpy.context.evaluated_depsgraph_get()

    # the volume: the objects' bounds, a little margin, a slab of ground
    tris_objects = scene_triangles(meshes, depsgraph)
    lo, hi = tris_objects.reshape(-1, 3).min(axis=0), tris_objects.reshape(-1, 3).max(axis=0)
    lo[2] = 0.0
    pad = 0.04 * float((hi - lo).max())
    lo, hi = lo - pad, hi + pad
    voxel = float(f"{float((hi - lo).max()) / grid * 1.0005:.4g}")  # ≤ grid voxels after rounding
    bbox = np.concatenate([lo, hi])

    # cameras: a rig around the volume's centre, one lens per scene that frames the objects
    cycles_settings(scene, width, height, samples, threads, bounces=3)
    centre = (lo + hi) / 2
    centre[2] = 0.4 * (hi[2] - lo[2]) + lo[2]
    radius_b = 0.5 * float(np.linalg.norm(hi - lo))
    distance = float(rng.uniform(2.2, 3.2)) * radius_b
    dirs = rig_directions(rig, n_cameras, rng)
    targets = centre + rng.normal(scale=0.03 * radius_b, size=(n_cameras, 3))
    cam_pos = targets + distance * dirs
    # frame the objects (every vertex inside 95 % of each image); the ground may be cut
    f_px = _focal_to_fit(tris_objects.reshape(-1, 3)[::7], cam_pos, targets, width, height, fill=0.95)
    lens = f_px * 36.0 / width  # sensor width 36 mm, fit AUTO = horizontal for W ≥ H
    names, render_s = render_rig(scene, cam_pos, targets, lens, img_dir, verbose=verbose, log=log)
    tris = np.concatenate([tris_objects, _evaluated_triangles(ground, depsgraph)])
    truth = write_job_and_truth(out_dir, scene, tris, bbox, voxel, rng, density)
    save_blend(out_dir, scene, bbox, voxel, names[0], verbose=verbose)
    counts, ref, fp = truth["counts"], truth["reference"], truth["footprint"]
    reference_s = truth["seconds"]

    info = {
        "seed": int(seed), "index": int(index), "rig": rig, "cameras": n_cameras, "width": width, "height": height,
        "samples": samples, "lens_mm": round(lens, 3), "focal_px": round(f_px, 2), "camera_distance": round(distance, 3),
        "bbox": [round(float(v), 6) for v in bbox], "voxel_size": voxel,
        "grid_shape": [int(math.ceil(float(e) / voxel - 1e-9)) for e in hi - lo],
        "voxel_footprint_px": {"min": round(float(fp.min()), 3), "median": round(float(np.median(fp)), 3),
                               "max": round(float(fp.max()), 3)},
        "objects": info_objects, "ground": {"material": ginfo}, "lights": info_lights,
        "reference": {"points": int(len(ref)), "sampled": int(len(counts)), "density_per_voxel_face": density,
                      "seen_by_one": int((counts == 1).sum()), "seen_by_none": int((counts == 0).sum())},
        "seconds": {"render": round(render_s, 2), "reference": round(reference_s, 2),
                    "total": round(time.perf_counter() - t_build, 2)},
    }
    with open(os.path.join(out_dir, "scene.json"), "w") as f:
        json.dump(info, f, indent=1)
    return info


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=DEFAULT_OUT, help="folder for scene_NN/ (default: runs/cycles_val)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scenes", type=int, default=3, help="how many scenes (K)")
    p.add_argument("--first", type=int, default=0, help="index of the first scene")
    p.add_argument("--cameras", type=int, default=40)
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--samples", type=int, default=16)
    p.add_argument("--grid", type=int, default=96, help="voxels along the longest side (0: 64/80/96 per scene)")
    p.add_argument("--rig", choices=["rings", "hemisphere"], default=None, help="default: alternate")
    p.add_argument("--density", type=float, default=20.0, help="reference points per voxel face area")
    p.add_argument("--threads", type=int, default=2, help="Cycles render threads")
    p.add_argument("--verbose", action="store_true")
    a = p.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    manifest = {"seed": a.seed, "scenes": []}
    manifest_path = os.path.join(a.out, "manifest.json")
    if os.path.exists(manifest_path):
        with open(manifest_path) as f:
            old = json.load(f)
        if old.get("seed") == a.seed:
            manifest = old
    log = (lambda m: print(m, file=sys.stderr)) if a.verbose else None
    for i in range(a.first, a.first + a.scenes):
        name = f"scene_{i:02d}"
        info = build_scene(os.path.join(a.out, name), a.seed, i, a.cameras, a.width, a.height, a.samples,
                           a.grid or None, a.rig, a.density, a.threads, log=log, verbose=a.verbose)
        kinds = ", ".join(o["kind"] for o in info["objects"])
        fp = info["voxel_footprint_px"]
        print(f"{name}: {info['rig']}, {info['cameras']} cameras, grid {'×'.join(map(str, info['grid_shape']))} "
              f"(voxel {info['voxel_size']:g}, {fp['min']:.1f}–{fp['max']:.1f} px), {kinds}; "
              f"{info['reference']['points']:,} reference points; render {info['seconds']['render']:.0f} s, "
              f"reference {info['seconds']['reference']:.0f} s", file=sys.stderr)
        manifest["scenes"] = [s for s in manifest["scenes"] if s["name"] != name] + [
            {"name": name, "index": i, "settings": {k: info[k] for k in ("cameras", "width", "height", "samples", "rig")},
             "voxel_size": info["voxel_size"]}]
        manifest["scenes"].sort(key=lambda s: s["index"])
        with open(manifest_path, "w") as f:
            json.dump(manifest, f, indent=1)
    return 0


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    sys.exit(main(argv))
