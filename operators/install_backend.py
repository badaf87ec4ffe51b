"""Install Backend: the preferences' button that makes the backend environment in the
extension's user folder (surfacenet_addon.backend_install does the work).

The modal operator polls the install from a timer, so Blender's UI never waits; execute()
blocks, for scripts and background mode. Reconstruction itself never goes online: only
this operator does, and only when Blender's online access is on.
"""
from __future__ import annotations

import os

import bpy
from bpy.props import StringProperty

from ..surfacenet_addon import backend_install

# operators/preferences.py registers these classes and imports this module; the preferences
# helpers are imported where they are used.

#: The install in progress (one at a time), for the preferences' progress bar and Cancel.
_current: dict = {"install": None}

OFFLINE_MESSAGE = ("Online access is off, so nothing was installed. Turn on Allow Online Access in "
                   "Edit > Preferences > System > Network, then press Install Backend again")
OFFLINE_BY_COMMAND_LINE = ("Blender was started offline (--offline-mode), so nothing was installed. Start it "
                           "without --offline-mode, then press Install Backend again")


def current_install():
    inst = _current["install"]
    return inst if inst is not None and not inst.finished else None


def _main_window(context):
    """A window that is not the preferences (closing the preferences, where the button is,
    would end an operator that runs there, and the install with it)."""
    for window in getattr(context.window_manager, "windows", []):
        if window.screen is not None and not window.screen.is_temporary:
            return window
    return context.window


def _redraw(context) -> None:
    for window in getattr(context.window_manager, "windows", []):
        for area in window.screen.areas:
            if area.type in {"PREFERENCES", "STATUSBAR"}:
                area.tag_redraw()


def _status_bar(context, text) -> None:
    for window in getattr(context.window_manager, "windows", []):
        if window.workspace is not None:
            window.workspace.status_text_set(text)
    if getattr(context, "workspace", None) is not None:
        context.workspace.status_text_set(text)


class SURFACENET_OT_install_backend(bpy.types.Operator):
    """Download PyTorch, NumPy and OpenCV from the package index into a Python environment
    for the SurfaceNet backend, in the extension's user folder"""

    bl_idname = "surfacenet.install_backend"
    bl_label = "Install Backend"

    directory: StringProperty(
        name="Folder", subtype="DIR_PATH", options={"HIDDEN", "SKIP_SAVE"},
        description="Folder to create the environment in (empty: the extension's user folder)",
    )
    requirements: StringProperty(
        name="Packages", options={"HIDDEN", "SKIP_SAVE"},
        description="Space-separated requirements instead of the pinned ones (testing)",
    )

    @classmethod
    def poll(cls, context):
        return current_install() is None

    @classmethod
    def unregister(cls):
        backend_install.kill_all()  # the add-on goes away: so does a running install

    def _make(self, context):
        """The install, or None after reporting why it cannot start."""
        if not bpy.app.online_access:
            forced = getattr(bpy.app, "online_access_override", False)
            self._finish_message(context, OFFLINE_BY_COMMAND_LINE if forced else OFFLINE_MESSAGE, error=True)
            return None
        from . import preferences

        prefs = preferences.get_preferences(context)
        # the CUDA choice only shows where a GPU is found: a choice saved on another machine is ignored
        variant = prefs.backend_build if prefs is not None and backend_install.nvidia_gpus() else "cpu"
        parent = bpy.path.abspath(self.directory) if self.directory else preferences.extension_user_dir()
        reqs = self.requirements.split() if self.requirements else backend_install.RUNTIME_REQUIREMENTS
        try:
            inst = backend_install.BackendInstall(os.path.join(parent, backend_install.ENV_DIR_NAME), variant=variant,
                                                  requirements=reqs)
            inst.start()
        except (OSError, ValueError) as e:
            self._finish_message(context, f"Cannot install the backend: {e}", error=True)
            return None
        _current["install"] = inst
        return inst

    def _finish_message(self, context, text: str, error: bool) -> None:
        context.window_manager.surfacenet.backend_report = text
        self.report({"ERROR"} if error else {"INFO"}, text)

    def _finish(self, context, inst) -> set:
        from . import preferences

        _current["install"] = None
        if inst.status == "done":
            prefs = preferences.get_preferences(context)
            if prefs is not None:
                prefs.backend_python = inst.python
            self._finish_message(context, inst.message, error=False)
            return {"FINISHED"}
        if inst.status == "cancelled":
            context.window_manager.surfacenet.backend_report = inst.message
            self.report({"WARNING"}, inst.message)
        else:
            self._finish_message(context, inst.message, error=True)
        return {"CANCELLED"}

    def execute(self, context):
        """Blocking: for scripts and background mode (no timers there)."""
        inst = self._make(context)
        if inst is None:
            return {"CANCELLED"}
        shown = [""]

        def tick(i):
            text = f"SurfaceNet: {i.fraction * 100:3.0f}% {i.status_text()}"
            if text != shown[0]:
                print(text, flush=True)
                shown[0] = text

        inst.wait(on_tick=tick)
        return self._finish(context, inst)

    def invoke(self, context, event):
        if context.window is None:
            return self.execute(context)
        self.inst = self._make(context)
        if self.inst is None:
            return {"CANCELLED"}
        if self.inst.finished:  # failed at once (no folder, no Python)
            return self._finish(context, self.inst)
        wm = context.window_manager
        window = _main_window(context)
        if window is context.window:
            self._timer = wm.event_timer_add(0.25, window=window)
            wm.modal_handler_add(self)
        else:
            with context.temp_override(window=window):
                self._timer = wm.event_timer_add(0.25, window=window)
                wm.modal_handler_add(self)
        self._tick(context)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        esc = event.type == "ESC" and event.value == "PRESS"
        if esc:
            self.inst.cancel()
        if esc or event.type == "TIMER":
            self._tick(context)
            if self.inst.finished:
                self._cleanup(context)
                return self._finish(context, self.inst)
        return {"RUNNING_MODAL"} if esc else {"PASS_THROUGH"}

    def _tick(self, context) -> None:
        self.inst.poll()
        if not self.inst.finished:
            _status_bar(context, f"SurfaceNet backend: {self.inst.fraction * 100:.0f}% {self.inst.status_text()}")
        _redraw(context)

    def _cleanup(self, context) -> None:
        if getattr(self, "_timer", None) is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
        _status_bar(context, None)
        _redraw(context)

    def cancel(self, context):
        """Blender ends the operator (quitting, a file loaded): stop the install now."""
        inst = getattr(self, "inst", None)
        if inst is not None and not inst.finished:
            inst.kill_now()
            context.window_manager.surfacenet.backend_report = (
                "Backend install stopped (Blender closed the window or loaded a file); nothing was kept")
        _current["install"] = None
        self._cleanup(context)


class SURFACENET_OT_install_backend_cancel(bpy.types.Operator):
    """Stop the backend install and remove what it made"""

    bl_idname = "surfacenet.install_backend_cancel"
    bl_label = "Cancel Install"

    @classmethod
    def poll(cls, context):
        return current_install() is not None

    def execute(self, context):
        inst = current_install()
        if inst is not None:
            inst.cancel()
        return {"FINISHED"}


classes = (SURFACENET_OT_install_backend, SURFACENET_OT_install_backend_cancel)
