"""The add-on registers and unregisters cleanly, twice, and Blender's Python never imports torch."""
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
    registered = {c.__name__: c for c in bpy.types.Panel.__subclasses__() if c.__name__.startswith("SURFACENET_PT_")}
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
