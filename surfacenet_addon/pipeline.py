"""One reconstruction, from a Job to a result cache and points.

Stages (each timed for the report): load images and check the job; tile the volume and
choose view pairs per cube; for batches of cubes build colored voxel cubes and run
SurfaceNet on every pair; spool each cube's candidate voxels with their per-pair
probabilities to disk as they come (candidate_spool.py), and read them back as the result
cache; extract the surface with the job's τ, γ, β, N_v; write.

Memory follows the surface, not the volume: what every run needs (images, network, the
per-cube plan) is checked up front, the candidate voxels after each batch; either check
stops the run with a ResourceError that says what to change.
"""
from __future__ import annotations

import copy
import json
import os
import threading
import time
import dataclasses
from dataclasses import dataclass, field

import numpy as np
import torch

from .network import colored_voxel_cube as cvc_mod
from .io.candidate_spool import CandidateSpool, row_bytes
from .network.cube_batch import CANDIDATE_FLOOR, candidate_rays, process_batch
from .errors import Cancelled, InputError, ResourceError
from .geometry.footprint import TRAINED_FOOTPRINT_MAX, match_footprints, shrink_image
from .io.images import load_image
from .job import Job
from .io.result_cache import ResultCache, save_cache
from .network.runtime import choose_runtime, set_threads
from .extraction.surface_extraction import extract_surface
from .view_selection.planner import PairPlan, plan_job_pairs
from .io.ply import write_ply
from .io.output_paths import write_set
from .view_selection.geometric import PairRule, cube_test_points, pair_angles, select_pairs, view_coverage
from .empty_space import CoarsePass, cubes_near_points, occupied_points
from .view_selection.visibility import visibility_pairs
from .geometry.volume import core_mask, cube_margin, make_grid, tile_cubes
from .network.inference import optimise
from .network.network_frame import InFrame, camera_up, choose_frame
from .network.surfacenet import SurfaceNet
from .network.weights import load_weights


@dataclass
class RunOptions:
    """How the pipeline runs (not what it computes)."""

    precision: str = "auto"
    """auto | fp32 | bf16 | fp16."""
    cubes_per_batch: int = 4
    """Cubes whose CVCs are built together; the network sees cubes_per_batch · N_v pairs."""
    net_batch: int | None = None
    """Pairs per network call (None: 8 at s = 32, 2 at s = 64 — the same speed, less memory)."""
    threads: int | None = None
    """Torch intra-op threads (None: all cores)."""
    pair_rule: PairRule = field(default_factory=PairRule)
    memory_budget: float | None = None
    """Bytes the run may use; None: half of the available memory. Checked up front for
    what every run needs (images, network, cube plan) and after each batch for the
    candidate voxels found so far."""
    method: str = "surfacenet"
    """surfacenet, or photo-consistency (the classical baseline, for comparisons)."""
    devices: list[str] | None = None
    """Devices to spread batches over; None: the job's device, or every local GPU when the
    job says auto and there are several."""
    pairs: str = "learned"
    """learned (r(θ, d, e_i, e_j), paper sec. 4.1) or geometric (the view_pairs rule)."""
    fusion: str = "learned"
    """learned (the softmax weights of r) or mean (every chosen pair weighs 1)."""
    rejection: bool = True
    """Skip the cubes the logistic model on the pair distances calls empty (paper sec. 5)."""
    view_pair_weights: str | None = None
    """e, r and rejection weights; None: the shipped ones (absent: geometric, mean, no rejection)."""
    shard: tuple[int, int] = (0, 1)
    """(i, n): run only every n-th batch of cubes, starting at batch i; `shards.merge_caches`
    joins the n partial caches into exactly the single run's cache."""
    spool_dir: str | None = None
    """Folder of the candidate spool's (unlinked) temporary files; None: the folder of the
    job's cache if it exists, else the system's temporary folder."""
    match_footprint: bool = True
    """Shrink the photos of views whose voxels would span more pixels than the network was
    trained on (footprint.py); False: always the full resolution."""
    visible_points: np.ndarray | None = None
    """(N, 3) surface points of a first pass (visibility.py): every cube holding enough of
    them takes its pairs from the views that see them. Set by reconstruct_two_pass."""
    first_pass: "FirstPass | None" = None
    """The first pass's result, when visible_points came from a run of the same job: the
    cubes the visibility pass leaves alone keep its candidates instead of being run again."""
    pair_slots: int | None = None
    """Run the network on only the first pair_slots of each cube's N_v planned pairs (None:
    all); the cache then holds that many. The visibility pass's first run, whose points only
    choose the second run's views, is run this way (first_pass_nv)."""
    first_pass_nv: int | None = None
    """Pairs per cube of the visibility pass's first run (None: the job's N_v). With fewer than
    N_v, the second run keeps the first run's result only where it found no surface."""
    coarse: CoarsePass | None = field(default_factory=CoarsePass)
    """How the coarse pass finds the cubes that can hold surface when the job skips empty
    space (Job.skip_empty; empty_space.py); None: never."""
    occupied_points: np.ndarray | None = None
    """(N, 3) points of a coarse pass: only the cubes near them are planned (set by
    reconstruct when the job skips empty space)."""


