"""Render Blender/Cycles training scenes into a dataset folder.

    .venv/bin/python datagen/render_dataset.py --out runs/blender_data --seed 0 --start 0 --count 100

Scene i of a seed is a pure function of (seed, i) (datagen/scene_families.py). Each scene is
written into a hidden temporary folder and renamed to OUT/scene_IIIIII when complete, so a
killed run leaves no half scene behind, and a rerun skips the scenes already there
(resumable; several processes with disjoint --start ranges may share one OUT). Per scene:

- view_VV.png: the Cycles renders (8-bit RGB, no denoising: photo-like noise);
- scene.npz: K (V, 3, 3), R (V, 3, 3), t (V, 3) float64 OpenCV cameras (x_cam = R·X + t),
  depth (V, H, W) float16 z-depth through each pixel centre (inf: nothing hit), triangles
  (T, 3, 3) float32 world-space surface of every rendered mesh;
- meta.json: family, rig, image size, samples, materials, lights, timings.

OUT/manifest.jsonl gets one line per finished scene. Needs bpy (the wheel in .venv or
Blender's Python) and scikit-image's photographs (requirements-blender.txt).
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import signal
import sys
import time

import bpy
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "demo"))
from cycles_render import cycles_settings  # noqa: E402

from datagen import labels, materials, rigs, scene_families  # noqa: E402

FORMAT = "surfacenet-blender-scene-1"


def scene_name(index: int) -> str:
    return f"scene_{index:06d}"


def _empty_file() -> None:
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)


def render_scene(seed: int, index: int, folder: str, photos: list[str], threads: int = 2,
                 family: str | None = None, builder=None, material_p=materials.KIND_P) -> dict:
    """Build scene (seed, index) in an empty file, render its views into folder and write
    scene.npz and meta.json there. builder(scene) → meta replaces the random families
    (tests use it for hand-made scenes). → meta."""
    t0 = time.time()
    _empty_file()
    scene = bpy.context.scene
    if builder is None:
        meta = scene_families.build_scene(seed, index, scene, photos, family, material_p)
    else:
        meta = builder(scene)
    W, H = meta["width"], meta["height"]
    cycles_settings(scene, W, H, meta["samples"], threads, bounces=meta["bounces"])
    scene.render.use_persistent_data = True  # keep the scene's BVH between the views
    cams = [bpy.data.objects[n] for n in meta["cameras"]]
    t_build = time.time() - t0
    os.makedirs(folder, exist_ok=True)
    t1 = time.time()
    for v, cam in enumerate(cams):
        scene.camera = cam
        scene.render.filepath = os.path.join(folder, f"view_{v:02d}.png")
        bpy.ops.render.render(write_still=True)
        _stop_if_terminated()
    t_render = time.time() - t1
    t2 = time.time()
    K, R, t = (np.stack(a) for a in zip(*(rigs.camera_matrices(c, W, H) for c in cams)))
    tris = labels.evaluated_triangles(scene)
    depth = labels.depth_maps(tris, K, R, t, W, H)
    t_labels = time.time() - t2
    np.savez_compressed(os.path.join(folder, "scene.npz"), K=K, R=R, t=t, depth=depth.astype(np.float16), triangles=tris)
    meta.update(format=FORMAT, seed=int(seed), index=int(index), views=len(cams), triangles=int(len(tris)),
                seconds={"build": round(t_build, 2), "render": round(t_render, 2), "labels": round(t_labels, 2),
                         "total": round(time.time() - t0, 2)})
    with open(os.path.join(folder, "meta.json"), "w") as f:
        json.dump(meta, f, indent=1)
    return meta


_terminated = False


def _on_sigterm(*_):
    # SIGTERM's default would end the process before the unfinished scene's folder is removed,
    # and a SystemExit raised here, inside Blender's render operator, exits at once as well: the
    # render loop checks this flag after each view instead.
    global _terminated
    _terminated = True


def _stop_if_terminated():
    if _terminated:
        raise SystemExit(128 + signal.SIGTERM)


def generate(out: str, seed: int, start: int, count: int, threads: int = 2, log=print,
             material_mix: str | None = None) -> list[int]:
    """Render scenes start … start + count − 1 of seed into out, skipping finished ones;
    material_mix: "kind=weight,…" (materials.material_mix) instead of the default mix, kept in
    the folder's dataset.json (scene i is a function of the seed, the mix and i).
    → the indices rendered now."""
    material_p = materials.KIND_P if material_mix is None else materials.material_mix(material_mix)
    # Folders made with the default mix carry no "materials" entry.
    mix = None if material_mix is None else {k: round(p, 4) for k, p in zip(materials.KINDS, material_p) if p > 0}
    os.makedirs(out, exist_ok=True)
    info = os.path.join(out, "dataset.json")
    if os.path.exists(info):
        with open(info) as f:
            have = json.load(f)
        if have.get("seed") != seed:
            raise SystemExit(f"{out} holds scenes of seed {have.get('seed')}, not {seed}: use another --out")
        if have.get("materials") != mix:
            raise SystemExit(f"{out} holds scenes of the material mix {have.get('materials') or 'default'}, "
                             f"not {mix or 'default'}: use another --out")
    else:
        entry = {"format": FORMAT, "seed": seed, "generator": "datagen/render_dataset.py"}
        if mix is not None:
            entry["materials"] = mix
        with open(info + ".tmp", "w") as f:
            json.dump(entry, f)
        os.replace(info + ".tmp", info)
    photos = None
    done = []
    for i in range(start, start + count):
        _stop_if_terminated()  # a SIGTERM after a scene's last view: that scene finished, no next one
        final = os.path.join(out, scene_name(i))
        if os.path.exists(os.path.join(final, "meta.json")):
            continue
        photos = photos or materials.available_photos()
        tmp = os.path.join(out, f".{scene_name(i)}.tmp{os.getpid()}")
        for stale in glob.glob(os.path.join(out, f".{scene_name(i)}.tmp*")):  # left by a run that was killed
            shutil.rmtree(stale, ignore_errors=True)
        try:
            meta = render_scene(seed, i, tmp, photos, threads, material_p=material_p)
        except Exception as e:  # one bad scene (say, a boolean gone wrong) must not end a long run
            shutil.rmtree(tmp, ignore_errors=True)
            log(f"{scene_name(i)}: FAILED ({type(e).__name__}: {e}); skipped")
            continue
        except BaseException:  # Ctrl-C, or SIGTERM by way of main's handler: no half-rendered folder
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        if os.path.exists(final):  # an unfinished folder of another layout: replace it
            shutil.rmtree(final)
        os.rename(tmp, final)
        line = {k: meta[k] for k in ("index", "family", "rig", "views", "width", "height", "samples", "triangles")}
        line["seconds"] = meta["seconds"]["total"]
        with open(os.path.join(out, "manifest.jsonl"), "a") as f:
            f.write(json.dumps(line) + "\n")
        done.append(i)
        log(f"{scene_name(i)}: {meta['family']} / {meta['rig']}, {meta['views']} views {meta['width']}x{meta['height']} "
            f"@{meta['samples']} spp, {meta['triangles']} triangles, {meta['seconds']['total']:.1f} s "
            f"(render {meta['seconds']['render']:.1f}, labels {meta['seconds']['labels']:.1f})")
    return done


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description="Render Blender/Cycles training scenes (resumable).")
    ap.add_argument("--out", required=True, help="dataset folder (never committed; e.g. runs/blender_data)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start", type=int, default=0, help="first scene index")
    ap.add_argument("--count", type=int, default=1, help="number of scenes")
    ap.add_argument("--threads", type=int, default=2, help="Cycles threads")
    ap.add_argument("--materials", default=None, metavar="MIX",
                    help="material kinds' weights, e.g. procedural=0.3,photo=0.25,smooth=0.2 "
                         f"(kinds: {', '.join(materials.KINDS)}; default "
                         + ",".join(f"{k}={p}" for k, p in zip(materials.KINDS, materials.KIND_P) if p > 0) + ")")
    args = ap.parse_args(argv)
    if args.count < 0 or args.start < 0:
        ap.error("--start and --count must be ≥ 0")
    if args.materials is not None:
        try:
            materials.material_mix(args.materials)
        except ValueError as e:
            ap.error(str(e))
    signal.signal(signal.SIGTERM, _on_sigterm)
    t0 = time.time()
    done = generate(args.out, args.seed, args.start, args.count, args.threads,
                    log=lambda m: print(time.strftime("%H:%M:%S ") + m, flush=True), material_mix=args.materials)
    dt = time.time() - t0
    if done:
        print(f"{len(done)} scenes in {dt:.0f} s: {3600 * len(done) / dt:.0f} scenes/hour", flush=True)
    return 0


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    sys.exit(main(argv))
