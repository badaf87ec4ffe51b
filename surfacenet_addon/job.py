"""The job a reconstruction runs: cameras, volume and parameters, as one JSON file.

The Blender add-on writes `JOB_DIR/job.json`; `python -m surfacenet_addon.worker JOB_DIR`
reads it. The CLI builds the same Job from a dataset. numpy only (Blender imports it).

job.json (version 1):
    {"version": 1,
     "cameras": [{"name", "K" 3×3, "R" 3×3, "t" 3, "width", "height", "image"}, ...],
     "bbox": [x0, y0, z0, x1, y1, z1], "voxel_size": v, "cube_size": 32,
     "tau": 0.7, "gamma": 0.8, "beta": null | 6.0, "nv": 5,
     "device": "auto", "weights": null | path, "views": null | [names],
     "outputs": {"ply": "points.ply", "cache": "result.npz", "report": "report.json"}}
Relative image and output paths are relative to the job file's folder.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from .geometry.camera import Camera
from .errors import InputError

#: Values of Job.up besides "auto" (network_frame.py).
UP_CHOICES = ("+x", "-x", "+y", "-y", "+z", "-z")

JOB_VERSION = 1


@dataclass
class Params:
    """Post-processing parameters: all of them can change without re-running the network."""

    tau: float = 0.7
    """Probability threshold τ (used when beta is None)."""
    gamma: float = 0.8
    """Ray-pooling vote ratio γ in [0, 1]; 0 disables thinning."""
    beta: float | None = None
    """Adaptive-threshold trade-off β; None means the constant threshold τ."""
    nv: int = 5
    """Number of view pairs fused per cube (N_v)."""
    adaptive_iterations: int = 8
    """Iterations of the adaptive threshold."""
    subvoxel: bool = True
    """Move each point to the probability-weighted centre of its 3×3×3 neighbourhood
    (subvoxel.py); False gives voxel centres, the paper's output."""

    def validate(self) -> None:
        if not 0.0 < self.tau < 1.0:
            raise InputError(f"tau must lie in (0, 1), got {self.tau}")
        if not 0.0 <= self.gamma <= 1.0:
            raise InputError(f"gamma must lie in [0, 1], got {self.gamma}")
        if self.beta is not None and self.beta < 0:
            raise InputError(f"beta must be non-negative, got {self.beta}")
        if self.nv < 1:
            raise InputError(f"nv must be at least 1, got {self.nv}")


@dataclass
class Job:
    """Everything one reconstruction needs."""

    cameras: list[Camera]
    """The views, with their image paths."""
    bbox: np.ndarray
    """(6,) x0 y0 z0 x1 y1 z1 of the volume, world units."""
    voxel_size: float
    """Edge length of a voxel, world units."""
    cube_size: int = 32
    """Edge of the cubes the network sees (s)."""
    params: Params = field(default_factory=Params)
    device: str = "auto"
    """"auto", "cpu", "cuda" or "cuda:N"."""
    weights: str | None = None
    """Weights file; None means the shipped weights."""
    outputs: dict = field(default_factory=lambda: {"ply": "points.ply", "cache": "result.npz", "report": "report.json"})
    """Output paths (relative ones resolve against base_dir)."""
    base_dir: str = "."
    """Folder that relative paths resolve against."""
    visibility_pass: bool = True
    """Run twice, the second run's pairs from the views that see the first run's points
    (pipeline.reconstruct_two_pass). On by default: 1.4–1.7× the time for a much more
    complete result (docs/MODEL_CARD.md); a sharded run must turn it off."""
    skip_empty: bool = False
    """Run a coarse pass first and the network only on the cubes near the surface it finds
    (empty_space.py, pipeline.coarse_pass). Never on a shard."""
    up: str = "auto"
    """The scene's up for the network (network_frame.py): auto (from the cameras) or a grid
    axis such as +z or -x."""

    def __post_init__(self):
        self.bbox = np.asarray(self.bbox, dtype=np.float64).reshape(6)
        self.voxel_size = float(self.voxel_size)

    def output_path(self, key: str) -> str:
        p = self.outputs[key]
        return p if os.path.isabs(p) else os.path.join(self.base_dir, p)

    def to_json(self) -> dict:
        return {
            "version": JOB_VERSION,
            "cameras": [c.to_json() for c in self.cameras],
            "bbox": self.bbox.tolist(),
            "voxel_size": self.voxel_size,
            "cube_size": self.cube_size,
            "tau": self.params.tau,
            "gamma": self.params.gamma,
            "beta": self.params.beta,
            "nv": self.params.nv,
            "subvoxel": bool(self.params.subvoxel),
            "device": self.device,
            "weights": self.weights,
            "outputs": dict(self.outputs),
            "visibility_pass": bool(self.visibility_pass),
            "skip_empty": bool(self.skip_empty),
            "up": self.up,
        }

    def save(self, path: str) -> None:
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(self.to_json(), f, indent=1)
        os.replace(tmp, path)


_TYPE_NAMES = {bool: "true or false", int: "an integer", float: "a number", str: "a string", list: "a list",
               dict: "an object"}


