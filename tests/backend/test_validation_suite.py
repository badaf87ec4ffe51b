"""The validation suite's pure-Python parts: its split (benchmarks.evaluation.suite_spec),
DTU-style measures with accuracy against the whole surface (validation.measure), and the
scoring's per-kind means, result cache and silhouettes (suite_scoring)."""
import json
import math

import numpy as np
import pytest

from benchmarks.evaluation import suite_scoring as S
from benchmarks.evaluation import suite_spec as SPEC
from benchmarks.evaluation import validation as V
from surfacenet_addon.run_config import RunConfig


def _plane(x0, x1, y0, y1, z=0.0, step=0.01):
    x, y = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step), indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)


# --------------------------------------------------------------------------- the split


def test_split_is_deterministic_disjoint_and_covers_every_kind():
    a, b = SPEC.suite_scenes(per_kind=2), SPEC.suite_scenes(per_kind=2)
    assert a == b and len(a) == 2 * len(SPEC.KINDS) and len(SPEC.suite_scenes()) == len(SPEC.KINDS) * SPEC.PER_KIND
    dev, test = SPEC.suite_scenes(2, split="dev"), SPEC.suite_scenes(2, split="test")
    names_dev, names_test = {s["name"] for s in dev}, {s["name"] for s in test}
    assert not names_dev & names_test and names_dev | names_test == {s["name"] for s in a}
    assert not {tuple(s["seed"]) for s in dev} & {tuple(s["seed"]) for s in test}
    assert len({tuple(s["seed"]) for s in a}) == len(a)
    for half in (dev, test):
        assert sorted(s["kind"] for s in half) == sorted(SPEC.KINDS)
    # more variants keep the first ones where they were, and keep alternating halves
    four = SPEC.suite_scenes(per_kind=4)
    assert [s for s in four if s["variant"] < 2] == a
    assert [s["split"] for s in four if s["kind"] == "facade"] == ["dev", "test", "dev", "test"]
    assert SPEC.scene_name("facade", 3) == "facade_test1"
    # a three-number seed: no two-number training seed [seed, i] gives the same stream
    assert all(len(s["seed"]) == 3 and s["seed"][0] == SPEC.SUITE_SEED for s in a)


def test_scenes_are_at_users_scale_with_a_few_large_photos_in_each_half():
    scenes = SPEC.suite_scenes()
    assert len(scenes) == 60 and {"indoor", "turntable", "shiny"} <= set(SPEC.KINDS)
    for half in SPEC.SPLITS:
        sizes = [tuple(s["image_size"]) for s in scenes if s["split"] == half]
        assert len(sizes) == 30 and sizes.count(SPEC.HIRES_SIZE) == 2
        assert sizes.count(SPEC.IMAGE_SIZE) == 28 == sizes.count((640, 480))
    assert set(SPEC.VIEWS) == set(SPEC.KINDS) == set(SPEC.DESCRIPTIONS)
    for kind, (lo, hi) in SPEC.VIEWS.items():  # the rigs users shoot: 24-50 views, the sparse kind excepted
        assert (10, 16) == (lo, hi) if kind == "sparse" else 24 <= lo <= hi <= 50
    assert SPEC.GRID_RANGE == (96, 160) and SPEC.FOOTPRINT_PX == (2.0, 4.0)


def test_split_refuses_bad_arguments():
    with pytest.raises(ValueError, match="split"):
        SPEC.suite_scenes(split="train")
    with pytest.raises(ValueError, match="unknown scene kind"):
        SPEC.suite_scenes(kinds=("facade", "forest"))
    with pytest.raises(ValueError):
        SPEC.split_of(-1)


# --------------------------------------------------------------------------- measuring


def test_accuracy_against_the_whole_surface_completeness_against_the_seen_part():
    voxel = 0.02
    seen = _plane(0, 0.6, 0, 0.6)                       # the part two views see
    hidden = _plane(0.6, 1.0, 0, 0.6)                   # surface no view sees
    surface = np.concatenate([seen, hidden])
    ref, surf = V.Reference(seen, voxel), V.Reference(surface, voxel)
    # points on the whole surface: perfect against the whole surface, complete
    m = V.measure(surface, ref, surface=surf)
    assert m["accuracy_mean_vox"] == pytest.approx(0, abs=1e-9) and m["fscore_1vox"] == pytest.approx(1.0)
    assert m["completeness_median_vox"] == pytest.approx(0, abs=1e-9)
    # against the seen part only, the hidden points would count as errors (what was fixed)
    old = V.measure(surface, ref)
    assert old["accuracy_mean_vox"] > 3 and old["precision_1vox"] < 0.7
    # points on the hidden part only: accurate, but they complete nothing of the seen part
    m = V.measure(hidden, ref, surface=surf)
    assert m["accuracy_median_vox"] == pytest.approx(0, abs=1e-9) and m["precision_1vox"] == 1.0
    assert m["recall_1vox"] < 0.05 and m["completeness_median_vox"] > 5
    # a false surface 3 voxels in front: inaccurate and incomplete at one voxel
    m = V.measure(seen + [0, 0, 3 * voxel], ref, surface=surf)
    assert m["accuracy_median_vox"] == pytest.approx(3, abs=0.05) and m["fscore_1vox"] == 0.0
    assert m["surface_points"] == len(surface) and m["reference_points"] == len(seen)


