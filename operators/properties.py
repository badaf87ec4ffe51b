"""Settings: the scene's (what the next run uses), each result's (the live sliders), and the
window manager's run state (progress; not saved in the file, not part of undo)."""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

from ..surfacenet_addon.job import UP_CHOICES
from . import live, result_object
from ..surfacenet_addon.run_config import ADAPTIVE_BETA, Params, RunConfig

# The defaults are the run configuration's (run_config.py), written once there.

_TAU = dict(name="τ", description="Probability threshold: voxels above it become points", default=Params.tau,
            min=0.01, max=0.99, soft_min=0.3, soft_max=0.95)
_GAMMA = dict(name="γ", description="Ray pooling: share of the views that must vote for a voxel (0 keeps all)",
              default=Params.gamma, min=0.0, max=1.0, subtype="FACTOR")
_BETA = dict(name="β", description="Adaptive threshold trade-off between completeness and thinness",
             default=ADAPTIVE_BETA, min=0.0, soft_max=20.0)
_ADAPTIVE = dict(name="Adaptive", description="Choose the threshold per cube (β) instead of a constant τ",
                 default=Params.beta is not None)
_NV = dict(name="N_v", description="View pairs fused per cube", default=Params.nv, min=1, soft_max=10)
_SUBVOXEL = dict(name="Sub-voxel Points",
                 description="Move each point to the probability-weighted centre of its 3×3×3 neighbourhood "
                             "(off: points at voxel centres, as in the paper)",
                 default=Params.subvoxel)
_VERIFY_MIN = dict(name="Verification",
                   description="Photo-consistency a textured point needs in the photos (zero-mean NCC) unless it "
                               "moved to a better depth; points no view sees are dropped at any value "
                               "(-1 keeps every seen point; a run without Verify in Photos ignores it)",
                   default=Params.verify_min, min=-1.0, max=1.0)
_VERIFY_SHARE = dict(name="Seen by", description="Share of the photos framing a point that must see it (not hidden "
                                                 "behind the reconstruction's own surface, facing them); a run "
                                                 "without Verify in Photos ignores it",
                     default=Params.verify_share, min=0.0, max=1.0, subtype="FACTOR")


def _volume_poll(self, obj):
    return obj.type in {"MESH", "EMPTY"}


def _reference_poll(self, obj):
    return obj.type == "MESH" and not result_object.is_result(obj)


class SurfaceNetSceneSettings(bpy.types.PropertyGroup):
    """What the next Reconstruct uses (scene.surfacenet)."""

    volume_mode: EnumProperty(
        name="Volume", description="What to reconstruct",
        items=[("OBJECT", "Object", "The bounds of a cube or empty (by default the object named 'Volume')"),
               ("FRUSTA", "Common View", "The region every camera sees (between its clip distances)")],
        default="OBJECT",
    )
    volume_object: PointerProperty(
        name="Volume", type=bpy.types.Object, poll=_volume_poll,
        description="Box to reconstruct (a cube or an empty); empty means the object named 'Volume'",
    )
    voxel_size: FloatProperty(
        name="Voxel Size", description="Edge of one voxel: the spacing of the points", default=0.02,
        min=1e-6, soft_min=0.0005, soft_max=0.5, precision=4, step=0.1, subtype="DISTANCE", unit="LENGTH",
    )
    cube_size: EnumProperty(
        name="Cube Size", description="Edge of the cubes the network sees, in voxels",
        items=[("32", "32", "32³ voxels per cube (faster, less context)"),
               ("64", "64", "64³ voxels per cube (8× the work per cube)")],
        default=str(RunConfig.cube_size),
    )
    use_selected_cameras: BoolProperty(
        name="Selected Cameras Only", description="Use only the selected cameras instead of every camera",
        default=False,
    )
    visibility_pass: BoolProperty(
        name="Visibility Pass",
        description="Run twice: the second run uses, for each cube, the views that see the first run's points "
                    "(much more complete, 1.4–1.7× the time; off for a quick look)",
        default=RunConfig.visibility_pass,
    )
    backdrop_hull: BoolProperty(
        name="Skip Plain Backdrop",
        description="Skip, before the network, the parts of the volume that some photo shows only as a dark, "
                    "one-colour or transparent backdrop (a turntable or studio shot, a render against the world "
                    "colour or with a transparent film); photos with none of these skip nothing",
        default=RunConfig.backdrop_hull,
    )
    verify: BoolProperty(
        name="Verify in Photos",
        description="Check every point in the photos at their full resolution: move it to its photo-consistent "
                    "depth where the evidence is strong, and drop what no photo sees or what fails Verification "
                    "(off: SurfaceNet's points alone)",
        default=RunConfig.verify,
    )
    scene_up: EnumProperty(
        name="Scene Up",
        description="The scene's up direction, which SurfaceNet (trained on scenes standing on a ground) takes "
                    "as its own up",
        items=[("auto", "Auto", "From the cameras' up directions (Z for upright photos of a Blender scene)")]
              + [(a, a.upper(), "") for a in UP_CHOICES],
        default=RunConfig.up,
    )
    replace_previous: BoolProperty(
        name="Replace Previous", description="Delete earlier SurfaceNet results when a new one is made",
        default=False,
    )
    point_radius: FloatProperty(
        name="Point Radius", description="Radius of the displayed points (0 means half the voxel size)",
        default=0.0, min=0.0, soft_max=0.1, precision=4, subtype="DISTANCE", unit="LENGTH",
    )
    tau: FloatProperty(**_TAU)
    gamma: FloatProperty(**_GAMMA)
    use_adaptive: BoolProperty(**_ADAPTIVE)
    beta: FloatProperty(**_BETA)
    nv: IntProperty(**_NV)
    subvoxel: BoolProperty(**_SUBVOXEL)
    verify_min: FloatProperty(**_VERIFY_MIN)
    verify_share: FloatProperty(**_VERIFY_SHARE)
    eval_reference: PointerProperty(
        name="Reference", type=bpy.types.Object, poll=_reference_poll,
        description="Mesh the result is compared with by Evaluate (accuracy and completeness)",
    )


