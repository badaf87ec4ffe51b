"""benchmarks.evaluation.validation: the measuring side of the validation, without Blender.

The tables, aggregation and target checks run on fake evaluation dicts; the measures on
hand-made clouds; the ablation on a synthetic cache; the silhouette check on a sphere seen by
hand-placed cameras; and one end-to-end run on the tests' tiny generated scene.
"""
import json
import math
import os
import sys

import numpy as np
import pytest

from benchmarks.evaluation import validation as V
from surfacenet_addon.geometry.camera import Camera

from e2e_fixtures import ring_cameras

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

NAN = float("nan")


def _fake(acc_mean, acc_med, com_mean, com_med, points=1000, seconds=10.0, **kw):
    return {"accuracy_mean_vox": acc_mean, "accuracy_median_vox": acc_med, "completeness_mean_vox": com_mean,
            "completeness_median_vox": com_med, "fscore_1vox": 0.5, "points": points, "seconds": seconds, **kw}


def _plane(n=60, step=0.008, z=0.0):
    g = np.arange(n) * step
    x, y = np.meshgrid(g, g, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)


# --------------------------------------------------------------------------- tables and targets


def test_aggregate_means_over_scenes_and_propagates_nan():
    rows = [_fake(1.0, 0.5, 2.0, 1.0, points=100), _fake(0.5, 0.3, 1.0, 0.5, points=300)]
    agg = V.aggregate(rows)
    assert agg["accuracy_mean_vox"] == pytest.approx(0.75)
    assert agg["completeness_median_vox"] == pytest.approx(0.75)
    assert agg["points"] == pytest.approx(200)
    assert agg["scenes"] == 2
    agg = V.aggregate(rows + [_fake(NAN, NAN, NAN, NAN, points=0)])
    assert math.isnan(agg["accuracy_mean_vox"]) and agg["points"] == pytest.approx(400 / 3)


def test_targets_are_the_issue_bounds():
    assert V.TARGETS == {"accuracy_median_vox": 0.5, "completeness_median_vox": 0.5,
                         "accuracy_mean_vox": 1.0, "completeness_mean_vox": 1.5}
    good = V.check_targets(_fake(1.0, 0.5, 1.5, 0.5))
    assert all(c["ok"] for c in good.values())
    bad = V.check_targets(_fake(1.01, 0.2, 1.2, 0.3))
    assert not bad["accuracy_mean_vox"]["ok"] and bad["completeness_mean_vox"]["ok"]
    assert not any(c["ok"] for c in V.check_targets(_fake(NAN, NAN, NAN, NAN)).values())
    assert "FAILS" in V.format_targets(bad) and "≤ 1.5 ok" in V.format_targets(bad)


def test_table_aligns_rows_shows_missing_values_and_errors():
    rows = [("scene_00", "trained", _fake(0.81234, 0.4, 1.2, 0.3)),
            ("scene_00", "untrained", _fake(NAN, NAN, NAN, NAN, points=0)),
            ("scene_00", "photo-consistency", {"error": "weights file not found: x.pt", "seconds": 1.0})]
    text = V.format_table(rows, "title")
    lines = text.splitlines()
    assert lines[0] == "title"
    assert "acc mean" in lines[1] and "compl med" in lines[1] and "seconds" in lines[1]
    assert "0.812" in lines[3] and "1000" in lines[3]
    assert lines[4].count("—") >= 4
    assert "error: weights file not found" in lines[5]
    # numeric columns line up with the header
    assert len({len(line) for line in lines[3:5]}) == 1


def test_row_of_takes_the_pipeline_time_and_errors():
    rep = {"seconds": {"network": 3.0, "total": 4.5}, "wall_s": 7.0}
    assert V.row_of({"points": 3}, rep)["seconds"] == 4.5
    assert V.row_of({}, {"error": "boom", "wall_s": 1.0}) == {"error": "boom", "seconds": 1.0}


