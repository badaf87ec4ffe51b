"""Faults and bad input on the command line and in the worker (docs/SAFETY.md lists them):
each case asserts the message, the exit code, that every input file is unchanged (by hash)
and that no process or temporary file is left. Most cases fail before torch is imported,
so the suite stays fast; the few real runs use the tiny generated scene."""
import hashlib
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time

import numpy as np
import pytest

from e2e_fixtures import tiny_scene, untrained_weights
from surfacenet_addon.io import output_paths
from surfacenet_addon.geometry.camera import Camera
from surfacenet_addon.errors import InputError
from surfacenet_addon.events import decode
from surfacenet_addon.io.image_intrinsics import fit_intrinsics
from surfacenet_addon.job import Params, job_from_json
from surfacenet_addon.run_estimate import describe, network_seconds

pytestmark = pytest.mark.slow  # signals and faults at each stage of real CLI and worker runs (about 2 minutes)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ENV = dict(os.environ, PYTHONPATH=ROOT, SURFACENET_THREADS="1")


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The tiny scene (job.json, images/), a README beside it, and untrained weights."""
    root = tmp_path_factory.mktemp("faults")
    tiny_scene(root)
    (root / "scene" / "README.txt").write_text("the dataset's own notes\n")
    untrained_weights(root)
    return root


def hashes(*folders) -> dict:
    out = {}
    for folder in folders:
        for dirpath, _dirs, files in os.walk(folder):
            for f in files:
                p = os.path.join(dirpath, f)
                if os.path.isfile(p) and not os.path.islink(p):
                    out[p] = hashlib.sha256(open(p, "rb").read()).hexdigest()
    return out


def temp_leftovers(*folders) -> list:
    return [os.path.join(d, f) for folder in folders for d, _s, fs in os.walk(folder) for f in fs
            if ".partial-" in f or f.endswith((".tmp", ".tmp.npz")) or f.startswith(".surfacenet-probe")]


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "surfacenet_addon", *map(str, args)], capture_output=True, text=True,
                          env=ENV, cwd=ROOT, timeout=timeout)


@pytest.fixture
def guard(scene, tmp_path):
    """Hashes the inputs before a case; after it, asserts them unchanged and nothing left over."""
    before = hashes(scene)
    yield tmp_path
    assert hashes(scene) == before, "an input file changed"
    assert not temp_leftovers(scene, tmp_path)


def job_json(scene):
    return scene / "scene" / "job.json"


def an_image(scene):
    return os.path.join(scene, "scene", json.load(open(job_json(scene)))["cameras"][0]["image"])


def unwritable_folder(tmp_path) -> str:
    """A folder nobody may write: a chmod 555 one, or /sys when running as root (root
    ignores the mode bits; /sys refuses it too)."""
    if os.geteuid() == 0:
        return "/sys"
    d = tmp_path / "readonly"
    d.mkdir(exist_ok=True)
    d.chmod(0o555)
    return str(d)


# ----------------------------------------------------------------------------- outputs
def _out_cases(scene, tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    link_file = tmp_path / "link.ply"
    (tmp_path / "real.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nend_header\n")
    os.symlink(tmp_path / "real.ply", link_file)
    link_dev = tmp_path / "dev.ply"
    os.symlink("/dev/full", link_dev)
    (tmp_path / "folder").mkdir()
    return {
        "camera file as --out": (["--out", job_json(scene)], "is an input of this run"),
        "photo as --cache": (["--cache", an_image(scene)], "is an input of this run"),
        "README as --report": (["--report", scene / "scene" / "README.txt"], "is not a JSON report"),
        "weights as --out": (["--out", scene / "untrained_0.25.pt"], "is an input of this run"),
        "device as --out": (["--out", "/dev/full"], "not a regular file"),
        "FIFO as --cache": (["--cache", fifo], "not a regular file"),
        "symlink to a PLY": (["--out", link_file], "is a symbolic link"),
        "symlink to a device": (["--out", link_dev], "is a symbolic link"),
        "folder as --out": (["--out", tmp_path / "folder"], "is a folder"),
        "unwritable folder": (["--out", os.path.join(unwritable_folder(tmp_path), "x.ply")], "is not writable"),
        "missing folder under an unwritable one": (
            ["--out", os.path.join(unwritable_folder(tmp_path), "new", "x.ply")], "cannot be created"),
        "--cache same as --out": (["--out", tmp_path / "a.ply", "--cache", tmp_path / "a.ply"], "the same file"),
    }


OUT_CASES = ["camera file as --out", "photo as --cache", "README as --report", "weights as --out",
             "device as --out", "FIFO as --cache", "symlink to a PLY", "symlink to a device", "folder as --out",
             "unwritable folder", "missing folder under an unwritable one", "--cache same as --out"]


@pytest.mark.parametrize("case", OUT_CASES)
def test_reconstruct_refuses_an_output_before_any_work(scene, guard, case):
    tmp_path = guard
    args, message = _out_cases(scene, tmp_path)[case]
    others = hashes(tmp_path)
    t0 = time.monotonic()
    r = cli("reconstruct", job_json(scene), "--format", "json", "--weights", scene / "untrained_0.25.pt",
            "--out", tmp_path / "points.ply", *args)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert "estimate" not in r.stderr  # refused before the run was even planned
    assert time.monotonic() - t0 < 60
    assert hashes(tmp_path) == others  # the link target, the other files: untouched
    assert not (tmp_path / "points.ply").exists() and not (tmp_path / "points.npz").exists()
    assert os.path.islink(tmp_path / "link.ply") and os.path.islink(tmp_path / "dev.ply")


def test_merge_checks_outputs_and_creates_missing_folders_like_reconstruct(scene, guard):
    tmp_path = guard
    r = cli("reconstruct", job_json(scene), "--format", "json", "--weights", scene / "untrained_0.25.pt",
            "--no-visibility-pass", "--shard", "0/1", "--nv", "2", "--quiet", "--out", tmp_path / "new" / "p.ply")
    assert r.returncode == 0, r.stderr
    part = tmp_path / "new" / "p.npz"
    assert part.exists() and (tmp_path / "new" / "p.report.json").exists()
    r = cli("merge", part, "--out", part)  # a shard's cache is an input of the merge
    assert r.returncode == 2 and "is an input of this run" in r.stderr
    r = cli("merge", part, "--out", tmp_path / "merged" / "deeper" / "m.ply")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "merged" / "deeper" / "m.ply").exists() and (tmp_path / "merged" / "deeper" / "m.npz").exists()
    # an existing output of the same kind is replaced (the usual re-run), one of another kind is not
    r = cli("merge", part, "--out", tmp_path / "merged" / "deeper" / "m.ply")
    assert r.returncode == 0, r.stderr
    (tmp_path / "notes.txt").write_text("mine")
    r = cli("merge", part, "--out", tmp_path / "m2.ply", "--cache", tmp_path / "notes.txt")
    assert r.returncode == 2 and "is not a result cache" in r.stderr
    assert (tmp_path / "notes.txt").read_text() == "mine" and not (tmp_path / "m2.ply").exists()


# ----------------------------------------------------------------------------- options
BAD_OPTIONS = [
    (["--nv", "0"], "--nv must be ≥ 1"),
    (["--voxel-size", "0"], "--voxel-size must be > 0"),
    (["--voxel-size", "-0.1"], "--voxel-size must be > 0"),
    (["--first-pass-nv", "0"], "--first-pass-nv must be ≥ 1"),
    (["--first-pass-nv", "-2"], "--first-pass-nv must be ≥ 1"),
    (["--first-pass-nv", "9", "--nv", "3"], "--first-pass-nv must lie in [1, --nv = 3]"),
    (["--threads", "-1"], "--threads must be ≥ 1"),
    (["--threads", "0"], "--threads must be ≥ 1"),
    (["--tau", "1"], "--tau must be in (0, 1)"),
    (["--tau", "0"], "--tau must be in (0, 1)"),
    (["--gamma", "1.5"], "--gamma must be in [0, 1]"),
    (["--beta", "-1"], "--beta must be ≥ 0"),
    (["--cube-size", "48"], "invalid choice: 48 (choose from 32, 64)"),
    (["--bbox", "0", "0", "0", "1", "1", "nan"], "--bbox must be finite"),
    (["--bbox", "0", "0", "0", "-1", "1", "1"], "inverted along x"),
    (["--shard", "2/2"], "0 ≤ I < N"),
    (["--shard", "x"], "--shard must look like I/N"),
    (["--device", "gpu"], "--device must be auto, cpu, cuda, cuda:N or mps"),
    (["--device", "cpu", "--precision", "fp16"], "--precision fp16 runs only on a GPU"),
    (["--nv", "five"], "--nv must be an integer ≥ 1, got 'five'"),
]


@pytest.mark.parametrize("args,message", BAD_OPTIONS, ids=[" ".join(a) for a, _ in BAD_OPTIONS])
def test_bad_option_is_refused_with_its_range(scene, guard, args, message):
    tmp_path = guard
    r = cli("reconstruct", job_json(scene), "--format", "json", "--out", tmp_path / "p.ply", *args)
    assert r.returncode == 2
    assert message in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("cmd", [["merge", "x.npz", "--nv", "0"], ["merge", "x.npz", "--gamma", "-1"],
                                 ["evaluate", "p.ply", "--reference", "r.npy", "--voxel-size", "0"],
                                 ["evaluate", "p.ply", "--reference", "r.npy", "--voxel-size", "1", "--cap", "-1"]])
def test_merge_and_evaluate_options_are_checked_too(cmd):
    r = cli(*cmd)
    assert r.returncode == 2 and "must be" in r.stderr and "Traceback" not in r.stderr


def test_help_shows_defaults_units_and_text_for_every_option():
    from surfacenet_addon.cli import build_parser

    subs = next(a for a in build_parser()._actions if a.dest == "command").choices
    for name in ("reconstruct", "merge", "evaluate"):
        missing = [a.dest for a in subs[name]._actions if not a.help]
        assert not missing, f"{name}: options without help text: {missing}"
    text = " ".join(cli("reconstruct", "--help").stdout.split())
    assert f"probability threshold τ, in (0, 1) (default: {Params.tau:g})" in text and "(default: 32)" in text
    assert "min and max corners, in the dataset's world units" in text and "CPU threads" in text
    text = " ".join(cli("merge", "--help").stdout.split())
    assert "output PLY (missing folders are created) (default: points.ply)" in text


def test_nv_beyond_the_pairs_that_exist_is_lowered_and_the_estimate_is_printed(scene, guard):
    tmp_path = guard
    r = cli("reconstruct", job_json(scene), "--format", "json", "--weights", scene / "untrained_0.25.pt",
            "--nv", "1000", "--no-visibility-pass", "--out", tmp_path / "p.ply", "--threads", "1")
    assert r.returncode == 0, r.stderr
    n_views = len(json.load(open(job_json(scene)))["cameras"])
    assert f"--nv 1000: a cube has at most {n_views} view pairs" in r.stderr
    assert json.load(open(tmp_path / "p.report.json"))["params"]["nv"] == n_views
    assert "estimate:" in r.stderr and "cubes of 32³" in r.stderr and "memory about" in r.stderr
    assert f"wrote {tmp_path / 'p.ply'}, {tmp_path / 'p.npz'}, {tmp_path / 'p.report.json'}" in r.stderr


def test_voxel_below_a_pixel_is_warned_before_the_run(scene, guard):
    tmp_path = guard
    # a shard cannot take the visibility pass: the run stops at once, after the estimate
    r = cli("reconstruct", job_json(scene), "--format", "json", "--voxel-size", "0.002", "--visibility-pass",
            "--shard", "0/2", "--out", tmp_path / "p.ply")
    assert r.returncode == 2, r.stderr
    assert "warning: Voxels are smaller than a pixel" in r.stderr and "estimate:" in r.stderr
    assert not os.path.exists(tmp_path / "p.ply")


def test_estimate_table_is_per_device_and_precision():
    avx2 = network_seconds(100, 5, "cpu-avx2", "fp32")
    amx = network_seconds(100, 5, "cpu-amx", "bf16")
    # The dino's default run with the l5 of 50 channels: 197.7 s here (AVX2, fp32) against 40.8 s
    # on the AMX machine (bf16), ×6.5 in the network alone; the shipped l5 of 24 halves both.
    assert avx2 == pytest.approx(100 * 5 * 0.045) and 4 < avx2 / amx < 8
    assert network_seconds(100, 5, "cpu-avx2", "fp32", cube_size=64) == pytest.approx(8 * avx2)
    # AVX512-BF16 without AMX (Zen 5, the dino at 2 threads): bf16 between AMX and fp32 there.
    zen5_bf16, zen5_fp32 = (network_seconds(100, 5, "cpu-avx512bf16", p) for p in ("bf16", "fp32"))
    assert amx < zen5_bf16 < zen5_fp32 < avx2
    line = describe([0, 0, 0, 1, 1, 1], 0.01, 32, 5, 2, True, "cpu", "bf16", 10**6)
    assert "100×100×100 voxels" in line and "7 pairs per cube" in line


# ----------------------------------------------------------------------------- silent wrong answers
def _cam(w, h, cx, cy):
    K = np.array([[500.0, 0, cx], [0, 500.0, cy], [0, 0, 1]])
    return Camera("v", K, np.eye(3), np.array([0, 0, 5.0]), w, h, "v.png")


def test_half_size_photo_gets_k_scaled_with_a_warning_and_other_aspect_is_refused():
    cams, notes = fit_intrinsics([_cam(320, 240, 319.5, 239.5)])
    assert notes and "K scaled by 0.5" in notes[0]
    assert cams[0].K[0, 2] == pytest.approx(159.75) and cams[0].K[1, 1] == pytest.approx(250.0)  # exactly ½
    cams, notes = fit_intrinsics([_cam(640, 480, 319.5, 239.5)])  # as calibrated: unchanged, no warning
    assert not notes and cams[0].K[0, 0] == 500.0
    with pytest.raises(InputError, match="another aspect ratio"):
        fit_intrinsics([_cam(320, 480, 319.5, 239.5)])


def _middlebury_copy(scene, tmp_path, shrink=None):
    """The tiny scene as a Middlebury par file; `shrink` (view index, fx, fy) resizes one photo."""
    import cv2

    d = json.load(open(job_json(scene)))
    folder = tmp_path / "mb"
    folder.mkdir()
    lines = [str(len(d["cameras"]))]
    for i, c in enumerate(d["cameras"]):
        img = cv2.imread(os.path.join(scene, "scene", c["image"]))
        if shrink and shrink[0] == i:
            img = cv2.resize(img, (int(img.shape[1] * shrink[1]), int(img.shape[0] * shrink[2])))
        name = f"v{i}.png"
        cv2.imwrite(str(folder / name), img)
        lines.append(" ".join([name, *map(repr, np.ravel(c["K"])), *map(repr, np.ravel(c["R"])), *map(repr, c["t"])]))
    (folder / "scene_par.txt").write_text("\n".join(lines) + "\n")
    return folder, d


def test_resized_photo_in_a_dataset_is_scaled_or_refused(scene, guard):
    tmp_path = guard
    folder, d = _middlebury_copy(scene, tmp_path, shrink=(1, 0.5, 0.5))
    bbox = [str(v) for v in d["bbox"]]
    # an unwritable --out stops the run right after the cameras are read
    stop = ["--out", os.path.join(unwritable_folder(tmp_path), "p.ply")]
    r = cli("reconstruct", folder / "scene_par.txt", "--format", "middlebury", "--bbox", *bbox, "--voxel-size", "0.08",
            *stop)
    assert r.returncode == 2 and "K scaled by 0.5" in r.stderr and "'v1'" in r.stderr, r.stderr
    shutil.rmtree(folder)
    folder, _ = _middlebury_copy(scene, tmp_path, shrink=(2, 0.5, 1.0))
    r = cli("reconstruct", folder / "scene_par.txt", "--format", "middlebury", "--bbox", *bbox, "--voxel-size", "0.08",
            "--out", tmp_path / "p.ply")
    assert r.returncode == 2 and "another aspect ratio" in r.stderr and "'v2'" in r.stderr, r.stderr
    assert not (tmp_path / "p.ply").exists()


def test_views_too_far_apart_name_the_pair_angle_limit(scene, guard):
    tmp_path = guard
    d = json.load(open(job_json(scene)))
    centres = [-np.asarray(c["R"]).T @ np.asarray(c["t"]) for c in d["cameras"]]
    mid = (np.asarray(d["bbox"][:3]) + d["bbox"][3:]) / 2
    rays = [(c - mid) / np.linalg.norm(c - mid) for c in centres]
    # the two views whose rays to the box centre are closest to 90° apart
    i, j = min(((a, b) for a in range(len(rays)) for b in range(a + 1, len(rays))),
               key=lambda ab: abs(np.degrees(np.arccos(np.clip(rays[ab[0]] @ rays[ab[1]], -1, 1))) - 90))
    names = f"{d['cameras'][i]['name']},{d['cameras'][j]['name']}"
    r = cli("reconstruct", job_json(scene), "--format", "json", "--views", names, "--weights",
            scene / "untrained_0.25.pt", "--out", tmp_path / "p.ply", "--quiet")
    assert r.returncode == 2, r.stderr
    assert "pair angle limit" in r.stderr and "60°" in r.stderr, r.stderr
    assert not (tmp_path / "p.ply").exists()


# ----------------------------------------------------------------------------- job.json types
def _base_job(scene):
    d = json.load(open(job_json(scene)))
    return d


WRONG_TYPES = [
    (lambda d: d.update(voxel_size="0.08"), "'voxel_size' must be a number"),
    (lambda d: d.update(nv="5"), "'nv' must be an integer"),
    (lambda d: d.update(nv=2.5), "'nv' must be an integer"),
    (lambda d: d.update(tau=None), "'tau' must be a number"),
    (lambda d: d.update(bbox=[0, 0, 0, 1, 1]), "'bbox' must be a list of 6 numbers"),
    (lambda d: d.update(cameras={}), "'cameras' must be a list"),
    (lambda d: d["cameras"][0].update(K=[[1, 0], [0, 1]]), "'cameras[0].K'"),
    (lambda d: d["cameras"][1].update(width="96"), "'cameras[1].width'"),
    (lambda d: d.update(outputs={"ply": 3}), "'outputs.ply' must be a path"),
    (lambda d: d.update(subvoxel="yes"), "'subvoxel' must be true or false"),
    (lambda d: d.update(views="v0"), "'views' must be a list"),
    (lambda d: d.update(device=0), "'device' must be a string"),
]


@pytest.mark.parametrize("edit,message", WRONG_TYPES, ids=[m for _, m in WRONG_TYPES])
def test_job_field_of_the_wrong_type_is_a_bad_job(scene, edit, message):
    d = _base_job(scene)
    edit(d)
    with pytest.raises(InputError, match=message.replace("[", r"\[").replace("]", r"\]").replace(".", r"\.")):
        job_from_json(d, str(scene / "scene"))


# ----------------------------------------------------------------------------- the worker
def make_job(scene, tmp_path, edit=None):
    d = _base_job(scene)
    for c in d["cameras"]:
        c["image"] = os.path.join(scene, "scene", c["image"])
    d["weights"] = str(scene / "untrained_0.25.pt")
    d["visibility_pass"] = True
    d["nv"] = 2
    if edit:
        edit(d)
    job_dir = tmp_path / "job"
    job_dir.mkdir()
    json.dump(d, open(job_dir / "job.json", "w"))
    return job_dir


def start_worker(job_dir, **kw):
    return subprocess.Popen([sys.executable, "-m", "surfacenet_addon.worker", str(job_dir)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV, cwd=ROOT, **kw)


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is gone for our purpose
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return True


def test_worker_bad_job_types_are_input_errors(scene, guard):
    tmp_path = guard
    job_dir = make_job(scene, tmp_path, lambda d: d.update(cube_size="32"))
    p = start_worker(job_dir)
    out, err = p.communicate(timeout=120)
    events = [e for e in map(decode, out.splitlines()) if e]
    assert p.returncode == 2 and events[-1]["event"] == "error" and events[-1]["kind"] == "input"
    assert "'cube_size' must be an integer" in events[-1]["message"] and "Traceback" not in err


@pytest.mark.parametrize("target", ["job.json", "image", "weights"])
def test_worker_refuses_an_output_that_is_an_input(scene, guard, target):
    tmp_path = guard

    def edit(d):
        path = {"job.json": "job.json", "image": d["cameras"][0]["image"], "weights": d["weights"]}[target]
        d["outputs"] = {"ply": path}

    job_dir = make_job(scene, tmp_path, edit)
    before = hashes(job_dir)
    p = start_worker(job_dir)
    out, err = p.communicate(timeout=120)
    events = [e for e in map(decode, out.splitlines()) if e]
    assert p.returncode == 2 and events[-1]["kind"] == "input", (out, err)
    assert "is an input of this run" in events[-1]["message"]
    assert hashes(job_dir) == before and not any(e["event"] == "progress" for e in events)


def _wait_for_stage(p, stage_suffix, timeout=120):
    t0 = time.monotonic()
    seen = []
    for line in p.stdout:
        e = decode(line)
        if e:
            seen.append(e)
            if stage_suffix is None or (e["event"] == "progress" and e["stage"].endswith(stage_suffix)):
                return seen
        assert time.monotonic() - t0 < timeout
    raise AssertionError(f"the worker ended before stage {stage_suffix}: {seen}")


@pytest.mark.parametrize("sig,stage", [(signal.SIGTERM, None), (signal.SIGINT, None), (signal.SIGTERM, "pass1_select"),
                                       (signal.SIGINT, "network"), (signal.SIGTERM, "pass2_network"),
                                       (signal.SIGTERM, "extract")],
                         ids=["SIGTERM-start", "SIGINT-start", "SIGTERM-loading-weights", "SIGINT-network",
                              "SIGTERM-second-run", "SIGTERM-extract"])
def test_worker_stops_promptly_on_a_signal_with_a_final_event(scene, guard, sig, stage):
    tmp_path = guard
    job_dir = make_job(scene, tmp_path)
    p = start_worker(job_dir)
    _wait_for_stage(p, stage)
    t0 = time.monotonic()
    p.send_signal(sig)
    rest, err = p.communicate(timeout=60)
    waited = time.monotonic() - t0
    events = [e for e in map(decode, rest.splitlines()) if e]
    if events and events[-1]["event"] == "done":  # the run beat the signal: everything written, said so
        assert all(os.path.isfile(events[-1][k]) for k in ("ply", "cache", "report"))
        return
    assert p.returncode == 3, (rest, err)
    assert events[-1]["event"] == "cancelled" and events[-1]["written"] == []
    assert "Traceback" not in err, err
    assert waited < 15, f"took {waited:.1f} s to stop"
    assert sorted(os.listdir(job_dir)) == ["job.json"]


def test_worker_cancel_file_is_noticed_within_the_batch(scene, guard):
    tmp_path = guard
    job_dir = make_job(scene, tmp_path)
    p = start_worker(job_dir)
    _wait_for_stage(p, "network")
    t0 = time.monotonic()
    (job_dir / "cancel").write_text("")
    rest, err = p.communicate(timeout=60)
    events = [e for e in map(decode, rest.splitlines()) if e]
    if events[-1]["event"] == "done":
        return
    assert p.returncode == 3 and events[-1]["event"] == "cancelled" and "Traceback" not in err
    assert time.monotonic() - t0 < 15
    assert sorted(os.listdir(job_dir)) == ["cancel", "job.json"]


def test_worker_stops_when_its_parent_vanishes(scene, guard):
    tmp_path = guard
    job_dir = make_job(scene, tmp_path)
    log = tmp_path / "events.txt"
    # a parent that starts the worker in its own session (as the add-on does) and dies at once
    launcher = (
        "import subprocess, sys, os\n"
        f"p = subprocess.Popen([sys.executable, '-m', 'surfacenet_addon.worker', {str(job_dir)!r}],"
        f" stdout=open({str(log)!r}, 'w'), stderr=subprocess.DEVNULL, start_new_session=True)\n"
        "print(p.pid, flush=True)\n"
        "import time; time.sleep(4)\n"
        "os._exit(0)\n"
    )
    parent = subprocess.run([sys.executable, "-c", launcher], capture_output=True, text=True, env=ENV, cwd=ROOT,
                            timeout=60)
    pid = int(parent.stdout.split()[0])
    t0 = time.monotonic()
    while alive(pid) and time.monotonic() - t0 < 20:
        time.sleep(0.1)
    assert not alive(pid), "the worker kept running after its parent died"
    events = [e for e in map(decode, log.read_text().splitlines()) if e]
    if events[-1]["event"] != "done":
        assert events[-1]["event"] == "cancelled"
        assert any("went away" in e.get("message", "") for e in events)
        assert sorted(os.listdir(job_dir)) == ["job.json"]


# ----------------------------------------------------------------------------- the CLI's signals
@pytest.mark.parametrize("stage", ["pass1_load", "pass1_network", "pass2_network"])
def test_cli_sigterm_at_each_stage_writes_nothing_and_says_so(scene, guard, stage):
    tmp_path = guard
    p = subprocess.Popen([sys.executable, "-m", "surfacenet_addon", "reconstruct", str(job_json(scene)), "--format",
                          "json", "--weights", str(scene / "untrained_0.25.pt"), "--nv", "2", "--out",
                          str(tmp_path / "p.ply")], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
                         env=ENV, cwd=ROOT)
    buf = ""
    t0 = time.monotonic()
    while stage not in buf and time.monotonic() - t0 < 120:
        ch = p.stderr.read(1)
        if not ch:
            break
        buf += ch
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    err = buf + err
    if "wrote " in err:  # finished first: the whole set is there
        assert p.returncode == 0 and all((tmp_path / f).exists() for f in ("p.ply", "p.npz", "p.report.json"))
        return
    assert p.returncode == 3, err
    assert "interrupted: nothing was written" in err and "Traceback" not in err
    assert os.listdir(tmp_path) == []


def test_signal_during_the_write_stage_writes_all_or_nothing(tmp_path):
    """write_set with the real PLY and cache writers and a real SIGTERM, handled as the CLI
    does (KeyboardInterrupt): during the writes nothing is left; during the renames it is
    held back until all are in place, and the interrupt says what was written."""
    from surfacenet_addon.io.ply import write_ply

    def on_term(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_term)
    # another thread running, as torch's are in a real run: the kernel may hand it the signal
    import threading

    done = threading.Event()
    threading.Thread(target=done.wait, daemon=True).start()
    try:
        paths = {"ply": str(tmp_path / "p.ply"), "cache": str(tmp_path / "p.npz"), "report": str(tmp_path / "r.json")}
        pts = np.random.default_rng(0).random((1000, 3))

        def cache_writer_interrupted(path):
            with open(path, "wb") as f:
                f.write(b"PK\x03\x04 half")
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(1)  # the handler runs here
                f.write(b"never")

        writers = {"ply": lambda p: write_ply(p, pts), "cache": cache_writer_interrupted,
                   "report": lambda p: open(p, "w").write("{}")}
        with pytest.raises(KeyboardInterrupt) as exc:
            output_paths.write_set(paths, writers)
        assert exc.value.written == [] and output_paths.describe_written(exc.value) == "nothing was written"
        assert os.listdir(tmp_path) == []

        real_replace = os.replace

        def replace_then_signal(a, b):  # a SIGTERM right after the first rename into place
            real_replace(a, b)
            if b == paths["ply"]:
                os.kill(os.getpid(), signal.SIGTERM)

        writers["cache"] = lambda p: open(p, "wb").write(b"PK\x03\x04")
        os.replace = replace_then_signal
        try:
            with pytest.raises(KeyboardInterrupt) as exc:
                output_paths.write_set(paths, writers)
        finally:
            os.replace = real_replace
        assert sorted(exc.value.written) == sorted(paths.values())
        assert sorted(os.listdir(tmp_path)) == ["p.npz", "p.ply", "r.json"]
        assert "every output was written" in output_paths.describe_written(exc.value)
    finally:
        done.set()
        signal.signal(signal.SIGTERM, old)


def test_output_checks_accept_an_earlier_result_and_a_new_folder(tmp_path):
    (tmp_path / "old.ply").write_bytes(b"ply\nformat ascii 1.0\nend_header\n")
    (tmp_path / "old.json").write_text("{}")
    got = output_paths.check_outputs({"ply": tmp_path / "old.ply", "report": tmp_path / "old.json",
                                      "cache": tmp_path / "a" / "b" / "c.npz"})
    assert got["cache"] == str(tmp_path / "a" / "b" / "c.npz")
    assert not (tmp_path / "a").exists()  # nothing is created by the checks
    assert not temp_leftovers(tmp_path)


# ----------------------------------------------------------------------------- leftovers
def test_job_folders_are_per_user_and_old_ones_are_cleaned(tmp_path, monkeypatch):
    from surfacenet_addon.io import cache_folders

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    folder = cache_folders.user_cache_dir()
    assert folder == str(tmp_path / "xdg" / "surfacenet") and os.path.isdir(folder)
    assert stat.S_IMODE(os.stat(folder).st_mode) == 0o700  # not readable by other users
    now = time.time()

    def job(name, age_days, finished):
        d = os.path.join(folder, name)
        os.makedirs(d)
        files = ["job.json"] + (["result.npz"] if finished else [])
        for f in files + [""]:
            p = os.path.join(d, f)
            if f:
                open(p, "w").close()
            os.utime(p, (now - age_days * 86400,) * 2)
        return d

    fresh_unfinished, old_unfinished = job("a", 0.1, False), job("b", 2, False)
    fresh_finished, old_finished = job("c", 10, True), job("d", 40, True)
    os.makedirs(os.path.join(folder, "not_a_job"))  # no job.json: never touched
    removed = cache_folders.clean_old_jobs(folder, now=now)
    assert sorted(removed) == sorted([old_unfinished, old_finished])
    assert sorted(os.listdir(folder)) == ["a", "c", "not_a_job"]
