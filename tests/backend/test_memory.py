"""Memory bounded by the surface, not the volume: the candidate spool, the up-front check of
what every run needs, the running check of the candidates, and the spool's clean-up."""
import dataclasses
import os

import numpy as np
import pytest

from e2e_fixtures import tiny_scene, untrained_weights
from surfacenet_addon import cube_plan, memory_budget, pipeline
from surfacenet_addon.io.candidate_spool import COLUMNS, CandidateSpool, row_bytes
from surfacenet_addon.errors import Cancelled, ResourceError
from surfacenet_addon.pipeline import reconstruct


def _rows(m, P, seed):
    rng = np.random.default_rng(seed)
    return dict(
        coords=rng.integers(-5, 100, (m, 3)), cube=np.full(m, seed), core=rng.random(m) > 0.5,
        probs=rng.random((m, P)), rays=rng.integers(-1, 10**6, (m, 2 * P)), colors=rng.integers(0, 256, (m, 3)),
    )


def _spool_fds(folder):
    """Open files of this process that are unlinked temporary files in folder (the spool)."""
    out = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith(str(folder) + os.sep) and target.endswith("(deleted)"):
            out.append(target)
    return out


needs_proc = pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc")


def test_spool_reads_back_what_was_appended_in_order(tmp_path):
    P = 3
    parts = [_rows(m, P, i) for i, m in enumerate([5, 0, 17, 1])]
    with CandidateSpool(P, str(tmp_path)) as spool:
        for p in parts:
            spool.append(**p)
        assert os.listdir(tmp_path) == []  # unlinked: nothing in the folder
        assert spool.rows == 23 and spool.nbytes == 23 * row_bytes(P) == 23 * (12 + 4 + 1 + 2 * P + 8 * P + 3)
        got = spool.read()
        spool.append(**_rows(2, P, 9))  # appending after a read goes on at the end
        assert len(spool.read()["cube"]) == 25
    assert spool.closed
    for key, (dtype, shape) in COLUMNS.items():
        want = np.concatenate([np.asarray(p[key]).astype(dtype) for p in parts])
        assert got[key].dtype == dtype and got[key].shape == (23, *shape(P))
        assert np.array_equal(got[key], want), key
    with pytest.raises(ValueError, match="closed"):
        spool.append(**parts[0])


def test_spool_rejects_bad_columns_and_empty_spool_reads_empty(tmp_path):
    with CandidateSpool(2, str(tmp_path)) as spool:
        bad = _rows(4, 2, 0)
        bad["rays"] = bad["rays"][:, :3]
        with pytest.raises(ValueError, match="rays"):
            spool.append(**bad)
        with pytest.raises(ValueError, match="columns"):
            spool.append(coords=np.zeros((1, 3)))
        assert spool.rows == 0
        got = spool.read()
        assert got["probs"].shape == (0, 2) and got["rays"].shape == (0, 4) and got["coords"].shape == (0, 3)


@needs_proc
def test_spool_files_go_on_an_exception(tmp_path):
    with pytest.raises(KeyError):
        with CandidateSpool(2, str(tmp_path)) as spool:
            spool.append(**_rows(3, 2, 0))
            assert len(_spool_fds(tmp_path)) == len(COLUMNS)
            raise KeyError("boom")
    assert _spool_fds(tmp_path) == [] and os.listdir(tmp_path) == []


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("memory")
    job = tiny_scene(root, n_views=6, voxel_size=0.05)
    job.weights = untrained_weights(root)
    job.params.tau, job.params.gamma = 0.5, 0.5
    return root, job