@dataclass
class JobPlan:
    """What a run planned before the network: its cubes and geometric pairs (plan_cubes) and
    its learned pairs, weights and rejection (plan_job_pairs). Both runs of the visibility
    pass plan the same job, so the second takes the first's plan instead of embedding every
    (cube, view) again."""

    cubes: tuple
    """plan_cubes' (grid, origins, pairs, weights, counts)."""
    pairs: PairPlan
    """plan_job_pairs' result for those cubes."""


@dataclass
class FirstPass:
    """What the second run of the visibility pass takes over from the first. The second run
    sets cache to None once it has copied what it keeps, so that the first run's candidates
    do not stay in memory beside its own."""

    cache: "ResultCache | None"
    plan: JobPlan | None = None


class _ReusedRows:
    """The first run's candidate rows of the cubes the second run keeps (reused: (C,) bool),
    handed to the spool in cube order as the second run's own cubes come."""

    def __init__(self, cache: ResultCache, reused: np.ndarray, nv: int):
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


@dataclass
class Reconstruction:
    cache: ResultCache
    surface: object
    report: dict
    plan: JobPlan | None = None
    """The run's plan (for the visibility pass's second run)."""


def _available_memory() -> float:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    return 8e9


#: Bytes each cube the network will see keeps until the end of a run: its origin, pairs and
#: weights in the plan and the cache, the pair planner's per-cube outputs, and slack.
PLAN_BYTES_PER_CUBE = 256

#: Cubes planned at a time in plan_cubes: its (chunk, 65, 3) test points and (chunk, V, V)
#: angles are all that grows with the volume, and only for one chunk.
PLAN_CHUNK = 2048

#: The candidates' peak, as a multiple of their spooled bytes: the cache built from the
#: spool, and the surface extraction's working set on top of it.
CANDIDATE_PEAK_FACTOR = 2.0


def estimate_memory(num_cubes: int, s: int, nv: int, image_bytes: float) -> float:
    """Bytes a run needs whatever the surface: the decoded images, the network's working
    set and the per-cube plan of the num_cubes cubes seen by a view pair. The candidate
    voxels come on top, in proportion to the surface; `reconstruct` checks them as they
    are spooled (`candidate_memory`)."""
    network = 2e9 if s >= 64 else 1e9
    return image_bytes + network + num_cubes * (PLAN_BYTES_PER_CUBE + 8 * nv)


def candidate_memory(spooled_bytes: float) -> float:
    """Peak bytes of the candidate voxels once the spool is read back and extracted."""
    return CANDIDATE_PEAK_FACTOR * spooled_bytes


