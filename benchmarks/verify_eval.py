"""The verification stage's settings measured on a scoring's result caches, without the network:
each cache of a suite_score.py folder (OUT/SCENE/METHOD.npz) is verified again with the given
VerificationSettings changes, and its points are measured as the scoring measures them (P, R,
F at 1 voxel, accuracy median) without verification and at each verification threshold, with
the stage's time.

    .venv-backend/bin/python benchmarks/verify_eval.py runs/suite_scores/NAME [--suite runs/suite]
        [--method shipped] [--scenes a,b] [--set step_vox=0.4 --set search_vox=3] [--verify-min 0,0.3,0.5]
        [--threads 2] [--out FILE.json]

For choosing the stage's settings and threshold on the dev half only.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmarks.evaluation import suite_spec  # noqa: E402
from benchmarks.evaluation import validation as V  # noqa: E402
from benchmarks.evaluation.rethreshold_sweep import unverified  # noqa: E402


def parse_changes(items: list[str]) -> dict:
    """["step_vox=0.4"] → {"step_vox": 0.4} for VerificationSettings' fields (their own types)."""
    from surfacenet_addon.verification.settings import VerificationSettings

    kinds = {f.name: type(f.default) for f in dataclasses.fields(VerificationSettings)}
    out = {}
    for item in items:
        name, _, value = item.partition("=")
        if name not in kinds:
            raise SystemExit(f"--set: no setting {name!r} (one of {', '.join(kinds)})")
        out[name] = kinds[name](value)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scores")
    p.add_argument("--suite", default=os.path.join(V.ROOT, "runs", "suite"))
    p.add_argument("--method", default="shipped")
    p.add_argument("--scenes", default="", help="comma-separated scene names (default: every scored one)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="a VerificationSettings change")
    p.add_argument("--verify-min", default="-1,0,0.3,0.5", help="verification thresholds measured")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default=None, help="JSON of every figure (default: SCORES/verify_eval.json)")
    p.add_argument("--save", default=None, metavar="DIR", help="also write each verified cache as DIR/SCENE.npz")
    a = p.parse_args(argv)
    import torch

    from surfacenet_addon.extraction.surface_extraction import extract_surface
    from surfacenet_addon.io.images import load_image
    from surfacenet_addon.io.result_cache import load_cache, save_cache
    from surfacenet_addon.job import Params, load_job
    from surfacenet_addon.verification.settings import VerificationSettings
    from surfacenet_addon.verification.stage import verify_cache

    torch.set_num_threads(a.threads)
    settings = VerificationSettings(**parse_changes(a.set))
    thresholds = [float(v) for v in a.verify_min.split(",") if v.strip()]
    names = [s for s in a.scenes.split(",") if s] or sorted(
        d for d in os.listdir(a.scores) if os.path.isfile(os.path.join(a.scores, d, f"{a.method}.npz")))
    kinds = {s["name"]: s["kind"] for s in suite_spec.suite_scenes()}
    out = {}
    for name in names:
        scene = os.path.join(a.suite, name)
        job = load_job(scene)
        with open(os.path.join(a.scores, name, f"{a.method}.report.json")) as f:
            ran = json.load(f)["params"]
        params = Params(tau=ran["tau"], gamma=ran["gamma"], beta=ran["beta"], nv=ran["nv"], subvoxel=ran["subvoxel"])
        cache = unverified(load_cache(os.path.join(a.scores, name, f"{a.method}.npz")))
        before = extract_surface(cache, params)
        images = [load_image(c.image_path, (c.width, c.height)) for c in job.cameras]
        t0 = time.perf_counter()
        report = verify_cache(cache, before.points, job.cameras, images, params.nv, params.subvoxel, settings)
        seconds = time.perf_counter() - t0
        if a.save:
            os.makedirs(a.save, exist_ok=True)
            save_cache(cache, os.path.join(a.save, f"{name}.npz"))
        seen, surface = V.load_scene_references(scene, job.voxel_size)
        rows = {}
        for label, pts in [("off", before.points)] + [
                (f"{t:g}", extract_surface(cache, dataclasses.replace(params, verify_min=t)).points) for t in thresholds]:
            m = V.measure(pts, seen, surface=surface)
            rows[label] = {k: float(m[k]) for k in ("precision_1vox", "recall_1vox", "fscore_1vox", "accuracy_median_vox")}
            rows[label]["points"] = int(len(pts))
        out[name] = {"kind": kinds.get(name), "seconds": seconds, **report, "variants": rows}
        line = "  ".join(f"{k}: P {r['precision_1vox']:.3f} R {r['recall_1vox']:.3f} F {r['fscore_1vox']:.3f}"
                         for k, r in rows.items())
        print(f"{name} ({report['candidates']:,} candidates, {seconds:.0f} s, moved {report['moved']:,}, "
              f"untextured {report['untextured']:,}): {line}", flush=True)
    labels = list(next(iter(out.values()))["variants"]) if out else []
    for label in labels:
        col = {k: [o["variants"][label][k] for o in out.values()]
               for k in ("precision_1vox", "recall_1vox", "fscore_1vox", "accuracy_median_vox")}
        print(f"mean over {len(out)} scenes, {label}: P {np.mean(col['precision_1vox']):.3f} "
              f"R {np.mean(col['recall_1vox']):.3f} F {np.mean(col['fscore_1vox']):.3f} "
              f"acc. median {np.median(col['accuracy_median_vox']):.2f}")
    print(f"settings: {dataclasses.asdict(settings)}; stage seconds {sum(o['seconds'] for o in out.values()):.0f}")
    with open(a.out or os.path.join(a.scores, "verify_eval.json"), "w") as f:
        json.dump({"settings": dataclasses.asdict(settings), "scenes": out}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
