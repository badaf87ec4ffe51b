"""From Blender's scene to the backend's types: cameras with their images, and the volume.

Pure functions of bpy data; they change nothing in the scene (a packed image is written to
the job folder, never unpacked in the file). Every error is an InputError whose message
names the camera or object, so the operator and batch mode can show it as it is.

Camera maths (Blender's camera model in the OpenCV convention of docs/ARCHITECTURE.md):
with W, H the render size times the percentage and pa = pixel_aspect_y / pixel_aspect_x,
AUTO fit is HORIZONTAL when pixel_aspect_x·W ≥ pixel_aspect_y·H; sensor = sensor_height only for an explicit VERTICAL
fit; view = W (horizontal) or pa·H (vertical); fx = lens / sensor · view, fy = fx / pa,
cx = W/2 − shift_x·view, cy = H/2 + shift_y·view/pa. Extrinsics: M = matrix_world without
scale, R = diag(1, −1, −1) · M₃ₓ₃ᵀ, t = −R · M.translation.
"""
from __future__ import annotations

import os
import re

import bpy
import numpy as np

from ..surfacenet_addon.geometry.camera import Camera
from ..surfacenet_addon.geometry.volume import cameras_seeing, volume_samples
from ..surfacenet_addon.errors import InputError
from ..surfacenet_addon.io.image_headers import BACKEND_FORMATS, format_of_bytes, header_size, image_format

#: Name of the object used as the volume when none is chosen.
DEFAULT_VOLUME_NAME = "Volume"
#: Largest relative difference between image and render aspect ratios that still scales K.
ASPECT_TOLERANCE = 0.01
#: Image sources the reader accepts.
_SOURCES = {"FILE", "GENERATED"}
_FLIP = np.diag([1.0, -1.0, -1.0])


# --------------------------------------------------------------------------- cameras


def render_size(scene) -> tuple[int, int]:
    """(W, H): the render resolution scaled by its percentage, as Blender rounds it."""
    r = scene.render
    return (r.resolution_x * r.resolution_percentage) // 100, (r.resolution_y * r.resolution_percentage) // 100


def intrinsics(cam, scene) -> tuple[np.ndarray, int, int]:
    """cam: a bpy Camera (data) → (K (3, 3) in pixels, W, H) for the scene's render size."""
    W, H = render_size(scene)
    r = scene.render
    pax, pay = float(r.pixel_aspect_x), float(r.pixel_aspect_y)
    pa = pay / pax
    if cam.sensor_fit == "AUTO":
        horizontal = pax * W >= pay * H
    else:
        horizontal = cam.sensor_fit == "HORIZONTAL"
    sensor = cam.sensor_height if cam.sensor_fit == "VERTICAL" else cam.sensor_width
    view = W if horizontal else pa * H
    fx = cam.lens / sensor * view
    fy = fx / pa
    cx = W / 2 - cam.shift_x * view
    cy = H / 2 + cam.shift_y * view / pa
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return K, W, H


def extrinsics(obj) -> tuple[np.ndarray, np.ndarray]:
    """obj: a camera object → (R (3, 3), t (3,)) world to OpenCV camera; scale is ignored."""
    loc, rot, _scale = obj.matrix_world.decompose()
    U, _s, Vt = np.linalg.svd(np.array(rot.to_matrix(), dtype=np.float64))
    M = U @ Vt  # exactly orthonormal in float64 (mathutils works in float32)
    R = _FLIP @ M.T
    t = -R @ np.array(loc, dtype=np.float64)
    return R, t


def check_perspective(obj) -> None:
    """InputError for a camera SurfaceNet cannot use (orthographic, panoramic)."""
    kind = obj.data.type
    if kind == "ORTHO":
        raise InputError(
            f"Camera '{obj.name}' is orthographic; SurfaceNet needs perspective cameras "
            "(set its type to Perspective, or select only the photo cameras and enable "
            "'Selected Cameras Only')"
        )
    if kind != "PERSP":
        raise InputError(
            f"Camera '{obj.name}' is panoramic; SurfaceNet needs perspective cameras "
            "(set its type to Perspective, or select only the photo cameras and enable "
            "'Selected Cameras Only')"
        )


def reference_image(obj):
    """The bpy Image a camera object was taken with, or None.

    The per-camera choice in the panel (obj.surfacenet_image) wins; otherwise the first of
    the camera's background images that has an image, as photogrammetry importers set up.
    """
    override = getattr(obj, "surfacenet_image", None)
    if override is not None:
        return override
    for bg in obj.data.background_images:
        if bg.source == "IMAGE" and bg.image is not None:
            return bg.image
    return None


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "image"