def _load_views(job: Job, progress=None, cameras=None):
    """The job's images as (H, W, 3) uint8, each checked against its camera's size and, when
    `cameras` (footprint.match_footprints) has a smaller size for it, shrunk to that."""
    images = []
    for i, cam in enumerate(job.cameras):
        if not cam.image_path:
            raise InputError(f"camera {cam.name!r} has no image")
        img = load_image(cam.image_path, expected_size=(cam.width, cam.height))
        images.append(shrink_image(img, cameras[i]) if cameras is not None else img)
        if progress:
            progress("load", i + 1, len(job.cameras))
    return images


def plan_cubes(job: Job, rule: PairRule):
    """Tile the volume and choose view pairs. Returns grid, cube origins (C, 3), pairs
    (C, nv, 2), weights (C, nv) for the cubes that at least one pair sees, and counts."""
    grid = make_grid(job.bbox, job.voxel_size)
    s = job.cube_size
    if s % 4:
        raise InputError(f"cube size must be a multiple of 4, got {s}")
    origins = tile_cubes(grid, s)
    K = np.stack([c.K for c in job.cameras])
    R = np.stack([c.R for c in job.cameras])
    t = np.stack([c.t for c in job.cameras])
    sizes = np.array([[c.width, c.height] for c in job.cameras], float)
    cam_centers = np.stack([c.center for c in job.cameras])
    nv = job.params.nv
    # Chunked: only the seen cubes' pairs and each view's best coverage outlive a chunk.
    best_cov = np.zeros(len(job.cameras))
    kept = []
    two_see = False  # some cube is seen by two views: no pair then means the angle limit
    for a in range(0, len(origins), PLAN_CHUNK):
        o = origins[a : a + PLAN_CHUNK]
        pts = cube_test_points(o, grid.origin, grid.voxel_size, s)
        cov = view_coverage(pts, K, R, t, sizes)
        ang = pair_angles(pts[:, -1], cam_centers)
        np.maximum(best_cov, cov.max(0), out=best_cov)
        two_see = two_see or bool(((cov >= rule.min_coverage).sum(1) >= 2).any())
        p, w, _ = select_pairs(cov, ang, nv, rule)
        seen = w.sum(1) > 0
        kept.append((o[seen], p[seen], w[seen]))
    n_seen = sum(len(k[0]) for k in kept)
    blind = [c.name for v, c in enumerate(job.cameras) if best_cov[v] == 0]
    if len(blind) == len(job.cameras):
        raise InputError("no camera sees the volume: check the box and the cameras")
    if blind:
        raise InputError(
            f"camera{'s' if len(blind) > 1 else ''} {', '.join(repr(b) for b in blind)} "
            "do{} not see the volume; leave {} out (--views) or enlarge the box".format(
                "" if len(blind) > 1 else "es", "them" if len(blind) > 1 else "it"
            )
        )
    if not n_seen and two_see:
        raise InputError(f"no view pair qualifies: the cameras that see the same part of the volume are all less "
                         f"than {rule.min_angle:g}° or more than {rule.max_angle:g}° apart as seen from it (the pair "
                         "angle limit); add photos taken in between")
    if not n_seen:
        raise InputError("no two cameras see a common part of the volume (fewer than two usable views)")
    counts = {"cubes_in_volume": int(len(origins)), "cubes_unseen": int(len(origins) - n_seen)}
    o, p, w = (np.concatenate(x) for x in zip(*kept))
    return grid, o, p, w, counts


def reconstruct(job: Job, options: RunOptions | None = None, progress=None, log=None, cancel=None) -> Reconstruction:
    """Run a job (twice when job.visibility_pass: reconstruct_two_pass). progress(stage, done,
    total), log(message) and cancel() → bool are optional callbacks; cancel returning True
    stops the run with Cancelled before anything is written."""
    options = options or RunOptions()
    coarse_report = None
    if job.skip_empty and options.coarse is not None and options.occupied_points is None and options.shard[1] == 1:
        options, coarse_report = coarse_pass(job, options, progress, log, cancel)
    if job.visibility_pass:
        rec = reconstruct_two_pass(job, options, progress, log, cancel)
    else:
        rec = _reconstruct_once(job, options, progress, log, cancel)
    if coarse_report is not None:
        rec.report["coarse_pass"] = coarse_report
        rec.report["seconds"]["coarse_pass"] = coarse_report["seconds"]
        rec.report["seconds"]["total"] = round(rec.report["seconds"]["total"] + coarse_report["seconds"], 3)
    return rec


