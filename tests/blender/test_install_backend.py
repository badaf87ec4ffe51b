"""Install Backend in real Blender: one real install from the package index into a temporary
user folder, then a reconstruction with the backend it made; the offline case, a cancel
and a failed install (a package that does not exist) each leave no backend behind.

Here pip takes torch==2.13.0 from the local wheel folder in pip's configuration
(`pip config list`), so the extra PyTorch index is switched off (SURFACENET_TORCH_INDEX='');
numpy and OpenCV come from the package index or pip's cache.
"""
import os
import sys
import time
from types import SimpleNamespace

import addon_utils
import bpy
import pytest

from blender_helpers import ADDON, ROOT, process_alive


pytestmark = pytest.mark.slow  # pip installs of the backend (a minute and more)

def _bi(addon):
    from importlib import import_module

    return import_module(addon.__name__ + ".surfacenet_addon.backend_install")


@pytest.fixture
def online(addon):
    system = bpy.context.preferences.system
    was = system.use_online_access
    system.use_online_access = True
    assert bpy.app.online_access
    yield
    system.use_online_access = was


@pytest.fixture
def local_torch(monkeypatch):
    monkeypatch.setenv("SURFACENET_TORCH_INDEX", "")


@pytest.fixture(scope="module")
def installed(tmp_path_factory, _addon_session):
    """One real Install Backend (the operator's blocking path) into a temporary user folder."""
    user = tmp_path_factory.mktemp("user")
    prefs = bpy.context.preferences
    if ADDON not in prefs.addons:  # an earlier test disabled it
        addon_utils.enable(ADDON, default_set=True, handle_error=None)
    system = prefs.system
    was_online = system.use_online_access
    was_python = prefs.addons[ADDON].preferences.backend_python
    system.use_online_access = True
    old = os.environ.get("SURFACENET_TORCH_INDEX")
    os.environ["SURFACENET_TORCH_INDEX"] = ""
    t0 = time.monotonic()
    try:
        result = bpy.ops.surfacenet.install_backend(directory=str(user))
    finally:
        if old is None:
            os.environ.pop("SURFACENET_TORCH_INDEX")
        else:
            os.environ["SURFACENET_TORCH_INDEX"] = old
        system.use_online_access = was_online
    seconds = time.monotonic() - t0
    python = prefs.addons[ADDON].preferences.backend_python
    report = bpy.context.window_manager.surfacenet.backend_report
    yield SimpleNamespace(user=user, result=result, python=python, report=report, seconds=seconds)
    entry = prefs.addons.get(ADDON)
    if entry is not None:
        entry.preferences.backend_python = was_python


def test_install_fills_in_the_backend(installed, addon, prefs):
    bi = _bi(addon)
    assert installed.result == {"FINISHED"}, installed.report
    env = os.path.join(installed.user, "backend")
    assert installed.python == bi.env_python(env) and os.path.isfile(installed.python)
    marker = bi.read_marker(env)
    assert marker["torch"].startswith("2.13.0") and marker["numpy"] == "1.26.4" and marker["variant"] == "cpu"
    assert not os.path.exists(os.path.join(env, bi.INSTALLING_NAME))
    assert sorted(os.listdir(installed.user)) == ["backend", "backend-install.log"]  # no partial folder left
    assert installed.report.startswith("Backend installed") and "torch 2.13.0" in installed.report
    print(f"Install Backend took {installed.seconds:.0f} s")
    prefs.backend_python = installed.python
    assert bpy.ops.surfacenet.check_backend() == {"FINISHED"}
    assert bpy.context.window_manager.surfacenet.backend_report.startswith("Backend OK")
    assert "torch" not in sys.modules


