"""benchmarks.evaluation.rethreshold_sweep: re-thresholding result caches over τ × γ finds the
setting a reference was made with, and averages per scene and per kind."""
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from synthetic_cache import synthetic_cache  # noqa: E402

from benchmarks.evaluation import rethreshold_sweep as RS  # noqa: E402
from benchmarks.evaluation import validation as V  # noqa: E402
from surfacenet_addon.extraction.surface_extraction import extract_surface  # noqa: E402
from surfacenet_addon.run_config import Params  # noqa: E402


def _scene(seed, tau, gamma):
    """A synthetic cache and, as its reference, the points it gives at (tau, gamma)."""
    cache = synthetic_cache(seed, cubes=(2, 2, 1), s=10, m=1, P=3, V=5, noise=0.25, thickness=3.0)
    ref = extract_surface(cache, Params(tau=tau, gamma=gamma, nv=cache.n_pairs)).points
    assert len(ref) > 50
    r = V.Reference(ref, float(cache.voxel_size))
    return cache, r


def test_the_setting_a_reference_was_made_with_scores_best():
    a, ra = _scene(0, 0.6, 0.6)
    b, rb = _scene(1, 0.6, 0.6)
    scenes = {"one_dev0": ("floating", a, ra, ra), "two_dev0": ("studio", b, rb, rb)}
    rows = RS.sweep(scenes, taus=(0.3, 0.6, 0.95), gammas=(0.0, 0.6))
    assert len(rows) == 6 and [r["f"] for r in rows] == sorted((r["f"] for r in rows), reverse=True)
    best = rows[0]
    assert best["f"] == pytest.approx(1.0) and (best["tau"], best["gamma"]) == (0.6, 0.6)
    assert set(best["per_scene"]) == set(scenes) and set(best["kinds"]) == {"floating", "studio"}
    far = next(r for r in rows if (r["tau"], r["gamma"]) == (0.95, 0.6))
    assert far["f"] < 0.9  # most of the reference is missing at τ 0.95
    assert far["f"] == pytest.approx(np.mean(list(far["per_scene"].values())))
    assert far["kinds"]["studio"] == pytest.approx(far["per_scene"]["two_dev0"])
    n = sum(len(extract_surface(c, Params(tau=0.95, gamma=0.6, nv=c.n_pairs)).points) for _, c, _, _ in scenes.values())
    assert far["points"] == n
    text = RS.format_sweep(rows, "shipped", top=2)
    assert "2 scenes" in text and "studio" in text and len(text.splitlines()) == 4


def test_sweep_refuses_bad_values_and_no_caches():
    assert RS.parse_values("0.5, 0.6", "--sweep-tau") == (0.5, 0.6)
    with pytest.raises(ValueError, match="--sweep-tau"):
        RS.parse_values("0.5,x", "--sweep-tau")
    with pytest.raises(ValueError, match="--sweep-gamma"):
        RS.parse_values("1.5", "--sweep-gamma")
    with pytest.raises(ValueError, match="no result caches"):
        RS.sweep({})


def test_written_sweep_is_whole(tmp_path):
    rows = [{"tau": 0.6, "gamma": 0.6, "f": 0.5, "kinds": {}, "per_scene": {}, "points": 3}]
    path = RS.write_sweep(rows, str(tmp_path), "shipped")
    assert os.path.basename(path) == "sweep_shipped.json" and os.listdir(tmp_path) == ["sweep_shipped.json"]