def coarse_pass(job: Job, options: RunOptions, progress=None, log=None, cancel=None) -> tuple[RunOptions, dict]:
    """Run the job once on a grid options.coarse.factor times coarser (empty_space.py) and
    return the options for the fine run, whose plan then keeps only the cubes near the coarse
    surface, with what the coarse pass found for the report."""
    cp = options.coarse
    log = log or (lambda m: None)
    progress = progress or (lambda *a: None)
    coarse_job = copy.copy(job)
    coarse_job.voxel_size = job.voxel_size * cp.factor
    coarse_job.visibility_pass = False
    coarse_job.skip_empty = False
    coarse_job.params = dataclasses.replace(job.params, nv=min(cp.nv, job.params.nv), subvoxel=False)
    t0 = time.perf_counter()
    coarse = _reconstruct_once(coarse_job, dataclasses.replace(options, pair_slots=None, first_pass=None, visible_points=None),
                               lambda st, d, t: progress(f"coarse_{st}", d, t), log, cancel)
    points = occupied_points(coarse.cache, coarse_job.params.nv, cp.threshold)
    report = {"factor": cp.factor, "threshold": cp.threshold, "pad": cp.pad, "nv": coarse_job.params.nv,
              "coarse_cubes": int(coarse.report["cubes_processed"]), "occupied_voxels": int(len(points)),
              "seconds": round(time.perf_counter() - t0, 3)}
    log(f"coarse pass ({cp.factor}× voxels): {len(points):,} occupied voxels in {report['coarse_cubes']} cubes")
    return dataclasses.replace(options, occupied_points=points), report


