"""Score weights on the validation suite, beside the shipped weights and the baselines.

    .venv-backend/bin/python benchmarks/suite_score.py --weights W --out runs/suite_scores/NAME
        [--suite runs/suite] [--split dev|test|all] [--baselines] [--no-shipped]
        [--real] [--dtu] [--threads 2] [--tau T] [--gamma G] [--nv N] [--cli="OPTIONS"]
        [--sweep [--sweep-tau 0.5,0.6 --sweep-gamma 0.6,0.8]]

Every scene of the suite (benchmarks/suite_render.py) in the split is reconstructed through
the CLI with the product's defaults (validation.BASE: run_config.Params' τ, γ, N_v; s 32,
visibility pass, sub-voxel points), or with the settings given (--tau, --gamma, --nv, and
--cli="..." for any further reconstruct option, e.g. --cli="--first-pass-nv 2"), by
    weights             the given weights (left out: only the shipped ones are scored),
    shipped             the shipped weights (unless --no-shipped, or W is the shipped file),
and with --baselines also
    untrained           a randomly initialised network of W's width (seed 0),
    photo-consistency   the classical baseline at the same τ, γ.
Each result is measured like DTU (benchmarks/validate.measure): accuracy and precision
against the whole surface (surface.npy), completeness and recall against the surface at
least two views see (reference.npy); F@1 voxel, mean / median accuracy and completeness in
voxels. The table gives every scene, then per half (dev, test) the mean of each kind and of
the half; OUT/summary.json holds it all, OUT/table.txt the table (OUT/table.md the means
in Markdown).

Resumable: each (scene, method) result is cached as OUT/SCENE/METHOD.json with the weights'
SHA-256, the scene's job.json hash, the settings and a hash of the package's code; a rerun reuses what matches, here or in a sibling
folder of OUT (so the shipped weights are reconstructed once for all score folders), and
reconstructs the rest. --split dev scores the dev half only (choose on it); report the
test half.

--sweep then re-thresholds each scored scene's result cache (no network) over a τ × γ grid
and prints the best settings' mean F per kind (rethreshold_sweep.py; OUT/sweep_METHOD.json).

--real adds the real-photo checks for the given (or shipped) weights: Middlebury dino and
temple (the share of points on the object: inside every view's silhouette, the photos'
dark backdrop thresholded, within a voxel's footprint) and NeRF lego (the share inside every
alpha silhouette, benchmarks/validate.nerf_check); --dtu reconstructs DTU scan 9 too, for its
picture (benchmarks/render_points.py, the Blender venv). All from ../shared/data, skipped
where absent; on the 2-core machine they cost far more than the suite (tens of minutes).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
import time

import numpy as np

from benchmarks.evaluation import rethreshold_sweep as RS
from benchmarks.evaluation import suite_spec
from benchmarks.evaluation import validation as V
from surfacenet_addon.run_config import RunConfig

ROOT = V.ROOT
BENCHMARKS = os.path.join(ROOT, "benchmarks")

DEFAULT_SUITE = os.path.join(ROOT, "runs", "suite")
DATA = os.path.join(ROOT, "..", "shared", "data")
METRICS = ("precision_1vox", "recall_1vox", "fscore_1vox", "accuracy_mean_vox", "accuracy_median_vox", "completeness_mean_vox",
           "completeness_median_vox", "points", "seconds")
COLUMNS = (
    ("precision_1vox", "P@1vox", "{:6.3f}"),
    ("recall_1vox", "R@1vox", "{:6.3f}"),
    ("fscore_1vox", "F@1vox", "{:6.3f}"),
    ("accuracy_mean_vox", "acc mean", "{:8.2f}"),
    ("accuracy_median_vox", "acc med", "{:7.2f}"),
    ("completeness_mean_vox", "compl mean", "{:10.2f}"),
    ("completeness_median_vox", "compl med", "{:9.2f}"),
    ("points", "points", "{:7.0f}"),
    ("seconds", "seconds", "{:7.0f}"),
)


# --------------------------------------------------------------------------- keys and cache


def file_sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def source_sha256(root: str = os.path.join(ROOT, "surfacenet_addon")) -> str:
    """Hash of the reconstruction code: every .py file under root, by relative path and
    content. Part of a result's cache key, so that a scoring after a code change runs again
    instead of reusing what the old code made."""
    h = hashlib.sha256()
    for folder, dirs, files in sorted(os.walk(root)):
        dirs.sort()
        for name in sorted(f for f in files if f.endswith(".py")):
            path = os.path.join(folder, name)
            h.update(os.path.relpath(path, root).encode() + b"\0")
            h.update(file_sha256(path).encode())
    return h.hexdigest()


def run_settings(tau: float | None = None, gamma: float | None = None, nv: int | None = None,
                 args: list[str] | None = None) -> dict:
    """The settings every reconstruction of a scoring runs with (and its results' cache key):
    the product's defaults (validation.BASE) where not given, the visibility pass's first-run
    pairs (the CLI's default, or what `args` say), whether the backdrop test runs, and `args`, further CLI options (e.g.
    ["--first-pass-nv", "2"]), left out when there are none. ValueError for a --first-pass-nv
    without a whole number after it."""
    s = dict(V.BASE)
    s.update({k: v for k, v in (("tau", tau), ("gamma", gamma), ("nv", nv)) if v is not None})
    args = list(args or [])
    first = RunConfig.first_pass_nv
    if "--first-pass-nv" in args:
        given = args[args.index("--first-pass-nv") + 1:][:1]
        if not (given and given[0].isdigit()):
            raise ValueError(f"--cli: --first-pass-nv needs a number after it, got {' '.join(args)!r}")
        first = int(given[0])
    s["first_pass_nv"] = None if "--no-visibility-pass" in args else min(first or s["nv"], s["nv"])
    # In the key, so that results from before the backdrop test are not taken for its own.
    s["backdrop_hull"] = RunConfig.backdrop_hull and "--no-backdrop-hull" not in args
    s["verify"] = RunConfig.verify and "--no-verify" not in args
    if args:
        s["args"] = args
    return s


def result_key(method: str, weights_sha: str | None, job_sha: str, settings: dict | None = None,
               code_sha: str | None = None) -> dict:
    """What a cached result must match to be reused: the method (for a network, its weights'
    hash), the scene's job.json hash, the reconstruction settings (run_settings) and the code
    (source_sha256, computed when not given)."""
    return {"method": "photo-consistency" if method == "photo-consistency" else "surfacenet",
            "weights_sha256": weights_sha if method != "photo-consistency" else None,
            "untrained": method == "untrained", "job_sha256": job_sha, "params": settings or run_settings(),
            "code_sha256": code_sha or source_sha256()}


def find_cached(out: str, scene: str, label: str, key: dict) -> dict | None:
    """A cached result with this key: OUT/SCENE/LABEL.json first, then any sibling score
    folder's OUT/../*/SCENE/*.json; "path" says which file. None if there is none."""
    own = os.path.join(out, scene, f"{label}.json")
    candidates = [own]
    parent = os.path.dirname(os.path.abspath(out))
    if os.path.isdir(parent):
        for d in sorted(os.listdir(parent)):
            folder = os.path.join(parent, d, scene)
            if os.path.isdir(folder) and os.path.abspath(os.path.join(parent, d)) != os.path.abspath(out):
                candidates += [os.path.join(folder, f) for f in sorted(os.listdir(folder)) if f.endswith(".json")]
    for path in candidates:
        try:
            with open(path) as f:
                res = json.load(f)
        except (OSError, ValueError):
            continue
        if res.get("key") == key and "metrics" in res:
            return dict(res, path=path)
    return None


# --------------------------------------------------------------------------- aggregation


def mean_rows(rows: list[dict]) -> dict:
    """Mean of each metric over rows (NaN where a row has none: no points, no distance)."""
    out = {}
    for k in METRICS:
        vals = [float(r.get(k, float("nan"))) for r in rows]
        out[k] = float(np.mean(vals)) if vals and all(math.isfinite(v) for v in vals) else float("nan")
    out["scenes"] = len(rows)
    return out


def summarise(results: dict, specs: list[dict], methods: list[str]) -> dict:
    """{split: {method: {"kinds": {kind: means}, "all": means}}} over the scored scenes.

    results: {scene name: {method: metrics}}; specs: suite_spec scene dicts.
    """
    out = {}
    for split in suite_spec.SPLITS:
        in_split = [s for s in specs if s["split"] == split and s["name"] in results]
        if not in_split:
            continue
        out[split] = {}
        for m in methods:
            rows = {s["name"]: results[s["name"]][m] for s in in_split if m in results[s["name"]]}
            if not rows:
                continue
            kinds = {}
            for kind in suite_spec.KINDS:
                kr = [rows[s["name"]] for s in in_split if s["kind"] == kind and s["name"] in rows]
                if kr:
                    kinds[kind] = mean_rows(kr)
            out[split][m] = {"kinds": kinds, "all": mean_rows(list(rows.values()))}
    return out


def _cell(fmt: str, v) -> str:
    width = len(fmt.format(0))
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—".rjust(width)
    return fmt.format(v)


def format_rows(rows: list[tuple[str, str, dict]], title: str) -> str:
    w0 = max([5] + [len(r[0]) for r in rows])
    w1 = max([6] + [len(r[1]) for r in rows])
    head = f"{'scene':{w0}}  {'method':{w1}}  " + "  ".join(h.rjust(len(f.format(0))) for _, h, f in COLUMNS)
    lines = [title, head, "-" * len(head)]
    for a, b, m in rows:
        err = f"  error: {m['error']}" if m.get("error") else ""
        lines.append(f"{a:{w0}}  {b:{w1}}  " + "  ".join(_cell(f, m.get(k)) for k, _, f in COLUMNS) + err)
    return "\n".join(lines)


def settings_label(settings: dict) -> str:
    """τ 0.6, γ 0.6, N_v 3 (first run 2), s 32 (and any further CLI options): a table's
    settings line."""
    first = settings.get("first_pass_nv")
    text = (f"τ {settings['tau']:g}, γ {settings['gamma']:g}, N_v {settings['nv']}"
            f"{f' (first run {first})' if first else ''}, s {settings['cube_size']}")
    return text + "".join(f", {a}" if a.startswith("--") else f" {a}" for a in settings.get("args", []))


def format_summary(results: dict, specs: list[dict], methods: list[str], settings: dict | None = None) -> str:
    """The scene table, then each half's per-kind and overall means."""
    rows = [(s["name"], m, results[s["name"]][m]) for s in specs if s["name"] in results for m in methods
            if m in results[s["name"]]]
    parts = [format_rows(rows, "Validation suite, every scene (accuracy, completeness in voxels; "
                               f"{settings_label(settings or run_settings())})")]
    for split, by_method in summarise(results, specs, methods).items():
        agg = []
        for kind in suite_spec.KINDS:
            for m in methods:
                if kind in by_method.get(m, {}).get("kinds", {}):
                    agg.append((kind, m, by_method[m]["kinds"][kind]))
        agg += [("mean", m, by_method[m]["all"]) for m in methods if m in by_method]
        n = max(v["all"]["scenes"] for v in by_method.values())
        parts.append(format_rows(agg, f"{split} half: mean per kind and over its {n} scenes"))
    parts.append("— : no points (in some scene, for a mean): no distance to average")
    return "\n\n".join(parts)


def format_markdown(halves: dict, methods: list[str]) -> str:
    """Each half's per-kind and overall means as a Markdown table (for docs/MODEL_CARD.md)."""
    lines = ["| half | kind | method | P@1 voxel | R@1 voxel | F@1 voxel | acc mean / median | compl mean / median | scenes |",
             "|---|---|---|---|---|---|---|---|---|"]

    def num(v, f):
        return "—" if v is None or not math.isfinite(v) else f.format(v)

    for split, by_method in halves.items():
        for kind in list(suite_spec.KINDS) + ["mean"]:
            for m in methods:
                r = by_method.get(m, {}).get("all") if kind == "mean" else by_method.get(m, {}).get("kinds", {}).get(kind)
                if r is None:
                    continue
                label = f"**{kind}**" if kind == "mean" else kind
                lines.append(f"| {split} | {label} | {m} | {num(r.get('precision_1vox'), '{:.3f}')} | "
                             f"{num(r.get('recall_1vox'), '{:.3f}')} | {num(r['fscore_1vox'], '{:.3f}')} | "
                             f"{num(r['accuracy_mean_vox'], '{:.2f}')} / {num(r['accuracy_median_vox'], '{:.2f}')} | "
                             f"{num(r['completeness_mean_vox'], '{:.2f}')} / {num(r['completeness_median_vox'], '{:.2f}')} | "
                             f"{r['scenes']} |")
    return "\n".join(lines)


def write_picture(path: str, points: np.ndarray, refs: tuple, scene: str, title: str) -> None:
    """The scene's error picture (error_picture.py) from its middle camera, at path (PNG)."""
    import cv2

    from benchmarks.evaluation import error_picture as EP
    from surfacenet_addon.job import load_job

    seen, surface = refs
    job = load_job(scene)
    img = EP.error_picture(points, (surface or seen).points, seen.points, seen.voxel_size,
                           EP.picture_camera(job.cameras), title=title)
    cv2.imwrite(path, img)


# --------------------------------------------------------------------------- real photos


def dark_backdrop_masks(images: list[np.ndarray], threshold: int = 40, close_px: int = 7) -> list[np.ndarray]:
    """Silhouettes of an object photographed against a dark backdrop (Middlebury's black
    cloth): pixels brighter than `threshold` (max over channels), closed by close_px and with
    only the largest connected part kept."""
    import cv2

    out = []
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close_px, close_px))
    for img in images:
        bright = (img.max(axis=2) if img.ndim == 3 else img) > threshold
        m = cv2.morphologyEx(bright.astype(np.uint8), cv2.MORPH_CLOSE, kernel)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        if n > 1:
            big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
            m = (lab == big).astype(np.uint8)
        out.append(m > 0)
    return out


