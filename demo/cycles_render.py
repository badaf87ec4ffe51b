"""Cycles settings and camera aiming shared by the scripts that render with Blender: the demo
scene (demo/make_scene.py), the validation scenes (benchmarks/cycles_scenes.py) and the
pictures of reconstructions (benchmarks/render_points.py). Needs only bpy.
"""
from __future__ import annotations

from mathutils import Vector


def look_at(obj, target) -> None:
    """Turn a camera (or light) so that its −Z axis points at target, +Y up."""
    direction = Vector(target) - obj.location
    obj.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()


def cycles_settings(scene, width: int, height: int, samples: int, threads: int, bounces: int,
                    transparent: bool = False) -> None:
    """Cycles on the CPU with a fixed sample count (no denoising, no adaptive sampling, so a
    render is reproducible), a fixed thread count, PNG output (RGBA when transparent, else
    RGB, 8 bits) and the Standard view transform: the colours are the scene's, as a camera
    with a plain response would record them."""
    r = scene.render
    r.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = False
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.max_bounces = bounces
    r.resolution_x, r.resolution_y, r.resolution_percentage = width, height, 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    r.threads_mode = "FIXED"
    r.threads = max(1, threads)
    r.film_transparent = transparent
    r.image_settings.file_format = "PNG"
    r.image_settings.color_mode = "RGBA" if transparent else "RGB"
    r.image_settings.color_depth = "8"
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
