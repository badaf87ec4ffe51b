"""Install Backend's pure parts: the pins, the command lines, pip's progress, the folder
handling and its marker, and the steps as real subprocesses (a cancel, failures).
The real install from the package index runs in tests/blender/test_install_backend.py."""
import os
import subprocess
import sys
import time

import pytest

from surfacenet_addon import backend_install as bi

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

#: A pip 24.3 transcript (abridged) of the pinned install with raw progress.
PIP_OUTPUT = """\
Looking in indexes: https://pypi.org/simple, https://download.pytorch.org/whl/cpu
Collecting torch==2.13.0
  Downloading https://download.pytorch.org/whl/cpu/torch-2.13.0%2Bcpu-cp311-cp311-manylinux_2_28_x86_64.whl (191.8 MB)
Progress 0 of 191800000
Progress 95900000 of 191800000
Progress 191800000 of 191800000
Collecting numpy==1.26.4
  Using cached numpy-1.26.4-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl (18.3 MB)
Collecting opencv-python-headless==4.10.0.84
  Downloading opencv_python_headless-4.10.0.84-cp37-abi3-manylinux_2_17_x86_64.manylinux2014_x86_64.whl (49.9 MB)
Progress 0 of 49900000
Progress 49900000 of 49900000
Collecting filelock (from torch==2.13.0)
  Downloading filelock-3.16.1-py3-none-any.whl (16 kB)
Progress 16000 of 16000
Installing collected packages: numpy, filelock, torch, opencv-python-headless
Successfully installed filelock-3.16.1 numpy-1.26.4 opencv-python-headless-4.10.0.84 torch-2.13.0+cpu
"""


def test_pins_match_requirements_backend():
    """The extension ships without requirements-backend.txt: its runtime pins live in the
    module and must stay those of the file."""
    with open(os.path.join(ROOT, "requirements-backend.txt")) as f:
        pins = {ln.split("==")[0]: ln.strip() for ln in f if "==" in ln}
    assert list(bi.RUNTIME_REQUIREMENTS) == [pins["torch"], pins["numpy"], pins["opencv-python-headless"]]


def test_importable_without_numpy_or_torch():
    code = ("import sys; import surfacenet_addon.backend_install; "
            "bad = [m for m in ('numpy', 'torch', 'bpy', 'cv2') if m in sys.modules]; print(bad); sys.exit(bool(bad))")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr


def test_torch_index_by_platform():
    env = {}
    assert bi.torch_index_url("cpu", "linux", env) == bi.TORCH_CPU_INDEX
    assert bi.torch_index_url("cpu", "win32", env) == bi.TORCH_CPU_INDEX
    assert bi.torch_index_url("cpu", "darwin", env) is None
    assert bi.torch_index_url("cuda", "linux", env) is None  # the package index's torch is the CUDA build
    assert bi.torch_index_url("cuda", "win32", env) == bi.TORCH_CUDA_INDEX
    with pytest.raises(ValueError, match="no CUDA build for macOS"):
        bi.torch_index_url("cuda", "darwin", env)
    with pytest.raises(ValueError, match="unknown torch build 'rocm'"):
        bi.torch_index_url("rocm", "linux", env)
    assert bi.torch_index_url("cpu", "linux", {bi.TORCH_INDEX_ENV: ""}) is None
    assert bi.torch_index_url("cpu", "linux", {bi.TORCH_INDEX_ENV: "https://mirror/simple"}) == "https://mirror/simple"


def test_command_lines():
    py = "/x/backend/bin/python"
    cmd = bi.pip_install_command(py, bi.RUNTIME_REQUIREMENTS, bi.TORCH_CPU_INDEX, raw_progress=True)
    assert cmd[:4] == [py, "-m", "pip", "install"]
    assert cmd[-3:] == list(bi.RUNTIME_REQUIREMENTS)
    assert cmd[cmd.index("--only-binary") + 1] == ":all:"  # never compiles a package
    assert cmd[cmd.index("--progress-bar") + 1] == "raw"
    assert cmd[cmd.index("--extra-index-url") + 1] == bi.TORCH_CPU_INDEX
    plain = bi.pip_install_command(py, ["numpy==1.26.4"], None, raw_progress=False)
    assert "--extra-index-url" not in plain and plain[plain.index("--progress-bar") + 1] == "off"
    assert bi.venv_command("/blender/python3.11", "/u/backend.partial-1") == ["/blender/python3.11", "-m", "venv",
                                                                                "/u/backend.partial-1"]
    assert bi.env_python("/u/backend", windows=True).endswith(os.path.join("Scripts", "python.exe"))
    assert bi.env_dir_of("/u/backend/bin/python") == "/u/backend"


