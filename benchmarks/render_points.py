"""Render a PLY point cloud to a PNG with Blender, for the docs pictures.

    .venv/bin/python benchmarks/render_points.py points.ply --out picture.png
        [--dataset ../shared/data/middlebury_dinoSparseRing --view dinoSR0001]   (a photo's camera)
        [--direction 1 -1 0.8] [--width 800 --height 600] [--radius R] [--samples 32]

The points become the add-on's own point object (operators/result_object.py: a mesh with a
"Col" attribute shown as spheres by a Geometry Nodes "Mesh to Points" modifier, the material
reading the colour), rendered with Cycles on the CPU (Workbench runs headless here too but
cannot show a point cloud's colour attribute) on a plain background.

Viewpoint: with --dataset, from one of its cameras (--view, a name or an index; default the
first), placed as the add-on's Import Dataset places it (operators/import_dataset.py), at
that photo's aspect ratio; otherwise from the cloud's centre along --direction (default: the
cloud's thinnest principal axis, turned towards +z), far enough to frame it.
"""
from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
import time
import types

import bpy
import numpy as np
from mathutils import Matrix, Vector
from mathutils.kdtree import KDTree

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "demo"))
from cycles_render import cycles_settings  # noqa: E402  (shared with the demo scene)
_PKG = "_surfacenet_repo"


def _module(name: str):
    """A module of the repository (e.g. "operators.result_object"), imported as a package
    without running the extension's __init__."""
    if _PKG not in sys.modules:
        pkg = types.ModuleType(_PKG)
        pkg.__path__ = [ROOT]
        sys.modules[_PKG] = pkg
    return importlib.import_module(f"{_PKG}.{name}")


def point_spacing(points: np.ndarray, samples: int = 2000, seed: int = 0) -> float:
    """Median distance from a point to its nearest neighbour (on a random sample of points)."""
    n = len(points)
    if n < 2:
        return 0.01
    tree = KDTree(n)
    for i, p in enumerate(points.tolist()):
        tree.insert(p, i)
    tree.balance()
    idx = np.random.default_rng(seed).choice(n, size=min(samples, n), replace=False)
    d = [tree.find_n(points[i].tolist(), 2)[1][2] for i in idx]
    return float(np.median(d))


def robust_box(points: np.ndarray, q: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi): the q-th and (100 − q)-th percentiles of the points along each axis."""
    return np.percentile(points, q, axis=0), np.percentile(points, 100 - q, axis=0)


def auto_direction(points: np.ndarray) -> np.ndarray:
    """Unit vector from the cloud towards the camera: its thinnest principal axis (a surface
    seen face on), the sign chosen towards +z, or towards −y when that axis is nearly level."""
    c = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(c[:: max(1, len(c) // 100000)], full_matrices=False)
    d = vt[-1] / np.linalg.norm(vt[-1])
    if abs(d[2]) > 0.2:
        return d if d[2] > 0 else -d
    return d if d[1] < 0 else -d


def look_matrix(position: np.ndarray, target: np.ndarray) -> Matrix:
    """Blender camera matrix_world at position looking at target (−Z forward, up near +z)."""
    M = Vector(tuple(target - position)).to_track_quat("-Z", "Y").to_matrix().to_4x4()
    M.translation = Vector(tuple(position))
    return M


def setup_render(scene, width: int, height: int, samples: int, threads: int) -> None:
    cycles_settings(scene, width, height, samples, threads, bounces=1, transparent=True)
    world = bpy.data.worlds.new("World")
    scene.world = world
    if world.node_tree is None:
        world.use_nodes = True
    bg = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
    # The points emit 0.6 of their colour (result_object's material); a soft white world adds
    # the rest, so they look about like the photos.
    bg.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    bg.inputs["Strength"].default_value = 0.45


def dataset_camera(scene, path: str, fmt: str | None, view: str | None, width: int):
    """A Blender camera placed as the dataset's view (name or index; None: the first); the
    render size becomes width × (width · H / W) of that view. Returns the camera object."""
    datasets = _module("surfacenet_addon.io.datasets")
    import_dataset = _module("operators.import_dataset")
    ds = datasets.load_dataset(path, fmt)
    cams = ds.cameras
    if view is None:
        cam = cams[0]
    elif view.isdigit() and int(view) < len(cams) and view not in {c.name for c in cams}:
        cam = cams[int(view)]
    else:
        by_name = {c.name: c for c in cams}
        if view not in by_name:
            raise SystemExit(f"error: no view {view!r} in {path} (views: {', '.join(list(by_name)[:5])}, …)")
        cam = by_name[view]
    W = width
    H = int(round(width * cam.height / cam.width))
    p = import_dataset.blender_camera_params(cam, W, H)
    r = scene.render
    r.resolution_x, r.resolution_y = W, H
    pa = p["pixel_aspect"]
    r.pixel_aspect_x, r.pixel_aspect_y = (1.0, pa) if pa >= 1 else (1.0 / pa, 1.0)
    data = bpy.data.cameras.new(cam.name)
    data.sensor_fit = "HORIZONTAL"
    data.sensor_width = import_dataset.SENSOR_WIDTH
    data.lens = p["lens"]
    data.shift_x, data.shift_y = p["shift_x"], p["shift_y"]
    obj = bpy.data.objects.new(cam.name, data)
    obj.matrix_world = Matrix(p["matrix_world"].tolist())
    scene.collection.objects.link(obj)
    return obj


def auto_camera(scene, points: np.ndarray, direction=None, lens: float = 50.0, fill: float = 0.9):
    """A camera looking at the cloud's robust centre from `direction` (None: auto_direction),
    at the distance that frames the cloud's robust box. Returns the camera object."""
    lo, hi = robust_box(points)
    centre = (lo + hi) / 2
    d = auto_direction(points) if direction is None else np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    data = bpy.data.cameras.new("View")
    data.lens = lens
    data.sensor_width = 36.0
    obj = bpy.data.objects.new("View", data)
    scene.collection.objects.link(obj)
    r = scene.render
    W, H = r.resolution_x, r.resolution_y
    f_px = lens / 36.0 * W
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    # grow the distance until every corner lies inside `fill` of the image
    dist = max(radius * 1.2, 1e-3)
    for _ in range(60):
        pos = centre + dist * d
        M = look_matrix(pos, centre)
        obj.matrix_world = M
        Rc = np.array(M.to_3x3()).T  # world → Blender camera axes
        x = (corners - pos) @ Rc.T
        z = -x[:, 2]
        if np.all(z > 0) and np.all(np.abs(x[:, 0]) * f_px / z <= fill * W / 2) and \
                np.all(np.abs(x[:, 1]) * f_px / z <= fill * H / 2):
            break
        dist *= 1.1
    data.clip_start = max(1e-4, dist / 1000)
    data.clip_end = dist * 10
    return obj


