"""SurfaceNet for inference: the same function as a trained `SurfaceNet` in eval mode, faster.

`optimise(model, runtime)` returns a module with the same `forward(x, logits=False)`. What it
changes, and why each change is exact:

- **BatchNorm folded into the convolution after it.** Eval-mode BN is per-channel affine,
  BN(h) = a·h + b, and sits *before* each conv, whose zero padding applies to BN's output.
  So conv_W(pad0(a·h + b)) = conv_{W·a}(pad0(h)) + C, where C = conv_W(pad0(b)) + bias
  does not depend on the input: it equals conv bias + Σ W·b in the interior and differs
  only where taps fall into the padding. C is computed once per spatial size (exactly, in
  float64, on a (2d+1)³ grid: each axis has only three cases: low border, interior, high
  border) and added inside the convolution. Folding with the interior constant alone
  would be wrong near the border, and the error grows inward by a voxel per layer: it
  reaches the cube core that the pipeline keeps.
- **Add and ReLU fused into the convolution** (oneDNN post-ops,
  `torch.ops.mkldnn._convolution_pointwise.binary`): one pass over each activation instead
  of three (BN, conv, ReLU). Side outputs and y are 1×1×1 convs: BN folds into them exactly
  (no padding); y's sigmoid is fused too.
- **Weights stored in the compute dtype** (bf16 on CPUs with AMX), packed once into oneDNN's
  blocked layout, and activations kept channels_last_3d: no fp32 ↔ bf16 casts and weight
  reorders per call as under autocast.
- **Full-resolution layers one sample at a time** (l1, the side outputs, l5, y); the (s/2)³
  and (s/4)³ layers see the whole batch. Same arithmetic, better use of two cores, and only
  one sample's full-resolution activations in memory.
- Side outputs are upsampled and passed through the sigmoid in fp32 (torch's bf16 trilinear
  kernel is slower), s3 and s4 together.

The result matches the plain model to fp32 rounding in fp32 and to bf16 rounding in bf16
(tests/backend/test_inference.py); docs/BENCHMARKS.md has the measured gains. On CUDA (and
where oneDNN is missing) the same folded network runs with plain ops (conv3d + add + relu)
and cuDNN picks the kernels (not measured yet: no GPU was available).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .surfacenet import SurfaceNet

__all__ = ["FusedSurfaceNet", "optimise", "mkldnn_fusion_available"]


def mkldnn_fusion_available() -> bool:
    """True when this torch build has oneDNN convolutions with fused post-ops."""
    return torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_convolution_pointwise")


def _bn_affine(bn: nn.BatchNorm3d):
    """Eval-mode BN as (a, b), float64: BN(h) = a·h + b per channel."""
    var = bn.running_var.double()
    a = bn.weight.double() / torch.sqrt(var + bn.eps)
    b = bn.bias.double() - bn.running_mean.double() * a
    return a, b


def _axis_index(S: int, m: int, d: int) -> torch.Tensor:
    """Map each of S positions along an axis to its class position in a grid of m = 2d + 1:
    x < d → x (taps at −d fall out), x ≥ S − d → x − (S − m) (taps at +d fall out), else d."""
    x = torch.arange(S)
    return torch.where(x < d, x, torch.where(x >= S - d, x - (S - m), torch.full_like(x, d)))


class _FoldedConv(nn.Module):
    """BN → conv (k³, padding = dilation·(k//2)) folded into one conv, plus the constant map C
    for a padded conv. Holds float64 masters and casts (and packs) on first use per dtype.

    w64: (Cout, Cin, k, k, k) the folded weight W·a; b64: (Cout,) its bias (for 1×1×1: the
    whole shift folded in; for padded convs C carries the bias). c_source (padded convs only):
    the unfolded W, the BN shift b (Cin,) and the conv bias, from which C is built."""

    def __init__(self, w64, b64, padding, dilation, c_source=None):
        super().__init__()
        self.padding, self.dilation = int(padding), int(dilation)
        self.register_buffer("w64", w64, persistent=False)
        self.register_buffer("b64", b64, persistent=False)
        self._c_source = c_source  # float64, not a buffer: never cast by module.to(dtype)
        self.prepack = True
        self._cache = {}

    @classmethod
    def from_bn_conv(cls, seq: nn.Sequential) -> "_FoldedConv":
        bn, conv = seq[0], seq[1]
        a, b = _bn_affine(bn)
        w = conv.weight.detach().double()
        bias = conv.bias.detach().double() if conv.bias is not None else torch.zeros(w.shape[0], dtype=torch.float64)
        wa = w * a.view(1, -1, 1, 1, 1)
        if conv.padding[0] == 0:
            # 1×1×1: no padding, so the shift folds into the bias exactly.
            return cls(wa, bias + (w.sum((2, 3, 4)) * b).sum(1), 0, conv.dilation[0])
        return cls(wa, bias, conv.padding[0], conv.dilation[0], (w, b, bias))

    @property
    def has_constant(self) -> bool:
        return self.padding > 0 and self._c_source is not None

    def constant_map(self, S: int, dtype, device, batch: int = 1) -> torch.Tensor:
        """C (batch, Cout, S, S, S): what the folded conv must add at each position (exact).

        oneDNN's fused add only runs fast when C has the output's full shape (a batch
        broadcast falls back to a reference kernel, ~1000x slower), so C is stored repeated
        for the largest batch seen and sliced for smaller ones."""
        key = (S, dtype, str(device))
        have = self._cache.get(key)
        if have is None or have.shape[0] < batch:
            w, b, bias = self._c_source
            d = self.dilation
            m = 2 * d + 1
            n = min(S, m)
            src = b.view(1, -1, 1, 1, 1).expand(1, b.numel(), n, n, n)
            small = F.conv3d(src, w, bias, padding=self.padding, dilation=d)  # (1, Cout, n, n, n)
            if n < S:
                i = _axis_index(S, m, d)
                small = small[:, :, i][:, :, :, i][:, :, :, :, i]
            one = small.to(device=device, dtype=dtype)
            have = one.expand(max(batch, 1), -1, -1, -1, -1).contiguous(memory_format=torch.channels_last_3d)
            self._cache[key] = have
        return have[:batch]

    def params(self, dtype, device, packed_for=None):
        """(weight, bias) in dtype on device. packed_for: an input shape; the weight is then
        reordered once into oneDNN's blocked layout (else oneDNN reorders it on every call:
        15 % of the time of the 8³ layers)."""
        key = ("p", dtype, str(device), None if packed_for is None else tuple(packed_for[1:]))
        if key not in self._cache:
            w = self.w64.to(device=device, dtype=dtype).contiguous(memory_format=torch.channels_last_3d)
            b = self.b64.to(device=device, dtype=dtype)
            if packed_for is not None:
                p, d = [self.padding] * 3, [self.dilation] * 3
                w = torch._C._nn.mkldnn_reorder_conv3d_weight(w.to_mkldnn(), p, [1] * 3, d, 1, [1, *packed_for[1:]])
            self._cache[key] = (w, b)
        return self._cache[key]

    def forward(self, h: torch.Tensor, post: str = "relu", fused: bool = True):
        """conv(h) (+ C) → post; post: relu | sigmoid | none."""
        w, bias = self.params(h.dtype, h.device, h.shape if fused and self.prepack else None)
        p, d, st = [self.padding] * 3, [self.dilation] * 3, [1] * 3
        if not self.has_constant:
            if fused:
                return torch.ops.mkldnn._convolution_pointwise(h, w, bias, p, st, d, 1, post, [], "")
            out = F.conv3d(h, w, bias, padding=p, dilation=d)
        else:
            add = self.constant_map(h.shape[-1], h.dtype, h.device, h.shape[0] if fused else 1)
            if fused:
                if post == "none":
                    return torch.ops.mkldnn._convolution_pointwise.binary(h, add, w, None, p, st, d, 1, "add", None, None, [], None)
                return torch.ops.mkldnn._convolution_pointwise.binary(h, add, w, None, p, st, d, 1, "add", None, post, [], "")
            out = F.conv3d(h, w, None, padding=p, dilation=d).add_(add)
        if post == "relu":
            return out.relu_()
        if post == "sigmoid":
            return out.sigmoid_()
        return out


class FusedSurfaceNet(nn.Module):
    """A trained SurfaceNet with BN folded, post-ops fused and weights in `dtype`.

    model: the SurfaceNet (its eval-mode statistics are used; it is not modified).
    dtype: compute dtype (torch.bfloat16 or torch.float32; float16 on CUDA).
    fused: use oneDNN fused convolutions (CPU only); False runs plain conv + add + relu.
    full_res_chunk: samples per call of the full-resolution layers (l1, the side outputs'
    upsampling, l5, y); the (s/2)³ and (s/4)³ layers always see the whole batch. On the CPU,
    1: oneDNN scales to two cores better on one 32³ sample than on four, and a sample's
    activations stay in cache (measured in docs/BENCHMARKS.md). None: the whole batch.
    prepack: reorder each weight into oneDNN's blocked layout once (fused path only).
    """

    def __init__(self, model: SurfaceNet, dtype: torch.dtype = torch.bfloat16, fused: bool | None = None,
                 device: torch.device | str = "cpu", full_res_chunk: int | None = 1, prepack: bool = True):
        super().__init__()
        self.config = model.config
        self.dtype = dtype
        self.device = torch.device(device)
        if fused is None:
            fused = self.device.type == "cpu" and mkldnn_fusion_available()
        self.fused = fused
        self.full_res_chunk = full_res_chunk
        with torch.no_grad():
            for g in ("l1", "l2", "l3", "l4", "l5"):
                group = getattr(model, g)
                setattr(self, g, nn.ModuleList(_FoldedConv.from_bn_conv(m) for m in group if isinstance(m, nn.Sequential)))
            for name in ("s1", "s2", "s3", "s4", "y"):
                setattr(self, name, _FoldedConv.from_bn_conv(getattr(model, name)))
        for m in self.modules():
            if isinstance(m, _FoldedConv):
                m.prepack = prepack and fused
        self.to(self.device)
        self.eval()

    def _group(self, layers, h):
        for layer in layers:
            h = layer(h, "relu", self.fused)
        return h

    def _upsampled_sigmoid(self, v, size):
        # Upsampling and sigmoid in fp32: torch's bf16 trilinear kernel is ~2x slower on the CPU.
        return F.interpolate(v.float(), size=size, mode="trilinear", align_corners=False).sigmoid_().to(self.dtype)

    def forward(self, x: torch.Tensor, logits: bool = False) -> torch.Tensor:
        """x: (B, 6, s, s, s) any float dtype/layout → (B, 1, s, s, s) in self.dtype."""
        with torch.autocast(x.device.type, enabled=False):
            x = x.to(device=self.device, dtype=self.dtype, memory_format=torch.channels_last_3d)
            size = x.shape[-3:]
            B = x.shape[0]
            step = self.full_res_chunk or B
            chunks = [slice(a, min(a + step, B)) for a in range(0, B, step)]
            s1, pooled = [], []
            for sl in chunks:
                f1 = self._group(self.l1, x[sl])
                s1.append(self.s1(f1, "sigmoid", self.fused))
                pooled.append(F.max_pool3d(f1, 2))
                del f1
            f2 = self._group(self.l2, torch.cat(pooled, 0) if len(pooled) > 1 else pooled[0])
            f3 = self._group(self.l3, F.max_pool3d(f2, 2))
            f4 = self._group(self.l4, f3)
            # s3 and s4 share a resolution: one upsampling for both.
            low2 = self.s2(f2, "none", self.fused)
            low34 = torch.cat([self.s3(f3, "none", self.fused), self.s4(f4, "none", self.fused)], 1)
            out = []
            for i, sl in enumerate(chunks):
                sides = torch.cat([s1[i], self._upsampled_sigmoid(low2[sl], size), self._upsampled_sigmoid(low34[sl], size)], 1)
                h = self._group(self.l5, sides)
                out.append(self.y(h, "none" if logits else "sigmoid", self.fused))
            return torch.cat(out, 0) if len(out) > 1 else out[0]


def optimise(model: SurfaceNet, runtime) -> nn.Module:
    """The fastest exact inference form of `model` for a `runtime.Runtime`.

    CPU with bf16 or fp32: FusedSurfaceNet (oneDNN fused convolutions, channels_last_3d, the
    full-resolution layers one sample at a time). CUDA and MPS: FusedSurfaceNet with plain ops
    in the runtime's dtype on the whole batch (and cuDNN autotuning on CUDA). The model's running
    BN statistics are used (eval semantics) whatever its mode; it is not modified.
    The returned module ignores autocast (it already runs in its dtype); its output is in
    that dtype, so call `.float()` on it as on an autocast output.
    """
    dev = torch.device(runtime.device)
    if dev.type in ("cuda", "mps"):
        if dev.type == "cuda":
            torch.backends.cudnn.benchmark = True
        return FusedSurfaceNet(model, runtime.dtype, fused=False, device=dev, full_res_chunk=None)
    dtype = runtime.dtype if runtime.dtype in (torch.float32, torch.bfloat16) else torch.float32
    return FusedSurfaceNet(model, dtype, device=dev)