def test_pip_raw_progress_from_24_1():
    assert not bi.pip_supports_raw_progress("pip 23.2.1 from /x/pip (python 3.11)")
    assert not bi.pip_supports_raw_progress("pip 24.0 from /x/pip (python 3.11)")
    assert bi.pip_supports_raw_progress("pip 24.1 from /x/pip (python 3.11)")
    assert bi.pip_supports_raw_progress("pip 25.0.1 from /x/pip (python 3.11)")
    assert not bi.pip_supports_raw_progress("No module named pip")


def test_base_python():
    assert bi.base_python() == sys.executable
    # an embedded build whose executable is the application: the python under its prefix
    prefix = os.path.dirname(os.path.dirname(sys.executable))
    found = bi.base_python(executable="/opt/blender/blender", prefix=prefix)
    assert os.path.basename(found).startswith("python") and os.path.isfile(found)
    with pytest.raises(FileNotFoundError, match="no Python interpreter"):
        bi.base_python(executable="/opt/blender/blender", prefix="/nonexistent")


def test_pip_progress_follows_the_downloads():
    p = bi.PipProgress(expected_bytes=260e6)
    seen = []
    for line in PIP_OUTPUT.splitlines():
        p.feed(line)
        seen.append((p.fraction, p.text))
    fractions = [f for f, _ in seen]
    assert fractions == sorted(fractions)  # never goes back
    texts = [t for _, t in seen]
    assert "Resolving torch==2.13.0" in texts
    assert "Downloading torch 96 MB of 192 MB" in texts
    assert "Using cached numpy" in texts
    assert "Downloading filelock (16 kB)" in texts
    assert "Installing 4 packages" in texts
    # half of torch's download: half of the downloads' share of the pip step
    half = fractions[texts.index("Downloading torch 96 MB of 192 MB")]
    assert half == pytest.approx(bi.DOWNLOAD_SHARE * 95.9e6 / 260e6, rel=1e-3)
    assert fractions[texts.index("Installing 4 packages")] == pytest.approx(bi.DOWNLOAD_SHARE)
    assert p.fraction == 1.0 and p.text == "Installed" and p.errors == []


def test_pip_errors_and_hints():
    p = bi.PipProgress()
    for line in ["Collecting surfacenet-no-such-package==1.0",
                 "ERROR: Could not find a version that satisfies the requirement surfacenet-no-such-package==1.0 "
                 "(from versions: none)",
                 "ERROR: No matching distribution found for surfacenet-no-such-package==1.0"]:
        p.feed(line)
    msg = bi.pip_error_message(p.errors, [])
    assert "No matching distribution found for surfacenet-no-such-package==1.0" in msg
    offline = bi.pip_error_message([], ["WARNING: Retrying ... NewConnectionError(...): Failed to establish a new "
                                        "connection: [Errno -2] Name or service not known"])
    assert "is the computer online?" in offline
    assert bi.pip_error_message([], ["OSError: [Errno 28] No space left on device"]).startswith("No space left")


def _complete_env(path):
    os.makedirs(os.path.join(path, "bin"), exist_ok=True)
    with open(bi.env_python(path), "w") as f:
        f.write("")
    bi.write_marker(path, {"torch": "2.13.0"})


def test_commit_needs_the_marker_and_replaces_atomically(tmp_path):
    target = str(tmp_path / "backend")
    partial = bi.new_partial_dir(str(tmp_path))
    assert os.path.basename(partial).startswith(bi.PARTIAL_PREFIX)
    assert bi.unfinished_install(bi.env_python(partial))
    with pytest.raises(ValueError, match="not a complete backend"):
        bi.commit(partial, target)
    _complete_env(partial)
    assert not os.path.exists(os.path.join(partial, bi.INSTALLING_NAME))  # the note goes with the marker
    bi.commit(partial, target)
    assert bi.is_complete(target) and not os.path.exists(partial)
    assert bi.unfinished_install(bi.env_python(target)) is None
    # a second install replaces the first; nothing else is left beside it
    second = bi.new_partial_dir(str(tmp_path))
    _complete_env(second)
    bi.write_marker(second, {"torch": "2.13.0", "n": 2})
    bi.commit(second, target)
    assert bi.read_marker(target)["n"] == 2
    assert sorted(os.listdir(tmp_path)) == ["backend"]


