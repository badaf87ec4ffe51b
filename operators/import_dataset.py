"""Import Dataset: calibrated photos → Blender cameras with their photos as background
images (named after the images), plus a Volume cube, so a user can start from a dataset.

Formats: Middlebury `*_par.txt`, DTU scan folders, NeRF `transforms_*.json`, Strecha
`.camera` folders and COLMAP text or binary models (the backend's readers in
surfacenet_addon.io.datasets, which import no cv2 here). The inverse of scene_reader's formulas puts
K into lens, sensor, shift and pixel aspect (sensor fit HORIZONTAL, so W sets the scale).
"""
from __future__ import annotations

import math
import os

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, StringProperty
from bpy_extras.io_utils import ImportHelper
from mathutils import Matrix

from ..surfacenet_addon.errors import InputError, SurfaceNetError
from . import scene_reader

FORMATS = [
    ("AUTO", "Auto", "Guess the format from the file or folder"),
    ("middlebury", "Middlebury", "A *_par.txt file next to the images"),
    ("dtu", "DTU", "A DTU scan folder (Calibration/cal18/pos_*.txt and images)"),
    ("nerf", "NeRF", "A transforms_*.json (Blender-convention poses)"),
    ("strecha", "Strecha", "A folder with images and their .camera files"),
    ("colmap", "COLMAP", "A COLMAP model, text (cameras.txt, images.txt) or binary (cameras.bin, images.bin)"),
]
SENSOR_WIDTH = 36.0
_FLIP = np.diag([1.0, -1.0, -1.0])


def read_dataset(path: str, fmt: str = "AUTO"):
    """(cameras, bbox or None, voxel size hint or None, name, warnings) of the dataset at path.

    path may be the dataset's file or folder, or any file inside its folder.
    """
    from ..surfacenet_addon.io import datasets

    path = os.path.normpath(path)
    reader_fmt = None if fmt == "AUTO" else fmt
    try:
        ds = datasets.load_dataset(path, reader_fmt)
    except InputError:
        if not os.path.isfile(path):
            raise
        ds = datasets.load_dataset(os.path.dirname(path), reader_fmt)
    return ds.cameras, ds.bbox, ds.voxel_size_hint, ds.name or "dataset", list(ds.warnings)


def blender_camera_params(cam, W: int, H: int) -> dict:
    """Lens, shift and pixel aspect that make a Blender camera with render size (W, H) and
    sensor fit HORIZONTAL project like cam (K scaled to W×H first); and its matrix_world."""
    K = np.diag([W / cam.width, H / cam.height, 1.0]) @ cam.K
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    pa = fx / fy
    view = W
    M = np.eye(4)
    M[:3, :3] = cam.R.T @ _FLIP
    M[:3, 3] = cam.center
    return {
        "lens": fx * SENSOR_WIDTH / view,
        "shift_x": (W / 2 - cx) / view,
        "shift_y": (cy - H / 2) * pa / view,
        "pixel_aspect": pa,
        "skew": abs(K[0, 1]) > 1e-6 * fx,
        "matrix_world": M,
    }