def _upd(self, context):
    live.on_param_update(self, context)


def _upd_mesh(self, context):
    live.on_mesh_toggle(self, context)


class SurfaceNetResultSettings(bpy.types.PropertyGroup):
    """One result's post-processing parameters (object.surfacenet); changing one re-extracts."""

    tau: FloatProperty(update=_upd, **_TAU)
    gamma: FloatProperty(update=_upd, **_GAMMA)
    use_adaptive: BoolProperty(update=_upd, **_ADAPTIVE)
    beta: FloatProperty(update=_upd, **_BETA)
    nv: IntProperty(update=_upd, **_NV)
    subvoxel: BoolProperty(update=_upd, **_SUBVOXEL)
    verify_min: FloatProperty(update=_upd, **_VERIFY_MIN)
    verify_share: FloatProperty(update=_upd, **_VERIFY_SHARE)
    use_mesh: BoolProperty(
        name="Mesh", update=_upd_mesh, default=False,
        description="Also show the surface as a mesh, a second object beside the points: the iso-surface of the "
                    "fused probability at τ around the points, with the photos' colours",
    )
    mesh_object: PointerProperty(name="Mesh Object", type=bpy.types.Object)
    mesh_status: StringProperty(name="Mesh Status", default="")
    mesh_stale: BoolProperty(default=False, description="The mesh is older than the parameters (Update Mesh)")
    mesh_seconds: FloatProperty(default=0.0, description="How long the last mesh took to build")
    max_nv: IntProperty(name="Pairs in Cache", default=0, min=0)
    verified: BoolProperty(name="Verified", default=False,
                           description="The run checked its points in the photos (Verification applies)")
    point_count: IntProperty(name="Points", default=0, min=0)
    status: StringProperty(name="Status", default="")


class SurfaceNetRunState(bpy.types.PropertyGroup):
    """The running reconstruction, for the panel (window_manager.surfacenet)."""

    running: BoolProperty(default=False)
    progress: FloatProperty(name="Progress", default=0.0, min=0.0, max=1.0, subtype="FACTOR")
    status: StringProperty(default="")
    message: StringProperty(default="", description="How the last run ended")
    message_is_error: BoolProperty(default=False)
    backend_report: StringProperty(default="", description="Result of Check Backend")


classes = (SurfaceNetSceneSettings, SurfaceNetResultSettings, SurfaceNetRunState)


def register_properties() -> None:
    bpy.types.Scene.surfacenet = PointerProperty(type=SurfaceNetSceneSettings)
    bpy.types.Object.surfacenet = PointerProperty(type=SurfaceNetResultSettings)
    bpy.types.WindowManager.surfacenet = PointerProperty(type=SurfaceNetRunState)
    bpy.types.Object.surfacenet_image = PointerProperty(
        name="Reference Image", type=bpy.types.Image,
        description="Photo taken by this camera (instead of its first background image)",
    )


def unregister_properties() -> None:
    for owner, name in ((bpy.types.Object, "surfacenet_image"), (bpy.types.WindowManager, "surfacenet"),
                        (bpy.types.Object, "surfacenet"), (bpy.types.Scene, "surfacenet")):
        if hasattr(owner, name):
            delattr(owner, name)
