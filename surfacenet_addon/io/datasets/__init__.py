"""Dataset readers: one small module per format, each returning the same `Dataset`.

    ds = load_dataset("../shared/data/dtu_scan9", "dtu")      # or fmt=None to guess
    ds.cameras[0].K, ds.bbox

Every reader module defines
    read(path, **options) -> Dataset     the reader itself
    detect(path) -> bool                 whether `path` looks like its format (for guessing)
Adding a format = one new module here + one line in READERS.
Readers read image sizes from file headers only; pixels are loaded later (images.py).
"""
from __future__ import annotations

import importlib
import os
from dataclasses import dataclass, field

import numpy as np

from ...geometry.camera import Camera
from ...errors import InputError


@dataclass
class Dataset:
    """Calibrated views of one scene, as a reader found them."""

    cameras: list[Camera]
    """The views, each with its image path and size, in the format's order."""
    bbox: np.ndarray | None = None
    """(6,) x0 y0 z0 x1 y1 z1 of a suggested volume in world units, when the format gives one."""
    voxel_size_hint: float | None = None
    """A suggested voxel edge in world units, when one is known for the format."""
    name: str = ""
    """Short name of the scene (usually its folder's name)."""
    warnings: list[str] = field(default_factory=list)
    """What the reader read but could not honour (e.g. lens distortion it ignores)."""

    def __post_init__(self):
        if self.bbox is not None:
            self.bbox = np.asarray(self.bbox, dtype=np.float64).reshape(6)


#: Format name -> module in this package holding `read` and `detect`. Guessing tries them
#: in this order.
READERS: dict[str, str] = {
    "middlebury": "middlebury",
    "dtu": "dtu",
    "nerf": "nerf",
    "strecha": "strecha",
    "colmap": "colmap",
    "json": "job_json",
}


def load_dataset(path: str, fmt: str | None = None, **options) -> Dataset:
    """Read the dataset at `path` (a file or folder) in format `fmt` (one of READERS, or None
    to guess). `options` go to the reader (e.g. images="images_png_subset" for dtu)."""
    if not os.path.exists(path):
        raise InputError(f"dataset not found: {path}")
    if fmt is None:
        fmt = guess_format(path)
    ds = _reader(fmt).read(path, **options)
    _check(ds, path)
    return ds


def guess_format(path: str) -> str:
    """The format name of the dataset at `path`; InputError when no reader recognises it."""
    if not os.path.exists(path):
        raise InputError(f"dataset not found: {path}")
    for fmt in READERS:
        if _reader(fmt).detect(path):
            return fmt
    raise InputError(
        f"cannot tell the dataset format of {path}; name one of: {', '.join(READERS)}"
    )


def _reader(fmt: str):
    if fmt not in READERS:
        raise InputError(f"unknown dataset format {fmt!r}; known formats: {', '.join(READERS)}")
    return importlib.import_module(f"{__name__}.{READERS[fmt]}")


def _check(ds: Dataset, path: str) -> None:
    if not ds.cameras:
        raise InputError(f"no cameras found in {path}")
    seen = set()
    for cam in ds.cameras:
        if cam.name in seen:
            raise InputError(f"{path}: two cameras are named {cam.name!r}")
        seen.add(cam.name)
    if ds.bbox is not None and not (np.all(np.isfinite(ds.bbox)) and np.all(ds.bbox[:3] < ds.bbox[3:])):
        raise InputError(f"{path}: the bounding box {ds.bbox.tolist()} is empty or not finite")


# Helpers shared by the readers.


def read_text(path: str, what: str) -> str:
    """The text of a file, or InputError saying which `what` (e.g. "camera file") is missing."""
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return f.read()
    except FileNotFoundError:
        raise InputError(f"{what} not found: {path}") from None
    except OSError as e:
        raise InputError(f"cannot read {what} {path}: {e.strerror or e}") from None


def parse_floats(tokens: list[str], where: str) -> np.ndarray:
    """float64 array of tokens; InputError naming `where` (file and line) on a bad number."""
    try:
        return np.array([float(x) for x in tokens], dtype=np.float64)
    except ValueError as e:
        raise InputError(f"{where}: {e}") from None


def require_image(path: str, camera: str) -> str:
    """`path` if it is a file, else InputError naming the image and its camera."""
    if not os.path.isfile(path):
        raise InputError(f"image of camera {camera!r} not found: {path}")
    return path


def folder_name(path: str) -> str:
    """The name of the folder `path` is (or is in)."""
    folder = path if os.path.isdir(path) else os.path.dirname(path)
    return os.path.basename(os.path.normpath(os.path.abspath(folder)))
