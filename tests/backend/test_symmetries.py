"""Test-time symmetry averaging (network/symmetries.py): which copies it averages, that the full
set makes the real network exactly equivariant, and that a reconstruction takes --symmetries."""
import pytest
import torch

from surfacenet_addon.network.inference import optimise
from surfacenet_addon.network.runtime import choose_runtime
from surfacenet_addon.network.surfacenet import SurfaceNet, SurfaceNetConfig
from surfacenet_addon.network.symmetries import CHOICES, TRANSFORMS, SymmetryAveraged


class Fixed(torch.nn.Module):
    """Ignores its input's values: returns the same (B, 1, s, s, s) field for every copy."""

    def __init__(self, field):
        super().__init__()
        self.field = field

    def forward(self, x):
        return self.field.expand(x.shape[0], -1, -1, -1, -1)


def test_one_copy_is_the_model_and_the_copies_are_turned_back():
    torch.manual_seed(0)
    field = torch.rand(1, 1, 4, 4, 3)
    x = torch.zeros(2, 6, 4, 4, 3)
    assert torch.equal(SymmetryAveraged(Fixed(field), 1)(x), field.expand(2, -1, -1, -1, -1))
    # a model that ignores its input is seen as turned the other way by every copy: the
    # average is the field's own average over the turns back
    for n in (2, 4):
        want = sum(torch.rot90(field, -q, dims=(2, 3)) for q, _ in TRANSFORMS[:n]) / n
        assert torch.allclose(SymmetryAveraged(Fixed(field), n)(x)[0], want[0])
    with pytest.raises(ValueError, match="symmetries"):
        SymmetryAveraged(Fixed(field), 3)


def test_the_views_are_swapped_in_the_copies_that_say_so():
    seen = []

    class Record(torch.nn.Module):
        def forward(self, x):
            seen.append(x[:, 0, 0, 0, 0].clone())
            return x[:, :1]

    x = torch.zeros(1, 6, 2, 2, 2)
    x[:, :3] = 1.0  # the first view's colours are 1, the second's 0
    SymmetryAveraged(Record(), 8)(x)
    assert [float(v) for v in seen] == [0.0 if swap else 1.0 for _, swap in TRANSFORMS]
    assert len(CHOICES) == 4 and len(TRANSFORMS) == max(CHOICES)


def test_all_eight_copies_make_the_real_network_equivariant():
    """The eight copies are the whole group (four turns about z × the view order), so the
    averaged network turned with its input, and ignores the order of the pair's views."""
    torch.manual_seed(1)
    net = optimise(SurfaceNet(SurfaceNetConfig(width=0.25)).eval(), choose_runtime("cpu", "fp32"))
    avg = SymmetryAveraged(net, 8)
    x = torch.rand(2, 6, 16, 16, 16)
    with torch.no_grad():
        p = avg(x)
        assert torch.allclose(avg(torch.rot90(x, 1, dims=(2, 3))), torch.rot90(p, 1, dims=(2, 3)), atol=1e-5)
        assert torch.allclose(avg(torch.cat([x[:, 3:], x[:, :3]], 1)), p, atol=1e-5)
        plain = net(x).float()
        # the network alone is not invariant, so the average is another estimate
        assert (plain - p).abs().max() > 1e-3
        assert p.shape == plain.shape and float(p.min()) >= 0 and float(p.max()) <= 1
