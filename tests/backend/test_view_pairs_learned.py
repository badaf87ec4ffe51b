"""Learned view selection (paper sec. 4.1 and 5): the triplet embedding, the pair weights'
softmax, early rejection on a small generated scene, and the weights file."""
import dataclasses
import os

import numpy as np
import pytest
import torch

from surfacenet_addon.network.colored_voxel_cube import ViewStack
from surfacenet_addon.errors import WeightsError
from surfacenet_addon.io.images import load_image
from surfacenet_addon.job import load_job
from surfacenet_addon.view_selection.weighting import PairWeightNet, cube_softmax, top_pairs
from surfacenet_addon.view_selection.planner import _pair_index, plan_job_pairs, plan_view_pairs
from surfacenet_addon.view_selection.rejection import MIN_PAIR_CONTRAST, RejectionModel, informative_pairs, reject_cubes
from surfacenet_addon.training.rejection_fit import fit_logistic, surface_voxels_per_cube
from surfacenet_addon.view_selection.models import (
    SHIPPED_VIEW_PAIRS,
    ViewPairModels,
    load_view_pair_weights,
    save_view_pair_weights,
)
from surfacenet_addon.view_selection.embedding import EmbeddingConfig, ViewEmbedding
from surfacenet_addon.view_selection.geometric import (
    PairRule,
    cube_test_points,
    pair_angles,
    select_pairs,
    view_coverage,
)
from surfacenet_addon.geometry.volume import cube_margin


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A held-out generated scene: 8 ring views of 96×72, 0.03 voxels (32 cubes of 32³)."""
    from surfacenet_addon.training.synthetic_scene import write_scene

    path = str(tmp_path_factory.mktemp("vp") / "scene")
    write_scene(path, seed=900_007, n_views=8, size=(96, 72), voxel_size=0.03)
    job = load_job(path)
    images = [load_image(c.image_path, expected_size=(c.width, c.height)) for c in job.cameras]
    views = ViewStack(images, np.stack([c.K for c in job.cameras]), np.stack([c.R for c in job.cameras]),
                      np.stack([c.t for c in job.cameras]))
    return job, views, np.load(os.path.join(path, "reference.npy"))


def _random_models(seed=0):
    torch.manual_seed(seed)
    return ViewPairModels(ViewEmbedding(EmbeddingConfig()).eval(), PairWeightNet().eval(), RejectionModel(-4.0, 3.0, 1), {"test": True})


# ---------------------------------------------------------------------------------------------
# Embedding


def test_embedding_puts_positives_closer_than_negatives_on_held_out_patches():
    from surfacenet_addon.training.synthetic_scene import ring_rig
    from surfacenet_addon.training.samples import render_scene
    from surfacenet_addon.training.scene_generator import random_scene
    from surfacenet_addon.training.view_pairs_training import PatchScene, triplet_accuracy

    models = load_view_pair_weights()
    seed = 970_001  # held out: neither SurfaceNet nor the embedding trained on it
    rs = render_scene(random_scene(seed), ring_rig(8, (96, 72)), seed, noise_sigma=0.005)
    res = triplet_accuracy(models.embedding, [PatchScene(seed, n_points=200, rendered=rs)], n_per_scene=160, seed=3)
    assert res["n"] >= 100
    assert res["triplet_accuracy"] >= 0.8, res
    assert res["d_neg_mean"] > res["d_pos_mean"] + 0.2, res


def test_embedding_is_unit_length_and_patches_mark_the_image():
    from surfacenet_addon.view_selection.embedding import PatchSampler

    net = ViewEmbedding().eval()
    img = np.zeros((40, 60, 3), np.uint8)
    img[:, 30:] = 200
    K = np.array([[[50.0, 0, 30], [0, 50, 20], [0, 0, 1]]])
    views = ViewStack([img], K, np.eye(3)[None], np.zeros((1, 3)))
    x, ok = PatchSampler(views).patches(torch.tensor([[0.0, 0, 2], [10.0, 0, 2]]), torch.tensor([0, 0]), 0.8)
    assert x.shape == (2, 4, 64, 64) and ok.tolist() == [True, False]
    assert x[0, 3].min() == 1 and x[1, 3].max() == 0  # all in the image / all outside
    assert torch.all(x[0, :3, :, :28] < 0) and torch.all(x[0, :3, :, 36:] > 0)  # dark left, bright right
    e = net(x)
    torch.testing.assert_close(e.norm(dim=1), torch.ones(2))


# ---------------------------------------------------------------------------------------------
# Pair weights


def test_softmax_weights_of_a_cube_sum_to_one():
    g = torch.Generator().manual_seed(0)
    scores = torch.randn(50, 28, generator=g) * 5
    cand = torch.rand(50, 28, generator=g) < 0.4
    cand[0] = False  # a cube without candidates
    w = cube_softmax(scores, cand)
    s = w.sum(1)
    torch.testing.assert_close(s[1:][cand[1:].any(1)], torch.ones(int(cand[1:].any(1).sum())))
    assert s[0] == 0 and torch.all(w[~cand] == 0) and torch.all(w >= 0)


def test_pair_distances_equal_the_gathered_differences():
    from surfacenet_addon.view_selection.weighting import pair_distances

    g = torch.Generator().manual_seed(0)
    emb = torch.nn.functional.normalize(torch.randn(7, 9, 128, generator=g), dim=-1)
    emb[torch.rand(7, 9, generator=g) < 0.3] = 0  # views that do not see the cube
    emb[:, 4] = emb[:, 3]  # identical patches: distance 0
    iu, ju = torch.triu_indices(9, 9, 1)
    want = (emb[:, iu] - emb[:, ju]).norm(dim=-1)
    got = pair_distances(emb, iu, ju)
    assert got.dtype == torch.float32 and got.shape == want.shape
    torch.testing.assert_close(got, want, atol=1e-6, rtol=1e-6)


def test_r_is_symmetric_in_the_two_views():
    net = PairWeightNet()
    ei, ej = torch.nn.functional.normalize(torch.randn(2, 10, 128), dim=-1)
    th, d = torch.rand(10), torch.rand(10)
    torch.testing.assert_close(net(th, d, ei, ej), net(th, d, ej, ei))


def test_top_pairs_follow_the_weights_and_cap_views():
    V = 5
    iu, ju = np.triu_indices(V, 1)
    w = np.array([[0.4, 0.3, 0.1, 0.05, 0.05, 0.04, 0.03, 0.02, 0.005, 0.005]])
    cand = np.ones_like(w, bool)
    pairs, pw = top_pairs(w, cand, iu, ju, 3, V, max_pairs_per_view=2)
    # (0,1) 0.4, (0,2) 0.3, (0,3) skipped (view 0 twice already), (0,4) skipped, (1,2) 0.05
    assert pairs[0].tolist() == [[0, 1], [0, 2], [1, 2]]
    np.testing.assert_allclose(pw[0], [0.4, 0.3, 0.05])
    q = _pair_index(pairs, V)
    assert [(iu[k], ju[k]) for k in q[0]] == [(0, 1), (0, 2), (1, 2)]


def test_plan_has_select_pairs_format_and_geometric_mean_is_the_rule(scene):
    job, views, _ = scene
    from surfacenet_addon.pipeline import plan_cubes

    grid, origins, gp, gw, _ = plan_cubes(job, PairRule())
    s, nv = job.cube_size, 3
    pts = cube_test_points(origins, grid.origin, grid.voxel_size, s)
    cams = job.cameras
    cov = view_coverage(pts, np.stack([c.K for c in cams]), np.stack([c.R for c in cams]), np.stack([c.t for c in cams]),
                        np.array([[c.width, c.height] for c in cams], float))
    ang = pair_angles(pts[:, -1], np.stack([c.center for c in cams]))
    gp, gw, _ = select_pairs(cov, ang, nv)
    models = _random_models()
    for pairs, fusion in (("learned", "learned"), ("learned", "mean"), ("geometric", "learned"), ("geometric", "mean")):
        plan = plan_view_pairs(models, views, pts[:, -1], s * grid.voxel_size, cov, ang, nv, PairRule(), pairs, fusion,
                               rejection=False, geometric=(gp, gw))
        assert plan.pairs.shape == gp.shape and plan.pairs.dtype == np.int16
        assert plan.weights.shape == gw.shape and plan.weights.dtype == np.float32
        assert np.all((plan.weights > 0) == (plan.pairs[..., 0] >= 0))
        assert np.all(plan.weights.sum(1) <= 1 + 1e-5) if fusion == "learned" else np.all(plan.weights <= 1)
        assert plan.keep.all()
        if pairs == "geometric":
            np.testing.assert_array_equal(plan.pairs, gp)
        if fusion == "learned":  # best first
            assert np.all(np.diff(plan.weights, axis=1)[plan.pairs[:, 1:, 0] >= 0] <= 1e-7) or pairs == "geometric"
    same = plan_job_pairs(cams, views, grid, origins, s, nv, (gp, gw), "geometric", "mean", rejection=False)
    np.testing.assert_array_equal(same.pairs, gp)
    np.testing.assert_array_equal(same.weights, gw)
    # A temperature above 1 keeps the learned pairs and flattens their weights.
    sharp = plan_view_pairs(models, views, pts[:, -1], s * grid.voxel_size, cov, ang, nv, PairRule(), "learned",
                            "learned", rejection=False, geometric=(gp, gw))
    models.pair_weight.config = dataclasses.replace(models.pair_weight.config, temperature=3.0)
    flat = plan_view_pairs(models, views, pts[:, -1], s * grid.voxel_size, cov, ang, nv, PairRule(), "learned",
                           "learned", rejection=False, geometric=(gp, gw))
    np.testing.assert_array_equal(flat.pairs, sharp.pairs)
    share = lambda w: w[:, 0] / np.maximum(w.sum(1), 1e-12)  # noqa: E731
    used = (sharp.pairs[:, 1, 0] >= 0) & (sharp.weights[:, 0] > sharp.weights[:, -1] + 1e-6)
    assert used.any() and np.all(share(flat.weights)[used] < share(sharp.weights)[used])


# ---------------------------------------------------------------------------------------------
# Rejection


def test_logistic_fit_separates_and_pos_weight_moves_the_boundary():
    rng = np.random.default_rng(0)
    d = np.concatenate([rng.normal(0.4, 0.1, 500), rng.normal(1.0, 0.1, 500)])
    y = np.concatenate([np.ones(500), np.zeros(500)])
    a, b = fit_logistic(d, y)
    m = RejectionModel(a, b)
    assert a < 0 and 0.6 < m.d_max < 0.8
    a2, b2 = fit_logistic(d, y, pos_weight=0.95)
    assert RejectionModel(a2, b2).d_max > m.d_max
    keep, counts = reject_cubes(m, torch.tensor([[0.3, 1.2], [1.1, 1.3], [0.0, 0.0]]),
                                torch.tensor([[True, True], [True, True], [False, False]]))
    assert keep.tolist() == [True, False, False]
    assert counts["cubes_rejected"] == 2 and counts["rejected_dissimilar"] == 1 and counts["rejected_few_pairs"] == 1


def test_pairs_of_flat_patches_are_no_evidence_of_surface():
    m = RejectionModel(-3.0, 3.0, min_pair_contrast=0.02)  # similar below d = 1, flat below 0.02
    d = torch.tensor([[0.2, 1.5], [0.2, 0.3], [0.2, 1.5]])
    cand = torch.ones(3, 2, dtype=torch.bool)
    contrast = torch.tensor([[0.05, 0.05, 0.05], [0.001, 0.001, 0.05], [0.001, 0.05, 0.05]])
    iu, ju = torch.tensor([0, 1]), torch.tensor([1, 2])  # pairs (0, 1) and (1, 2)
    informative = informative_pairs(contrast, iu, ju, m.min_pair_contrast)
    assert informative.tolist() == [[True, True], [False, False], [False, True]]
    keep, counts = reject_cubes(m, d, cand, informative=informative)
    # cube 0: a textured similar pair; cube 1: similar pairs, all flat; cube 2: its only
    # similar pair is flat, its textured pair dissimilar
    assert keep.tolist() == [True, False, False]
    assert counts["rejected_flat"] == 1 and counts["cubes_rejected"] == 2
    assert reject_cubes(m, d, cand)[0].tolist() == [True, True, True]  # without contrast
    assert RejectionModel.from_dict({"coef": -3.0, "bias": 3.0}).min_pair_contrast == MIN_PAIR_CONTRAST


def test_patch_contrast_is_the_raw_contrast_below_the_floor():
    from surfacenet_addon.view_selection.embedding import normalise_patches, patch_contrast

    g = torch.Generator().manual_seed(0)
    base = torch.rand(4, 3, 1, 1, generator=g)
    raw = base + torch.tensor([0.003, 0.01, 0.03, 0.2]).view(4, 1, 1, 1) * torch.randn(4, 3, 16, 16, generator=g)
    x = normalise_patches(raw, torch.ones(4, 1, 16, 16), 0.05)
    c = patch_contrast(x, 0.05)
    true = (raw - raw.mean((2, 3), keepdim=True)).pow(2).mean((1, 2, 3)).sqrt()
    torch.testing.assert_close(c[:3], true[:3], rtol=1e-4, atol=1e-6)
    assert c[3] == pytest.approx(0.05)


@pytest.mark.parametrize("seed, flat", [(900_011, True), (900_013, False)])
def test_rejection_skips_free_space_against_a_flat_backdrop(tmp_path, seed, flat):
    """A tall box over a scene: shot against one flat colour (900 011), the cubes that the
    cameras see only against the backdrop go; every cube holding surface stays, also the
    faintly textured ones of 900 013 (lost at a contrast floor of 0.01)."""
    from surfacenet_addon.job import load_job
    from surfacenet_addon.pipeline import plan_cubes
    from surfacenet_addon.training.synthetic_scene import write_scene

    path = str(tmp_path / "flat")
    write_scene(path, seed=seed, n_views=8, size=(96, 72), voxel_size=0.03,
                bbox=(-1.3, -1.3, -0.1, 1.3, 1.3, 2.5), flat_backdrop=flat)
    job = load_job(path)
    views = ViewStack([load_image(c.image_path) for c in job.cameras], *(np.stack([getattr(c, k) for c in job.cameras]) for k in ("K", "R", "t")))
    ref = np.load(os.path.join(path, "reference.npy"))
    grid, origins, gp, gw, _ = plan_cubes(job, PairRule())
    s = job.cube_size
    plan = plan_job_pairs(job.cameras, views, grid, origins, s, 3, (gp, gw), "learned", "learned", rejection=True)
    surf = surface_voxels_per_cube(origins, grid.origin, grid.voxel_size, s, cube_margin(s), ref, grid.shape)
    assert surf.sum() > 500
    lost = (surf > 0) & ~plan.keep
    assert not lost.any(), f"rejected {lost.sum()} cubes holding {surf[lost].sum()} surface voxels"
    assert plan.counts["rejected_flat"] >= (1 if flat else 0)
    assert plan.counts["rejected_flat"] <= plan.counts["cubes_rejected"] == int((~plan.keep).sum())


def test_rejection_keeps_every_cube_that_holds_surface(scene):
    job, views, ref = scene
    from surfacenet_addon.pipeline import plan_cubes

    grid, origins, gp, gw, _ = plan_cubes(job, PairRule())
    s = job.cube_size
    plan = plan_job_pairs(job.cameras, views, grid, origins, s, 3, (gp, gw), "learned", "learned", rejection=True)
    surf = surface_voxels_per_cube(origins, grid.origin, grid.voxel_size, s, cube_margin(s), ref, grid.shape)
    assert surf.sum() > 1000 and (surf == 0).sum() >= 5
    lost = (surf > 0) & ~plan.keep
    assert not lost.any(), f"rejected {lost.sum()} cubes holding {surf[lost].sum()} surface voxels"
    empty_skipped = float((~plan.keep & (surf == 0)).sum() / (surf == 0).sum())
    print(f"empty cubes skipped: {empty_skipped:.0%} of {(surf == 0).sum()}")
    assert plan.counts["cubes_rejected"] == int((~plan.keep).sum())
    # Conservative by calibration (training/view_pairs_training.calibrate_rule): it skips few
    # of the cubes next to the surface in a tight box, but some.
    assert (~plan.keep & (surf == 0)).sum() >= 1


# ---------------------------------------------------------------------------------------------
# Weights file


def test_weights_round_trip(tmp_path):
    models = _random_models(1)
    path = str(tmp_path / "vp.pt")
    save_view_pair_weights(path, models)
    back = load_view_pair_weights(path)
    x = torch.randn(3, 4, 64, 64)
    torch.testing.assert_close(back.embedding(x), models.embedding.half().float()(x), atol=2e-2, rtol=0)
    assert back.rejection == models.rejection and back.meta == {"test": True}
    blob = torch.load(path, weights_only=True)
    assert all(v.dtype == torch.float16 for v in blob["embedding"]["state_dict"].values() if v.is_floating_point())
    save_view_pair_weights(str(tmp_path / "again.pt"), back)
    again = load_view_pair_weights(str(tmp_path / "again.pt"))
    for a, b in zip(again.pair_weight.state_dict().values(), back.pair_weight.state_dict().values()):
        torch.testing.assert_close(a, b)


def test_shipped_weights_load_and_are_small():
    models = load_view_pair_weights()
    assert os.path.getsize(SHIPPED_VIEW_PAIRS) < 4e6
    assert models.embedding.config.dim == 128 and models.pair_weight.config.hidden == 100
    assert models.rejection.coef < 0


def test_corrupt_or_wrong_files_give_clear_errors(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file at all")
    with pytest.raises(WeightsError, match="corrupt"):
        load_view_pair_weights(str(bad))
    path = str(tmp_path / "vp.pt")
    save_view_pair_weights(path, _random_models())
    data = open(path, "rb").read()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(WeightsError, match="corrupt"):
        load_view_pair_weights(str(tmp_path / "cut.pt"))
    torch.save({"format": "surfacenet-weights", "version": 1}, str(tmp_path / "other.pt"))
    with pytest.raises(WeightsError, match="not a view-pair weights file"):
        load_view_pair_weights(str(tmp_path / "other.pt"))
    blob = torch.load(path, weights_only=True)
    blob["embedding"]["state_dict"].pop("head.weight")
    torch.save(blob, str(tmp_path / "short.pt"))
    with pytest.raises(WeightsError, match="do not fit"):
        load_view_pair_weights(str(tmp_path / "short.pt"))
    with pytest.raises(WeightsError, match="not found"):
        load_view_pair_weights(str(tmp_path / "missing.pt"))


def _r_cubes(n, K=8, dim=128, voxels=512, seed=0):
    """Cubes whose pair 0 predicts the labels and whose other pairs guess; pair 0 stands out
    by a small patch distance d, as a pair that sees the surface does (the embeddings carry
    nothing here, so r has to learn from d)."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n):
        label = torch.rand(voxels, generator=g) < 0.15
        probs = torch.rand(K, voxels, generator=g) * 0.6 + 0.2
        probs[0] = torch.where(label, 0.9, 0.1)
        d = torch.rand(K, generator=g) * 0.4 + 1.0
        d[0] = 0.3
        e = torch.zeros(K, dim)
        out.append({"theta": torch.full((K,), 0.4), "d": d, "ei": e, "ej": e, "probs": probs.half(),
                    "label": label, "mask": torch.ones(voxels, dtype=torch.bool)})
    return out


