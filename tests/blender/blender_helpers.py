"""Helpers for the Blender tests: small scenes, fake backends, fingerprints."""
from __future__ import annotations

import os
import stat
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
REPO_MODULE = f"surfacenet_test_{os.getpid()}"
ADDON = f"bl_ext.{REPO_MODULE}.surfacenet"
BACKEND_PYTHON = os.path.join(ROOT, ".venv-backend", "bin", "python")
BLENDER_PYTHON = sys.executable
FAKE_WORKER = os.path.join(HERE, "fake_worker.py")


def write_png(path: str, w: int, h: int, seed: int = 0) -> str:
    """A small random-noise PNG written through Blender."""
    rng = np.random.default_rng(seed)
    img = bpy.data.images.new(f"__tmp_png_{seed}", w, h)
    px = np.ones((h, w, 4), np.float32)
    px[..., :3] = rng.random((h, w, 3))
    img.pixels.foreach_set(px.ravel())
    img.filepath_raw = path
    img.file_format = "PNG"
    img.save()
    bpy.data.images.remove(img)
    return path


def add_camera(scene, name, location, target=(0, 0, 0), image_path=None, lens=35.0):
    """A perspective camera looking at target, with image_path as its background image."""
    from mathutils import Vector

    data = bpy.data.cameras.new(name)
    data.lens = lens
    obj = bpy.data.objects.new(name, data)
    scene.collection.objects.link(obj)
    obj.location = location
    direction = Vector(target) - Vector(location)
    obj.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
    if image_path:
        bg = data.background_images.new()
        bg.image = bpy.data.images.load(image_path, check_existing=True)
        data.show_background_images = True
    bpy.context.view_layer.update()
    return obj


def add_volume(scene, size=1.0, location=(0, 0, 0), name="Volume"):
    bpy.ops.mesh.primitive_cube_add(size=size, location=location)
    obj = bpy.context.active_object
    obj.name = name
    obj.display_type = "WIRE"
    obj.hide_render = True
    return obj


def ring_scene(scene, tmp_path, n=4, w=64, h=48, radius=4.0):
    """n cameras on a ring looking at the origin, noise PNGs as photos, a 1 m Volume cube."""
    import math

    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = w, h, 100
    cams = []
    for i in range(n):
        a = 2 * math.pi * i / n
        p = write_png(str(tmp_path / f"view{i:02d}.png"), w, h, seed=i)
        cams.append(add_camera(scene, f"view{i:02d}", (radius * math.cos(a), radius * math.sin(a), 1.5), image_path=p))
    vol = add_volume(scene, 1.0)
    scene.surfacenet.voxel_size = 0.05
    return cams, vol


def scene_fingerprint(scene) -> dict:
    """What a failed run must not change: objects, their data and transforms, datablock counts."""
    objs = {}
    for o in scene.objects:
        objs[o.name] = (o.type, o.data.name if o.data else None, tuple(round(v, 6) for row in o.matrix_world for v in row),
                        tuple(sorted(_custom_keys(o))))
    return {
        "objects": objs,
        "meshes": len(bpy.data.meshes), "images": len(bpy.data.images), "materials": len(bpy.data.materials),
        "node_groups": len(bpy.data.node_groups), "collections": len(bpy.data.collections),
        "render": (scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage),
        "packed": sorted(i.name for i in bpy.data.images if i.packed_file is not None),
    }


def evaluated_point_count(obj) -> int:
    """Points in obj's evaluated point cloud (its Geometry Nodes output). Read through the
    depsgraph's instances: Object.evaluated_geometry() is newer than Blender 4.2."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    return sum(len(inst.object.data.points) for inst in depsgraph.object_instances
               if inst.object.original == obj and inst.object.type == "POINTCLOUD")


def _custom_keys(idblock) -> list:
    """The user's custom properties: Blender 4.2 also lists a registered property (such as
    the add-on's Object.surfacenet_image) once it has been read, 5.0 does not."""
    return [k for k in idblock.keys() if k not in idblock.bl_rna.properties]


def make_fake_backend(tmp_path, mode: str, **env) -> str:
    """An executable standing in for the backend Python: `-c` checks pass, `-m ... JOB_DIR`
    runs tests/blender/fake_worker.py in the given mode."""
    path = tmp_path / f"fakepython_{mode}"
    lines = ["#!/bin/sh", f"export FAKE_WORKER_MODE={mode}"]
    lines += [f"export {k}={v}" for k, v in env.items()]
    lines += [f'exec "{BLENDER_PYTHON}" "{FAKE_WORKER}" "$@"']
    path.write_text("\n".join(lines) + "\n")
    path.chmod(path.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return str(path)


def process_alive(pid: int) -> bool:
    """True while pid is a live (not zombie) process."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False
