"""Reconstruct: scene → job folder → worker subprocess → point object.

The plain functions (prepare_job, start_run, finish_run) do the work; the modal operator
drives them from a timer so the UI stays responsive, and batch_reconstruct.py (and the
operator's execute, for scripts and background mode) drives them with a blocking loop,
since timers never fire while a script holds Blender's main thread.

Each run gets a fresh job folder (a unique name under the cache folder), so two runs, in
one Blender or in two, never share files. Nothing in the scene changes until the result
object is made; every check that can fail runs before the worker starts.
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field

import bpy

from ..surfacenet_addon.errors import Cancelled, InputError, ResourceError, SurfaceNetError
from ..surfacenet_addon.job import Job
from ..surfacenet_addon import run_estimate as est
from . import live, result_object, scene_reader
from ..surfacenet_addon import worker_client
from .preferences import BackendConfig, backend_config
from ..surfacenet_addon.run_config import RunConfig
from ..surfacenet_addon.io.ply import read_ply


@dataclass
class SceneRun:
    """What one Reconstruct reads from the scene (the volume, the cameras, the result's
    display) and the RunConfig the worker runs with; from the scene's settings, or batch
    mode's options."""

    voxel_size: float
    config: RunConfig = field(default_factory=RunConfig)
    """The run's settings (run_config.py): τ, γ, β, N_v, cube size, visibility pass, up...;
    prepare_job adds the preferences' device and weights."""
    volume: object = None
    """The volume object (None: the scene's object named volume_name)."""
    volume_name: str = scene_reader.DEFAULT_VOLUME_NAME
    use_frusta: bool = False
    """Reconstruct the region every camera sees instead of a volume object."""
    selected_only: bool = False
    replace: bool = False
    radius: float = 0.0
    """Displayed point radius (0: half the voxel size)."""


def options_from_scene(scene) -> SceneRun:
    s = scene.surfacenet
    config = RunConfig(params=live.params_of(s), cube_size=int(s.cube_size), visibility_pass=bool(s.visibility_pass),
                       backdrop_hull=bool(s.backdrop_hull), verify=bool(s.verify), up=str(s.scene_up))
    return SceneRun(
        voxel_size=float(s.voxel_size), config=config,
        volume=s.volume_object, use_frusta=s.volume_mode == "FRUSTA", selected_only=bool(s.use_selected_cameras),
        replace=bool(s.replace_previous), radius=float(s.point_radius),
    )


@dataclass
class PreparedRun:
    """A job written to its folder, ready for the worker."""

    job: Job
    job_dir: str
    run_name: str
    scene_name: str
    options: SceneRun
    warnings: list = field(default_factory=list)


def check_backend_python(python: str) -> None:
    """InputError unless python runs and finds torch, numpy and cv2 (no imports: fast)."""
    fix = "set a Python with torch, numpy and opencv in the SurfaceNet add-on preferences (Check Backend)"
    if not python:
        raise InputError(f"No backend Python: {fix}")
    if not os.path.isfile(python):
        raise InputError(f"Backend Python not found: {python}; {fix}")
    missing = worker_client.quick_missing_modules(python)
    if missing is None:
        raise InputError(f"Backend Python {python} does not run; {fix}")
    if missing:
        names = ", ".join(missing)
        raise InputError(f"Backend Python {python} has no {names}; {fix}")


def run_name_for(scene) -> str:
    return result_object.unique_object_name(f"SurfaceNet_{time.strftime('%H%M%S')}")


def check_scene(scene, options: SceneRun, selected=None):
    """All checks on the scene, writing nothing.

    Returns (cameras, bbox, volume name, estimate, names of the cameras that miss the volume).
    """
    if not options.voxel_size > 0:
        raise InputError(f"The voxel size must be positive, got {options.voxel_size}")
    options.config.validate()
    cams = scene_reader.read_cameras(scene, None, options.selected_only, selected)
    bbox, vol_name = volume_of(scene, options, cams, selected)
    e = est.estimate(bbox[3:] - bbox[:3], options.voxel_size, options.config.cube_size, options.config.params.nv)
    if e.too_large:
        g = e.grid
        raise ResourceError(
            f"The grid is too large: {g[0]}×{g[1]}×{g[2]} = {est.format_count(e.voxels)} voxels "
            f"(at most {est.format_count(est.MAX_VOXELS)}); use a larger voxel size or a smaller volume"
        )
    unseen = scene_reader.check_volume_seen(bbox, cams, vol_name)
    return cams, bbox, vol_name, e, unseen


