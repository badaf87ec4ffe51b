"""The visibility pass: run the job twice, the second run's pairs from the views that see the
first run's points.

The first run (on RunConfig.first_pass_nv pairs, by default 2 of the N_v) finds a surface; the
second takes the first's plan (cubes, learned pairs, rejection), gives every cube that holds
enough first-run points the pairs of the views that see them (visibility.py: the points
splatted into per-view depth maps), fused by the plain mean, and keeps the first run's
candidates for the other cubes instead of running them again; of the pairs it does run, those
the first run ran on the same cube come from the first run's store (pair_volumes.py), not
from the network. The result is the second
run's, with the first run's points and seconds in its report. Not on a shard: the second run
needs all of the first run's points.

What one run hands the next is a PassInputs (the coarse pass's occupied points travel the
same way); the runs themselves are pipeline.run_once.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .io.candidate_spool import CandidateSpool, row_bytes
from .errors import InputError
from .pair_volumes import PairVolumes
from .view_selection.visibility import visibility_pairs


@dataclass
class FirstPass:
    """What the second run of the visibility pass takes over from the first. The second run
    sets cache to None once it has copied what it keeps, so that the first run's candidates
    do not stay in memory beside its own."""

    cache: "object | None"
    """The first run's ResultCache."""
    plan: "object | None" = None
    """The first run's cube_plan.JobPlan."""


@dataclass
class PassInputs:
    """What an earlier pass hands a run (internal: set by the passes, never by the user)."""

    occupied_points: np.ndarray | None = None
    """(N, 3) points of a coarse pass: only the cubes near them are planned."""
    visible_points: np.ndarray | None = None
    """(N, 3) surface points of a first pass: every cube holding enough of them takes its
    pairs from the views that see them."""
    first_pass: FirstPass | None = None
    """The first pass's result, when visible_points came from a run of the same job: the
    cubes the visibility pass leaves alone keep its candidates instead of being run again."""
    pair_slots: int | None = None
    """Run the network on only the first pair_slots of each cube's N_v planned pairs (None:
    all); the cache then holds that many (the visibility pass's first run)."""
    pair_volumes: "PairVolumes | None" = None
    """The first run's network output per (cube, pair) (pair_volumes.py): the first run
    records into it, the second takes the pairs it holds from it instead of the network."""


class ReusedRows:
    """The first run's candidate rows of the cubes the second run keeps (reused: (C,) bool),
    handed to the spool in cube order as the second run's own cubes come."""

    def __init__(self, cache, reused: np.ndarray, nv: int):
        self.cache, self.reused, self.copied = cache, reused, 0
        rows = np.flatnonzero(reused[cache.voxel_cube])
        self.rows = rows[np.argsort(cache.voxel_cube[rows], kind="stable")]
        self.pad = nv - cache.n_pairs  # a first run with fewer pairs: empty slots after its own
        self.row_cube = cache.voxel_cube[self.rows]
        #: Bytes the first run's candidates hold in memory until release().
        self.held = row_bytes(nv) * len(cache.voxel_coords)

    def copy(self, spool: CandidateSpool, upto: int, cube_done: np.ndarray) -> None:
        """Spool the rows of the reused cubes below index upto not yet spooled."""
        lo = self.copied
        if upto <= lo:
            return
        a, b = np.searchsorted(self.row_cube, [lo, upto])
        if b > a:
            sel, c = self.rows[a:b], self.cache
            probs, rays = c.voxel_pair_probs[sel], c.voxel_rays[sel]
            if self.pad:
                probs = np.pad(probs, ((0, 0), (0, self.pad)))
                rays = np.pad(rays, ((0, 0), (0, 2 * self.pad)), constant_values=-1)
            spool.append(coords=c.voxel_coords[sel], cube=c.voxel_cube[sel], core=c.voxel_core[sel],
                         probs=probs, rays=rays, colors=c.voxel_colors[sel])
        cube_done[lo:upto] |= self.reused[lo:upto]
        self.copied = upto

    def release(self) -> None:
        self.cache = self.rows = self.row_cube = None
        self.held = 0


