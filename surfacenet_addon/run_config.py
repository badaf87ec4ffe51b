"""One run's settings, in one versioned dataclass: `RunConfig`.

The CLI (cli.py), the batch script (batch_reconstruct.py), the panel (operators/) and the
worker build and read it; `job.json` is its serialised form beside the cameras and the
volume (job.py). Each default and each help text is written here once: the CLI's argparse
options and the panel's properties take theirs from the fields' metadata.

`Params` is the extraction stage's part (τ, γ, β, N_v, sub-voxel points): the part that
changes without running the network again, which the result's sliders set.

Standard library only (Blender imports it).
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

from .errors import InputError

#: The version of job.json this code writes. Version 1 files (before the run's settings
#: beyond τ, γ, β, N_v and the passes could be carried) still load; missing fields take the
#: defaults below.
RUN_CONFIG_VERSION = 2
READABLE_VERSIONS = (1, 2)

#: Values of RunConfig.up besides "auto" (network_frame.py).
UP_CHOICES = ("+x", "-x", "+y", "-y", "+z", "-z")

#: β of "adaptive threshold on" (the CLI's and batch script's --adaptive, the panel's
#: Adaptive box): the paper's trade-off.
ADAPTIVE_BETA = 6.0


def setting(default, help: str, kind=None, choices=None, serialised: bool = True, factory=None,
            nullable: bool = False):
    """A field with its help text (the CLI's and panel's), its JSON kind (None defaults:
    given), its allowed values, whether job.json carries it, and whether null is a value
    there (always where the default is None)."""
    meta = {"help": help, "kind": kind or type(default), "choices": choices, "serialised": serialised,
            "nullable": nullable or default is None}
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class Params:
    """Post-processing parameters: all of them can change without re-running the network."""

    # τ, γ and the verification threshold were chosen together on 14 scenes of the dev half of
    # the suite at users' scale (docs/MODEL_CARD.md, "Verification"): F@1 voxel 0.581 there,
    # against 0.495 for τ 0.6, γ 0.6 without verification; verified, a lower τ proposes more and
    # the photos keep what they confirm.
    tau: float = setting(0.55, "probability threshold τ, in (0, 1)")
    """Probability threshold τ (used when beta is None)."""
    gamma: float = setting(0.6, "ray-pooling vote ratio γ, in [0, 1] (0: no thinning)")
    """Ray-pooling vote ratio γ in [0, 1]; 0 disables thinning."""
    beta: float | None = setting(None, "adaptive threshold trade-off β ≥ 0 (enables it)", kind=float)
    """Adaptive-threshold trade-off β; None means the constant threshold τ."""
    nv: int = setting(5, "view pairs per cube (≥ 1; more than the views allow is lowered to what exists)")
    """Number of view pairs fused per cube (N_v)."""
    adaptive_iterations: int = setting(8, "iterations of the adaptive threshold")
    """Iterations of the adaptive threshold."""
    subvoxel: bool = setting(True, "points at sub-voxel positions (the probability-weighted centre of each "
                                   "point's 3×3×3 neighbourhood); --no-subvoxel gives voxel centres")
    """Move each point to the probability-weighted centre of its 3×3×3 neighbourhood
    (subvoxel.py), and a verified one that moved to its refined position; False gives voxel
    centres, the paper's output."""
    verify_min: float = setting(0.5, "verification threshold in [-1, 1]: a point whose textured patch matches "
                                     "the photos worse than this (zero-mean NCC) is dropped; -1 keeps every point "
                                     "some view sees (a run without verification ignores it)")
    """Verification threshold (extraction/verified.py): where the run verified its candidates,
    a point that no view sees, or whose textured patch scores below this in the photos and did
    not move to a better depth, is not a point."""
    verify_share: float = setting(0.0, "verification's visibility share in [0, 1]: a point that fewer than this "
                                       "share of the views holding it in their frame see (hidden behind the "
                                       "reconstruction's own surface, or facing away) is dropped")
    """Where the run verified: the share of the views whose frame holds a point that must see it
    (extraction/verified.py); the network's thick shell and what lies inside closed objects are
    hidden from most of the views that frame them."""

    def validate(self) -> None:
        if not 0.0 < self.tau < 1.0:
            raise InputError(f"tau must lie in (0, 1), got {self.tau}")
        if not 0.0 <= self.gamma <= 1.0:
            raise InputError(f"gamma must lie in [0, 1], got {self.gamma}")
        if self.beta is not None and self.beta < 0:
            raise InputError(f"beta must be non-negative, got {self.beta}")
        if self.nv < 1:
            raise InputError(f"nv must be at least 1, got {self.nv}")
        if self.adaptive_iterations < 1:
            raise InputError(f"adaptive_iterations must be at least 1, got {self.adaptive_iterations}")
        if not -1.0 <= self.verify_min <= 1.0:
            raise InputError(f"verify_min must lie in [-1, 1], got {self.verify_min}")
        if not 0.0 <= self.verify_share <= 1.0:
            raise InputError(f"verify_share must lie in [0, 1], got {self.verify_share}")


