"""The add-on registers and unregisters cleanly, twice, and Blender's Python never imports torch."""
import ast
import importlib
import os
import sys

import addon_utils
import bpy

from blender_helpers import ADDON

OPERATORS = ("reconstruct", "cancel", "refresh", "export_ply", "import_dataset", "check_backend", "install_backend",
             "install_backend_cancel")
PANELS = ("SURFACENET_PT_main", "SURFACENET_PT_settings", "SURFACENET_PT_result", "SURFACENET_PT_camera")


def _registered() -> dict:
    return {
        "ops": [hasattr(bpy.ops.surfacenet, name) and _op_exists(name) for name in OPERATORS],
        "panels": [hasattr(bpy.types, p) for p in PANELS],
        "props": [hasattr(bpy.types.Scene, "surfacenet"), hasattr(bpy.types.Object, "surfacenet"),
                  hasattr(bpy.types.WindowManager, "surfacenet"), hasattr(bpy.types.Object, "surfacenet_image")],
    }


def _op_exists(name: str) -> bool:
    try:
        getattr(bpy.ops.surfacenet, name).get_rna_type()
        return True
    except (KeyError, AttributeError):
        return False


def test_register_unregister_twice(addon):
    assert all(all(v) for v in _registered().values())
    for _ in range(2):
        addon_utils.disable(ADDON, default_set=True)
        state = _registered()
        assert not any(any(v) for v in state.values()), state
        mod = addon_utils.enable(ADDON, default_set=True, handle_error=None)
        assert mod is not None
        state = _registered()
        assert all(all(v) for v in state.values()), state
    assert ADDON in bpy.context.preferences.addons


def test_panel_in_sidebar_tab(addon):
    """Every SurfaceNet panel Blender registered sits in the 3D view's sidebar, under the main
    panel of the "SurfaceNet" tab (a child's parent registered too)."""
    # is_registered: an extension an earlier test installed and removed leaves its unregistered
    # classes among the subclasses until they are garbage-collected
    registered = {c.__name__: c for c in bpy.types.Panel.__subclasses__()
                  if c.__name__.startswith("SURFACENET_PT_") and c.is_registered}
    assert {"SURFACENET_PT_main", "SURFACENET_PT_settings", "SURFACENET_PT_result", "SURFACENET_PT_evaluate",
            "SURFACENET_PT_camera"} <= set(registered)
    for name, cls in registered.items():
        assert cls.is_registered and getattr(bpy.types, name) is cls
        assert (cls.bl_space_type, cls.bl_region_type, cls.bl_category) == ("VIEW_3D", "UI", "SurfaceNet"), name
        parent = getattr(cls, "bl_parent_id", "")
        assert not parent or parent in registered, (name, parent)
    assert not getattr(bpy.types.SURFACENET_PT_main, "bl_parent_id", "")


def test_no_torch_in_blender(addon):
    assert "torch" not in sys.modules
    mods = [m for m in sys.modules if m.startswith(ADDON)]
    assert any(m.endswith(".operators.reconstruct") for m in mods)


ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _core_modules_blender_imports() -> set[str]:
    """surfacenet_addon modules named by an import anywhere in operators/ and panels/ (the ones
    inside functions too: live updates and the dataset import run them in Blender)."""
    found = set()
    for folder in ("operators", "panels"):
        for name in sorted(os.listdir(os.path.join(ROOT, folder))):
            if not name.endswith(".py"):
                continue
            with open(os.path.join(ROOT, folder, name), encoding="utf-8") as f:
                tree = ast.parse(f.read())
            for node in ast.walk(tree):
                if isinstance(node, ast.ImportFrom) and node.level == 2 and (node.module or "").startswith("surfacenet_addon"):
                    found.add(node.module)
                    found.update(f"{node.module}.{a.name}" for a in node.names)
    return found


def test_core_modules_blender_imports_stay_numpy_only(addon):
    """Every core module the Blender layer imports loads without torch, cv2 or scipy, in all of
    the layout's folders (geometry/, io/, network/, extraction/, ...)."""
    wanted = _core_modules_blender_imports()
    before = set(sys.modules)  # scipy may be there already: the DTU reader loads it lazily
    loaded = []
    for mod in sorted(wanted):
        try:
            importlib.import_module(f"{ADDON}.{mod}")
        except ModuleNotFoundError as e:
            if e.name != f"{ADDON}.{mod}":
                raise  # a module that exists but imports something Blender lacks
            continue  # `from package import name` where name is not a module
        loaded.append(mod)
    assert {"surfacenet_addon.io.datasets", "surfacenet_addon.extraction.surface_extraction",
            "surfacenet_addon.worker_client", "surfacenet_addon.run_estimate"} <= set(loaded), loaded
    heavy = sorted(m for m in set(sys.modules) - before if m.split(".")[0] in ("torch", "cv2", "scipy"))
    assert heavy == [] and "torch" not in sys.modules, heavy


def test_core_never_imports_bpy_and_subpackages_import_nothing():
    """surfacenet_addon/ never imports bpy, and its folders' __init__.py import nothing (so that
    importing one numpy-only module never drags a folder's heavy siblings in)."""
    base = os.path.join(ROOT, "surfacenet_addon")
    checked = 0
    for d, _, files in os.walk(base):
        for name in files:
            if not name.endswith(".py"):
                continue
            path = os.path.join(d, name)
            with open(path, encoding="utf-8") as f:
                tree = ast.parse(f.read())
            for node in ast.walk(tree):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                    [node.module or ""] if isinstance(node, ast.ImportFrom) else []
                assert not any(n.split(".")[0] == "bpy" for n in names), f"{path} imports bpy"
            if name == "__init__.py" and d != base:
                imports = [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))
                           and not (isinstance(n, ast.ImportFrom) and n.module == "__future__")]
                if os.path.basename(d) != "datasets":  # the readers' registry, numpy only (tested above)
                    assert imports == [], f"{path} imports {[ast.dump(n) for n in imports]}"
            checked += 1
    assert checked > 40
