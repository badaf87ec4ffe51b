"""The sidebar panels draw (against a recording layout: no window in background mode) and
name only properties and operators that exist; the grid summary shows the estimate."""
import re

import bpy

from blender_helpers import make_fake_backend, ring_scene


class FakeLayout:
    """Records prop/operator/label calls (and ("greyed", name) for a prop drawn where a layout
    is not active) and checks that what they name exists."""

    def __init__(self, log, parent=None):
        self.log = log
        self.parent = parent
        self.use_property_split = self.use_property_decorate = self.enabled = False
        self.active = True
        self.scale_y = 1.0

    def _child(self, *a, **k):
        return FakeLayout(self.log, self)

    def _greyed(self) -> bool:
        return not self.active or (self.parent is not None and self.parent._greyed())

    column = row = box = split = column_flow = grid_flow = _child

    def separator(self, *a, **k):
        pass

    def label(self, text="", icon="NONE", **k):
        self.log.append(("label", text))

    def progress(self, factor=0.0, type="BAR", text=""):
        self.log.append(("progress", text))

    def prop(self, data, name, **k):
        m = re.fullmatch(r'\["(.+)"\]', name)
        if m:
            assert m.group(1) in data.keys(), f"no custom property {name} on {data}"
        else:
            assert name in data.bl_rna.properties, f"{type(data).__name__} has no property {name!r}"
        self.log.append(("prop", name))
        if self._greyed():
            self.log.append(("greyed", name))

    def operator(self, idname, **k):
        mod, op = idname.split(".")
        getattr(getattr(bpy.ops, mod), op).get_rna_type()  # raises KeyError if missing

        class _Props:
            def __setattr__(self, key, value):
                pass

        self.log.append(("operator", idname))
        return _Props()


def _draw(panel_cls, context):
    log = []
    fake = type("P", (), {"layout": FakeLayout(log)})()
    panel_cls.draw(fake, context)
    return log


def test_main_panel_with_scene(empty_scene, addon, tmp_path):
    ring_scene(empty_scene, tmp_path)
    log = _draw(bpy.types.SURFACENET_PT_main, bpy.context)
    labels = [t for kind, t in log if kind == "label"]
    assert any(t.startswith("Grid 20×20×20 = 8.0 k voxels") for t in labels), labels
    assert any("cubes, 4 cameras" in t for t in labels)
    assert any(t.startswith("A voxel spans ") and t.endswith(" px in the photos") for t in labels), labels
    assert ("operator", "surfacenet.reconstruct") in log and ("prop", "visibility_pass") in log
    assert ("prop", "scene_up") in log and ("prop", "verify") in log
    # without the visibility pass (on by default) the time estimate halves
    empty_scene.surfacenet.voxel_size = 0.01  # enough cubes for a time above zero

    def estimate_line():
        return next(t for kind, t in _draw(bpy.types.SURFACENET_PT_main, bpy.context) if kind == "label" and " on CPU, ~" in t)

    two = estimate_line()
    empty_scene.surfacenet.visibility_pass = False
    one = estimate_line()
    assert one != two and one.split(" on CPU")[1] == two.split(" on CPU")[1], (one, two)


def test_settings_panel_offers_every_run_setting(empty_scene, addon):
    log = _draw(bpy.types.SURFACENET_PT_settings, bpy.context)
    names = [n for kind, n in log if kind == "prop"]
    assert names == ["use_adaptive", "tau", "beta", "gamma", "verify_min", "verify_share", "nv", "subvoxel",
                     "point_radius", "replace_previous"]
    assert ("greyed", "verify_min") not in log  # a new scene's runs verify
    empty_scene.surfacenet.verify = False
    assert ("greyed", "verify_min") in _draw(bpy.types.SURFACENET_PT_settings, bpy.context)


def test_main_panel_without_volume(empty_scene, addon):
    log = _draw(bpy.types.SURFACENET_PT_main, bpy.context)
    assert any("No volume" in t for kind, t in log if kind == "label")


def test_camera_panel(empty_scene, addon, tmp_path):
    cams, _ = ring_scene(empty_scene, tmp_path)
    bpy.context.view_layer.objects.active = cams[0]
    assert bpy.types.SURFACENET_PT_camera.poll(bpy.context)
    log = _draw(bpy.types.SURFACENET_PT_camera, bpy.context)
    assert ("prop", "surfacenet_image") in log


def test_result_panels(empty_scene, addon, prefs, tmp_path):
    ring_scene(empty_scene, tmp_path)
    prefs.backend_python = make_fake_backend(tmp_path, "done")
    bpy.ops.surfacenet.reconstruct()
    assert bpy.types.SURFACENET_PT_result.poll(bpy.context)
    log = _draw(bpy.types.SURFACENET_PT_result, bpy.context)
    names = [n for kind, n in log if kind == "prop"]
    assert {"tau", "gamma", "use_adaptive", "beta", "nv", "subvoxel", "verify_min"} <= set(names)
    assert ("greyed", "verify_min") in log  # the fake worker's cache holds no verification
    bpy.context.active_object.surfacenet.verified = True
    assert ("greyed", "verify_min") not in _draw(bpy.types.SURFACENET_PT_result, bpy.context)
    assert any(n.startswith('["Socket_') for n in names)  # the point radius
    assert ("operator", "surfacenet.export_ply") in log
    log = _draw(bpy.types.SURFACENET_PT_evaluate, bpy.context)
    assert log == [("prop", "eval_reference"), ("operator", "surfacenet.evaluate")]  # nothing measured yet
    bpy.context.active_object["surfacenet_eval"] = {
        "accuracy_mean": 0.012, "accuracy_median": 0.008, "accuracy_mean_vox": 1.2,
        "completeness_mean": 0.02, "completeness_median": 0.01, "completeness_mean_vox": 2.0}
    labels = [t for kind, t in _draw(bpy.types.SURFACENET_PT_evaluate, bpy.context) if kind == "label"]
    assert labels == ["Accuracy: 0.012 / 0.008 (1.20 vox)", "Completeness: 0.02 / 0.01 (2.00 vox)"]


def test_preferences_draw(addon, prefs):
    log = []
    fake = type("P", (), {"layout": FakeLayout(log), "bl_rna": prefs.bl_rna})()
    for k in ("backend_python", "device", "cache_dir", "weights"):
        setattr(fake, k, getattr(prefs, k))
    type(prefs).draw(fake, bpy.context)
    assert ("operator", "surfacenet.check_backend") in log
