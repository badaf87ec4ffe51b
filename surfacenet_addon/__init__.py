"""SurfaceNet backend: learned multi-view stereo (Ji et al., ICCV 2017).

This package never imports bpy. The modules Blender's Python uses (camera, job,
post-processing, result cache, PLY) need only numpy; the network and the pipeline need torch
and run in the backend's own interpreter (see worker.py).
"""

__version__ = "0.1.0"
