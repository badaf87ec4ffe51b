"""Training pipeline: renderer and generator sanity, labels against the SDF, the loss falls,
checkpoints round-trip, the torchrun path at world size 1, and a small network that learns."""
import json
import math
import os
import socket

import pytest
import torch

from surfacenet_addon.training import samples as S
from surfacenet_addon.training.config import TrainConfig
from surfacenet_addon.training.renderer import render
from surfacenet_addon.training.scene_generator import SPHERE, Rig, Scene, look_at, random_rig, random_scene, sdf
from surfacenet_addon.training.train import (
    Trainer, balanced_bce, main, prf, surface_counts, train_step, trivial_baselines, validate, validation_set,
)
from surfacenet_addon.network.weights import load_weights


pytestmark = pytest.mark.slow  # real training steps on rendered samples

@pytest.fixture(autouse=True)
def one_thread():
    """These tests are many small ops: one thread is faster on a shared 2-core machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def sphere_scene(r=0.5, centre=(0.0, 0.0, 0.0)) -> Scene:
    tex = [0, 8.0, 0.8, 0.2, 0.1, 0.1, 0.3, 0.9, 7, 1.0, 0.0, 20.0]
    return Scene(
        kind=torch.tensor([SPHERE]), center=torch.tensor([centre]), rot=torch.eye(3)[None],
        size=torch.tensor([[r, 0, 0, 0]]), bump=torch.zeros(1, 7), tex=torch.tensor([tex]),
    )


def ring_rig(n=8, dist=3.0, W=65, H=65, f=80.0, el_deg=20.0) -> Rig:
    az = torch.arange(n, dtype=torch.float64) * 2 * math.pi / n
    el = torch.full((n,), math.radians(el_deg), dtype=torch.float64)
    eye = torch.stack([dist * torch.cos(el) * torch.cos(az), dist * torch.cos(el) * torch.sin(az), dist * torch.sin(el)], -1)
    R, t = look_at(eye, torch.zeros_like(eye))
    K = torch.tensor([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]], dtype=torch.float64).expand(n, 3, 3).clone()
    return Rig(K, R, t, W, H, "ring")


def small_config(**kw) -> TrainConfig:
    cfg = TrainConfig(width=0.25, batch=4, steps=200, lr=0.05, warmup=10, pool=3, refresh=8, val_cubes=16, val_pairs=2,
                      val_every=10**9, log_every=10**9)
    cfg.sample = S.SampleConfig(s=16, n_pairs=2, max_views=6, image_sizes=((96, 96), (112, 84)))
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg


def test_sphere_depth_at_centre_pixel_is_analytic():
    r, dist = 0.5, 3.0
    rs = S.render_scene(sphere_scene(r), ring_rig(2, dist), seed=0, noise_sigma=0.0)
    d = rs.renders.depth
    assert d.shape == (2, 65, 65)
    assert abs(float(d[0, 32, 32]) - (dist - r)) < 2e-3
    assert math.isinf(float(d[0, 0, 0]))  # the corner ray misses the sphere
    img = rs.renders.images
    assert img.dtype == torch.uint8 and img.shape == (2, 65, 65, 3)
    assert img[0, 32, 32].float().std() > 0 or img[0, 32, 32].float().sum() > 0


def test_generator_and_renders_are_reproducible_from_the_seed():
    a, b, c = random_scene(11), random_scene(11), random_scene(12)
    assert torch.equal(a.center, b.center) and torch.equal(a.tex, b.tex)
    assert not (a.center.shape == c.center.shape and torch.equal(a.center, c.center))
    rig = random_rig(11, max_views=3, sizes=((64, 48),))
    assert torch.equal(rig.R, random_rig(11, max_views=3, sizes=((64, 48),)).R)
    ra, rb = render(a, rig, 11), render(b, rig, 11)
    assert torch.equal(ra.images, rb.images)
    cfg = S.SampleConfig(s=16, max_views=3, image_sizes=((64, 48),))
    rs = S.make_scene(11, cfg)
    c1 = S.sample_cube(rs, cfg, torch.Generator().manual_seed(3))
    c2 = S.sample_cube(rs, cfg, torch.Generator().manual_seed(3))
    assert c1 is not None and torch.equal(c1.centers, c2.centers) and torch.equal(c1.label, c2.label)
    assert torch.equal(c1.pairs, c2.pairs)


def test_labels_lie_within_half_a_voxel_of_the_sphere():
    r = 0.5
    rs = S.render_scene(sphere_scene(r), ring_rig(8), seed=0)
    cfg = S.SampleConfig(s=16, offset_p=0.0, occluded_pair_p=0.0)
    gen = torch.Generator().manual_seed(0)
    n = 0
    for _ in range(5):
        c = S.sample_cube(rs, cfg, gen)
        assert c is not None
        radial = (c.centers.norm(dim=-1) - r).abs()
        assert c.label.any()
        assert float(radial[c.label].max()) < c.voxel / 2 + 1e-4
        assert bool(c.label[radial < c.voxel / 2 - 1e-4].all())
        # the loss ignores only surface voxels (never empty ones)
        assert bool(c.mask[~c.label].all())
        n += int(c.label.sum())
    assert n > 0


def test_surface_voxels_no_pair_sees_are_left_out_of_the_loss():
    # cameras on one side only (a half ring): the far side of the sphere is seen by no view
    rig = ring_rig(8)
    keep = torch.arange(0, 3)
    rig = Rig(rig.K[keep], rig.R[keep], rig.t[keep], rig.width, rig.height)
    rs = S.render_scene(sphere_scene(0.3), rig, seed=0)
    # 32 voxels of ~0.04 around a surface point span the whole sphere (diameter 0.6)
    cfg = S.SampleConfig(s=32, offset_p=0.0, occluded_pair_p=0.0, footprint_min=1.2, footprint_max=1.3, jitter=0.0)
    c = S.sample_cube(rs, cfg, torch.Generator().manual_seed(1))
    centres = c.centers.reshape(-1, 3)
    towards = rig.centers.mean(0)
    facing = (centres @ (towards / towards.norm())).view(c.label.shape)
    hidden = c.label & (facing < -0.1)
    assert hidden.any()
    assert not bool(c.mask[hidden].any())
    assert bool(c.mask[c.label & (facing > 0.1)].float().mean() > 0.8)


def test_batch_shapes_and_balanced_loss():
    cfg = S.SampleConfig(s=16, n_pairs=3, max_views=5, image_sizes=((80, 64),))
    pool = [S.make_scene(i, cfg) for i in range(2)]
    x, label, mask = S.make_batch(pool, 3, cfg, torch.Generator().manual_seed(0))
    assert x.shape == (3, 3, 6, 16, 16, 16) and label.shape == (3, 16, 16, 16) and mask.dtype == torch.bool
    assert label.any()
    p = torch.full(label.shape, 0.5)
    assert float(balanced_bce(p, label, mask, 0.96)) == pytest.approx(math.log(2), rel=1e-5)
    # a voxel outside the mask does not count; positives weigh α, negatives 1 − α
    q = torch.where(label, torch.full_like(p, 0.9), torch.full_like(p, 0.5))
    npos, nneg = float((label & mask).sum()), float((~label & mask).sum())
    expect = (0.96 * npos * -math.log(0.9) + 0.04 * nneg * math.log(2)) / (0.96 * npos + 0.04 * nneg)
    assert float(balanced_bce(q, label, mask, 0.96)) == pytest.approx(expect, rel=1e-4)
    c = surface_counts(label.float(), label, mask, 0.7)
    assert prf(c)["f"] == pytest.approx(1.0)


def _fixed_batches(cfg, n):
    tr = Trainer(cfg, None, "cpu")
    batches = []
    for k in range(n):
        tr.step = k * cfg.refresh
        batches.append(tr.next_batch())
    return batches


def test_training_lowers_the_loss_on_a_small_fixed_set():
    torch.manual_seed(0)
    cfg = small_config(lr=0.05, warmup=5, steps=60, optimizer="sgd")
    batches = _fixed_batches(cfg, 2)
    tr = Trainer(cfg, None, "cpu")
    losses = [train_step(tr.model, tr.opt, *batches[step % 2], cfg, tr.runtime, step) for step in range(40)]
    # The loss the optimiser sees (BatchNorm on batch statistics). The eval-mode loss lags
    # behind BatchNorm's running averages this early, and input changes of 1e-5 moved it
    # between 0.64 and 0.89 of its start at step 40; this one stays at 0.38–0.46.
    first, last = sum(losses[:4]) / 4, sum(losses[-10:]) / 10
    assert last < 0.7 * first, (first, last)


def test_frozen_batchnorm_keeps_its_statistics_while_the_weights_learn():
    """bn_frozen: a fine-tune's batches move the convolutions but not BatchNorm's running
    statistics (the drift that cost every restart on Blender data most of its first loss);
    without it the same step moves both."""
    torch.manual_seed(0)
    batch = _fixed_batches(small_config(), 1)[0]

    def one_step(frozen):
        torch.manual_seed(1)
        cfg = small_config(lr=0.05, warmup=0, steps=10, optimizer="sgd", bn_frozen=frozen)
        tr = Trainer(cfg, None, "cpu")
        before = {k: v.clone() for k, v in tr.net.state_dict().items()}
        train_step(tr.model, tr.opt, *batch, cfg, tr.runtime, 5)
        moved = {k for k, v in tr.net.state_dict().items() if not torch.equal(before[k], v)}
        learnt = {k for k, _ in tr.net.named_parameters()}
        return any(k.endswith(("running_mean", "running_var")) for k in moved), bool(moved & learnt)

    stats_moved, weights_moved = one_step(True)
    assert weights_moved and not stats_moved
    stats_moved, weights_moved = one_step(False)
    assert weights_moved and stats_moved


def test_checkpoint_round_trip_resumes_identically(tmp_path):
    cfg = small_config(batch=2, steps=10)
    a = Trainer(cfg, str(tmp_path), "cpu")
    for _ in range(2):
        a.step_once()
    path = str(tmp_path / "last.pt")
    a.save(path)
    blob = torch.load(path, weights_only=True)  # plain dicts only
    assert blob["step"] == 2
    b = Trainer(cfg, str(tmp_path), "cpu")
    b.load(path)
    la, lb = a.step_once(), b.step_once()
    assert la == pytest.approx(lb, rel=1e-6, abs=1e-7)
    for (k, pa), pb in zip(a.net.state_dict().items(), b.net.state_dict().values()):
        assert torch.allclose(pa.float(), pb.float(), atol=1e-6), k


def test_init_from_weights_starts_a_fresh_run_from_that_network(tmp_path):
    cfg = small_config(batch=2, steps=10)
    a = Trainer(cfg, None, "cpu")
    a.step_once()
    from surfacenet_addon.network.weights import save_weights
    path = str(tmp_path / "w.pt")
    save_weights(path, a.net, half=False)
    b = Trainer(cfg, None, "cpu")
    b.init_from_weights(path)
    assert b.step == 0
    for (k, pa), pb in zip(a.net.state_dict().items(), b.net.state_dict().values()):
        assert torch.equal(pa.float(), pb.float()), k
    # A narrower file is widened (training/widen.py): the run starts from the same function.
    c = Trainer(small_config(width=0.5), None, "cpu")
    c.init_from_weights(path)
    x = torch.rand(1, 6, 16, 16, 16)
    with torch.no_grad():
        assert torch.allclose(a.net.eval()(x), c.net.eval()(x), atol=1e-5)
    save_weights(path, c.net, half=False)
    with pytest.raises(ValueError, match="width"):  # a wider file cannot be narrowed
        Trainer(cfg, None, "cpu").init_from_weights(path)


def test_export_writes_the_checkpoints_network_as_weights(tmp_path):
    cfg = small_config(batch=2, steps=10)
    a = Trainer(cfg, str(tmp_path), "cpu")
    a.step_once()
    a.save(str(tmp_path / "last.pt"))
    out = tmp_path / "step1.pt"
    assert main(["--out", str(tmp_path), "--export", str(out)]) == 0
    model, meta = load_weights(str(out))
    assert meta["step"] == 1 and meta["samples"] == 2 and model.config.width == cfg.width
    for (k, pa), pb in zip(a.net.state_dict().items(), model.state_dict().values()):
        # fp16 storage, like the shipped weights
        assert torch.allclose(pa.float(), pb.float(), rtol=1e-3, atol=1e-3), k
    assert main(["--out", str(tmp_path / "nothing"), "--export", str(out)]) == 2


def test_plain_backdrop_is_one_colour_per_view_and_the_sky_is_not():
    scene, rig = sphere_scene(0.4), ring_rig(3, W=48, H=48)
    for p, flat in ((1.0, True), (0.0, False)):
        r = render(scene, rig, seed=3, noise_sigma=0.0, plain_background_p=p)
        bg = ~torch.isfinite(r.depth)
        assert bg.sum() > 100
        for v in range(len(rig)):
            spread = r.images[v][bg[v]].float().std(0).max()
            assert (spread < 0.6) == flat, (p, v, spread)


def _free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_cli_with_torchrun_environment_gloo_world_size_1_and_resume(tmp_path, monkeypatch):
    cfg = small_config(batch=2, steps=2, val_cubes=2, val_every=2, log_every=1)
    cfg_file = tmp_path / "cfg.json"
    cfg_file.write_text(json.dumps(cfg.to_dict()))
    out = tmp_path / "run"
    monkeypatch.setenv("MASTER_ADDR", "127.0.0.1")
    monkeypatch.setenv("MASTER_PORT", str(_free_port()))
    monkeypatch.setenv("RANK", "0")
    monkeypatch.setenv("LOCAL_RANK", "0")
    monkeypatch.setenv("WORLD_SIZE", "1")
    assert main(["--config", str(cfg_file), "--out", str(out), "--device", "cpu"]) == 0
    assert (out / "last.pt").exists() and (out / "best.pt").exists()
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert json.loads(lines[-1])["step"] == 2
    model, meta = load_weights(str(out / "best.pt"))
    assert model.config.width == 0.25 and meta["step"] == 2
    monkeypatch.setenv("MASTER_PORT", str(_free_port()))
    assert main(["--out", str(out), "--resume", "--steps", "4", "--device", "cpu"]) == 0
    assert torch.load(str(out / "last.pt"), weights_only=True)["step"] == 4


def test_a_small_surfacenet_learns_to_beat_trivial_predictors():
    """The issue-2 learning test: width 0.25 at s = 16, trained here for 100 steps (~40 s) on
    generated cubes, must clearly beat the all-surface predictor's F-score and the best
    constant predictor's loss on held-out validation cubes. (Adam: it gets there in fewer
    steps than SGD, which is what a bounded test needs.) fp32 on every CPU, so that the
    outcome does not depend on whether this one has native bf16. Where it lands still depends
    on the CPU's summation order and the data seed: F 0.53 on an AVX2 CPU, 0.48-0.49 with seeds
    0 and 1 and 0.53 with seeds 2 and 3 on an AVX512-BF16 one (all-surface 0.40, its precision
    0.25), 0.42 at lr 2e-3; so it asks 0.05 above all-surface and a precision 0.05 above the
    surface's share, which every 5e-3 run met with 0.02 to spare."""
    torch.manual_seed(0)
    cfg = small_config(steps=100, lr=5e-3, warmup=5, optimizer="adam", pool=2, refresh=16, val_cubes=12)
    cfg.sample = S.SampleConfig(s=16, n_pairs=2, max_views=4, image_sizes=((80, 64),))
    tr = Trainer(cfg, None, "cpu", precision="fp32")
    val = validation_set(cfg, "cpu")
    base = trivial_baselines(val, cfg)
    while tr.step < cfg.steps:
        tr.step_once()
    m = validate(tr.net, val, cfg, tr.runtime)
    assert m["val_f"] > base["all_surface"]["f"] + 0.05, (m, base)
    assert m["val_precision"] > base["all_surface"]["precision"] + 0.05, (m, base)  # it tells surface from not
    assert m["val_loss"] < base["best_constant_loss"], (m, base)


