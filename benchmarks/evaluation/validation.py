"""Validation of SurfaceNet on scenes nobody trained on, measured against exact ground truth.

    .venv-backend/bin/python benchmarks/validate.py [--scenes runs/cycles_val] [--weights PATH]
        [--out runs/validate] [--ablation] [--nerf [PATH]] [--threads 2] [--device auto]

For every scene folder made by benchmarks/cycles_scenes.py (job.json + reference.npy) it
reconstructs, through the CLI (`python -m surfacenet_addon reconstruct job.json --format
json`), with the product's defaults (BASE: run_config.Params' τ, γ, N_v; s = 32) by
    trained             the given weights (default: the shipped ones),
    untrained           a randomly initialised network of the same width (seed 0),
    photo-consistency   the classical baseline (`--method photo-consistency`),
and on request (--methods) the trained weights with other view-pair settings (issue 4):
    trained-mean        learned pairs, plain mean instead of the learned fusion weights,
    trained-geometric   the geometric pair rule, plain mean, no early rejection,
evaluates each PLY the way DTU does (surfacenet_addon.evaluation: both clouds thinned to half
a voxel, outliers over 50 voxels left out; accuracy and precision against the whole surface,
surface.npy, completeness and recall against the part two views see, reference.npy; scenes
older than surface.npy: both against reference.npy) plus an F-score at one voxel, prints one
table and writes OUT/summary.json (and OUT/table.txt). The two baselines also get a row (marked *) at their best τ × γ per scene, re-thresholded from their own result
caches: at the method's defaults a baseline may keep almost nothing, and the comparison
should not rest on that (--no-tune leaves these rows out).

--ablation adds, on the trained run's result cache (no network: surface_extraction),
τ ∈ {0.5, 0.7, 0.9} × γ ∈ {0, 0.5, 0.8, 1}, the adaptive threshold β ∈ {0, 3, 6, 9}
(γ = 0.8), and a second trained run at s = 64 against the s = 32 one.
--nerf adds, for ../shared/data/nerf_synthetic_lego (skipped when absent), a trained
reconstruction from 30 of its views and the fraction of points that project inside every
training view's alpha silhouette (strictly, and within one voxel's footprint).

Timings are the pipeline's own (`seconds.total` in the run's report), on whatever device the
run used; every run's report is kept next to its PLY under OUT/.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

from surfacenet_addon.run_config import Params, RunConfig

#: The repository root (the extension's package folder).
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

DEFAULT_SCENES = os.path.join(ROOT, "runs", "cycles_val")
DEFAULT_OUT = os.path.join(ROOT, "runs", "validate")
DEFAULT_NERF = os.path.join(ROOT, "..", "shared", "data", "nerf_synthetic_lego")

METHODS = ("trained", "untrained", "photo-consistency")
#: Trained runs with other view-pair settings: extra reconstruct flags per method.
#: `trained` is the default (with the visibility pass); the view-pair comparisons (issue 4)
#: are of one run, where the pairs and fusion under test choose every cube's pairs.
VARIANTS = {
    "trained-single": ["--no-visibility-pass"],
    "trained-mean": ["--no-visibility-pass", "--fusion", "mean"],
    "trained-geometric": ["--no-visibility-pass", "--pairs", "geometric", "--fusion", "mean", "--no-rejection"],
}
#: Methods that also get a row at their best τ × γ (tuned on their own cache, per scene).
BASELINES = ("untrained", "photo-consistency")
TUNED_NOTE = ("* the baseline at its best τ × γ per scene (by F@1vox, re-thresholding its own result cache): "
              "an oracle choice that favours the baselines")
#: What issue 3 asks of the trained network at τ = 0.7, γ = 0.8 (in voxels): metric → bound.
TARGETS = {"accuracy_median_vox": 0.5, "completeness_median_vox": 0.5,
           "accuracy_mean_vox": 1.0, "completeness_mean_vox": 1.5}
TAUS = (0.5, 0.7, 0.9)
GAMMAS = (0.0, 0.5, 0.8, 1.0)
BETAS = (0.0, 3.0, 6.0, 9.0)
NVS = (1, 3, 5)
#: The settings every scoring runs with unless told otherwise: the product's defaults.
BASE = {"tau": Params.tau, "gamma": Params.gamma, "nv": Params.nv, "cube_size": RunConfig.cube_size}
#: Columns of every table: (key in a result row, header, format).
COLUMNS = (
    ("accuracy_mean_vox", "acc mean", "{:8.3f}"),
    ("accuracy_median_vox", "acc med", "{:8.3f}"),
    ("completeness_mean_vox", "compl mean", "{:10.3f}"),
    ("completeness_median_vox", "compl med", "{:9.3f}"),
    ("fscore_1vox", "F@1vox", "{:6.3f}"),
    ("points", "points", "{:8.0f}"),
    ("seconds", "seconds", "{:8.1f}"),
)


# --------------------------------------------------------------------------- scenes and runs


def find_scenes(root: str) -> list[str]:
    """Scene folders (holding job.json and reference.npy) at or directly under root, sorted."""
    def is_scene(p):
        return os.path.isfile(os.path.join(p, "job.json")) and os.path.isfile(os.path.join(p, "reference.npy"))

    if is_scene(root):
        return [os.path.abspath(root)]
    if not os.path.isdir(root):
        return []
    return [os.path.abspath(os.path.join(root, d)) for d in sorted(os.listdir(root)) if is_scene(os.path.join(root, d))]


def reconstruct_command(dataset: str, out_ply: str, method: str = "trained", weights: str | None = None,
                        fmt: str = "json", tau: float = BASE["tau"], gamma: float = BASE["gamma"],
                        nv: int = BASE["nv"], cube_size: int = BASE["cube_size"],
                        beta: float | None = None, threads: int | None = None, device: str = "auto",
                        extra: list[str] | None = None) -> list[str]:
    """The CLI call that reconstructs `dataset` into out_ply (cache .npz and .report.json beside it).

    method: "trained" or "untrained" (SurfaceNet with `weights`) or "photo-consistency".
    """
    cmd = [sys.executable, "-m", "surfacenet_addon", "reconstruct", dataset, "--format", fmt, "--out", out_ply,
           "--tau", repr(float(tau)), "--gamma", repr(float(gamma)), "--nv", str(int(nv)),
           "--cube-size", str(int(cube_size)), "--device", device, "--quiet"]
    if beta is not None:
        cmd += ["--beta", repr(float(beta))]
    if method == "photo-consistency":
        cmd += ["--method", "photo-consistency"]
    elif method in ("trained", "untrained") or method in VARIANTS:
        if weights:
            cmd += ["--weights", weights]
        cmd += VARIANTS.get(method, [])
    else:
        raise ValueError(f"unknown method {method!r}")
    if threads:
        cmd += ["--threads", str(int(threads))]
    return cmd + list(extra or [])


def settings_command(dataset: str, out_ply: str, method: str, weights: str | None, settings: dict | None,
                     threads: int | None = None, extra: list[str] | None = None, **kw) -> list[str]:
    """reconstruct_command with `settings`: τ, γ, N_v, cube_size (BASE where left out) and
    "args", further CLI options appended after `extra`."""
    s = dict(BASE, **(settings or {}))
    return reconstruct_command(dataset, out_ply, method, weights, tau=s["tau"], gamma=s["gamma"], nv=s["nv"],
                               cube_size=s["cube_size"], threads=threads,
                               extra=list(extra or []) + list(s.get("args", [])), **kw)


def run_reconstruction(cmd: list[str], out_ply: str, log=None) -> dict:
    """Run a reconstruct command; returns its report (with "wall_s"), or {"error": message}."""
    log = log or (lambda m: None)
    log(" ".join(os.path.relpath(c, ROOT) if os.path.isabs(c) and c.startswith(ROOT) else c for c in cmd[1:]))
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        lines = [ln for ln in (proc.stderr or proc.stdout).strip().splitlines() if ln.strip()]
        return {"error": lines[-1] if lines else f"exit code {proc.returncode}", "wall_s": round(wall, 2)}
    with open(os.path.splitext(out_ply)[0] + ".report.json") as f:
        report = json.load(f)
    report["wall_s"] = round(wall, 2)
    return report


def untrained_weights(like: str | None, path: str, seed: int = 0) -> str:
    """Write a randomly initialised SurfaceNet of the same width as the weights `like` (None:
    the shipped weights) to path; returns path."""
    import torch

    from surfacenet_addon.network.surfacenet import SurfaceNet
    from surfacenet_addon.network.weights import load_weights, save_weights

    model, _ = load_weights(like)
    torch.manual_seed(seed)
    save_weights(path, SurfaceNet(model.config), meta={"untrained": True, "seed": seed, "width": model.config.width})
    return path


# --------------------------------------------------------------------------- measuring


class Reference:
    """A scene's reference points, thinned once (evaluation repeats the same thinning, which
    keeps an already thinned cloud as it is, so every evaluation against it is exact)."""

    def __init__(self, points: np.ndarray, voxel_size: float, seed: int = 0):
        from surfacenet_addon.evaluation import thin_points

        self.voxel_size = float(voxel_size)
        self.spacing = self.voxel_size / 2
        self.seed = seed
        self.count = int(len(points))
        self.points = np.asarray(points, np.float64)[thin_points(points, self.spacing, seed)]
        self._tree = None

    @property
    def tree(self):
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.points)
        return self._tree


def measure(points: np.ndarray, ref: Reference, tol_vox: float = 1.0, surface: Reference | None = None) -> dict:
    """DTU-style accuracy/completeness (surfacenet_addon.evaluation.evaluate_points) of points
    against ref, plus precision, recall and F-score at tol_vox voxels (on the thinned clouds).

    surface: the whole surface (seen or not); when given, accuracy and precision are measured
    against it and completeness and recall against ref (the surface at least two views see),
    as DTU does: a point on a surface no view sees is not an error, a hole there is not one
    either. None: both against ref.
    """
    from scipy.spatial import cKDTree

    from surfacenet_addon.evaluation import evaluate_points, thin_points

    points = np.asarray(points, np.float64).reshape(-1, 3)
    pts_t = points[thin_points(points, ref.spacing, ref.seed)] if len(points) else points
    res = evaluate_points(pts_t, ref.points, ref.voxel_size, spacing=ref.spacing, seed=ref.seed)
    acc_ref = ref if surface is None else surface
    if surface is not None:
        acc = evaluate_points(pts_t, surface.points, ref.voxel_size, spacing=ref.spacing, seed=ref.seed)
        for k in ("accuracy_mean", "accuracy_median", "accuracy_inlier_fraction"):
            res[k] = acc[k]
        for k in ("mean", "median"):
            res[f"overall_{k}"] = (res[f"accuracy_{k}"] + res[f"completeness_{k}"]) / 2
        for k in ("accuracy_mean", "accuracy_median", "overall_mean", "overall_median"):
            res[k + "_vox"] = res[k] / ref.voxel_size
        res["surface_points"] = surface.count
    res["points"] = int(len(points))
    res["reference_points"] = ref.count
    tol = tol_vox * ref.voxel_size
    if len(pts_t):
        precision = float((acc_ref.tree.query(pts_t, k=1, distance_upper_bound=tol)[0] < tol).mean())
        recall = float((cKDTree(pts_t).query(ref.points, k=1, distance_upper_bound=tol)[0] < tol).mean())
    else:
        precision, recall = float("nan"), 0.0
    f = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    res.update({f"precision_{tol_vox:g}vox": precision, f"recall_{tol_vox:g}vox": recall, f"fscore_{tol_vox:g}vox": f})
    return res


def load_scene_references(scene: str, voxel_size: float) -> tuple[Reference, Reference | None]:
    """(seen, surface) of a scene folder: reference.npy (the surface at least two views see,
    for completeness) and surface.npy (the whole surface, for accuracy; None where an older
    scene has none, and then accuracy is measured against the seen part)."""
    from surfacenet_addon.evaluation import load_reference

    seen = Reference(load_reference(os.path.join(scene, "reference.npy")), voxel_size)
    path = os.path.join(scene, "surface.npy")
    surface = Reference(load_reference(path), voxel_size) if os.path.isfile(path) else None
    return seen, surface


def row_of(metrics: dict, report: dict | None = None) -> dict:
    """One table row: the metrics, the run's seconds and any error."""
    row = dict(metrics)
    if report:
        if "error" in report:
            row["error"] = report["error"]
        secs = report.get("seconds", {})
        row["seconds"] = secs.get("total", report.get("wall_s", float("nan")))
    return row