def _field(d: dict, key: str, kind, default=None, nullable: bool = False):
    """d[key] (default when absent) checked to be of `kind`; InputError naming the field
    otherwise, so that a hand-edited job is a bad job, not an internal error."""
    v = d.get(key, default)
    if v is None and (nullable or default is None):
        return v
    number = isinstance(v, (int, float)) and not isinstance(v, bool) and v == v and abs(v) != float("inf")
    if kind is float:
        ok = number
    elif kind is int:
        ok = number and float(v) == int(v)
    else:
        ok = isinstance(v, kind)
    if not ok:
        raise InputError(f"job file field {key!r} must be {_TYPE_NAMES[kind]}"
                         f"{' or null' if nullable else ''}, got {json.dumps(v)[:80]}")
    return kind(v) if kind in (int, float) else v


def _numbers(d: dict, key: str, n: int) -> list:
    v = d.get(key)
    if not (isinstance(v, list) and len(v) == n and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                         for x in v)):
        raise InputError(f"job file field {key!r} must be a list of {n} numbers, got {json.dumps(v)[:80]}")
    return v


def _camera(c, i: int) -> Camera:
    if not isinstance(c, dict):
        raise InputError(f"job file field 'cameras[{i}]' must be an object, got {json.dumps(c)[:80]}")
    name = c.get("name", f"#{i}")
    for key, shape in (("K", (3, 3)), ("R", (3, 3)), ("t", (3,))):
        try:
            ok = np.asarray(c[key], dtype=np.float64).shape == shape
        except KeyError:
            raise InputError(f"job file field 'cameras[{i}]' ({name!r}) has no {key!r}") from None
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise InputError(f"job file field 'cameras[{i}].{key}' ({name!r}) must be a "
                             f"{'×'.join(map(str, shape))} array of numbers")
    for key, kind in (("name", str), ("width", int), ("height", int), ("image", str)):
        try:
            _field(c, key, kind, "" if key == "image" else None)
        except InputError as e:
            raise InputError(str(e).replace(f"field {key!r}", f"field 'cameras[{i}].{key}' ({name!r})")) from None
    return Camera.from_json(c)


def job_from_json(d: dict, base_dir: str) -> Job:
    """Parse a job dict; relative image paths resolve against base_dir. A field of the wrong
    type is an InputError that names it."""
    if not isinstance(d, dict):
        raise InputError(f"job file must hold a JSON object, got {type(d).__name__}")
    if d.get("version") != JOB_VERSION:
        raise InputError(f"job file version {d.get('version')!r} is not supported (expected {JOB_VERSION})")
    for key in ("cameras", "bbox", "voxel_size"):
        if key not in d:
            raise InputError(f"job file has no {key!r}")
    if not isinstance(d["cameras"], list):
        raise InputError(f"job file field 'cameras' must be a list, got {json.dumps(d['cameras'])[:80]}")
    _numbers(d, "bbox", 6)
    _field(d, "voxel_size", float)
    cams = []
    for i, c in enumerate(d["cameras"]):
        cam = _camera(c, i)
        if cam.image_path and not os.path.isabs(cam.image_path):
            cam.image_path = os.path.normpath(os.path.join(base_dir, cam.image_path))
        cams.append(cam)
    views = _field(d, "views", list, nullable=True)
    if views and not all(isinstance(v, str) for v in views):
        raise InputError("job file field 'views' must be a list of view names")
    if views:
        missing = set(views) - {c.name for c in cams}
        if missing:
            raise InputError(f"views not in the job: {', '.join(sorted(missing))}")
        cams = [c for c in cams if c.name in set(views)]
    params = Params(
        tau=_field(d, "tau", float, 0.7),
        gamma=_field(d, "gamma", float, 0.8),
        beta=_field(d, "beta", float, nullable=True),
        nv=_field(d, "nv", int, 5),
        subvoxel=_field(d, "subvoxel", bool, True),
    )
    outputs = {"ply": "points.ply", "cache": "result.npz", "report": "report.json"}
    given = _field(d, "outputs", dict, nullable=True) or {}
    for k, v in given.items():
        if not isinstance(v, str):
            raise InputError(f"job file field 'outputs.{k}' must be a path (a string), got {json.dumps(v)[:80]}")
    outputs.update(given)
    for key, kind in (("cube_size", int), ("device", str), ("visibility_pass", bool), ("up", str)):
        _field(d, key, kind)
    _field(d, "weights", str, nullable=True)
    return Job(
        cameras=cams,
        bbox=d["bbox"],
        voxel_size=d["voxel_size"],
        cube_size=int(d.get("cube_size", 32)),
        params=params,
        device=d.get("device", "auto"),
        weights=d.get("weights"),
        outputs=outputs,
        base_dir=base_dir,
        visibility_pass=bool(d.get("visibility_pass", True)),
        skip_empty=bool(d.get("skip_empty", False)),
        up=str(d.get("up", "auto")),
    )


def load_job(path: str) -> Job:
    """Read a job.json (or a folder holding one)."""
    if os.path.isdir(path):
        path = os.path.join(path, "job.json")
    try:
        with open(path) as f:
            d = json.load(f)
    except FileNotFoundError:
        raise InputError(f"job file not found: {path}") from None
    except json.JSONDecodeError as e:
        raise InputError(f"job file {path} is not valid JSON: {e}") from None
    return job_from_json(d, os.path.dirname(os.path.abspath(path)))