def image_file(img, cam_name: str, job_dir: str | None) -> str:
    """Absolute path of a file the backend can read holding the image.

    Relative ('//') paths resolve against the .blend; a packed image, or one in a format
    OpenCV does not read, is written into job_dir/images (the scene is not changed). With
    job_dir None nothing is written and only the checks run.
    """
    if img.source not in _SOURCES:
        raise InputError(
            f"Camera '{cam_name}': image '{img.name}' is a {img.source.lower()}; "
            "use a single still image"
        )
    if img.packed_file is not None:
        data = img.packed_file.data
        fmt = _format_of_bytes(data)
        if job_dir is None:
            return ""
        if fmt in BACKEND_FORMATS:
            path = _job_image_path(job_dir, cam_name, fmt)
            with open(path, "wb") as f:
                f.write(data)
            return path
        return _convert_to_png(img, cam_name, job_dir)
    if img.source == "GENERATED" or not img.filepath:
        raise InputError(
            f"Camera '{cam_name}': image '{img.name}' has no file; save it to disk or pack it"
        )
    path = os.path.normpath(bpy.path.abspath(img.filepath, library=img.library))
    if not os.path.isfile(path):
        raise InputError(f"Camera '{cam_name}': image file not found: {path}")
    try:
        fmt = image_format(path)
    except OSError as e:
        raise InputError(f"Camera '{cam_name}': cannot read image file {path}: {e.strerror}") from None
    if fmt in BACKEND_FORMATS or job_dir is None:
        return path
    return _convert_to_png(img, cam_name, job_dir)


def _format_of_bytes(data: bytes) -> str | None:
    return format_of_bytes(bytes(data[:16]))


def _job_image_path(job_dir: str, cam_name: str, fmt: str) -> str:
    folder = os.path.join(job_dir, "images")
    os.makedirs(folder, exist_ok=True)
    ext = {"jpeg": ".jpg", "tiff": ".tif"}.get(fmt, "." + fmt)
    return os.path.join(folder, _safe_name(cam_name) + ext)


def _convert_to_png(img, cam_name: str, job_dir: str) -> str:
    """Write img as an 8-bit PNG into the job folder through a temporary image datablock."""
    w, h = img.size
    if w == 0 or h == 0:
        raise InputError(f"Camera '{cam_name}': Blender cannot read image '{img.name}'")
    px = np.empty(w * h * 4, dtype=np.float32)
    img.pixels.foreach_get(px)
    if img.is_float:
        lin = np.clip(px, 0.0, 1.0)
        srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.power(lin, 1 / 2.4) - 0.055)
        srgb[3::4] = lin[3::4]
        px = srgb.astype(np.float32)
    path = _job_image_path(job_dir, cam_name, "png")
    tmp = bpy.data.images.new("__surfacenet_tmp", w, h, alpha=True)
    try:
        tmp.pixels.foreach_set(px)
        tmp.filepath_raw = path
        tmp.file_format = "PNG"
        tmp.save()
    finally:
        bpy.data.images.remove(tmp)
    return path


def _image_dimensions(img, path: str, cam_name: str) -> tuple[int, int]:
    size = None
    if path:
        try:
            size = header_size(path)
        except OSError:
            size = None
    if size is None:
        w, h = img.size
        size = (int(w), int(h))
    if size[0] <= 0 or size[1] <= 0:
        raise InputError(f"Camera '{cam_name}': Blender cannot read image '{img.name}' ({path or 'packed'})")
    return size


def read_camera(obj, scene, job_dir: str | None) -> Camera:
    """A camera object with its reference image → Camera (K scaled to the image's size)."""
    check_perspective(obj)
    img = reference_image(obj)
    if img is None:
        raise InputError(
            f"Camera '{obj.name}' has no image: add the photo as its background image "
            "(Camera properties > Background Images) or pick one in the SurfaceNet panel"
        )
    path = image_file(img, obj.name, job_dir)
    K, W, H = intrinsics(obj.data, scene)
    R, t = extrinsics(obj)
    cam = Camera(obj.name, K, R, t, W, H, path)
    iw, ih = _image_dimensions(img, path, obj.name)
    if (iw, ih) != (W, H):
        if abs((iw / ih) / (W / H) - 1.0) > ASPECT_TOLERANCE:
            raise InputError(
                f"Camera '{obj.name}': image '{img.name}' is {iw}×{ih} but the render size is "
                f"{W}×{H}, a different aspect ratio; set the render resolution to the photos' size"
            )
        cam = cam.scaled(iw, ih)
    return cam


def camera_objects(scene, selected_only: bool = False, selected=None) -> list:
    """The scene's camera objects, sorted by name; with selected_only, those in selected."""
    cams = [o for o in scene.objects if o.type == "CAMERA"]
    if selected_only:
        chosen = {o.name for o in (selected or ())}
        cams = [o for o in cams if o.name in chosen]
    return sorted(cams, key=lambda o: o.name)


def read_cameras(scene, job_dir: str | None, selected_only: bool = False, selected=None) -> list[Camera]:
    """Every camera to use → Cameras; InputError if there are fewer than two or one is bad."""
    objs = camera_objects(scene, selected_only, selected)
    if not objs:
        if selected_only:
            raise InputError("No cameras selected: select the photo cameras, or disable 'Selected Cameras Only'")
        raise InputError(
            "The scene has no cameras: add cameras with their photos as background images, "
            "or use Import Dataset"
        )
    cams = [read_camera(o, scene, job_dir) for o in objs]
    if len(cams) < 2:
        raise InputError(f"SurfaceNet needs at least two cameras, found only '{cams[0].name}'")
    return cams


