"""The verification stage: SurfaceNet's points checked and moved in the photos themselves.

The network's points are recall-rich but imprecise (a thickened shell between the surface and
the cameras, some floaters, near points off by most of a voxel). Each point is tested in the
photos at their own resolution: which views see it (frame, facing, a z-buffer of the points
themselves), how well normal-oriented patches agree across those views (zero-mean NCC), and
its depth along its reference view's ray is searched for the best agreement.

    settings.py     VerificationSettings: the stage's parameters, one frozen dataclass
    views.py        the cameras and grey photos as tensors; projection and sampling
    normals.py      per-point normals by PCA of voxel neighbours, oriented to the views
    visibility.py   frame, facing and z-buffer occlusion tests: (N, V) masks
    photometric.py  reference and source views, tangent-plane patches, NCC, texture
    refine.py       the depth search along the reference ray, parabolic sub-step
    verify.py       verify_points: the stage from points, cameras and photos

torch (the backend only); the subpackage's __init__ imports nothing.
"""
