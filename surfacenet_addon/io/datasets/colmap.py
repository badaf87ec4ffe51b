"""COLMAP sparse models, text or binary: cameras, images and (for the volume) points3D.

    PROJECT/sparse/0/cameras.txt, images.txt [, points3D.txt]     (`model_converter --output_type TXT`)
    PROJECT/sparse/0/cameras.bin, images.bin [, points3D.bin]     (what the mapper writes)
    PROJECT/images/NAME                                           (image names are relative to it)

`path` may be the model folder, a file in it, or a project folder holding sparse/0 or sparse.
When a folder holds both forms, the text one is read. COLMAP uses OpenCV's convention too:
images hold the world-to-camera rotation as a quaternion (QW QX QY QZ) and the translation
(TX TY TZ), x_cam = R X + t, and pixel centres are at +0.5 like ours. Lens distortion is
ignored with a warning (run COLMAP's image_undistorter first for exact results); fisheye
models are refused. The volume is the 2nd–98th percentile box of points3D with a 5 % margin.

The binary layout (little-endian, COLMAP's docs, "Output Format"):
    cameras.bin   u64 count; per camera: i32 id, i32 model id, u64 width, u64 height,
                  f64 × (the model's parameter count)
    images.bin    u64 count; per image: i32 id, f64 × 4 quaternion, f64 × 3 translation,
                  i32 camera id, name (bytes up to a NUL), u64 n, n × (f64 x, f64 y, i64 point id)
    points3D.bin  u64 count; per point: u64 id, f64 × 3 position, u8 × 3 colour, f64 error,
                  u64 n, n × (i32 image id, i32 point2D index)

Pure Python + numpy (the add-on's import reads it in Blender, the CLI with --format colmap).
"""
from __future__ import annotations

import os
import struct

import numpy as np

from ...geometry.camera import Camera
from ...errors import InputError
from . import Dataset, folder_name

#: Camera model id → (name, parameter count), as COLMAP numbers them.
MODELS = {
    0: ("SIMPLE_PINHOLE", 3), 1: ("PINHOLE", 4), 2: ("SIMPLE_RADIAL", 4), 3: ("RADIAL", 5),
    4: ("OPENCV", 8), 5: ("OPENCV_FISHEYE", 8), 6: ("FULL_OPENCV", 12), 7: ("FOV", 5),
    8: ("SIMPLE_RADIAL_FISHEYE", 4), 9: ("RADIAL_FISHEYE", 5), 10: ("THIN_PRISM_FISHEYE", 12),
    11: ("RAD_TAN_THIN_PRISM_FISHEYE", 16),
}
#: Models whose first parameters are f, cx, cy (one focal length) or fx, fy, cx, cy.
SINGLE_FOCAL = {"SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"}
TWO_FOCAL = {"PINHOLE", "OPENCV", "FULL_OPENCV"}
FISHEYE = {"OPENCV_FISHEYE", "FOV", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE", "THIN_PRISM_FISHEYE",
           "RAD_TAN_THIN_PRISM_FISHEYE"}

_TEXT = ("cameras.txt", "images.txt")
_BINARY = ("cameras.bin", "images.bin")


# -- finding the model ---------------------------------------------------------------------
def find_model(path: str) -> tuple[str, str]:
    """(model folder, "txt" or "bin"): path itself, path's folder, or the usual sparse/0 and
    sparse layouts under it."""
    base = path if os.path.isdir(path) else os.path.dirname(path)
    for d in (base, os.path.join(base, "sparse", "0"), os.path.join(base, "sparse")):
        for kind, files in (("txt", _TEXT), ("bin", _BINARY)):
            if all(os.path.isfile(os.path.join(d, f)) for f in files):
                return d, kind
    raise InputError(f"no COLMAP model (cameras.txt and images.txt, or cameras.bin and images.bin) in {base}")


def detect(path: str) -> bool:
    try:
        find_model(path)
        return True
    except InputError:
        return False


# -- intrinsics ------------------------------------------------------------------------------
def intrinsics(model: str, params, where: str, warnings: list) -> np.ndarray:
    """K (3, 3) of a COLMAP camera model's parameters; distortion → a warning, fisheye → InputError."""
    p = [float(x) for x in params]
    if model in FISHEYE:
        raise InputError(f"{where}: fisheye camera model {model} is not supported; undistort the images first")
    if model in SINGLE_FOCAL:
        need = 3
    elif model in TWO_FOCAL:
        need = 4
    else:
        raise InputError(f"{where}: unknown camera model {model}")
    if len(p) < need:
        raise InputError(f"{where}: camera model {model} needs at least {need} parameters, got {len(p)}")
    if need == 3:
        fx = fy = p[0]
        cx, cy = p[1], p[2]
    else:
        fx, fy, cx, cy = p[:4]
    dist = p[need:]
    if any(abs(d) > 1e-9 for d in dist):
        warnings.append(f"{where}: the {model} camera's lens distortion is ignored; undistort the images with "
                        "COLMAP (image_undistorter) for exact results")
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)