# --------------------------------------------------------------------------- volume


def find_volume(scene, obj=None, name: str = DEFAULT_VOLUME_NAME):
    """The volume object: obj if given, else the scene's object called name."""
    if obj is not None:
        if scene.objects.get(obj.name) is None:
            raise InputError(f"Volume object '{obj.name}' is not in the scene '{scene.name}'")
        return obj
    found = scene.objects.get(name)
    if found is None:
        raise InputError(
            f"No volume: add a cube or an empty named '{name}' around the object to reconstruct, "
            "or choose the volume object in the SurfaceNet panel"
        )
    return found


def volume_bbox(obj) -> np.ndarray:
    """(6,) x0 y0 z0 x1 y1 z1: world-space bounds of a mesh's box or an empty's display cube."""
    if obj.type == "EMPTY":
        s = obj.empty_display_size
        local = np.array([[x, y, z] for x in (-s, s) for y in (-s, s) for z in (-s, s)], dtype=np.float64)
    else:
        local = np.array([tuple(c) for c in obj.bound_box], dtype=np.float64)
    M = np.array(obj.matrix_world, dtype=np.float64)
    world = local @ M[:3, :3].T + M[:3, 3]
    lo, hi = world.min(axis=0), world.max(axis=0)
    if np.any(hi - lo <= 0):
        raise InputError(f"Volume '{obj.name}' is flat or empty; scale it to enclose the object")
    return np.concatenate([lo, hi])


def check_volume_seen(bbox: np.ndarray, cameras: list[Camera], volume_name: str) -> list[str]:
    """InputError unless two cameras see the volume; returns the names of those that do not."""
    seen = cameras_seeing(bbox, cameras)
    if len(seen) < 2:
        who = "no camera sees it" if not seen else f"only '{seen[0]}' sees it"
        raise InputError(
            f"Volume '{volume_name}' is outside the cameras' views ({who}); move or scale it "
            "onto the object the photos show"
        )
    return [c.name for c in cameras if c.name not in set(seen)]


def frustum_corners(cam: Camera, near: float, far: float) -> np.ndarray:
    """(8, 3) world corners of the part of cam's view between depths near and far."""
    Kinv = np.linalg.inv(cam.K)
    out = []
    for d in (near, far):
        for u, v in ((0, 0), (cam.width, 0), (0, cam.height), (cam.width, cam.height)):
            x = d * (Kinv @ np.array([u, v, 1.0]))
            out.append(cam.R.T @ (x - cam.t))
    return np.array(out)


def _seen_by_all(pts: np.ndarray, cameras: list[Camera], clips) -> np.ndarray:
    seen = np.ones(len(pts), bool)
    for cam, (near, far) in zip(cameras, clips):
        uv, depth = cam.project(pts)
        seen &= (depth >= near) & (depth <= far) & (uv[:, 0] >= 0) & (uv[:, 0] <= cam.width) \
            & (uv[:, 1] >= 0) & (uv[:, 1] <= cam.height)
    return seen


def frusta_bbox(cameras: list[Camera], clips: list[tuple[float, float]], n: int = 40, rounds: int = 3) -> np.ndarray:
    """(6,) bounds of the region every camera sees between its clip distances.

    Seeds: points along the first camera's rays at geometrically spaced depths (fine near
    the camera, where the common view usually is); those every camera sees give a first box,
    which `rounds` passes of n³ grid samples then fit, each kept box grown by one spacing.
    """
    boxes = np.array([np.concatenate([c.min(0), c.max(0)]) for c in
                      (frustum_corners(cam, near, far) for cam, (near, far) in zip(cameras, clips))])
    outer_lo, outer_hi = boxes[:, :3].max(0), boxes[:, 3:].min(0)
    if np.any(outer_lo >= outer_hi):
        raise InputError("The cameras' views have no common part: add a Volume object around the object instead")
    c0, (near, far) = cameras[0], clips[0]
    u, v = np.meshgrid(np.linspace(0, c0.width, 25), np.linspace(0, c0.height, 19))
    rays = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1) @ np.linalg.inv(c0.K).T
    depths = np.geomspace(max(near, 1e-6), far, 300)
    pts = (depths[:, None, None] * rays[None]).reshape(-1, 3)
    pts = (pts - c0.t) @ c0.R  # camera → world: Rᵀ (x − t)
    seen = _seen_by_all(pts, cameras, clips)
    if not seen.any():
        raise InputError("No point is seen by every camera: add a Volume object around the object instead")
    lo, hi = pts[seen].min(0), pts[seen].max(0)
    pad = 0.1 * np.maximum(hi - lo, 1e-9)
    lo, hi = np.maximum(outer_lo, lo - pad), np.minimum(outer_hi, hi + pad)
    for _ in range(rounds):
        grid = volume_samples(np.concatenate([lo, hi]), n)
        ok = _seen_by_all(grid, cameras, clips)
        if not ok.any():
            break
        step = (hi - lo) / (n - 1)
        lo = np.maximum(outer_lo, grid[ok].min(0) - step)
        hi = np.minimum(outer_hi, grid[ok].max(0) + step)
    return np.concatenate([lo, hi])
