"""Add-on preferences: the backend interpreter, the device, the cache folder, and a button
that checks the backend and says what is missing.

Blender's Python never runs the network: the backend is a separate Python with torch,
numpy and OpenCV, started as `BACKEND -m surfacenet_addon.worker JOB_DIR`.
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

import bpy
from bpy.props import EnumProperty, StringProperty

from . import worker_run

#: The extension's package (bl_ext.<repo>.surfacenet), which names its preferences.
ADDON_PACKAGE = __package__.rpartition(".")[0]

DEVICES = [("auto", "Auto", "CUDA when the backend has it, else the CPU"),
           ("cpu", "CPU", "Run the network on the CPU (bf16 where the CPU supports it)"),
           ("cuda", "CUDA", "Run the network on the first CUDA GPU")]


@dataclass
class BackendConfig:
    """Where and how the worker runs; from the preferences or batch mode's options."""

    python: str
    """The backend interpreter (a Python with torch, numpy, cv2)."""
    device: str = "auto"
    """'auto', 'cpu', 'cuda' or 'cuda:N'."""
    cache_dir: str = ""
    """Folder holding one job folder per run ('' = the extension's user folder)."""
    weights: str | None = None
    """Weights file; None means the shipped weights."""

    def resolved_cache_dir(self) -> str:
        return self.cache_dir or default_cache_dir()


def default_cache_dir() -> str:
    """The extension's user folder (…/extensions/.user/<repo>/surfacenet/cache), or a temp
    folder when the add-on is not loaded as an extension."""
    try:
        return bpy.utils.extension_path_user(ADDON_PACKAGE, path="cache", create=True)
    except (ValueError, RuntimeError, TypeError, KeyError, AttributeError):
        path = os.path.join(tempfile.gettempdir(), "surfacenet_cache")
        os.makedirs(path, exist_ok=True)
        return path


def get_preferences(context=None):
    """The AddonPreferences, or None when the add-on is loaded without being enabled."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon is not None else None


def backend_config(context=None) -> BackendConfig:
    prefs = get_preferences(context)
    if prefs is None:
        return BackendConfig(python=worker_run.default_backend_python())
    python = bpy.path.abspath(prefs.backend_python) if prefs.backend_python else worker_run.default_backend_python()
    return BackendConfig(
        python=python,
        device=prefs.device,
        cache_dir=bpy.path.abspath(prefs.cache_dir) if prefs.cache_dir else "",
        weights=bpy.path.abspath(prefs.weights) if prefs.weights else None,
    )


class SURFACENET_OT_check_backend(bpy.types.Operator):
    """Check that the backend Python has torch, numpy and OpenCV"""

    bl_idname = "surfacenet.check_backend"
    bl_label = "Check Backend"

    def execute(self, context):
        cfg = backend_config(context)
        info = worker_run.check_backend(cfg.python)
        text = info["message"] + (f". {info['fix']}" if info.get("fix") else "")
        context.window_manager.surfacenet.backend_report = text
        if info["ok"]:
            if cfg.device.startswith("cuda") and not info.get("cuda"):
                self.report({"WARNING"}, info["message"] + "; the device is CUDA but the backend sees no GPU")
            else:
                self.report({"INFO"}, info["message"])
            return {"FINISHED"}
        self.report({"ERROR"}, text)
        return {"CANCELLED"}


class SurfaceNetPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE

    backend_python: StringProperty(
        name="Backend Python", subtype="FILE_PATH",
        description="A Python interpreter with torch, numpy and opencv (empty: the add-on's .venv-backend)",
    )
    device: EnumProperty(name="Device", items=DEVICES, default="auto")
    cache_dir: StringProperty(
        name="Cache Folder", subtype="DIR_PATH",
        description="Where job folders and result caches go (empty: the extension's user folder)",
    )
    weights: StringProperty(
        name="Weights", subtype="FILE_PATH", description="A SurfaceNet weights file (empty: the shipped weights)",
    )

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "backend_python")
        if not self.backend_python:
            default = worker_run.default_backend_python()
            layout.label(text=f"Using: {default}" if default else "Not set: point it at a Python with torch",
                         icon="INFO" if default else "ERROR")
        layout.prop(self, "device")
        layout.prop(self, "cache_dir")
        if not self.cache_dir:
            layout.label(text=f"Using: {default_cache_dir()}", icon="INFO")
        layout.prop(self, "weights")
        row = layout.row()
        row.operator(SURFACENET_OT_check_backend.bl_idname, icon="CHECKMARK")
        report = context.window_manager.surfacenet.backend_report
        if report:
            box = layout.box()
            for line in _wrap(report, 90):
                box.label(text=line)


def _wrap(text: str, width: int) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width) or [""]


classes = (SURFACENET_OT_check_backend, SurfaceNetPreferences)