def pad_slots(pairs: np.ndarray, weights: np.ndarray, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """(C, k, 2) pairs and (C, k) weights of k ≤ nv slots → nv slots: the extra ones empty
    (view −1, weight 0), which fusion and ray pooling skip."""
    extra = nv - pairs.shape[1]
    if extra <= 0:
        return pairs, weights
    return (np.pad(pairs, ((0, 0), (0, extra), (0, 0)), constant_values=-1),
            np.pad(weights, ((0, 0), (0, extra))))


def visible_view_pairs(cameras, inputs: PassInputs, grid, origins, s: int, nv: int, rule, pairs, weights, log):
    """The second run's pairs and weights: the visible views' pairs for the cubes that hold
    first-run points, the first run's own for the cubes it keeps. Returns pairs, weights,
    repaired (C,) and reused (C,) (both bool)."""
    reused = np.zeros(len(origins), bool)
    first = inputs.first_pass.cache if inputs.first_pass is not None else None
    vp, vw, repaired, held_points = visibility_pairs(cameras, inputs.visible_points, grid, origins, s, nv, rule)
    pairs = np.where(repaired[:, None, None], vp, pairs)
    weights = np.where(repaired[:, None], vw, weights)
    # The cubes it leaves alone would be run again with the same pairs: they keep the first
    # run's candidates, pairs and (learned) weights. Same job, same plan, same cubes; the
    # check is for safety.
    if first is not None and np.array_equal(first.cube_origins, origins) and first.n_pairs <= nv:
        # A first run of fewer pairs leaves more ghosts in free space: its result is kept
        # only where it found no surface point, the other cubes run again with N_v pairs.
        reused = ~repaired if first.n_pairs == nv else ~repaired & (held_points == 0)
        fp, fw = pad_slots(first.cube_pairs, first.cube_pair_weights, nv)
        pairs = np.where(reused[:, None, None], fp, pairs)
        weights = np.where(reused[:, None], fw, weights)
    elif first is not None:
        log("visibility pass: the first run planned other cubes; running every cube again")
    return pairs, weights, repaired, reused


def reconstruct_two_pass(job, inputs: PassInputs | None, run_once, progress=None, log=None, cancel=None):
    """Run the job, then again with each cube's pairs chosen among the views that see the
    first run's points and fused by the plain mean (on DTU scan 9 the two runs do 1.13× the
    network work of one, docs/BENCHMARKS.md).
    run_once(job, inputs, progress, log, cancel) is one run of the pipeline
    (pipeline.run_once). The result (cache, points, report) is the second run's, with the
    first run's points and seconds under report["visibility_pass"] and the two runs' stages
    summed in report["seconds"]."""
    inputs = inputs or PassInputs()
    if job.config.shard[1] > 1:
        raise InputError("the visibility pass needs the whole first pass: it cannot run on a shard "
                         "(turn it off: --no-visibility-pass, job.visibility_pass = False)")
    log = log or (lambda m: None)
    progress = progress or (lambda *a: None)
    # Stages of the two runs get names of their own (pass1_network, pass2_network, ...), so
    # that a progress bar keyed by stage (surfacenet_addon/worker_client.STAGE_SPANS) moves through
    # both; the second run's extraction and writing keep theirs.
    first_nv = min(job.config.first_pass_nv or job.params.nv, job.params.nv)
    volumes = PairVolumes()
    first = run_once(job, dataclasses.replace(inputs, pair_slots=first_nv, pair_volumes=volumes),
                     lambda st, d, t: progress(f"pass1_{st}", d, t), log, cancel)
    points, first_secs = first.surface.points, first.report["seconds"]
    carried = FirstPass(cache=first.cache, plan=first.plan)
    del first  # the second run frees the cache once it has copied the cubes it reuses
    volumes.freeze()
    kept = len(volumes)
    log(f"visibility pass: {len(points):,} first-pass points choose the views")
    second = run_once(job.with_config(fusion="mean"),
                      dataclasses.replace(inputs, visible_points=points, first_pass=carried, pair_volumes=volumes),
                      lambda st, d, t: progress(st if st in ("extract", "write") else f"pass2_{st}", d, t),
                      log, cancel)
    rep = second.report
    second_secs = rep["seconds"]
    rep["visibility_pass"].update({"first_pass_nv": first_nv, "first_pass_points": int(len(points)),
                                   "pairs_kept": kept, "pairs_kept_full": volumes.full,
                                   "pairs_from_first_pass": volumes.hits,
                                   "first_pass_seconds": first_secs["total"],
                                   "second_pass_seconds": second_secs["total"],
                                   "first_pass_stages": dict(first_secs)})
    # The stages' seconds are the two runs' sums, so that the breakdown covers the whole job.
    rep["seconds"] = {k: round(first_secs.get(k, 0.0) + second_secs.get(k, 0.0), 3)
                      for k in dict.fromkeys([*first_secs, *second_secs])}
    return second
