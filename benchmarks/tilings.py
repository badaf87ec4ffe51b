"""Validation figures averaged over cube tilings. Where the cubes cut a scene changes the
figures by about ±0.03 of F@1 voxel on the Cycles validation scenes (docs/MODEL_CARD.md),
as much as the differences between checkpoints; averaging over tilings makes comparisons of
weights fairer.

Each scene's box is made one cube core wider in x and y, with the tiling starting SHIFT
voxels before the scene's own box (the voxel lattice stays the same); the points are scored
inside the scene's own box, which its reference covers.

    PYTHONPATH=. .venv-backend/bin/python benchmarks/tilings.py WEIGHTS [WEIGHTS ...] \
        [--scenes runs/cycles_val] [--shifts 0,13] [--out runs/tilings] [--threads 2] [--ablation] \
        [-- EXTRA RECONSTRUCT FLAGS]

Prints per weights file the mean over scenes and shifts (voxels; F at one voxel). With
--ablation, also the paper's post-processing ablation (τ × γ, adaptive β, N_v; validate.py's
settings) re-extracted from every run's result cache and averaged the same way.
"""
from __future__ import annotations

import argparse
import copy
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from benchmarks.evaluation.validation import (Reference, ablation_settings, find_scenes, measure,  # noqa: E402
                                              reconstruct_command, run_reconstruction, setting_label)

from surfacenet_addon.job import load_job  # noqa: E402
from surfacenet_addon.io.ply import read_ply  # noqa: E402
from surfacenet_addon.geometry.volume import cube_margin  # noqa: E402

KEYS = ("accuracy_mean_vox", "accuracy_median_vox", "completeness_mean_vox", "completeness_median_vox",
        "fscore_1vox", "points")


def shifted_job(job, shift: int):
    """job with its box one cube core wider in x and y, starting `shift` voxels earlier."""
    core = job.cube_size - 2 * cube_margin(job.cube_size)
    out = copy.deepcopy(job)
    before, after = shift * job.voxel_size, (core - shift) * job.voxel_size
    out.bbox = job.bbox + np.array([-before, -before, 0.0, after, after, 0.0])
    for c in out.cameras:  # the job file is written elsewhere: absolute image paths
        c.image_path = os.path.abspath(os.path.join(job.base_dir, c.image_path))
    return out


def inside(points: np.ndarray, bbox: np.ndarray) -> np.ndarray:
    return points[np.all((points >= bbox[:3]) & (points <= bbox[3:]), axis=1)]


def ablate(cache_path: str, ref: Reference, bbox: np.ndarray, settings: list[dict], nv: int) -> list[dict]:
    """Each setting re-extracted from one run's cache (no network), scored inside `bbox`."""
    from surfacenet_addon.job import Params
    from surfacenet_addon.io.result_cache import load_cache
    from surfacenet_addon.extraction.surface_extraction import Extractor

    ex = Extractor(load_cache(cache_path))
    return [measure(inside(ex.extract(Params(tau=s["tau"], gamma=s["gamma"], beta=s["beta"],
                                             nv=s.get("nv") or nv, subvoxel=s.get("subvoxel", True))).points,
                                    bbox), ref)
            for s in settings]


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("weights", nargs="+")
    ap.add_argument("--scenes", default=os.path.join(ROOT, "runs", "cycles_val"))
    ap.add_argument("--shifts", default="0,13")
    ap.add_argument("--out", default=os.path.join(ROOT, "runs", "tilings"))
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--ablation", action="store_true", help="τ × γ, β and N_v from each run's cache")
    a = ap.parse_args(argv)
    shifts = [int(x) for x in a.shifts.split(",")]
    scenes = find_scenes(a.scenes)
    refs = {}
    print(f"{'weights':28s} " + " ".join(f"{k.replace('_vox', ''):>17s}" for k in KEYS))
    for w in a.weights:
        tag = os.path.splitext(os.path.basename(w))[0] if w != "shipped" else "shipped"
        rows, abl = [], []
        for scene in scenes:
            name = os.path.basename(scene)
            job0 = load_job(os.path.join(scene, "job.json"))
            if name not in refs:
                refs[name] = Reference(np.load(os.path.join(scene, "reference.npy")), job0.voxel_size)
            for sh in shifts:
                folder = os.path.join(a.out, tag, f"{name}_shift{sh}")
                os.makedirs(folder, exist_ok=True)
                shifted_job(job0, sh).save(os.path.join(folder, "job.json"))
                ply = os.path.join(folder, "points.ply")
                cmd = reconstruct_command(os.path.join(folder, "job.json"), ply, threads=a.threads,
                                          weights=None if w == "shipped" else w, extra=extra)
                rep = run_reconstruction(cmd, ply)
                if "error" in rep:
                    print(f"{tag} {name} shift {sh}: {rep['error']}")
                    continue
                rows.append(measure(inside(read_ply(ply)[0], job0.bbox), refs[name]))
                if a.ablation:
                    abl.append(ablate(os.path.splitext(ply)[0] + ".npz", refs[name], job0.bbox,
                                      ablation_settings(), job0.params.nv))
        print_row(tag, rows)
        for i, setting in enumerate(ablation_settings() if abl else []):
            print_row("  " + setting_label(setting), [runs[i] for runs in abl])
    return 0


def print_row(label: str, rows: list[dict]) -> None:
    """The mean of `rows` over scenes and shifts (a NaN where some run had no points)."""
    mean = [float(np.mean([r[k] for r in rows])) for k in KEYS]
    print(f"{label:28s} " + " ".join(f"{v:17.3f}" for v in mean[:-1]) + f" {mean[-1]:17.0f}  ({len(rows)} runs)",
          flush=True)


if __name__ == "__main__":
    sys.exit(main())
