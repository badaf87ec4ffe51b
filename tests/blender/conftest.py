"""Fixtures for tests in real Blender (the bpy wheel): the add-on enabled as an extension
from the repository folder, and fresh empty scenes."""
from __future__ import annotations

import os
import shutil
import sys
import tempfile

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
bpy = pytest.importorskip("bpy")
import addon_utils  # noqa: E402  (bpy first)

from blender_helpers import ADDON, BACKEND_PYTHON, REPO_MODULE, ROOT  # noqa: E402


@pytest.fixture(scope="session")
def _addon_session():
    """The add-on, enabled from a temporary extension repository that links to the repo."""
    repo_dir = tempfile.mkdtemp(prefix="surfacenet_repo_")
    os.symlink(ROOT, os.path.join(repo_dir, "surfacenet"))
    prefs = bpy.context.preferences
    repo = prefs.extensions.repos.new(name=REPO_MODULE, module=REPO_MODULE, custom_directory=repo_dir)
    mod = addon_utils.enable(ADDON, default_set=True, handle_error=None)
    assert mod is not None, "the add-on did not enable"
    cache = tempfile.mkdtemp(prefix="surfacenet_cache_")
    yield {"cache": cache}
    if ADDON in prefs.addons:
        addon_utils.disable(ADDON, default_set=True)
    prefs.extensions.repos.remove(repo)
    shutil.rmtree(repo_dir, ignore_errors=True)
    shutil.rmtree(cache, ignore_errors=True)


@pytest.fixture
def addon(_addon_session):
    """The enabled add-on module, its preferences pointing at the backend venv and a
    temporary cache folder (re-enabled if a test disabled it)."""
    prefs = bpy.context.preferences
    if ADDON not in prefs.addons:
        addon_utils.enable(ADDON, default_set=True, handle_error=None)
    p = prefs.addons[ADDON].preferences
    p.backend_python = BACKEND_PYTHON if os.path.isfile(BACKEND_PYTHON) else ""
    p.cache_dir = _addon_session["cache"]
    p.device = "cpu"
    return sys.modules[ADDON]


@pytest.fixture
def prefs(addon):
    p = bpy.context.preferences.addons[ADDON].preferences
    saved = {k: getattr(p, k) for k in ("backend_python", "device", "cache_dir", "weights")}
    yield p
    # A test may have disabled the add-on, which frees these preferences: writing to `p` then
    # crashed Blender now and then. Restore on the live ones, if the add-on is still enabled
    # (the `addon` fixture sets up a re-enabled one).
    entry = bpy.context.preferences.addons.get(ADDON)
    if entry is None:
        return
    for k, v in saved.items():
        setattr(entry.preferences, k, v)


@pytest.fixture
def empty_scene(addon):
    """A fresh, empty file (preferences and the add-on stay)."""
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    bpy.context.window_manager.surfacenet.message = ""
    return bpy.context.scene


@pytest.fixture(autouse=True)
def _never_torch():
    """Blender's Python must never import torch: checked after every test."""
    yield
    assert "torch" not in sys.modules, "torch was imported into Blender's Python"