def _reconstruct_once(job: Job, options: RunOptions, progress=None, log=None, cancel=None) -> Reconstruction:
    """One run of the pipeline (reconstruct)."""
    progress = progress or (lambda *a: None)
    log = log or (lambda m: None)
    cancel = cancel or (lambda: False)
    t_start = time.perf_counter()
    timings = {}

    def lap(name, t0):
        timings[name] = round(timings.get(name, 0.0) + time.perf_counter() - t0, 3)

    job.params.validate()
    if len(job.cameras) < 2:
        raise InputError(f"at least two views are needed, the job has {len(job.cameras)}")
    names = [c.name for c in job.cameras]
    if len(set(names)) != len(names):
        raise InputError("camera names must be unique")

    t0 = time.perf_counter()
    progress("select", 0, 1)
    planned = options.first_pass.plan if options.first_pass is not None else None
    cubes = planned.cubes if planned is not None else plan_cubes(job, options.pair_rule)
    grid, origins, pairs, weights, counts = cubes
    if planned is None and options.occupied_points is not None:
        near = cubes_near_points(grid, origins, job.cube_size, options.occupied_points, options.coarse.pad)
        if near.any():  # a coarse pass that found nothing at all proves nothing: run every cube
            counts = {**counts, "cubes_empty_coarse": int((~near).sum())}
            origins, pairs, weights = origins[near], pairs[near], weights[near]
            cubes = (grid, origins, pairs, weights, counts)
        else:
            log("coarse pass: no surface found at the coarse voxel size; running every cube")
    progress("select", 1, 1)
    s, nv = job.cube_size, job.params.nv
    # From here on the cameras are those of the photos as the network sees them.
    centre = grid.origin + (grid.shape - 1) / 2 * grid.voxel_size
    cameras, footprints = match_footprints(job.cameras, centre, grid.voxel_size,
                                           TRAINED_FOOTPRINT_MAX if options.match_footprint else float("inf"))
    if footprints["views_shrunk"]:
        log(f"voxels span {footprints['footprint_px_median']:.1f} px (median view), more than the "
            f"{TRAINED_FOOTPRINT_MAX:g} px the network was trained on: {footprints['views_shrunk']} photos "
            f"shrunk by {', '.join(map(str, footprints['shrink_factors']))}×")
    image_bytes = sum(c.width * c.height * 3 * 4 for c in cameras)
    need = estimate_memory(len(origins), s, nv, image_bytes)
    budget = options.memory_budget or 0.5 * _available_memory()
    if need > budget:
        raise ResourceError(
            f"the job needs about {need / 1e9:.1f} GB before any surface is found (the images, the network and "
            f"the plan of {len(origins):,} cubes of {s}³ voxels seen by two views), more than the "
            f"{budget / 1e9:.1f} GB available: use a larger voxel size or a smaller box"
        )
    lap("select", t0)
    log(f"{counts['cubes_in_volume']} cubes in the volume, {len(origins)} seen by a view pair")

    t0 = time.perf_counter()
    threads = set_threads(options.threads)
    devices = options.devices or _local_devices(job.device)
    runtimes = [choose_runtime(d, options.precision) for d in devices]
    runtime = runtimes[0]
    if options.method == "photo-consistency":
        from .photo_consistency import PhotoConsistency

        model, weights_meta = PhotoConsistency(), {"method": "photo-consistency"}
    elif options.method == "surfacenet":
        model, weights_meta = load_weights(job.weights, device="cpu")
    else:
        raise InputError(f"unknown method {options.method!r} (surfacenet or photo-consistency)")
    images = _load_views(job, progress, cameras)
    K = np.stack([c.K for c in cameras])
    R = np.stack([c.R for c in cameras])
    t = np.stack([c.t for c in cameras])
    # One model and one copy of the images per device; batches go round-robin. SurfaceNet
    # runs in its exact inference form (BatchNorm folded, fused convolutions: inference.py),
    # in a frame whose +z is the scene's up (network_frame.py).
    try:
        frame = choose_frame(job.cameras, job.up)
    except ValueError as e:
        raise InputError(str(e)) from None

    def device_model(rt):
        if isinstance(model, SurfaceNet):
            fast = optimise(model, rt)
            return fast if frame.identity else InFrame(fast, frame)
        return rt.prepare_model(copy.deepcopy(model))

    workers = [(device_model(rt), rt, cvc_mod.ViewStack(images, K, R, t, device=rt.device)) for rt in runtimes]
    del images
    lap("load", t0)
    # Learned pairs and weights, early rejection: rejected cubes leave the plan (and the
    # cache) like the unseen ones, so every shard still plans the same cubes.
    t0 = time.perf_counter()
    if planned is not None:
        plan = planned.pairs
    else:
        plan = plan_job_pairs(cameras, workers[0][2], grid, origins, s, nv, (pairs, weights), options.pairs,
                              options.fusion, options.rejection, options.view_pair_weights, options.pair_rule, log)
    job_plan = JobPlan(cubes=cubes, pairs=plan)
    origins, pairs, weights = origins[plan.keep], plan.pairs[plan.keep], plan.weights[plan.keep]
    if options.pair_slots is not None and options.pair_slots < nv:
        nv = int(options.pair_slots)  # the cache, the spool and the extraction follow
        pairs, weights = pairs[:, :nv], weights[:, :nv]
    repaired = None
    reused = np.zeros(len(origins), bool)
    first = options.first_pass.cache if options.first_pass is not None else None
    if options.visible_points is not None:
        vp, vw, repaired, held_points = visibility_pairs(cameras, options.visible_points, grid, origins, s, nv,
                                                         options.pair_rule)
        pairs = np.where(repaired[:, None, None], vp, pairs)
        weights = np.where(repaired[:, None], vw, weights)
        # The cubes it leaves alone would be run again with the same pairs: they keep the first
        # run's candidates, pairs and (learned) weights. Same job, same plan, same cubes; the
        # check is for safety.
        if first is not None and np.array_equal(first.cube_origins, origins) and first.n_pairs <= nv:
            # A first run of fewer pairs leaves more ghosts in free space: its result is kept
            # only where it found no surface point, the other cubes run again with N_v pairs.
            reused = ~repaired if first.n_pairs == nv else ~repaired & (held_points == 0)
            fp, fw = _pad_slots(first.cube_pairs, first.cube_pair_weights, nv)
            pairs = np.where(reused[:, None, None], fp, pairs)
            weights = np.where(reused[:, None], fw, weights)
        elif first is not None:
            log("visibility pass: the first run planned other cubes; running every cube again")
    lap("select", t0)
    if cancel():
        raise Cancelled("cancelled")

    margin = cube_margin(s)
    n_cubes = len(origins)
    step = options.cubes_per_batch
    shard_i, shard_n = options.shard
    if not (shard_n >= 1 and 0 <= shard_i < shard_n):
        raise InputError(f"shard must be I/N with 0 <= I < N, got {shard_i}/{shard_n}")
    # Shards split by batch, not by cube, so each batch is computed exactly as in a single
    # run (batch composition can change low-order bits of bf16 results).
    todo = np.flatnonzero(~reused)
    batches = [todo[a : a + step] for a in range(0, len(todo), step)]
    mine = [bi for bi in range(len(batches)) if bi % shard_n == shard_i]
    n_mine = int(sum(len(batches[bi]) for bi in mine))
    cube_done = np.zeros(n_cubes, bool)
    kept = _ReusedRows(first, reused, nv) if reused.any() else None
    # The first run's candidates stay in memory until the end of the network stage, the
    # spool is on disk until then: the larger of the two bounds the running check.
    held = kept.held if kept else 0
    progress("network", 0, n_mine)

    def run_batch(j, bi):
        model_j, rt_j, views_j = workers[j % len(workers)]
        b_idx = batches[bi]
        return process_batch(model_j, rt_j, views_j, grid, origins[b_idx], pairs[b_idx], weights[b_idx], s, options, timings)

    # Candidates go to disk batch by batch (candidate_spool.py): memory follows the surface
    # found so far, and the running check stops a run whose surface outgrows the budget.
    with CandidateSpool(nv, _spool_folder(job, options)) as spool:
        for bi, results in _map_in_order(run_batch, mine, len(workers), cancel):
            b_idx = batches[bi]
            t_rays = time.perf_counter()  # the candidates' rays, core flags and the spool
            for c, cand in zip(b_idx, results):
                # A batch's cubes need not be consecutive (reused cubes lie between them): the
                # reused rows before each cube go first, so the rows stay in cube order, which
                # the extraction's cache-sized blocks rely on (ray_pooling._cube_blocks).
                if kept:
                    kept.copy(spool, int(c), cube_done)
                if cand is None:
                    continue
                local, probs, colors = cand
                coords = (origins[c] + local).astype(np.int32)
                spool.append(
                    coords=coords,
                    cube=np.full(len(local), c, np.int32),
                    core=core_mask(origins[c], s, grid.shape)[tuple(local.T)],
                    probs=probs,
                    rays=candidate_rays(cameras, grid.centers(coords), pairs[c]),
                    colors=colors,
                )
            cube_done[b_idx] = True
            lap("rays", t_rays)
            done = int(cube_done[todo].sum())
            if need + max(held, candidate_memory(spool.nbytes)) > budget:
                raise ResourceError(
                    f"the surface is larger than memory allows: after {done:,} of {n_mine:,} cubes its "
                    f"{spool.rows:,} candidate voxels would already need about "
                    f"{(need + max(held, candidate_memory(spool.nbytes))) / 1e9:.1f} GB with the rest of the run, more than the "
                    f"{budget / 1e9:.1f} GB available: use a larger voxel size or a smaller box around the object"
                )
            progress("network", done, n_mine)
        if kept:
            kept.copy(spool, n_cubes, cube_done)
            kept.release()
        if options.first_pass is not None:
            options.first_pass.cache = first = None  # copied: free the first run's candidates
        del workers  # the models and images are no longer needed: free them before the cache

        t0 = time.perf_counter()
        rows, spooled = spool.read(), spool.nbytes
    cache = ResultCache(
        version=1,
        voxel_size=float(grid.voxel_size),
        floor=float(CANDIDATE_FLOOR),
        origin=grid.origin.astype(np.float64),
        grid_shape=grid.shape.astype(np.int64),
        cube_size=int(s),
        cube_margin=int(margin),
        cube_origins=origins.astype(np.int32),
        cube_pairs=pairs.astype(np.int16),
        cube_pair_weights=weights.astype(np.float32),
        voxel_coords=rows["coords"],
        voxel_cube=rows["cube"],
        voxel_core=rows["core"],
        voxel_pair_probs=rows["probs"],
        voxel_rays=rows["rays"],
        voxel_colors=rows["colors"],
        camera_names=np.array(names),
        cube_done=cube_done,
    )
    del rows
    progress("extract", 0, 1)
    surface = extract_surface(cache, dataclasses.replace(job.params, nv=nv))
    lap("extract", t0)

    report = {
        **counts,
        "cubes_rejected": int(plan.counts["cubes_rejected"]),
        "view_selection": plan.counts,
        **({"visibility_pass": {"cubes_repaired": int(repaired.sum()), "cubes_reused": int(reused.sum())}}
           if repaired is not None else {}),
        "cubes_processed": int(cube_done.sum()),
        "shard": [shard_i, shard_n],
        "view_pairs": int((weights > 0).sum()),
        "candidate_voxels": int(len(cache.voxel_coords)),
        "memory_bytes": {"budget": int(budget), "fixed": int(need), "candidates_spooled": int(spooled),
                         "candidates_peak": int(candidate_memory(spooled))},
        "points": int(len(surface.points)),
        "views": len(job.cameras),
        "footprint": footprints,
        "network_up": frame.up,
        "camera_up_agreement": round(camera_up(job.cameras)[1], 3),
        "grid_shape": grid.shape.tolist(),
        "voxel_size": grid.voxel_size,
        "cube_size": s,
        "params": {"tau": job.params.tau, "gamma": job.params.gamma, "beta": job.params.beta, "nv": nv,
                   "subvoxel": job.params.subvoxel},
        **runtime.describe(),
        "devices": devices,
        "threads": threads,
        "method": options.method,
        "weights": job.weights or "shipped",
        "weights_meta": weights_meta,
        "seconds": timings,
    }
    report["seconds"]["total"] = round(time.perf_counter() - t_start, 3)
    return Reconstruction(cache=cache, surface=surface, report=report, plan=job_plan)


