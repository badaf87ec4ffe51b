"""Evaluate: a result against a reference mesh object, DTU-style (accuracy, completeness).

Blender samples the reference mesh's surface (area-weighted, two samples per spacing²)
and writes both clouds to an eval folder beside the result's job; the backend's
`evaluation.evaluate_points` (scipy) computes the statistics and each point's distance
to the reference in a subprocess. The points are then coloured by that distance (an "Error"
attribute and an "ErrorCol" colour map shown through the error material).
"""
from __future__ import annotations

import json
import os
import subprocess
import tempfile

import bpy
import numpy as np

from ..surfacenet_addon import worker_client
from ..surfacenet_addon.errors import InputError, SurfaceNetError
from . import result_object
from .preferences import backend_config

#: Most reference samples drawn from a mesh.
MAX_REFERENCE_POINTS = 2_000_000
#: Distances at or above this many voxels get the last colour of the map.
ERROR_COLOR_RANGE_VOX = 5.0

_SCRIPT = r"""
import json, sys
import numpy as np
from scipy.spatial import cKDTree
from surfacenet_addon.evaluation import evaluate_points
folder, voxel = sys.argv[1], float(sys.argv[2])
pts = np.load(folder + "/points.npy")
ref = np.load(folder + "/reference.npy")
res = evaluate_points(pts, ref, voxel)
d = cKDTree(ref).query(pts, k=1)[0] if len(pts) else np.zeros(0)
np.save(folder + "/distances.npy", d.astype(np.float32))
print(json.dumps(res))
"""


