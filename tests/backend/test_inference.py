"""The inference form of SurfaceNet (BN folded, fused post-ops) against the plain model."""
import pytest
import torch
import torch.nn.functional as F

from surfacenet_addon.network.inference import FusedSurfaceNet, _FoldedConv, mkldnn_fusion_available, optimise
from surfacenet_addon.errors import InputError
from surfacenet_addon.network.runtime import Runtime, choose_runtime, cpu_capability
from surfacenet_addon.network.surfacenet import SurfaceNet, SurfaceNetConfig, _bn_conv

needs_fusion = pytest.mark.skipif(not mkldnn_fusion_available(), reason="torch build without oneDNN fused convolutions")


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Numerics only: one thread keeps these quick on a loaded shared machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _trained_like(width=0.25, seed=0) -> SurfaceNet:
    """A network whose BNs are far from identity: scales of both signs, large shifts."""
    torch.manual_seed(seed)
    net = SurfaceNet(SurfaceNetConfig(width=width))
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm3d):
                m.running_mean.uniform_(-1, 1)
                m.running_var.uniform_(0.3, 2)
                m.weight.uniform_(-1.5, 1.5)
                m.bias.uniform_(-1, 1)
    return net.eval()


def _reference(net, x):
    """The plain model in float64: the ground truth both forms are compared with."""
    ref = SurfaceNet(net.config)
    ref.load_state_dict(net.state_dict())
    with torch.no_grad():
        return ref.double().eval()(x.double(), logits=True)


@pytest.mark.parametrize("s", [16, 12])  # 12: the (s/4)³ = 3³ maps are smaller than the dilated kernel's reach
@pytest.mark.parametrize("fused", [False, pytest.param(True, marks=needs_fusion)])
def test_fp32_matches_plain_model_exactly(s, fused):
    net = _trained_like()
    x = torch.randn(2, 6, s, s, s)
    want = _reference(net, x)
    with torch.no_grad():
        got = FusedSurfaceNet(net, torch.float32, fused=fused)(x, logits=True).double()
        plain = net(x, logits=True).double()
    scale = want.abs().max()
    # As close to float64 as the plain fp32 model is (both are fp32 rounding only).
    assert (got - want).abs().max() <= max(4 * (plain - want).abs().max(), 1e-6 * scale)


def test_constant_map_is_exact_and_differs_from_the_interior_only_at_the_border():
    torch.manual_seed(1)
    for d in (1, 2):
        seq = _bn_conv(5, 7, 3, dilation=d)
        with torch.no_grad():
            seq[0].running_mean.uniform_(-1, 1)
            seq[0].bias.uniform_(-1, 1)
        seq.eval()
        fc = _FoldedConv.from_bn_conv(seq)
        S = 9
        C = fc.constant_map(S, torch.float64, "cpu")[0]
        # Direct: the conv of the BN shift map, zero padded, at full size.
        a = seq[0].weight.double() / torch.sqrt(seq[0].running_var.double() + seq[0].eps)
        b = seq[0].bias.double() - seq[0].running_mean.double() * a
        direct = F.conv3d(b.view(1, -1, 1, 1, 1).expand(1, 5, S, S, S), seq[1].weight.double(),
                          seq[1].bias.double(), padding=d, dilation=d)[0]
        torch.testing.assert_close(C, direct, rtol=0, atol=1e-12)
        interior = C[:, S // 2, S // 2, S // 2]
        inner = C[:, d:S - d, d:S - d, d:S - d]
        assert torch.equal(inner, interior.view(-1, 1, 1, 1).expand_as(inner))
        assert (C[:, 0] - interior.view(-1, 1, 1)).abs().max() > 1e-3  # folding the interior value alone would be wrong


@needs_fusion
def test_bf16_within_bf16_tolerance_of_the_plain_model_where_the_cpu_runs_it():
    """On a CPU with native bf16 (AMX, AVX512-BF16) the fused bf16 form is as close to the
    float64 model as autocast is. Elsewhere (AVX2) oneDNN's bf16 conv3d does not run at all,
    and the product must never try: the runtime refuses bf16 with the reason and picks fp32."""
    if "bf16" not in cpu_capability().native:
        with pytest.raises(InputError, match="bf16 does not run natively.*AVX512-BF16"):
            choose_runtime("cpu", "bf16")
        assert choose_runtime("cpu").dtype == torch.float32
        return
    net = _trained_like()
    x = torch.randn(3, 6, 16, 16, 16)
    want = torch.sigmoid(_reference(net, x))
    with torch.no_grad():
        got = FusedSurfaceNet(net, torch.bfloat16)(x).double()
        with torch.autocast("cpu", dtype=torch.bfloat16):
            auto = net(x.contiguous(memory_format=torch.channels_last_3d)).double()
    err, err_autocast = (got - want).abs().max().item(), (auto - want).abs().max().item()
    assert err < 1e-2
    assert err <= 3 * err_autocast + 1e-3  # no worse than autocast, the way the pipeline ran it


@needs_fusion
def test_batch_chunking_and_paper_width():
    net = _trained_like(width=1.0, seed=2)  # the paper's channel counts (100 in l5: not a multiple of 32)
    x = torch.randn(3, 6, 8, 8, 8)
    fast = FusedSurfaceNet(net, torch.float32)
    with torch.no_grad():
        one = fast(x, logits=True)
        fast.full_res_chunk = 2
        two = fast(x, logits=True)
        fast.full_res_chunk = None
        whole = fast(x, logits=True)
        want = net(x, logits=True)
    for got in (one, two, whole):
        torch.testing.assert_close(got, want, rtol=0, atol=2e-5 * float(want.abs().max()) + 1e-6)


def test_optimise_leaves_the_model_alone_and_ignores_autocast():
    net = _trained_like()
    net.train()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    # The precision the product picks on this CPU (bf16 where native, else fp32).
    rt = Runtime(torch.device("cpu"), choose_runtime("cpu").dtype, channels_last=True)
    fast = optimise(net, rt)
    x = torch.randn(2, 6, 16, 16, 16)
    with torch.inference_mode(), rt.autocast():
        y = fast(rt.prepare_input(x)).float()
    assert net.training
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())
    assert y.shape == (2, 1, 16, 16, 16) and torch.all((y >= 0) & (y <= 1))
    net.eval()
    with torch.no_grad():
        torch.testing.assert_close(y, net(x), rtol=0, atol=2e-2)
