"""The job a reconstruction runs: cameras, volume and the run's settings, as one JSON file.

The Blender add-on writes `JOB_DIR/job.json`; `python -m surfacenet_addon.worker JOB_DIR`
reads it. The CLI builds the same Job from a dataset. numpy only (Blender imports it).
The run's settings are a RunConfig (run_config.py), whose serialised form is job.json's
fields besides the cameras, the volume, the views and the outputs.

job.json (version 2; version 1 files, without the fields marked *, still load):
    {"version": 2,
     "cameras": [{"name", "K" 3×3, "R" 3×3, "t" 3, "width", "height", "image"}, ...],
     "bbox": [x0, y0, z0, x1, y1, z1], "voxel_size": v, "views": null | [names],
     "outputs": {"ply": "points.ply", "cache": "result.npz", "report": "report.json"},
     the RunConfig:
     "tau": 0.55, "gamma": 0.6, "beta": null | 6.0, "nv": 5, "adaptive_iterations"*: 8,
     "subvoxel": true, "verify_min"*: 0.5, "verify_share"*: 0.0, "cube_size": 32, "device": "auto", "precision"*: "auto",
     "threads"*: null, "weights": null | path, "view_pair_weights"*: null | path,
     "method"*: "surfacenet", "pairs"*: "learned", "fusion"*: "learned", "rejection"*: true,
     "visibility_pass": true, "first_pass_nv"*: 2 | null (N_v), "skip_empty": false, "backdrop_hull"*: true, "verify"*: true,
     "up": "auto",
     "match_footprint"*: true, "shard"*: [0, 1], "cubes_per_batch"*: 4, "net_batch"*: null,
     "memory_budget"*: null, "spool_dir"*: null, "devices"*: null}
Relative image and output paths are relative to the job file's folder. A field not listed
here, or of the wrong type, is refused with a message that names it.
"""
from __future__ import annotations

import copy
import json
import os
from dataclasses import dataclass, field

import numpy as np

from .geometry.camera import Camera
from .errors import InputError
from .run_config import (  # noqa: F401  (Params, UP_CHOICES: imported from here by many)
    CONFIG_KEYS, RUN_CONFIG_VERSION, UP_CHOICES, Params, RunConfig, config_from_json, json_field,
)

JOB_VERSION = RUN_CONFIG_VERSION

#: job.json's own keys besides the RunConfig's.
JOB_KEYS = ("cameras", "bbox", "voxel_size", "views", "outputs")


def _config_setting(name: str, doc: str):
    """A Job attribute that reads and writes its RunConfig's field of that name."""
    return property(lambda self: getattr(self.config, name), lambda self, v: setattr(self.config, name, v), doc=doc)


@dataclass
class Job:
    """Everything one reconstruction needs: the views, the volume, the run's settings."""

    cameras: list[Camera]
    """The views, with their image paths."""
    bbox: np.ndarray
    """(6,) x0 y0 z0 x1 y1 z1 of the volume, world units."""
    voxel_size: float
    """Edge length of a voxel, world units."""
    config: RunConfig = field(default_factory=RunConfig)
    """How the run goes: τ, γ, β, N_v, cube size, device, passes... (run_config.py)."""
    outputs: dict = field(default_factory=lambda: {"ply": "points.ply", "cache": "result.npz", "report": "report.json"})
    """Output paths (relative ones resolve against base_dir)."""
    base_dir: str = "."
    """Folder that relative paths resolve against."""

    # Shortcuts to the settings every stage reads (the RunConfig holds them).
    params = _config_setting("params", "The extraction's Params (τ, γ, β, N_v, sub-voxel).")
    cube_size = _config_setting("cube_size", "Edge of the cubes the network sees (s).")
    device = _config_setting("device", "auto, cpu, cuda, cuda:N or mps.")
    weights = _config_setting("weights", "Weights file; None: the shipped weights.")
    visibility_pass = _config_setting("visibility_pass", "Run twice (visibility_pass.py).")
    skip_empty = _config_setting("skip_empty", "A coarse pass first (empty_space.py).")
    up = _config_setting("up", "The scene's up for the network (network_frame.py).")

    def __post_init__(self):
        self.bbox = np.asarray(self.bbox, dtype=np.float64).reshape(6)
        self.voxel_size = float(self.voxel_size)

    def with_config(self, **changes) -> "Job":
        """A copy of the job whose RunConfig has these changes (the original keeps its own)."""
        job = copy.copy(self)
        job.config = self.config.replaced(**changes)
        return job

    def output_path(self, key: str) -> str:
        p = self.outputs[key]
        return p if os.path.isabs(p) else os.path.join(self.base_dir, p)

    def to_json(self) -> dict:
        return {
            **self.config.to_json(),
            "cameras": [c.to_json() for c in self.cameras],
            "bbox": self.bbox.tolist(),
            "voxel_size": self.voxel_size,
            "outputs": dict(self.outputs),
        }

    def save(self, path: str) -> None:
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(self.to_json(), f, indent=1)
        os.replace(tmp, path)


_field = json_field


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
    unknown = [k for k in d if k not in JOB_KEYS and k not in CONFIG_KEYS]
    if unknown:
        raise InputError(f"job file field {unknown[0]!r} is not known (a job file holds "
                         f"{', '.join(JOB_KEYS)} and the run's settings: {', '.join(CONFIG_KEYS[1:])})")
    config = config_from_json(d)  # the version first, then each setting's type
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
    outputs = {"ply": "points.ply", "cache": "result.npz", "report": "report.json"}
    given = _field(d, "outputs", dict, nullable=True) or {}
    for k, v in given.items():
        if not isinstance(v, str):
            raise InputError(f"job file field 'outputs.{k}' must be a path (a string), got {json.dumps(v)[:80]}")
    outputs.update(given)
    return Job(cameras=cams, bbox=d["bbox"], voxel_size=d["voxel_size"], config=config, outputs=outputs,
               base_dir=base_dir)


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
