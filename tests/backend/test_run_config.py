"""The one run configuration (run_config.RunConfig): job.json is its serialised form, its
defaults and help texts are the CLI's, old job files load, bad fields are named. No torch,
no scene: milliseconds."""
import dataclasses
import json

import numpy as np
import pytest

from surfacenet_addon.geometry.camera import Camera
from surfacenet_addon.cli import build_parser
from surfacenet_addon.errors import InputError
from surfacenet_addon.job import Job, job_from_json
from surfacenet_addon.run_config import ADAPTIVE_BETA, Params, RunConfig, config_from_json, help_of


def _job(config=None) -> Job:
    K = np.array([[50.0, 0, 32], [0, 50, 24], [0, 0, 1]])
    cams = [Camera(f"v{i}", K, np.eye(3), np.array([0.1 * i, 0, 2.0]), 64, 48, f"v{i}.png") for i in range(2)]
    return Job(cameras=cams, bbox=[-1, -1, -1, 1, 1, 1], voxel_size=0.05, config=config or RunConfig())


def _through_json(job: Job, tmp_path) -> Job:
    return job_from_json(json.loads(json.dumps(job.to_json())), str(tmp_path))


def test_every_setting_survives_job_json(tmp_path):
    """Not one default: each field is set to something else, and comes back from job.json."""
    config = RunConfig(
        params=Params(tau=0.45, gamma=0.4, beta=3.5, nv=3, adaptive_iterations=5, subvoxel=False, verify_min=-0.2,
                      verify_share=0.4),
        cube_size=64, device="cuda:1", precision="bf16", threads=3, weights="/w.pt", view_pair_weights="/vp.pt",
        method="photo-consistency", pairs="geometric", fusion="mean", rejection=False, visibility_pass=False,
        first_pass_nv=3, skip_empty=True, backdrop_hull=False, up="-x", match_footprint=False, shard=(1, 3), cubes_per_batch=2,
        net_batch=4, memory_budget=2e9, spool_dir="/spool", devices=["cpu", "cpu"], verify=False,
    )
    serialised = {f.name for f in dataclasses.fields(RunConfig) if f.metadata.get("serialised")}
    defaults = RunConfig()
    assert all(getattr(config, n) != getattr(defaults, n) for n in serialised)
    assert all(getattr(config.params, f.name) != getattr(Params(), f.name) for f in dataclasses.fields(Params))
    again = _through_json(_job(config), tmp_path)
    assert again.config == config
    assert again.params.tau == 0.45 and again.cube_size == 64 and again.up == "-x"  # the Job's shortcuts


def test_a_version_1_job_file_loads_with_the_defaults(tmp_path):
    """A job.json written before the run configuration (version 1, the old fields only)."""
    d = _job().to_json()
    old = {k: d[k] for k in ("cameras", "bbox", "voxel_size", "outputs")}
    old.update({"version": 1, "cube_size": 32, "tau": 0.6, "gamma": 0.8, "beta": None, "nv": 4, "subvoxel": True,
                "device": "cpu", "weights": None, "visibility_pass": False, "skip_empty": False, "up": "auto"})
    job = job_from_json(old, str(tmp_path))
    assert job.params == Params(tau=0.6, gamma=0.8, nv=4)
    assert job.config == RunConfig(params=Params(tau=0.6, gamma=0.8, nv=4), device="cpu", visibility_pass=False)
    assert job.to_json()["version"] == 2  # written again in the current form


@pytest.mark.parametrize("edit,message", [
    (lambda d: d.update(precison="fp32"), "field 'precison' is not known"),
    (lambda d: d.update(precision=32), "'precision' must be a string"),
    (lambda d: d.update(precision="fp8"), "'precision' must be one of auto, fp32, bf16, fp16"),
    (lambda d: d.update(pairs="random"), "'pairs' must be one of learned, geometric"),
    (lambda d: d.update(rejection="no"), "'rejection' must be true or false"),
    (lambda d: d.update(first_pass_nv=1.5), "'first_pass_nv' must be an integer or null"),
    (lambda d: d.update(first_pass_nv=0), "first_pass_nv must be at least 1"),
    (lambda d: d.update(shard="0/2"), "'shard' must be a list"),
    (lambda d: d.update(shard=[2, 2]), "shard must be I/N"),
    (lambda d: d.update(tau=1.5), "tau must lie in"),
    (lambda d: d.update(version=3), "version 3 is not supported"),
])
def test_a_bad_setting_is_refused_by_name(tmp_path, edit, message):
    d = _job().to_json()
    edit(d)
    with pytest.raises(InputError, match=message):
        job_from_json(d, str(tmp_path))


