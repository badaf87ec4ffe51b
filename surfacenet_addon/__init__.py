"""SurfaceNet backend: learned multi-view stereo (Ji et al., ICCV 2017).

Folders follow the method's stages: geometry/ (cameras, the voxel grid), io/ (images,
datasets, PLY, the result cache), view_selection/ (which view pairs see a cube), network/
(colored voxel cubes, SurfaceNet, inference), extraction/ (fusion, ray pooling, adaptive
threshold, points and mesh), training/; at the top, the run (pipeline, job, worker, the
worker client, CLI).

This package never imports bpy. The modules Blender's Python uses (geometry, job, io,
extraction, the worker client) need only numpy; the network and the pipeline need torch and
run in the backend's own interpreter (see worker.py).
"""

__version__ = "0.1.0"
