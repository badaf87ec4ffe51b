"""Where job folders go when no cache folder is set, and clearing out the old ones.

Blender's own extension user folder is the first choice (operators/preferences.py); without
it, a folder of this user's: $XDG_CACHE_HOME/surfacenet, ~/.cache/surfacenet, or
<temp>/surfacenet-<uid>, never one temporary folder shared by every user. Job folders of
runs that never finished (no result cache) are removed after a day, finished ones after
FINISHED_MAX_AGE_DAYS of not being touched. Standard library only (Blender imports it).
"""
from __future__ import annotations

import os
import shutil
import tempfile
import time

#: Days a finished job folder (its result cache feeds the live sliders) is kept unused.
FINISHED_MAX_AGE_DAYS = 30
#: Days an unfinished one (a crash, a kill) is kept.
UNFINISHED_MAX_AGE_DAYS = 1
#: The file whose presence marks a finished job (Job.outputs' default cache name).
RESULT_FILE = "result.npz"


def user_cache_dir() -> str:
    """This user's cache folder for job folders (created)."""
    xdg = os.environ.get("XDG_CACHE_HOME")
    home = os.path.expanduser("~")
    candidates = [os.path.join(xdg, "surfacenet")] if xdg else []
    if home and home != "~" and os.name == "posix":
        candidates.append(os.path.join(home, ".cache", "surfacenet"))
    uid = os.getuid() if hasattr(os, "getuid") else os.environ.get("USERNAME", "user")
    candidates.append(os.path.join(tempfile.gettempdir(), f"surfacenet-{uid}"))
    for path in candidates:
        try:
            os.makedirs(path, mode=0o700, exist_ok=True)
        except OSError:
            continue
        if os.access(path, os.W_OK | os.X_OK):
            return path
    return tempfile.mkdtemp(prefix="surfacenet-")


def clean_old_jobs(folder: str, now: float | None = None) -> list[str]:
    """Remove the job folders (those holding a job.json) in folder that are old enough (see
    the module docstring); returns the removed paths. A job's age is its newest file's."""
    now = time.time() if now is None else now
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        if not entry.is_dir(follow_symlinks=False) or not os.path.isfile(os.path.join(entry.path, "job.json")):
            continue
        try:
            newest = max([entry.stat().st_mtime] + [f.stat().st_mtime for f in os.scandir(entry.path)])
        except OSError:
            continue
        finished = os.path.isfile(os.path.join(entry.path, RESULT_FILE))
        days = FINISHED_MAX_AGE_DAYS if finished else UNFINISHED_MAX_AGE_DAYS
        if now - newest > days * 86400:
            shutil.rmtree(entry.path, ignore_errors=True)
            removed.append(entry.path)
    return removed


_CLEANED: set = set()


def clean_old_jobs_once(folder: str) -> None:
    """clean_old_jobs, the first time a process asks for this folder."""
    key = os.path.abspath(folder)
    if key not in _CLEANED:
        _CLEANED.add(key)
        clean_old_jobs(key)
