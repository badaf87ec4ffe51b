"""The result panel's Mesh option: a second object beside the points, built from the result
cache in Blender's Python, following the sliders while it is fast and by Update Mesh after."""
from importlib import import_module

import bpy
import numpy as np

from test_panels import _draw


def _sphere_cache(addon, path):
    """One 32³ cube holding a spherical probability band (p = exp(−d²/2)), coloured by height."""
    rc = import_module(addon.__name__ + ".surfacenet_addon.io.result_cache")
    s, m = 32, 3
    g = np.stack(np.meshgrid(*[np.arange(s)] * 3, indexing="ij"), -1).reshape(-1, 3)
    d = np.linalg.norm(g - 16.2, axis=1) - 9.0
    p = np.exp(-(d**2) / 2)
    keep = p > 0.1
    g, p = g[keep], p[keep]
    M = len(g)
    cache = rc.ResultCache(
        voxel_size=0.05, floor=0.1, origin=np.zeros(3), grid_shape=np.array([s] * 3), cube_size=s, cube_margin=m,
        cube_origins=np.zeros((1, 3), np.int32), cube_pairs=np.array([[[0, 1]]], np.int16),
        cube_pair_weights=np.ones((1, 1), np.float32), voxel_coords=g.astype(np.int32),
        voxel_cube=np.zeros(M, np.int32), voxel_core=((g >= m) & (g < s - m)).all(1),
        voxel_pair_probs=p[:, None].astype(np.float16), voxel_rays=np.full((M, 2), -1, np.int32),
        voxel_colors=np.where((g[:, 2] > 16)[:, None], [220, 20, 10], [10, 20, 220]).astype(np.uint8),
        camera_names=np.array(["a", "b"]),
    )
    rc.save_cache(cache, path)


def test_mesh_option_makes_a_mesh_object_that_follows_the_sliders(empty_scene, addon, tmp_path):
    live, ro = addon.operators.live, addon.operators.result_object
    Params = addon.surfacenet_addon.job.Params
    path = str(tmp_path / "sphere.npz")
    _sphere_cache(addon, path)
    params = Params(tau=0.7, gamma=0.0, nv=1)
    surf = live.extract(live.extractor(path), params)
    obj = ro.make_result_object(empty_scene, "sphere", surf.points, surf.colors, path)
    with live.suspended():
        obj.surfacenet.tau, obj.surfacenet.gamma, obj.surfacenet.nv = 0.7, 0.0, 1
    assert ro.mesh_object_of(obj) is None

    log = _draw(bpy.types.SURFACENET_PT_result, bpy.context)
    assert ("prop", "use_mesh") in log and ("operator", "surfacenet.update_mesh") not in log
    obj.surfacenet.use_mesh = True  # the panel's checkbox
    mobj = ro.mesh_object_of(obj)
    assert mobj is not None and mobj.type == "MESH" and mobj.name == "sphere Mesh"
    assert not ro.is_result(mobj) and mobj.users_collection[0] == obj.users_collection[0]
    assert len(mobj.data.polygons) > 1000 and all(len(p.vertices) == 3 for p in mobj.data.polygons[:50])
    assert "triangles" in obj.surfacenet.mesh_status
    # The triangles are the module's, in world units on the band's iso-surface.
    want = addon.surfacenet_addon.extraction.surface_mesh.surface_mesh(live.load_cache(path), params)
    verts, faces = ro.get_mesh(mobj.data)
    assert np.allclose(verts, want.vertices, atol=1e-5) and np.array_equal(faces, want.faces)
    r = np.linalg.norm(verts / 0.05 - 16.2, axis=1)
    assert np.all(np.abs(r - 9.0) < 1.0)
    # Vertex colours: red above the centre, blue below.
    rgba = np.empty(len(verts) * 4, np.float32)
    mobj.data.color_attributes[ro.COLOR_ATTRIBUTE].data.foreach_get("color_srgb", rgba)
    red = rgba.reshape(-1, 4)[:, 0] > 0.5
    assert np.all(red[verts[:, 2] / 0.05 > 18]) and not np.any(red[verts[:, 2] / 0.05 < 14])
    log = _draw(bpy.types.SURFACENET_PT_result, bpy.context)
    assert ("operator", "surfacenet.update_mesh") in log

    # Fast enough (the limit raised: a loaded test machine must not decide): τ moves the mesh
    # with the points.
    saved = live.LIVE_MESH_SECONDS
    live.LIVE_MESH_SECONDS = 1e9
    try:
        obj.surfacenet.tau = 0.5
    finally:
        live.LIVE_MESH_SECONDS = saved
    assert not obj.surfacenet.mesh_stale, (obj.surfacenet.mesh_seconds, obj.surfacenet.mesh_status)
    wider = ro.get_mesh(mobj.data)[0]
    assert np.abs(np.linalg.norm(wider / 0.05 - 16.2, axis=1) - 9.0).max() > np.abs(r - 9.0).max() + 0.1
    # A mesh slower than the live limit waits for Update Mesh.
    try:
        live.LIVE_MESH_SECONDS = 0.0
        obj.surfacenet.tau = 0.8
        assert obj.surfacenet.mesh_stale and "Update Mesh" in obj.surfacenet.mesh_status
        assert np.array_equal(ro.get_mesh(mobj.data)[0], wider)
        assert bpy.ops.surfacenet.update_mesh() == {"FINISHED"}
        assert not obj.surfacenet.mesh_stale
        assert np.abs(np.linalg.norm(ro.get_mesh(mobj.data)[0] / 0.05 - 16.2, axis=1) - 9.0).max() < 0.9
    finally:
        live.LIVE_MESH_SECONDS = saved

    # Off removes the mesh object; removing the results removes it too.
    obj.surfacenet.use_mesh = False
    assert ro.mesh_object_of(obj) is None and "sphere Mesh" not in bpy.data.objects
    obj.surfacenet.use_mesh = True
    assert "sphere Mesh" in bpy.data.objects
    ro.remove_results(empty_scene)
    assert "sphere Mesh" not in bpy.data.objects
