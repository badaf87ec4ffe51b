"""Install Backend: a virtual environment with the backend's pinned packages, made from the
package index (pure Python: Blender's Python imports it; no numpy, no torch, no bpy).

The environment is built in a temporary folder next to its final place
(`backend.partial-XXXX`), checked (torch, numpy and cv2 import), marked as complete (the
marker file is written last) and only then renamed into place. A failed, cancelled or
interrupted install therefore never leaves a folder under the final name, and a folder
that holds the "installing" note but no marker is refused by Check Backend.

`BackendInstall` runs the steps one subprocess at a time; a thread reads each one's output
into a queue, so that Blender's timer (`poll`) never waits on a pipe and `wait` serves
scripts and background mode.
"""
from __future__ import annotations

import json
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field

#: The packages the backend imports at run time, pinned as in requirements-backend.txt
#: (a test keeps the two equal; that file is not shipped in the extension).
RUNTIME_REQUIREMENTS = ("torch==2.13.0", "numpy==1.26.4", "opencv-python-headless==4.10.0.84")
#: PyTorch's own indexes. On Linux the package index's torch is the CUDA build (about 3 GB
#: with its NVIDIA libraries), on Windows it is the CPU build; macOS has one build.
TORCH_CPU_INDEX = "https://download.pytorch.org/whl/cpu"
TORCH_CUDA_INDEX = "https://download.pytorch.org/whl/cu128"
#: Overrides the extra index for torch ('' = only pip's own configuration: a mirror, or a
#: local wheel folder in pip.conf).
TORCH_INDEX_ENV = "SURFACENET_TORCH_INDEX"
#: Folder names under the extension's user folder.
ENV_DIR_NAME = "backend"
PARTIAL_PREFIX = "backend.partial-"
OLD_PREFIX = "backend.old-"
LOG_NAME = "backend-install.log"
#: Written last into a complete environment: what was installed.
MARKER_NAME = "surfacenet-backend.json"
#: Written first into an environment being built; removed once the marker is there.
INSTALLING_NAME = "surfacenet-installing"
#: Rough download sizes, for the progress bar until pip names the files.
EXPECTED_DOWNLOAD_BYTES = {"cpu": 260e6, "cuda": 3.4e9}
#: Share of the bar each step fills.
STEP_SPANS = {"venv": (0.0, 0.04), "pip_version": (0.04, 0.05), "pip_upgrade": (0.05, 0.07), "pip": (0.07, 0.95),
              "verify": (0.95, 1.0)}
STEP_LABELS = {"venv": "Creating the environment", "pip_version": "Checking pip", "pip_upgrade": "Updating pip",
               "pip": "Installing packages", "verify": "Checking the packages"}
#: pip for the new environment when its own is older than 24.1 (no download progress):
#: pinned, like the packages.
PIP_REQUIREMENT = "pip==24.3.1"
#: Share of the pip step the downloads fill; unpacking and installing take the rest.
DOWNLOAD_SHARE = 0.7
#: Seconds a step gets after SIGTERM before SIGKILL, when cancelled.
KILL_GRACE_S = 3.0

_VERIFY = (
    "import json, sys\n"
    "import torch, numpy, cv2\n"
    "print(json.dumps({'python': sys.version.split()[0], 'torch': torch.__version__, 'numpy': numpy.__version__,"
    " 'cv2': cv2.__version__, 'cuda': bool(torch.cuda.is_available())}))\n"
)


# ------------------------------------------------------------------ places
def env_python(env_dir: str, windows: bool | None = None) -> str:
    """The interpreter of a virtual environment folder."""
    windows = os.name == "nt" if windows is None else windows
    return os.path.join(env_dir, "Scripts", "python.exe") if windows else os.path.join(env_dir, "bin", "python")


def env_dir_of(python: str) -> str:
    """The environment folder of a venv interpreter (…/backend/bin/python → …/backend)."""
    return os.path.dirname(os.path.dirname(os.path.abspath(python)))


def base_python(executable: str | None = None, prefix: str | None = None) -> str:
    """The Python that creates the environment: the one running this code. In Blender that is
    its bundled Python (sys.executable, with venv and ensurepip); with the bpy module it is
    the interpreter that imported bpy. Falls back to the python under sys.prefix when
    sys.executable is not a Python (embedded builds)."""
    executable = sys.executable if executable is None else executable
    prefix = sys.prefix if prefix is None else prefix
    if executable and os.path.basename(executable).lower().startswith("python") and os.path.isfile(executable):
        return executable
    ver = f"{sys.version_info.major}.{sys.version_info.minor}"
    for rel in (f"bin/python{ver}", "bin/python3", "python.exe", "bin/python.exe"):
        p = os.path.join(prefix, rel)
        if os.path.isfile(p):
            return p
    raise FileNotFoundError(f"no Python interpreter found for {executable!r} or under {prefix}")