def volume_of(scene, options: SceneRun, cams, selected=None):
    """(bbox (6,), name) of what to reconstruct: the volume object, or the cameras' common view."""
    if options.use_frusta:
        objs = {o.name: o for o in scene_reader.camera_objects(scene, options.selected_only, selected)}
        clips = [(objs[c.name].data.clip_start, objs[c.name].data.clip_end) for c in cams]
        return scene_reader.frusta_bbox(cams, clips), "the cameras' common view"
    vol = scene_reader.find_volume(scene, options.volume, options.volume_name)
    return scene_reader.volume_bbox(vol), vol.name


def prepare_job(scene, options: SceneRun, config: BackendConfig, selected=None) -> PreparedRun:
    """Check everything, then write JOB_DIR/job.json under a new folder in the cache folder.

    Raises SurfaceNetError with a readable message; nothing is left behind then.
    """
    cams, bbox, vol_name, e, unseen = check_scene(scene, options, selected)
    check_backend_python(config.python)
    warnings = []
    if unseen:
        more = f" and {len(unseen) - 5} more" if len(unseen) > 5 else ""
        warnings.append(f"{len(unseen)} camera(s) do not see the volume and are left out: "
                        f"{', '.join(unseen[:5])}{more}")
    run_name = run_name_for(scene)
    cache_dir = config.resolved_cache_dir()
    try:
        os.makedirs(cache_dir, exist_ok=True)
        job_dir = tempfile.mkdtemp(prefix=f"{run_name}_{time.strftime('%Y%m%d')}_", dir=cache_dir)
    except OSError as err:
        raise InputError(f"Cannot create a job folder in {cache_dir}: {err.strerror or err}") from None
    try:
        cameras = scene_reader.read_cameras(scene, job_dir, options.selected_only, selected)
        cameras = [c for c in cameras if c.name not in set(unseen)]
        job = Job(cameras=cameras, bbox=bbox, voxel_size=options.voxel_size, base_dir=job_dir,
                  config=options.config.replaced(device=config.device, weights=config.weights))
        job.save(os.path.join(job_dir, "job.json"))
        with open(os.path.join(job_dir, "blender.json"), "w") as f:
            json.dump({"run": run_name, "scene": scene.name, "blend": bpy.data.filepath, "volume": vol_name,
                       "estimate": {"grid": list(e.grid), "cubes": e.cubes, "seconds": e.seconds}}, f, indent=1)
    except BaseException:
        shutil.rmtree(job_dir, ignore_errors=True)
        raise
    return PreparedRun(job, job_dir, run_name, scene.name, options, warnings)


def start_run(prepared: PreparedRun, config: BackendConfig) -> worker_client.WorkerRun:
    run = worker_client.WorkerRun(config.python, prepared.job_dir)
    try:
        run.start()
    except OSError as e:
        raise InputError(str(e)) from None
    return run


def finish_run(scene, prepared: PreparedRun, outcome: worker_client.Outcome, view_layer=None):
    """Turn a finished run into a point object; SurfaceNetError (or Cancelled) otherwise."""
    if outcome.status == "cancelled":
        shutil.rmtree(prepared.job_dir, ignore_errors=True)  # nothing in it is of use
        raise Cancelled("Reconstruction cancelled")
    if outcome.status != "done":
        raise SurfaceNetError(outcome.message)
    cache_path = outcome.done.get("cache") or prepared.job.output_path("cache")
    if not os.path.isabs(cache_path):
        cache_path = os.path.join(prepared.job_dir, cache_path)
    ex = live.extractor(cache_path)
    cache = ex.cache
    params = prepared.options.config.params
    if params.nv > cache.n_pairs:
        params = dataclasses.replace(params, nv=cache.n_pairs)
    surf = worker_points(prepared, outcome, params) or live.extract(ex, params)
    radius = prepared.options.radius or prepared.job.voxel_size / 2
    obj = result_object.make_result_object(
        scene, prepared.run_name, surf.points, surf.colors, cache_path, prepared.job_dir, radius=radius,
        replace=prepared.options.replace, view_layer=view_layer,
    )
    if outcome.done.get("ply"):
        obj["surfacenet_ply"] = str(outcome.done["ply"])
    obj["surfacenet_voxel_size"] = prepared.job.voxel_size
    with live.suspended():
        s = obj.surfacenet
        s.tau, s.gamma, s.nv = params.tau, params.gamma, params.nv
        s.subvoxel, s.verify_min, s.verify_share = params.subvoxel, params.verify_min, params.verify_share
        s.use_adaptive = params.beta is not None
        if params.beta is not None:
            s.beta = params.beta
        s.max_nv = cache.n_pairs
        s.verified = getattr(cache, "verified", False)
        s.point_count = len(surf.points)
        s.status = f"{len(surf.points):,} points"
    return obj


