"""Where the validation suite's cameras stand: the rigs users shoot, as unit-ish directions
from the volume's centre (numpy only, so the backend tests can check them).

Every function returns (n, 3) vectors from the look-at point towards the cameras; a vector
longer than 1 puts its camera that much farther than the scene's distance (a handheld path
is not a perfect circle).
"""
from __future__ import annotations

import math

import numpy as np


def _unit(az, el) -> np.ndarray:
    az, el = np.asarray(az, float), np.asarray(el, float)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)


def ring_directions(n: int, elevations_deg, rng) -> np.ndarray:
    """(n, 3) directions on rings of constant elevation (views split evenly over the rings,
    each ring offset by a fraction of a step): a turntable or a walk round at one height."""
    az0 = rng.uniform(0, 2 * math.pi)
    per = [n // len(elevations_deg) + (i < n % len(elevations_deg)) for i in range(len(elevations_deg))]
    az, el = [], []
    for r, (e, count) in enumerate(zip(elevations_deg, per)):
        for i in range(count):
            az.append(az0 + 2 * math.pi * (i + r / len(elevations_deg)) / count)
            el.append(math.radians(e))
    return _unit(az, el)


def arc_directions(n: int, rows_deg, azimuth_span_deg: float, facing_deg: float) -> np.ndarray:
    """(n, 3) directions on rows of constant elevation (rows_deg), each spread evenly over
    azimuth_span_deg centred on facing_deg: a front-only arc or DTU-like arcs."""
    per = [n // len(rows_deg) + (i < n % len(rows_deg)) for i in range(len(rows_deg))]
    az, el = [], []
    for e, count in zip(rows_deg, per):
        for a in np.linspace(-azimuth_span_deg / 2, azimuth_span_deg / 2, count):
            az.append(math.radians(facing_deg + a))
            el.append(math.radians(e))
    return _unit(az, el)


def hemisphere_directions(n: int, rng, elevation_deg=(10.0, 75.0)) -> np.ndarray:
    """(n, 3) directions on a Fibonacci spiral between the two elevations."""
    az0 = rng.uniform(0, 2 * math.pi)
    i = np.arange(n) + 0.5
    s_lo, s_hi = (math.sin(math.radians(e)) for e in elevation_deg)
    el = np.arcsin(s_lo + (s_hi - s_lo) * i / n)
    return _unit(az0 + i * math.pi * (3 - math.sqrt(5)), el)


def handheld_directions(n: int, rng, span_deg=(220.0, 330.0), elevation_deg=(10.0, 50.0),
                        distance_jitter: float = 0.12) -> np.ndarray:
    """(n, 3) vectors along a handheld-like path: a walk round the scene over a span of
    azimuths drawn in span_deg, with uneven steps, the height wandering within elevation_deg
    and the distance by up to ±distance_jitter (smoothly, as a person walks)."""
    span = math.radians(rng.uniform(*span_deg))
    steps = rng.uniform(0.4, 1.6, size=n)
    az = rng.uniform(0, 2 * math.pi) + span * np.concatenate([[0.0], np.cumsum(steps[:-1])]) / steps[:-1].sum()
    lo, hi = elevation_deg
    walk = np.cumsum(rng.normal(scale=0.25, size=n))  # a random walk, then fitted into the band
    walk = (walk - walk.min()) / max(1e-9, float(np.ptp(walk)))
    el = np.radians(lo + (hi - lo) * (0.15 + 0.7 * walk) + rng.normal(scale=2.0, size=n))
    phase = rng.uniform(0, 2 * math.pi)
    dist = 1 + distance_jitter * np.sin(np.linspace(0, rng.uniform(2, 5) * math.pi, n) + phase)
    return _unit(az, el) * dist[:, None]


def corner_arc_positions(n: int, rng, radius=(2.6, 3.2), height=(1.2, 1.7), azimuth_deg=(15.0, 75.0)):
    """(positions (n, 3), targets (n, 3)) of views from inside a room towards its corner at the
    origin (walls on x = 0 and y = 0, floor on z = 0): an arc round the corner at about
    `radius`, a person's eye height, each view aimed at a point of the corner's walls or floor
    (a sweep across the room, not one fixed look-at point)."""
    a = np.radians(np.linspace(*azimuth_deg, n) + rng.normal(scale=2.0, size=n))
    r = rng.uniform(*radius) * (1 + 0.05 * rng.normal(size=n))
    h = rng.uniform(*height) + 0.08 * rng.normal(size=n)
    pos = np.stack([r * np.cos(a), r * np.sin(a), h], axis=1)
    targets = np.stack([rng.uniform(0.2, 1.3, n), rng.uniform(0.2, 1.3, n), rng.uniform(0.3, 1.1, n)], axis=1)
    return pos, targets
