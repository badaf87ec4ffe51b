"""training/distill_l5.py: a slimmer l5 started from the teacher's channels, trained on the
teacher's own side outputs, saved and loaded as an ordinary weights file."""
import torch

from surfacenet_addon.bench import network_flops
from surfacenet_addon.network.surfacenet import SurfaceNet, SurfaceNetConfig
from surfacenet_addon.network.weights import load_weights, save_weights
from surfacenet_addon.training import distill_l5 as D


def _teacher(seed=0):
    torch.manual_seed(seed)
    net = SurfaceNet(SurfaceNetConfig(width=0.25)).eval()
    with torch.no_grad():  # BN statistics that are not the identity, as a trained net's
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm3d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
    return net


def test_keeping_every_channel_is_the_teacher_and_the_trunk_is_shared():
    t = _teacher()
    x = torch.rand(2, 6, 16, 16, 16)
    with torch.no_grad():
        full = t(x, logits=True)
        same = D.pruned_student(t, t.config.channels()["l5"]).eval()(x, logits=True)
        assert torch.equal(D.head_logits(t, D.side_outputs(t, x)), full)
    assert torch.allclose(same, full, atol=1e-6)
    s = D.pruned_student(t, 8)
    assert s.config.channels()["l5"] == 8 and s.l5[0][1].out_channels == 8 and s.y[1].in_channels == 8
    assert torch.equal(s.l1[0][1].weight, t.l1[0][1].weight) and torch.equal(s.s4[1].weight, t.s4[1].weight)
    assert D.agreement(full, full, 0.6) == {"disagree": 0.0, "mean_abs_dp": 0.0}


def test_a_few_steps_of_distillation_bring_the_student_towards_the_teacher():
    t = _teacher(1)
    s = D.pruned_student(t, 6).eval()
    x = torch.rand(4, 6, 16, 16, 16)
    with torch.no_grad():
        sides = D.side_outputs(t, x)
        target = D.head_logits(t, sides)
    params = [q for n, q in s.named_parameters() if n.startswith(("l5.", "y."))]
    opt = torch.optim.Adam(params, lr=3e-3)
    with torch.no_grad():
        first = float(D.distill_loss(D.head_logits(s, sides), target))
    for _ in range(40):
        loss = D.distill_loss(D.head_logits(s, sides), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = D.head_logits(s, sides)
    # the loss is the smallest (the teacher's entropy) where the student gives the teacher's
    # probabilities; the student's excess over it shrinks
    floor = float(D.distill_loss(target, target))
    assert floor < float(D.distill_loss(after, target)) - 1e-7
    assert float(D.distill_loss(after, target)) - floor < 0.5 * (first - floor)


def test_slim_l5_weights_round_trip_and_cost_less(tmp_path):
    t = _teacher(2)
    s = D.pruned_student(t, 5)
    path = str(tmp_path / "slim.pt")
    save_weights(path, s, meta={"distilled_from": "teacher"})
    net, meta = load_weights(path)
    assert net.config == SurfaceNetConfig(width=0.25, l5_channels=5) and meta["distilled_from"] == "teacher"
    x = torch.rand(1, 6, 16, 16, 16)
    with torch.no_grad():
        assert torch.allclose(net(x), s.eval()(x), atol=2e-3)  # stored as fp16
    assert network_flops(32, net.config) < 0.8 * network_flops(32, t.config)
    assert SurfaceNetConfig.from_dict({"width": 0.5}) == SurfaceNetConfig(width=0.5)  # older files
    try:
        D.pruned_student(t, 99)
    except ValueError as e:
        assert "l5 must be in" in str(e)
    else:
        raise AssertionError("an l5 wider than the teacher's was accepted")


def test_the_trainer_fine_tunes_a_distilled_l5_only_when_told_its_shape(tmp_path):
    from surfacenet_addon.training.config import TrainConfig
    from surfacenet_addon.training.train import Trainer, export_checkpoint

    path = str(tmp_path / "slim.pt")
    student = D.pruned_student(_teacher(3), 5)
    save_weights(path, student)
    trainer = Trainer(TrainConfig(width=0.25), None, "cpu", precision="fp32")
    try:
        trainer.init_from_weights(path)
    except ValueError as e:
        assert "l5 of 5 channels" in str(e) and "--set l5_channels=5" in str(e)
    else:
        raise AssertionError("a distilled l5 was loaded into a network of another shape")

    run = tmp_path / "run"
    run.mkdir()
    trainer = Trainer(TrainConfig(width=0.25, l5_channels=5), str(run), "cpu", precision="fp32")
    trainer.init_from_weights(path)
    x = torch.rand(1, 6, 16, 16, 16)
    with torch.no_grad():
        assert torch.allclose(trainer.net.eval()(x), load_weights(path)[0](x), atol=1e-5)
    trainer.save(str(run / "last.pt"))
    export_checkpoint(str(run / "last.pt"), str(tmp_path / "out.pt"))
    net, _ = load_weights(str(tmp_path / "out.pt"))
    assert net.config == SurfaceNetConfig(width=0.25, l5_channels=5)
