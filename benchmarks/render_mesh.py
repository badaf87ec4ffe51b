"""Render the mesh of a result cache (surface_mesh.py) to a PNG with Blender, for the docs.

    .venv/bin/python benchmarks/render_mesh.py result.npz --out picture.png
        [--tau T --gamma G --nv N]   (default: the product's, job.Params)
        [--direction 1 -1 0.8] [--width 800 --height 600] [--samples 32]
        [--dataset ../shared/data/dtu_scan9 --format dtu --view 0]   (from a photo's camera)

The mesh is built in Blender's Python from the cache (no backend), put in the scene as the
Mesh option puts it (operators/result_object.set_mesh, the "Col" vertex colours read by the
points' material) and rendered with Cycles on the CPU from a dataset's camera (--dataset,
as render_points.py places it) or from the mesh's centre along --direction (default as
render_points.py: the thinnest principal axis, turned towards +z).
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import bpy

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import render_points as rp  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("cache", help="the result cache (.npz)")
    p.add_argument("--out", required=True)
    p.add_argument("--tau", type=float, default=None)
    p.add_argument("--gamma", type=float, default=None)
    p.add_argument("--nv", type=int, default=None)
    p.add_argument("--direction", nargs=3, type=float)
    p.add_argument("--width", type=int, default=800)
    p.add_argument("--height", type=int, default=600)
    p.add_argument("--samples", type=int, default=32)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--dataset", help="render from a camera of this dataset (file or folder)")
    p.add_argument("--format", default=None)
    p.add_argument("--view", default=None, help="the dataset view: a name or an index (default: the first)")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    job = rp._module("surfacenet_addon.job")
    cache = rp._module("surfacenet_addon.io.result_cache").load_cache(a.cache)
    d = job.Params()
    params = job.Params(tau=d.tau if a.tau is None else a.tau, gamma=d.gamma if a.gamma is None else a.gamma,
                        nv=min(d.nv if a.nv is None else a.nv, cache.n_pairs))
    mesh = rp._module("surfacenet_addon.extraction.surface_mesh").surface_mesh(cache, params)
    t_mesh = time.perf_counter() - t0
    ro = rp._module("operators.result_object")
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    scene = bpy.context.scene
    rp.setup_render(scene, a.width, a.height, a.samples, a.threads)
    data = bpy.data.meshes.new("Mesh")
    ro.set_mesh(data, mesh.vertices, mesh.faces, mesh.colors)
    data.materials.append(ro.points_material())
    obj = bpy.data.objects.new("Mesh", data)
    scene.collection.objects.link(obj)
    if a.dataset:
        scene.camera = rp.dataset_camera(scene, a.dataset, a.format, a.view, a.width)
    else:
        scene.camera = rp.auto_camera(scene, mesh.vertices, a.direction)
    out = os.path.abspath(a.out)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    scene.render.filepath = out
    bpy.ops.render.render(write_still=True)
    rp.composite_background(out)
    print(f"{len(mesh):,} triangles (built in {t_mesh:.2f} s), rendered in {time.perf_counter() - t0:.1f} s: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:] if "--" not in sys.argv else sys.argv[sys.argv.index("--") + 1:]))
