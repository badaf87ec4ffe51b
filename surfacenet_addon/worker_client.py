"""One run of the backend worker in a subprocess, and its events (pure Python, no bpy).

`python -m surfacenet_addon.worker JOB_DIR` prints one JSON event per line (see
docs/ARCHITECTURE.md). A thread reads them into a queue so Blender's UI never waits on the
pipe; the modal operator polls the queue from a timer, batch mode blocks on it. The worker
runs in its own process group so that cancelling ends it and any children it started;
since a signal to this process does not reach it there, `wait` turns a SIGTERM into the
KeyboardInterrupt a Ctrl+C gives (callers cancel the run on it), and a worker killed
unfinished has its job folder removed. The worker itself stops when this process goes away.
"""
from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

from .run_estimate import format_seconds

#: Folder holding surfacenet_addon/ (the extension's root).
ADDON_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: Seconds the worker gets to stop after JOB_DIR/cancel appears, before SIGTERM.
CANCEL_GRACE_S = 5.0
#: Seconds after SIGTERM before SIGKILL.
KILL_GRACE_S = 3.0
#: Share of the progress bar each stage fills, in order.
STAGE_SPANS = {"load": (0.0, 0.05), "select": (0.05, 0.12), "network": (0.12, 0.80),
               "extract": (0.80, 0.84), "verify": (0.84, 0.98), "write": (0.98, 1.0),
               # with the visibility pass (two runs, pipeline.reconstruct_two_pass): the first
               # takes about 62–65 % of the time (DTU, dino, temple; the second runs only the
               # cubes holding first-run points, with the first run's plan)
               "pass1_load": (0.0, 0.02), "pass1_select": (0.02, 0.07), "pass1_network": (0.07, 0.59),
               "pass1_extract": (0.59, 0.63), "pass2_load": (0.63, 0.64), "pass2_select": (0.64, 0.66),
               "pass2_network": (0.66, 0.80)}
STAGE_LABELS = {"load": "Loading images", "select": "Choosing view pairs", "network": "Running SurfaceNet",
                "extract": "Extracting points", "verify": "Checking points in the photos",
                "write": "Writing results", "pass1_load": "Loading images", "pass1_select": "Choosing view pairs",
                "pass1_network": "Running SurfaceNet (first pass)", "pass1_extract": "Extracting first-pass points",
                "pass2_load": "Loading images again",
                "pass2_select": "Choosing views that see the surface",
                "pass2_network": "Running SurfaceNet (visibility pass)"}
#: Exit codes of the worker protocol.
EXIT_OK, EXIT_INTERNAL, EXIT_USER, EXIT_CANCELLED = 0, 1, 2, 3


@dataclass
class Outcome:
    """How a finished run ended."""

    status: str
    """'done', 'error' or 'cancelled'."""
    message: str = ""
    """For 'error': a readable message for the user."""
    done: dict = field(default_factory=dict)
    """For 'done': the worker's done event (ply, cache, report, points)."""
    warnings: list = field(default_factory=list)
    """Warnings the worker reported."""