def sample_surface(obj, spacing: float, seed: int = 0, max_points: int = MAX_REFERENCE_POINTS) -> np.ndarray:
    """(R, 3) world points spread over the evaluated mesh's surface, ~2 per spacing²."""
    deps = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(deps)
    mesh = ev.to_mesh()
    try:
        mesh.calc_loop_triangles()
        nv, nt = len(mesh.vertices), len(mesh.loop_triangles)
        if nt == 0:
            raise InputError(f"Reference '{obj.name}' has no faces to compare with")
        co = np.empty(nv * 3, np.float64)
        mesh.vertices.foreach_get("co", co)
        tri = np.empty(nt * 3, np.int64)
        mesh.loop_triangles.foreach_get("vertices", tri)
    finally:
        ev.to_mesh_clear()
    M = np.array(obj.matrix_world, dtype=np.float64)
    co = co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
    a, b, c = (co[tri.reshape(-1, 3)[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    total = float(area.sum())
    if not total > 0:
        raise InputError(f"Reference '{obj.name}' has no surface area")
    n = int(np.clip(2 * total / spacing**2, 1000, max_points))
    rng = np.random.default_rng(seed)
    pick = rng.choice(nt, size=n, p=area / total)
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    return a[pick] + u[:, None] * (b[pick] - a[pick]) + v[:, None] * (c[pick] - a[pick])


def error_colors(d: np.ndarray, voxel_size: float) -> np.ndarray:
    """(N, 3) uint8 colour map of distances: blue (0) → green → yellow → red (≥ range)."""
    x = np.clip(np.asarray(d, np.float64) / (ERROR_COLOR_RANGE_VOX * voxel_size), 0, 1)
    stops = np.array([[0.1, 0.2, 0.9], [0.1, 0.8, 0.3], [0.95, 0.9, 0.1], [0.9, 0.1, 0.1]])
    t = x * (len(stops) - 1)
    i = np.minimum(t.astype(int), len(stops) - 2)
    f = (t - i)[:, None]
    return np.round((stops[i] * (1 - f) + stops[i + 1] * f) * 255).astype(np.uint8)


def evaluate(obj, reference, python: str, folder: str | None = None) -> dict:
    """Compare a result object with a reference mesh object; colour it by error.

    Returns the backend's statistics (keys of evaluation.evaluate_points).
    """
    if not result_object.is_result(obj):
        raise InputError(f"'{obj.name}' is not a SurfaceNet result")
    if reference is None or reference.type != "MESH":
        raise InputError("Choose a mesh object as the reference")
    voxel = float(obj.get("surfacenet_voxel_size", 0.0)) or 0.01
    pts, _cols = result_object.get_points(obj.data)
    M = np.array(obj.matrix_world, dtype=np.float64)
    pts = pts @ M[:3, :3].T + M[:3, 3]
    ref = sample_surface(reference, voxel / 2)
    if folder is None:  # a scratch folder of this evaluation alone, removed when it ends
        with tempfile.TemporaryDirectory(prefix="surfacenet_eval_") as scratch:
            return _evaluate_in(obj, pts, ref, voxel, python, scratch)
    os.makedirs(folder, exist_ok=True)
    return _evaluate_in(obj, pts, ref, voxel, python, folder)


def _evaluate_in(obj, pts, ref, voxel: float, python: str, folder: str) -> dict:
    """evaluate's backend call and colouring, its files in folder."""
    np.save(os.path.join(folder, "points.npy"), pts)
    np.save(os.path.join(folder, "reference.npy"), ref)
    try:
        p = subprocess.run([python, "-c", _SCRIPT, folder, repr(voxel)], cwd=worker_client.ADDON_ROOT,
                           env=worker_client.backend_env(), capture_output=True, timeout=900, stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired) as e:
        raise InputError(f"Cannot run the backend Python {python} for Evaluate: {e}") from None
    if p.returncode != 0:
        tail = p.stderr.decode(errors="replace").strip().splitlines()[-1:] or ["no output"]
        raise SurfaceNetError(f"Evaluate failed in the backend: {tail[0]}")
    res = json.loads(p.stdout.decode().strip().splitlines()[-1])
    d = np.load(os.path.join(folder, "distances.npy")).astype(np.float32)
    mesh = obj.data
    attr = mesh.attributes.get(result_object.ERROR_ATTRIBUTE) or mesh.attributes.new(
        result_object.ERROR_ATTRIBUTE, "FLOAT", "POINT")
    attr.data.foreach_set("value", d)
    ecol = mesh.color_attributes.get(result_object.ERROR_COLOR_ATTRIBUTE) or mesh.color_attributes.new(
        result_object.ERROR_COLOR_ATTRIBUTE, "BYTE_COLOR", "POINT")
    rgba = np.ones((len(d), 4), np.float32)
    rgba[:, :3] = error_colors(d, voxel) / np.float32(255)
    ecol.data.foreach_set("color_srgb", rgba.ravel())
    mesh.update()
    result_object.show_errors(obj, True)
    obj["surfacenet_eval"] = {k: v for k, v in res.items() if isinstance(v, (int, float)) and np.isfinite(v)}
    return res


class SURFACENET_OT_evaluate(bpy.types.Operator):
    """Compare the selected result with a reference mesh (accuracy, completeness) and colour its points by error"""

    bl_idname = "surfacenet.evaluate"
    bl_label = "Evaluate"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return result_object.is_result(context.active_object) and context.scene.surfacenet.eval_reference is not None

    def execute(self, context):
        obj = context.active_object
        try:
            res = evaluate(obj, context.scene.surfacenet.eval_reference, backend_config(context).python)
        except SurfaceNetError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"accuracy {res['accuracy_mean']:.4g} (median {res['accuracy_median']:.4g}), "
                              f"completeness {res['completeness_mean']:.4g} (median {res['completeness_median']:.4g})")
        return {"FINISHED"}


class SURFACENET_OT_show_colors(bpy.types.Operator):
    """Colour the selected result's points by the photos again (or by error after Evaluate)"""

    bl_idname = "surfacenet.show_colors"
    bl_label = "Photo Colours"
    bl_options = {"REGISTER", "UNDO"}

    errors: bpy.props.BoolProperty(name="Errors", default=False)

    @classmethod
    def poll(cls, context):
        return result_object.is_result(context.active_object)

    def execute(self, context):
        result_object.show_errors(context.active_object, self.errors)
        return {"FINISHED"}


classes = (SURFACENET_OT_evaluate, SURFACENET_OT_show_colors)