def test_load_scene_references_falls_back_without_surface(tmp_path):
    seen = _plane(0, 0.2, 0, 0.2)
    np.save(tmp_path / "reference.npy", seen)
    ref, surf = V.load_scene_references(str(tmp_path), 0.02)
    assert surf is None and ref.count == len(seen)
    np.save(tmp_path / "surface.npy", np.concatenate([seen, _plane(0.2, 0.4, 0, 0.2)]))
    ref, surf = V.load_scene_references(str(tmp_path), 0.02)
    assert surf.count == 2 * len(seen)


# --------------------------------------------------------------------------- scoring


def _row(f, acc=1.0):
    return {"fscore_1vox": f, "accuracy_mean_vox": acc, "accuracy_median_vox": acc / 2, "completeness_mean_vox": 2.0,
            "completeness_median_vox": 1.0, "points": 100, "seconds": 10.0}


def test_summarise_means_per_kind_and_half():
    specs = SPEC.suite_scenes(per_kind=4, kinds=("facade", "sparse"))
    results = {s["name"]: {"w": _row(0.1 * (i + 1))} for i, s in enumerate(specs)}
    results["sparse_dev1"]["w"]["accuracy_mean_vox"] = float("nan")  # a run with no points
    out = S.summarise(results, specs, ["w"])
    assert set(out) == {"dev", "test"}
    # facade variants 0..3 are scenes 1..4: dev = variants 0, 2 (F 0.1, 0.3), test = 1, 3
    assert out["dev"]["w"]["kinds"]["facade"]["fscore_1vox"] == pytest.approx(0.2)
    assert out["test"]["w"]["kinds"]["facade"]["fscore_1vox"] == pytest.approx(0.3)
    assert out["dev"]["w"]["all"]["scenes"] == 4
    assert math.isnan(out["dev"]["w"]["kinds"]["sparse"]["accuracy_mean_vox"])
    assert out["test"]["w"]["kinds"]["sparse"]["accuracy_mean_vox"] == pytest.approx(1.0)
    text = S.format_summary(results, specs, ["w"])
    assert "dev half" in text and "test half" in text and "facade_test1" in text
    md = S.format_markdown(out, ["w"]).splitlines()
    assert len(md) == 2 + 2 * 3  # header, rule, per half: facade, sparse, mean
    assert md[2].startswith("| dev | facade | w | — | — | 0.200 |") and "| — / 0.50 |" in md[3]


def test_cached_results_are_found_by_key_here_or_in_a_sibling(tmp_path):
    key = S.result_key("shipped", "abc", "job1")
    other = tmp_path / "other" / "floating_dev0"
    other.mkdir(parents=True)
    (other / "shipped.json").write_text(json.dumps({"key": key, "metrics": _row(0.5)}))
    out = tmp_path / "mine"
    found = S.find_cached(str(out), "floating_dev0", "shipped", key)
    assert found["metrics"]["fscore_1vox"] == 0.5 and found["path"] == str(other / "shipped.json")
    # another scene file (job hash) or other weights: not reused
    assert S.find_cached(str(out), "floating_dev0", "shipped", S.result_key("shipped", "abc", "job2")) is None
    assert S.find_cached(str(out), "floating_dev0", "weights", S.result_key("weights", "def", "job1")) is None
    assert S.result_key("photo-consistency", "abc", "j")["weights_sha256"] is None
    # other settings are another result, and so is another first run of the visibility pass
    assert S.find_cached(str(out), "floating_dev0", "shipped",
                         S.result_key("shipped", "abc", "job1", S.run_settings(tau=0.45))) is None
    assert S.result_key("shipped", "abc", "job1", S.run_settings(args=[])) == key
    # results of other code are not reused
    assert S.find_cached(str(out), "floating_dev0", "shipped",
                         S.result_key("shipped", "abc", "job1", code_sha="other code")) is None
    assert S.run_settings(nv=5)["first_pass_nv"] == min(RunConfig.first_pass_nv or 5, 5)
    assert S.run_settings(nv=5, args=["--first-pass-nv", "4"])["first_pass_nv"] == 4
    assert S.run_settings(args=["--no-visibility-pass"])["first_pass_nv"] is None
    assert S.run_settings()["backdrop_hull"] is True and S.run_settings(args=["--no-backdrop-hull"])["backdrop_hull"] is False
    with pytest.raises(ValueError, match="first-pass-nv needs a number"):
        S.run_settings(args=["--first-pass-nv"])