def test_commit_failure_restores_the_earlier_backend(tmp_path, monkeypatch):
    """The rename into place fails (a file system error, injected): the earlier backend is
    put back under its name."""
    target = str(tmp_path / "backend")
    _complete_env(target)
    bi.write_marker(target, {"which": "earlier"})
    new = bi.new_partial_dir(str(tmp_path))
    _complete_env(new)
    real_rename = os.rename

    def rename(src, dst):
        if src == new:
            raise PermissionError(13, "Permission denied")
        real_rename(src, dst)

    monkeypatch.setattr(bi.os, "rename", rename)
    with pytest.raises(PermissionError):
        bi.commit(new, target)
    assert bi.read_marker(target) == {"which": "earlier"}
    assert sorted(os.listdir(tmp_path)) == sorted(["backend", os.path.basename(new)])


def test_unfinished_install_and_leftovers(tmp_path):
    foreign = tmp_path / "myvenv"
    os.makedirs(foreign / "bin")
    assert bi.unfinished_install(str(foreign / "bin" / "python")) is None  # not one Install Backend made
    crashed = bi.new_partial_dir(str(tmp_path))
    old = tmp_path / (bi.OLD_PREFIX + "x")
    os.makedirs(old)
    msg = bi.unfinished_install(bi.env_python(crashed))
    assert msg.endswith("did not finish: press Install Backend again") and crashed in msg
    removed = bi.remove_leftovers(str(tmp_path))
    assert sorted(removed) == sorted([crashed, str(old)])
    assert sorted(os.listdir(tmp_path)) == ["myvenv"]


def _wait(inst, timeout=60):
    t0 = time.monotonic()
    while not inst.finished and time.monotonic() - t0 < timeout:
        inst.poll()
        time.sleep(0.05)
    return inst.status


def test_cancel_during_a_step_removes_the_folder(tmp_path):
    inst = bi.BackendInstall(str(tmp_path / "backend"), index_url=None)
    inst.start()
    assert inst.step == "venv" and inst.partial and os.path.isdir(inst.partial)
    pid = inst.proc.pid
    inst.cancel()
    assert inst.status_text() == "Cancelling…"
    assert _wait(inst) == "cancelled" and inst.message == "Backend install cancelled"
    assert subprocess.run(["kill", "-0", str(pid)], capture_output=True).returncode != 0
    assert sorted(os.listdir(tmp_path)) == [bi.LOG_NAME]


def test_failures_say_what_failed(tmp_path):
    inst = bi.BackendInstall(str(tmp_path / "a" / "backend"), python="/nonexistent/python3", index_url=None)
    inst.start()
    assert inst.status == "error" and "Cannot start /nonexistent/python3" in inst.message
    assert sorted(os.listdir(tmp_path / "a")) == [bi.LOG_NAME]
    # a Python without venv: the step fails with its own last line
    fake = tmp_path / "python3"
    fake.write_text("#!/bin/sh\necho 'No module named venv' >&2\nexit 1\n")
    fake.chmod(0o755)
    inst = bi.BackendInstall(str(tmp_path / "b" / "backend"), python=str(fake), index_url=None)
    inst.start()
    assert _wait(inst) == "error"
    assert inst.message.startswith(f"Cannot create a Python environment with {fake}: No module named venv")
    assert bi.LOG_NAME in inst.message and sorted(os.listdir(tmp_path / "b")) == [bi.LOG_NAME]
    # a distribution's Python whose venv lacks ensurepip (Debian's python3-venv split)
    fake.write_text("#!/bin/sh\necho 'The virtual environment was not created successfully because ensurepip is "
                    "not available.'\necho 'Failing command: /x/bin/python3'\nexit 1\n")
    inst = bi.BackendInstall(str(tmp_path / "c" / "backend"), python=str(fake), index_url=None)
    inst.start()
    assert _wait(inst) == "error" and "has no ensurepip (on Debian or Ubuntu install python3-venv)" in inst.message


def test_nvidia_gpus_is_a_list():
    gpus = bi.nvidia_gpus(refresh=True)
    assert isinstance(gpus, list) and all(isinstance(g, str) and g for g in gpus)
    if os.path.exists("/proc/driver/nvidia/gpus"):
        assert gpus, "an NVIDIA driver is loaded but no GPU was found"
