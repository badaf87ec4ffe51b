"""Add-on preferences: Install Backend (operators/install_backend.py), the backend
interpreter, the device, the cache folder, and a button that checks the backend and says
what is missing.

Blender's Python never runs the network: the backend is a separate Python with torch,
numpy and OpenCV, started as `BACKEND -m surfacenet_addon.worker JOB_DIR`. Install Backend
makes one in the extension's user folder; any other Python with those packages will do.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import bpy
from bpy.props import EnumProperty, StringProperty

from ..surfacenet_addon import backend_install, worker_client
from ..surfacenet_addon.io.cache_folders import clean_old_jobs_once, user_cache_dir
from . import install_backend

#: The extension's package (bl_ext.<repo>.surfacenet), which names its preferences.
ADDON_PACKAGE = __package__.rpartition(".")[0]

DEVICES = [("auto", "Auto", "CUDA when the backend has it, else the CPU"),
           ("cpu", "CPU", "Run the network on the CPU (bf16 where the CPU supports it)"),
           ("cuda", "CUDA", "Run the network on the first CUDA GPU")]
BUILDS = [("cpu", "CPU", "PyTorch's CPU build (about 200 MB to download)"),
          ("cuda", "CUDA (NVIDIA)", "PyTorch's CUDA build for NVIDIA GPUs (about 3 GB to download)")]


@dataclass
class BackendConfig:
    """Where the worker runs; from the preferences or batch mode's options. Its device and
    weights become the run's RunConfig's (reconstruct.prepare_job)."""

    python: str
    """The backend interpreter (a Python with torch, numpy, cv2)."""
    device: str = "auto"
    """'auto', 'cpu', 'cuda' or 'cuda:N'."""
    cache_dir: str = ""
    """Folder holding one job folder per run ('' = the extension's user folder)."""
    weights: str | None = None
    """Weights file; None means the shipped weights."""

    def resolved_cache_dir(self) -> str:
        folder = self.cache_dir or default_cache_dir()
        clean_old_jobs_once(folder)  # cache_folders.py: old job folders go
        return folder


def extension_user_dir() -> str:
    """The extension's own user folder (…/extensions/.user/<repo>/surfacenet), created if
    needed; Blender's user config folder (…/config/surfacenet) when the add-on is not loaded
    as an extension: never a shared temp folder, since the backend found there is run."""
    try:
        return bpy.utils.extension_path_user(ADDON_PACKAGE, create=True)
    except (ValueError, RuntimeError, TypeError, KeyError, AttributeError):
        return bpy.utils.user_resource("CONFIG", path="surfacenet", create=True)


def installed_backend_python() -> str:
    """The interpreter Install Backend made in the extension's user folder, or ''."""
    env = os.path.join(extension_user_dir(), backend_install.ENV_DIR_NAME)
    return backend_install.env_python(env) if backend_install.is_complete(env) else ""


def default_cache_dir() -> str:
    """The extension's user folder (…/extensions/.user/<repo>/surfacenet/cache), or a temp
    folder when the add-on is not loaded as an extension."""
    try:
        return bpy.utils.extension_path_user(ADDON_PACKAGE, path="cache", create=True)
    except (ValueError, RuntimeError, TypeError, KeyError, AttributeError):
        return user_cache_dir()  # this user's own, not one /tmp folder shared by all


def get_preferences(context=None):
    """The AddonPreferences, or None when the add-on is loaded without being enabled."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon is not None else None


def backend_config(context=None) -> BackendConfig:
    prefs = get_preferences(context)
    if prefs is None:
        return BackendConfig(python=worker_client.default_backend_python())
    python = bpy.path.abspath(prefs.backend_python) if prefs.backend_python else (
        installed_backend_python() or worker_client.default_backend_python())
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
        unfinished = backend_install.unfinished_install(cfg.python) if cfg.python else None
        if unfinished:
            context.window_manager.surfacenet.backend_report = unfinished
            self.report({"ERROR"}, unfinished)
            return {"CANCELLED"}
        info = worker_client.check_backend(cfg.python)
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
        description="A Python interpreter with torch, numpy and opencv (Install Backend fills it in; empty: "
                    "the installed backend, else the add-on's .venv-backend)",
    )
    backend_build: EnumProperty(name="PyTorch Build", items=BUILDS, default="cpu",
                                description="Which PyTorch Install Backend downloads")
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
        _draw_install(layout, self)
        layout.prop(self, "backend_python")
        if not self.backend_python:
            default = installed_backend_python() or worker_client.default_backend_python()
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


def _draw_install(layout, prefs) -> None:
    """Install Backend with its progress and Cancel while it runs; the build choice when an
    NVIDIA GPU is there; a note when Blender may not go online."""
    col = layout.column()
    inst = install_backend.current_install()
    if inst is not None:
        row = col.row()
        row.progress(factor=inst.fraction, text=f"{inst.fraction * 100:.0f}% {inst.status_text()}")
        row.operator(install_backend.SURFACENET_OT_install_backend_cancel.bl_idname, text="Cancel", icon="CANCEL")
        return
    if backend_install.nvidia_gpus():
        col.prop(prefs, "backend_build")
    row = col.row()
    installed = bool(installed_backend_python())
    row.operator(install_backend.SURFACENET_OT_install_backend.bl_idname, icon="IMPORT",
                 text="Reinstall Backend" if installed else "Install Backend")
    if not bpy.app.online_access:
        col.label(text="Online access is off (Preferences > System > Network): Install Backend needs it",
                  icon="INFO")


def _wrap(text: str, width: int) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width) or [""]


classes = (SURFACENET_OT_check_backend, *install_backend.classes, SurfaceNetPreferences)
