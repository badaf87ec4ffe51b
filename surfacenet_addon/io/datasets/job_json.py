"""The project's own job file (job.json, see job.py) read as a dataset: its cameras and bbox.

Relative image paths resolve against the job file's folder (job.load_job does it).
"""
from __future__ import annotations

import json
import os

from ...job import load_job
from . import Dataset, folder_name


def detect(path: str) -> bool:
    if os.path.isdir(path):
        return os.path.isfile(os.path.join(path, "job.json"))
    if not path.endswith(".json"):
        return False
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and "version" in doc and "cameras" in doc


def read(path: str) -> Dataset:
    """path: a job.json, or a folder holding one."""
    job = load_job(path)
    return Dataset(cameras=job.cameras, bbox=job.bbox, voxel_size_hint=job.voxel_size, name=folder_name(path))
