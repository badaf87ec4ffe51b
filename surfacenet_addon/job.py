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

from .camera import Camera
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
            "up": self.up,
        }

    def save(self, path: str) -> None:
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(self.to_json(), f, indent=1)
        os.replace(tmp, path)


def job_from_json(d: dict, base_dir: str) -> Job:
    """Parse a job dict; relative image paths resolve against base_dir."""
    if d.get("version") != JOB_VERSION:
        raise InputError(f"job file version {d.get('version')!r} is not supported (expected {JOB_VERSION})")
    for key in ("cameras", "bbox", "voxel_size"):
        if key not in d:
            raise InputError(f"job file has no {key!r}")
    cams = []
    for c in d["cameras"]:
        cam = Camera.from_json(c)
        if cam.image_path and not os.path.isabs(cam.image_path):
            cam.image_path = os.path.normpath(os.path.join(base_dir, cam.image_path))
        cams.append(cam)
    views = d.get("views")
    if views:
        missing = set(views) - {c.name for c in cams}
        if missing:
            raise InputError(f"views not in the job: {', '.join(sorted(missing))}")
        cams = [c for c in cams if c.name in set(views)]
    params = Params(
        tau=float(d.get("tau", 0.7)),
        gamma=float(d.get("gamma", 0.8)),
        beta=None if d.get("beta") is None else float(d["beta"]),
        nv=int(d.get("nv", 5)),
        subvoxel=bool(d.get("subvoxel", True)),
    )
    outputs = {"ply": "points.ply", "cache": "result.npz", "report": "report.json"}
    outputs.update(d.get("outputs") or {})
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
