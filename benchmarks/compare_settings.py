"""Two settings of the pipeline side by side on Blender-rendered scenes with ground truth
(folders made by benchmarks/cycles_scenes.py), trained weights, defaults (τ 0.7, γ 0.8,
N_v 5). Prints F@1 voxel, accuracy and completeness (voxels), the footprint of a voxel in
the photos as used, and the select stage's and the run's seconds per scene and setting.

    OMP_WAIT_POLICY=PASSIVE PYTHONPATH=. .venv-backend/bin/python benchmarks/compare_settings.py \
        spread-views [--scenes runs/cycles_val] [--threads 1]
    ... compare_settings.py footprint --scenes runs/cycles_hires
    ... compare_settings.py temperature

spread-views: the learned selection embedding every usable view of a cube, against at most
16 views spread over its directions (geometric.spread_views, the default).
footprint: the photos at full resolution (--full-resolution), against shrunk to the voxel
footprint the network was trained on (footprint.py, the default).
temperature: the learned fusion's softmax at temperature 1 (the paper's), against the
temperature shipped in weights/view_pairs.pt (chosen on held-out generated cubes).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

from validate import Reference, find_scenes, measure  # noqa: E402

from surfacenet_addon.evaluation import load_reference  # noqa: E402
from surfacenet_addon.job import load_job  # noqa: E402
from surfacenet_addon.pipeline import reconstruct  # noqa: E402
from surfacenet_addon.view_selection.geometric import PairRule  # noqa: E402

SETTINGS = {
    "spread-views": [("all views", {"pair_rule": PairRule(max_learned_views=10**6)}),
                     ("16 spread", {"pair_rule": PairRule()})],
    "footprint": [("full resolution", {"match_footprint": False}),
                  ("shrunk to fit", {"match_footprint": True})],
    "temperature": [("softmax T = 1", lambda: {"view_pair_weights": _view_pairs_at_temperature(1.0)}),
                    ("shipped T", {})],
}


def _view_pairs_at_temperature(t: float) -> str:
    """A copy of the shipped view-pair weights whose fusion softmax runs at temperature t."""
    from surfacenet_addon.view_selection.models import load_view_pair_weights, save_view_pair_weights

    models = load_view_pair_weights()
    models.pair_weight.config = dataclasses.replace(models.pair_weight.config, temperature=t)
    path = os.path.join(tempfile.mkdtemp(prefix="surfacenet_compare_"), f"view_pairs_t{t:g}.pt")
    save_view_pair_weights(path, models)
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("compare", choices=sorted(SETTINGS))
    ap.add_argument("--scenes", default=os.path.join(ROOT, "runs", "cycles_val"))
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    print(f"{'scene':10} {'setting':16} {'F@1vox':>7} {'acc mean':>8} {'acc med':>7} {'compl mean':>10} "
          f"{'compl med':>9} {'px/voxel':>8} {'select s':>8} {'total s':>7}")
    settings = [(label, opts() if callable(opts) else opts) for label, opts in SETTINGS[a.compare]]
    for scene in find_scenes(a.scenes):
        job = load_job(os.path.join(scene, "job.json"))
        ref = Reference(load_reference(os.path.join(scene, "reference.npy")), job.voxel_size)
        for label, opts in settings:
            t0 = time.perf_counter()
            rec = reconstruct(job.with_config(threads=a.threads, **opts))
            r = measure(rec.surface.points, ref)
            fp = rec.report.get("footprint") or {}
            print(f"{os.path.basename(scene):10} {label:16} {r['fscore_1vox']:7.3f} {r['accuracy_mean_vox']:8.3f} "
                  f"{r['accuracy_median_vox']:7.3f} {r['completeness_mean_vox']:10.3f} {r['completeness_median_vox']:9.3f} "
                  f"{fp.get('footprint_px_median_used', float('nan')):8.2f} {rec.report['seconds']['select']:8.2f} "
                  f"{time.perf_counter() - t0:7.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