def aggregate(rows: list[dict]) -> dict:
    """Mean over scenes of every numeric column (NaN where some scene has none)."""
    keys = sorted({k for r in rows for k, v in r.items() if isinstance(v, (int, float)) and not isinstance(v, bool)})
    out = {}
    for k in keys:
        vals = [float(r.get(k, float("nan"))) for r in rows]
        out[k] = float(np.mean(vals)) if vals and all(np.isfinite(vals)) else float("nan")
    out["scenes"] = len(rows)
    return out


def check_targets(metrics: dict, targets: dict = TARGETS) -> dict:
    """{metric: {"value", "bound", "ok"}} for every target (NaN fails)."""
    out = {}
    for k, bound in targets.items():
        v = float(metrics.get(k, float("nan")))
        out[k] = {"value": v, "bound": bound, "ok": bool(np.isfinite(v) and v <= bound)}
    return out


def _cell(fmt: str, v) -> str:
    width = len(fmt.format(0))
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "—".rjust(width)
    return fmt.format(v)


def format_table(rows: list[tuple[str, str, dict]], title: str = "", columns=COLUMNS) -> str:
    """rows: (scene, label, metrics) → an aligned text table (accuracy/completeness in voxels)."""
    w0 = max([5] + [len(r[0]) for r in rows])
    w1 = max([6] + [len(r[1]) for r in rows])
    head = f"{'scene':{w0}}  {'method':{w1}}  " + "  ".join(h.rjust(len(f.format(0))) for _, h, f in columns)
    lines = ([title] if title else []) + [head, "-" * len(head)]
    for scene, label, m in rows:
        cells = "  ".join(_cell(f, m.get(k)) for k, _, f in columns)
        err = f"  error: {m['error']}" if m.get("error") else ""
        lines.append(f"{scene:{w0}}  {label:{w1}}  {cells}{err}")
    return "\n".join(lines)


