"""What the verification stage (surfacenet_addon/verification) would do to a scoring's points:
the points of a suite_score.py folder checked in their scene's photos at full resolution,
then measured as the scoring measures them (P, R, F at 1 voxel; accuracy median), as they
are, refined, and refined with simple stray rules. No network: it reads OUT/SCENE/METHOD.ply.

    .venv-backend/bin/python benchmarks/verify_eval.py runs/suite_scores/NAME [--suite runs/suite]
        [--method shipped] [--scenes a,b] [--threads 2] [--out FILE.json]

A study for issue 35 (which rules, which thresholds), on the dev half only.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmarks.evaluation import suite_spec  # noqa: E402
from benchmarks.evaluation import validation as V  # noqa: E402


def variants(points: np.ndarray, v: dict, texture_min: float, score_min: float) -> dict:
    """{name: points} of the rules compared: the given points, the refined ones, and the
    refined ones less the points no view sees, or less those whose textured patch scores
    under score_min where they could not move."""
    refined = v["positions"].astype(np.float64)
    seen = v["view_count"] > 0
    weak = (v["texture"] >= texture_min) & (v["score"] < score_min) & ~v["moved"]
    return {"given": points, "refined": refined, "refined, seen": refined[seen],
            f"refined, seen, no weak (<{score_min:g})": refined[seen & ~weak]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scores")
    p.add_argument("--suite", default=os.path.join(V.ROOT, "runs", "suite"))
    p.add_argument("--method", default="shipped")
    p.add_argument("--scenes", default="", help="comma-separated scene names (default: every scored one)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--score-min", type=float, default=0.3)
    p.add_argument("--out", default=None, help="JSON of every figure (default: SCORES/verify_eval.json)")
    a = p.parse_args(argv)
    import torch

    from surfacenet_addon.io.images import load_image
    from surfacenet_addon.io.ply import read_ply
    from surfacenet_addon.job import load_job
    from surfacenet_addon.verification.settings import VerificationSettings
    from surfacenet_addon.verification.verify import verify_points

    torch.set_num_threads(a.threads)
    settings = VerificationSettings()
    names = [s for s in a.scenes.split(",") if s] or sorted(
        d for d in os.listdir(a.scores) if os.path.isfile(os.path.join(a.scores, d, f"{a.method}.ply")))
    kinds = {s["name"]: s["kind"] for s in suite_spec.suite_scenes()}
    out = {}
    for name in names:
        scene = os.path.join(a.suite, name)
        job = load_job(scene)
        points = read_ply(os.path.join(a.scores, name, f"{a.method}.ply"))[0].astype(np.float64)
        images = [load_image(c.image_path, (c.width, c.height)) for c in job.cameras]
        t0 = time.perf_counter()
        v = verify_points(points, job.cameras, images, job.voxel_size, settings).to_numpy()
        seconds = time.perf_counter() - t0
        seen, surface = V.load_scene_references(scene, job.voxel_size)
        rows = {}
        for label, pts in variants(points, v, settings.texture_min, a.score_min).items():
            m = V.measure(pts, seen, surface=surface)
            rows[label] = {k: m[k] for k in ("precision_1vox", "recall_1vox", "fscore_1vox", "accuracy_median_vox")}
            rows[label]["points"] = int(len(pts))
        out[name] = {"kind": kinds.get(name), "seconds": seconds, "points": int(len(points)),
                     "moved": float(v["moved"].mean()), "unseen": float((v["view_count"] == 0).mean()),
                     "low_texture": float((v["texture"] < settings.texture_min).mean()), "variants": rows}
        line = "  ".join(f"{k}: P {r['precision_1vox']:.3f} R {r['recall_1vox']:.3f} F {r['fscore_1vox']:.3f}"
                         for k, r in rows.items())
        print(f"{name} ({len(points):,} points, {seconds:.0f} s, moved {out[name]['moved']:.0%}, "
              f"unseen {out[name]['unseen']:.0%}): {line}", flush=True)
    labels = list(next(iter(out.values()))["variants"]) if out else []
    for label in labels:
        f = [o["variants"][label]["fscore_1vox"] for o in out.values()]
        pr = [o["variants"][label]["precision_1vox"] for o in out.values()]
        print(f"mean over {len(out)} scenes, {label}: P {np.mean(pr):.3f} F {np.mean(f):.3f}")
    with open(a.out or os.path.join(a.scores, "verify_eval.json"), "w") as f:
        json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
