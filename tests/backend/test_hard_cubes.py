"""Hard examples (training/hard_cubes.py): the pool keeps the highest-loss cubes, each is
replayed a bounded number of times, and a run with it resumes exactly."""
import pytest
import torch

from surfacenet_addon.training.hard_cubes import HardCubes, per_cube_loss
from surfacenet_addon.training.train import Trainer, balanced_bce

from test_training import small_config


def _cubes(n, s=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 2, 6, s, s, s, generator=g)
    label = torch.rand(n, s, s, s, generator=g) < 0.2
    mask = torch.rand(n, s, s, s, generator=g) < 0.9
    return x, label, mask


def test_per_cube_loss_is_the_balanced_loss_of_each_cube():
    x, label, mask = _cubes(3)
    p = torch.rand(3, 4, 4, 4, generator=torch.Generator().manual_seed(1))
    got = per_cube_loss(p, label, mask, 0.9)
    want = torch.stack([balanced_bce(p[i:i + 1], label[i:i + 1], mask[i:i + 1], 0.9) for i in range(3)])
    assert torch.allclose(got, want, rtol=1e-5)


def test_the_pool_keeps_the_hardest_cubes_and_replays_each_at_most_twice():
    pool = HardCubes(capacity=3, per_step=2, max_replays=2)
    assert pool.take() is None
    x, label, mask = _cubes(5)
    pool.offer(x, label, mask, torch.tensor([0.1, 0.9, 0.5, 0.3, 0.7]))
    assert len(pool) == 3 and sorted(pool.loss.tolist()) == pytest.approx([0.5, 0.7, 0.9])
    rx, rlabel, rmask, replays = pool.take()
    assert torch.allclose(rx, x[[1, 4]].half().float()) and torch.equal(rlabel, label[[1, 4]]) and replays.tolist() == [0, 0]
    assert len(pool) == 1  # taken cubes leave the pool until they are offered back
    pool.offer(rx, rlabel, rmask, torch.tensor([0.8, 0.2]), replays)  # replayed once: back in
    assert len(pool) == 3 and pool.replays.tolist().count(1) == 2
    rx, rlabel, rmask, replays = pool.take()  # the two hardest: 0.8 (replayed once) and 0.5 (fresh)
    assert sorted(replays.tolist()) == [0, 1]
    pool.offer(rx, rlabel, rmask, torch.tensor([5.0, 5.0]), replays)
    assert len(pool) == 2 and pool.replays.tolist().count(2) == 0  # the twice-replayed cube is gone


def test_a_run_with_hard_examples_trains_on_them_and_resumes_identically(tmp_path):
    cfg = small_config(batch=2, steps=10, pool=1, hard_per_step=1, hard_pool=4)
    a = Trainer(cfg, str(tmp_path), "cpu")
    a.step_once()
    assert len(a.hard) == 2  # the first batch, nothing to replay yet
    a.step_once()
    assert len(a.hard) == 4  # one taken and trained on with the fresh two; all three offered back
    path = str(tmp_path / "last.pt")
    a.save(path)
    b = Trainer(cfg, str(tmp_path), "cpu")
    b.load(path)
    assert torch.equal(a.hard.loss, b.hard.loss) and torch.equal(a.hard.x, b.hard.x)
    la, lb = a.step_once(), b.step_once()
    assert la == pytest.approx(lb, rel=1e-6, abs=1e-7)
    with pytest.raises(ValueError, match="hard_per_step"):
        type(cfg).from_dict({**cfg.to_dict(), "hard_per_step": 5, "hard_pool": 4})
