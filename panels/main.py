"""SURFACENET_PT_main and its sub-panels: volume and grid with the cost estimate,
Reconstruct / Cancel with progress, the live parameters of the selected result, export."""
from __future__ import annotations

import os

import bpy

from ..surfacenet_addon import run_estimate as est
from ..operators import reconstruct, result_object, scene_reader
from ..surfacenet_addon.errors import SurfaceNetError
from ..surfacenet_addon.geometry.footprint import footprint_note


class _SidebarPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "SurfaceNet"


_summary_memo: dict = {}


def _signature(scene) -> tuple:
    """Everything the grid summary depends on, cheap to gather on every redraw."""
    s = scene.surfacenet
    r = scene.render
    cams = tuple(
        (o.name, tuple(v for row in o.matrix_world for v in row), o.data.lens, o.data.clip_start, o.data.clip_end,
         o.data.sensor_width, o.data.shift_x, o.data.shift_y, o.data.type)
        for o in scene_reader.camera_objects(scene)
    )
    vol = s.volume_object or scene.objects.get(scene_reader.DEFAULT_VOLUME_NAME)
    vol_key = None if vol is None else (vol.name, tuple(v for row in vol.matrix_world for v in row),
                                        tuple(tuple(c) for c in vol.bound_box) if vol.type != "EMPTY" else vol.empty_display_size)
    return (scene.name, s.volume_mode, s.voxel_size, s.cube_size, s.nv, s.visibility_pass, r.resolution_x, r.resolution_y,
            r.resolution_percentage, r.pixel_aspect_x, r.pixel_aspect_y, cams, vol_key)


def _grid_summary(scene):
    """(lines, error) describing the grid the next run would use (memoised per scene state)."""
    try:
        key = _signature(scene)
    except (AttributeError, ReferenceError):
        key = None
    hit = _summary_memo.get("key")
    if key is not None and hit == key:
        return _summary_memo["value"]
    value = _compute_summary(scene)
    _summary_memo.update(key=key, value=value)
    return value


def _compute_summary(scene):
    s = scene.surfacenet
    cams = scene_reader.camera_objects(scene)
    try:
        if s.volume_mode == "FRUSTA":
            opts = reconstruct.options_from_scene(scene)
            read = scene_reader.read_cameras(scene, None)
            bbox, _name = reconstruct.volume_of(scene, opts, read)
        else:
            bbox = scene_reader.volume_bbox(scene_reader.find_volume(scene, s.volume_object))
    except SurfaceNetError as e:
        return [], str(e)
    e = est.estimate(bbox[3:] - bbox[:3], s.voxel_size, int(s.cube_size), s.nv)
    g = e.grid
    lines = [
        f"Grid {g[0]}×{g[1]}×{g[2]} = {est.format_count(e.voxels)} voxels",
        f"{est.format_count(e.cubes)} cubes, {len(cams)} cameras",
        # the visibility pass runs the network at most twice
        f"≤ {est.format_seconds(e.seconds * (2 if s.visibility_pass else 1))} on CPU, ~{est.format_bytes(e.bytes)}",
    ]
    if e.too_large:
        return lines, "Grid too large: use a larger voxel size"
    try:
        read = read if s.volume_mode == "FRUSTA" else scene_reader.read_cameras(scene, None)
    except SurfaceNetError:
        return lines, ""  # the Reconstruct button reports what is wrong with the cameras
    line, warning = footprint_note(read, (bbox[:3] + bbox[3:]) / 2, s.voxel_size)
    if line:
        lines.append(line)
    return lines, warning


class SURFACENET_PT_main(_SidebarPanel, bpy.types.Panel):
    bl_label = "SurfaceNet"

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        s = scene.surfacenet
        st = context.window_manager.surfacenet
        layout.use_property_split = True
        layout.use_property_decorate = False

        col = layout.column()
        col.prop(s, "volume_mode")
        if s.volume_mode == "OBJECT":
            col.prop(s, "volume_object", text="Object")
        col.prop(s, "voxel_size")
        col.row().prop(s, "cube_size", expand=True)
        col.prop(s, "use_selected_cameras")
        col.prop(s, "visibility_pass")
        col.prop(s, "backdrop_hull")
        col.prop(s, "verify")
        col.prop(s, "scene_up")
        lines, error = _grid_summary(scene)
        box = layout.box()
        bcol = box.column(align=True)
        for ln in lines:
            bcol.label(text=ln)
        if error:
            bcol.label(text=error, icon="ERROR")

        run = reconstruct.current_run()
        if run is not None:
            layout.progress(factor=st.progress, type="BAR", text=st.status or "Running…")
            layout.operator("surfacenet.cancel", icon="CANCEL")
        else:
            row = layout.row()
            row.scale_y = 1.4
            row.operator("surfacenet.reconstruct", icon="OUTLINER_OB_POINTCLOUD")
        if st.message:
            mbox = layout.box()
            for i, ln in enumerate(_wrap(st.message, 42)):
                mbox.label(text=ln, icon=("ERROR" if st.message_is_error else "INFO") if i == 0 else "BLANK1")
        layout.operator("surfacenet.import_dataset", icon="IMPORT")


