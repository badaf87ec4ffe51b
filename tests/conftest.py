"""Shared test helpers: where ../shared/data is, and skipping cleanly when it is absent."""
import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

SHARED_DATA = os.environ.get("SURFACENET_SHARED_DATA", os.path.join(ROOT, "..", "shared", "data"))


def shared_dataset(name: str) -> str:
    """Path of a dataset folder in ../shared/data, or skip the test when it is absent."""
    path = os.path.join(SHARED_DATA, name)
    if not os.path.isdir(path):
        pytest.skip(f"shared dataset {name} not present at {path}")
    return path