def test_ablation_settings_cover_the_paper_grid():
    s = V.ablation_settings()
    grid = [(x["tau"], x["gamma"]) for x in s if x["beta"] is None and "nv" not in x and "subvoxel" not in x]
    assert sorted(grid) == sorted((t, g) for t in (0.5, 0.7, 0.9) for g in (0.0, 0.5, 0.8, 1.0))
    assert [x["beta"] for x in s if x["beta"] is not None] == [0.0, 3.0, 6.0, 9.0]
    assert [x["nv"] for x in s if "nv" in x] == [n for n in (1, 3, 5) if n <= V.BASE["nv"]]
    assert [x["nv"] for x in V.ablation_settings(nv_max=3) if "nv" in x] == [1, 3]
    assert [(x["tau"], x["gamma"]) for x in s if x.get("subvoxel") is False] == [(0.7, 0.8)]  # voxel centres
    assert V.setting_label({"tau": 0.7, "gamma": 0.8, "beta": None}) == "τ=0.7 γ=0.8"
    assert V.setting_label({"tau": 0.7, "gamma": 0.8, "beta": None, "nv": 3}) == "N_v=3 τ=0.7 γ=0.8"
    assert V.setting_label({"tau": 0.7, "gamma": 0.8, "beta": 6.0}).startswith("adaptive β=6")


def test_best_setting_takes_the_highest_fscore_and_skips_nan():
    rows = [{"tau": 0.5, "fscore_1vox": NAN}, {"tau": 0.7, "fscore_1vox": 0.3}, {"tau": 0.9, "fscore_1vox": 0.6},
            {"tau": 0.95, "fscore_1vox": 0.6}]
    assert V.best_setting(rows)["tau"] == 0.9
    assert len(V.tuning_settings()) == 12 and all(s["beta"] is None for s in V.tuning_settings())


# --------------------------------------------------------------------------- commands and scenes


def test_reconstruct_command_per_method(tmp_path):
    cmd = V.reconstruct_command("scene", "out.ply", "trained", "w.pt", threads=2)
    assert cmd[1:5] == ["-m", "surfacenet_addon", "reconstruct", "scene"]
    assert cmd[cmd.index("--format") + 1] == "json" and cmd[cmd.index("--weights") + 1] == "w.pt"
    assert cmd[cmd.index("--tau") + 1] == repr(V.BASE["tau"]) and cmd[cmd.index("--gamma") + 1] == repr(V.BASE["gamma"])
    assert cmd[cmd.index("--cube-size") + 1] == "32" and cmd[cmd.index("--threads") + 1] == "2"
    assert "--method" not in cmd and "--beta" not in cmd
    pc = V.reconstruct_command("scene", "out.ply", "photo-consistency", "w.pt", cube_size=64, beta=6)
    assert pc[pc.index("--method") + 1] == "photo-consistency" and "--weights" not in pc
    assert pc[pc.index("--cube-size") + 1] == "64" and pc[pc.index("--beta") + 1] == "6.0"
    assert "--weights" not in V.reconstruct_command("scene", "out.ply", "trained", None)
    with pytest.raises(ValueError):
        V.reconstruct_command("scene", "out.ply", "magic", None)


def test_find_scenes(tmp_path):
    for name, files in (("b", ("job.json", "reference.npy")), ("a", ("job.json", "reference.npy")),
                        ("c", ("job.json",)), ("d", ())):
        (tmp_path / name).mkdir()
        for f in files:
            (tmp_path / name / f).write_text("{}")
    assert [os.path.basename(p) for p in V.find_scenes(str(tmp_path))] == ["a", "b"]
    assert V.find_scenes(str(tmp_path / "a")) == [str(tmp_path / "a")]
    assert V.find_scenes(str(tmp_path / "missing")) == []


def test_evenly_spaced():
    names = [f"r_{i}" for i in range(100)]
    sub = V.evenly_spaced(names, 30)
    assert len(sub) == 30 == len(set(sub)) and sub[0] == "r_0" and sub[-1] == "r_99"
    assert V.evenly_spaced(names[:5], 30) == names[:5]


# --------------------------------------------------------------------------- measures