def format_targets(checks: dict) -> str:
    parts = [f"{k.replace('_vox', '')} {c['value']:.3f} ≤ {c['bound']:g} {'ok' if c['ok'] else 'FAILS'}"
             for k, c in checks.items()]
    return "targets (trained, mean over scenes, voxels): " + "; ".join(parts)


# --------------------------------------------------------------------------- the ablation


def ablation_settings(nv_max: int = BASE["nv"]) -> list[dict]:
    """The paper's post-processing ablation: τ × γ at constant threshold, then β at γ = 0.8,
    then N_v ≤ nv_max (the run's N_v: a cache holds that many pairs) at τ = 0.7, γ = 0.8."""
    out = [{"tau": t, "gamma": g, "beta": None} for t in TAUS for g in GAMMAS]
    out += [{"tau": 0.7, "gamma": 0.8, "beta": b} for b in BETAS]
    # N_v (paper Fig. 7) at the defaults: fewer of the run's pairs, re-fused from the cache
    out += [{"tau": 0.7, "gamma": 0.8, "beta": None, "nv": n} for n in NVS if n <= nv_max]
    # the points at voxel centres (the paper's output) instead of sub-voxel positions
    out += [{"tau": 0.7, "gamma": 0.8, "beta": None, "subvoxel": False}]
    return out