#: Brightness above which a Middlebury pixel is the object (max over channels, 0-255): the
#: dino's plaster is lit down to ~45 in its shadows; the temple's backdrop has a dim brown fold
#: (up to ~75) beside the brighter stone. Chosen by looking at the masks of the first views.
BACKDROP_THRESHOLD = {"dino": 40, "temple": 80}


def middlebury_check(par: str, out_dir: str, weights: str | None, threads: int | None, log=None,
                     threshold: int | None = None, settings: dict | None = None) -> dict:
    """Reconstruct a Middlebury sparse ring at 0.5 mm voxels with `settings` (run_settings;
    the defaults when None) and measure the share of points on the object (inside every
    view's dark-backdrop silhouette, strictly and within a voxel's footprint). threshold: the
    backdrop's (default BACKDROP_THRESHOLD by the set's name, else 40)."""
    from surfacenet_addon.io.datasets import load_dataset
    from surfacenet_addon.io.images import load_image
    from surfacenet_addon.io.ply import read_ply

    if not os.path.isfile(par):
        return {"skipped": f"{par} not found"}
    name = os.path.basename(par).split("_")[0]
    threshold = threshold or next((t for k, t in BACKDROP_THRESHOLD.items() if name.startswith(k)), 40)
    ply = os.path.join(out_dir, "real", f"{name}.ply")
    os.makedirs(os.path.dirname(ply), exist_ok=True)
    voxel = 0.0005
    cmd = V.settings_command(par, ply, "trained", weights, settings or run_settings(), threads,
                             extra=["--voxel-size", repr(voxel)], fmt="middlebury")
    rep = V.run_reconstruction(cmd, ply, log)
    res = {"dataset": par, "voxel_size": voxel, "backdrop_threshold": threshold, "report": {k: rep.get(k) for k in ("points", "seconds", "error")}}
    if "error" in rep:
        return res
    ds = load_dataset(par, "middlebury")
    masks = dark_backdrop_masks([load_image(c.image_path) for c in ds.cameras], threshold)
    pts = read_ply(ply)[0]
    dil = [max(1, math.ceil(0.5 * math.sqrt(3) * c.K[0, 0] * voxel / max(1e-6, float(np.median((pts @ c.R.T + c.t)[:, 2])))))
           for c in ds.cameras] if len(pts) else [1] * len(ds.cameras)
    strict = V.silhouette_fraction(pts, ds.cameras, masks)
    tol = V.silhouette_fraction(pts, ds.cameras, masks, dil)
    res.update({"points": int(len(pts)), "on_object": tol["inside_all"], "on_object_strict": strict["inside_all"],
                "dilation_px": [int(min(dil)), int(max(dil))], "seconds": rep.get("seconds", {}).get("total")})
    return res