# ------------------------------------------------------------------ command lines
def torch_index_url(variant: str, platform: str | None = None, environ=None) -> str | None:
    """The extra index pip needs for torch's build: the CPU build on Linux and Windows comes
    from PyTorch's CPU index, the CUDA build on Windows from its CUDA index; None when the
    package index has the right one."""
    environ = os.environ if environ is None else environ
    if TORCH_INDEX_ENV in environ:
        return environ[TORCH_INDEX_ENV] or None
    platform = sys.platform if platform is None else platform
    if variant not in ("cpu", "cuda"):
        raise ValueError(f"unknown torch build {variant!r} (expected 'cpu' or 'cuda')")
    if platform == "darwin":
        if variant == "cuda":
            raise ValueError("PyTorch has no CUDA build for macOS")
        return None
    if variant == "cpu":
        return TORCH_CPU_INDEX
    return TORCH_CUDA_INDEX if platform.startswith("win") else None


def venv_command(python: str, env_dir: str) -> list[str]:
    return [python, "-m", "venv", env_dir]


def pip_version_command(python: str) -> list[str]:
    return [python, "-m", "pip", "--version"]


def pip_upgrade_command(python: str) -> list[str]:
    return [python, "-m", "pip", "install", "--no-input", "--disable-pip-version-check", "--only-binary", ":all:",
            "--progress-bar", "off", PIP_REQUIREMENT]


def pip_install_command(python: str, requirements, index_url: str | None, raw_progress: bool) -> list[str]:
    """pip install of the pinned packages: wheels only (no compiling), no questions, download
    progress as 'Progress N of M' lines where pip has them (24.1+)."""
    cmd = [python, "-m", "pip", "install", "--no-input", "--disable-pip-version-check", "--only-binary", ":all:",
           "--progress-bar", "raw" if raw_progress else "off"]
    if index_url:
        cmd += ["--extra-index-url", index_url]
    return cmd + list(requirements)


def verify_command(python: str) -> list[str]:
    return [python, "-c", _VERIFY]


def pip_supports_raw_progress(version_output: str) -> bool:
    """True for pip 24.1 and later ('pip 24.1 from …')."""
    m = re.search(r"pip (\d+)\.(\d+)", version_output)
    return bool(m) and (int(m.group(1)), int(m.group(2))) >= (24, 1)


def subprocess_env(environ=None) -> dict:
    """Environment for the steps: nothing of Blender's Python leaking in, no prompts."""
    environ = os.environ if environ is None else environ
    env = {k: v for k, v in environ.items() if k not in ("PYTHONHOME", "PYTHONPATH", "PYTHONSTARTUP", "VIRTUAL_ENV")}
    env.update(PYTHONUNBUFFERED="1", PYTHONNOUSERSITE="1", PIP_NO_INPUT="1", PIP_DISABLE_PIP_VERSION_CHECK="1")
    return env


# ------------------------------------------------------------------ pip's output
_SIZE_UNITS = {"B": 1, "kB": 1e3, "KB": 1e3, "MB": 1e6, "GB": 1e9}
_DOWNLOADING = re.compile(r"^\s*(Downloading|Using cached) (\S+) \(([\d.]+) (B|kB|KB|MB|GB)\)")
_RAW = re.compile(r"^\s*Progress (\d+) of (\d+)\s*$")


def _size(nbytes: float) -> str:
    return f"{nbytes / 1e6:.0f} MB" if nbytes >= 1e6 else f"{nbytes / 1e3:.0f} kB"


def _package_of(url_or_file: str) -> str:
    name = url_or_file.rstrip("/").rsplit("/", 1)[-1].split("#")[0]
    return name.split("-")[0] if name.endswith((".whl", ".tar.gz", ".zip")) else name