def tuning_settings() -> list[dict]:
    """The constant-threshold grid τ × γ a baseline is tuned over."""
    return [{"tau": t, "gamma": g, "beta": None} for t in TAUS for g in GAMMAS]


def best_setting(rows: list[dict], key: str = "fscore_1vox") -> dict:
    """The row with the highest `key` (NaN counts as worst; the first of equals wins)."""
    return max(rows, key=lambda r: r[key] if np.isfinite(r.get(key, np.nan)) else -np.inf)


def setting_label(s: dict) -> str:
    if s.get("subvoxel") is False:
        return f"voxel centres τ={s['tau']:g} γ={s['gamma']:g}"
    if s.get("nv") is not None:
        return f"N_v={int(s['nv'])} τ={s['tau']:g} γ={s['gamma']:g}"
    if s.get("beta") is not None:
        return f"adaptive β={s['beta']:g} γ={s['gamma']:g}"
    return f"τ={s['tau']:g} γ={s['gamma']:g}"


def ablate_cache(cache_path: str, ref: Reference, settings: list[dict], nv: int = BASE["nv"],
                 surface: Reference | None = None) -> list[dict]:
    """Re-threshold one run's result cache for every setting (no network) and measure each
    (accuracy against `surface` when given, see measure)."""
    from surfacenet_addon.job import Params
    from surfacenet_addon.io.result_cache import load_cache
    from surfacenet_addon.extraction.surface_extraction import Extractor

    ex = Extractor(load_cache(cache_path))
    rows = []
    for s in settings:
        t0 = time.perf_counter()
        surf = ex.extract(Params(tau=s["tau"], gamma=s["gamma"], beta=s["beta"], nv=s.get("nv") or nv,
                                 subvoxel=s.get("subvoxel", True)))
        secs = time.perf_counter() - t0
        m = measure(surf.points, ref, surface=surface)
        m["seconds"] = secs
        rows.append({**s, **m})
    return rows