def backend_env(root: str = ADDON_ROOT) -> dict:
    """Environment for the backend: surfacenet_addon importable, unbuffered output, and
    nothing of Blender's own Python leaking in."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONHOME", "PYTHONPATH", "PYTHONSTARTUP")}
    env["PYTHONPATH"] = root
    env["PYTHONUNBUFFERED"] = "1"
    return env


class WorkerRun:
    """A worker process for one job folder and the events it printed so far."""

    def __init__(self, backend_python: str, job_dir: str, root: str = ADDON_ROOT, module: str = "surfacenet_addon.worker",
                 args: list | None = None):
        self.backend_python = backend_python
        self.job_dir = job_dir
        self.root = root
        self.cmd = [backend_python, "-m", module, job_dir] if args is None else [backend_python, *args]
        self.proc: subprocess.Popen | None = None
        self.events: "queue.Queue[dict]" = queue.Queue()
        self.returncode: int | None = None
        self.stage = "load"
        self.done_count = 0
        self.total = 0
        self.eta_s: float | None = None
        self.fraction = 0.0
        self.last_log = ""
        self.warnings: list[str] = []
        self.error: dict | None = None
        self.done_event: dict | None = None
        self.cancelled_event = False
        self.cancel_requested_at: float | None = None
        self.terminated_at: float | None = None
        self.log_path = os.path.join(job_dir, "worker.log")
        self._thread: threading.Thread | None = None
        self._log = None

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> None:
        self._log = open(self.log_path, "wb")
        kwargs = {}
        if os.name == "posix":
            kwargs["start_new_session"] = True
        else:
            kwargs["creationflags"] = subprocess.CREATE_NEW_PROCESS_GROUP  # type: ignore[attr-defined]
        try:
            self.proc = subprocess.Popen(
                self.cmd, cwd=self.root, env=backend_env(self.root), stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE, stderr=self._log, **kwargs,
            )
        except OSError as e:
            self._log.close()
            raise OSError(f"cannot start the backend Python {self.backend_python}: {e.strerror or e}") from None
        self._thread = threading.Thread(target=self._read, name="surfacenet-worker-reader", daemon=True)
        self._thread.start()
        _ACTIVE.add(self)

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for raw in self.proc.stdout:
            line = raw.decode("utf-8", "replace").strip()
            if not line:
                continue
            try:
                ev = json.loads(line)
                if not isinstance(ev, dict) or "event" not in ev:
                    raise ValueError
            except ValueError:
                ev = {"event": "log", "message": line}
            self.events.put(ev)
        rc = self.proc.wait()
        self.events.put({"event": "_exit", "code": rc})

    @property
    def finished(self) -> bool:
        return self.returncode is not None

    def poll(self) -> list[dict]:
        """Handle the events that arrived, without waiting; returns them."""
        out = []
        while True:
            try:
                ev = self.events.get_nowait()
            except queue.Empty:
                break
            self._handle(ev)
            out.append(ev)
        self._escalate()
        return out

    def wait_event(self, timeout: float = 0.5) -> dict | None:
        """Block up to timeout for one event (batch mode's loop); None on timeout."""
        try:
            ev = self.events.get(timeout=timeout)
        except queue.Empty:
            self._escalate()
            return None
        self._handle(ev)
        self._escalate()
        return ev

    def wait(self, on_event=None, poll_s: float = 0.5) -> "Outcome":
        """Block until the worker ends; on_event(run, ev) sees every event. A SIGTERM to this
        process meanwhile raises KeyboardInterrupt, as Ctrl+C does (kill, timeout and job
        schedulers send SIGTERM): the caller cancels the run on it, as on Ctrl+C."""
        with _sigterm_as_interrupt():
            while not self.finished:
                ev = self.wait_event(poll_s)
                if ev is not None and on_event is not None:
                    on_event(self, ev)
        return self.outcome()

    def _handle(self, ev: dict) -> None:
        kind = ev.get("event")
        if kind == "progress":
            self.stage = str(ev.get("stage", self.stage))
            self.done_count = int(ev.get("done", 0) or 0)
            self.total = int(ev.get("total", 0) or 0)
            eta = ev.get("eta_s")
            self.eta_s = None if eta is None else float(eta)
            lo, hi = STAGE_SPANS.get(self.stage, (self.fraction, self.fraction))
            part = self.done_count / self.total if self.total > 0 else 0.0
            self.fraction = max(self.fraction, lo + (hi - lo) * min(1.0, part))
        elif kind == "log":
            self.last_log = str(ev.get("message", ""))
        elif kind == "warning":
            self.warnings.append(str(ev.get("message", "")))
        elif kind == "error":
            self.error = ev
        elif kind == "done":
            self.done_event = ev
            self.fraction = 1.0
        elif kind == "cancelled":
            self.cancelled_event = True
        elif kind == "_exit":
            self.returncode = int(ev["code"])
            _ACTIVE.discard(self)
            if self._log is not None:
                self._log.close()

    # ---------------------------------------------------------------- cancel
    def cancel(self) -> None:
        """Ask the worker to stop: JOB_DIR/cancel now, SIGTERM after CANCEL_GRACE_S, SIGKILL
        KILL_GRACE_S later (poll/wait_event do the escalation)."""
        if self.finished or self.cancel_requested_at is not None:
            return
        self.cancel_requested_at = time.monotonic()
        try:
            with open(os.path.join(self.job_dir, "cancel"), "w") as f:
                f.write("cancel\n")
        except OSError:
            self._signal(signal.SIGTERM)
            self.terminated_at = time.monotonic()

    def _escalate(self) -> None:
        if self.finished or self.cancel_requested_at is None:
            return
        now = time.monotonic()
        if self.terminated_at is None and now - self.cancel_requested_at > CANCEL_GRACE_S:
            self._signal(signal.SIGTERM)
            self.terminated_at = now
        elif self.terminated_at is not None and now - self.terminated_at > KILL_GRACE_S:
            self._signal(signal.SIGKILL if hasattr(signal, "SIGKILL") else signal.SIGTERM)

    def _signal(self, sig) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        try:
            if os.name == "posix":
                os.killpg(self.proc.pid, sig)
            elif sig == signal.SIGTERM:
                self.proc.terminate()
            else:
                self.proc.kill()
        except (ProcessLookupError, PermissionError):
            pass

    def kill_now(self) -> None:
        """End the worker and its children at once (Blender quitting, add-on disabled, a second
        interrupt); the job folder of a run killed unfinished holds nothing of use: removed."""
        if self.proc is not None and self.proc.poll() is None:
            self._signal(signal.SIGKILL if hasattr(signal, "SIGKILL") else signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
            else:
                if self._log is not None:
                    self._log.close()
                shutil.rmtree(self.job_dir, ignore_errors=True)
        _ACTIVE.discard(self)

    # ---------------------------------------------------------------- result
    def status_text(self) -> str:
        """'Running SurfaceNet: 12/40 cubes, about 2 min left' for the panel."""
        if self.cancel_requested_at is not None and not self.finished:
            return "Cancelling…"
        label = STAGE_LABELS.get(self.stage, self.stage.capitalize())
        text = label
        if self.total:
            text += f" {self.done_count}/{self.total}"
        if self.eta_s is not None and self.eta_s > 0:
            text += f", {format_seconds(self.eta_s)} left"
        return text

    def log_tail(self, n: int = 6) -> str:
        """The last n lines of the worker's stderr."""
        try:
            with open(self.log_path, "rb") as f:
                f.seek(0, 2)
                size = f.tell()
                f.seek(max(0, size - 8192))
                lines = f.read().decode("utf-8", "replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-n:])

    def outcome(self) -> Outcome:
        """How the run ended (only once finished)."""
        rc = self.returncode
        if self.cancelled_event or (self.cancel_requested_at is not None and self.done_event is None):
            return Outcome("cancelled", "Cancelled", warnings=list(self.warnings))
        if rc == EXIT_OK and self.done_event is not None:
            return Outcome("done", done=self.done_event, warnings=list(self.warnings))
        if self.error is not None:
            msg = str(self.error.get("message", "")).strip() or "the backend reported an error"
            if self.error.get("kind") == "internal" or rc == EXIT_INTERNAL:
                msg = f"Backend error: {msg} (details in {self.log_path})"
            return Outcome("error", msg, warnings=list(self.warnings))
        return Outcome("error", self._crash_message(rc), warnings=list(self.warnings))

    def _crash_message(self, rc: int | None) -> str:
        tail = self.log_tail()
        missing = _missing_module(tail)
        if missing:
            return (f"The backend Python {self.backend_python} has no module '{missing}'. "
                    "Set a Python with torch, numpy and opencv in the SurfaceNet preferences (Check Backend)")
        if rc is not None and rc < 0:
            try:
                name = signal.Signals(-rc).name
            except ValueError:
                name = f"signal {-rc}"
            how = f"was killed ({name})"
            if -rc == getattr(signal, "SIGKILL", 9):
                how += ", perhaps for lack of memory; try a larger voxel size"
        elif rc == EXIT_OK:
            how = "stopped without a result"
        else:
            how = f"crashed (exit code {rc})"
        msg = f"The backend {how}."
        if tail:
            msg += " Last output: " + tail.splitlines()[-1][:300]
        return msg + f" Log: {self.log_path}"


class _sigterm_as_interrupt:
    """While active (main thread only), SIGTERM raises KeyboardInterrupt."""

    def __enter__(self):
        self.old = None
        if threading.current_thread() is threading.main_thread():
            def on_term(signum, frame):
                raise KeyboardInterrupt

            try:
                self.old = signal.signal(signal.SIGTERM, on_term)
            except (ValueError, OSError):
                self.old = None
        return self

    def __exit__(self, *exc):
        if self.old is not None:
            signal.signal(signal.SIGTERM, self.old)
        return False


def _missing_module(text: str) -> str | None:
    marker = "No module named '"
    i = text.rfind(marker)
    if i < 0:
        return None
    j = text.find("'", i + len(marker))
    return text[i + len(marker): j].split(".")[0] if j > 0 else None


#: Runs whose process may still be alive; Blender quitting or the add-on going away ends them.
_ACTIVE: "set[WorkerRun]" = set()


def kill_all() -> None:
    """End every worker this Blender started that is still running."""
    for run in list(_ACTIVE):
        run.kill_now()


def check_backend(python: str, root: str = ADDON_ROOT, timeout: float = 120.0) -> dict:
    """Ask a Python interpreter what the backend needs: returns
    {"ok": bool, "python": version, "modules": {name: version or None}, "cuda": bool|None,
     "message": readable summary, "fix": what to do}."""
    modules = ("torch", "numpy", "cv2")
    if not python:
        return {"ok": False, "python": None, "modules": {}, "cuda": None,
                "message": "No backend Python is set", "fix": "Set the backend Python in the SurfaceNet preferences"}
    if not (os.path.isfile(python) and os.access(python, os.X_OK)):
        return {"ok": False, "python": None, "modules": {}, "cuda": None,
                "message": f"Backend Python not found: {python}",
                "fix": "Point the SurfaceNet preferences at a Python 3.10+ interpreter with torch"}
    script = (
        "import importlib, json, sys\n"
        "out = {'python': sys.version.split()[0], 'modules': {}, 'cuda': None, 'errors': {}}\n"
        f"for m in {modules!r}:\n"
        "    try:\n"
        "        mod = importlib.import_module(m)\n"
        "        out['modules'][m] = getattr(mod, '__version__', '?')\n"
        "    except Exception as e:\n"
        "        out['modules'][m] = None\n"
        "        out['errors'][m] = f'{type(e).__name__}: {e}'\n"
        "if out['modules'].get('torch'):\n"
        "    import torch\n"
        "    out['cuda'] = bool(torch.cuda.is_available())\n"
        "try:\n"
        "    importlib.import_module('surfacenet_addon')\n"
        "    out['surfacenet'] = True\n"
        "except Exception as e:\n"
        "    out['surfacenet'] = False\n"
        "print(json.dumps(out))\n"
    )
    try:
        p = subprocess.run([python, "-c", script], cwd=root, env=backend_env(root), capture_output=True,
                           timeout=timeout, stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired) as e:
        return {"ok": False, "python": None, "modules": {}, "cuda": None,
                "message": f"Cannot run the backend Python {python}: {e}",
                "fix": "Point the SurfaceNet preferences at a working Python interpreter"}
    try:
        info = json.loads(p.stdout.decode().strip().splitlines()[-1])
    except (ValueError, IndexError):
        return {"ok": False, "python": None, "modules": {}, "cuda": None,
                "message": f"The backend Python {python} failed: {p.stderr.decode(errors='replace').strip()[-300:]}",
                "fix": "Point the SurfaceNet preferences at a working Python interpreter"}
    missing = [m for m in modules if not info["modules"].get(m)]
    pip_names = {"torch": "torch", "numpy": "numpy", "cv2": "opencv-python-headless"}
    info["ok"] = not missing
    if missing:
        info["message"] = f"Backend Python {info['python']} is missing: " + ", ".join(
            f"{m} ({info['errors'].get(m, 'not installed')})" for m in missing)
        info["fix"] = f"Install them with: {python} -m pip install " + " ".join(pip_names[m] for m in missing)
    else:
        vers = ", ".join(f"{m} {info['modules'][m]}" for m in modules)
        info["message"] = f"Backend OK: Python {info['python']}, {vers}, CUDA {'yes' if info['cuda'] else 'no'}"
        info["fix"] = ""
    return info


def quick_missing_modules(python: str, root: str = ADDON_ROOT, timeout: float = 30.0) -> list[str] | None:
    """Modules among torch, numpy, cv2 the interpreter cannot find (find_spec, no import);
    None when the interpreter does not run."""
    script = ("import importlib.util as u\n"
              "print(','.join(m for m in ('torch', 'numpy', 'cv2') if u.find_spec(m) is None))\n")
    try:
        p = subprocess.run([python, "-c", script], cwd=root, env=backend_env(root), capture_output=True,
                           timeout=timeout, stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if p.returncode != 0:
        return None
    out = p.stdout.decode().strip()
    return [m for m in out.split(",") if m]


def default_backend_python(root: str = ADDON_ROOT) -> str:
    """The development venv next to the add-on if there is one, else '' (must be set)."""
    for rel in (".venv-backend/bin/python", ".venv-backend/Scripts/python.exe"):
        p = os.path.join(root, rel)
        if os.path.isfile(p):
            return p
    return ""
