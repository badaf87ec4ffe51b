"""Output files that never cost the user a file: checked before the run, written as one set.

`check_outputs` runs before any work starts. It refuses an output that is an input of the
run (the camera file, a photo, the weights, the .blend a batch run opened), a path that is
a symbolic link or a folder, an existing file that is not a regular file (a device, a
FIFO), an existing file that is not of the output's own kind (a PLY is only replaced by a
PLY, a cache by a cache, ...: so a typo can not replace a README or a photo), two outputs
on the same path, and a folder that cannot be created or written.

`write_set` writes every output of a run to a hidden temporary file beside it and then
renames them all, with SIGINT and SIGTERM held back during the renames (their handlers
replaced by a recorder, then called): either every
output is there or none is, and an interrupt before the renames removes the temporary
files. The standard library only (the CLI, the worker and Blender's batch script use it).
"""
from __future__ import annotations

import os
import signal
import tempfile
import threading

from ..errors import InputError

#: The first bytes of each kind of output an existing file must start with to be replaced.
KIND_MAGIC = {
    "ply": (b"ply",),
    "mesh": (b"ply",),
    "cache": (b"PK\x03\x04", b"PK\x05\x06"),  # .npz: a zip archive
    "report": (b"{",),
    "blend": (b"BLENDER", b"\x28\xb5\x2f\xfd", b"\x1f\x8b"),  # plain, zstd or gzip
}
KIND_NAMES = {"ply": "a PLY file", "mesh": "a PLY file", "cache": "a result cache (.npz)", "report": "a JSON report",
              "blend": "a .blend file"}
#: Signals held back while the renames run.
_HELD = (signal.SIGINT, signal.SIGTERM)


def _same_file(a: str, b: str) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.normcase(os.path.realpath(a)) == os.path.normcase(os.path.realpath(b))


def _nearest_existing(folder: str) -> str:
    while not os.path.exists(folder):
        parent = os.path.dirname(folder)
        if parent == folder:
            break
        folder = parent
    return folder


def check_output(path: str, kind: str, inputs=(), option: str | None = None) -> str:
    """The absolute path of one output, after the checks above; InputError naming the option
    (e.g. '--out') and the problem otherwise. Nothing is created."""
    name = option or kind
    path = os.path.abspath(os.path.expanduser(str(path)))
    if os.path.islink(path):
        raise InputError(f"{name} {path} is a symbolic link: give the real file's path (outputs are never "
                         "written through a link)")
    if os.path.isdir(path):
        raise InputError(f"{name} {path} is a folder: give a file name inside it")
    for inp in inputs:
        if inp and os.path.exists(inp) and _same_file(path, inp):
            raise InputError(f"{name} {path} is an input of this run: writing it would destroy it; choose "
                             "another output path")
    if os.path.exists(path):
        if not os.path.isfile(path):
            raise InputError(f"{name} {path} exists and is not a regular file (a device, FIFO or socket): "
                             "choose a file path")
        magic = KIND_MAGIC.get(kind)
        if magic and os.path.getsize(path) > 0:
            try:
                with open(path, "rb") as f:
                    head = f.read(8)
            except OSError as e:
                raise InputError(f"{name} {path} cannot be read: {e.strerror or e}") from None
            if not head.startswith(magic):
                raise InputError(f"{name} {path} exists and is not {KIND_NAMES[kind]}: it would be replaced; "
                                 "remove it first or choose another path")
    folder = os.path.dirname(path)
    base = _nearest_existing(folder)
    if not os.path.isdir(base):
        raise InputError(f"{name} {path}: {base} is a file, not a folder")
    problem = _write_problem(base)
    if problem:
        what = "folder" if base == folder else f"folder {folder} cannot be created: its parent"
        raise InputError(f"{name} {path}: the {what} {base} is not writable ({problem})")
    return path


def _write_problem(folder: str) -> str:
    """'' when a file can be created in folder, else why not. A real file is tried (and
    removed): os.access says yes to root on read-only mounts and in /proc."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".surfacenet-probe-", dir=folder)
    except OSError as e:
        return e.strerror or str(e)
    os.close(fd)
    os.remove(probe)
    return ""


def check_outputs(outputs: dict, inputs=(), options: dict | None = None) -> dict:
    """check_output for every (kind → path) of `outputs`, and no two on the same path; returns
    kind → absolute path. options maps a kind to the option that named it, for the messages."""
    options = options or {}
    inputs = [os.path.abspath(p) for p in inputs if p]
    paths = {k: check_output(p, k, inputs, options.get(k)) for k, p in outputs.items()}
    seen = {}
    for k, p in paths.items():
        key = os.path.normcase(p)
        if key in seen:
            raise InputError(f"{options.get(k, k)} and {options.get(seen[key], seen[key])} are the same file {p}: "
                             "each output needs its own path")
        seen[key] = k
    return paths


def temp_path(path: str) -> str:
    """The hidden temporary name an output is written under before the rename."""
    folder, base = os.path.split(path)
    return os.path.join(folder, f".{base}.partial-{os.getpid()}")


def write_set(paths: dict, writers: dict) -> dict:
    """Write every output: writers[kind](temp_path) writes one; then all are renamed into place
    at once. On any exception (an interrupt included) before the renames the temporary files
    are removed and nothing is written; the exception's `written` attribute lists what is in
    place (all of paths, when an interrupt held back during the renames arrives after them)."""
    temps = {}
    committed = False
    try:
        for k, p in paths.items():
            os.makedirs(os.path.dirname(p), exist_ok=True)
            temps[k] = temp_path(p)
            writers[k](temps[k])
        old, got = _hold_signals()
        try:
            for k, p in paths.items():
                os.replace(temps[k], p)
            committed = True
        finally:
            _release_signals(old, got)  # a held signal is handled here, after the renames
    except BaseException as e:
        if not committed:
            for t in temps.values():
                try:
                    os.remove(t)
                except OSError:
                    pass
        try:
            e.written = sorted(paths.values()) if committed else []
        except AttributeError:
            pass
        raise
    return dict(paths)


def _hold_signals():
    """Replace the SIGINT and SIGTERM handlers by a recorder (main thread only: Python runs
    every handler there). A signal mask would not do: with other threads running (torch's),
    the kernel hands a process's signal to a thread that does not block it."""
    old, got = {}, []
    if threading.current_thread() is threading.main_thread():
        for sig in _HELD:
            old[sig] = signal.signal(sig, lambda signum, frame: got.append(signum))
    return old, got


def _release_signals(old: dict, got: list) -> None:
    """Restore the handlers; then handle the first signal held back as it would have been."""
    for sig, handler in old.items():
        signal.signal(sig, handler)
    if got:
        handler = old.get(got[0])
        if callable(handler):
            handler(got[0], None)
        elif handler == signal.SIG_DFL:
            signal.raise_signal(got[0])


def describe_written(exc: BaseException) -> str:
    """'nothing was written' or 'the outputs were written: a, b' for an interrupt's message."""
    written = getattr(exc, "written", None)
    if written:
        return "every output was written before it stopped: " + ", ".join(written)
    return "nothing was written"
