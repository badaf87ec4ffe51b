"""Reconstruct a .blend's scene without the UI.

    blender --background scene.blend --python batch_reconstruct.py -- [options]
    .venv/bin/python batch_reconstruct.py --blend scene.blend [options]   (the bpy module)

The scene is read exactly as the Reconstruct button reads it (cameras with their background
images, the Volume object); the worker runs in a subprocess and this script waits for it
in a blocking loop, since Blender's timers never fire while a script holds the main thread.
Progress goes to stderr. Exit codes: 0 done, 2 bad input or a backend failure (the message
says which), 3 cancelled (Ctrl+C, SIGTERM or SIGHUP: the worker is stopped and its job folder
removed), 1 an internal error. The outputs (--out, --mesh, --save) are checked before the run
(surfacenet_addon/io/output_paths.py): never an input of the run, a link, a folder or a device.

Options --tau, --gamma, --beta/--adaptive, --nv, --[no-]subvoxel, --verify-min, --verify-share, --[no-]verify,
--voxel-size, --cube-size override the scene's SurfaceNet settings; --out writes the points as
PLY, --mesh PATH builds the result's mesh object (the panel's Mesh option) and writes it as
PLY, --save the .blend with the point object (and mesh object) in it.
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib
import importlib.util
import os
import signal
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
EXIT_OK, EXIT_INTERNAL, EXIT_USER, EXIT_CANCELLED = 0, 1, 2, 3


def script_args(argv: list[str]) -> list[str]:
    """Our arguments: after '--' (Blender's convention), or after the script when the bpy
    module runs it as a plain Python script."""
    if "--" in argv:
        return argv[argv.index("--") + 1:]
    if argv and argv[0].endswith(".py"):
        return argv[1:]
    return []  # `blender --python batch_reconstruct.py` with no options of ours


def _run_config():
    """surfacenet_addon.run_config (standard library only) from this folder: the options'
    help texts are the run configuration's, written once there."""
    if HERE not in sys.path:
        sys.path.append(HERE)
    return importlib.import_module("surfacenet_addon.run_config")


def parse_args(args: list[str]) -> argparse.Namespace:
    rc = _run_config()

    def scene_help(name: str) -> str:
        return f"{rc.help_of(name).replace('%', '%%')} (default: the scene's setting)"

    p = argparse.ArgumentParser(
        prog="batch_reconstruct.py",
        description="Reconstruct a Blender scene's Volume with SurfaceNet from its cameras' photos.",
    )
    p.add_argument("--blend", help="the .blend to open (with the bpy module; Blender opens it itself)")
    p.add_argument("--scene", help="scene name (default: the file's active scene)")
    p.add_argument("--volume", default=None, help="name of the volume object (default: the panel's choice, else 'Volume')")
    p.add_argument("--common-view", action="store_true", help="reconstruct the region every camera sees (no volume object)")
    p.add_argument("--voxel-size", type=float, help="voxel edge in scene units (default: the scene's setting)")
    p.add_argument("--cube-size", type=int, choices=rc.argparse_kwargs("cube_size")["choices"],
                   help=scene_help("cube_size"))
    p.add_argument("--tau", type=float, help=scene_help("tau"))
    p.add_argument("--gamma", type=float, help=scene_help("gamma"))
    p.add_argument("--beta", type=float, help=scene_help("beta"))
    p.add_argument("--adaptive", action="store_true",
                   help=f"use the adaptive threshold (β = {rc.ADAPTIVE_BETA:g} unless --beta)")
    p.add_argument("--nv", type=int, help=scene_help("nv"))
    p.add_argument("--subvoxel", action=argparse.BooleanOptionalAction, default=None,
                   help="points at sub-voxel positions or voxel centres (default: the panel's Sub-voxel Points, on)")
    p.add_argument("--verify", action=argparse.BooleanOptionalAction, default=None,
                   help="check every point in the photos, moving it to its photo-consistent depth or dropping it "
                        "(default: the panel's Verify in Photos, on in a new scene)")
    p.add_argument("--verify-min", type=float, help=scene_help("verify_min"))
    p.add_argument("--verify-share", type=float, help=scene_help("verify_share"))
    p.add_argument("--selected-only", action="store_true", help="only the cameras selected in the file")
    p.add_argument("--visibility-pass", action=argparse.BooleanOptionalAction, default=None,
                   help="run twice, the second run's view pairs from the views that see the first run's points "
                        "(default: the panel's Visibility Pass, on in a new scene)")
    p.add_argument("--up", choices=rc.argparse_kwargs("up")["choices"],
                   help="the scene's up for the network (default: the panel's Scene Up, auto: from the cameras)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), help="where the network runs")
    p.add_argument("--weights", help="a SurfaceNet weights file (default: the shipped weights)")
    p.add_argument("--backend-python", help="a Python with torch, numpy and opencv")
    p.add_argument("--cache-dir", help="folder for the job folder and result cache")
    p.add_argument("--replace", action="store_true", help="delete earlier SurfaceNet results in the scene")
    p.add_argument("--out", help="write the points to this PLY file")
    p.add_argument("--mesh", help="make the result's mesh object (the panel's Mesh option) and write it to this PLY file")
    p.add_argument("--save", help="save the .blend with the result object to this path")
    p.add_argument("--quiet", action="store_true", help="no progress, only warnings and the result")
    a = p.parse_args(args)
    for name, value, ok, allowed in (
        ("--voxel-size", a.voxel_size, lambda v: v > 0, "> 0"),
        ("--tau", a.tau, lambda v: 0 < v < 1, "in (0, 1)"),
        ("--gamma", a.gamma, lambda v: 0 <= v <= 1, "in [0, 1]"),
        ("--beta", a.beta, lambda v: v >= 0, "≥ 0"),
        ("--nv", a.nv, lambda v: v >= 1, "≥ 1"),
        ("--verify-min", a.verify_min, lambda v: -1 <= v <= 1, "in [-1, 1]"),
        ("--verify-share", a.verify_share, lambda v: 0 <= v <= 1, "in [0, 1]"),
    ):
        if value is not None and not (value == value and ok(value)):
            p.error(f"{name} must be {allowed}, got {value:g}")
    return a


def load_addon():
    """The SurfaceNet add-on's package: the enabled extension if there is one, else this
    folder loaded as the package 'surfacenet' and registered (so result objects get their
    settings and the saved .blend keeps them)."""
    import bpy

    for name in bpy.context.preferences.addons.keys():
        if name.startswith("bl_ext.") and name.endswith(".surfacenet") and name in sys.modules:
            return sys.modules[name]
    if "surfacenet" in sys.modules and hasattr(sys.modules["surfacenet"], "operators"):
        return sys.modules["surfacenet"]
    spec = importlib.util.spec_from_file_location(
        "surfacenet", os.path.join(HERE, "__init__.py"), submodule_search_locations=[HERE]
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules["surfacenet"] = mod
    spec.loader.exec_module(mod)
    mod.register()
    return mod


def fail(message: str, code: int) -> int:
    sys.stderr.write(f"batch_reconstruct: error: {message}\n")
    return code


def run(args: argparse.Namespace) -> int:
    import bpy

    if args.blend:
        if not os.path.isfile(args.blend):
            return fail(f"no such .blend file: {args.blend}", EXIT_USER)
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath(args.blend))
    addon = load_addon()
    rc = addon.operators.reconstruct
    prefs = addon.operators.preferences
    errors = addon.surfacenet_addon.errors

    scene = bpy.data.scenes.get(args.scene) if args.scene else bpy.context.scene
    if scene is None:
        return fail(f"no scene named {args.scene!r}; scenes: {', '.join(s.name for s in bpy.data.scenes)}", EXIT_USER)
    opts = scene_options(addon, scene, args)

    cfg = prefs.backend_config(bpy.context)
    if args.backend_python:
        cfg.python = os.path.abspath(args.backend_python)
    if args.device:
        cfg.device = args.device
    if args.weights:
        cfg.weights = os.path.abspath(args.weights)
    if args.cache_dir:
        cfg.cache_dir = os.path.abspath(args.cache_dir)
    if not cfg.python:
        return fail("no backend Python: pass --backend-python (a Python with torch, numpy and opencv) "
                    "or set it in the SurfaceNet add-on preferences", EXIT_USER)

    layer = bpy.context.view_layer if bpy.context.scene == scene else scene.view_layers[0]
    selected = [o for o in scene.objects if o.select_get(view_layer=layer)]
    try:
        outs = check_outputs(addon, scene, opts, cfg, selected, args)
    except errors.SurfaceNetError as e:
        return fail(str(e), EXIT_USER)
    printer = rc.ProgressPrinter(quiet=args.quiet)
    try:
        obj, prepared, outcome = rc.run_blocking(scene, opts, cfg, selected, printer, layer)
    except errors.Cancelled as e:
        return fail(str(e), EXIT_CANCELLED)
    except errors.SurfaceNetError as e:
        return fail(str(e), EXIT_USER)
    for w in prepared.warnings + outcome.warnings:
        sys.stderr.write(f"batch_reconstruct: warning: {w}\n")
    n = len(obj.data.vertices)
    sys.stderr.write(f"batch_reconstruct: {obj.name}: {n:,} points (job {prepared.job_dir})\n")
    if args.out:
        try:
            addon.operators.export.export_ply(obj, outs["ply"])
        except OSError as e:
            return fail(f"cannot write {args.out}: {e.strerror or e}", EXIT_USER)
        sys.stderr.write(f"batch_reconstruct: wrote {args.out}\n")
    if args.mesh:
        try:
            mesh = addon.operators.live.refresh_mesh(obj)
            with addon.operators.live.suspended():
                obj.surfacenet.use_mesh = True
            os.makedirs(os.path.dirname(outs["mesh"]), exist_ok=True)
            addon.surfacenet_addon.io.ply.write_mesh_ply(outs["mesh"], mesh.vertices, mesh.faces, mesh.colors)
        except errors.SurfaceNetError as e:
            return fail(str(e), EXIT_USER)
        except OSError as e:
            return fail(f"cannot write {args.mesh}: {e.strerror or e}", EXIT_USER)
        sys.stderr.write(f"batch_reconstruct: {len(mesh):,} triangles, wrote {args.mesh}\n")
    if args.save:
        path = outs["blend"]
        os.makedirs(os.path.dirname(path), exist_ok=True)
        bpy.ops.wm.save_as_mainfile(filepath=path, copy=False)
        sys.stderr.write(f"batch_reconstruct: saved {args.save}\n")
    return EXIT_OK


def scene_options(addon, scene, args: argparse.Namespace):
    """The SceneRun (operators/reconstruct.py) of the scene's SurfaceNet settings, with the
    options given overriding them."""
    run_config = addon.surfacenet_addon.run_config
    opts = addon.operators.reconstruct.options_from_scene(scene)
    if args.volume:
        opts.volume, opts.volume_name, opts.use_frusta = None, args.volume, False
    if args.common_view:
        opts.use_frusta = True
    if args.voxel_size is not None:
        opts.voxel_size = args.voxel_size
    cfg_run = opts.config
    if args.cube_size is not None:
        cfg_run.cube_size = args.cube_size
    p = cfg_run.params
    beta = p.beta
    if args.beta is not None:
        beta = args.beta
    elif args.adaptive:
        beta = beta if beta is not None else run_config.ADAPTIVE_BETA
    overrides = {"tau": args.tau, "gamma": args.gamma, "nv": args.nv, "subvoxel": args.subvoxel,
                 "verify_min": args.verify_min, "verify_share": args.verify_share}
    cfg_run.params = dataclasses.replace(p, beta=beta, **{k: v for k, v in overrides.items() if v is not None})
    opts.selected_only = opts.selected_only or args.selected_only
    if args.visibility_pass is not None:
        cfg_run.visibility_pass = args.visibility_pass
    if args.verify is not None:
        cfg_run.verify = args.verify
    cfg_run.up = args.up or cfg_run.up
    opts.replace = opts.replace or args.replace
    return opts


def check_outputs(addon, scene, opts, cfg, selected, args) -> dict:
    """The outputs' absolute paths, refused before the run when one is an input (the .blend,
    a photo, the weights), a link, a folder, a device or not writable; prints the run's
    time and memory estimate for the processor in use (unless --quiet)."""
    import bpy

    rc = addon.operators.reconstruct
    cams, bbox, _name, _e, _unseen = rc.check_scene(scene, opts, selected)
    inputs = [bpy.data.filepath, args.blend and os.path.abspath(args.blend), cfg.weights,
              *(c.image_path for c in cams if c.image_path),
              *(bpy.path.abspath(im.filepath) for im in bpy.data.images if im.filepath)]
    wanted = {k: v for k, v in (("ply", args.out), ("mesh", args.mesh), ("blend", args.save)) if v}
    output_paths = importlib.import_module(addon.__name__ + ".surfacenet_addon.io.output_paths")
    outs = output_paths.check_outputs(wanted, inputs, {"ply": "--out", "mesh": "--mesh", "blend": "--save"})
    if not args.quiet:
        est = importlib.import_module(addon.__name__ + ".surfacenet_addon.run_estimate")
        pixels = sum(c.width * c.height for c in cams)
        sys.stderr.write("batch_reconstruct: " + est.describe(bbox, opts.voxel_size, opts.config.cube_size,
                                                               opts.config.params.nv, None, opts.config.visibility_pass,
                                                               cfg.device, "auto",
                                                               pixels) + "\n")
    return outs


def _interrupt(signum, frame):
    """SIGTERM (kill, timeout, schedulers) and SIGHUP (the terminal closed) stop the run as
    Ctrl+C does: the worker is cancelled and waited for, its job folder removed."""
    signal.signal(signum, signal.SIG_DFL)  # a second one ends this process at once
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    args = parse_args(script_args(sys.argv if argv is None else argv))
    for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is not None:
            signal.signal(sig, _interrupt)
    try:
        return run(args)
    except KeyboardInterrupt:
        return fail("cancelled", EXIT_CANCELLED)


if __name__ == "__main__":
    sys.exit(main())
