"""Widening a trained SurfaceNet (training/widen.py): the wide network starts as the narrow one
and its new channels can learn."""
import pytest
import torch

from surfacenet_addon.network.surfacenet import SurfaceNet, SurfaceNetConfig
from surfacenet_addon.training.widen import widen


def trained_like(cfg: SurfaceNetConfig) -> SurfaceNet:
    """A network with random weights and BatchNorm statistics far from the identity, so that a
    channel put in the wrong place or a statistic left behind changes the output."""
    torch.manual_seed(0)
    net = SurfaceNet(cfg)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm3d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    return net.eval()


@pytest.mark.parametrize("narrow_cfg, wide_cfg", [
    (SurfaceNetConfig(width=0.25), SurfaceNetConfig(width=0.5)),
    (SurfaceNetConfig(width=0.5, l5_channels=24), SurfaceNetConfig(width=0.75, l5_channels=36)),
])
def test_the_widened_network_gives_the_narrow_networks_probabilities(narrow_cfg, wide_cfg):
    narrow = trained_like(narrow_cfg)
    torch.manual_seed(1)
    wide = widen(narrow, SurfaceNet(wide_cfg)).eval()
    assert sum(p.numel() for p in wide.parameters()) > 1.5 * sum(p.numel() for p in narrow.parameters())
    x = torch.rand(2, 6, 16, 16, 16)
    with torch.no_grad():
        a, b = narrow(x, logits=True), wide(x, logits=True)
    assert a.abs().max() > 0.1  # the comparison is not of two near-zero outputs
    assert torch.allclose(a, b, atol=1e-4), (a - b).abs().max()


def test_the_new_channels_get_gradients_and_so_can_learn():
    narrow = trained_like(SurfaceNetConfig(width=0.25))
    wide = widen(narrow, SurfaceNet(SurfaceNetConfig(width=0.5))).eval()
    wide(torch.rand(1, 6, 16, 16, 16), logits=True).sum().backward()
    c_old = narrow.config.channels()["l5"]
    w = wide.y[1].weight  # the output layer's reads of l5: zero for the new l5 channels
    assert torch.all(w[:, c_old:] == 0)
    assert w.grad[:, c_old:].abs().sum() > 0


def test_widening_into_a_narrower_network_is_refused():
    with pytest.raises(ValueError, match="widen"):
        widen(SurfaceNet(SurfaceNetConfig(width=0.5)), SurfaceNet(SurfaceNetConfig(width=0.25)))