def composite_background(path: str, colour=(1.0, 1.0, 1.0)) -> None:
    """Put the transparent render at path over a plain colour (sRGB) and save it as RGB."""
    img = bpy.data.images.load(path)
    w, h = img.size
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    px = px.reshape(-1, 4)
    a = px[:, 3:4]
    px[:, :3] = px[:, :3] * a + np.asarray(colour, np.float32) * (1 - a)  # PNG pixels are straight alpha
    px[:, 3] = 1.0
    out = bpy.data.images.new("composited", w, h, alpha=False)
    out.pixels.foreach_set(px.ravel())
    out.filepath_raw = path
    out.file_format = "PNG"
    out.save()
    bpy.data.images.remove(out)
    bpy.data.images.remove(img)


def render_points(ply: str, out: str, dataset: str | None = None, fmt: str | None = None, view: str | None = None,
                  direction=None, width: int = 800, height: int = 600, radius: float | None = None,
                  samples: int = 32, threads: int = 2, background=(1.0, 1.0, 1.0), max_points: int | None = None,
                  blend: str | None = None) -> dict:
    """Render ply to the PNG out; returns {"points", "radius", "seconds", "camera"}."""
    t0 = time.perf_counter()
    ply_mod = _module("surfacenet_addon.io.ply")
    result_object = _module("operators.result_object")
    pts, cols, _ = ply_mod.read_ply(ply)
    if len(pts) == 0:
        raise SystemExit(f"error: {ply} has no points")
    if cols is None:
        cols = np.full((len(pts), 3), 200, np.uint8)
    if max_points and len(pts) > max_points:
        keep = np.sort(np.random.default_rng(0).choice(len(pts), max_points, replace=False))
        pts, cols = pts[keep], cols[keep]
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    scene = bpy.context.scene
    setup_render(scene, width, height, samples, threads)
    if radius is None:
        radius = 0.6 * point_spacing(pts)
    result_object.make_result_object(scene, "Points", pts, cols, "", radius=radius)
    if dataset:
        cam = dataset_camera(scene, dataset, fmt, view, width)
    else:
        cam = auto_camera(scene, pts, direction)
    scene.camera = cam
    out = os.path.abspath(out)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    scene.render.filepath = out
    bpy.ops.render.render(write_still=True)
    composite_background(out, background)
    if blend:
        bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(blend))
    return {"points": int(len(pts)), "radius": float(radius), "seconds": round(time.perf_counter() - t0, 2),
            "camera": cam.name}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ply", help="the point cloud (PLY with optional red/green/blue)")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--dataset", help="render from a camera of this dataset (file or folder)")
    p.add_argument("--format", default=None, help="the dataset's format (guessed when left out)")
    p.add_argument("--view", default=None, help="the dataset view: a name or an index (default: the first)")
    p.add_argument("--direction", nargs=3, type=float, help="without --dataset: from the cloud towards the camera")
    p.add_argument("--width", type=int, default=800)
    p.add_argument("--height", type=int, default=600, help="without --dataset (it takes the photo's aspect)")
    p.add_argument("--radius", type=float, default=None, help="point radius (default: 0.6 × the point spacing)")
    p.add_argument("--samples", type=int, default=32)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--background", nargs=3, type=float, default=(1.0, 1.0, 1.0), help="sRGB in [0, 1]")
    p.add_argument("--max-points", type=int, default=None, help="render a random subset of at most this many")
    p.add_argument("--save-blend", default=None, help="also save the scene as this .blend")
    a = p.parse_args(argv)
    info = render_points(a.ply, a.out, a.dataset, a.format, a.view, a.direction, a.width, a.height, a.radius,
                         a.samples, a.threads, tuple(a.background), a.max_points, a.save_blend)
    print(f"{a.out}: {info['points']:,} points (radius {info['radius']:.3g}) from {info['camera']} "
          f"in {info['seconds']:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    sys.exit(main(argv))