class SURFACENET_PT_settings(_SidebarPanel, bpy.types.Panel):
    bl_label = "New Run Settings"
    bl_parent_id = "SURFACENET_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        s = context.scene.surfacenet
        _draw_params(layout, s, s.verify)
        layout.prop(s, "point_radius")
        layout.prop(s, "replace_previous")


def _draw_params(layout, s, verifies: bool) -> None:
    """The extraction's settings; Verification greyed unless `verifies` (the next run verifies, or
    the result's did)."""
    col = layout.column()
    col.prop(s, "use_adaptive")
    sub = col.column()
    sub.active = not s.use_adaptive
    sub.prop(s, "tau", slider=True)
    sub = col.column()
    sub.active = s.use_adaptive
    sub.prop(s, "beta")
    col.prop(s, "gamma", slider=True)
    sub = col.column()
    sub.active = verifies
    sub.prop(s, "verify_min", slider=True)
    sub.prop(s, "verify_share", slider=True)
    col.prop(s, "nv")
    col.prop(s, "subvoxel")


class SURFACENET_PT_result(_SidebarPanel, bpy.types.Panel):
    bl_label = "Result"
    bl_parent_id = "SURFACENET_PT_main"

    @classmethod
    def poll(cls, context):
        return result_object.is_result(context.active_object)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        obj = context.active_object
        s = obj.surfacenet
        layout.label(text=obj.name, icon="OUTLINER_OB_POINTCLOUD")
        _draw_params(layout, s, s.verified)
        cache = str(obj.get(result_object.CACHE_KEY, ""))
        if cache and not os.path.isfile(bpy.path.abspath(cache)):  # e.g. a /tmp cache after a reboot
            layout.label(text="Result cache gone: reconstruct again to tweak", icon="ERROR")
        if s.max_nv and s.nv > s.max_nv:
            layout.label(text=f"N_v is at most {s.max_nv} here", icon="ERROR")
        mod = result_object.points_modifier(obj)
        if mod is not None and mod.node_group is not None:
            ident = result_object.radius_identifier(mod.node_group)
            layout.prop(mod, f'["{ident}"]', text="Point Radius")
        if s.status:
            layout.label(text=s.status, icon="INFO")
        row = layout.row(align=True)
        row.operator("surfacenet.refresh", icon="FILE_REFRESH")
        row.operator("surfacenet.export_ply", icon="EXPORT")
        layout.prop(s, "use_mesh")
        if s.use_mesh:
            row = layout.row()
            row.alert = s.mesh_stale
            row.operator("surfacenet.update_mesh", icon="MESH_DATA")
            if s.mesh_status:
                layout.label(text=s.mesh_status, icon="ERROR" if s.mesh_stale else "INFO")


class SURFACENET_PT_evaluate(_SidebarPanel, bpy.types.Panel):
    bl_label = "Evaluate"
    bl_parent_id = "SURFACENET_PT_result"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        obj = context.active_object
        layout.prop(context.scene.surfacenet, "eval_reference")
        layout.operator("surfacenet.evaluate", icon="DRIVER_DISTANCE")
        ev = obj.get("surfacenet_eval")
        if ev:
            col = layout.column(align=True)
            for key, label in (("accuracy", "Accuracy"), ("completeness", "Completeness"), ("overall", "Overall")):
                if f"{key}_mean" in ev:
                    col.label(text=f"{label}: {ev[f'{key}_mean']:.4g} / {ev[f'{key}_median']:.4g} "
                                   f"({ev[f'{key}_mean_vox']:.2f} vox)")
            row = layout.row(align=True)
            row.operator("surfacenet.show_colors", text="Photo Colours").errors = False
            row.operator("surfacenet.show_colors", text="Error Colours").errors = True


class SURFACENET_PT_camera(_SidebarPanel, bpy.types.Panel):
    bl_label = "Active Camera"
    bl_parent_id = "SURFACENET_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "CAMERA"

    def draw(self, context):
        layout = self.layout
        obj = context.active_object
        layout.prop(obj, "surfacenet_image", text="Photo")
        img = scene_reader.reference_image(obj)
        if img is None:
            layout.label(text="No photo: add a background image", icon="ERROR")
        elif obj.surfacenet_image is None:
            layout.label(text=f"Background image: {img.name}", icon="IMAGE_DATA")
        if obj.data.type != "PERSP":
            layout.label(text="Not a perspective camera", icon="ERROR")


def _wrap(text: str, width: int) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width) or [""]


classes = (SURFACENET_PT_main, SURFACENET_PT_settings, SURFACENET_PT_result, SURFACENET_PT_evaluate,
           SURFACENET_PT_camera)
