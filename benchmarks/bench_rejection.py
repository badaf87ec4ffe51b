"""Learned view selection and early rejection on generated scenes (paper sec. 4.1 and 5).

    nice -n 19 python benchmarks/bench_rejection.py [--scenes 2] [--views 16] [--voxel-size 0.02]
        [--weights runs/main/best.pt] [--skip-network] [--json]

Renders held-out scenes (synthetic_scene.write_scene: a ring of views, exact reference
points) and reports:
  rejection   per scene and in total: cubes seen by a view pair, cubes skipped, the fraction
              of ground-truth surface voxels (voxels holding a reference point) that lie in
              kept cubes (target ≥ 99 %) and the fraction of empty cubes skipped. No network.
  end to end  (unless --skip-network; needs the pipeline integration of RunConfig.pairs /
              fusion / rejection) three reconstructions per scene with N_v = 6 pairs kept
              per cube: learned pairs with rejection, learned pairs without rejection, and
              geometric pairs without rejection. Their seconds give the speed-up of
              rejection; the caches are re-extracted (no network) for N_v ∈ {1, 3, 5, 6},
              with the learned weights and with the plain mean, and scored with DTU-style
              accuracy / completeness (voxels) against the reference.
Prints tables; with --json a final JSON line with every figure.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time

ROOT = os.environ.get("SURFACENET_ROOT") or os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from surfacenet_addon.network.colored_voxel_cube import ViewStack  # noqa: E402
from surfacenet_addon.evaluation import evaluate_points  # noqa: E402
from surfacenet_addon.io.images import load_image  # noqa: E402
from surfacenet_addon.job import Params, load_job  # noqa: E402
from surfacenet_addon.view_selection.planner import plan_job_pairs  # noqa: E402
from surfacenet_addon.training.rejection_fit import surface_voxels_per_cube  # noqa: E402
from surfacenet_addon.training.synthetic_scene import HELD_OUT_SEED_BASE, write_scene  # noqa: E402
from surfacenet_addon.view_selection.geometric import PairRule  # noqa: E402
from surfacenet_addon.geometry.volume import cube_margin, scaled_box  # noqa: E402

SEED0 = HELD_OUT_SEED_BASE + 500


def rejection_stats(job, ref, weights_path=None) -> dict:
    from surfacenet_addon.pipeline import plan_cubes

    grid, origins, gp, gw, counts = plan_cubes(job, PairRule())
    s = job.cube_size
    images = [load_image(c.image_path, expected_size=(c.width, c.height)) for c in job.cameras]
    views = ViewStack(images, np.stack([c.K for c in job.cameras]), np.stack([c.R for c in job.cameras]),
                      np.stack([c.t for c in job.cameras]))
    t0 = time.perf_counter()
    plan = plan_job_pairs(job.cameras, views, grid, origins, s, job.params.nv, (gp, gw), "learned", "learned",
                          rejection=True, weights_path=weights_path)
    secs = time.perf_counter() - t0
    surf = surface_voxels_per_cube(origins, grid.origin, grid.voxel_size, s, cube_margin(s), ref, grid.shape)
    empty = surf == 0
    return {
        "cubes_in_volume": counts["cubes_in_volume"],
        "cubes_seen": int(len(origins)),
        "cubes_with_surface": int((~empty).sum()),
        "cubes_rejected": int((~plan.keep).sum()),
        "surface_voxels": int(surf.sum()),
        "surface_voxels_kept": int(surf[plan.keep].sum()),
        "surface_cubes_lost": int((~plan.keep & ~empty).sum()),
        "empty_cubes": int(empty.sum()),
        "empty_cubes_skipped": int((~plan.keep & empty).sum()),
        "plan_seconds": round(secs, 2),
    }


def run(job, out_dir, tag, weights, **opts) -> tuple[dict, object]:
    from surfacenet_addon.pipeline import reconstruct

    job = dataclasses.replace(job.with_config(weights=weights, threads=opts.pop("threads", None), **opts),
                              outputs={k: os.path.join(out_dir, f"{tag}.{k}") for k in ("ply", "cache", "report")})
    rec = reconstruct(job)
    return rec.report, rec.cache


def score(cache, job, ref, nv: int, mean: bool) -> dict:
    from surfacenet_addon.extraction.surface_extraction import extract_surface

    if mean:
        cache = dataclasses.replace(cache, cube_pair_weights=(cache.cube_pair_weights > 0).astype(np.float32))
    p = job.params
    surf = extract_surface(cache, Params(tau=p.tau, gamma=p.gamma, beta=None, nv=nv))
    r = evaluate_points(surf.points, ref, job.voxel_size)
    return {"points": int(len(surf.points)), "acc": r["accuracy_mean_vox"], "compl": r["completeness_mean_vox"],
            "overall": r["overall_mean_vox"], "acc_med": r["accuracy_median_vox"], "compl_med": r["completeness_median_vox"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=2)
    ap.add_argument("--views", type=int, default=16)
    ap.add_argument("--size", type=int, nargs=2, default=(160, 120))
    ap.add_argument("--voxel-size", type=float, default=0.02)
    ap.add_argument("--box-scale", type=float, default=1.0,
                    help="scale of the volume around the objects (1: write_scene's tight box; 2: twice as wide and high)")
    ap.add_argument("--weights", default=None, help="SurfaceNet weights (default: shipped, else runs/main/best.pt)")
    ap.add_argument("--view-pair-weights", default=None, help="e, r, rejection weights (default: shipped)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1: best on a shared CPU)")
    ap.add_argument("--skip-network", action="store_true", help="rejection figures only")
    ap.add_argument("--scene-dirs", nargs="*", default=None,
                    help="use these already written scenes (synthetic_scene or cycles_scenes folders) instead of rendering "
                         "new ones; --box-scale then scales each job's box about its centre")
    ap.add_argument("--references", nargs="*", default=None,
                    help="with --scene-dirs: a reference .npy per scene instead of its reference.npy (which covers the "
                         "scene's own box only: a scaled box needs one that covers it, e.g. the rejection study's "
                         "runs/rejection_study/SCENE_visible_x3.npy)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    import torch

    from surfacenet_addon.network.weights import default_weights_path

    torch.set_num_threads(a.threads)

    weights = a.weights or default_weights_path() or os.path.join(ROOT, "runs", "main", "best.pt")
    tmp = tempfile.mkdtemp(prefix="bench_rejection_")
    out = {"args": {k: v for k, v in vars(a).items()}, "surfacenet_weights": weights, "scenes": []}
    tot = {}
    todo = [(None, d) for d in a.scene_dirs] if a.scene_dirs else [(SEED0 + i, os.path.join(tmp, f"scene{SEED0 + i}")) for i in range(a.scenes)]
    if a.references and len(a.references) != len(todo):
        ap.error("--references needs one file per --scene-dirs entry")
    for i, (seed, path) in enumerate(todo):
        b = a.box_scale
        if seed is not None:
            write_scene(path, seed=seed, n_views=a.views, size=tuple(a.size), voxel_size=a.voxel_size,
                        bbox=(-1.3 * b, -1.3 * b, -0.1, 1.3 * b, 1.3 * b, 1.3 * b))
        job = load_job(path)
        if seed is None and b != 1.0:
            job.bbox = scaled_box(job.bbox, b)
        seed = seed if seed is not None else os.path.basename(path)
        job.params.nv = 6
        ref = np.load(a.references[i] if a.references else os.path.join(path, "reference.npy"))
        rs = rejection_stats(job, ref, a.view_pair_weights)
        for k, v in rs.items():
            tot[k] = tot.get(k, 0) + v
        sc = {"seed": seed, "rejection": rs}
        print(f"scene {seed}: {rs['cubes_seen']} cubes seen, {rs['cubes_rejected']} rejected; surface voxels kept "
              f"{rs['surface_voxels_kept'] / max(rs['surface_voxels'], 1):.2%}; empty cubes skipped "
              f"{rs['empty_cubes_skipped']}/{rs['empty_cubes']}", flush=True)
        if not a.skip_network:
            if True:
                runs = {}
                for tag, opts in (("learned_rej", dict(pairs="learned", fusion="learned", rejection=True)),
                                  ("learned_norej", dict(pairs="learned", fusion="learned", rejection=False)),
                                  ("geometric_norej", dict(pairs="geometric", fusion="mean", rejection=False))):
                    rep, cache = run(job, tmp, tag, weights, threads=a.threads, view_pair_weights=a.view_pair_weights, **opts)
                    runs[tag] = (rep, cache)
                    print(f"  {tag}: {rep['cubes_processed']} cubes, {rep['seconds']['total']:.1f} s "
                          f"(network {rep['seconds'].get('network', 0):.1f} s)", flush=True)
                sc["seconds"] = {t: r[0]["seconds"]["total"] for t, r in runs.items()}
                sc["cubes_processed"] = {t: r[0]["cubes_processed"] for t, r in runs.items()}
                rows = {}
                for nv in (1, 3, 5, 6):
                    rows[str(nv)] = {
                        "learned_pairs_learned_fusion": score(runs["learned_rej"][1], job, ref, nv, False),
                        "learned_pairs_mean_fusion": score(runs["learned_rej"][1], job, ref, nv, True),
                        "learned_pairs_learned_fusion_norej": score(runs["learned_norej"][1], job, ref, nv, False),
                        "geometric_pairs_mean_fusion": score(runs["geometric_norej"][1], job, ref, nv, True),
                    }
                sc["quality"] = rows
        out["scenes"].append(sc)
    out["rejection_total"] = tot
    tot_sv = max(tot.get("surface_voxels", 0), 1)
    out["surface_voxels_kept_fraction"] = tot.get("surface_voxels_kept", 0) / tot_sv
    out["empty_cubes_skipped_fraction"] = tot.get("empty_cubes_skipped", 0) / max(tot.get("empty_cubes", 0), 1)
    print()
    print("early rejection (all scenes)")
    print(f"  cubes seen {tot.get('cubes_seen', 0)}, with surface {tot.get('cubes_with_surface', 0)}, rejected {tot.get('cubes_rejected', 0)}")
    print(f"  surface voxels in kept cubes  {out['surface_voxels_kept_fraction']:.2%}  (target >= 99 %)")
    print(f"  empty cubes skipped           {out['empty_cubes_skipped_fraction']:.2%}")
    if not a.skip_network and out["scenes"] and "seconds" in out["scenes"][0]:
        s_rej = sum(sc["seconds"]["learned_rej"] for sc in out["scenes"])
        s_all = sum(sc["seconds"]["learned_norej"] for sc in out["scenes"])
        out["speedup"] = s_all / max(s_rej, 1e-9)
        print(f"  end to end: {s_all:.1f} s without, {s_rej:.1f} s with rejection: {out['speedup']:.2f}x")
        print()
        print("quality (mean over scenes, voxels: accuracy / completeness / overall, lower is better)")
        keys = ["learned_pairs_learned_fusion", "learned_pairs_mean_fusion", "learned_pairs_learned_fusion_norej", "geometric_pairs_mean_fusion"]
        print(f"  {'N_v':>3}  " + "  ".join(f"{k:>36}" for k in keys))
        mean_q = {}
        for nv in ("1", "3", "5", "6"):
            cells = []
            for k in keys:
                vals = [sc["quality"][nv][k] for sc in out["scenes"]]
                m = {f: float(np.nanmean([v[f] for v in vals])) for f in ("acc", "compl", "overall")}
                mean_q.setdefault(nv, {})[k] = m
                cells.append(f"{m['acc']:10.2f} /{m['compl']:7.2f} /{m['overall']:7.2f}")
            print(f"  {nv:>3}  " + "  ".join(f"{c:>36}" for c in cells))
        out["quality_mean"] = mean_q
    if a.json:
        print(json.dumps(out, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
