"""DTU-style evaluation: hand-computed distances, thinning against the sequential walk."""
import math

import numpy as np
import pytest

from surfacenet_addon.errors import InputError
from surfacenet_addon.evaluation import evaluate_points, load_reference, thin_points
from surfacenet_addon.io.ply import write_ply


def plane(n=10, step=1.0, z=0.0):
    x, y = np.meshgrid(np.arange(n) * step, np.arange(n) * step, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.full(n * n, z)], 1)


def sequential_thinning(points, spacing, seed):
    """DTU's walk, literally: shuffled order, drop every point closer than spacing to a kept one."""
    order = np.random.default_rng(seed).permutation(len(points))
    kept = []
    for i in order:
        if all(np.linalg.norm(points[i] - points[k]) >= spacing for k in kept):
            kept.append(i)
    return np.sort(np.array(kept, dtype=int))


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("spacing", [0.3, 1.0])
def test_thinning_equals_the_sequential_walk(seed, spacing):
    rng = np.random.default_rng(100 + seed)
    # clusters (much denser than the spacing), a sparse background and exact duplicates
    centres = rng.uniform(0, 5, (6, 3))
    pts = np.concatenate([c + rng.normal(0, 0.3, (60, 3)) for c in centres] + [rng.uniform(0, 5, (80, 3))])
    pts = np.concatenate([pts, pts[:15]])
    got = thin_points(pts, spacing, seed)
    np.testing.assert_array_equal(got, sequential_thinning(pts, spacing, seed))
    kept = pts[got]
    d = np.linalg.norm(kept[:, None] - kept[None], axis=2)
    assert (d[np.triu_indices(len(kept), 1)] >= spacing).all()  # no two kept points too close
    dropped = np.setdiff1d(np.arange(len(pts)), got)
    dd = np.linalg.norm(pts[dropped][:, None] - kept[None], axis=2).min(axis=1)
    assert (dd < spacing).all()  # every dropped point had a reason


def test_thinning_edge_cases():
    assert thin_points(np.zeros((0, 3)), 1.0).tolist() == []
    assert thin_points(np.ones((1, 3)), 1.0).tolist() == [0]
    assert len(thin_points(np.ones((50, 3)), 1.0)) == 1  # all duplicates
    assert thin_points(np.ones((5, 3)), 0.0).tolist() == [0, 1, 2, 3, 4]  # spacing 0: no thinning
    # points exactly `spacing` apart are not closer than it: all stay
    assert len(thin_points(plane(5, step=0.5), 0.5)) == 25
    a = thin_points(np.random.default_rng(0).random((300, 3)), 0.2, seed=4)
    b = thin_points(np.random.default_rng(0).random((300, 3)), 0.2, seed=4)
    np.testing.assert_array_equal(a, b)


def test_hand_computed_offsets():
    ref = plane()
    pts = plane(z=0.1)
    pts[::2, 2] = 0.3  # half the points 0.1 above the plane, half 0.3
    r = evaluate_points(pts, ref, voxel_size=0.5, spacing=0.4, cap=5.0)
    assert r["accuracy_mean"] == pytest.approx(0.2)
    assert r["accuracy_median"] == pytest.approx(0.2)
    # each reference point's nearest reconstructed point is the one above it
    assert r["completeness_mean"] == pytest.approx(0.2)
    assert r["overall_mean"] == pytest.approx(0.2)
    assert r["accuracy_mean_vox"] == pytest.approx(0.4)
    assert r["points_thinned"] == 100 and r["reference_points_thinned"] == 100
    assert r["accuracy_inlier_fraction"] == 1.0


def test_outlier_cap_and_incomplete_reconstruction():
    ref = plane()  # 10 × 10 points, x, y in 0..9
    pts = plane(z=0.25)[plane()[:, 0] < 5]  # only the half x < 5, 0.25 above
    pts = np.concatenate([pts, [[4.0, 4.0, 100.0]]])  # one far outlier
    r = evaluate_points(pts, ref, voxel_size=1.0, spacing=0.5, cap=3.0)
    assert r["accuracy_mean"] == pytest.approx(0.25)  # the outlier is left out
    assert r["accuracy_inlier_fraction"] == pytest.approx(50 / 51)
    # completeness: x = 0..4 at 0.25; x = 5, 6, 7 at hypot(d, 0.25) for d = 1, 2, 3 ->
    # d = 3 reaches hypot(3, .25) > cap and is left out, as are x = 8, 9.
    want = [0.25] * 50 + [math.hypot(1, 0.25)] * 10 + [math.hypot(2, 0.25)] * 10
    assert r["completeness_mean"] == pytest.approx(np.mean(want))
    assert r["completeness_median"] == pytest.approx(np.median(want))
    assert r["completeness_inlier_fraction"] == pytest.approx(0.7)
    assert r["overall_median"] == pytest.approx((0.25 + np.median(want)) / 2)


def test_defaults_and_thinning_applied():
    ref = plane(20, step=0.1)  # 0.1 apart: thinned at the default spacing 0.25 (voxel 0.5)
    r = evaluate_points(ref + [0, 0, 0.05], ref, voxel_size=0.5)
    assert r["spacing"] == 0.25 and r["cap"] == 25.0
    assert r["reference_points_thinned"] < 400 / 4
    assert r["accuracy_median"] < 0.25


def test_empty_reconstruction_and_bad_input():
    r = evaluate_points(np.zeros((0, 3)), plane(), voxel_size=1.0)
    assert math.isnan(r["accuracy_mean"]) and math.isnan(r["completeness_mean"])
    assert r["completeness_inlier_fraction"] == 0.0
    with pytest.raises(InputError):
        evaluate_points(plane(), np.zeros((0, 3)), voxel_size=1.0)
    with pytest.raises(InputError):
        evaluate_points(plane(), plane(), voxel_size=0.0)
    with pytest.raises(InputError):
        evaluate_points(np.full((3, 3), np.nan), plane(), voxel_size=1.0)


def test_load_reference(tmp_path):
    pts = plane(4)
    np.save(tmp_path / "ref.npy", np.concatenate([pts, np.ones((16, 3))], 1))  # extra columns: ignored
    np.testing.assert_array_equal(load_reference(str(tmp_path / "ref.npy")), pts)
    write_ply(str(tmp_path / "ref.ply"), pts)
    np.testing.assert_allclose(load_reference(str(tmp_path / "ref.ply")), pts)
    with pytest.raises(InputError):
        load_reference(str(tmp_path / "ref.txt"))
    with pytest.raises(InputError):
        load_reference(str(tmp_path / "missing.npy"))
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(InputError):
        load_reference(str(tmp_path / "obj.npy"))
    np.save(tmp_path / "flat.npy", np.zeros(5))
    with pytest.raises(InputError):
        load_reference(str(tmp_path / "flat.npy"))
