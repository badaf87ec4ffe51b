"""The worker's event stream: one JSON object per line (see docs/ARCHITECTURE.md).

numpy-free and torch-free: the add-on parses these lines in Blender's Python.
"""
from __future__ import annotations

import json
import sys
import time


def encode(event: str, **fields) -> str:
    return json.dumps({"event": event, **fields}, separators=(",", ":"))


def decode(line: str) -> dict | None:
    """One stdout line → event dict, or None for a line that is not an event."""
    line = line.strip()
    if not line.startswith("{"):
        return None
    try:
        d = json.loads(line)
    except json.JSONDecodeError:
        return None
    return d if isinstance(d, dict) and "event" in d else None


class EventWriter:
    """Writes events to a stream, flushing each line so the reader sees it at once."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stdout

    def emit(self, event: str, **fields) -> None:
        self.stream.write(encode(event, **fields) + "\n")
        self.stream.flush()


class Progress:
    """Turns (stage, done, total) into progress events with an ETA, at most every
    `interval` seconds (and always for the last step) so the stream stays small."""

    def __init__(self, emit, interval: float = 0.25):
        self.emit = emit
        self.interval = interval
        self._stage = None
        self._start = 0.0
        self._last = 0.0

    def __call__(self, stage: str, done: int, total: int) -> None:
        now = time.monotonic()
        if stage != self._stage:
            self._stage, self._start, self._last = stage, now, 0.0
        if done < total and now - self._last < self.interval:
            return
        self._last = now
        elapsed = now - self._start
        eta = elapsed / done * (total - done) if done > 0 else None
        self.emit("progress", stage=stage, done=int(done), total=int(total), eta_s=None if eta is None else round(eta, 1))