@dataclass
class PipProgress:
    """Progress of one `pip install`, from its output lines."""

    expected_bytes: float = EXPECTED_DOWNLOAD_BYTES["cpu"]
    """What the downloads are guessed to total before pip names them."""
    fraction: float = 0.0
    """0..1 within the pip step; never goes back."""
    text: str = "Resolving"
    announced_bytes: float = 0.0
    """Sizes of the files pip said it downloads (or takes from its cache)."""
    done_bytes: float = 0.0
    """Bytes of the finished files."""
    current_total: float = 0.0
    current_done: float = 0.0
    current_name: str = ""
    errors: list = field(default_factory=list)
    """pip's 'ERROR:' lines."""
    installing: int = 0
    """How many packages pip said it installs (0 until it starts installing)."""
    installing_since: float = 0.0

    def feed(self, line: str) -> None:
        line = line.rstrip()
        m = _RAW.match(line)
        if m:
            self.current_done, total = float(m.group(1)), float(m.group(2))
            self.current_total = total or self.current_total
            if self.current_total:
                self.text = f"Downloading {self.current_name} {_size(self.current_done)} of {_size(self.current_total)}"
            self._download_fraction()
            return
        m = _DOWNLOADING.match(line)
        if m:
            self._finish_file()
            size = float(m.group(3)) * _SIZE_UNITS[m.group(4)]
            self.current_name = _package_of(m.group(2))
            self.announced_bytes += size
            if m.group(1) == "Using cached":
                self.done_bytes += size
                self.text = f"Using cached {self.current_name}"
            else:
                self.current_total, self.current_done = size, 0.0
                self.text = f"Downloading {self.current_name} ({_size(size)})"
            self._download_fraction()
        elif line.startswith("Collecting "):
            self.text = "Resolving " + line.split()[1]
        elif line.startswith("Processing "):
            self.text = "Reading " + _package_of(line.split()[1])
        elif line.startswith("Installing collected packages"):
            self._finish_file()
            self.installing = line.split(":", 1)[-1].strip().count(",") + 1
            self.installing_since = time.monotonic()
            self.text = f"Installing {self.installing} packages"
            self.fraction = max(self.fraction, DOWNLOAD_SHARE)
        elif line.startswith("Successfully installed"):
            self.text = "Installed"
            self.fraction = max(self.fraction, 1.0)
        elif line.startswith("ERROR:"):
            self.errors.append(line[len("ERROR:"):].strip())

    def _finish_file(self) -> None:
        if self.current_total:
            self.done_bytes += self.current_total
        self.current_total = self.current_done = 0.0

    def _download_fraction(self) -> None:
        expected = max(self.expected_bytes, self.announced_bytes)
        got = self.done_bytes + min(self.current_done, self.current_total)
        self.fraction = max(self.fraction, DOWNLOAD_SHARE * min(1.0, got / expected))


def pip_error_message(errors: list, tail: list) -> str:
    """What went wrong in pip's words, shortened, with a hint for the common causes."""
    text = errors[-1] if errors else (tail[-1] if tail else "pip failed")
    joined = "\n".join(tail)
    if "NewConnectionError" in joined or "Failed to establish a new connection" in joined or (
            "Could not fetch URL" in joined):
        text += " (is the computer online? a proxy can be set in pip's configuration)"
    elif "No space left on device" in joined:
        text = "No space left on the disk for the backend (it needs about 1.5 GB)"
    return text[:400]


# ------------------------------------------------------------------ folders and the marker
def is_complete(env_dir: str) -> bool:
    """The environment was installed to the end (its marker is there)."""
    return read_marker(env_dir) is not None and os.path.isfile(env_python(env_dir))


def unfinished_install(python: str) -> str | None:
    """A message when python belongs to an environment that Install Backend started but did
    not finish; None otherwise (also for environments it never made)."""
    env_dir = env_dir_of(python)
    if os.path.basename(env_dir).startswith(PARTIAL_PREFIX) or (
            os.path.exists(os.path.join(env_dir, INSTALLING_NAME)) and read_marker(env_dir) is None):
        return f"The backend install in {env_dir} did not finish: press Install Backend again"
    return None


def write_marker(env_dir: str, info: dict) -> str:
    """Write the marker atomically (temp file + rename), then drop the 'installing' note."""
    path = os.path.join(env_dir, MARKER_NAME)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(info, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    note = os.path.join(env_dir, INSTALLING_NAME)
    if os.path.exists(note):
        os.remove(note)
    return path


def read_marker(env_dir: str) -> dict | None:
    try:
        with open(os.path.join(env_dir, MARKER_NAME)) as f:
            info = json.load(f)
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) else None