# --------------------------------------------------------------------------- NeRF silhouettes


def silhouette_fraction(points: np.ndarray, cameras, masks, dilate_px=None) -> dict:
    """How many points project inside the silhouettes.

    points: (N, 3); cameras: Camera list; masks: per camera (H, W) bool silhouettes;
    dilate_px: per camera a radius the silhouette is grown by first (None: 0).
    Returns {"inside_all": fraction of points inside every view's silhouette (a point outside
    an image counts as outside), "mean_per_view": mean over views of the fraction inside}.
    """
    import cv2

    points = np.asarray(points, np.float64).reshape(-1, 3)
    n = len(points)
    if n == 0:
        return {"inside_all": float("nan"), "mean_per_view": float("nan"), "points": 0}
    inside_all = np.ones(n, bool)
    per_view = []
    for v, (cam, mask) in enumerate(zip(cameras, masks)):
        m = mask.astype(np.uint8)
        r = 0 if dilate_px is None else int(dilate_px[v])
        if r > 0:
            m = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
        uv, depth = cam.project(points)
        u, vv = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
        ok = (depth > 0) & (u >= 0) & (u < cam.width) & (vv >= 0) & (vv < cam.height)
        inside = np.zeros(n, bool)
        inside[ok] = m[vv[ok], u[ok]] > 0
        inside_all &= inside
        per_view.append(inside.mean())
    return {"inside_all": float(inside_all.mean()), "mean_per_view": float(np.mean(per_view)), "points": n}