@dataclass
class RunConfig:
    """What one reconstruction runs with, besides its cameras and volume (job.Job)."""

    version: int = RUN_CONFIG_VERSION
    """The format version (job.json's "version")."""
    params: Params = field(default_factory=Params)
    """τ, γ, β, N_v, sub-voxel: the extraction's settings (job.json: top-level fields)."""
    cube_size: int = setting(32, "edge of the cubes the network sees, in voxels (the shipped weights were "
                                 "trained on 32)", choices=(32, 64))
    """Edge of the cubes the network sees (s)."""
    device: str = setting("auto", "where the network runs: auto (a GPU if there is one), cpu, cuda, cuda:N or mps")
    """"auto", "cpu", "cuda", "cuda:N" or "mps"."""
    precision: str = setting("auto", "the network's number format (auto: the fastest exact one the device has; "
                                     "fp16: GPUs only)", choices=("auto", "fp32", "bf16", "fp16"))
    """auto | fp32 | bf16 | fp16 (runtime.py)."""
    threads: int | None = setting(None, "CPU threads for the network (≥ 1; default: all cores)", kind=int)
    """Torch intra-op threads (None: all cores)."""
    weights: str | None = setting(None, "weights file (default: the shipped weights)", kind=str)
    """SurfaceNet weights file; None: the shipped weights."""
    view_pair_weights: str | None = setting(None, "e, r and rejection weights (default: the shipped ones)", kind=str)
    """e, r and rejection weights; None: the shipped ones (absent: geometric, mean, no rejection)."""
    method: str = setting("surfacenet", "photo-consistency: the classical baseline, for comparisons",
                          choices=("surfacenet", "photo-consistency"))
    """surfacenet, or photo-consistency (the classical baseline, for comparisons)."""
    pairs: str = setting("learned", "view pairs per cube: learned r(θ, d, e_i, e_j) or the geometric rule",
                         choices=("learned", "geometric"))
    """learned (r(θ, d, e_i, e_j), paper sec. 4.1) or geometric (the view_pairs rule)."""
    fusion: str = setting("learned", "fuse the pairs with the learned weights or the plain mean",
                          choices=("learned", "mean"))
    """learned (the softmax weights of r) or mean (every chosen pair weighs 1)."""
    rejection: bool = setting(True, "skip the cubes the logistic model on the pair distances calls empty "
                                    "(--no-rejection: run the network on every cube)")
    """Early rejection (paper sec. 5)."""
    visibility_pass: bool = setting(True, "run twice: the second pass takes each cube's pairs from the views that "
                                          "see the first pass's points (more complete, 1.4–1.7× the time). On by "
                                          "default, off on a shard")
    """Run twice (visibility_pass.py); a sharded run must turn it off."""
    first_pass_nv: int | None = setting(2, "view pairs per cube in the visibility pass's first run (at most "
                                           "--nv); it only has to find the surface whose views the second run "
                                           "takes, so 2 costs no F on the validation suite and saves about a "
                                           "fifth of the time", kind=int, nullable=True)
    """Pairs per cube of the visibility pass's first run (None: N_v; always at most N_v). With
    fewer, the second run keeps the first run's result only where it found no surface. 2 was
    chosen on the suite's dev half (docs/MODEL_CARD.md, "Defaults chosen on the small suite's dev half")."""
    skip_empty: bool = setting(False, "run a coarse pass (2x voxels) first and the network only on the cubes near "
                                      "the surface it finds; never on a shard")
    """Coarse pass first (empty_space.py, pipeline.coarse_pass)."""
    backdrop_hull: bool = setting(True, "skip the cubes that the views with a dark, one-colour or transparent "
                                        "(alpha) backdrop show wholly on it (a silhouette test; other views carve "
                                        "nothing; --no-backdrop-hull: never)")
    """The silhouette test before the network (backdrop_hull.py)."""
    verify: bool = setting(True, "check every candidate in the photos at their resolution, move it to its "
                                 "photo-consistent depth where the evidence is strong and drop what no view "
                                 "sees (--no-verify: the paper's method alone)")
    """The verification stage after extraction (verification/stage.py)."""
    up: str = setting("auto", "the scene's up, the axis the network takes as its z (auto: from the cameras' up "
                              "vectors)", choices=("auto", *UP_CHOICES))
    """The scene's up for the network (network_frame.py)."""
    match_footprint: bool = setting(True, "shrink the photos whose voxels would span more pixels than the network "
                                          "was trained on (--full-resolution: never)")
    """footprint.py; False: always the full resolution."""
    shard: tuple = setting((0, 1), "compute only shard I of N (0-based); join the parts with 'merge'", kind=list)
    """(i, n): run only every n-th batch of cubes, starting at batch i (shards.merge_caches)."""
    cubes_per_batch: int = setting(4, "cubes whose colored voxel cubes are built together")
    """The network sees cubes_per_batch · N_v pairs at a time."""
    net_batch: int | None = setting(None, "pairs per network call (default: 8 at s = 32, 2 at s = 64)", kind=int)
    """Pairs per network call (None: 8 at s = 32, 2 at s = 64: the same speed, less memory)."""
    memory_budget: float | None = setting(None, "bytes the run may use (default: half the available memory)",
                                          kind=float)
    """Checked up front and after each batch (memory_budget.py)."""
    spool_dir: str | None = setting(None, "folder of the candidate spool's temporary files", kind=str)
    """None: the folder of the job's cache if it exists, else the system's temporary folder."""
    devices: list | None = setting(None, "devices to spread batches over", kind=list)
    """None: the device, or every local GPU when it says auto and there are several."""
    pair_rule: object = setting(None, "the geometric pair rule", kind=object, serialised=False)
    """A geometric.PairRule; None: the shipped rule. Not in job.json (a study's knob)."""
    coarse: object = setting(None, "how the coarse pass runs", kind=object, serialised=False)
    """An empty_space.CoarsePass; None: its defaults. Not in job.json (a study's knob)."""

    def validate(self) -> None:
        """InputError naming the first setting out of range."""
        self.params.validate()
        for f in _settings(RunConfig):
            choices, v = f.metadata["choices"], getattr(self, f.name)
            if choices and v not in choices and f.name != "cube_size":
                raise InputError(f"{f.name} must be one of {', '.join(map(str, choices))}, got {v!r}")
        if self.cube_size < 4 or self.cube_size % 4:
            raise InputError(f"cube size must be a multiple of 4, got {self.cube_size}")
        for name in ("threads", "first_pass_nv", "cubes_per_batch", "net_batch"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise InputError(f"{name} must be at least 1, got {v}")
        i, n = self.shard
        if not (n >= 1 and 0 <= i < n):
            raise InputError(f"shard must be I/N with 0 <= I < N, got {i}/{n}")

    def replaced(self, **changes) -> "RunConfig":
        """A copy with changes (its Params a copy too, so that the two never share one)."""
        changes.setdefault("params", dataclasses.replace(self.params))
        return dataclasses.replace(self, **changes)

    def to_json(self) -> dict:
        """The flat dict job.json holds (params' fields at the top level)."""
        d = {"version": RUN_CONFIG_VERSION}
        for f in _settings(Params):
            d[f.name] = getattr(self.params, f.name)
        for f in _settings(RunConfig):
            v = getattr(self, f.name)
            d[f.name] = list(v) if isinstance(v, tuple) else v
        return d


def _settings(cls) -> list:
    return [f for f in dataclasses.fields(cls) if f.metadata.get("serialised")]


#: The keys job.json may hold for the run's settings.
CONFIG_KEYS = ("version", *(f.name for f in _settings(Params)), *(f.name for f in _settings(RunConfig)))

_TYPE_NAMES = {bool: "true or false", int: "an integer", float: "a number", str: "a string", list: "a list",
               dict: "an object"}


def json_field(d: dict, key: str, kind, default=None, nullable: bool = False, where: str = "job file field"):
    """d[key] (default when absent) checked to be of `kind`; InputError naming the field
    otherwise, so that a hand-edited job is a bad job, not an internal error."""
    v = d.get(key, default)
    if v is None and (nullable or default is None):
        return v
    number = isinstance(v, (int, float)) and not isinstance(v, bool) and v == v and abs(v) != float("inf")
    if kind is float:
        ok = number
    elif kind is int:
        ok = number and float(v) == int(v)
    else:
        ok = isinstance(v, kind)
    if not ok:
        raise InputError(f"{where} {key!r} must be {_TYPE_NAMES[kind]}"
                         f"{' or null' if nullable else ''}, got {json.dumps(v)[:80]}")
    return kind(v) if kind in (int, float) else v


def config_from_json(d: dict) -> RunConfig:
    """The RunConfig of a job.json dict (its other keys are the job's: job.job_from_json).
    Absent fields take the defaults; a field of the wrong type or out of range is an
    InputError that names it."""
    if d.get("version") not in READABLE_VERSIONS:
        raise InputError(f"job file version {d.get('version')!r} is not supported (expected "
                         f"{' or '.join(map(str, READABLE_VERSIONS))})")

    def read(cls, obj_defaults) -> dict:
        out = {}
        for f in _settings(cls):
            default = getattr(obj_defaults, f.name)
            if f.name not in d:  # a field an older file does not have: the default
                out[f.name] = default
                continue
            nullable = f.metadata["nullable"]
            kind = f.metadata["kind"]
            v = json_field(d, f.name, kind, default, nullable=nullable)
            if f.metadata["choices"] and v not in f.metadata["choices"] and v is not None and f.name != "cube_size":
                raise InputError(f"job file field {f.name!r} must be one of "
                                 f"{', '.join(map(str, f.metadata['choices']))}, got {json.dumps(v)[:80]}")
            out[f.name] = v
        return out

    params = Params(**read(Params, Params()))
    rest = read(RunConfig, RunConfig())
    shard = rest["shard"]
    if not (isinstance(shard, (list, tuple)) and len(shard) == 2 and all(
            isinstance(x, int) and not isinstance(x, bool) for x in shard)):
        raise InputError(f"job file field 'shard' must be a list of two integers [i, n], got {json.dumps(shard)[:80]}")
    rest["shard"] = tuple(shard)
    if rest["devices"] is not None and not all(isinstance(x, str) for x in rest["devices"]):
        raise InputError("job file field 'devices' must be a list of device names")
    config = RunConfig(params=params, **rest)
    try:
        config.validate()
    except InputError as e:
        raise InputError(f"job file: {e}") from None
    return config


def default_of(name: str):
    """The default of a RunConfig or Params field (the CLI's and the panel's)."""
    for obj in (RunConfig(), Params()):
        if name in {f.name for f in dataclasses.fields(obj)}:
            return getattr(obj, name)
    raise KeyError(name)


def help_of(name: str) -> str:
    """The help text of a RunConfig or Params field (the CLI's)."""
    return _field_of(name).metadata["help"]


def _field_of(name: str):
    for cls in (RunConfig, Params):
        for f in dataclasses.fields(cls):
            if f.name == name:
                return f
    raise KeyError(name)


def argparse_kwargs(name: str, **overrides) -> dict:
    """add_argument's default, help (escaped for argparse's % formatting) and choices for
    the field `name`; overrides win."""
    f = _field_of(name)
    kw = {"default": default_of(name), "help": f.metadata["help"].replace("%", "%%")}
    if f.metadata["choices"]:
        kw["choices"] = f.metadata["choices"]
    kw.update(overrides)
    return kw