def dtu_picture(out_dir: str, weights: str | None, threads: int | None, log=None, settings: dict | None = None) -> dict:
    """Reconstruct DTU scan 9 (1 mm voxels, with `settings`: the defaults when None) and
    render its picture from the first photo's camera with the Blender venv."""
    path = os.path.join(DATA, "dtu_scan9")
    if not os.path.isdir(path):
        return {"skipped": f"{path} not found"}
    ply = os.path.join(out_dir, "real", "dtu_scan9.ply")
    os.makedirs(os.path.dirname(ply), exist_ok=True)
    cmd = V.settings_command(path, ply, "trained", weights, settings or run_settings(), threads,
                             extra=["--voxel-size", "1.0"], fmt="dtu")
    rep = V.run_reconstruction(cmd, ply, log)
    res = {"report": {k: rep.get(k) for k in ("points", "seconds", "error")}}
    if "error" in rep:
        return res
    png = os.path.join(out_dir, "real", "dtu_scan9.png")
    bpy_python = os.path.join(ROOT, ".venv", "bin", "python")
    proc = subprocess.run([bpy_python, os.path.join(BENCHMARKS, "render_points.py"), ply, "--out", png, "--dataset", path,
                           "--format", "dtu", "--view", "0", "--samples", "8"], cwd=ROOT, capture_output=True, text=True)
    res["picture"] = png if proc.returncode == 0 else None
    if proc.returncode != 0:
        res["picture_error"] = (proc.stderr or proc.stdout).strip().splitlines()[-1:]
    return res


