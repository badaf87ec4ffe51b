"""The mesh measured like the points: accuracy and completeness of samples on the mesh.

    PYTHONPATH=. .venv-backend/bin/python benchmarks/mesh_eval.py --seed 900123 [--views 24 --size 160x120
        --voxel-size 0.04] [--out runs/mesh_eval] [--visibility-pass]
    PYTHONPATH=. .venv-backend/bin/python benchmarks/mesh_eval.py --scene DIR     (job.json + reference.npy)
    PYTHONPATH=. .venv-backend/bin/python benchmarks/mesh_eval.py --cache result.npz --reference DIR/reference.npy
        [--surface DIR/surface.npy]   (a finished run, e.g. the demo's, with scene_reference.py's truth)

Reconstructs a held-out scene of the training renderer (synthetic_scene.write_scene) or a
scene folder made by benchmarks/cycles_scenes.py, once, with the default parameters
(job.Params); then from its cache the points (surface_extraction) and the mesh (surface_mesh,
default settings, and with pull 0: the bare iso-surface), the mesh sampled area-uniformly at 8
samples per voxel face area, both scored with validate.measure (DTU-style, in voxels; both
clouds thinned to half a voxel). Prints one row per output and the mesh's size and build time.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from benchmarks.evaluation.validation import Reference, measure  # noqa: E402

from surfacenet_addon.job import Params, load_job  # noqa: E402
from surfacenet_addon.pipeline import reconstruct, reconstruct_two_pass  # noqa: E402
from surfacenet_addon.io.result_cache import load_cache, save_cache  # noqa: E402
from surfacenet_addon.extraction.surface_extraction import Extractor  # noqa: E402
from surfacenet_addon.extraction.surface_mesh import MeshBuilder, MeshSettings  # noqa: E402

KEYS = ("accuracy_mean_vox", "accuracy_median_vox", "completeness_mean_vox", "completeness_median_vox", "fscore_1vox")


def sample_mesh(vertices: np.ndarray, faces: np.ndarray, per_area: float, seed: int = 0) -> np.ndarray:
    """Points uniform in area on the triangles: about per_area samples per unit area."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    n = max(int(np.ceil(area.sum() * per_area)), 1)
    rng = np.random.default_rng(seed)
    tri = rng.choice(len(faces), n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    return a[tri] + u[:, None] * (b[tri] - a[tri]) + v[:, None] * (c[tri] - a[tri])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", help="a scene folder with job.json and reference.npy (instead of --seed)")
    ap.add_argument("--seed", type=int, default=900123, help="held-out scene of the training renderer")
    ap.add_argument("--views", type=int, default=24)
    ap.add_argument("--size", default="160x120")
    ap.add_argument("--voxel-size", type=float, default=0.04)
    ap.add_argument("--visibility-pass", action="store_true", help="two runs (the product's default)")
    ap.add_argument("--out", default=os.path.join(ROOT, "runs", "mesh_eval"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--cache", help="score this result cache (its voxel size) instead of running")
    ap.add_argument("--reference", help="with --cache: the points completeness is measured against")
    ap.add_argument("--surface", help="with --cache: the whole surface, for accuracy (default: --reference)")
    a = ap.parse_args(argv)
    if a.cache:
        return score(load_cache(a.cache), a.reference, a.surface, os.path.dirname(os.path.abspath(a.cache)), None)
    if a.scene:
        d = a.scene
    else:
        from surfacenet_addon.training.synthetic_scene import write_scene

        d = os.path.join(a.out, str(a.seed))
        if not os.path.exists(os.path.join(d, "job.json")):
            w, h = (int(x) for x in a.size.split("x"))
            write_scene(d, seed=a.seed, n_views=a.views, size=(w, h), voxel_size=a.voxel_size)
    job = load_job(d)
    job.params = Params()
    cache_path = os.path.join(d, "mesh_eval_cache.npz")
    if os.path.exists(cache_path):
        cache = load_cache(cache_path)
        seconds = None
    else:
        t0 = time.perf_counter()
        run = reconstruct_two_pass if a.visibility_pass else reconstruct
        cache = run(job.with_config(threads=a.threads, precision="fp32")).cache
        seconds = time.perf_counter() - t0
        save_cache(cache, cache_path)
    return score(cache, os.path.join(d, "reference.npy"), None, d, seconds)


def score(cache, reference: str, surface: str | None, d: str, seconds) -> int:
    """Print and write (d/mesh_eval.json) the points' and the mesh's figures for the cache."""
    ref = Reference(np.load(reference), cache.voxel_size)
    whole = Reference(np.load(surface), cache.voxel_size) if surface else None
    ex = Extractor(cache)
    surf = ex.extract(Params())
    builder = MeshBuilder(ex)
    t0 = time.perf_counter()
    mesh = builder.build(Params())
    t_mesh = time.perf_counter() - t0
    t0 = time.perf_counter()
    builder.build(Params(tau=0.65))
    t_tau = time.perf_counter() - t0
    samples = sample_mesh(mesh.vertices, mesh.faces, 8.0 / cache.voxel_size**2)
    iso = builder.build(Params(), MeshSettings(pull=0.0))
    iso_samples = sample_mesh(iso.vertices, iso.faces, 8.0 / cache.voxel_size**2)
    rows = {"points": measure(surf.points, ref, surface=whole), "mesh samples": measure(samples, ref, surface=whole),
            "iso (pull 0)": measure(iso_samples, ref, surface=whole)}
    print(f"{d}: {cache.n_voxels:,} candidates, network run {seconds and round(seconds, 1)} s")
    print("output          count      acc mean   acc med  compl mean  compl med    F@1vox")
    for name, m in rows.items():
        n = {"points": len(surf.points), "mesh samples": len(samples)}.get(name, len(iso_samples))
        print(f"{name:14s} {n:8d}  " + "  ".join(f"{m[k]:9.3f}" for k in KEYS))
    print(f"mesh: {len(mesh):,} triangles, {len(mesh.vertices):,} vertices; built in {t_mesh:.3f} s "
          f"(first), {t_tau:.3f} s after a τ change")
    with open(os.path.join(d, "mesh_eval.json"), "w") as f:
        json.dump({"rows": {k: {q: v[q] for q in KEYS} for k, v in rows.items()}, "triangles": len(mesh),
                   "vertices": len(mesh.vertices), "mesh_seconds": t_mesh, "mesh_tau_seconds": t_tau,
                   "points": len(surf.points), "samples": len(samples)}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
