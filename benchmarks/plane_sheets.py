"""Whole-cube plane sheets in a reconstruction: cubes whose points form one flat layer,
normal to a grid axis, across (nearly) all of the cube's core. Real surfaces rarely do that
exactly on the grid; the network does when it has learned that grid-aligned planes are
likely (docs/MODEL_CARD.md: the temple's z = const sheets).

    PYTHONPATH=. .venv-backend/bin/python benchmarks/plane_sheets.py OUT.ply [OUT2.ply ...]

Each PLY needs the result cache written beside it (OUT.npz, as `reconstruct` writes it) for
the grid and the cubes. A cube counts when its core holds at least --min-points points,
at least 90 % of them lie within --thickness voxel layers along one axis, and they cover
at least --cover of the core's cross-section across that axis. Prints, per file, the sheets
by axis and the share of all points they hold.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from surfacenet_addon.io.ply import read_ply  # noqa: E402
from surfacenet_addon.io.result_cache import load_cache  # noqa: E402


def sheet_cubes(vox: np.ndarray, origins: np.ndarray, s: int, margin: int, min_points: int = 200,
                thickness: int = 2, cover: float = 0.8) -> list[tuple[int, int, int]]:
    """(cube, axis, points) for every cube whose core points form a sheet normal to axis.

    vox: (N, 3) integer voxel coordinates of the points; origins: (C, 3) cube origins."""
    core = s - 2 * margin
    lo_all = origins + margin
    order = np.argsort(vox[:, 0], kind="stable")
    xs = vox[order, 0]
    out = []
    for c, lo in enumerate(lo_all):
        a, b = np.searchsorted(xs, [lo[0], lo[0] + core])
        rel = vox[order[a:b]] - lo
        rel = rel[np.all((rel >= 0) & (rel < core), axis=1)]
        if len(rel) < min_points:
            continue
        for axis in range(3):
            layers = np.bincount(rel[:, axis], minlength=core)
            # the densest run of `thickness` consecutive layers
            run = np.convolve(layers, np.ones(thickness, int), mode="valid")
            if run.max() < 0.9 * len(rel):
                continue
            other = np.delete(rel, axis, axis=1)
            covered = len(np.unique(other[:, 0] * core + other[:, 1])) / core**2
            if covered >= cover:
                out.append((c, axis, len(rel)))
                break
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("plys", nargs="+")
    ap.add_argument("--min-points", type=int, default=200)
    ap.add_argument("--thickness", type=int, default=2)
    ap.add_argument("--cover", type=float, default=0.8)
    args = ap.parse_args(argv)
    print(f"{'file':40s} {'cubes':>6s} {'sheets x/y/z':>13s} {'points in sheets':>17s}")
    for path in args.plys:
        cache = load_cache(os.path.splitext(path)[0] + ".npz")
        pts = read_ply(path)[0]
        vox = np.rint((pts - cache.origin) / cache.voxel_size).astype(np.int64)
        sheets = sheet_cubes(vox, cache.cube_origins.astype(np.int64), cache.cube_size, cache.cube_margin,
                             args.min_points, args.thickness, args.cover)
        by_axis = [sum(1 for _, a, _ in sheets if a == k) for k in range(3)]
        share = sum(n for *_, n in sheets) / max(len(pts), 1)
        print(f"{os.path.relpath(path):40s} {cache.n_cubes:6d} {'/'.join(map(str, by_axis)):>13s} "
              f"{100 * share:16.1f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