def new_partial_dir(parent: str) -> str:
    """A fresh temporary folder next to the final one, holding the 'installing' note."""
    os.makedirs(parent, exist_ok=True)
    path = tempfile.mkdtemp(prefix=PARTIAL_PREFIX, dir=parent)
    with open(os.path.join(path, INSTALLING_NAME), "w") as f:
        f.write("Install Backend is building this folder; it is not a backend until "
                f"{MARKER_NAME} is here\n")
    return path


def remove_leftovers(parent: str, keep: str = "") -> list[str]:
    """Delete partial and replaced environments an earlier install left (Blender quit or
    crashed during it); returns what was removed."""
    gone = []
    try:
        names = os.listdir(parent)
    except OSError:
        return gone
    for name in names:
        path = os.path.join(parent, name)
        if name.startswith((PARTIAL_PREFIX, OLD_PREFIX)) and path != keep and os.path.isdir(path):
            shutil.rmtree(path, ignore_errors=True)
            gone.append(path)
    return gone


def commit(partial: str, target: str) -> None:
    """Rename a complete environment into place, replacing an earlier one only once the new
    one is there (the earlier one is restored if the rename fails)."""
    if read_marker(partial) is None:
        raise ValueError(f"{partial} has no {MARKER_NAME}: not a complete backend")
    old = None
    if os.path.exists(target):
        old = tempfile.mkdtemp(prefix=OLD_PREFIX, dir=os.path.dirname(target))
        os.rmdir(old)
        os.rename(target, old)
    try:
        os.rename(partial, target)
    except OSError:
        if old is not None:
            os.rename(old, target)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


# ------------------------------------------------------------------ GPUs
_GPUS: list | None = None


def nvidia_gpus(refresh: bool = False) -> list[str]:
    """Names of the NVIDIA GPUs the driver reports (nvidia-smi -L); [] without one. Cached:
    the preferences ask on every redraw."""
    global _GPUS
    if _GPUS is not None and not refresh:
        return _GPUS
    found: list[str] = []
    tool = shutil.which("nvidia-smi")
    if tool:
        try:
            p = subprocess.run([tool, "-L"], capture_output=True, text=True, timeout=10, stdin=subprocess.DEVNULL)
            found = [ln.split(":", 1)[1].split("(UUID")[0].strip() for ln in p.stdout.splitlines()
                     if ln.startswith("GPU ") and ":" in ln] if p.returncode == 0 else []
        except (OSError, subprocess.TimeoutExpired):
            found = []
    _GPUS = found
    return found


# ------------------------------------------------------------------ the install
@dataclass
class _Step:
    name: str
    cmd: list


