"""How fast the post-processing answers a slider change on a 1 M-candidate cache.

    python benchmarks/bench_rethreshold.py [--voxels 1000000] [--repeat 3] [--json]

Builds a synthetic result cache (lattice cubes of 32³ with margin 3 around a wavy surface,
6 pair slots over 12 orthographic views; tests/backend/synthetic_cache.py) and times, on
one Extractor as the add-on uses it:
  first      the first extraction at N_v = 5, γ = 0.8: grouping the rays (once per
             cache), fusion, ray pooling, threshold
  tau        a τ change (everything else cached)
  gamma      a γ change (votes cached)
  nv         an N_v change (new fusion and ray pooling)
  adaptive_first  the first adaptive threshold (β = 6, with the cube overlaps)
  beta       a β change (overlaps cached)
  verify     a verification threshold change (the panel's Verification slider) on the same
             cache with every probability 0.9 (so that every core row is a point at γ 0) and
             verification arrays of the stage's shape (random values: only the cost is measured)
Each cached change is timed `--repeat` times with different values; the slowest counts.
Targets: tau, gamma and verify < 100 ms, nv and beta < 1 s. Prints a table; with --json also a
final JSON line {"voxels": M, "seconds": {...}, "points": {...}}.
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
sys.path.insert(0, os.path.join(ROOT, "tests", "backend"))

from synthetic_cache import synthetic_cache  # noqa: E402

from surfacenet_addon.job import Params  # noqa: E402
from surfacenet_addon.extraction.surface_extraction import Extractor  # noqa: E402


def build(voxels: int, seed: int = 0):
    """A cache with about `voxels` candidates: the band's thickness sets the count."""
    # 7 × 7 × 2 cubes of 32³ (stride 26): a band of 2t + 1 voxels holds about 63 k (2t + 1) rows.
    half = max(0.5, (voxels / 63_000 - 1) / 2)
    return synthetic_cache(
        seed, cubes=(7, 7, 2), s=32, m=3, P=6, V=12, thickness=half, pad=0.1, width=8192, noise=0.05, peak=0.9, pixels_per_voxel=1.5
    )


def timed(fn, repeat: int) -> tuple[float, object]:
    """The slowest of `repeat` calls (each call is a different change), and the last result."""
    worst, out = 0.0, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        worst = max(worst, time.perf_counter() - t0)
    return worst, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--voxels", type=int, default=1_000_000, help="candidate voxels (approximately)")
    ap.add_argument("--repeat", type=int, default=3, help="changes of each kind timed (the slowest is reported)")
    ap.add_argument("--json", action="store_true", help="also print a final JSON line")
    a = ap.parse_args(argv)

    t0 = time.perf_counter()
    cache = build(a.voxels)
    build_s = time.perf_counter() - t0
    M = cache.n_voxels
    print(f"cache: {M:,} candidate voxels, {cache.n_cubes} cubes, {cache.n_pairs} pair slots (built in {build_s:.1f} s)")

    secs, pts = {}, {}
    base = Params(tau=0.7, gamma=0.8, nv=5)

    def fresh_first():
        ex = Extractor(cache)
        return ex, ex.extract(base)

    secs["first"], (ex, s) = timed(fresh_first, 1)
    pts["first"] = len(s)
    # Cached changes: alternate between two values so each call is a real change.
    taus = iter([0.6, 0.7] * a.repeat)
    secs["tau"], s = timed(lambda: ex.extract(Params(tau=next(taus), gamma=0.8, nv=5)), a.repeat)
    pts["tau"] = len(s)
    gammas = iter([0.5, 0.6, 0.7, 0.9, 1.0, 0.4][: a.repeat] + [0.3] * a.repeat)
    secs["gamma"], s = timed(lambda: ex.extract(Params(tau=0.7, gamma=next(gammas), nv=5)), a.repeat)
    pts["gamma"] = len(s)
    nvs = iter([4, 6, 3, 4, 6][: a.repeat] + [3] * a.repeat)  # the Extractor keeps the last 2 N_v
    secs["nv"], s = timed(lambda: ex.extract(Params(tau=0.7, gamma=0.8, nv=next(nvs))), a.repeat)
    pts["nv"] = len(s)
    ex.extract(base)  # back to N_v = 5 (untimed), so the adaptive timings hold no fusion
    secs["adaptive_first"], s = timed(lambda: ex.extract(Params(gamma=0.8, nv=5, beta=6.0)), 1)
    pts["adaptive_first"] = len(s)
    betas = iter([3.0, 9.0, 1.0, 12.0, 0.5][: a.repeat] + [2.0] * a.repeat)
    secs["beta"], s = timed(lambda: ex.extract(Params(gamma=0.8, nv=5, beta=next(betas))), a.repeat)
    pts["beta"] = len(s)

    rng = np.random.default_rng(0)
    moved = rng.random(M) < 0.3
    cache.set_verification(voxel_verified=cache.voxel_core, voxel_views=rng.integers(0, 6, M),
                           voxel_frames=np.full(M, 8),
                           voxel_ncc=rng.uniform(-1, 1, M), voxel_textured=rng.random(M) < 0.8, voxel_moved=moved,
                           voxel_refined=np.where(moved[:, None], rng.uniform(-1, 1, (M, 3)), 0.0))
    cache.voxel_pair_probs[:] = 0.9
    ex = Extractor(cache)
    ex.extract(Params(tau=0.47, gamma=0.0, nv=5))  # every core row a point (untimed)
    mins = iter([0.5, 0.2, 0.4, 0.1, 0.6][: a.repeat] + [0.3] * a.repeat)
    secs["verify"], s = timed(lambda: ex.extract(Params(tau=0.47, gamma=0.0, nv=5, verify_min=next(mins))), a.repeat)
    pts["verify"] = len(s)

    targets = {"tau": 0.1, "gamma": 0.1, "nv": 1.0, "beta": 1.0, "verify": 0.1}
    print(f"{'change':<16}{'seconds':>10}{'points':>12}  target")
    for k, v in secs.items():
        tgt = f"< {targets[k] * 1000:.0f} ms " + ("ok" if v < targets[k] else "MISSED") if k in targets else ""
        print(f"{k:<16}{v:>10.3f}{pts[k]:>12,}  {tgt}")
    if a.json:
        print(json.dumps({"voxels": M, "cubes": cache.n_cubes, "seconds": {k: round(v, 4) for k, v in secs.items()},
                          "points": pts}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