def test_reconstruct_with_installed_backend(installed, addon, prefs, tmp_path):
    sys.path.insert(0, os.path.join(ROOT, "demo"))
    import make_scene

    assert installed.result == {"FINISHED"}, installed.report
    info = make_scene.build_scene(str(tmp_path), n_cameras=6, width=120, height=90, samples=8)
    bpy.ops.wm.open_mainfile(filepath=info["blend"])
    prefs.backend_python = installed.python
    s = bpy.context.scene.surfacenet
    s.voxel_size, s.nv, s.visibility_pass = 0.05, 2, False
    assert bpy.ops.surfacenet.reconstruct() == {"FINISHED"}
    (obj,) = addon.operators.result_object.result_objects(bpy.context.scene)
    assert len(obj.data.vertices) > 0
    log = os.path.join(os.path.dirname(obj[addon.operators.result_object.CACHE_KEY]), "worker.log")
    assert os.path.isfile(log)


def test_offline_installs_nothing(addon, prefs, tmp_path):
    system = bpy.context.preferences.system
    was = system.use_online_access
    system.use_online_access = False
    try:
        assert not bpy.app.online_access
        before = prefs.backend_python
        with pytest.raises(RuntimeError, match="Online access is off"):
            bpy.ops.surfacenet.install_backend(directory=str(tmp_path))
    finally:
        system.use_online_access = was
    report = bpy.context.window_manager.surfacenet.backend_report
    assert "Allow Online Access" in report and "Preferences > System > Network" in report
    assert os.listdir(tmp_path) == [] and prefs.backend_python == before


class _WM:
    """What the modal operator uses of the window manager (no windows in the bpy module)."""

    def __init__(self):
        self.surfacenet = bpy.context.window_manager.surfacenet
        self.windows = []

    def event_timer_add(self, step, window=None):
        return "timer"

    def event_timer_remove(self, timer):
        pass

    def modal_handler_add(self, op):
        pass


class _Workspace:
    def __init__(self):
        self.texts = []

    def status_text_set(self, text):
        self.texts.append(text)


def _modal_operator(addon, directory, requirements=""):
    Op = addon.operators.install_backend.SURFACENET_OT_install_backend
    ns = {k: v for k, v in vars(Op).items() if callable(v) and not k.startswith("__")}
    reports = []
    ns["report"] = lambda self, kind, msg: reports.append((set(kind), msg))
    op = type("FakeInstall", (), ns)()
    op.directory, op.requirements = directory, requirements
    ctx = SimpleNamespace(window=object(), window_manager=_WM(), workspace=_Workspace(),
                          preferences=bpy.context.preferences)
    return op, ctx, reports


def _timer(op, ctx):
    return op.modal(ctx, SimpleNamespace(type="TIMER", value="NOTHING"))


def test_cancel_leaves_nothing(addon, prefs, online, local_torch, tmp_path):
    op, ctx, reports = _modal_operator(addon, str(tmp_path))
    before = prefs.backend_python
    assert op.invoke(ctx, None) == {"RUNNING_MODAL"}
    inst = addon.operators.install_backend.current_install()
    assert inst is not None and not bpy.ops.surfacenet.install_backend.poll()
    t0 = time.monotonic()
    while inst.step != "pip" and time.monotonic() - t0 < 60:  # cancel while pip runs
        assert _timer(op, ctx) == {"PASS_THROUGH"}
        time.sleep(0.1)
    assert inst.step == "pip", inst.message
    pid = inst.proc.pid
    assert any(t and t.startswith("SurfaceNet backend: ") for t in ctx.workspace.texts)
    drawn = _draw_preferences(prefs)  # the preferences show the progress and a Cancel
    assert ("operator", "surfacenet.install_backend_cancel") in drawn
    assert any(kind == "progress" and "%" in text for kind, text in drawn)
    assert ("operator", "surfacenet.install_backend") not in drawn
    assert bpy.ops.surfacenet.install_backend_cancel() == {"FINISHED"}
    t0 = time.monotonic()
    while (result := _timer(op, ctx)) == {"PASS_THROUGH"} and time.monotonic() - t0 < 20:
        time.sleep(0.1)
    assert result == {"CANCELLED"}
    assert not process_alive(pid)
    assert os.listdir(tmp_path) == ["backend-install.log"]
    assert ctx.workspace.texts[-1] is None  # the status bar is given back
    assert prefs.backend_python == before
    assert bpy.context.window_manager.surfacenet.backend_report == "Backend install cancelled"
    assert addon.operators.install_backend.current_install() is None