@dataclass
class _Points:
    points: object
    colors: object


def worker_points(prepared: PreparedRun, outcome: worker_client.Outcome, params):
    """The points the worker wrote (its PLY) when it extracted them with these very
    parameters (the job's, as its report confirms), so that a run extracts once for the
    PLY and not again here: the same points, since the result object keeps float32
    coordinates, which the PLY holds. None (extract here) otherwise."""
    if params != prepared.job.params:
        return None
    try:
        with open(outcome.done["report"]) as f:
            ran = json.load(f)["params"]
        if (ran["tau"], ran["gamma"], ran["beta"], ran["nv"], ran["subvoxel"], ran["verify_min"],
                ran["verify_share"]) != (params.tau, params.gamma, params.beta, params.nv, params.subvoxel,
                                         params.verify_min, params.verify_share):
            return None
        points, colors, _normals = read_ply(outcome.done["ply"])
    except (KeyError, TypeError, ValueError, OSError, SurfaceNetError):
        return None  # an older or a stand-in worker: extract here
    if colors is None or len(points) != outcome.done.get("points"):
        return None
    return _Points(points, colors)


def run_blocking(scene, options: SceneRun, config: BackendConfig, selected=None, on_event=None,
                 view_layer=None):
    """prepare → start → wait → finish, in one call (batch mode, scripts, background).

    on_event(run, event) sees each worker event. Ctrl+C cancels the worker.
    """
    prepared = prepare_job(scene, options, config, selected)
    run = start_run(prepared, config)
    try:
        outcome = run.wait(on_event)
    except KeyboardInterrupt:
        run.cancel()
        outcome = run.wait(on_event)
    finally:
        if not run.finished:
            run.kill_now()
    return finish_run(scene, prepared, outcome, view_layer), prepared, outcome


# --------------------------------------------------------------------------- operators

#: The run the modal operator drives (one at a time per Blender).
_current: dict = {"run": None, "operator": None}


def current_run() -> worker_client.WorkerRun | None:
    run = _current["run"]
    return run if run is not None and not run.finished else None


def _redraw(context) -> None:
    wm = context.window_manager
    for win in wm.windows:
        for area in win.screen.areas:
            if area.type in {"VIEW_3D", "PROPERTIES"}:
                area.tag_redraw()


class ProgressPrinter:
    """on_event for blocking runs: progress on stderr (one updating line on a terminal, a
    line per stage change or every few seconds otherwise), logs and warnings as lines."""

    def __init__(self, stream=None, every_s: float = 5.0, quiet: bool = False):
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every_s = every_s
        self.quiet = quiet
        self._last = (None, 0.0)
        self._open_line = False

    def _line(self, text: str) -> None:
        if self._open_line:
            self.stream.write("\n")
            self._open_line = False
        self.stream.write(text + "\n")
        self.stream.flush()

    def __call__(self, run: worker_client.WorkerRun, ev: dict) -> None:
        kind = ev.get("event")
        if kind == "progress" and not self.quiet:
            text = f"SurfaceNet: {run.fraction * 100:5.1f}%  {run.status_text()}"
            if self.tty:
                self.stream.write("\r" + text.ljust(78))
                self.stream.flush()
                self._open_line = True
            else:
                now = time.monotonic()
                if run.stage != self._last[0] or now - self._last[1] >= self.every_s:
                    self._last = (run.stage, now)
                    self._line(text)
        elif kind == "log" and not self.quiet:
            self._line(f"SurfaceNet: {ev.get('message', '')}")
        elif kind == "warning":
            self._line(f"SurfaceNet warning: {ev.get('message', '')}")
        elif kind == "_exit" and self._open_line:
            self.stream.write("\n")
            self._open_line = False


