"""process_batch's gather (candidates, per-pair probabilities, colours) against a per-voxel reference."""
from types import SimpleNamespace

import numpy as np
import torch

from surfacenet_addon.network import colored_voxel_cube as cvc_mod
from surfacenet_addon.network.cube_batch import CANDIDATE_FLOOR, process_batch
from surfacenet_addon.network.runtime import choose_runtime


class _Stripes(torch.nn.Module):
    """A deterministic stand-in for SurfaceNet: probability from the two CVCs' colours."""

    def forward(self, x):
        return torch.sigmoid(6 * (x[:, :1] + x[:, 3:4]) + 0.5 * x[:, 1:2] - 0.2)


def _views(rng):
    imgs = [rng.integers(0, 256, (30, 40, 3), dtype=np.uint8) for _ in range(3)]
    K = np.array([[40.0, 0, 20], [0, 40, 15], [0, 0, 1]])
    R = []
    for a in (0.0, 0.25, -0.3):
        R.append([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
    t = np.array([[0.0, 0, 2.0], [0.2, -0.1, 2.2], [-0.2, 0.1, 2.1]])
    return cvc_mod.ViewStack(imgs, np.stack([K] * 3), np.array(R), t)


def test_gather_matches_per_voxel_reference():
    rng = np.random.default_rng(0)
    views = _views(rng)
    s = 8
    grid = SimpleNamespace(origin=np.array([-0.4, -0.35, -0.3]), voxel_size=0.1)
    origins = np.array([[0, 0, 0], [6, 0, 0], [0, 6, 2]], np.int32)
    pairs = np.array([[[0, 1], [1, 2]], [[2, 0], [-1, -1]], [[1, 0], [2, 1]]], np.int16)
    weights = np.array([[0.7, 0.3], [1.0, 0.0], [0.5, 0.5]], np.float32)
    model = _Stripes()
    out = process_batch(model, choose_runtime("cpu", "fp32"), views, grid, origins, pairs, weights, s,
                        SimpleNamespace(net_batch=None), {})
    assert len(out) == 3 and any(o is not None for o in out)
    for b in range(3):
        used = np.unique(pairs[b][pairs[b] >= 0]).tolist()
        raw, valid = cvc_mod.build_grid_cvcs(views, grid.origin, grid.voxel_size,
                                             torch.as_tensor(origins[[b] * len(used)]), s, torch.tensor(used),
                                             subtract_mean=False)
        cvc = cvc_mod.subtract_cube_mean(raw, valid)
        slot = {v: i for i, v in enumerate(used)}
        probs = np.zeros((2, s, s, s), np.float32)
        for k in range(2):
            if weights[b, k] > 0:
                x = cvc_mod.pair_input(cvc, torch.tensor([slot[int(pairs[b, k, 0])]]), torch.tensor([slot[int(pairs[b, k, 1])]]))
                with torch.inference_mode():
                    probs[k] = model(x)[0, 0].numpy()
        want = []
        for i in range(s):
            for j in range(s):
                for k in range(s):
                    fused, acc, wsum = [], 0.0, 0.0
                    for q in range(2):
                        acc += weights[b, q] * probs[q, i, j, k]
                        wsum += weights[b, q]
                        fused.append(acc / wsum if wsum > 0 else 0.0)
                    if max(fused) >= CANDIDATE_FLOOR - 1e-6:
                        want.append((i, j, k))
        if out[b] is None:
            assert not want
            continue
        idx, pp, colors = out[b]
        got = [tuple(r) for r in idx.tolist()]
        # Candidates in C order; a voxel within rounding of the floor may differ.
        assert got == sorted(got)
        assert len(set(got) ^ set(want)) <= 1
        for r, (i, j, k) in enumerate(got):
            np.testing.assert_allclose(pp[r], probs[:, i, j, k], atol=2e-3)  # float16
            ok = valid[:, i, j, k].numpy()
            mean = (raw[:, :, i, j, k].numpy() * ok[:, None]).sum(0) / max(ok.sum(), 1)
            np.testing.assert_allclose(colors[r], np.clip(np.floor(mean * 255 + 0.5), 0, 255), atol=1)
