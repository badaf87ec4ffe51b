"""DTU-style accuracy and completeness of a point cloud against reference points.

As DTU computes them (docs: shared NOTES, "Accuracy and completeness"):
1. Both clouds are thinned to a minimum spacing: shuffle the points (seeded), walk them in
   that order, keep a point unless it lies closer than `spacing` to a point already kept.
2. Accuracy: distance of each reconstructed point to the nearest reference point.
   Completeness: distance of each reference point to the nearest reconstructed point.
3. Distances at or above the outlier cap are left out; mean and median are taken over the
   rest, and overall = (accuracy + completeness) / 2. The fraction kept is reported too.

Defaults follow DTU's ratios at its 0.4 mm voxels: spacing = voxel_size / 2 (0.2 mm) and
cap = 50 · voxel_size (20 mm). Every length is reported in scene units and in voxels
(suffix `_vox`). Statistics over no distance at all are NaN.

The thinning gives exactly the sequential walk's result without a Python loop over
points: close pairs come from a voxel hash (cells of edge `spacing`, a point's close
neighbours lie in its cell or the 26 around it), and the walk is replayed in rounds — a
point whose shuffled rank is below that of every undecided close neighbour is kept (every
earlier neighbour was dropped, so the walk keeps it too), and its undecided neighbours are
dropped. Its cost grows with the number of point pairs in neighbouring cells: about 5 s
for 1 M surface points at 4 points per spacing² on the 2-core development machine; a cloud
far denser than the spacing is refused (ResourceError) rather than left to run for hours.

Backend only: this module uses scipy (cKDTree); Blender's Python never imports it.
"""
from __future__ import annotations

import os

import numpy as np
from scipy.spatial import cKDTree

from .errors import InputError, ResourceError

#: Candidate point pairs the thinning may examine before it gives up.
MAX_CANDIDATE_PAIRS = 400_000_000
_CHUNK_PAIRS = 2_000_000


