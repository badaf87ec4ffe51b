"""Exact labels of a Blender scene: the evaluated triangles of every rendered mesh (world
coordinates, after all modifiers, so they are the surface Cycles renders), and per-view
z-depth maps by ray casting those triangles (mathutils BVHTree) through every pixel centre.

The trainer decides surface voxels from the triangles at any voxel size (a voxel is surface
when its centre is within half a voxel of the mesh) and visibility from the depth maps.
"""
from __future__ import annotations

import numpy as np

from .shapes import CUTTERS


def rendered_meshes(scene) -> list:
    """The mesh objects Cycles renders: not hidden, not boolean cutters."""
    cut = {o.name for c in scene.collection.children if c.name == CUTTERS for o in c.all_objects}
    return [o for o in scene.objects if o.type == "MESH" and not o.hide_render and o.name not in cut]


def evaluated_triangles(scene, objects=None) -> np.ndarray:
    """→ (T, 3, 3) float32 world-space triangles of the evaluated meshes."""
    import bpy

    dg = bpy.context.evaluated_depsgraph_get()
    out = []
    for obj in objects if objects is not None else rendered_meshes(scene):
        ev = obj.evaluated_get(dg)
        me = ev.to_mesh()
        try:
            me.calc_loop_triangles()
            co = np.empty(len(me.vertices) * 3, np.float64)
            me.vertices.foreach_get("co", co)
            tri = np.empty(len(me.loop_triangles) * 3, np.int64)
            me.loop_triangles.foreach_get("vertices", tri)
            M = np.array(ev.matrix_world, dtype=np.float64)
        finally:
            ev.to_mesh_clear()
        w = co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
        out.append(w[tri.reshape(-1, 3)])
    if not out:
        return np.zeros((0, 3, 3), np.float32)
    return np.concatenate(out).astype(np.float32)


def depth_maps(triangles: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray, width: int, height: int) -> np.ndarray:
    """triangles (T, 3, 3); K, R, t (V, 3, 3), (V, 3, 3), (V, 3) OpenCV cameras → (V, H, W)
    float32 z-depth of the first surface hit through each pixel centre (u = j + ½, v = i + ½),
    inf where the ray hits nothing."""
    from mathutils import Vector
    from mathutils.bvhtree import BVHTree

    T = len(triangles)
    V = len(K)
    depth = np.full((V, height, width), np.inf, np.float32)
    if T == 0:
        return depth
    tree = BVHTree.FromPolygons(triangles.reshape(-1, 3).astype(np.float64).tolist(),
                                np.arange(3 * T).reshape(T, 3).tolist(), all_triangles=True)
    j, i = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    pix = np.stack([j, i, np.ones_like(j)], -1).reshape(-1, 3)
    for v in range(V):
        d_cam = pix @ np.linalg.inv(K[v]).T
        d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
        d_world = d_cam @ R[v]  # Rᵀ·d for each row
        origin = Vector(-R[v].T @ t[v])
        cast = tree.ray_cast
        dist = np.full(len(pix), np.inf)
        for k, d in enumerate(d_world.tolist()):
            hit = cast(origin, d)
            if hit[0] is not None:
                dist[k] = hit[3]
        depth[v] = (dist * d_cam[:, 2]).reshape(height, width)
    return depth
