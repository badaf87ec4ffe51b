"""How fast the mesh follows a slider: surface_mesh on bench_rethreshold.py's 1 M-candidate cache.

    PYTHONPATH=. .venv-backend/bin/python benchmarks/bench_mesh.py [--voxels 1000000] [--tiles 1] [--cache result.npz]

Times, on one Extractor and MeshBuilder as the add-on holds them (operators/live.py): the
first mesh (extraction caches and the builder's sorted core keys included), then a τ change,
a γ change and the τ change's mesh alone (the points already extracted). --tiles N repeats the
synthetic surface N × N times side by side (N² the area: 2 gives about the surface of DTU
scan 9 at 1 mm); --cache times a real result cache instead.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests", "backend"))

from synthetic_cache import synthetic_cache  # noqa: E402

from surfacenet_addon.job import Params  # noqa: E402
from surfacenet_addon.io.result_cache import load_cache  # noqa: E402
from surfacenet_addon.extraction.surface_extraction import Extractor  # noqa: E402
from surfacenet_addon.extraction.surface_mesh import MeshBuilder  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--voxels", type=int, default=1_000_000, help="candidates per tile")
    ap.add_argument("--tiles", type=int, default=1)
    ap.add_argument("--cache", help="a real result cache instead of the synthetic one")
    a = ap.parse_args(argv)
    if a.cache:
        cache = load_cache(a.cache)
    else:
        half = max(0.5, (a.voxels / 63_000 - 1) / 2)
        n = 7 * a.tiles
        cache = synthetic_cache(0, cubes=(n, n, 2), s=32, m=3, P=6, V=12, thickness=half, pad=0.1, width=8192,
                                noise=0.05, peak=0.9, pixels_per_voxel=1.5)
    ex = Extractor(cache)
    t0 = time.perf_counter()
    builder = MeshBuilder(ex)
    mesh = builder.build(Params())
    first = time.perf_counter() - t0
    points = len(ex.extract(Params()))
    rows = [("first mesh (extraction included)", first, len(mesh))]
    for name, p in (("τ 0.7 → 0.65", Params(tau=0.65)), ("γ 0.8 → 0.7", Params(tau=0.65, gamma=0.7))):
        t0 = time.perf_counter()
        m = builder.build(p)
        rows.append((name, time.perf_counter() - t0, len(m)))
    ex.extract(Params(tau=0.6, gamma=0.7))
    t0 = time.perf_counter()
    m = builder.build(Params(tau=0.6, gamma=0.7))
    rows.append(("τ 0.6, the points extracted before", time.perf_counter() - t0, len(m)))
    print(f"{cache.n_voxels:,} candidates, {points:,} points")
    for name, secs, tris in rows:
        print(f"{name:36s} {secs:7.3f} s  {tris:10,} triangles")
    return 0


if __name__ == "__main__":
    sys.exit(main())
