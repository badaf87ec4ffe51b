"""The network's output for each (cube, view pair) of the visibility pass's first run, kept so
that the second run does not run the network again on a pair it has already run.

The second run gives the cubes that hold enough first-run points new pairs (the views that
see those points), seldom ones the first run ran; but the cubes it runs again with their
planned pairs start with the first run's pairs (on DTU scan 9 that made 1,378 of the second
run's 6,655 pair evaluations, docs/BENCHMARKS.md). The network's output for a (cube, pair)
depends on nothing else (the same photos, weights and frame in both runs; the second run
fuses by the plain mean, so the first run's weights do not enter), so the second run takes
it from here. Stored as float16, the precision in which the cache keeps every pair's
probability anyway.

Memory: one s³ float16 volume per pair (64 KiB at s = 32); recording stops at `limit` bytes,
after which the first run's further pairs are simply not kept.
"""
from __future__ import annotations

import threading

import numpy as np
import torch


class PairVolumes:
    """{(cube origin, view pair): (s, s, s) float16 probabilities}; records while `recording`,
    is only read after freeze()."""

    def __init__(self, limit: float = float("inf")):
        self.limit = limit
        self.recording = True
        self.nbytes = 0
        self.full = False
        """True once a volume was not kept because of the limit."""
        self.hits = 0
        """Pairs of the second run taken from here instead of the network."""
        self._vols: dict[tuple, torch.Tensor] = {}
        self._lock = threading.Lock()  # the network loop's workers run in threads

    @staticmethod
    def _key(origin, pair) -> tuple:
        return (int(origin[0]), int(origin[1]), int(origin[2]), int(pair[0]), int(pair[1]))

    def __len__(self) -> int:
        return len(self._vols)

    def known(self, origin, pairs: np.ndarray) -> dict[int, torch.Tensor]:
        """{slot k: probabilities} of the cube's pairs (P, 2) that were kept (none while recording)."""
        if self.recording or not self._vols:
            return {}
        out = {}
        with self._lock:
            for k, pair in enumerate(pairs):
                if pair[0] >= 0:
                    vol = self._vols.get(self._key(origin, pair))
                    if vol is not None:
                        out[k] = vol
            self.hits += len(out)
        return out

    def offer(self, origin, pairs: np.ndarray, probs: torch.Tensor) -> None:
        """Keep the cube's slots' probabilities probs (P, s, s, s) while recording and within the limit."""
        if not self.recording:
            return
        with self._lock:
            for k, pair in enumerate(pairs):
                if pair[0] < 0:
                    continue
                key = self._key(origin, pair)
                if key in self._vols:
                    continue
                size = probs[k].numel() * 2
                if self.nbytes + size > self.limit:
                    self.full = True
                    return
                self._vols[key] = probs[k].to(torch.float16).clone()
                self.nbytes += size

    def freeze(self) -> None:
        """Stop recording: from now on known() answers."""
        self.recording = False

    def release(self) -> None:
        with self._lock:
            self._vols.clear()
            self.nbytes = 0
