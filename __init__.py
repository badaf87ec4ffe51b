"""SurfaceNet for Blender: dense coloured points from photos with known cameras.

The extension's root (loaded as bl_ext.<repo>.surfacenet). `operators/` and `panels/` are
the Blender layer; `surfacenet_addon/` is the backend package: Blender's Python imports only
its numpy modules, the network runs in a separate Python (`surfacenet_addon.worker`).
"""
from . import operators, panels


def register():
    operators.register()
    panels.register()


def unregister():
    panels.unregister()
    operators.unregister()
