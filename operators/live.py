"""Live tweaking: τ, γ, β (adaptive), N_v and Verification re-extract a result's points from its cache.

No network and no subprocess: the cache holds every candidate voxel with its per-pair
probabilities, and `surface_extraction` (numpy only) turns it into points in Blender's own
Python. Extractors on the last few caches are memoised (keyed by path, size and mtime) so
dragging a slider only redoes what that parameter changes.

With the result's Mesh option on, the mesh (`surface_mesh`, from the same Extractor) follows
the sliders too while its last build took at most LIVE_MESH_SECONDS; a larger mesh is marked
out of date instead and rebuilt by Update Mesh.
"""
from __future__ import annotations

import os
import time
from collections import OrderedDict

import bpy

from ..surfacenet_addon.errors import InputError, SurfaceNetError
from ..surfacenet_addon.job import Params
from . import result_object

#: How many caches stay in memory.
MEMO_SIZE = 2
_memo: "OrderedDict[str, tuple[tuple, object]]" = OrderedDict()
#: A mesh that took longer than this to build is no longer rebuilt on every slider move.
LIVE_MESH_SECONDS = 0.25
_builders: dict = {}  # id of an Extractor -> its MeshBuilder


def extractor(path: str):
    """A surface_extraction.Extractor on the cache at path, from memory when the file has
    not changed (it keeps fused probabilities and votes between slider moves).

    InputError with a readable message when the file is gone or unreadable.
    """
    from ..surfacenet_addon.io.result_cache import load_cache as _load
    from ..surfacenet_addon.extraction.surface_extraction import Extractor

    if not path:
        raise InputError("This object has no result cache: reconstruct again")
    try:
        st = os.stat(path)
    except OSError:
        _memo.pop(path, None)
        raise InputError(f"The result cache is gone ({path}): reconstruct again to tweak this result") from None
    key = (st.st_size, st.st_mtime_ns)
    hit = _memo.get(path)
    if hit is not None and hit[0] == key:
        _memo.move_to_end(path)
        return hit[1]
    ex = Extractor(_load(path))
    _memo[path] = (key, ex)
    _memo.move_to_end(path)
    while len(_memo) > MEMO_SIZE:
        _memo.popitem(last=False)
    return ex


def load_cache(path: str):
    """The ResultCache at path (memoised with its extractor)."""
    return extractor(path).cache


def forget(path: str | None = None) -> None:
    """Drop one memoised cache (or all)."""
    if path is None:
        _memo.clear()
    else:
        _memo.pop(path, None)
    live = {id(ex) for _key, ex in _memo.values()}
    for k in [k for k in _builders if k not in live]:
        del _builders[k]


def mesh_builder(ex):
    """The surface_mesh.MeshBuilder of an Extractor (one per memoised cache)."""
    from ..surfacenet_addon.extraction.surface_mesh import MeshBuilder

    b = _builders.get(id(ex))
    if b is None or b.extractor is not ex:
        live = {id(e) for _key, e in _memo.values()}
        for k in [k for k in _builders if k not in live]:
            del _builders[k]
        b = _builders[id(ex)] = MeshBuilder(ex)
    return b


def params_of(settings) -> Params:
    """The Params a result's (or the scene's) settings stand for."""
    return Params(
        tau=float(settings.tau),
        gamma=float(settings.gamma),
        beta=float(settings.beta) if settings.use_adaptive else None,
        nv=int(settings.nv),
        subvoxel=bool(settings.subvoxel),
        verify_min=float(settings.verify_min),
        verify_share=float(settings.verify_share),
    )


def extract(ex, params: Params):
    """SurfacePoints of an Extractor for params."""
    params.validate()
    return ex.extract(params)


