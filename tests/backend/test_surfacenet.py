"""SurfaceNet's layers against the paper's Table 1."""
import pytest
import torch

from surfacenet_addon.network.surfacenet import SurfaceNet, SurfaceNetConfig, layer_shapes


@pytest.mark.parametrize("s", [32, 64])
def test_layer_shapes_match_table_1(s):
    shapes = layer_shapes(SurfaceNet(), s)
    h, q = s // 2, s // 4
    assert shapes["l1"] == (32, s, s, s)
    assert shapes["l2"] == (80, h, h, h)
    assert shapes["l3"] == (160, q, q, q)
    assert shapes["l4"] == (300, q, q, q)
    # Side layers are 1x1x1 convs to 16 channels at their group's resolution, then upsampled
    # to s^3 (Table 1 lists the upsampled size); l5 sees their 64-channel concatenation.
    assert shapes["s1"] == (16, s, s, s) and shapes["s2"] == (16, h, h, h)
    assert shapes["s3"] == (16, q, q, q) and shapes["s4"] == (16, q, q, q)
    assert shapes["l5"] == (100, s, s, s)
    assert shapes["y"] == (1, s, s, s)


def test_structure_dilation_batchnorm_and_parameter_count():
    net = SurfaceNet()
    convs = [m for m in net.l4.modules() if isinstance(m, torch.nn.Conv3d)]
    assert len(convs) == 3 and all(c.dilation == (2, 2, 2) for c in convs)
    assert all(c.dilation == (1, 1, 1) for g in (net.l1, net.l2, net.l3, net.l5) for c in g.modules() if isinstance(c, torch.nn.Conv3d))
    # Every conv is preceded by a BatchNorm over its input channels.
    for name, mod in net.named_modules():
        if isinstance(mod, torch.nn.Sequential) and len(mod) == 2 and isinstance(mod[1], torch.nn.Conv3d):
            assert isinstance(mod[0], torch.nn.BatchNorm3d) and mod[0].num_features == mod[1].in_channels, name
    n = sum(p.numel() for p in net.parameters())
    assert 8.7e6 < n < 8.95e6  # the paper quotes 8.85 M


def test_output_is_probability_and_width_multiplier():
    torch.manual_seed(0)
    net = SurfaceNet(SurfaceNetConfig(width=0.25)).eval()
    assert net.config.channels()["l4"] == 75
    x = torch.randn(2, 6, 16, 16, 16)
    with torch.no_grad():
        p = net(x)
        z = net(x, logits=True)
    assert p.shape == (2, 1, 16, 16, 16)
    assert torch.all((p > 0) & (p < 1))
    torch.testing.assert_close(torch.sigmoid(z), p)
    full = sum(p.numel() for p in SurfaceNet().parameters())
    quarter = sum(p.numel() for p in net.parameters())
    assert quarter < full / 10
