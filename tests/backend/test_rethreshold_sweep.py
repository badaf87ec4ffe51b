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


def test_temperature_reweighting_is_the_softmax_at_the_new_temperature():
    cache = synthetic_cache(2, cubes=(2, 1, 1), s=10, m=1, P=3, V=5, noise=0.25, thickness=3.0)
    rng = np.random.default_rng(0)
    r = rng.normal(size=cache.cube_pair_weights.shape)
    t0 = 2.0
    w0 = np.exp(r / t0) / np.exp(r / t0).sum(axis=1, keepdims=True)
    cache.cube_pair_weights = w0.astype(np.float32)
    assert RS.at_temperature(cache, 1.0) is cache
    for t in (1.0, 4.0):
        want = np.exp(r / t) / np.exp(r / t).sum(axis=1, keepdims=True)
        got = RS.at_temperature(cache, t / t0).cube_pair_weights
        assert np.allclose(got, want, atol=1e-5)
    flat = RS.at_temperature(cache, float("inf")).cube_pair_weights
    assert np.allclose(flat, 1 / cache.n_pairs)
    assert cache.cube_pair_weights is not flat  # the given cache is left as it was
    cache.cube_pair_weights[0, -1] = 0  # an unused slot stays unused
    assert RS.at_temperature(cache, 3.0).cube_pair_weights[0, -1] == 0
    rows = RS.sweep({"a_dev0": ("floating", cache, *(2 * [V.Reference(extract_surface(cache, Params(tau=0.6, gamma=0.6, nv=3)).points, float(cache.voxel_size))]))},
                    taus=(0.6,), gammas=(0.6,), nvs=(2, 3), temperature_ratios=(1.0, float("inf")))
    assert {(r["nv"], r["temperature_ratio"]) for r in rows} == {(2, 1.0), (3, 1.0), (2, float("inf")), (3, float("inf"))}
    assert max(rows, key=lambda r: r["f"])["nv"] == 3


def test_the_verification_threshold_sweeps_from_the_cache_and_off_leaves_it_out():
    cache, ref = _scene(3, 0.6, 0.6)
    M = cache.n_voxels
    rng = np.random.default_rng(4)
    cache.set_verification(voxel_verified=np.ones(M, bool), voxel_views=np.ones(M), voxel_frames=np.full(M, 2),
                           voxel_ncc=rng.uniform(-1, 1, M),
                           voxel_textured=np.ones(M, bool), voxel_moved=np.zeros(M, bool),
                           voxel_refined=np.zeros((M, 3)))
    rows = RS.sweep({"a_dev0": ("floating", cache, ref, ref)}, taus=(0.6,), gammas=(0.6,),
                    verify_mins=RS.parse_verify("off,-1,0.5"))
    by = {r["verify_min"]: r for r in rows}
    assert set(by) == {None, -1.0, 0.5}
    assert by[None]["f"] == pytest.approx(1.0) and by[None]["points"] == by[-1.0]["points"]  # all seen, none moved
    n = len(extract_surface(cache, Params(tau=0.6, gamma=0.6, nv=cache.n_pairs, verify_min=0.5)).points)
    assert by[0.5]["points"] == n < by[None]["points"] and by[0.5]["recall"] < 1.0
    assert cache.verified  # the given cache is left as it was
    assert "off" in RS.format_sweep(rows, "shipped")
    # every point seen by half the views that frame it: a share above a half drops them all
    rows = RS.sweep({"a_dev0": ("floating", cache, ref, ref)}, taus=(0.6,), gammas=(0.6,), verify_mins=(-1.0,),
                    verify_shares=(0.5, 0.6))
    by = {r["verify_share"]: r for r in rows}
    assert by[0.5]["points"] == by[None if False else 0.5]["points"] > 0 and by[0.6]["points"] == 0
    with pytest.raises(ValueError, match="--sweep-verify"):
        RS.parse_verify("0.3,2")
