"""Export the selected result's points (as they are shown, after live tweaks) to PLY."""
from __future__ import annotations

import os

import bpy
from bpy.props import StringProperty
from bpy_extras.io_utils import ExportHelper

from . import result_object


def export_ply(obj, path: str) -> int:
    """Write obj's points and colours (world coordinates) to a binary PLY; returns the count."""
    from ..surfacenet_addon.io.ply import write_ply

    import numpy as np

    pts, cols = result_object.get_points(obj.data)
    M = np.array(obj.matrix_world, dtype=np.float64)
    pts = pts @ M[:3, :3].T + M[:3, 3]
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    write_ply(path, pts, cols)
    return len(pts)


class SURFACENET_OT_export_ply(bpy.types.Operator, ExportHelper):
    """Save the selected SurfaceNet result's coloured points as a PLY file"""

    bl_idname = "surfacenet.export_ply"
    bl_label = "Export PLY"
    filename_ext = ".ply"
    filter_glob: StringProperty(default="*.ply", options={"HIDDEN"})

    @classmethod
    def poll(cls, context):
        return result_object.is_result(context.active_object)

    def invoke(self, context, event):
        if not self.filepath:
            base = bpy.path.abspath("//") if bpy.data.filepath else os.path.expanduser("~")
            self.filepath = os.path.join(base, bpy.path.clean_name(context.active_object.name) + ".ply")
        return ExportHelper.invoke(self, context, event)

    def execute(self, context):
        obj = context.active_object
        path = bpy.path.abspath(self.filepath)
        try:
            n = export_ply(obj, path)
        except OSError as e:
            self.report({"ERROR"}, f"Cannot write {path}: {e.strerror or e}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Wrote {n:,} points to {path}")
        return {"FINISHED"}


classes = (SURFACENET_OT_export_ply,)