def _close_pairs(points: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """All index pairs (i, j), i ≠ j listed once, of points closer than `spacing`."""
    n = points.shape[0]
    lo = points.min(axis=0)
    cell = np.floor((points - lo) / spacing).astype(np.int64)
    dims = cell.max(axis=0) + 3  # room for the ±1 neighbour offsets
    if float(dims[0]) * float(dims[1]) * float(dims[2]) >= 2.0**62:
        raise InputError(f"thinning spacing {spacing} is too small for the extent of the cloud")
    cell += 1
    key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    order = np.argsort(key, kind="stable")
    skey = key[order]
    head = np.ones(n, dtype=bool)
    head[1:] = skey[1:] != skey[:-1]
    starts = np.flatnonzero(head)
    counts = np.diff(np.append(starts, n))
    ukey = skey[starts]
    xs, ys, zs = (np.ascontiguousarray(points[order, a]) for a in range(3))

    # The cell itself and the 13 neighbours "after" it, so each cell pair is visited once.
    offsets = [(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1) if (dx, dy, dz) > (0, 0, 0)]
    jobs = []
    for dx, dy, dz in [(0, 0, 0)] + offsets:
        if (dx, dy, dz) == (0, 0, 0):
            a = np.flatnonzero(counts > 1)
            b = a
        else:
            target = ukey + (dx * dims[1] + dy) * dims[2] + dz
            pos = np.minimum(np.searchsorted(ukey, target), len(ukey) - 1)
            a = np.flatnonzero(ukey[pos] == target)
            b = pos[a]
        if a.size:
            jobs.append((a, b, (dx, dy, dz) == (0, 0, 0)))
    total = sum(int((counts[a] * counts[b]).sum()) for a, b, _ in jobs)
    if total > MAX_CANDIDATE_PAIRS:
        raise ResourceError(
            f"thinning at spacing {spacing} would compare {total:,} point pairs: the cloud is far denser "
            f"than the spacing; use a larger spacing"
        )
    out_i, out_j = [], []
    for a, b, same in jobs:
        sizes = counts[a] * counts[b]
        ends = np.cumsum(sizes)
        # Split the cell pairs into chunks of about _CHUNK_PAIRS candidate point pairs.
        cuts = np.searchsorted(ends, np.arange(_CHUNK_PAIRS, int(ends[-1]), _CHUNK_PAIRS))
        for sl in np.split(np.arange(a.size), np.unique(cuts)):
            if sl.size == 0:
                continue
            sa, sb, sz = a[sl], b[sl], sizes[sl]
            rep = np.repeat(np.arange(sl.size), sz)
            within = np.arange(int(sz.sum())) - np.repeat(np.cumsum(sz) - sz, sz)
            nb = counts[sb][rep]
            q = within // nb
            ia = starts[sa][rep] + q
            ib = starts[sb][rep] + (within - q * nb)
            if same:
                keep = ia < ib
                ia, ib = ia[keep], ib[keep]
            d2 = (xs[ia] - xs[ib]) ** 2
            d2 += (ys[ia] - ys[ib]) ** 2
            d2 += (zs[ia] - zs[ib]) ** 2
            close = d2 < spacing * spacing
            out_i.append(order[ia[close]])
            out_j.append(order[ib[close]])
    if not out_i:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(out_i), np.concatenate(out_j)


def thin_points(points: np.ndarray, spacing: float, seed: int = 0) -> np.ndarray:
    """Indices (ascending) of the points DTU's thinning keeps.

    points: (N, 3). The walk order is np.random.default_rng(seed).permutation(N); a point
    is kept unless it lies closer than `spacing` to a point kept before it. spacing ≤ 0
    keeps everything.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = points.shape[0]
    if spacing <= 0 or n < 2:
        return np.arange(n)
    rank = np.empty(n, dtype=np.int64)
    rank[np.random.default_rng(seed).permutation(n)] = np.arange(n)
    i, j = _close_pairs(points, float(spacing))
    undecided = np.ones(n, dtype=bool)
    kept = np.zeros(n, dtype=bool)
    while True:
        live = undecided[i] & undecided[j]
        i, j = i[live], j[live]
        lowest = np.full(n, n, dtype=np.int64)  # smallest rank among undecided neighbours
        np.minimum.at(lowest, i, rank[j])
        np.minimum.at(lowest, j, rank[i])
        new = undecided & (rank < lowest)
        kept |= new
        undecided &= ~new
        undecided[j[new[i]]] = False
        undecided[i[new[j]]] = False
        if not undecided.any():
            return np.flatnonzero(kept)


def _stats(d: np.ndarray, cap: float) -> tuple[float, float, float]:
    ok = d[d < cap]
    frac = float(ok.size / d.size) if d.size else float("nan")
    if ok.size == 0:
        return float("nan"), float("nan"), frac
    return float(ok.mean()), float(np.median(ok)), frac


def evaluate_points(
    points: np.ndarray,
    reference: np.ndarray,
    voxel_size: float,
    spacing: float | None = None,
    cap: float | None = None,
    seed: int = 0,
) -> dict:
    """Accuracy, completeness and overall (mean and median) of `points` against `reference`.

    points: (N, 3) reconstruction; reference: (R, 3) ground truth, both in scene units.
    spacing: thinning spacing (default voxel_size / 2; 0 disables thinning).
    cap: outlier cap (default 50 · voxel_size): distances ≥ cap are left out of the means.
    Returns a flat dict of floats and ints (see the module docstring for the keys).
    """
    voxel_size = float(voxel_size)
    if not voxel_size > 0:
        raise InputError(f"voxel size must be positive, got {voxel_size}")
    spacing = voxel_size / 2 if spacing is None else float(spacing)
    cap = 50.0 * voxel_size if cap is None else float(cap)
    if not cap > 0:
        raise InputError(f"outlier cap must be positive, got {cap}")
    pts = _as_points(points, "points")
    ref = _as_points(reference, "reference")
    if ref.shape[0] == 0:
        raise InputError("the reference has no points")
    pts_t = pts[thin_points(pts, spacing, seed)]
    ref_t = ref[thin_points(ref, spacing, seed)]
    if pts_t.shape[0]:
        acc_d = cKDTree(ref_t).query(pts_t, k=1, distance_upper_bound=cap)[0]
        compl_d = cKDTree(pts_t).query(ref_t, k=1, distance_upper_bound=cap)[0]
    else:
        acc_d = np.zeros(0)
        compl_d = np.full(ref_t.shape[0], np.inf)
    acc_mean, acc_med, acc_in = _stats(acc_d, cap)
    com_mean, com_med, com_in = _stats(compl_d, cap)
    res = {
        "accuracy_mean": acc_mean,
        "accuracy_median": acc_med,
        "completeness_mean": com_mean,
        "completeness_median": com_med,
        "overall_mean": (acc_mean + com_mean) / 2,
        "overall_median": (acc_med + com_med) / 2,
    }
    res.update({k + "_vox": v / voxel_size for k, v in list(res.items())})
    res.update(
        {
            "accuracy_inlier_fraction": acc_in,
            "completeness_inlier_fraction": com_in,
            "points": int(pts.shape[0]),
            "reference_points": int(ref.shape[0]),
            "points_thinned": int(pts_t.shape[0]),
            "reference_points_thinned": int(ref_t.shape[0]),
            "voxel_size": voxel_size,
            "spacing": spacing,
            "cap": cap,
        }
    )
    return res


def _as_points(a, what: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] < 3:
        raise InputError(f"{what} must be an (N, 3) array, got shape {a.shape}")
    a = a[:, :3]
    if not np.isfinite(a).all():
        raise InputError(f"{what} holds non-finite coordinates")
    return a


def load_reference(path: str) -> np.ndarray:
    """Reference points (R, 3) float64 from a .ply (vertices) or .npy ((R, ≥3) array) file."""
    ext = os.path.splitext(path)[1].lower()
    if ext == ".ply":
        from .io.ply import read_ply

        return read_ply(path)[0]
    if ext == ".npy":
        if not os.path.isfile(path):
            raise InputError(f"reference file not found: {path}")
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise InputError(f"{path} is not a readable .npy array ({e})") from None
        return _as_points(arr, f"reference {path}")
    raise InputError(f"reference points must be a .ply or .npy file, got {path}")
