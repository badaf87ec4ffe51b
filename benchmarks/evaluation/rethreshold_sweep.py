"""Choose τ and γ without the network: re-threshold a scoring's result caches over a grid.

Every reconstruction of benchmarks/suite_score.py leaves its result cache beside its points
(OUT/SCENE/METHOD.npz). Extracting the surface again from a cache at another τ, γ is what the
panel's sliders do, and takes seconds, so a whole grid of settings can be measured on the dev
half for the price of one scoring. `suite_score.py --sweep` runs it after the scoring; the
figures it prints are on the half it was given (choose on dev, then report the choice on
test with a real run).

The mean F is over the half's scenes (each kind has the same number of scenes in a half),
measured as the scoring measures (validation.measure).

N_v (at most the pairs a cache holds) and the fusion's softmax temperature sweep from the
cache too: the cache keeps each cube's fusion weights w = softmax(r / T0), so the weights at
temperature T are w^(T0/T), renormalised (the pairs' order, and so which N_v are fused, do
not depend on T; T = inf is the plain mean).
"""
from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os

import numpy as np

from benchmarks.evaluation import suite_spec
from benchmarks.evaluation import validation as V

#: The default grid: τ 0.5-0.75 by 0.05, γ 0.5-0.9 by 0.1.
TAUS = (0.5, 0.55, 0.6, 0.65, 0.7, 0.75)
GAMMAS = (0.5, 0.6, 0.7, 0.8, 0.9)


def parse_values(text: str, name: str) -> tuple[float, ...]:
    """"0.5,0.6" → (0.5, 0.6); ValueError naming the option for anything else or out of [0, 1]."""
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"{name}: a comma-separated list of numbers, got {text!r}") from None
    if not vals or any(not 0.0 <= v <= 1.0 for v in vals):
        raise ValueError(f"{name}: values in [0, 1], got {text!r}")
    return vals


def at_temperature(cache, ratio: float):
    """The cache with its fusion weights at another softmax temperature: ratio = T / T0 (the
    temperature the weights were made at); inf gives every used pair the same weight."""
    if ratio == 1:
        return cache
    w = cache.cube_pair_weights.astype(np.float64)
    used = w > 0
    if math.isinf(ratio):
        new = used.astype(np.float64)
    else:
        new = np.where(used, np.power(np.where(used, w, 1.0), 1.0 / ratio), 0.0)
    total = new.sum(axis=1, keepdims=True)
    new = np.divide(new, total, out=np.zeros_like(new), where=total > 0)
    return dataclasses.replace(cache, cube_pair_weights=new.astype(np.float32))


def unverified(cache):
    """The cache without its verification stage's arrays (a --no-verify run's cache)."""
    return dataclasses.replace(cache, voxel_verified=None, voxel_views=None, voxel_frames=None, voxel_ncc=None, voxel_textured=None,
                               voxel_moved=None, voxel_refined=None)


def parse_verify(text: str) -> tuple:
    """"off,0.3" → (None, 0.3); ValueError for anything else or out of [-1, 1]."""
    out = []
    for v in (v.strip() for v in text.split(",") if v.strip()):
        try:
            out.append(None if v == "off" else float(v))
        except ValueError:
            raise ValueError(f"--sweep-verify: 'off' or numbers in [-1, 1], got {text!r}") from None
        if out[-1] is not None and not -1.0 <= out[-1] <= 1.0:
            raise ValueError(f"--sweep-verify: numbers in [-1, 1], got {text!r}")
    return tuple(out)


def sweep(scenes: dict, taus=TAUS, gammas=GAMMAS, nv: int | None = None, log=None, nvs=None,
          temperature_ratios=(1.0,), verify_mins=(), verify_shares=()) -> list[dict]:
    """scenes: {name: (kind, cache, seen, surface)} (a ResultCache and the two
    validation.Reference of the scene) → one row per (N_v, temperature ratio, τ, γ): {"tau",
    "gamma", "nv", "temperature_ratio", "f", "precision", "recall" (means over the scenes, at
    1 voxel), "kinds" {kind: mean F}, "per_scene" {name: F}, "points" (total)}, best first.
    nv: the pairs fused per voxel (None: each cache's own count), or nvs, several;
    temperature_ratios: T / T0 of the fusion weights (at_temperature); verify_mins: verification
    thresholds (None: without verification; empty: the product's threshold on the caches as
    they are); verify_shares: visibility shares (empty: the product's)."""
    from surfacenet_addon.extraction.surface_extraction import Extractor
    from surfacenet_addon.run_config import Params

    if not scenes:
        raise ValueError("no result caches to re-threshold")
    rows = []
    for ratio, nv_i, vmin in itertools.product(temperature_ratios, nvs or (nv,), verify_mins or (Params.verify_min,)):
        extractors = {name: Extractor(at_temperature(unverified(cache) if vmin is None else cache, ratio))
                      for name, (_, cache, _, _) in scenes.items()}
        for share in ((None,) if vmin is None else verify_shares or (Params.verify_share,)):
            rows += _sweep_thresholds(scenes, extractors, taus, gammas, nv_i, ratio, (vmin, share), log, Params)
    return sorted(rows, key=lambda r: -r["f"])