def test_the_cli_takes_its_defaults_and_help_from_the_run_configuration():
    parser = build_parser()
    a = parser.parse_args(["reconstruct", "x"])
    d = RunConfig()
    assert (a.tau, a.gamma, a.beta, a.nv, a.subvoxel) == (d.params.tau, d.params.gamma, d.params.beta, d.params.nv,
                                                          d.params.subvoxel)
    for name in ("cube_size", "device", "precision", "threads", "weights", "view_pair_weights", "method", "pairs",
                 "fusion", "rejection", "skip_empty", "up", "match_footprint"):
        assert getattr(a, name) == getattr(d, name), name
    assert a.first_pass_nv is None  # not given: cmd_reconstruct takes RunConfig's, clamped to --nv
    sub = next(x for x in parser._actions if x.dest == "command").choices["reconstruct"]
    helps = {act.dest: act.help for act in sub._actions}
    assert helps["tau"] == help_of("tau") and helps["pairs"] == help_of("pairs")
    assert f"β = {ADAPTIVE_BETA:g}" in helps["adaptive"]
    merge = parser.parse_args(["merge", "a.npz"])
    assert (merge.tau, merge.gamma) == (d.params.tau, d.params.gamma)


def test_the_cli_builds_the_run_configuration_of_its_flags(monkeypatch, tmp_path):
    """cmd_reconstruct hands the pipeline a Job whose RunConfig holds every flag."""
    from surfacenet_addon import cli, pipeline

    job_path = tmp_path / "job.json"
    job = _job()
    for c in job.cameras:
        c.image_path = ""
    job.save(str(job_path))
    seen = {}

    def fake_reconstruct(job, progress=None, log=None, cancel=None):
        seen["config"] = job.config
        raise InputError("stop here")

    monkeypatch.setattr(pipeline, "reconstruct", fake_reconstruct)
    rc = cli.main(["reconstruct", str(job_path), "--format", "json", "--quiet", "--out", str(tmp_path / "p.ply"),
                   "--precision", "fp32", "--pairs", "geometric", "--fusion", "mean", "--no-rejection",
                   "--first-pass-nv", "1", "--nv", "1", "--full-resolution", "--threads", "2", "--skip-empty",
                   "--up", "+y", "--adaptive", "--tau", "0.6"])
    assert rc == 2
    c = seen["config"]
    assert (c.precision, c.pairs, c.fusion, c.rejection, c.first_pass_nv, c.match_footprint, c.threads) == \
        ("fp32", "geometric", "mean", False, 1, False, 2)
    assert c.skip_empty and c.up == "+y" and c.visibility_pass
    assert c.params == Params(tau=0.6, beta=ADAPTIVE_BETA, nv=1)
    # without --first-pass-nv: RunConfig's default, even with an N_v below it (the pass clamps)
    rc = cli.main(["reconstruct", str(job_path), "--format", "json", "--quiet", "--out", str(tmp_path / "p.ply"),
                   "--nv", "1"])
    assert rc == 2 and seen["config"].first_pass_nv == RunConfig.first_pass_nv and seen["config"].params.nv == 1
    # a job file of before the default changed says null (the first run on N_v pairs): still read
    d = RunConfig().to_json()
    d["first_pass_nv"] = None
    assert config_from_json(d).first_pass_nv is None


def test_config_from_json_alone_reads_the_settings():
    d = RunConfig(precision="fp32").to_json()
    assert config_from_json(d).precision == "fp32"
    assert config_from_json({"version": 2}) == RunConfig()
