"""The manifest validates with Blender's own tool; the zip builds, installs and enables."""
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile

import addon_utils
import bpy
import pytest

from blender_helpers import ADDON, ROOT

sys.path.insert(0, os.path.join(ROOT, "tools"))
import build_extension  # noqa: E402


def test_manifest_validates():
    tool = build_extension.find_blender_ext()
    p = subprocess.run([sys.executable, tool, "validate", ROOT], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr
    import tomllib

    with open(os.path.join(ROOT, "blender_manifest.toml"), "rb") as f:
        m = tomllib.load(f)
    assert (m["id"], m["version"], m["type"], m["blender_version_min"]) == ("surfacenet", "0.1.0", "add-on", "4.2.0")
    assert m["license"] == ["SPDX:GPL-3.0-or-later"] and "files" in m["permissions"]


@pytest.fixture(scope="module")
def built_zip():
    out = tempfile.mkdtemp(prefix="surfacenet_build_")
    path = build_extension.build(out)
    yield path
    shutil.rmtree(out, ignore_errors=True)


def test_zip_contents(built_zip):
    with zipfile.ZipFile(built_zip) as z:
        names = set(z.namelist())
    for need in ("blender_manifest.toml", "__init__.py", "operators/reconstruct.py", "panels/main.py",
                 "surfacenet_addon/worker.py", "surfacenet_addon/job.py", "batch_reconstruct.py"):
        assert need in names
    assert not [n for n in names if n.startswith(("tests/", ".venv", "docs/", "demo/", "tools/", ".git"))]
    assert not [n for n in names if "__pycache__" in n]


def test_zip_installs_and_enables(addon, built_zip):
    """Install into a scratch repository with Blender's operator, enable, check, uninstall."""
    prefs = bpy.context.preferences
    addon_utils.disable(ADDON, default_set=True)  # one SurfaceNet at a time (same class names)
    repo_dir = tempfile.mkdtemp(prefix="surfacenet_install_")
    module = f"sn_install_{os.getpid()}"
    repo = prefs.extensions.repos.new(name=module, module=module, custom_directory=repo_dir)
    installed = f"bl_ext.{module}.surfacenet"
    try:
        idx = list(prefs.extensions.repos).index(repo)
        result = bpy.ops.extensions.package_install_files(filepath=built_zip, repo=module, enable_on_install=True)
        assert result == {"FINISHED"}
        assert os.path.isfile(os.path.join(repo_dir, "surfacenet", "blender_manifest.toml"))
        assert not os.path.exists(os.path.join(repo_dir, "surfacenet", "tests"))
        if installed not in prefs.addons:
            assert addon_utils.enable(installed, default_set=True, handle_error=None) is not None
        assert installed in prefs.addons
        assert hasattr(bpy.types, "SURFACENET_PT_main") and hasattr(bpy.types.Scene, "surfacenet")
        assert bpy.ops.surfacenet.reconstruct.poll()
        assert "torch" not in sys.modules
        addon_utils.disable(installed, default_set=True)
        assert not hasattr(bpy.types, "SURFACENET_PT_main")
        bpy.ops.extensions.package_uninstall(repo_directory=repo_dir, repo_index=idx, pkg_id="surfacenet")
        assert not os.path.exists(os.path.join(repo_dir, "surfacenet"))
    finally:
        if installed in prefs.addons:
            addon_utils.disable(installed, default_set=True)
        prefs.extensions.repos.remove(repo)
        shutil.rmtree(repo_dir, ignore_errors=True)
        addon_utils.enable(ADDON, default_set=True, handle_error=None)
