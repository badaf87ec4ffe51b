"""Which way is up for the network: the grid axis SurfaceNet takes as its z.

Every training scene stands on a ground with +z up and is seen from above, so the network
has a strong sense of up: turning its frame on the Cycles validation scenes (z-up, like
every Blender scene) worsens the mean completeness from 2.4 to 3.5 voxels, and on a data
set whose up is another axis (the Middlebury temple's is −x) it fires whole-cube sheets
of constant z (docs/MODEL_CARD.md). So the network sees each cube in a frame whose +z is
the scene's up: a signed permutation of the grid's axes (exact: no resampling), chosen
from the cameras. Photos are nearly always taken upright, so the mean of the cameras' up
vectors (image −y) points up. The grid's +z is kept when the cameras disagree (a ring that
turns over the object), and when they all look down the z axis with their image tops along
a horizontal axis (a top-down capture in a z-up world, such as every Blender scene: its
camera ups say "north", not "up").

numpy and torch only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..job import UP_CHOICES

#: The mean camera up vector must be at least this long (1: all cameras agree) to be trusted.
MIN_UP_AGREEMENT = 0.3
#: Cameras whose mean viewing direction has a z component below −NADIR look down the z axis.
NADIR = 0.7

AXIS_NAMES = ("x", "y", "z")


@dataclass(frozen=True)
class NetworkFrame:
    """The network's axis i is the grid's axis perm[i] times sign[i]."""

    perm: tuple[int, int, int] = (0, 1, 2)
    sign: tuple[int, int, int] = (1, 1, 1)

    @property
    def identity(self) -> bool:
        return self.perm == (0, 1, 2) and self.sign == (1, 1, 1)

    @property
    def up(self) -> str:
        """The grid axis that is the network's +z, e.g. '-x'."""
        return ("-" if self.sign[2] < 0 else "+") + AXIS_NAMES[self.perm[2]]

    def matrix(self) -> np.ndarray:
        """(3, 3) M with network coordinates = M @ grid coordinates (a rotation)."""
        m = np.zeros((3, 3))
        for i in range(3):
            m[i, self.perm[i]] = self.sign[i]
        return m

    def to_network(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, s, s, s) grid-ordered cubes → the same cubes in the network's frame."""
        if self.identity:
            return x
        y = x.permute(0, 1, *(2 + p for p in self.perm))
        flips = [2 + i for i in range(3) if self.sign[i] < 0]
        return (y.flip(flips) if flips else y).contiguous()

    def from_network(self, y: torch.Tensor) -> torch.Tensor:
        """Inverse of to_network for the network's (B, C, s, s, s) output."""
        if self.identity:
            return y
        flips = [2 + i for i in range(3) if self.sign[i] < 0]
        y = y.flip(flips) if flips else y
        inv = np.argsort(self.perm)
        return y.permute(0, 1, *(2 + int(p) for p in inv))


def frame_for_up(up: np.ndarray) -> NetworkFrame:
    """The rotation among the 24 signed axis permutations whose network +z is the grid axis
    nearest to `up` (a vector in grid/world coordinates); x and y follow cyclically."""
    up = np.asarray(up, float)
    k = int(np.argmax(np.abs(up)))
    s = 1 if up[k] >= 0 else -1
    perm = ((k + 1) % 3, (k + 2) % 3, k)  # cyclic: a rotation when the signs multiply to +1
    return NetworkFrame(perm=perm, sign=(s, 1, s))


def camera_up(cameras) -> tuple[np.ndarray, float]:
    """The cameras' mean up vector (world), normalised, and its length before normalising
    (how much the cameras agree: 1 when all are rolled alike)."""
    ups = np.stack([-np.asarray(c.R, float)[1] for c in cameras])  # image −y in world coordinates
    m = ups.mean(0)
    n = float(np.linalg.norm(m))
    return (m / n if n > 0 else np.array([0.0, 0.0, 1.0])), n


def axis_vector(name: str) -> np.ndarray:
    """'+x', '-z', ... → the unit vector along that grid axis."""
    if name not in UP_CHOICES:
        raise ValueError(f"up must be auto or one of {', '.join(UP_CHOICES)}, got {name!r}")
    v = np.zeros(3)
    v["xyz".index(name[1])] = -1.0 if name[0] == "-" else 1.0
    return v


def choose_frame(cameras, up: str = "auto") -> NetworkFrame:
    """The network frame for a job: up is 'auto' (from the cameras, see the module's notes)
    or a grid axis ('+z', '-x', ...)."""
    if up != "auto":
        return frame_for_up(axis_vector(up))
    mean_up, agreement = camera_up(cameras)
    if agreement < MIN_UP_AGREEMENT:
        return NetworkFrame()
    frame = frame_for_up(mean_up)
    looking_down = np.mean([np.asarray(c.R, float)[2] for c in cameras], axis=0)[2] < -NADIR
    if frame.perm[2] != 2 and looking_down:
        return NetworkFrame()
    return frame


class InFrame(torch.nn.Module):
    """model run on its input turned into `frame`, its output turned back to the grid."""

    def __init__(self, model: torch.nn.Module, frame: NetworkFrame):
        super().__init__()
        self.model, self.frame = model, frame

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.frame.from_network(self.model(self.frame.to_network(x)))


def turn_world(job, up: str):
    """A copy of job in a world turned so that its +z points along the grid axis `up` (world
    points p become Q p: cameras R → R Qᵀ, the box's corners turned). Returns (job, Q). For
    checking that reconstructions follow the scene's up (tests/backend/test_network_frame.py)."""
    import copy

    Q = frame_for_up(axis_vector(up)).matrix().T  # the frame's inverse: +z onto `up`
    out = copy.deepcopy(job)
    for c in out.cameras:
        c.R = np.asarray(c.R, float) @ Q.T
    lo, hi = np.asarray(job.bbox[:3], float), np.asarray(job.bbox[3:], float)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) @ Q.T
    out.bbox = np.concatenate([corners.min(0), corners.max(0)])
    return out, Q
