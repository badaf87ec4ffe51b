"""The modal Reconstruct (timer, progress, Esc, Cancel button, finish) driven by hand: the
bpy module has no window or event loop, so a stand-in context feeds it TIMER/ESC events."""
import time
from types import SimpleNamespace

import bpy
import pytest

from blender_helpers import make_fake_backend, process_alive, ring_scene


class FakeWM:
    """What the operator uses of the window manager, with the real SurfaceNet run state."""

    def __init__(self):
        self.surfacenet = bpy.context.window_manager.surfacenet
        self.windows = []
        self.calls = []

    def event_timer_add(self, step, window=None):
        self.calls.append(("timer_add", step))
        return "timer"

    def event_timer_remove(self, timer):
        self.calls.append(("timer_remove",))

    def modal_handler_add(self, op):
        self.calls.append(("modal_handler_add",))

    def progress_begin(self, a, b):
        self.calls.append(("progress_begin", a, b))

    def progress_update(self, v):
        self.calls.append(("progress_update", v))

    def progress_end(self):
        self.calls.append(("progress_end",))


class FakeWorkspace:
    def __init__(self):
        self.texts = []

    def status_text_set(self, text):
        self.texts.append(text)


def _operator(addon):
    Op = addon.operators.reconstruct.SURFACENET_OT_reconstruct
    ns = {k: v for k, v in vars(Op).items() if callable(v) and not k.startswith("__")}
    reports = []
    ns["report"] = lambda self, kind, msg: reports.append((set(kind), msg))
    op = type("FakeReconstruct", (), ns)()
    return op, reports


def _context():
    real = bpy.context
    return SimpleNamespace(window=object(), window_manager=FakeWM(), workspace=FakeWorkspace(), scene=real.scene,
                           preferences=real.preferences,
                           view_layer=real.view_layer, selected_objects=list(real.selected_objects))


def _drive(op, ctx, esc_at=None, timeout=30):
    t0 = time.monotonic()
    n = 0
    while time.monotonic() - t0 < timeout:
        n += 1
        if esc_at is not None and n == esc_at:
            r = op.modal(ctx, SimpleNamespace(type="ESC", value="PRESS"))
            assert r == {"RUNNING_MODAL"}
        r = op.modal(ctx, SimpleNamespace(type="TIMER", value="NOTHING"))
        if r != {"PASS_THROUGH"}:
            return r
        assert op.modal(ctx, SimpleNamespace(type="MOUSEMOVE", value="NOTHING")) == {"PASS_THROUGH"}
        time.sleep(0.05)
    raise AssertionError("the modal operator did not finish")


def test_modal_run_to_result(empty_scene, addon, prefs, tmp_path):
    ring_scene(empty_scene, tmp_path)
    prefs.backend_python = make_fake_backend(tmp_path, "done")
    op, reports = _operator(addon)
    ctx = _context()
    assert op.invoke(ctx, None) == {"RUNNING_MODAL"}
    st = bpy.context.window_manager.surfacenet
    assert st.running and addon.operators.reconstruct.current_run() is not None
    assert not bpy.ops.surfacenet.reconstruct.poll()  # one run at a time
    assert bpy.ops.surfacenet.cancel.poll()
    assert _drive(op, ctx) == {"FINISHED"}
    assert not st.running and st.progress == pytest.approx(1.0)
    assert ("progress_end",) in ctx.window_manager.calls and ("timer_remove",) in ctx.window_manager.calls
    assert any(t and "SurfaceNet:" in t and "Esc to cancel" in t for t in ctx.workspace.texts)
    assert ctx.workspace.texts[-1] is None  # the status bar is given back
    assert addon.operators.result_object.result_objects(empty_scene)
    assert any("points" in m for k, m in reports if "INFO" in k)
    assert addon.operators.reconstruct.current_run() is None


@pytest.mark.parametrize("how", ["esc", "button"])
def test_modal_cancel(empty_scene, addon, prefs, tmp_path, how):
    ring_scene(empty_scene, tmp_path)
    prefs.backend_python = make_fake_backend(tmp_path, "slow")
    op, reports = _operator(addon)
    ctx = _context()
    before = len(bpy.data.objects)
    assert op.invoke(ctx, None) == {"RUNNING_MODAL"}
    pid = op.run.proc.pid
    if how == "button":
        for _ in range(5):
            op.modal(ctx, SimpleNamespace(type="TIMER", value="NOTHING"))
            time.sleep(0.1)
        assert bpy.ops.surfacenet.cancel() == {"FINISHED"}
        result = _drive(op, ctx)
    else:
        result = _drive(op, ctx, esc_at=5)
    assert result == {"CANCELLED"}
    assert len(bpy.data.objects) == before
    assert not process_alive(pid)
    assert bpy.context.window_manager.surfacenet.message == "Reconstruction cancelled"
    assert not bpy.context.window_manager.surfacenet.message_is_error


def test_modal_worker_error(empty_scene, addon, prefs, tmp_path):
    ring_scene(empty_scene, tmp_path)
    prefs.backend_python = make_fake_backend(tmp_path, "crash")
    op, reports = _operator(addon)
    ctx = _context()
    assert op.invoke(ctx, None) == {"RUNNING_MODAL"}
    assert _drive(op, ctx) == {"CANCELLED"}
    assert any("backend crashed" in m for k, m in reports if "ERROR" in k)
    assert bpy.context.window_manager.surfacenet.message_is_error


def test_modal_bad_input_never_starts(empty_scene, addon):
    op, reports = _operator(addon)
    ctx = _context()
    assert op.invoke(ctx, None) == {"CANCELLED"}
    assert any("no cameras" in m for k, m in reports if "ERROR" in k)
    assert ctx.window_manager.calls == []


def test_blender_quitting_kills_worker(empty_scene, addon, prefs, tmp_path):
    """Blender ends a modal operator with cancel() (file loaded, window closed)."""
    ring_scene(empty_scene, tmp_path)
    prefs.backend_python = make_fake_backend(tmp_path, "slow")
    op, _ = _operator(addon)
    ctx = _context()
    op.invoke(ctx, None)
    pid = op.run.proc.pid
    op.cancel(ctx)
    assert not process_alive(pid)
    assert addon.operators.reconstruct.current_run() is None