def format_real(real: dict) -> str:
    lines = ["Real photos"]
    for name in ("dino", "temple"):
        r = real.get(name)
        if r is None:
            continue
        if "on_object" in r:
            lines.append(f"  {name}: {r['points']:,} points, {100 * r['on_object']:.1f} % on the object "
                         f"({100 * r['on_object_strict']:.1f} % strictly inside every silhouette), {r['seconds']:.0f} s")
        else:
            lines.append(f"  {name}: {r.get('skipped') or r['report'].get('error')}")
    if "lego" in real:
        lines.append("  " + V.format_nerf(real["lego"]))
    if "dtu_scan9" in real:
        r = real["dtu_scan9"]
        lines.append(f"  dtu_scan9: {r.get('skipped') or r['report'].get('error') or r.get('picture')}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- the run


def score(suite: str, out: str, weights: str | None, split: str = "all", shipped: bool = True,
          baselines: bool = False, real: bool = False, dtu: bool = False, threads: int | None = None,
          per_kind: int = suite_spec.PER_KIND, log=None, settings: dict | None = None,
          kinds=suite_spec.KINDS) -> dict:
    """Score the suite (see the module docstring) with `settings` (run_settings(); the
    defaults when None); returns the summary (also OUT/summary.json)."""
    from surfacenet_addon.io.ply import read_ply
    from surfacenet_addon.network.weights import default_weights_path

    log = log or (lambda m: None)
    settings = settings or run_settings()
    os.makedirs(out, exist_ok=True)
    shipped_path = default_weights_path()
    weights = os.path.abspath(weights) if weights else None
    methods: dict[str, str | None] = {}  # label → weights path (None: photo-consistency)
    if weights:
        methods["weights"] = weights
    if shipped and shipped_path and not (weights and file_sha256(weights) == file_sha256(shipped_path)):
        methods["shipped"] = shipped_path
    untrained_path = None
    if baselines:
        untrained_path = os.path.join(out, "untrained.pt")
        if not os.path.isfile(untrained_path):
            V.untrained_weights(weights, untrained_path)
        methods["untrained"] = untrained_path
        methods["photo-consistency"] = None
    if not methods:
        raise ValueError("nothing to score: give --weights, keep the shipped weights or add --baselines")
    shas = {m: (file_sha256(w) if w else None) for m, w in methods.items()}
    if "untrained" in shas:  # the same network wherever it is written: key it by what made it
        shas["untrained"] = "untrained-seed0-like-" + file_sha256(weights or shipped_path)
    specs = [s for s in suite_spec.suite_scenes(per_kind, split, kinds)
             if os.path.isfile(os.path.join(suite, s["name"], "reference.npy"))]
    missing = [s["name"] for s in suite_spec.suite_scenes(per_kind, split, kinds) if s not in specs]
    summary = {"suite": os.path.abspath(suite), "split": split, "methods": {m: w for m, w in methods.items()},
               "weights_sha256": shas, "params": settings, "threads": threads, "missing_scenes": missing,
               "scenes": {}}
    results = {}
    code_sha = source_sha256()
    for spec in specs:
        name = spec["name"]
        scene = os.path.join(suite, name)
        job_sha = file_sha256(os.path.join(scene, "job.json"))
        refs = None
        results[name] = {}
        for m, w in methods.items():
            key = result_key(m, shas[m], job_sha, settings, code_sha)
            cached = find_cached(out, name, m, key)
            if cached is None:
                if refs is None:
                    from surfacenet_addon.job import load_job

                    refs = V.load_scene_references(scene, load_job(scene).voxel_size)
                ply = os.path.join(out, name, f"{m}.ply")
                os.makedirs(os.path.dirname(ply), exist_ok=True)
                method = "photo-consistency" if m == "photo-consistency" else "trained"
                rep = V.run_reconstruction(V.settings_command(scene, ply, method, w, settings, threads), ply, log)
                points = None if "error" in rep else read_ply(ply)[0]
                metrics = {} if points is None else V.measure(points, refs[0], surface=refs[1])
                if points is not None:
                    write_picture(os.path.join(out, name, f"{m}.png"), points, refs, scene, f"{name} {m}")
                cached = {"key": key, "metrics": V.row_of(metrics, rep),
                          "report": {k: rep.get(k) for k in ("points", "seconds", "wall_s", "device", "precision",
                                                             "error")}}
                with open(os.path.join(out, name, f"{m}.json"), "w") as f:
                    json.dump(cached, f, indent=1, default=float)
            elif not os.path.isfile(os.path.join(out, name, f"{m}.json")):
                # another score folder's result: a copy here, with its cache for --sweep
                os.makedirs(os.path.join(out, name), exist_ok=True)
                source_cache = os.path.splitext(cached["path"])[0] + ".npz"
                if os.path.isfile(source_cache):
                    shutil.copyfile(source_cache, os.path.join(out, name, f"{m}.npz"))
                with open(os.path.join(out, name, f"{m}.json"), "w") as f:
                    json.dump({k: v for k, v in cached.items() if k != "path"}, f, indent=1, default=float)
            results[name][m] = cached["metrics"]
            log(format_rows([(name, m, cached["metrics"])], "").splitlines()[-1])
        summary["scenes"][name] = {"kind": spec["kind"], "split": spec["split"], "methods": results[name]}
        V._write(summary, out)
    summary["halves"] = summarise(results, specs, list(methods))
    text = [format_summary(results, specs, list(methods), settings)]
    if missing:
        text.append(f"not rendered yet (left out): {', '.join(missing)}")
    if real or dtu:
        w = weights or shipped_path
        summary["real"] = {}
        if real:
            summary["real"]["dino"] = middlebury_check(os.path.join(DATA, "middlebury_dinoSparseRing", "dinoSR_par.txt"),
                                                       out, w, threads, log, settings=settings)
            summary["real"]["temple"] = middlebury_check(
                os.path.join(DATA, "middlebury_templeSparseRing", "templeSR_par.txt"), out, w, threads, log,
                settings=settings)
            summary["real"]["lego"] = V.nerf_check(os.path.join(DATA, "nerf_synthetic_lego"), out, w, threads=threads,
                                                   log=log, settings=settings)
        if dtu:
            summary["real"]["dtu_scan9"] = dtu_picture(out, w, threads, log, settings=settings)
        text.append(format_real(summary["real"]))
    summary["table"] = "\n\n".join(text)
    V._write(summary, out)
    with open(os.path.join(out, "table.txt"), "w") as f:
        f.write(summary["table"] + "\n")
    with open(os.path.join(out, "table.md"), "w") as f:
        f.write(format_markdown(summary["halves"], list(methods)) + "\n")
    return summary


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", default=None, help="weights to score (default: only the shipped ones)")
    p.add_argument("--out", required=True, help="score folder, e.g. runs/suite_scores/NAME (results cached there)")
    p.add_argument("--suite", default=DEFAULT_SUITE, help="the rendered suite (default: runs/suite)")
    p.add_argument("--split", choices=["dev", "test", "all"], default="all")
    p.add_argument("--kinds", default=",".join(suite_spec.KINDS), help="comma-separated kinds to score (default: all)")
    p.add_argument("--per-kind", type=int, default=suite_spec.PER_KIND,
                   help=f"variants per kind the suite was rendered with (default {suite_spec.PER_KIND})")
    p.add_argument("--no-shipped", action="store_true",
                   help="leave out the shipped weights' rows (with --baselines alone: only the baselines)")
    p.add_argument("--baselines", action="store_true", help="also the untrained network and photo-consistency")
    p.add_argument("--real", action="store_true", help="also dino, temple and lego (tens of minutes on 2 cores)")
    p.add_argument("--dtu", action="store_true", help="also reconstruct DTU scan 9 and render its picture")
    p.add_argument("--threads", type=int, default=None, help="torch threads per run (default: all cores)")
    p.add_argument("--tau", type=float, help=f"τ of every run (default {V.BASE['tau']}, the product's)")
    p.add_argument("--gamma", type=float, help=f"γ of every run (default {V.BASE['gamma']})")
    p.add_argument("--nv", type=int, help=f"N_v of every run (default {V.BASE['nv']})")
    p.add_argument("--cli", default="", metavar="OPTIONS",
                   help='further reconstruct options for every run, written with = '
                        '(--cli="--first-pass-nv 2"); part of the cache key')
    p.add_argument("--sweep", action="store_true",
                   help="then re-threshold every scored scene's cache over a τ × γ grid (no network; "
                        "benchmarks/evaluation/rethreshold_sweep.py) and print the best settings")
    p.add_argument("--sweep-tau", default=",".join(map(str, RS.TAUS)), metavar="LIST", help="τ values of --sweep")
    p.add_argument("--sweep-gamma", default=",".join(map(str, RS.GAMMAS)), metavar="LIST", help="γ values of --sweep")
    p.add_argument("--sweep-nv", default="", metavar="LIST", help="N_v values of --sweep (default: the run's N_v)")
    p.add_argument("--sweep-temperature", default="1", metavar="LIST",
                   help="fusion temperatures of --sweep, as ratios to the shipped one (inf: the plain mean)")
    p.add_argument("--sweep-verify", default="", metavar="LIST",
                   help="verification thresholds of --sweep ('off': without verification; default: the product's)")
    p.add_argument("--sweep-share", default="", metavar="LIST",
                   help="verification visibility shares of --sweep (default: the product's)")
    a = p.parse_args(argv)
    try:
        taus, gammas = RS.parse_values(a.sweep_tau, "--sweep-tau"), RS.parse_values(a.sweep_gamma, "--sweep-gamma")
        nvs = tuple(int(v) for v in a.sweep_nv.split(",") if v.strip()) or None
        ratios = tuple(float(v) for v in a.sweep_temperature.split(",") if v.strip())
        verify_mins = RS.parse_verify(a.sweep_verify)
        verify_shares = RS.parse_values(a.sweep_share, "--sweep-share") if a.sweep_share else ()
        if (nvs and min(nvs) < 1) or not ratios or min(ratios) <= 0:
            raise ValueError("--sweep-nv: whole numbers ≥ 1; --sweep-temperature: numbers > 0")
    except ValueError as e:
        p.error(str(e))
    if a.weights and not os.path.isfile(a.weights):
        print(f"error: weights file not found: {a.weights}", file=sys.stderr)
        return 2
    from surfacenet_addon.network.weights import default_weights_path

    if not a.weights and default_weights_path() is None:
        print("error: no trained weights are shipped with this build; pass --weights PATH", file=sys.stderr)
        return 2
    try:
        kinds = [k.strip() for k in a.kinds.split(",") if k.strip()]
        suite_spec.suite_scenes(a.per_kind, a.split, kinds)
    except ValueError as e:
        p.error(str(e))
    if not os.path.isdir(a.suite) or not any(os.path.isfile(os.path.join(a.suite, s["name"], "reference.npy"))
                                            for s in suite_spec.suite_scenes(a.per_kind, a.split, kinds)):
        print(f"error: no {a.split} scenes of the suite in {a.suite}; render them with "
              ".venv/bin/python benchmarks/suite_render.py --out " + a.suite, file=sys.stderr)
        return 2
    if a.no_shipped and not a.weights and not a.baselines:
        print("error: nothing to score: give --weights, leave out --no-shipped or add --baselines", file=sys.stderr)
        return 2
    try:
        settings = run_settings(a.tau, a.gamma, a.nv, a.cli.split())
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    summary = score(a.suite, os.path.abspath(a.out), a.weights, a.split, not a.no_shipped, a.baselines, a.real, a.dtu,
                    a.threads, a.per_kind, log=lambda m: print(m, file=sys.stderr, flush=True), settings=settings,
                    kinds=kinds)
    print(summary["table"])
    if a.sweep:
        for method in summary["methods"]:
            kinds = {name: v["kind"] for name, v in summary["scenes"].items()}
            scenes = RS.load_scenes(a.suite, os.path.abspath(a.out), kinds, method)
            if not scenes:
                print(f"\nno result caches of {method} to re-threshold", file=sys.stderr)
                continue
            rows = RS.sweep(scenes, taus, gammas, settings["nv"], nvs=nvs, temperature_ratios=ratios,
                            verify_mins=verify_mins, verify_shares=verify_shares)
            print("\n" + RS.format_sweep(rows, method))
            print(f"wrote {RS.write_sweep(rows, os.path.abspath(a.out), method)}", file=sys.stderr)
    print(f"\n{len(summary['scenes'])} scenes in {time.perf_counter() - t0:.0f} s; wrote "
          f"{os.path.join(a.out, 'summary.json')}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