@pytest.mark.parametrize("holdout", [0.0, 0.25])
def test_r_learns_to_weigh_the_pair_that_predicts_the_surface(holdout):
    from surfacenet_addon.training.view_pairs_training import train_r

    r = train_r(_r_cubes(40), weight_decay=1e-4, holdout=holdout)
    test = _r_cubes(10, seed=1)
    with torch.no_grad():
        w = torch.stack([torch.softmax(r(c["theta"], c["d"], c["ei"], c["ej"]), 0) for c in test])
    assert (w.argmax(1) == 0).all()
    assert w[:, 0].mean() > 0.5


def test_temperature_flattens_the_weights_but_keeps_their_order():
    g = torch.Generator().manual_seed(3)
    scores = torch.randn(20, 15, generator=g) * 3
    cand = torch.rand(20, 15, generator=g) < 0.6
    w1, w2 = cube_softmax(scores, cand), cube_softmax(scores, cand, temperature=2.0)
    torch.testing.assert_close(w2.sum(1)[cand.any(1)], torch.ones(int(cand.any(1).sum())))
    def order(w):  # candidates by decreasing weight, then the others in index order
        return torch.argsort(torch.where(cand, -w, float("inf")), dim=1, stable=True)

    assert torch.equal(order(w1), order(w2))
    top = cand.sum(1) > 1
    assert torch.all(w2.max(1).values[top] < w1.max(1).values[top])


