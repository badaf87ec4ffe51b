"""The Blender layer: operators, settings and preferences that translate between Blender's
data and the backend package (surfacenet_addon). No maths lives here."""
import bpy

from ..surfacenet_addon import worker_client
from . import evaluate, export, import_dataset, live, preferences, properties, reconstruct, result_object, scene_reader

classes = (
    *properties.classes,
    *preferences.classes,
    *reconstruct.classes,
    *export.classes,
    *evaluate.classes,
    *import_dataset.classes,
    *live.classes,
)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def _menu_import(self, context):
    self.layout.operator(import_dataset.SURFACENET_OT_import_dataset.bl_idname, text="SurfaceNet Dataset (cameras)")


def register():
    _register_classes()
    properties.register_properties()
    bpy.types.TOPBAR_MT_file_import.append(_menu_import)


def unregister():
    worker_client.kill_all()
    live.forget()
    bpy.types.TOPBAR_MT_file_import.remove(_menu_import)
    properties.unregister_properties()
    _unregister_classes()