class _MemorySpool:
    """The pipeline's behaviour before the spool: every batch's rows kept in lists, joined at
    the end."""

    def __init__(self, P, folder=None):
        self.P, self.parts = P, []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        pass

    @property
    def rows(self):
        return sum(len(p["cube"]) for p in self.parts)

    @property
    def nbytes(self):
        return self.rows * row_bytes(self.P)

    def append(self, **columns):
        self.parts.append({k: np.asarray(v, dtype=COLUMNS[k][0]) for k, v in columns.items()})

    def read(self):
        return {k: np.concatenate([p[k] for p in self.parts]) if self.parts else
                np.zeros((0, *shape(self.P)), dtype) for k, (dtype, shape) in COLUMNS.items()}


@pytest.mark.parametrize("batch", [1, 3])
def test_spooled_run_equals_the_in_memory_run(scene, tmp_path, monkeypatch, batch):
    root, job = scene
    job = job.with_config(cubes_per_batch=batch, threads=1, spool_dir=str(tmp_path))
    spooled = reconstruct(job)
    assert spooled.report["candidate_voxels"] > 0, "the test needs candidates"
    monkeypatch.setattr(pipeline, "CandidateSpool", _MemorySpool)
    in_memory = reconstruct(job)
    for f in dataclasses.fields(spooled.cache):
        a, b = np.asarray(getattr(spooled.cache, f.name)), np.asarray(getattr(in_memory.cache, f.name))
        assert a.dtype == b.dtype and np.array_equal(a, b), f.name
    assert np.array_equal(spooled.surface.points, in_memory.surface.points)
    assert np.array_equal(spooled.surface.colors, in_memory.surface.colors)
    assert os.listdir(tmp_path) == []


@needs_proc
def test_spool_lives_during_the_run_and_goes_after_success(scene, tmp_path):
    root, job = scene
    seen = []

    def progress(stage, done, total):
        if stage == "network" and done:
            seen.append(len(_spool_fds(tmp_path)))

    rec = reconstruct(job.with_config(cubes_per_batch=1, threads=1, spool_dir=str(tmp_path)), progress=progress)
    assert seen and all(n == len(COLUMNS) for n in seen), seen
    assert _spool_fds(tmp_path) == [] and os.listdir(tmp_path) == []
    mem = rec.report["memory_bytes"]
    assert mem["candidates_spooled"] == rec.report["candidate_voxels"] * row_bytes(job.params.nv)
    assert mem["fixed"] > 0 and mem["candidates_peak"] >= mem["candidates_spooled"]


@needs_proc
def test_spool_goes_on_cancel(scene, tmp_path):
    root, job = scene
    state = {"batches": 0}

    def progress(stage, done, total):
        if stage == "network" and done:
            state["batches"] += 1

    with pytest.raises(Cancelled):
        reconstruct(job.with_config(cubes_per_batch=1, threads=1, spool_dir=str(tmp_path)), progress=progress,
                    cancel=lambda: state["batches"] >= 1)
    assert state["batches"] == 1
    assert _spool_fds(tmp_path) == [] and os.listdir(tmp_path) == []