def qvec_to_R(q) -> np.ndarray:
    """COLMAP quaternion (w, x, y, z) → (3, 3) rotation matrix."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q)
    if not n > 0 or not np.isfinite(n):
        raise InputError(f"a COLMAP image has the invalid rotation quaternion {q.tolist()}")
    w, x, y, z = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


# -- text model ------------------------------------------------------------------------------
def _lines(path: str) -> list[tuple[int, str]]:
    """(line number, line) of the lines that are not comments (blank ones kept: images.txt's
    2D-point lines may be empty)."""
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            raw = f.read().splitlines()
    except OSError as e:
        raise InputError(f"cannot read {path}: {e.strerror or e}") from None
    return [(i + 1, ln) for i, ln in enumerate(raw) if not ln.lstrip().startswith("#")]


def _numbers(tokens, kind, where: str) -> list:
    try:
        return [kind(t) for t in tokens]
    except ValueError as e:
        raise InputError(f"{where}: {e}") from None


def read_cameras_txt(path: str, warnings: list) -> dict[int, tuple[np.ndarray, int, int]]:
    """camera id → (K (3, 3), width, height)."""
    out = {}
    for no, ln in _lines(path):
        tok = ln.split()
        if not tok:
            continue
        where = f"{path}, line {no}"
        if len(tok) < 5:
            raise InputError(f"{where}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]")
        cid, w, h = _numbers([tok[0], tok[2], tok[3]], int, where)
        out[cid] = (intrinsics(tok[1].upper(), _numbers(tok[4:], float, where), where, warnings), w, h)
    if not out:
        raise InputError(f"{path} lists no cameras")
    return out


def read_images_txt(path: str) -> list[tuple[str, np.ndarray, np.ndarray, int]]:
    """[(name, R, t, camera id)] in the file's order. Each image takes two lines (the second,
    its 2D points, may be empty)."""
    lines = _lines(path)
    out = []
    i = 0
    while i < len(lines):
        no, ln = lines[i]
        tok = ln.split()
        if not tok:
            i += 1
            continue
        where = f"{path}, line {no}"
        if len(tok) < 10:
            raise InputError(f"{where}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
        v = _numbers(tok[1:8], float, where)
        cid = _numbers(tok[8:9], int, where)[0]
        out.append((" ".join(tok[9:]), qvec_to_R(v[:4]), np.array(v[4:7]), cid))
        i += 2  # skip the POINTS2D line
    if not out:
        raise InputError(f"{path} lists no images")
    return out


def read_points_txt(path: str) -> np.ndarray | None:
    """(N, 3) positions of points3D.txt, or None without the file."""
    if not os.path.isfile(path):
        return None
    pts = []
    for _no, ln in _lines(path):
        tok = ln.split()
        if len(tok) >= 4:
            try:
                pts.append([float(tok[1]), float(tok[2]), float(tok[3])])
            except ValueError:
                continue
    return np.array(pts, dtype=np.float64).reshape(-1, 3)


# -- binary model ----------------------------------------------------------------------------
class _Reader:
    """Little-endian fields from a file's bytes, with a clear error when it ends early."""

    def __init__(self, path: str):
        self.path = path
        try:
            with open(path, "rb") as f:
                self.data = f.read()
        except OSError as e:
            raise InputError(f"cannot read {path}: {e.strerror or e}") from None
        self.pos = 0

    def take(self, fmt: str):
        size = struct.calcsize("<" + fmt)
        if self.pos + size > len(self.data):
            raise InputError(f"{self.path} is truncated or not a COLMAP binary model (ends at byte {len(self.data)})")
        out = struct.unpack_from("<" + fmt, self.data, self.pos)
        self.pos += size
        return out

    def skip(self, nbytes: int) -> None:
        if nbytes < 0 or self.pos + nbytes > len(self.data):
            raise InputError(f"{self.path} is truncated or not a COLMAP binary model")
        self.pos += nbytes

    def name(self) -> str:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            raise InputError(f"{self.path}: an image name has no end (truncated file?)")
        out = self.data[self.pos:end].decode("utf-8", errors="replace")
        self.pos = end + 1
        return out

    def count(self, what: str) -> int:
        (n,) = self.take("Q")
        # Each record takes at least a few bytes: a count past the file's size means garbage.
        if n > len(self.data):
            raise InputError(f"{self.path}: {n} {what} cannot fit in {len(self.data)} bytes (not a COLMAP binary model?)")
        return n