def test_measure_perfect_shifted_and_empty():
    ref_pts = _plane()
    ref = V.Reference(ref_pts, voxel_size=0.02)
    assert ref.count == len(ref_pts) and len(ref.points) < len(ref_pts)  # thinned to half a voxel
    m = V.measure(ref_pts, ref)
    assert m["accuracy_mean_vox"] == pytest.approx(0.0, abs=1e-9)
    assert m["completeness_median_vox"] == pytest.approx(0.0, abs=1e-9)
    assert m["fscore_1vox"] == pytest.approx(1.0)
    assert m["points"] == len(ref_pts) and m["reference_points"] == len(ref_pts)
    shifted = V.measure(ref_pts + [0, 0, 0.005], ref)  # a quarter voxel off the plane
    assert shifted["accuracy_median_vox"] == pytest.approx(0.25, abs=1e-6)
    assert shifted["fscore_1vox"] == pytest.approx(1.0)
    far = V.measure(ref_pts + [0, 0, 0.05], ref)  # 2.5 voxels off
    assert far["fscore_1vox"] == 0.0 and far["accuracy_median_vox"] == pytest.approx(2.5, abs=1e-6)
    half = V.measure(ref_pts[ref_pts[:, 0] < 0.236], ref)  # half the plane
    assert half["precision_1vox"] == pytest.approx(1.0) and half["recall_1vox"] == pytest.approx(0.5, abs=0.05)
    none = V.measure(np.zeros((0, 3)), ref)
    assert none["points"] == 0 and none["fscore_1vox"] == 0.0 and math.isnan(none["accuracy_mean_vox"])


def test_reference_thinning_once_gives_the_same_figures_as_evaluate_points():
    from surfacenet_addon.evaluation import evaluate_points

    rng = np.random.default_rng(1)
    ref_pts = _plane(80, 0.005) + rng.normal(scale=0.001, size=(6400, 3))
    pts = _plane(40, 0.01) + rng.normal(scale=0.004, size=(1600, 3))
    direct = evaluate_points(pts, ref_pts, 0.02)
    via = V.measure(pts, V.Reference(ref_pts, 0.02))
    for k in ("accuracy_mean", "accuracy_median", "completeness_mean", "completeness_median"):
        assert via[k] == pytest.approx(direct[k], rel=1e-12), k


def test_ablate_cache_rethresholds_without_the_network(tmp_path):
    from synthetic_cache import synthetic_cache

    from surfacenet_addon.job import Params
    from surfacenet_addon.io.result_cache import save_cache
    from surfacenet_addon.extraction.surface_extraction import extract_surface

    cache = synthetic_cache(seed=3, cubes=(2, 2, 1), s=8, m=1, P=3)
    path = str(tmp_path / "c.npz")
    save_cache(cache, path)
    truth = extract_surface(cache, Params(tau=0.5, gamma=0.0, nv=3)).points
    ref = V.Reference(truth, cache.voxel_size)
    settings = V.ablation_settings(nv_max=3)
    rows = V.ablate_cache(path, ref, settings, nv=3)
    assert len(rows) == len(settings)
    by = {(r["tau"], r["gamma"], r["beta"]): r for r in rows if "nv" not in r}
    assert by[(0.5, 0.0, None)]["fscore_1vox"] == pytest.approx(1.0)
    # a higher τ keeps fewer points; every row is measured
    assert by[(0.9, 0.0, None)]["points"] <= by[(0.7, 0.0, None)]["points"] <= by[(0.5, 0.0, None)]["points"]
    assert all("accuracy_mean_vox" in r and r["seconds"] >= 0 for r in rows)
    # fewer pairs re-fused from the same cache: N_v = 3 is the run itself
    nv_rows = {r["nv"]: r for r in rows if r.get("nv")}
    assert sorted(nv_rows) == [1, 3] and nv_rows[3]["points"] == by[(0.7, 0.8, None)]["points"]


# --------------------------------------------------------------------------- silhouettes


def _ring_cameras(n=8, radius=4.0, size=200, f=300.0):
    return ring_cameras(n, radius, 1.0, f, size, size)


def _sphere_masks(cams, r=0.5):
    """Exact silhouettes of a sphere of radius r at the origin."""
    masks = []
    for c in cams:
        v, u = np.mgrid[0:c.height, 0:c.width] + 0.5
        d = np.stack([(u - c.K[0, 2]) / c.K[0, 0], (v - c.K[1, 2]) / c.K[1, 1], np.ones_like(u)], -1)
        d = d @ c.R  # camera → world directions
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        o = c.center
        b = d @ o
        masks.append(b * b - (o @ o - r * r) > 0)
    return masks