def _pad_slots(pairs: np.ndarray, weights: np.ndarray, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """(C, k, 2) pairs and (C, k) weights of k ≤ nv slots → nv slots: the extra ones empty
    (view −1, weight 0), which fusion and ray pooling skip."""
    extra = nv - pairs.shape[1]
    if extra <= 0:
        return pairs, weights
    return (np.pad(pairs, ((0, 0), (0, extra), (0, 0)), constant_values=-1),
            np.pad(weights, ((0, 0), (0, extra))))


def reconstruct_two_pass(job: Job, options: RunOptions | None = None, progress=None, log=None, cancel=None) -> Reconstruction:
    """Run the job, then again with each cube's pairs chosen among the views that see the
    first run's points (visibility.py) and fused by the plain mean; the second run takes the
    first's plan, and cubes without enough first-run points keep the first run's result
    (1.4–1.7× one run's time in all). options.first_pass_nv runs the first run on fewer
    pairs (then only the cubes where it found nothing keep its result). The result (cache,
    points, report) is the second run's, with the first run's points and seconds under
    report["visibility_pass"] and the two runs' stages summed in report["seconds"]. Not on a
    shard: the second run needs all of the first run's points."""
    options = options or RunOptions()
    if options.shard[1] > 1:
        raise InputError("the visibility pass needs the whole first pass: it cannot run on a shard "
                         "(turn it off: --no-visibility-pass, job.visibility_pass = False)")
    log = log or (lambda m: None)
    progress = progress or (lambda *a: None)
    # Stages of the two runs get names of their own (pass1_network, pass2_network, ...), so
    # that a progress bar keyed by stage (surfacenet_addon/worker_client.STAGE_SPANS) moves through
    # both; the second run's extraction and writing keep theirs.
    first_nv = min(options.first_pass_nv or job.params.nv, job.params.nv)
    first = _reconstruct_once(job, dataclasses.replace(options, pair_slots=first_nv),
                              lambda st, d, t: progress(f"pass1_{st}", d, t), log, cancel)
    points, first_secs = first.surface.points, first.report["seconds"]
    carried = FirstPass(cache=first.cache, plan=first.plan)
    del first  # the second run frees the cache once it has copied the cubes it reuses
    log(f"visibility pass: {len(points):,} first-pass points choose the views")
    second = _reconstruct_once(job, dataclasses.replace(options, visible_points=points, fusion="mean",
                                                        first_pass=carried),
                         lambda st, d, t: progress(st if st in ("extract", "write") else f"pass2_{st}", d, t),
                         log, cancel)
    rep = second.report
    second_secs = rep["seconds"]
    rep["visibility_pass"].update({"first_pass_nv": first_nv, "first_pass_points": int(len(points)),
                                   "first_pass_seconds": first_secs["total"],
                                   "second_pass_seconds": second_secs["total"],
                                   "first_pass_stages": dict(first_secs)})
    # The stages' seconds are the two runs' sums, so that the breakdown covers the whole job.
    rep["seconds"] = {k: round(first_secs.get(k, 0.0) + second_secs.get(k, 0.0), 3)
                      for k in dict.fromkeys([*first_secs, *second_secs])}
    return second


def _spool_folder(job: Job, options: RunOptions) -> str | None:
    """Where the candidate spool goes: RunOptions.spool_dir, else the folder of the job's
    cache (the disk the user chose for the outputs), else the system's temporary folder."""
    if options.spool_dir:
        return options.spool_dir
    try:
        folder = os.path.dirname(os.path.abspath(job.output_path("cache")))
    except (KeyError, TypeError):
        return None
    return folder if os.path.isdir(folder) and os.access(folder, os.W_OK) else None


def _local_devices(device: str) -> list[str]:
    if device == "auto" and torch.cuda.is_available() and torch.cuda.device_count() > 1:
        return [f"cuda:{i}" for i in range(torch.cuda.device_count())]
    return [device]


def _map_in_order(fn, items, n_workers, cancel):
    """Yield (item, fn(j, item)) in item order. With several workers, item j runs on worker
    j % n_workers, each worker on its own thread (one thread per device: the kernels release
    the GIL). cancel() is checked before each item is started and before each is returned."""
    if n_workers == 1:
        for j, item in enumerate(items):
            if cancel():
                raise Cancelled("cancelled")
            yield item, fn(j, item)
        return
    from concurrent.futures import ThreadPoolExecutor

    stop = threading.Event()

    def guarded(j, item):
        if stop.is_set() or cancel():
            raise Cancelled("cancelled")
        return fn(j, item)

    pools = [ThreadPoolExecutor(max_workers=1) for _ in range(n_workers)]
    try:
        futures = [pools[j % n_workers].submit(guarded, j, item) for j, item in enumerate(items)]
        for item, fut in zip(items, futures):
            if cancel():
                raise Cancelled("cancelled")
            yield item, fut.result()
    finally:
        stop.set()
        for p in pools:
            p.shutdown(wait=True, cancel_futures=True)


def write_outputs(job: Job, rec: Reconstruction) -> dict:
    """Write PLY, cache and report as one set (output_paths.write_set: all or none, nothing on
    an interrupt); returns their absolute paths."""
    t0 = time.perf_counter()
    paths = {k: os.path.abspath(job.output_path(k)) for k in ("ply", "cache", "report")}

    def write_report(path):
        rec.report["seconds"]["write"] = round(time.perf_counter() - t0, 3)
        with open(path, "w") as f:
            json.dump(rec.report, f, indent=1, default=float)

    return write_set(paths, {"ply": lambda p: write_ply(p, rec.surface.points, rec.surface.colors),
                             "cache": lambda p: save_cache(rec.cache, p), "report": write_report})
