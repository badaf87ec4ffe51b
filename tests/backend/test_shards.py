"""A volume split into shards and merged gives exactly the single run's result."""
import dataclasses

import numpy as np
import pytest

from e2e_fixtures import tiny_scene, untrained_weights
from surfacenet_addon import cli
from surfacenet_addon.errors import InputError
from surfacenet_addon.pipeline import reconstruct
from surfacenet_addon.io.ply import read_ply
from surfacenet_addon.io.result_cache import load_cache, save_cache
from surfacenet_addon.shards import merge_caches


def test_three_shards_merge_to_the_single_run(tmp_path):
    job = tiny_scene(tmp_path, n_views=6, voxel_size=0.05)
    job.weights = untrained_weights(tmp_path)
    job.params.tau, job.params.gamma = 0.5, 0.5
    assert job.visibility_pass is False  # shards run one pass (the CLI turns the pass off)
    opts = dict(cubes_per_batch=1, threads=2)
    single = reconstruct(job.with_config(verify=False, **opts))  # a shard does not verify
    parts = [reconstruct(job.with_config(shard=(i, 3), **opts)) for i in range(3)]
    assert sum(p.report["cubes_processed"] for p in parts) == single.report["cubes_processed"]
    assert sum(p.cache.n_voxels for p in parts) == single.cache.n_voxels
    assert all(p.report["cubes_processed"] > 0 for p in parts), "the test needs three non-empty shards"
    merged = merge_caches([p.cache for p in parts])
    for f in dataclasses.fields(merged):
        assert np.array_equal(np.asarray(getattr(merged, f.name)), np.asarray(getattr(single.cache, f.name))), f.name

    # Through the CLI: merge files, then the points equal the single run's.
    paths = []
    for i, p in enumerate(parts):
        paths.append(str(tmp_path / f"part{i}.npz"))
        save_cache(p.cache, paths[-1])
    out = tmp_path / "merged.ply"
    assert cli.main(["merge", *paths, "--out", str(out), "--tau", "0.5", "--gamma", "0.5"]) == 0
    pts, cols, _ = read_ply(str(out))
    np.testing.assert_allclose(pts, single.surface.points, atol=1e-5)
    assert np.array_equal(cols, single.surface.colors)

    with pytest.raises(InputError, match="missing"):
        merge_caches([p.cache for p in parts[:2]])
    with pytest.raises(InputError, match="more than one shard"):
        merge_caches([parts[0].cache, parts[0].cache, parts[1].cache, parts[2].cache])
    other = dataclasses.replace(parts[1].cache, voxel_size=0.06)
    with pytest.raises(InputError, match="voxel_size differs"):
        merge_caches([parts[0].cache, other, parts[2].cache])


def test_batches_spread_over_two_devices_give_the_single_run(tmp_path):
    """The multi-GPU path (one thread and model per device, batches round-robin), exercised
    with two CPU 'devices': the result must not depend on how batches were spread."""
    job = tiny_scene(tmp_path, n_views=6, voxel_size=0.05)
    job.weights = untrained_weights(tmp_path)
    single = reconstruct(job.with_config(cubes_per_batch=1, threads=2))
    double = reconstruct(job.with_config(cubes_per_batch=1, threads=2, devices=["cpu", "cpu"]))
    assert double.report["devices"] == ["cpu", "cpu"]
    for f in dataclasses.fields(single.cache):
        assert np.array_equal(np.asarray(getattr(double.cache, f.name)), np.asarray(getattr(single.cache, f.name))), f.name
