"""`make demo`: render a scene in Blender, reconstruct it through the batch path, render the result.

    .venv/bin/python demo/run_demo.py --out demo_out [--cameras 24 --voxel-size 0.015 --weights W]

1. demo/make_scene.py builds a textured object on a textured ground with cameras on a ring,
   renders their photos with Cycles (the cameras' background images) and saves
   OUT/scene/scene.blend.
2. batch_reconstruct.py reconstructs it through the real worker (a subprocess of a fresh
   Blender), writing OUT/points.ply and OUT/result.blend.
3. The result .blend is rendered with Cycles to OUT/result.png (the points alone, from a
   view none of the cameras had), next to OUT/input.png (one of the photos).
Takes a few minutes on 2 cores.
"""
from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def log(msg: str) -> None:
    sys.stderr.write(f"demo: {msg}\n")
    sys.stderr.flush()


def render_result(result_blend: str, out_png: str, width: int = 640, height: int = 480, samples: int = 32) -> None:
    """Render the point object of result_blend alone, from a raised three-quarter view."""
    import bpy
    from mathutils import Vector

    bpy.ops.wm.open_mainfile(filepath=result_blend)
    scene = bpy.context.scene
    results = [o for o in scene.objects if "surfacenet_cache" in o.keys()]
    if not results:
        raise SystemExit("demo: the result .blend has no SurfaceNet object")
    obj = results[-1]
    for o in scene.objects:
        if o is not obj and o.type in {"MESH", "EMPTY", "CURVE"}:
            o.hide_render = True
    data = bpy.data.cameras.new("ResultView")
    data.lens = 45
    cam = bpy.data.objects.new("ResultView", data)
    scene.collection.objects.link(cam)
    pts = [obj.matrix_world @ v.co for v in obj.data.vertices]
    if pts:
        lo = Vector((min(p.x for p in pts), min(p.y for p in pts), min(p.z for p in pts)))
        hi = Vector((max(p.x for p in pts), max(p.y for p in pts), max(p.z for p in pts)))
    else:
        lo, hi = Vector((-0.5, -0.5, 0)), Vector((0.5, 0.5, 1))
    centre = (lo + hi) / 2
    size = max((hi - lo).length, 1e-3)
    a = math.radians(-35)
    cam.location = centre + Vector((math.cos(a), math.sin(a), 0.75)).normalized() * size * 1.6
    cam.rotation_euler = (centre - cam.location).to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam
    r = scene.render
    r.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = False
    r.resolution_x, r.resolution_y, r.resolution_percentage = width, height, 100
    r.image_settings.file_format = "PNG"
    r.filepath = out_png
    scene.view_settings.view_transform = "Standard"
    bpy.ops.render.render(write_still=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Render a scene, reconstruct it with SurfaceNet, render the points.")
    p.add_argument("--out", default=os.path.join(ROOT, "demo_out"))
    p.add_argument("--cameras", type=int, default=24)
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--samples", type=int, default=16)
    p.add_argument("--object", default="monkey", choices=["sphere", "monkey", "cube"])
    p.add_argument("--voxel-size", type=float, default=0.015)
    p.add_argument("--nv", type=int, default=5)
    p.add_argument("--weights", help="weights file (default: the shipped weights)")
    p.add_argument("--backend-python", default=os.path.join(ROOT, ".venv-backend", "bin", "python"))
    p.add_argument("--device", default="auto")
    args = p.parse_args(argv)
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()

    sys.path.insert(0, HERE)
    import make_scene

    log(f"rendering {args.cameras} photos ({args.width}×{args.height}, {args.samples} samples)…")
    info = make_scene.build_scene(os.path.join(out, "scene"), args.cameras, args.width, args.height, args.samples,
                                  args.object, log=lambda m: None)
    log(f"scene: {info['blend']} ({info['render_s']:.0f} s)")
    shutil.copyfile(os.path.join(out, "scene", "images", f"{info['cameras'][0]}.png"), os.path.join(out, "input.png"))

    cmd = [sys.executable, os.path.join(ROOT, "batch_reconstruct.py"), "--blend", info["blend"],
           "--voxel-size", str(args.voxel_size), "--nv", str(args.nv), "--device", args.device,
           "--backend-python", args.backend_python, "--cache-dir", os.path.join(out, "cache"),
           "--out", os.path.join(out, "points.ply"), "--save", os.path.join(out, "result.blend")]
    if args.weights:
        cmd += ["--weights", os.path.abspath(args.weights)]
    log("reconstructing through batch_reconstruct.py…")
    rc = subprocess.call(cmd)
    if rc != 0:
        log(f"batch_reconstruct failed (exit code {rc})")
        return rc
    from importlib import import_module

    sys.path.insert(0, ROOT)
    ply = import_module("surfacenet_addon.io.ply")
    n = len(ply.read_ply(os.path.join(out, "points.ply"))[0])
    if n == 0:
        log("warning: the reconstruction has no points (untrained weights? see --weights)")
    log("rendering the result…")
    render_result(os.path.join(out, "result.blend"), os.path.join(out, "result.png"))
    log(f"done in {time.perf_counter() - t0:.0f} s: {out}/points.ply, result.blend, result.png, input.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