def look_at_centre(cameras) -> np.ndarray:
    """(3,) the point closest (least squares) to every camera's optical axis."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for c in cameras:
        d = c.R[2]  # optical axis in world coordinates
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c.center
    try:
        return np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        return np.mean([c.center for c in cameras], axis=0)


def guess_bbox(cameras) -> np.ndarray:
    """(6,) a box around what the cameras look at: centred on their axes' meeting point, as
    large as the smaller half field of view at the median distance (× 0.9)."""
    centre = look_at_centre(cameras)
    dist = float(np.median([np.linalg.norm(c.center - centre) for c in cameras]))
    c0 = cameras[0]
    half_fov = min(math.atan(c0.width / 2 / c0.K[0, 0]), math.atan(c0.height / 2 / c0.K[1, 1]))
    r = 0.9 * dist * math.tan(half_fov)
    return np.concatenate([centre - r, centre + r])


def make_volume(scene, bbox: np.ndarray, collection, name: str = scene_reader.DEFAULT_VOLUME_NAME):
    """A wireframe, unrendered cube mesh spanning bbox."""
    verts = [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], faces)
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    lo, hi = bbox[:3], bbox[3:]
    obj.location = tuple((lo + hi) / 2)
    obj.scale = tuple((hi - lo) / 2)
    obj.display_type = "WIRE"
    obj.hide_render = True
    collection.objects.link(obj)
    return obj


def import_cameras(scene, cameras, bbox=None, voxel_hint=None, name="dataset", collection_name=None) -> dict:
    """Create camera objects (background image = photo) and a Volume in a new collection.

    Sets the scene's render size to the first camera's image size and the SurfaceNet volume
    and voxel size. Returns {"cameras": [...objects], "volume": obj, "warnings": [...]}.
    """
    if not cameras:
        raise InputError("The dataset has no cameras")
    for c in cameras:
        if c.image_path and not os.path.isfile(c.image_path):
            raise InputError(f"Image of camera '{c.name}' not found: {c.image_path}")
    warnings = []
    W, H = cameras[0].width, cameras[0].height
    first = blender_camera_params(cameras[0], W, H)
    pa = first["pixel_aspect"]
    if bbox is None:
        bbox = guess_bbox(cameras)
    centre = (bbox[:3] + bbox[3:]) / 2
    dists = [float(np.linalg.norm(c.center - centre)) for c in cameras]
    far = max(dists) + float(np.linalg.norm(bbox[3:] - bbox[:3]))

    col = bpy.data.collections.new(collection_name or f"SurfaceNet {name}")
    scene.collection.children.link(col)
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = W, H, 100
    if pa >= 1:
        r.pixel_aspect_x, r.pixel_aspect_y = 1.0, pa
    else:
        r.pixel_aspect_x, r.pixel_aspect_y = 1.0 / pa, 1.0
    objs = []
    for cam in cameras:
        if (cam.width, cam.height) != (W, H):
            warnings.append(f"camera '{cam.name}' is {cam.width}×{cam.height}, not {W}×{H}: its K is scaled")
        p = blender_camera_params(cam, W, H)
        if p["skew"]:
            warnings.append(f"camera '{cam.name}' has a skewed K; Blender cannot represent skew, it is ignored")
        if abs(p["pixel_aspect"] / pa - 1) > 1e-3:
            warnings.append(f"camera '{cam.name}' has another pixel aspect than the first camera")
        data = bpy.data.cameras.new(cam.name)
        data.sensor_fit = "HORIZONTAL"
        data.sensor_width = SENSOR_WIDTH
        data.lens = p["lens"]
        data.shift_x, data.shift_y = p["shift_x"], p["shift_y"]
        data.clip_start = min(0.1, min(dists) / 100)
        data.clip_end = max(100.0, far * 2)
        data.display_size = 0.1 * float(np.median(dists))
        data.show_background_images = True
        if cam.image_path:
            bg = data.background_images.new()
            bg.image = bpy.data.images.load(cam.image_path, check_existing=True)
            bg.alpha = 1.0
        obj = bpy.data.objects.new(cam.name, data)
        obj.matrix_world = Matrix(p["matrix_world"].tolist())
        col.objects.link(obj)
        objs.append(obj)
    vol = make_volume(scene, np.asarray(bbox, dtype=np.float64), col)
    s = scene.surfacenet
    s.volume_object = vol
    extent = float(np.max(bbox[3:] - bbox[:3]))
    s.voxel_size = float(voxel_hint) if voxel_hint and extent / voxel_hint <= 512 else extent / 128
    if scene.camera is None:
        scene.camera = objs[0]
    return {"cameras": objs, "volume": vol, "warnings": warnings, "collection": col}


class SURFACENET_OT_import_dataset(bpy.types.Operator, ImportHelper):
    """Import calibrated photos as cameras with background images, and a Volume cube"""

    bl_idname = "surfacenet.import_dataset"
    bl_label = "Import Dataset"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: StringProperty(default="*.txt;*.json;*.camera;*.png;*.jpg", options={"HIDDEN"})
    directory: StringProperty(subtype="DIR_PATH", options={"HIDDEN", "SKIP_SAVE"})
    format: EnumProperty(name="Format", items=FORMATS, default="AUTO")
    use_folder: BoolProperty(
        name="Use Folder", default=False,
        description="Import the folder shown in the browser rather than the selected file",
    )

    def execute(self, context):
        path = self.directory if (self.use_folder or not os.path.basename(self.filepath)) else self.filepath
        path = bpy.path.abspath(path or self.filepath)
        try:
            cams, bbox, hint, name, warnings = read_dataset(path, self.format)
            out = import_cameras(context.scene, cams, bbox, hint, name)
        except SurfaceNetError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        for w in (warnings + out["warnings"])[:5]:
            self.report({"WARNING"}, w)
        self.report({"INFO"}, f"Imported {len(out['cameras'])} cameras from {name}")
        return {"FINISHED"}


classes = (SURFACENET_OT_import_dataset,)
