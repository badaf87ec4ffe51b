"""Live tweaking stays interactive: τ and γ on 1 M candidate voxels update in well under a second."""
import time

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # timings of the live sliders on a large cache


def _big_cache(addon, path, target=1_000_000, seed=0):
    from importlib import import_module

    rc = import_module(addon.__name__ + ".surfacenet_addon.io.result_cache")
    rng = np.random.default_rng(seed)
    s, m, P = 32, 3, 5
    origins = np.array([[i * 26 - 3, j * 26 - 3, k * 26 - 3] for i in range(4) for j in range(3) for k in range(3)], np.int32)
    C = len(origins)
    per = target // C
    parts = {k: [] for k in ("coords", "cube", "core")}
    for c in range(C):
        flat = rng.choice(s**3, size=per, replace=False)
        loc = np.stack(np.unravel_index(flat, (s, s, s)), 1)
        parts["coords"].append(origins[c] + loc)
        parts["cube"].append(np.full(per, c))
        parts["core"].append(np.all((loc >= m) & (loc < s - m), 1))
    M = per * C
    cache = rc.ResultCache(
        voxel_size=0.01, floor=0.46, origin=np.zeros(3), grid_shape=np.array([104, 78, 78]), cube_size=s,
        cube_margin=m, cube_origins=origins,
        cube_pairs=np.tile(np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]], np.int16), (C, 1, 1)),
        cube_pair_weights=np.full((C, P), 0.2, np.float32), voxel_coords=np.concatenate(parts["coords"]),
        voxel_cube=np.concatenate(parts["cube"]), voxel_core=np.concatenate(parts["core"]),
        voxel_pair_probs=rng.beta(2, 2, (M, P)).astype(np.float16),
        voxel_rays=rng.integers(0, 320 * 240, (M, 2 * P)).astype(np.int32),
        voxel_colors=rng.integers(0, 255, (M, 3)).astype(np.uint8), camera_names=np.array([f"c{i}" for i in range(6)]),
    )
    rc.save_cache(cache, path)
    return M


def test_tau_gamma_on_a_million_candidates(empty_scene, addon, tmp_path):
    path = str(tmp_path / "big.npz")
    M = _big_cache(addon, path)
    assert M >= 990_000
    live, ro = addon.operators.live, addon.operators.result_object
    Params = addon.surfacenet_addon.job.Params
    surf = live.extract(live.extractor(path), Params(tau=0.7, gamma=0.8, nv=5))  # first: fusion and votes
    obj = ro.make_result_object(empty_scene, "big", surf.points, surf.colors, path)
    with live.suspended():
        obj.surfacenet.tau, obj.surfacenet.gamma, obj.surfacenet.nv = 0.7, 0.8, 5
    times = {}
    for name, attr, value in (("tau", "tau", 0.55), ("gamma", "gamma", 0.6), ("tau2", "tau", 0.6), ("gamma0", "gamma", 0.0)):
        t0 = time.perf_counter()
        setattr(obj.surfacenet, attr, value)
        times[name] = time.perf_counter() - t0
        assert "points" in obj.surfacenet.status, obj.surfacenet.status
    print({k: round(v, 3) for k, v in times.items()}, len(obj.data.vertices), "points")
    assert max(times.values()) < 1.0, times