def _draw_preferences(prefs):
    from test_panels import FakeLayout

    log = []
    fake = type("P", (), {"layout": FakeLayout(log), "bl_rna": prefs.bl_rna})()
    for k in ("backend_python", "backend_build", "device", "cache_dir", "weights"):
        setattr(fake, k, getattr(prefs, k))
    type(prefs).draw(fake, bpy.context)
    return log


def test_preferences_offer_install_and_the_manifest_says_why(addon, prefs):
    import tomllib

    assert ("operator", "surfacenet.install_backend") in _draw_preferences(prefs)
    # without a folder given, the environment goes to the extension's own user folder
    user = addon.operators.preferences.extension_user_dir()
    assert user == bpy.utils.extension_path_user(ADDON) and os.path.isdir(user)
    assert user.endswith(os.path.join("extensions", ".user", ADDON.split(".")[1], "surfacenet"))
    with open(os.path.join(ROOT, "blender_manifest.toml"), "rb") as f:
        permissions = tomllib.load(f)["permissions"]
    assert "Install Backend" in permissions["network"] and "PyTorch" in permissions["network"]


def test_failed_install_keeps_the_working_backend(installed, addon, prefs, online, local_torch):
    """A package that does not exist: pip's reason is shown, and the backend installed
    before stays as it was (the new one was built beside it)."""
    bi = _bi(addon)
    env = os.path.join(installed.user, "backend")
    marker = bi.read_marker(env)
    prefs.backend_python = installed.python
    with pytest.raises(RuntimeError, match="surfacenet-no-such-package"):
        bpy.ops.surfacenet.install_backend(directory=str(installed.user), requirements="surfacenet-no-such-package==1.0")
    report = bpy.context.window_manager.surfacenet.backend_report
    assert report.startswith("pip could not install the backend") and "No matching distribution" in report
    assert sorted(os.listdir(installed.user)) == ["backend", "backend-install.log"]
    assert bi.read_marker(env) == marker and prefs.backend_python == installed.python
    assert bpy.ops.surfacenet.check_backend() == {"FINISHED"}


def test_check_backend_refuses_an_unfinished_install(addon, prefs, tmp_path):
    """What an interrupted install (Blender killed) leaves is never accepted."""
    bi = _bi(addon)
    partial = bi.new_partial_dir(str(tmp_path))
    os.makedirs(os.path.join(partial, "bin"))
    os.symlink(sys.executable, os.path.join(partial, "bin", "python"))
    prefs.backend_python = os.path.join(partial, "bin", "python")
    with pytest.raises(RuntimeError, match="did not finish: press Install Backend again"):
        bpy.ops.surfacenet.check_backend()


def test_blender_ending_the_operator_stops_the_install(addon, prefs, online, local_torch, tmp_path):
    """Blender ends a modal operator with cancel() (quitting, a file loaded): the step's
    process ends at once and nothing is kept."""
    op, ctx, _ = _modal_operator(addon, str(tmp_path))
    assert op.invoke(ctx, None) == {"RUNNING_MODAL"}
    inst = addon.operators.install_backend.current_install()
    pid = inst.proc.pid
    op.cancel(ctx)
    assert not process_alive(pid) and inst.status == "cancelled"
    assert os.listdir(tmp_path) == ["backend-install.log"]
    assert addon.operators.install_backend.current_install() is None
    assert "nothing was kept" in bpy.context.window_manager.surfacenet.backend_report