def visual_hull_bbox(cameras, masks, half_size: float = 2.0, n: int = 64, pad_cells: float = 1.0) -> np.ndarray:
    """(6,) bounds of the visual hull of the silhouettes, carved on an n³ grid of the cube
    [-half_size, half_size]³ and padded by pad_cells cells (a hull holds the object)."""
    axis = np.linspace(-half_size, half_size, n)
    pts = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    keep = np.ones(len(pts), bool)
    for cam, mask in zip(cameras, masks):
        uv, depth = cam.project(pts)
        u, v = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
        ok = (depth > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        inside = np.zeros(len(pts), bool)
        inside[ok] = mask[v[ok], u[ok]]
        keep &= inside
    if not keep.any():
        raise ValueError("the silhouettes carve nothing: no point lies inside every view")
    cell = axis[1] - axis[0]
    kept = pts[keep]
    return np.concatenate([kept.min(0) - pad_cells * cell, kept.max(0) + pad_cells * cell])


def evenly_spaced(names: list[str], k: int) -> list[str]:
    """k of the names, evenly spread over the list (all of them when k ≥ len)."""
    if k >= len(names):
        return list(names)
    return [names[int(i)] for i in np.round(np.linspace(0, len(names) - 1, k)).astype(int)]


def nerf_check(path: str, out_dir: str, weights: str | None, n_views: int = 30, grid: int = 160,
               threads: int | None = None, device: str = "auto", log=None, method: str = "trained",
               settings: dict | None = None) -> dict:
    """Reconstruct the NeRF scene from n_views views (with `method`, trained or one of
    VARIANTS; settings: τ, γ, N_v, cube_size and further CLI "args", BASE where left out) and
    measure its silhouette fraction."""
    from surfacenet_addon.io.datasets import load_dataset
    from surfacenet_addon.io.images import load_image_with_alpha
    from surfacenet_addon.io.ply import read_ply

    log = log or (lambda m: None)
    if not os.path.isdir(path):
        return {"skipped": f"{path} not found"}
    ds = load_dataset(path, "nerf")
    cams = ds.cameras
    masks = []
    for c in cams:
        _, alpha = load_image_with_alpha(c.image_path)
        if alpha is None:
            return {"skipped": f"{c.image_path} has no alpha channel"}
        masks.append(alpha > 127)
    bbox = visual_hull_bbox(cams, masks)
    voxel = float(f"{float((bbox[3:] - bbox[:3]).max()) / grid * 1.0005:.4g}")
    views = evenly_spaced([c.name for c in cams], n_views)
    out_ply = os.path.join(out_dir, "nerf", f"lego_{method}.ply")
    os.makedirs(os.path.dirname(out_ply), exist_ok=True)
    cmd = settings_command(path, out_ply, method, weights, settings, threads, fmt="nerf", device=device,
                           extra=["--views", ",".join(views), "--bbox", *map(repr, bbox.tolist()),
                                  "--voxel-size", repr(voxel)])
    report = run_reconstruction(cmd, out_ply, log)
    res = {"dataset": path, "views_used": views, "bbox": bbox.tolist(), "voxel_size": voxel,
           "report": {k: report.get(k) for k in ("points", "seconds", "wall_s", "device", "precision", "error")}}
    if "error" in report:
        return res
    pts = read_ply(out_ply)[0]
    # One voxel's footprint: half the voxel diagonal at the nearest depth of the volume.
    corners = np.array([[x, y, z] for x in bbox[[0, 3]] for y in bbox[[1, 4]] for z in bbox[[2, 5]]])
    dil = []
    for c in cams:
        depth = max(1e-6, float((corners @ c.R.T + c.t)[:, 2].min()))
        dil.append(math.ceil(0.5 * math.sqrt(3) * c.K[0, 0] * voxel / depth))
    strict = silhouette_fraction(pts, cams, masks)
    tol = silhouette_fraction(pts, cams, masks, dil)
    res.update({"points": int(len(pts)), "views_checked": len(cams), "inside_all": strict["inside_all"],
                "inside_all_within_voxel": tol["inside_all"], "mean_per_view": strict["mean_per_view"],
                "dilation_px": [int(min(dil)), int(max(dil))], "seconds": report.get("seconds", {}).get("total")})
    return res


def format_nerf(res: dict) -> str:
    if "skipped" in res:
        return f"nerf_synthetic_lego: skipped ({res['skipped']})"
    if "inside_all" not in res:
        return f"nerf_synthetic_lego: reconstruction failed: {res['report'].get('error')}"
    return (f"nerf_synthetic_lego ({len(res['views_used'])} views, voxel {res['voxel_size']:g}): {res['points']:,} points, "
            f"{100 * res['inside_all']:.1f} % inside every one of the {res['views_checked']} silhouettes "
            f"({100 * res['inside_all_within_voxel']:.1f} % within a voxel's footprint, "
            f"{res['dilation_px'][0]}–{res['dilation_px'][1]} px), {res['seconds']:.0f} s")


# --------------------------------------------------------------------------- the whole run


def validate(scenes: list[str], out: str, weights: str | None, ablation: bool = False, nerf: str | None = None,
             threads: int | None = None, device: str = "auto", methods=METHODS, log=None,
             nerf_views: int = 30, nerf_grid: int = 160, tune: bool = True) -> dict:
    """Run everything; returns the summary dict (also written to out/summary.json)."""
    from surfacenet_addon.job import load_job
    from surfacenet_addon.io.ply import read_ply
    from surfacenet_addon.network.weights import default_weights_path

    log = log or (lambda m: None)
    os.makedirs(out, exist_ok=True)
    weights = os.path.abspath(weights) if weights else None
    tmp = tempfile.mkdtemp(prefix="surfacenet_validate_")
    summary = {"weights": weights or default_weights_path() or "shipped", "params": dict(BASE), "threads": threads,
               "device": device, "scenes": {}, "targets": TARGETS}
    try:
        w_untrained = untrained_weights(weights, os.path.join(tmp, "untrained.pt")) if "untrained" in methods else None
        table, abl_rows, s64_rows = [], {}, []
        for scene in scenes:
            name = os.path.basename(scene)
            job = load_job(scene)
            ref, surface = load_scene_references(scene, job.voxel_size)
            entry = {"voxel_size": job.voxel_size, "reference_points": ref.count, "views": len(job.cameras),
                     "methods": {}}
            for method in methods:
                ply = os.path.join(out, name, f"{method}.ply")
                os.makedirs(os.path.dirname(ply), exist_ok=True)
                w = w_untrained if method == "untrained" else weights  # variants: the trained weights
                rep = run_reconstruction(reconstruct_command(scene, ply, method, w, threads=threads, device=device), ply, log)
                m = {} if "error" in rep else measure(read_ply(ply)[0], ref, surface=surface)
                row = row_of(m, rep)
                entry["methods"][method] = {"metrics": row, "report": rep}
                table.append((name, method, row))
                log(format_table([(name, method, row)]).splitlines()[-1])
            if tune:
                for method in (m for m in BASELINES if m in entry["methods"]):
                    e = entry["methods"][method]
                    if "error" in e["report"]:
                        continue
                    best = best_setting(ablate_cache(os.path.join(out, name, f"{method}.npz"), ref, tuning_settings(),
                                                     surface=surface))
                    # the run's time: re-thresholding its cache costs next to nothing
                    best["extract_seconds"], best["seconds"] = best["seconds"], e["metrics"].get("seconds")
                    e["tuned"] = best
                    table.append((name, method + "*", e["tuned"]))
                    log(format_table([(name, method + "*", e["tuned"])]).splitlines()[-1])
            trained_ok = "trained" in entry["methods"] and "error" not in entry["methods"]["trained"]["report"]
            if ablation and trained_ok:
                cache = os.path.join(out, name, "trained.npz")
                abl_rows[name] = ablate_cache(cache, ref, ablation_settings(), surface=surface)
                ply = os.path.join(out, name, "trained_s64.ply")
                rep = run_reconstruction(reconstruct_command(scene, ply, "trained", weights, cube_size=64,
                                                             threads=threads, device=device), ply, log)
                m = {} if "error" in rep else measure(read_ply(ply)[0], ref, surface=surface)
                s64_rows.append((name, row_of(m, rep)))
                entry["ablation"] = {"settings": abl_rows[name], "s64": {"metrics": s64_rows[-1][1], "report": rep}}
            summary["scenes"][name] = entry
            _write(summary, out)

        summary["aggregate"] = {}
        text = []
        if summary["scenes"]:
            for method in methods:
                rows = [e["methods"][method]["metrics"] for e in summary["scenes"].values() if method in e["methods"]]
                summary["aggregate"][method] = aggregate(rows)
                table.append(("mean", method, summary["aggregate"][method]))
                tuned = [e["methods"][method]["tuned"] for e in summary["scenes"].values()
                         if "tuned" in e["methods"].get(method, {})]
                if tuned:
                    summary["aggregate"][method + "*"] = aggregate(tuned)
                    table.append(("mean", method + "*", summary["aggregate"][method + "*"]))
            notes = ["— : no points (in some scene, for a mean): no distance to average"]
            if any(m + "*" in summary["aggregate"] for m in BASELINES):
                notes.append(TUNED_NOTE)
            text.append(format_table(table, "SurfaceNet validation (accuracy and completeness in voxels; τ=0.7, "
                                            "γ=0.8, N_v=5, s=32)") + "\n" + "\n".join(notes))
        if "trained" in methods and summary["scenes"]:
            summary["target_check"] = check_targets(summary["aggregate"]["trained"])
            text.append(format_targets(summary["target_check"]))
        if ablation and abl_rows:
            settings = ablation_settings()
            agg = []
            for i, s in enumerate(settings):
                a = aggregate([rows[i] for rows in abl_rows.values()])
                agg.append({**s, **a})
            summary["ablation"] = {"settings": agg}
            text.append(format_table([("mean", setting_label(a), a) for a in agg],
                                     f"Ablation on the trained run's cache (mean over {len(abl_rows)} scenes)"))
            s32 = aggregate([summary["scenes"][n]["methods"]["trained"]["metrics"] for n, _ in s64_rows])
            s64 = aggregate([r for _, r in s64_rows])
            summary["ablation"]["cube_size"] = {"32": s32, "64": s64}
            text.append(format_table([(n, "s=32", summary["scenes"][n]["methods"]["trained"]["metrics"]) for n, _ in s64_rows]
                                     + [(n, "s=64", r) for n, r in s64_rows]
                                     + [("mean", "s=32", s32), ("mean", "s=64", s64)],
                                     "Cube size (trained, τ=0.7, γ=0.8)"))
        if nerf:
            summary["nerf"] = nerf_check(nerf, out, weights, nerf_views, nerf_grid, threads=threads, device=device, log=log)
            text.append(format_nerf(summary["nerf"]))
        summary["table"] = "\n\n".join(text)
        _write(summary, out)
        with open(os.path.join(out, "table.txt"), "w") as f:
            f.write(summary["table"] + "\n")
        return summary
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _write(summary: dict, out: str) -> None:
    path = os.path.join(out, "summary.json")
    with open(path + ".tmp", "w") as f:
        json.dump(summary, f, indent=1, default=float)
    os.replace(path + ".tmp", path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", default=DEFAULT_SCENES,
                   help="a scene folder, or a folder of them (default: runs/cycles_val); 'none' with --nerf")
    p.add_argument("--weights", default=None, help="weights to validate (default: the shipped weights)")
    p.add_argument("--out", default=DEFAULT_OUT, help="folder for the runs, summary.json and table.txt")
    p.add_argument("--ablation", action="store_true", help="τ × γ, β and s = 32 vs 64")
    p.add_argument("--nerf", nargs="?", const=DEFAULT_NERF, default=None,
                   help="also measure the lego silhouettes (default path: ../shared/data/nerf_synthetic_lego)")
    p.add_argument("--nerf-views", type=int, default=30, help="views the lego is reconstructed from")
    p.add_argument("--nerf-grid", type=int, default=160,
                   help="voxels along the lego's longest side (160: a voxel spans ~4 px at 800×800)")
    p.add_argument("--methods", default=",".join(METHODS), help=f"comma-separated, of {','.join(METHODS + tuple(VARIANTS))}")
    p.add_argument("--no-tune", action="store_true",
                   help="leave out the baselines' rows at their best τ × γ (re-thresholded from their caches)")
    p.add_argument("--threads", type=int, default=None, help="torch threads per run (default: all cores)")
    p.add_argument("--device", default="auto")
    a = p.parse_args(argv)
    methods = tuple(m.strip() for m in a.methods.split(",") if m.strip())
    bad = [m for m in methods if m not in METHODS and m not in VARIANTS]
    if bad:
        p.error(f"unknown method(s) {', '.join(bad)}")
    if a.weights is None and any(m != "photo-consistency" for m in methods):
        from surfacenet_addon.network.weights import default_weights_path

        if default_weights_path() is None:
            print("error: no trained weights are shipped with this build; pass --weights PATH", file=sys.stderr)
            return 2
    if a.weights and not os.path.isfile(a.weights):
        print(f"error: weights file not found: {a.weights}", file=sys.stderr)
        return 2
    scenes = find_scenes(a.scenes)
    if not scenes and not a.nerf:
        print(f"error: no scenes (job.json + reference.npy) in {a.scenes}; make them with "
              ".venv/bin/python benchmarks/cycles_scenes.py (or give --nerf alone)", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    summary = validate(scenes, os.path.abspath(a.out), a.weights, a.ablation, a.nerf, a.threads, a.device, methods,
                       log=lambda m: print(m, file=sys.stderr, flush=True), nerf_views=a.nerf_views,
                       nerf_grid=a.nerf_grid, tune=not a.no_tune)
    print(summary["table"])
    print(f"\n{len(scenes)} scenes in {time.perf_counter() - t0:.0f} s; wrote {os.path.join(a.out, 'summary.json')}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