def refresh(obj) -> int:
    """Rebuild a result object's points from its cache with its current settings.

    Returns the point count; raises SurfaceNetError (cache gone, bad parameters) leaving the
    object as it was.
    """
    if not result_object.is_result(obj):
        raise InputError(f"'{obj.name}' is not a SurfaceNet result")
    settings = obj.surfacenet
    ex = extractor(obj[result_object.CACHE_KEY])
    cache = ex.cache
    params = params_of(settings)
    if params.nv > cache.n_pairs:
        raise InputError(f"N_v is at most {cache.n_pairs} for this result (the pairs its cache holds)")
    t0 = time.perf_counter()
    surf = extract(ex, params)
    result_object.set_points(obj.data, surf.points, surf.colors)
    result_object.show_errors(obj, False)  # other points: an earlier Evaluate no longer applies
    n = len(surf.points)
    settings.point_count = n
    settings.max_nv = cache.n_pairs
    settings.verified = getattr(cache, "verified", False)
    settings.status = f"{n:,} points ({(time.perf_counter() - t0) * 1000:.0f} ms)"
    return n


def refresh_mesh(obj):
    """Build a result's mesh object (made beside the points if it has none) from its cache with
    its current settings; returns the SurfaceMesh. SurfaceNetError leaves the mesh as it was."""
    if not result_object.is_result(obj):
        raise InputError(f"'{obj.name}' is not a SurfaceNet result")
    settings = obj.surfacenet
    ex = extractor(obj[result_object.CACHE_KEY])
    params = params_of(settings)
    if params.nv > ex.cache.n_pairs:
        raise InputError(f"N_v is at most {ex.cache.n_pairs} for this result (the pairs its cache holds)")
    params.validate()
    t0 = time.perf_counter()
    mesh = mesh_builder(ex).build(params)
    mobj = result_object.ensure_mesh_object(obj)
    result_object.set_mesh(mobj.data, mesh.vertices, mesh.faces, mesh.colors)
    dt = time.perf_counter() - t0
    settings.mesh_seconds = dt
    settings.mesh_stale = False
    settings.mesh_status = f"{len(mesh):,} triangles ({dt * 1000:.0f} ms)"
    return mesh


def _follow_mesh(obj) -> None:
    """After the points changed: rebuild the mesh when that is fast, else mark it out of date."""
    settings = obj.surfacenet
    if not settings.use_mesh:
        return
    if settings.mesh_seconds <= LIVE_MESH_SECONDS and result_object.mesh_object_of(obj) is not None:
        refresh_mesh(obj)
    else:
        settings.mesh_stale = True
        settings.mesh_status = "Mesh out of date: Update Mesh"


def on_mesh_toggle(settings, context) -> None:
    """Update callback of the Mesh option: build the mesh object, or remove it."""
    obj = settings.id_data
    if _suspended or not result_object.is_result(obj):
        return
    if not settings.use_mesh:
        result_object.remove_mesh_object(obj)
        settings.mesh_status = ""
        settings.mesh_stale = False
        return
    try:
        refresh_mesh(obj)
    except SurfaceNetError as e:
        settings.mesh_status = str(e)
        print(f"SurfaceNet: {obj.name}: {e}")


_suspended = False


class suspended:
    """Within `with suspended():`, setting result parameters does not re-extract."""

    def __enter__(self):
        global _suspended
        self._prev, _suspended = _suspended, True

    def __exit__(self, *exc):
        global _suspended
        _suspended = self._prev


def on_param_update(settings, context) -> None:
    """Update callback of the result settings: re-extract, or say why not in status."""
    obj = settings.id_data
    if _suspended or not result_object.is_result(obj):
        return
    try:
        refresh(obj)
        _follow_mesh(obj)
    except SurfaceNetError as e:
        settings.status = str(e)
        print(f"SurfaceNet: {obj.name}: {e}")


class SURFACENET_OT_update_mesh(bpy.types.Operator):
    """Rebuild the active result's mesh from its cache with its current settings"""

    bl_idname = "surfacenet.update_mesh"
    bl_label = "Update Mesh"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return result_object.is_result(context.active_object)

    def execute(self, context):
        obj = context.active_object
        try:
            mesh = refresh_mesh(obj)
        except SurfaceNetError as e:
            obj.surfacenet.mesh_status = str(e)
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        if not obj.surfacenet.use_mesh:
            with suspended():  # the mesh is built already
                obj.surfacenet.use_mesh = True
        self.report({"INFO"}, f"{len(mesh):,} triangles")
        return {"FINISHED"}


classes = (SURFACENET_OT_update_mesh,)
