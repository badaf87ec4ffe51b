"""One batch of cubes through the network: colored voxel cubes for every (cube, view) of the
batch, SurfaceNet on every chosen view pair, the fused probability per N_v, and each cube's
candidate voxels (those that reach CANDIDATE_FLOOR for some N_v) with their per-pair
probabilities and mean colours. `pipeline.reconstruct` calls it for each batch.
"""
from __future__ import annotations

import time

import numpy as np
import torch

from . import colored_voxel_cube as cvc_mod
from ..geometry.camera import pixel_ids

#: Voxels whose fused probability stays below this for every N_v are dropped before the
#: cache (the authors' floor); τ sliders start above it.
CANDIDATE_FLOOR = 0.46


def process_batch(model, runtime, views, grid, origins, pairs, weights, s, options, timings, volumes=None):
    """Network predictions for a few cubes. Returns per cube None (no candidate voxel) or
    (local voxel indices (m, 3), per-slot probabilities (m, P) float16, colours (m, 3) uint8)
    of its candidate voxels. volumes (pair_volumes.PairVolumes, optional) keeps each slot's
    output while it records and supplies the slots it holds once frozen (no network for those)."""
    t0 = time.perf_counter()
    B, P = pairs.shape[:2]
    # One CVC per distinct (cube, view) of the batch, ordered by view so that each view's
    # samples are one block (colored_voxel_cube writes them in place).
    keys = sorted({(b, int(v)) for b in range(B) for v in np.unique(pairs[b][pairs[b] >= 0])}, key=lambda k: (k[1], k[0]))
    samples = {k: i for i, k in enumerate(keys)}
    sample_cube = torch.tensor([k[0] for k in keys])
    sample_view = torch.tensor([k[1] for k in keys])
    raw, valid = cvc_mod.build_grid_cvcs(
        views, grid.origin, grid.voxel_size, torch.as_tensor(origins)[sample_cube], s, sample_view, subtract_mean=False)
    cvc = cvc_mod.subtract_cube_mean(raw, valid)
    timings["cvc"] = timings.get("cvc", 0.0) + time.perf_counter() - t0

    t0 = time.perf_counter()
    slot_b, slot_k = np.nonzero(weights > 0)
    probs = torch.zeros(B, P, s, s, s)
    used = np.where((weights > 0)[..., None], pairs, -1)  # the slots that are run and fused
    if volumes is not None:
        known = {(b, k): vol for b in range(B) for k, vol in volumes.known(origins[b], used[b]).items()}
        if known:
            for (b, k), vol in known.items():
                probs[b, k] = vol.float()
            todo = np.array([(b, k) not in known for b, k in zip(slot_b, slot_k)], bool)
            slot_b, slot_k = slot_b[todo], slot_k[todo]
    first = torch.tensor([samples[(b, int(pairs[b, k, 0]))] for b, k in zip(slot_b, slot_k)], dtype=torch.long)
    second = torch.tensor([samples[(b, int(pairs[b, k, 1]))] for b, k in zip(slot_b, slot_k)], dtype=torch.long)
    with torch.inference_mode(), runtime.autocast():
        nb = options.net_batch or (8 if s <= 32 else 2)
        for a in range(0, len(first), nb):
            sl = slice(a, a + nb)
            x = cvc_mod.pair_input(cvc, first[sl], second[sl]).to(runtime.device)
            y = model(x).float().cpu()[:, 0]
            probs[slot_b[sl], slot_k[sl]] = y
    if volumes is not None and volumes.recording:
        for b in range(B):
            volumes.offer(origins[b], used[b], probs[b])
    timings["network"] = timings.get("network", 0.0) + time.perf_counter() - t0

    t0 = time.perf_counter()
    w = torch.as_tensor(weights)[:, :, None, None, None]
    cum_w = w.cumsum(1)
    fused_k = (probs * w).cumsum(1) / cum_w.clamp_min(1e-9)  # slot k: fused over the first k + 1 pairs
    fused_k = torch.where(cum_w > 0, fused_k, torch.zeros(()))
    candidate = fused_k.amax(1) >= CANDIDATE_FLOOR  # (B, s, s, s)
    raw = raw.cpu().view(len(keys), 3, -1)
    valid = valid.cpu().view(len(keys), -1)
    candidate = candidate.view(B, -1)
    probs = probs.view(B, P, -1)
    channels = torch.arange(3)[None, :, None]
    out = []
    for b in range(B):
        lin = torch.nonzero(candidate[b]).squeeze(1)  # (m,) ascending: the order of nonzero on (s, s, s)
        if len(lin) == 0:
            out.append(None)
            continue
        idx = torch.stack([lin // (s * s), lin // s % s, lin % s], 1)  # (m, 3)
        rows = torch.tensor([samples[key] for key in keys if key[0] == b])
        col = raw[rows[:, None, None], channels, lin]  # (views, 3, m)
        ok = valid[rows[:, None], lin].unsqueeze(1).float()  # (views, 1, m)
        mean = (col * ok).sum(0) / ok.sum(0).clamp_min(1)  # (3, m)
        colors = (mean.T * 255 + 0.5).clamp(0, 255).to(torch.uint8).numpy()
        out.append((idx.numpy(), probs[b][:, lin].T.to(torch.float16).numpy(), colors))
    timings["gather"] = timings.get("gather", 0.0) + time.perf_counter() - t0
    return out


def candidate_rays(cameras, points: np.ndarray, cube_pairs: np.ndarray) -> np.ndarray:
    """(m, 3) world points of one cube's candidates → (m, 2P) int32 pixel ids in the view of
    each pair slot (column 2k + a for view cube_pairs[k, a]); −1 for padding or outside."""
    P = cube_pairs.shape[0]
    rays = np.full((len(points), 2 * P), -1, np.int32)
    done = {}
    for k in range(P):
        for a in range(2):
            v = int(cube_pairs[k, a])
            if v < 0:
                continue
            if v not in done:
                c = cameras[v]
                done[v] = pixel_ids(points, c.K, c.R, c.t, c.width, c.height).astype(np.int32)
            rays[:, 2 * k + a] = done[v]
    return rays