def _sweep_thresholds(scenes, extractors, taus, gammas, nv, ratio, verify, log, Params) -> list[dict]:
    rows = []
    vmin, share = verify
    for tau, gamma in itertools.product(taus, gammas):
        per_scene, pr, points = {}, [], 0
        for name, (kind, cache, seen, surface) in scenes.items():
            n = cache.n_pairs if nv is None else min(nv, cache.n_pairs)
            params = Params(tau=tau, gamma=gamma, nv=n, verify_min=-1.0 if vmin is None else vmin,
                            verify_share=0.0 if share is None else share)
            pts = extractors[name].extract(params).points
            m = V.measure(pts, seen, surface=surface)
            per_scene[name] = float(m["fscore_1vox"])
            pr.append((m["precision_1vox"], m["recall_1vox"]))
            points += len(pts)
        kinds = {}
        for name, (kind, *_rest) in scenes.items():
            kinds.setdefault(kind, []).append(per_scene[name])
        rows.append({"tau": tau, "gamma": gamma, "nv": nv, "temperature_ratio": ratio, "verify_min": vmin,
                     "verify_share": share,
                     "f": float(np.mean(list(per_scene.values()))),
                     "precision": float(np.nanmean([p for p, _ in pr])), "recall": float(np.mean([r for _, r in pr])),
                     "kinds": {k: float(np.mean(v)) for k, v in kinds.items()}, "per_scene": per_scene,
                     "points": points})
        if log:
            log(f"sweep N_v {nv} T/T0 {ratio:g} verify {vmin}/{share} τ {tau:g} γ {gamma:g}: F {rows[-1]['f']:.3f}")
    return rows


def load_scenes(suite: str, out: str, kinds: dict, method: str) -> dict:
    """kinds: {scene name: kind} → {name: (kind, cache, seen, surface)} for the scenes of a
    score folder OUT whose METHOD.npz exists (scenes without one are left out)."""
    from surfacenet_addon.io.result_cache import load_cache

    scenes = {}
    for name in kinds:
        path = os.path.join(out, name, f"{method}.npz")
        if not os.path.isfile(path):
            continue
        cache = load_cache(path)
        seen, surface = V.load_scene_references(os.path.join(suite, name), float(cache.voxel_size))
        scenes[name] = (kinds[name], cache, seen, surface)
    return scenes


def format_sweep(rows: list[dict], method: str, top: int = 8) -> str:
    """The best `top` rows as a table: τ, γ, mean F, F per kind, points."""
    kinds = [k for k in suite_spec.KINDS if k in rows[0]["kinds"]]
    head = f"{'N_v':>3} {'T/T0':>5} {'verif':>5} {'share':>5} {'τ':>5} {'γ':>5} {'P':>6} {'R':>6} {'F':>6}  " + " ".join(f"{k[:9]:>9}" for k in kinds) + f" {'points':>8}"
    lines = [f"Re-thresholded caches of {method} ({len(rows[0]['per_scene'])} scenes), best {min(top, len(rows))} "
             f"of {len(rows)} settings", head]
    for r in rows[:top]:
        nv = "own" if r.get("nv") is None else str(r["nv"])
        vmin = "off" if r.get("verify_min", 0) is None else f"{r.get('verify_min', float('nan')):.2f}"
        share = "off" if r.get("verify_share", 0) is None else f"{r.get('verify_share', float('nan')):.2f}"
        lines.append(f"{nv:>3} {r.get('temperature_ratio', 1.0):5g} {vmin:>5} {share:>5} {r['tau']:5.2f} {r['gamma']:5.2f} "
                     f"{r.get('precision', float('nan')):6.3f} "
                     f"{r.get('recall', float('nan')):6.3f} {r['f']:6.3f}  "
                     + " ".join(f"{r['kinds'][k]:9.3f}" for k in kinds) + f" {r['points']:8d}")
    return "\n".join(lines)


def write_sweep(rows: list[dict], out: str, method: str) -> str:
    path = os.path.join(out, f"sweep_{method}.json")
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(rows, f, indent=1)
    os.replace(tmp, path)
    return path