def test_silhouette_fraction_of_points_on_and_off_a_sphere():
    cams = _ring_cameras()
    masks = _sphere_masks(cams)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    on = 0.45 * d
    off = np.array([[0.0, 0.0, 0.9], [2.0, 0.0, 0.0]])
    res = V.silhouette_fraction(np.concatenate([on, off]), cams, masks)
    assert res["inside_all"] == pytest.approx(500 / 502)
    assert res["points"] == 502
    # just outside the sphere: out strictly, in once the silhouettes grow by a few pixels
    skin = 0.52 * d
    assert V.silhouette_fraction(skin, cams, masks)["inside_all"] < 0.5
    assert V.silhouette_fraction(skin, cams, masks, dilate_px=[4] * len(cams))["inside_all"] == 1.0
    assert math.isnan(V.silhouette_fraction(np.zeros((0, 3)), cams, masks)["inside_all"])


def test_visual_hull_bbox_holds_the_object():
    cams = _ring_cameras(n=8)
    # plus two from above, so the hull is bounded in z as well
    top = []
    for i, c in enumerate(_ring_cameras(n=2, radius=1.0)):
        pos = np.array([0.3 * (1 - 2 * i), 0.0, 4.0])
        fwd = -pos / np.linalg.norm(pos)
        right = np.cross(fwd, [0, 1.0, 0])
        right /= np.linalg.norm(right)
        R = np.stack([right, np.cross(fwd, right), fwd])
        top.append(Camera(f"t{i}", c.K, R, -R @ pos, c.width, c.height))
    cams = cams + top
    box = V.visual_hull_bbox(cams, _sphere_masks(cams), half_size=1.5, n=48)
    assert np.all(box[:3] <= -0.5) and np.all(box[3:] >= 0.5)
    assert np.all(box[:3] > -0.85) and np.all(box[3:] < 0.85)


# --------------------------------------------------------------------------- end to end


def test_validate_runs_all_methods_on_a_tiny_scene(tmp_path, capsys):
    from e2e_fixtures import tiny_scene, untrained_weights

    tiny_scene(tmp_path)
    weights = untrained_weights(tmp_path, width=0.25)
    out = tmp_path / "val"
    rc = V.main(["--scenes", str(tmp_path / "scene"), "--weights", weights, "--out", str(out), "--threads", "2"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    entry = summary["scenes"]["scene"]
    assert set(entry["methods"]) == set(V.METHODS)
    for method in V.METHODS:
        rep = entry["methods"][method]["report"]
        assert "error" not in rep, rep
        assert (out / "scene" / f"{method}.ply").is_file()
    assert entry["methods"]["photo-consistency"]["report"]["method"] == "photo-consistency"
    assert entry["methods"]["untrained"]["report"]["weights_meta"]["untrained"] is True
    assert set(V.METHODS) <= set(summary["aggregate"])
    for method in V.BASELINES:  # tuned over τ × γ on their own caches
        tuned = entry["methods"][method]["tuned"]
        assert (tuned["tau"], tuned["gamma"]) in {(s["tau"], s["gamma"]) for s in V.tuning_settings()}
        assert summary["aggregate"][method + "*"]["scenes"] == 1
    assert set(summary["target_check"]) == set(V.TARGETS)
    printed = capsys.readouterr().out
    assert "photo-consistency" in printed and "targets" in printed
    assert (out / "table.txt").read_text().strip() == summary["table"].strip()


def test_validate_refuses_without_weights_or_scenes(tmp_path, capsys, monkeypatch):
    import surfacenet_addon.network.weights as w

    monkeypatch.setattr(w, "SHIPPED_WEIGHTS", str(tmp_path / "none.pt"))
    assert V.main(["--scenes", str(tmp_path)]) == 2
    assert "pass --weights" in capsys.readouterr().err
    assert V.main(["--scenes", str(tmp_path), "--methods", "photo-consistency"]) == 2
    assert "no scenes" in capsys.readouterr().err
    assert V.main(["--scenes", str(tmp_path), "--weights", str(tmp_path / "missing.pt")]) == 2
    assert "not found" in capsys.readouterr().err