class BackendInstall:
    """One install of the backend environment into target (a folder that does not have to
    exist). start(), then poll() from a timer (or wait()); cancel() stops it.

    python: the interpreter that creates the venv (default: base_python()); index_url: the
    extra index for torch ('default': torch_index_url(variant), None: none)."""

    def __init__(self, target: str, variant: str = "cpu", requirements=RUNTIME_REQUIREMENTS,
                 python: str | None = None, index_url: str | None = "default"):
        self.target = os.path.abspath(target)
        self.parent = os.path.dirname(self.target)
        self.variant = variant
        self.requirements = list(requirements)
        self.base = python or base_python()
        self.index_url = torch_index_url(variant) if index_url == "default" else index_url
        self.log_path = os.path.join(self.parent, LOG_NAME)
        self.partial: str | None = None
        self.status = "idle"
        """'idle', 'running', 'done', 'error' or 'cancelled'."""
        self.message = ""
        self.step = ""
        self.fraction = 0.0
        self.pip = PipProgress(expected_bytes=EXPECTED_DOWNLOAD_BYTES.get(variant, EXPECTED_DOWNLOAD_BYTES["cpu"]))
        self.info: dict = {}
        """The versions the verify step found (python, torch, numpy, cv2, cuda)."""
        self.raw_progress = False
        self.proc: subprocess.Popen | None = None
        self.started_at = 0.0
        self._lines: "queue.Queue[tuple]" = queue.Queue()
        self._tail: list[str] = []
        self._output: list[str] = []
        self._log = None
        self._cancel_at: float | None = None

    # ---------------------------------------------------------------- running
    @property
    def finished(self) -> bool:
        return self.status in ("done", "error", "cancelled")

    @property
    def python(self) -> str:
        """The installed interpreter (once done)."""
        return env_python(self.target)

    def start(self) -> None:
        self.started_at = time.monotonic()
        self.status = "running"
        os.makedirs(self.parent, exist_ok=True)
        remove_leftovers(self.parent)
        self._log = open(self.log_path, "w", encoding="utf-8")
        self._log.write(f"SurfaceNet Install Backend into {self.target} ({self.variant} build)\n")
        try:
            self.partial = new_partial_dir(self.parent)
        except OSError as e:
            return self._fail(f"Cannot create a folder in {self.parent}: {e.strerror or e}")
        self._run(_Step("venv", venv_command(self.base, self.partial)))

    def _run(self, step: _Step) -> None:
        self.step = step.name
        self._tail, self._output = [], []
        self.fraction = max(self.fraction, STEP_SPANS[step.name][0])
        self._log.write("$ " + " ".join(step.cmd) + "\n")
        self._log.flush()
        kwargs = {"start_new_session": True} if os.name == "posix" else {
            "creationflags": subprocess.CREATE_NEW_PROCESS_GROUP}  # type: ignore[attr-defined]
        try:
            self.proc = subprocess.Popen(step.cmd, cwd=self.parent, env=subprocess_env(), stdin=subprocess.DEVNULL,
                                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **kwargs)
        except OSError as e:
            return self._fail(f"Cannot start {step.cmd[0]}: {e.strerror or e}")
        _ACTIVE.add(self)
        threading.Thread(target=self._read, args=(self.proc, step.name), daemon=True,
                         name=f"surfacenet-install-{step.name}").start()

    def _read(self, proc: subprocess.Popen, name: str) -> None:
        assert proc.stdout is not None
        # pip ends its lines with \n, its progress with \r on a terminal: split on both
        buf = b""
        while True:
            chunk = proc.stdout.read1(65536) if hasattr(proc.stdout, "read1") else proc.stdout.read(4096)
            if not chunk:
                break
            buf += chunk
            parts = re.split(rb"[\r\n]", buf)
            buf = parts.pop()
            for raw in parts:
                if raw.strip():
                    self._lines.put((name, raw.decode("utf-8", "replace")))
        if buf.strip():
            self._lines.put((name, buf.decode("utf-8", "replace")))
        self._lines.put((name, proc.wait()))

    def poll(self) -> None:
        """Take in the output that arrived and move on to the next step; never waits."""
        while not self.finished:
            try:
                name, item = self._lines.get_nowait()
            except queue.Empty:
                break
            if isinstance(item, int):
                self._step_ended(name, item)
            else:
                self._line(name, item)
        self._escalate()

    def wait(self, poll_s: float = 0.1, on_tick=None) -> str:
        """Block until the install ends (scripts, background mode); returns the status."""
        while not self.finished:
            self.poll()
            if on_tick is not None:
                on_tick(self)
            time.sleep(poll_s)
        return self.status

    def _line(self, name: str, line: str) -> None:
        self._log.write(line + "\n")
        self._tail = (self._tail + [line])[-40:]
        if name != "pip":
            self._output.append(line)
        else:
            self.pip.feed(line)
            lo, hi = STEP_SPANS["pip"]
            self.fraction = max(self.fraction, lo + (hi - lo) * self.pip.fraction)

    def _step_ended(self, name: str, rc: int) -> None:
        self._log.write(f"[{name} exit code {rc}]\n")
        self._log.flush()
        self.proc = None
        if self._cancel_at is not None:
            return self._cancelled()
        if rc != 0 and name != "pip_upgrade":  # without the newer pip only the progress is coarser
            return self._fail(self._step_error(name, rc))
        self.fraction = max(self.fraction, STEP_SPANS[name][1])
        py = env_python(self.partial)
        if name == "venv":
            self._run(_Step("pip_version", pip_version_command(py)))
        elif name == "pip_version" and not pip_supports_raw_progress(" ".join(self._output)):
            self._run(_Step("pip_upgrade", pip_upgrade_command(py)))
        elif name in ("pip_version", "pip_upgrade"):
            self.raw_progress = rc == 0  # pip_version said 24.1+, or the newer pip is in
            self._run(_Step("pip", pip_install_command(py, self.requirements, self.index_url, self.raw_progress)))
        elif name == "pip":
            self._run(_Step("verify", verify_command(py)))
        elif name == "verify":
            self._finish_verified()

    def _step_error(self, name: str, rc: int) -> str:
        last = self._tail[-1] if self._tail else f"exit code {rc}"
        if name == "venv":
            if any("ensurepip" in ln for ln in self._tail):  # Linux distributions split venv/ensurepip off
                return (f"Cannot create a Python environment with {self.base}: it has no ensurepip (on Debian or "
                        "Ubuntu install python3-venv), or set a Python with torch as the Backend Python")
            return f"Cannot create a Python environment with {self.base}: {last}"
        if name == "pip_version":
            return f"The new environment has no working pip: {last}"
        if name == "pip":
            return "pip could not install the backend: " + pip_error_message(self.pip.errors, self._tail)
        return f"The installed packages do not import: {last}"

    def _finish_verified(self) -> None:
        found = [ln for ln in self._output if ln.startswith("{")]  # warnings may come before
        try:
            self.info = json.loads(found[-1])
        except (ValueError, IndexError):
            return self._fail("The package check printed nothing readable: " + " ".join(self._output[-3:]))
        marker = {"requirements": self.requirements, "variant": self.variant, "index_url": self.index_url,
                  "base_python": self.base, "installed_at": time.strftime("%Y-%m-%d %H:%M:%S"), **self.info}
        try:
            write_marker(self.partial, marker)
            commit(self.partial, self.target)
        except OSError as e:
            return self._fail(f"Cannot move the new backend into {self.target}: {e.strerror or e}")
        self.partial = None
        self.fraction = 1.0
        self.status = "done"
        secs = time.monotonic() - self.started_at
        self.message = (f"Backend installed in {secs:.0f} s: Python {self.info.get('python')}, torch "
                        f"{self.info.get('torch')}, numpy {self.info.get('numpy')}, OpenCV {self.info.get('cv2')}, "
                        f"CUDA {'yes' if self.info.get('cuda') else 'no'}")
        self._close()

    def _fail(self, message: str) -> None:
        self._remove_partial()
        self.status, self.message = "error", message
        if self._log is not None:
            self._log.write("ERROR: " + message + "\n")
            self.message += f" (log: {self.log_path})"
        self._close()

    def _cancelled(self) -> None:
        self._remove_partial()
        self.status, self.message = "cancelled", "Backend install cancelled"
        self._close()

    def _remove_partial(self) -> None:
        if self.partial is not None:
            shutil.rmtree(self.partial, ignore_errors=True)
            self.partial = None

    def _close(self) -> None:
        _ACTIVE.discard(self)
        if self._log is not None:
            self._log.write(f"[{self.status}] {self.message}\n")
            self._log.close()
            self._log = None

    # ---------------------------------------------------------------- cancel
    def cancel(self) -> None:
        """Stop now: the running step is ended (SIGTERM, then SIGKILL) and the partial folder
        removed once it has exited; poll() reports 'cancelled'."""
        if self.finished or self._cancel_at is not None:
            return
        self._cancel_at = time.monotonic()
        if self.proc is None:
            return self._cancelled()
        self._signal(signal.SIGTERM)

    def _escalate(self) -> None:
        if self._cancel_at is not None and not self.finished and time.monotonic() - self._cancel_at > KILL_GRACE_S:
            self._signal(getattr(signal, "SIGKILL", signal.SIGTERM))

    def _signal(self, sig) -> None:
        proc = self.proc
        if proc is None or proc.poll() is not None:
            return
        try:
            if os.name == "posix":
                os.killpg(proc.pid, sig)
            else:
                proc.kill()
        except (ProcessLookupError, PermissionError):
            pass

    def kill_now(self) -> None:
        """End at once (Blender quitting, the add-on going away): kill, wait, clean up."""
        if self.finished:
            return
        self._cancel_at = time.monotonic()
        proc = self.proc
        if proc is not None and proc.poll() is None:
            self._signal(getattr(signal, "SIGKILL", signal.SIGTERM))
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
        self._cancelled()

    def status_text(self) -> str:
        if self._cancel_at is not None and not self.finished:
            return "Cancelling…"
        if self.step == "pip":
            if self.pip.installing and self.pip.fraction < 1.0:  # pip is silent while it unpacks
                return f"{self.pip.text} ({time.monotonic() - self.pip.installing_since:.0f} s)"
            return self.pip.text
        return STEP_LABELS.get(self.step, self.step)


#: Installs whose step may still be running.
_ACTIVE: "set[BackendInstall]" = set()


def kill_all() -> None:
    for inst in list(_ACTIVE):
        inst.kill_now()