def test_run_settings_reach_the_command_and_the_table_title():
    s = S.run_settings(tau=0.55, nv=3, args=["--first-pass-nv", "2"])
    assert s["gamma"] == V.BASE["gamma"] and s["tau"] == 0.55
    cmd = V.settings_command("scene", "out.ply", "trained", "w.pt", s, threads=1)
    assert cmd[cmd.index("--tau") + 1] == "0.55" and cmd[cmd.index("--nv") + 1] == "3"
    assert cmd[-2:] == ["--first-pass-nv", "2"]
    assert S.settings_label(s) == f"τ 0.55, γ {V.BASE['gamma']:g}, N_v 3 (first run 2), s 32, --first-pass-nv 2"


def test_dark_backdrop_masks_keep_the_object_and_drop_specks():
    img = np.zeros((60, 80, 3), np.uint8)
    img[10:40, 20:50] = 120
    img[25, 30] = 0          # a dark pixel inside the object: closed
    img[55, 75] = 200        # a bright speck on the backdrop: not the largest part
    (m,) = S.dark_backdrop_masks([img])
    assert m[25, 30] and m[20, 30] and not m[55, 75] and not m[5, 5]
    assert abs(int(m.sum()) - 30 * 30) < 40


def test_score_refuses_to_score_nothing(tmp_path):
    with pytest.raises(ValueError, match="nothing to score"):
        S.score(str(tmp_path / "suite"), str(tmp_path / "out"), None, shipped=False, baselines=False)
    assert S.main(["--out", str(tmp_path / "o"), "--suite", str(tmp_path / "none")]) == 2  # no suite rendered


def test_the_code_hash_follows_every_source_file_and_nothing_else(tmp_path):
    (tmp_path / "pkg" / "sub").mkdir(parents=True)
    (tmp_path / "pkg" / "a.py").write_text("x = 1\n")
    (tmp_path / "pkg" / "sub" / "b.py").write_text("y = 2\n")
    first = S.source_sha256(str(tmp_path / "pkg"))
    (tmp_path / "pkg" / "notes.txt").write_text("not code")
    assert S.source_sha256(str(tmp_path / "pkg")) == first
    (tmp_path / "pkg" / "sub" / "b.py").write_text("y = 3\n")
    assert S.source_sha256(str(tmp_path / "pkg")) != first
    assert len(S.source_sha256()) == 64  # the package itself


# --------------------------------------------------------------------------- precision, recall, pictures


def _grid_plane(n, spacing):
    x, y = np.meshgrid(np.arange(n) * spacing, np.arange(n) * spacing, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)


def test_precision_and_recall_of_a_cloud_with_a_known_share_moved_off_the_surface():
    voxel = 0.02
    surface = _grid_plane(160, voxel / 4)                    # the true plane, dense
    ref = V.Reference(surface, voxel)
    cloud = _grid_plane(67, 0.6 * voxel)                     # spaced wider than the thinning: every point counts
    cloud = cloud[(cloud[:, :2] < 159 * voxel / 4).all(axis=1)]
    rng = np.random.default_rng(3)
    moved = rng.random(len(cloud)) < 0.3
    cloud[moved, 2] += 3 * voxel                             # a shell 3 voxels off
    m = V.measure(cloud, ref, surface=ref)
    assert m["precision_1vox"] == pytest.approx(1 - moved.mean(), abs=0.005)
    assert m["recall_1vox"] > 0.99                           # the rest still covers the plane
    p, r = m["precision_1vox"], m["recall_1vox"]
    assert m["fscore_1vox"] == pytest.approx(2 * p * r / (p + r))
    # and the table shows them beside F
    row = V.row_of(m, {"seconds": {"total": 1.0}})
    line = S.format_rows([("plane", "w", row)], "").splitlines()[-1]
    assert f"{p:6.3f}" in line and f"{r:6.3f}" in line


def test_error_picture_colours_points_by_distance_and_the_reference_by_recall():
    from benchmarks.evaluation import error_picture as EP
    from surfacenet_addon.geometry.camera import Camera

    voxel = 0.02
    surface = _grid_plane(100, voxel / 2)                    # a 1 m plane at z = 0
    cam = Camera("c", np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]]), np.diag([1.0, -1.0, -1.0]),
                 np.array([-0.5, 0.5, 2.0]), 320, 240, "")   # above the plane, looking down
    near = surface[surface[:, 0] < 0.5].copy()               # the left half, on the surface
    far = surface[surface[:, 0] >= 0.5][::9] + [0, 0, 3 * voxel]  # a few points 3 voxels up on the right
    img = EP.error_picture(np.concatenate([near, far]), surface, surface, voxel, cam, title="t")
    assert img.shape == (240, 640, 3)
    left, right = img[:, :320].reshape(-1, 3), img[:, 320:].reshape(-1, 3)

    def count(part, colour):
        return int((part == np.array(colour, np.uint8)).all(axis=1).sum())

    green, red = EP.BANDS[0][1], EP.BANDS[-1][1]
    assert count(left, green) > 5000 and count(left, red) > 200
    # the reference: found on the left, missed on the right (the far points are 3 voxels off)
    assert count(right, EP.FOUND) > 5000 and count(right, EP.MISSED) > 5000
    assert EP.band_colours(np.array([0.1, 0.7, 1.5, 9.0])).tolist() == [list(c) for _, c in EP.BANDS]