@needs_proc
def test_spool_goes_on_an_error_in_a_batch(scene, tmp_path, monkeypatch):
    root, job = scene
    real = pipeline.process_batch
    calls = {"n": 0}

    def failing(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("batch failed")
        return real(*a, **k)

    monkeypatch.setattr(pipeline, "process_batch", failing)
    with pytest.raises(RuntimeError, match="batch failed"):
        reconstruct(job.with_config(cubes_per_batch=1, threads=1, spool_dir=str(tmp_path)))
    assert _spool_fds(tmp_path) == [] and os.listdir(tmp_path) == []


def test_spool_defaults_to_the_cache_folder(scene, tmp_path):
    root, job = scene
    job = dataclasses.replace(job, outputs={**job.outputs, "cache": str(tmp_path / "out" / "r.npz")})
    assert pipeline._spool_folder(job) is None  # not there yet: the system's temporary folder
    (tmp_path / "out").mkdir()
    assert pipeline._spool_folder(job) == str(tmp_path / "out")
    assert pipeline._spool_folder(job.with_config(spool_dir="/x")) == "/x"


@needs_proc
def test_budget_checks_up_front_and_while_the_candidates_come(scene, tmp_path):
    root, job = scene
    opts = dict(cubes_per_batch=1, threads=1, spool_dir=str(tmp_path))
    mem = reconstruct(job.with_config(**opts)).report["memory_bytes"]
    fixed, peak = mem["fixed"], mem["candidates_peak"]
    assert peak > 0

    # Up front: less than what every run needs, whatever the surface.
    with pytest.raises(ResourceError, match="before any surface") as e:
        reconstruct(job.with_config(memory_budget=fixed - 1, **opts))
    assert "larger voxel size" in str(e.value) and "GB" in str(e.value)

    # Running: enough to start, not for the candidates of every cube. It stops early.
    stages = []
    with pytest.raises(ResourceError, match="surface is larger than memory allows") as e:
        reconstruct(job.with_config(memory_budget=fixed + peak / 2, **opts),
                    progress=lambda stage, done, total: stages.append((stage, done, total)))
    msg = str(e.value)
    assert "candidate voxels" in msg and "larger voxel size" in msg and "smaller box" in msg
    network = [p for p in stages if p[0] == "network"]
    assert network[-1][1] < network[-1][2], "the run should have stopped before the last cube"
    assert _spool_fds(tmp_path) == [] and os.listdir(tmp_path) == []

    # Exactly enough: it runs to the end.
    rec = reconstruct(job.with_config(memory_budget=fixed + peak, **opts))
    assert rec.report["memory_bytes"]["candidates_peak"] == peak


def test_a_large_empty_volume_is_not_refused_up_front():
    """The up-front figure grows with the cubes by a few hundred bytes each, not by the
    worst-case surface they might hold (the old estimate: 0.57 MB per cube at N_v = 5, so
    that a 10 GB budget refused any box of more than ~15,000 cubes seen by a pair)."""
    img = 50 * 1600 * 1200 * 3 * 4
    per_cube = (memory_budget.estimate_memory(100_000, 32, 5, img) - memory_budget.estimate_memory(0, 32, 5, img)) / 100_000
    assert per_cube < 1000
    assert memory_budget.estimate_memory(100_000, 32, 5, img) < 2e9 + img


def test_plan_cubes_gives_the_same_plan_in_any_chunks(scene, monkeypatch):
    root, job = scene
    from surfacenet_addon.view_selection.geometric import PairRule

    whole = cube_plan.plan_cubes(job, PairRule())
    monkeypatch.setattr(cube_plan, "PLAN_CHUNK", 3)
    chunked = cube_plan.plan_cubes(job, PairRule())
    assert whole[4] == chunked[4] and whole[4]["cubes_in_volume"] > 3
    for a, b in zip(whole[1:4], chunked[1:4]):
        assert a.dtype == b.dtype and np.array_equal(a, b)


def test_a_full_disk_is_a_resource_error(tmp_path):
    import errno

    class FullOnce:
        """A file that is full for one write."""

        def __init__(self, f):
            self.f, self.full = f, True

        def write(self, data):
            if self.full:
                self.full = False
                raise OSError(errno.ENOSPC, "No space left on device")
            return self.f.write(data)

        def __getattr__(self, name):
            return getattr(self.f, name)

    first, third = _rows(3, 2, 0), _rows(4, 2, 2)
    with CandidateSpool(2, str(tmp_path)) as spool:
        spool.append(**first)
        spool._files["rays"] = FullOnce(spool._files["rays"])
        with pytest.raises(ResourceError, match="is full.*larger voxel size"):
            spool.append(**_rows(3, 2, 1))
        assert spool.rows == 3
        spool.append(**third)  # the failed append left nothing behind
        got = spool.read()
    for key, (dtype, _) in COLUMNS.items():
        assert np.array_equal(got[key], np.concatenate([np.asarray(first[key]).astype(dtype),
                                                        np.asarray(third[key]).astype(dtype)])), key