def _cubes_with_a_dominant_pair(net, n, top_is_right, K=6, seed=0):
    """32³ cubes with a plane of surface, on which r (net) puts one pair far ahead. The pairs
    see the plane (0.8 on it, 0.2 off). The pairs that are not trusted also fire (0.95) on a
    third of the voxels far from it, as a pair that mistakes free space for surface: the
    others when top_is_right, else the top pair."""
    g = torch.Generator().manual_seed(seed)
    z = torch.arange(32).view(32, 1, 1).expand(32, 32, 32).reshape(-1)
    label, far = (z == 16) | (z == 17), z < 10
    out = []
    for _ in range(n):
        theta, d = torch.rand(K, generator=g), torch.rand(K, generator=g)
        ei, ej = torch.nn.functional.normalize(torch.randn(2, K, 128, generator=g), dim=-1)
        with torch.no_grad():
            top = int(net(theta, d, ei, ej).argmax())
        probs = torch.where(label, 0.8, 0.2).repeat(K, 1)
        wrong = [k for k in range(K) if k != top] if top_is_right else [top]
        ghost = far & (torch.rand(len(wrong), z.numel(), generator=g) < 0.33)
        probs[wrong] = torch.where(ghost, 0.95, probs[wrong])
        out.append({"theta": theta, "d": d, "ei": ei, "ej": ej, "probs": probs.half(), "label": label,
                    "mask": torch.ones(z.numel(), dtype=torch.bool)})
    return out


def test_calibrated_temperature_follows_whether_the_top_pair_can_be_trusted():
    from surfacenet_addon.training.view_pairs_training import calibrate_temperature

    net = PairWeightNet()
    with torch.no_grad():  # r ≈ 10 sigmoid(5 − 10 d): at temperature 1 the pair of smallest d takes most weight
        net.hidden.weight.zero_()
        net.hidden.weight[:, 1] = -10.0
        net.hidden.bias.fill_(5.0)
        net.out.weight.fill_(0.1)
    # the cubes' probabilities (surface 0.8, free space 0.2, ghosts 0.95) are built for τ 0.7
    t_wrong, f_wrong = calibrate_temperature(net, _cubes_with_a_dominant_pair(net, 6, top_is_right=False), nv=5,
                                             tau=0.7)
    assert t_wrong > 1.0 and f_wrong[str(t_wrong)] > f_wrong["1.0"] + 0.05
    t_right, f_right = calibrate_temperature(net, _cubes_with_a_dominant_pair(net, 6, top_is_right=True), nv=5,
                                             tau=0.7)
    assert t_right == 1.0 and f_right["1.0"] > f_right["4.0"]
