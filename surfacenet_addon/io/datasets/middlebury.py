"""Middlebury multi-view stereo (Seitz et al. 2006): `NAME_par.txt` next to the images.

First line: the number of views. Then one line per view:
    imgname.png k11 k12 k13 k21 k22 k23 k31 k32 k33 r11 ... r33 t1 t2 t3
with P = K [R | t] (world-to-camera, OpenCV, metres). Image names are relative to the par
file's folder. The README.txt of the sets states a "bounding box" as two "(x y z)" lines;
it becomes the dataset's bbox.
"""
from __future__ import annotations

import glob
import os
import re

import numpy as np

from ...geometry.camera import Camera
from ...errors import InputError
from ..images import image_size
from . import Dataset, folder_name, parse_floats, read_text, require_image

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_TRIPLE = re.compile(rf"\(\s*({_NUM})[\s,]+({_NUM})[\s,]+({_NUM})\s*\)")


def detect(path: str) -> bool:
    return _find_par(path, quiet=True) is not None


def read(path: str) -> Dataset:
    """path: a `*_par.txt` file, or a folder holding exactly one."""
    par = _find_par(path)
    folder = os.path.dirname(os.path.abspath(par))
    lines = [ln.split() for ln in read_text(par, "Middlebury camera file").splitlines()]
    lines = [(i + 1, ln) for i, ln in enumerate(lines) if ln]
    if not lines:
        raise InputError(f"{par} is empty")
    try:
        count = int(lines[0][1][0])
    except ValueError:
        raise InputError(f"{par}, line {lines[0][0]}: the first line must be the number of views") from None
    views = lines[1:]
    if len(views) != count:
        raise InputError(f"{par} announces {count} views but has {len(views)} camera lines")
    cams = []
    for lineno, tokens in views:
        where = f"{par}, line {lineno}"
        if len(tokens) != 22:
            raise InputError(f"{where}: expected an image name and 21 numbers, found {len(tokens)} fields")
        values = parse_floats(tokens[1:], where)
        image = require_image(os.path.join(folder, tokens[0]), tokens[0])
        w, h = image_size(image)
        cams.append(
            Camera(
                name=os.path.splitext(os.path.basename(tokens[0]))[0],
                K=values[0:9],
                R=values[9:18],
                t=values[18:21],
                width=w,
                height=h,
                image_path=image,
            )
        )
    return Dataset(cameras=cams, bbox=_readme_bbox(folder), name=folder_name(par))


def _find_par(path: str, quiet: bool = False) -> str | None:
    if os.path.isfile(path):
        if path.endswith("_par.txt"):
            return path
        if quiet:
            return None
        raise InputError(f"{path} is not a Middlebury camera file (NAME_par.txt)")
    pars = sorted(glob.glob(os.path.join(glob.escape(path), "*_par.txt")))
    if len(pars) == 1:
        return pars[0]
    if quiet:
        return None
    if not pars:
        raise InputError(f"no Middlebury camera file (NAME_par.txt) in {path}")
    names = ", ".join(os.path.basename(p) for p in pars)
    raise InputError(f"{path} holds several camera files ({names}); name one of them")


def _readme_bbox(folder: str) -> np.ndarray | None:
    """The README's "bounding box": the first two "(x y z)" triples after those words."""
    readme = os.path.join(folder, "README.txt")
    if not os.path.isfile(readme):
        return None
    text = read_text(readme, "README")
    at = text.lower().find("bounding box")
    if at < 0:
        return None
    triples = _TRIPLE.findall(text, at)[:2]
    if len(triples) < 2:
        return None
    a, b = (np.array([float(v) for v in tr]) for tr in triples)
    return np.concatenate([np.minimum(a, b), np.maximum(a, b)])