class SURFACENET_OT_reconstruct(bpy.types.Operator):
    """Reconstruct the volume from the cameras' photos with SurfaceNet (in a background process)"""

    bl_idname = "surfacenet.reconstruct"
    bl_label = "Reconstruct"
    bl_options = {"UNDO"}

    @classmethod
    def poll(cls, context):
        return context.scene is not None and current_run() is None

    def _state(self, context):
        return context.window_manager.surfacenet

    def _message(self, context, text: str, error: bool) -> None:
        st = self._state(context)
        st.message, st.message_is_error = text, error

    def _stop(self, context, e: SurfaceNetError) -> set:
        """Show why the run stopped in the panel and the status bar; a cancel is a warning."""
        error = not isinstance(e, Cancelled)
        self._message(context, str(e), error)
        self.report({"ERROR" if error else "WARNING"}, str(e))
        return {"CANCELLED"}

    def execute(self, context):
        """Blocking: for scripts and background mode (no timers there)."""
        scene = context.scene
        try:
            obj, prepared, outcome = run_blocking(scene, options_from_scene(scene), backend_config(context),
                                                  context.selected_objects, ProgressPrinter(), context.view_layer)
        except SurfaceNetError as e:  # Cancelled included
            return self._stop(context, e)
        for w in outcome.warnings + prepared.warnings:
            self.report({"WARNING"}, w)
        text = f"{obj.name}: {obj.surfacenet.point_count:,} points"
        self._message(context, text, False)
        self.report({"INFO"}, text)
        return {"FINISHED"}

    def invoke(self, context, event):
        if context.window is None:  # background mode, scripts: no timers, run blocking
            return self.execute(context)
        scene = context.scene
        config = backend_config(context)
        try:
            self.prepared = prepare_job(scene, options_from_scene(scene), config, context.selected_objects)
            self.run = start_run(self.prepared, config)
        except SurfaceNetError as e:
            return self._stop(context, e)
        for w in self.prepared.warnings:
            self.report({"WARNING"}, w)
        _current["run"] = self.run
        st = self._state(context)
        st.running, st.progress, st.status, st.message = True, 0.0, "Starting the backend…", ""
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.progress_begin(0, 1000)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC" and event.value == "PRESS":
            self.run.cancel()
            self._tick(context)
            return {"RUNNING_MODAL"}
        if event.type == "TIMER":
            self._tick(context)
            if self.run.finished:
                return self._finish(context)
        return {"PASS_THROUGH"}

    def _tick(self, context) -> None:
        run = self.run
        for ev in run.poll():
            if ev.get("event") == "warning":
                self.report({"WARNING"}, str(ev.get("message", "")))
        st = self._state(context)
        st.progress = run.fraction
        st.status = run.status_text()
        context.window_manager.progress_update(int(run.fraction * 1000))
        if context.workspace is not None:
            context.workspace.status_text_set(
                f"SurfaceNet: {run.fraction * 100:.0f}% {st.status}  (Esc to cancel)")
        _redraw(context)

    def _cleanup(self, context) -> None:
        wm = context.window_manager
        if getattr(self, "_timer", None) is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        st = self._state(context)
        st.running, st.status = False, ""
        _current["run"] = None
        _redraw(context)

    def _finish(self, context):
        self._cleanup(context)
        outcome = self.run.outcome()
        scene = bpy.data.scenes.get(self.prepared.scene_name)
        try:
            if scene is None:
                raise InputError(f"The scene '{self.prepared.scene_name}' is gone; the result stays in "
                                 f"{self.prepared.job_dir}")
            layer = context.view_layer if context.scene == scene else None
            obj = finish_run(scene, self.prepared, outcome, layer)
        except SurfaceNetError as e:  # Cancelled included
            return self._stop(context, e)
        for w in outcome.warnings:
            self.report({"WARNING"}, w)
        text = f"{obj.name}: {obj.surfacenet.point_count:,} points"
        self._message(context, text, False)
        self.report({"INFO"}, text)
        return {"FINISHED"}

    def cancel(self, context):
        """Blender ends the operator (file loaded, window closed): stop the worker now."""
        run = getattr(self, "run", None)
        if run is not None:
            run.kill_now()
        self._cleanup(context)


class SURFACENET_OT_cancel(bpy.types.Operator):
    """Stop the running reconstruction"""

    bl_idname = "surfacenet.cancel"
    bl_label = "Cancel"

    @classmethod
    def poll(cls, context):
        return current_run() is not None

    def execute(self, context):
        run = current_run()
        if run is not None:
            run.cancel()
            context.window_manager.surfacenet.status = "Cancelling…"
        return {"FINISHED"}


class SURFACENET_OT_refresh(bpy.types.Operator):
    """Rebuild the selected result's points from its cache"""

    bl_idname = "surfacenet.refresh"
    bl_label = "Refresh Points"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return result_object.is_result(context.active_object)

    def execute(self, context):
        obj = context.active_object
        try:
            n = live.refresh(obj)
        except SurfaceNetError as e:
            obj.surfacenet.status = str(e)
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"{obj.name}: {n:,} points")
        return {"FINISHED"}


classes = (SURFACENET_OT_reconstruct, SURFACENET_OT_cancel, SURFACENET_OT_refresh)
