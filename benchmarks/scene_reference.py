"""Ground truth of a .blend scene (the demo's, say): its surfaces sampled as cycles_scenes.py
samples its own, for scoring a reconstruction of it.

    .venv/bin/python benchmarks/scene_reference.py SCENE.blend --voxel-size 0.015 --out DIR

Takes every visible mesh object but the volume box, samples its evaluated triangles inside
the Volume object's bounds (20 samples per voxel face area) and keeps as DIR/reference.npy
the samples at least two of the scene's cameras see (BVH ray casts, cycles_scenes.
visible_counts); DIR/surface.npy holds them all.
"""
from __future__ import annotations

import argparse
import os
import sys

import bpy
import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmarks.evaluation import cycles_scenes as cs  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("blend")
    p.add_argument("--voxel-size", type=float, required=True)
    p.add_argument("--volume", default="Volume")
    p.add_argument("--out", required=True)
    p.add_argument("--density", type=float, default=20.0)
    a = p.parse_args(argv)
    bpy.ops.wm.open_mainfile(filepath=os.path.abspath(a.blend))
    scene = bpy.context.scene
    vol = bpy.data.objects[a.volume]
    corners = np.array([list(vol.matrix_world @ Vector(b)) for b in vol.bound_box])
    bbox = np.concatenate([corners.min(0), corners.max(0)])
    objs = [o for o in scene.objects if o.type == "MESH" and o is not vol and not o.hide_render]
    tris = cs.scene_triangles(objs, bpy.context.evaluated_depsgraph_get())
    scene_reader, _job = cs.addon_modules()
    cameras = scene_reader.read_cameras(scene, None)
    rng = np.random.default_rng(0)
    bvh = BVHTree.FromPolygons(tris.reshape(-1, 3).tolist(), np.arange(len(tris) * 3).reshape(-1, 3).tolist(),
                               all_triangles=True)
    pts, nrm = cs.sample_surface(tris, a.density / a.voxel_size**2, rng, bbox)
    counts = cs.visible_counts(pts, nrm, cameras, bvh, need=2, eps=0.01 * a.voxel_size,
                               order=rng.permutation(len(cameras)))
    os.makedirs(a.out, exist_ok=True)
    np.save(os.path.join(a.out, "reference.npy"), pts[counts >= 2])
    np.save(os.path.join(a.out, "surface.npy"), pts)
    print(f"{len(objs)} objects, {len(tris):,} triangles, {len(pts):,} samples, {(counts >= 2).sum():,} seen twice; "
          f"bbox {np.round(bbox, 3).tolist()}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:] if "--" not in sys.argv else sys.argv[sys.argv.index("--") + 1:]))