def test_cosine_by_hours_can_start_where_a_resumed_run_stands():
    from surfacenet_addon.training.train import learning_rate

    cfg = TrainConfig(lr=1e-3, lr_min_ratio=0.05, lr_hours=4.0, warmup=0)
    assert learning_rate(cfg, 5000, 0.0) == pytest.approx(1e-3)
    assert learning_rate(cfg, 5000, 2.0) == pytest.approx(1e-3 * (0.05 + 0.95 * 0.5))
    assert learning_rate(cfg, 5000, 4.0) == pytest.approx(5e-5)
    # A short sitting after 6.5 h: a whole cosine of its own over the next 0.1 h.
    again = TrainConfig(lr=3e-4, lr_min_ratio=0.05, lr_hours=6.6, lr_start_hours=6.5, warmup=0)
    assert learning_rate(again, 9000, 6.5) == pytest.approx(3e-4)
    assert learning_rate(again, 9000, 6.55) == pytest.approx(3e-4 * (0.05 + 0.95 * 0.5))
    assert learning_rate(again, 9000, 6.6) == pytest.approx(1.5e-5)
    assert learning_rate(again, 9000, 7.0) == pytest.approx(1.5e-5)


def test_the_training_clock_does_not_count_a_pause():
    """A step that takes far longer than the recent ones (the run was stopped) adds only
    PAUSE_FACTOR medians to the training hours; ordinary variation counts in full."""
    from surfacenet_addon.training.train import StepClock

    clock = StepClock()
    assert sum(clock.count(dt) for dt in [0.5, 0.6, 0.4] * 4) == pytest.approx(6.0)
    assert clock.count(0.9) == pytest.approx(0.9)  # slower, not paused
    assert clock.count(300.0) == pytest.approx(StepClock.PAUSE_FACTOR * 0.5)
    assert clock.count(0.5) == pytest.approx(0.5)  # and the pause does not move the median
