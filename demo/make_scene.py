"""Build the demo scene in Blender: a textured object on a textured ground, cameras on a
ring around it rendered with Cycles to PNGs (set as the cameras' background images, the way
photogrammetry importers set cameras up), and a Volume cube around the object.

    .venv/bin/python demo/make_scene.py --out demo_out/scene [--cameras 24 --width 320 ...]

Tests import build_scene() with tiny settings. Needs only bpy (the wheel or Blender).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from cycles_render import cycles_settings, look_at  # noqa: E402


def _clear_file() -> None:
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)


def _material(name: str, kind: str):
    """Procedural, well-textured materials (multi-view stereo needs texture)."""
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True
    nt = mat.node_tree
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Roughness"].default_value = 0.8
    coord = nt.nodes.new("ShaderNodeTexCoord")
    if kind == "object":
        noise = nt.nodes.new("ShaderNodeTexNoise")
        noise.inputs["Scale"].default_value = 6.0
        noise.inputs["Detail"].default_value = 4.0
        ramp = nt.nodes.new("ShaderNodeValToRGB")
        ramp.color_ramp.elements[0].color = (0.8, 0.15, 0.05, 1)
        ramp.color_ramp.elements[1].color = (1.0, 0.85, 0.2, 1)
        checker = nt.nodes.new("ShaderNodeTexChecker")
        checker.inputs["Scale"].default_value = 8.0
        checker.inputs["Color1"].default_value = (0.05, 0.2, 0.6, 1)
        checker.inputs["Color2"].default_value = (0.9, 0.9, 0.9, 1)
        mix = nt.nodes.new("ShaderNodeMix")
        mix.data_type = "RGBA"
        mix.inputs["Factor"].default_value = 0.5
        nt.links.new(coord.outputs["Object"], noise.inputs["Vector"])
        nt.links.new(noise.outputs["Fac"], ramp.inputs["Fac"])
        nt.links.new(coord.outputs["UV"], checker.inputs["Vector"])
        nt.links.new(ramp.outputs["Color"], mix.inputs["A"])
        nt.links.new(checker.outputs["Color"], mix.inputs["B"])
        nt.links.new(mix.outputs["Result"], bsdf.inputs["Base Color"])
    else:
        vor = nt.nodes.new("ShaderNodeTexVoronoi")
        vor.inputs["Scale"].default_value = 5.0
        noise = nt.nodes.new("ShaderNodeTexNoise")
        noise.inputs["Scale"].default_value = 20.0
        ramp = nt.nodes.new("ShaderNodeValToRGB")
        ramp.color_ramp.elements[0].color = (0.1, 0.3, 0.1, 1)
        ramp.color_ramp.elements[1].color = (0.75, 0.7, 0.55, 1)
        mix = nt.nodes.new("ShaderNodeMix")
        mix.data_type = "FLOAT"
        nt.links.new(coord.outputs["Object"], vor.inputs["Vector"])
        nt.links.new(coord.outputs["Object"], noise.inputs["Vector"])
        nt.links.new(vor.outputs["Distance"], mix.inputs["A"])
        nt.links.new(noise.outputs["Fac"], mix.inputs["B"])
        nt.links.new(mix.outputs["Result"], ramp.inputs["Fac"])
        nt.links.new(ramp.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


def camera_positions(n: int, radius: float, heights=(0.9, 1.8)) -> list[tuple[float, float, float]]:
    """n positions on rings around the origin, alternating between heights, evenly spread."""
    out = []
    for i in range(n):
        a = 2 * math.pi * i / n
        h = heights[i % len(heights)]
        out.append((radius * math.cos(a), radius * math.sin(a), h))
    return out


def build_scene(out_dir: str, n_cameras: int = 24, width: int = 320, height: int = 240, samples: int = 16,
                obj_kind: str = "sphere", radius: float = 3.2, threads: int = 2, clear: bool = True,
                log=None) -> dict:
    """Build, render and save the scene into out_dir (images/*.png, scene.blend).

    Returns {"blend": path, "cameras": [names], "render_s": seconds}.
    """
    log = log or (lambda m: None)
    out_dir = os.path.abspath(out_dir)
    img_dir = os.path.join(out_dir, "images")
    os.makedirs(img_dir, exist_ok=True)
    if clear:
        _clear_file()
    scene = bpy.context.scene
    scene.name = "SurfaceNet Demo"

    # the object and the ground
    if obj_kind == "sphere":
        bpy.ops.mesh.primitive_uv_sphere_add(radius=0.5, location=(0, 0, 0.5), segments=48, ring_count=24)
    elif obj_kind == "monkey":
        bpy.ops.mesh.primitive_monkey_add(size=1.0, location=(0, 0, 0.5))
        bpy.ops.object.shade_smooth()
    else:
        bpy.ops.mesh.primitive_cube_add(size=0.8, location=(0, 0, 0.4))
    obj = bpy.context.active_object
    obj.name = "Object"
    obj.data.materials.append(_material("Object", "object"))
    bpy.ops.mesh.primitive_plane_add(size=4.0, location=(0, 0, 0))
    ground = bpy.context.active_object
    ground.name = "Ground"
    ground.data.materials.append(_material("Ground", "ground"))

    # light
    sun_data = bpy.data.lights.new("Sun", "SUN")
    sun_data.energy = 3.0
    sun = bpy.data.objects.new("Sun", sun_data)
    sun.rotation_euler = (math.radians(40), math.radians(10), math.radians(30))
    scene.collection.objects.link(sun)
    world = bpy.data.worlds.new("World")
    scene.world = world
    world.color = (0.35, 0.35, 0.38)
    if world.node_tree is None:
        world.use_nodes = True
    bg = next((n for n in world.node_tree.nodes if n.type == "BACKGROUND"), None)
    if bg is not None:
        bg.inputs["Color"].default_value = (0.35, 0.35, 0.38, 1)

    cycles_settings(scene, width, height, samples, threads, bounces=2)

    # cameras, each rendered to its photo
    t0 = time.perf_counter()
    names = []
    for i, pos in enumerate(camera_positions(n_cameras, radius)):
        name = f"cam{i:02d}"
        data = bpy.data.cameras.new(name)
        data.lens = 40.0
        data.display_size = 0.3
        cam = bpy.data.objects.new(name, data)
        scene.collection.objects.link(cam)
        cam.location = pos
        look_at(cam, (0, 0, 0.45))
        scene.camera = cam
        path = os.path.join(img_dir, f"{name}.png")
        scene.render.filepath = path
        bpy.ops.render.render(write_still=True)
        img = bpy.data.images.load(path, check_existing=True)
        img.name = name
        bgi = data.background_images.new()
        bgi.image = img
        data.show_background_images = True
        names.append(name)
        log(f"rendered {name} ({i + 1}/{n_cameras})")
    render_s = time.perf_counter() - t0

    # the volume: a wire cube around the object (and a little ground)
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0, 0, 0.5))
    vol = bpy.context.active_object
    vol.name = "Volume"
    vol.scale = (1.5, 1.5, 1.1)
    vol.display_type = "WIRE"
    vol.hide_render = True
    scene.camera = bpy.data.objects[names[0]]

    blend = os.path.join(out_dir, "scene.blend")
    bpy.data.use_autopack = False
    # relative paths, so the folder can move
    bpy.ops.wm.save_as_mainfile(filepath=blend, relative_remap=True)
    return {"blend": blend, "cameras": names, "render_s": render_s}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="folder for images/ and scene.blend")
    p.add_argument("--cameras", type=int, default=24)
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--samples", type=int, default=16)
    p.add_argument("--object", default="sphere", choices=["sphere", "monkey", "cube"])
    args = p.parse_args(argv)
    info = build_scene(args.out, args.cameras, args.width, args.height, args.samples, args.object,
                       log=lambda m: print(m, file=sys.stderr))
    print(f"{info['blend']}: {len(info['cameras'])} cameras rendered in {info['render_s']:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    sys.exit(main(argv))