def read_cameras_bin(path: str, warnings: list) -> dict[int, tuple[np.ndarray, int, int]]:
    """camera id → (K (3, 3), width, height)."""
    r = _Reader(path)
    out = {}
    for _ in range(r.count("cameras")):
        cid, model_id, w, h = r.take("iiQQ")
        if model_id not in MODELS:
            raise InputError(f"{path}: camera {cid} has the unknown camera model id {model_id}")
        model, n = MODELS[model_id]
        params = r.take(f"{n}d")
        out[cid] = (intrinsics(model, params, f"{path}, camera {cid}", warnings), int(w), int(h))
    if not out:
        raise InputError(f"{path} lists no cameras")
    return out


def read_images_bin(path: str) -> list[tuple[str, np.ndarray, np.ndarray, int]]:
    """[(name, R, t, camera id)] in the file's order."""
    r = _Reader(path)
    out = []
    for _ in range(r.count("images")):
        v = r.take("i7di")
        name = r.name()
        (n2d,) = r.take("Q")
        r.skip(24 * n2d)
        out.append((name, qvec_to_R(v[1:5]), np.array(v[5:8], dtype=np.float64), int(v[8])))
    if not out:
        raise InputError(f"{path} lists no images")
    return out


def read_points_bin(path: str) -> np.ndarray | None:
    """(N, 3) positions of points3D.bin, or None without the file."""
    if not os.path.isfile(path):
        return None
    r = _Reader(path)
    pts = []
    for _ in range(r.count("points")):
        rec = r.take("Q3d3Bd")
        pts.append(rec[1:4])
        (track,) = r.take("Q")
        r.skip(8 * track)
    return np.array(pts, dtype=np.float64).reshape(-1, 3)


# -- the dataset -----------------------------------------------------------------------------
def points_bbox(pts: np.ndarray | None) -> np.ndarray | None:
    """(6,) robust bounds (2nd–98th percentile, 5 % margin) of sparse points, or None (< 10)."""
    if pts is None or len(pts) < 10:
        return None
    lo, hi = np.percentile(pts, 2, axis=0), np.percentile(pts, 98, axis=0)
    pad = 0.05 * (hi - lo)
    return np.concatenate([lo - pad, hi + pad])


def find_images_dir(model_dir: str, first_name: str) -> str:
    """The folder the image names are relative to: the model folder's images/ or those of
    its parents (COLMAP's usual project layout)."""
    candidates = []
    d = model_dir
    for _ in range(3):
        candidates += [os.path.join(d, "images"), d]
        d = os.path.dirname(d)
    for c in candidates:
        if os.path.isfile(os.path.join(c, first_name)):
            return c
    raise InputError(
        f"cannot find the image {first_name!r} of the COLMAP model in {model_dir}; looked in: "
        + ", ".join(dict.fromkeys(candidates))
    )


def _project_name(model_dir: str) -> str:
    """The project's folder name: the folder above sparse/ (or sparse/N/), else the model's."""
    parts = os.path.normpath(os.path.abspath(model_dir)).split(os.sep)
    if len(parts) >= 3 and parts[-2] == "sparse":
        return parts[-3]
    if len(parts) >= 2 and parts[-1] == "sparse":
        return parts[-2]
    return folder_name(model_dir)


def read(path: str, images_dir: str | None = None) -> Dataset:
    """A COLMAP text or binary model → Dataset (warnings: lens distortion ignored)."""
    model, kind = find_model(path)
    warnings: list[str] = []
    if kind == "txt":
        intr = read_cameras_txt(os.path.join(model, "cameras.txt"), warnings)
        imgs = read_images_txt(os.path.join(model, "images.txt"))
        pts = read_points_txt(os.path.join(model, "points3D.txt"))
    else:
        intr = read_cameras_bin(os.path.join(model, "cameras.bin"), warnings)
        imgs = read_images_bin(os.path.join(model, "images.bin"))
        pts = read_points_bin(os.path.join(model, "points3D.bin"))
    folder = images_dir or find_images_dir(model, imgs[0][0])
    cams = []
    for name, R, t, cid in imgs:
        if cid not in intr:
            raise InputError(f"image {name!r} refers to camera {cid}, which cameras.{kind} does not list")
        K, w, h = intr[cid]
        stem = os.path.splitext(os.path.basename(name))[0]
        cams.append(Camera(stem, K, R, t, w, h, os.path.join(folder, name)))
    names = [c.name for c in cams]
    if len(set(names)) != len(names):  # the same file names in several folders: keep the paths
        for c, (name, *_rest) in zip(cams, imgs):
            c.name = os.path.splitext(name)[0].replace(os.sep, "_").replace("/", "_")
    return Dataset(cameras=cams, bbox=points_bbox(pts), name=_project_name(model), warnings=list(dict.fromkeys(warnings)))
