"""One reconstruction, from a Job to a result cache and points.

The story (`reconstruct`): a coarse pass first when the job skips empty space
(`coarse_pass`, empty_space.py); then the visibility pass's two runs (visibility_pass.py) or
one run. One run (`run_once`) goes through named stages, each timed for the report:

1. plan (`plan_run`): tile the volume and choose geometric pairs (cube_plan.py), match the
   photos' footprints, check the memory every run needs (memory_budget.py);
2. runtime (`load_runtime`): devices and precision, the network, the images, the frame;
3. pairs (`choose_pairs`): learned pairs, weights and early rejection (weighting.py),
   and in the visibility pass's second run the visible views' pairs;
4. network loop (`network_loop`): for batches of cubes build colored voxel cubes, run
   SurfaceNet on every pair and spool each cube's candidates to disk (candidate_spool.py),
   checking the candidates' memory after each batch;
5. cache (`assemble_cache`) and extraction with the job's τ, γ, β, N_v;
6. report (`run_report`).
After the run(s), `verify_run` checks the cache's candidates in the photos
(verification/stage.py) and extracts the points again with the verification threshold.
`write_outputs` writes the points, the cache and the report as one set.
"""
from __future__ import annotations

import copy
import dataclasses
import json
import os
import threading
import time
from dataclasses import dataclass

import numpy as np
import torch

from .network import colored_voxel_cube as cvc_mod
from .io.candidate_spool import CandidateSpool
from .network.cube_batch import CANDIDATE_FLOOR, candidate_rays, process_batch
from .errors import Cancelled, InputError
from .geometry.footprint import TRAINED_FOOTPRINT_MAX, match_footprints, shrink_image
from .io.images import load_image_with_alpha
from .job import Job
from .io.result_cache import CACHE_VERSION, ResultCache, save_cache
from .network.runtime import choose_runtime, resolve_device, set_threads
from .extraction.surface_extraction import extract_surface
from .view_selection.planner import plan_job_pairs
from .io.ply import write_ply
from .io.output_paths import write_set
from .view_selection.geometric import PairRule
from .empty_space import CoarsePass, cubes_near_points, occupied_points
from .backdrop_hull import backdrop_views, cubes_outside_hull
from .geometry.volume import core_mask, cube_margin
from .network.inference import optimise
from .network.network_frame import InFrame, camera_up, choose_frame
from .network.surfacenet import SurfaceNet
from .network.weights import load_weights
from .cube_plan import JobPlan, plan_cubes
from .memory_budget import candidate_memory, check_candidates, check_fixed, estimate_memory, memory_budget
from .visibility_pass import FirstPass, PassInputs, ReusedRows, visible_view_pairs
from . import visibility_pass

__all__ = ["reconstruct", "reconstruct_two_pass", "run_once", "coarse_pass", "write_outputs", "Reconstruction",
           "plan_cubes", "estimate_memory", "FirstPass", "PassInputs", "JobPlan"]


@dataclass
class Reconstruction:
    cache: ResultCache
    surface: object
    report: dict
    plan: JobPlan | None = None
    """The run's plan (for the visibility pass's second run)."""


def reconstruct(job: Job, progress=None, log=None, cancel=None) -> Reconstruction:
    """Run a job with its RunConfig (job.config): a coarse pass first when it skips empty
    space, then two runs when it has the visibility pass, else one. progress(stage, done,
    total), log(message) and cancel() → bool are optional callbacks; cancel returning True
    stops the run with Cancelled before anything is written."""
    inputs, coarse_report = PassInputs(), None
    if job.skip_empty and job.config.shard[1] == 1:
        inputs, coarse_report = coarse_pass(job, progress, log, cancel)
    if job.visibility_pass:
        rec = reconstruct_two_pass(job, inputs, progress, log, cancel)
    else:
        rec = run_once(job, inputs, progress, log, cancel)
    if coarse_report is not None:
        rec.report["coarse_pass"] = coarse_report
        rec.report["seconds"]["coarse_pass"] = coarse_report["seconds"]
        rec.report["seconds"]["total"] = round(rec.report["seconds"]["total"] + coarse_report["seconds"], 3)
    if job.config.verify and job.config.shard[1] == 1 and job.config.method == "surfacenet":
        verify_run(job, rec, progress, log, cancel)
    return rec


def verify_run(job: Job, rec: Reconstruction, progress=None, log=None, cancel=None) -> None:
    """The verification stage (verification/stage.py): the cache's candidates checked in the
    photos, then the points extracted again with the job's parameters, verification
    threshold included. A shard's cache is partial, so a shard does not verify."""
    from .verification.stage import verify_cache

    progress = progress or (lambda *a: None)
    t0 = time.perf_counter()
    nv = int(rec.report["params"]["nv"])
    progress("verify", 0, 1)
    report = verify_cache(rec.cache, rec.surface.points, job.cameras, list(_iter_views(job)), nv, job.params.subvoxel,
                          device=resolve_device(job.device), progress=lambda d, t: progress("verify", d, t),
                          log=log, cancel=cancel)
    rec.surface = extract_surface(rec.cache, dataclasses.replace(job.params, nv=nv))
    report["points_before"], report["points"] = rec.report["points"], int(len(rec.surface.points))
    rec.report["verification"] = report
    rec.report["points"] = report["points"]
    seconds = round(time.perf_counter() - t0, 3)
    rec.report["seconds"]["verify"] = seconds
    rec.report["seconds"]["total"] = round(rec.report["seconds"]["total"] + seconds, 3)


def reconstruct_two_pass(job: Job, inputs: PassInputs | None = None, progress=None, log=None,
                         cancel=None) -> Reconstruction:
    """The visibility pass's two runs of the job (visibility_pass.reconstruct_two_pass)."""
    return visibility_pass.reconstruct_two_pass(job, inputs, run_once, progress, log, cancel)


def coarse_pass(job: Job, progress=None, log=None, cancel=None) -> tuple[PassInputs, dict]:
    """Run the job once on a grid RunConfig.coarse.factor times coarser (empty_space.py) and
    return the inputs of the fine run, whose plan then keeps only the cubes near the coarse
    surface, with what the coarse pass found for the report."""
    cp = job.config.coarse or CoarsePass()
    log = log or (lambda m: None)
    progress = progress or (lambda *a: None)
    coarse_job = job.with_config(visibility_pass=False, skip_empty=False,
                                 params=dataclasses.replace(job.params, nv=min(cp.nv, job.params.nv), subvoxel=False))
    coarse_job.voxel_size = job.voxel_size * cp.factor
    t0 = time.perf_counter()
    coarse = run_once(coarse_job, PassInputs(), lambda st, d, t: progress(f"coarse_{st}", d, t), log, cancel)
    points = occupied_points(coarse.cache, coarse_job.params.nv, cp.threshold)
    report = {"factor": cp.factor, "threshold": cp.threshold, "pad": cp.pad, "nv": coarse_job.params.nv,
              "coarse_cubes": int(coarse.report["cubes_processed"]), "occupied_voxels": int(len(points)),
              "seconds": round(time.perf_counter() - t0, 3)}
    log(f"coarse pass ({cp.factor}× voxels): {len(points):,} occupied voxels in {report['coarse_cubes']} cubes")
    return PassInputs(occupied_points=points), report


class _Clock:
    """The seconds of each stage, summed over its laps (the report's "seconds")."""

    def __init__(self):
        self.start, self.seconds = time.perf_counter(), {}

    def lap(self, name: str, t0: float) -> None:
        self.seconds[name] = round(self.seconds.get(name, 0.0) + time.perf_counter() - t0, 3)


def run_once(job: Job, inputs: PassInputs | None = None, progress=None, log=None, cancel=None) -> Reconstruction:
    """One run of the pipeline: plan, runtime, pairs, network loop, cache, extraction, report."""
    inputs = inputs or PassInputs()
    progress = progress or (lambda *a: None)
    log = log or (lambda m: None)
    cancel = cancel or (lambda: False)
    clock = _Clock()
    check_job(job)
    plan = plan_run(job, inputs, progress, log, clock)
    rt = load_runtime(job, plan, progress, clock)
    chosen = choose_pairs(job, plan, rt, inputs, log, clock)
    if cancel():
        raise Cancelled("cancelled")
    loop = network_loop(job, plan, rt, chosen, inputs, progress, cancel, clock)
    t0 = loop.t_cache
    cache = assemble_cache(job, plan, chosen, loop)
    progress("extract", 0, 1)
    surface = extract_surface(cache, dataclasses.replace(job.params, nv=chosen.nv))
    clock.lap("extract", t0)
    report = run_report(job, plan, rt, chosen, loop, cache, surface, clock)
    return Reconstruction(cache=cache, surface=surface, report=report, plan=chosen.job_plan)


def check_job(job: Job) -> None:
    """InputError for a job no run can take: bad parameters, fewer than two views, names twice."""
    job.params.validate()
    if len(job.cameras) < 2:
        raise InputError(f"at least two views are needed, the job has {len(job.cameras)}")
    names = [c.name for c in job.cameras]
    if len(set(names)) != len(names):
        raise InputError("camera names must be unique")


@dataclass
class RunPlan:
    """The plan stage's result: the cubes and their geometric pairs, the cameras as the
    network sees the photos, and the memory every run needs."""

    cubes: tuple
    """plan_cubes' (grid, origins, pairs, weights, counts), after the coarse pass's filter."""
    planned: JobPlan | None
    """The first run's plan, when this is the visibility pass's second run."""
    cameras: list
    """The cameras of the photos as the network sees them (footprint.match_footprints)."""
    footprints: dict
    need: float
    """Bytes every run needs (memory_budget.estimate_memory)."""
    budget: float
    rule: PairRule
    backdrop: object = None
    """The backdrop test's views (backdrop_hull.BackdropViews), or None: no candidate is dropped."""


def plan_run(job: Job, inputs: PassInputs, progress, log, clock: _Clock) -> RunPlan:
    """Plan stage: the cubes and geometric pairs (or the first run's), the coarse pass's
    filter, the photos' footprints, and the memory check of what every run needs."""
    t0 = time.perf_counter()
    progress("select", 0, 1)
    rule = job.config.pair_rule or PairRule()
    planned = inputs.first_pass.plan if inputs.first_pass is not None else None
    cubes = planned.cubes if planned is not None else plan_cubes(job, rule)
    grid, origins, pairs, weights, counts = cubes
    backdrop = planned.backdrop if planned is not None else None
    if planned is None and job.config.backdrop_hull and len(origins):
        # One photo at a time (the load stage decodes them again, shrunk): only the masks stay.
        backdrop = backdrop_views(job.cameras, _iter_views(job, with_alpha=True))
        outside = np.zeros(len(origins), bool)
        if backdrop is not None:
            outside = cubes_outside_hull(backdrop, grid, origins, job.cube_size)
            log(f"backdrop test: {len(backdrop.cameras)} of {backdrop.views} views have a dark, flat or transparent "
                f"backdrop ({backdrop.from_alpha} told by alpha, {backdrop.flat} flat); {int(outside.sum())} of "
                f"{len(origins)} cubes fall on it")
        if outside.all():  # every cube on the backdrop: the test misread the photos, it decides nothing
            log("backdrop test: every cube falls on the backdrop; running every cube, dropping no voxel")
            outside, backdrop = np.zeros(len(origins), bool), None
        origins, pairs, weights = origins[~outside], pairs[~outside], weights[~outside]
        counts = {**counts, "cubes_outside_hull": int(outside.sum()),
                  "backdrop_views": len(backdrop.cameras) if backdrop is not None else 0,
                  "backdrop_views_alpha": backdrop.from_alpha if backdrop is not None else 0,
                  "backdrop_views_flat": backdrop.flat if backdrop is not None else 0}
        cubes = (grid, origins, pairs, weights, counts)
    if planned is None and inputs.occupied_points is not None:
        pad = (job.config.coarse or CoarsePass()).pad
        near = cubes_near_points(grid, origins, job.cube_size, inputs.occupied_points, pad)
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
                                           TRAINED_FOOTPRINT_MAX if job.config.match_footprint else float("inf"))
    if footprints["views_shrunk"]:
        log(f"voxels span {footprints['footprint_px_median']:.1f} px (median view), more than the "
            f"{TRAINED_FOOTPRINT_MAX:g} px the network was trained on: {footprints['views_shrunk']} photos "
            f"shrunk by {', '.join(map(str, footprints['shrink_factors']))}×")
    image_bytes = sum(c.width * c.height * 3 * 4 for c in cameras)
    need = estimate_memory(len(origins), s, nv, image_bytes)
    if backdrop is not None:  # the backdrop test's masks (a bool per pixel) stay until the network is through
        need += sum(m.nbytes for m in backdrop.seen)
    budget = memory_budget(job.config.memory_budget)
    check_fixed(need, budget, len(origins), s)
    clock.lap("select", t0)
    log(f"{counts['cubes_in_volume']} cubes in the volume, {len(origins)} seen by a view pair")
    return RunPlan(cubes=cubes, planned=planned, cameras=cameras, footprints=footprints, need=need, budget=budget,
                   rule=rule, backdrop=backdrop)


@dataclass
class Runtime:
    """The runtime stage's result: one (model, runtime, views) per device, and what the
    report says of them."""

    workers: list
    """(model, runtime.Runtime, colored_voxel_cube.ViewStack) per device; batches go round-robin."""
    runtime: object
    """The first device's runtime (the report's device and precision)."""
    devices: list
    threads: int
    weights_meta: dict
    frame: object
    """network_frame's frame: the scene's up as the network's z."""


def load_runtime(job: Job, plan: RunPlan, progress, clock: _Clock) -> Runtime:
    """Runtime stage: threads, devices and precision, the model, the images, the frame."""
    cfg, cameras = job.config, plan.cameras
    t0 = time.perf_counter()
    threads = set_threads(cfg.threads)
    devices = cfg.devices or _local_devices(job.device)
    runtimes = [choose_runtime(d, cfg.precision) for d in devices]
    if cfg.method == "photo-consistency":
        from .photo_consistency import PhotoConsistency

        model, weights_meta = PhotoConsistency(), {"method": "photo-consistency"}
    elif cfg.method == "surfacenet":
        model, weights_meta = load_weights(job.weights, device="cpu")
    else:
        raise InputError(f"unknown method {cfg.method!r} (surfacenet or photo-consistency)")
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
    clock.lap("load", t0)
    return Runtime(workers=workers, runtime=runtimes[0], devices=devices, threads=threads,
                   weights_meta=weights_meta, frame=frame)


@dataclass
class ChosenPairs:
    """The pairs stage's result: the cubes the network will see, their pairs and weights."""

    origins: np.ndarray
    """(C, 3) global voxel index of each cube's first voxel."""
    pairs: np.ndarray
    """(C, nv, 2) view indices, best first; −1 padding."""
    weights: np.ndarray
    """(C, nv) fusion weights."""
    nv: int
    """Pair slots per cube (N_v, or the first run's fewer)."""
    pair_plan: object
    """planner.PairPlan (counts of the learned selection and rejection)."""
    job_plan: JobPlan
    repaired: np.ndarray | None
    """(C,) cubes given the visible views' pairs (visibility pass's second run), else None."""
    reused: np.ndarray
    """(C,) cubes that keep the first run's candidates."""


def choose_pairs(job: Job, plan: RunPlan, rt: Runtime, inputs: PassInputs, log, clock: _Clock) -> ChosenPairs:
    """Pairs stage: learned pairs and weights and early rejection (rejected cubes leave the
    plan and the cache like the unseen ones, so every shard still plans the same cubes), then
    the visibility pass's visible views' pairs when it hands the run its first points."""
    cfg = job.config
    t0 = time.perf_counter()
    grid, origins, pairs, weights, _ = plan.cubes
    s, nv = job.cube_size, job.params.nv
    if plan.planned is not None:
        pair_plan = plan.planned.pairs
    else:
        pair_plan = plan_job_pairs(plan.cameras, rt.workers[0][2], grid, origins, s, nv, (pairs, weights), cfg.pairs,
                                   cfg.fusion, cfg.rejection, cfg.view_pair_weights, plan.rule, log)
    job_plan = JobPlan(cubes=plan.cubes, pairs=pair_plan, backdrop=plan.backdrop)
    keep = pair_plan.keep
    origins, pairs, weights = origins[keep], pair_plan.pairs[keep], pair_plan.weights[keep]
    if inputs.pair_slots is not None and inputs.pair_slots < nv:
        nv = int(inputs.pair_slots)  # the cache, the spool and the extraction follow
        pairs, weights = pairs[:, :nv], weights[:, :nv]
    repaired, reused = None, np.zeros(len(origins), bool)
    if inputs.visible_points is not None:
        pairs, weights, repaired, reused = visible_view_pairs(plan.cameras, inputs, grid, origins, s, nv, plan.rule,
                                                              pairs, weights, log)
    clock.lap("select", t0)
    return ChosenPairs(origins=origins, pairs=pairs, weights=weights, nv=nv, pair_plan=pair_plan,
                       job_plan=job_plan, repaired=repaired, reused=reused)


@dataclass
class LoopResult:
    """The network loop's result: the spooled candidates read back, and what was done."""

    rows: dict
    """The spool's columns (coords, cube, core, probs, rays, colors)."""
    spooled: int
    """Bytes the spool held."""
    cube_done: np.ndarray
    """(C,) the network ran on the cube here or in the first run (False: another shard's)."""
    on_backdrop: int
    """Candidate voxels dropped because a view shows them on its backdrop."""
    t_cache: float
    """When the read-back began (the extract stage's clock)."""


def network_loop(job: Job, plan: RunPlan, rt: Runtime, chosen: ChosenPairs, inputs: PassInputs, progress, cancel,
                 clock: _Clock) -> LoopResult:
    """Network loop stage: this shard's batches of cubes through the network, their
    candidates spooled to disk batch by batch (candidate_spool.py), so that memory follows
    the surface found so far and the running check stops a run whose surface outgrows the
    budget; the reused cubes' rows go in between, in cube order."""
    grid = plan.cubes[0]
    origins, pairs, weights, nv, reused = chosen.origins, chosen.pairs, chosen.weights, chosen.nv, chosen.reused
    s, cameras, workers = job.cube_size, plan.cameras, rt.workers
    n_cubes = len(origins)
    step = job.config.cubes_per_batch
    shard_i, shard_n = job.config.shard
    if not (shard_n >= 1 and 0 <= shard_i < shard_n):
        raise InputError(f"shard must be I/N with 0 <= I < N, got {shard_i}/{shard_n}")
    # Shards split by batch, not by cube, so each batch is computed exactly as in a single
    # run (batch composition can change low-order bits of bf16 results).
    todo = np.flatnonzero(~reused)
    batches = [todo[a : a + step] for a in range(0, len(todo), step)]
    mine = [bi for bi in range(len(batches)) if bi % shard_n == shard_i]
    n_mine = int(sum(len(batches[bi]) for bi in mine))
    cube_done = np.zeros(n_cubes, bool)
    first = inputs.first_pass.cache if inputs.first_pass is not None else None
    kept = ReusedRows(first, reused, nv) if reused.any() else None
    # The first run's candidates stay in memory until the end of the network stage, the
    # spool is on disk until then: the larger of the two bounds the running check.
    held = kept.held if kept else 0
    volumes = inputs.pair_volumes
    if volumes is not None and volumes.recording:
        # The first run's pair outputs share what memory the fixed need leaves (a quarter of
        # it); beyond that they are not kept, and the second run runs those pairs again.
        volumes.limit = max(0.0, (plan.budget - plan.need) / 4)
    progress("network", 0, n_mine)
    on_backdrop = 0

    def run_batch(j, bi):
        model_j, rt_j, views_j = workers[j % len(workers)]
        b_idx = batches[bi]
        return process_batch(model_j, rt_j, views_j, grid, origins[b_idx], pairs[b_idx], weights[b_idx], s,
                             job.config, clock.seconds, volumes)

    with CandidateSpool(nv, _spool_folder(job)) as spool:
        for bi, results in _map_in_order(run_batch, mine, len(workers), cancel):
            b_idx = batches[bi]
            t_rays = time.perf_counter()  # the candidates' rays, core flags and the spool
            dropped = _on_backdrop(plan.backdrop, grid, origins[b_idx], results)
            for c, cand, drop in zip(b_idx, results, dropped):
                # A batch's cubes need not be consecutive (reused cubes lie between them): the
                # reused rows before each cube go first, so the rows stay in cube order, which
                # the extraction's cache-sized blocks rely on (ray_pooling._cube_blocks).
                if kept:
                    kept.copy(spool, int(c), cube_done)
                if cand is None:
                    continue
                local, probs, colors = cand
                coords = (origins[c] + local).astype(np.int32)
                if drop is not None:  # floaters in a plain backdrop: never candidates
                    keep = ~drop
                    on_backdrop += int(drop.sum())
                    if not keep.all():
                        local, probs, colors, coords = local[keep], probs[keep], colors[keep], coords[keep]
                    if not len(local):
                        continue
                spool.append(
                    coords=coords,
                    cube=np.full(len(local), c, np.int32),
                    core=core_mask(origins[c], s, grid.shape)[tuple(local.T)],
                    probs=probs,
                    rays=candidate_rays(cameras, grid.centers(coords), pairs[c]),
                    colors=colors,
                )
            cube_done[b_idx] = True
            clock.lap("rays", t_rays)
            done = int(cube_done[todo].sum())
            check_candidates(plan.need + (volumes.nbytes if volumes is not None else 0), held, spool.nbytes,
                             spool.rows, plan.budget, done, n_mine)
            progress("network", done, n_mine)
        if kept:
            kept.copy(spool, n_cubes, cube_done)
            kept.release()
        if inputs.first_pass is not None:
            inputs.first_pass.cache = first = None  # copied: free the first run's candidates
        if volumes is not None and not volumes.recording:
            volumes.release()  # the second run is through the network: its pairs are no longer needed
        rt.workers = workers = None  # the models and images are no longer needed: free them before the cache

        t0 = time.perf_counter()
        rows, spooled = spool.read(), spool.nbytes
    return LoopResult(rows=rows, spooled=spooled, cube_done=cube_done, on_backdrop=on_backdrop, t_cache=t0)


def _on_backdrop(backdrop, grid, origins: np.ndarray, results: list) -> list:
    """Per cube of a batch: (m,) bool, its candidates that some view shows on the backdrop
    (None where the cube has none, or there is no backdrop test). One test for the whole
    batch: the per-view work is the same, the calls are a batch's instead of a cube's."""
    if backdrop is None:
        return [None] * len(results)
    present = [o + cand[0] for o, cand in zip(origins, results) if cand is not None]
    if not present:
        return [None] * len(results)
    flags = backdrop.on_backdrop(grid.centers(np.concatenate(present)))
    parts = iter(np.split(flags, np.cumsum([len(x) for x in present])[:-1]))
    return [next(parts) if cand is not None else None for cand in results]


def assemble_cache(job: Job, plan: RunPlan, chosen: ChosenPairs, loop: LoopResult) -> ResultCache:
    """Cache stage: the plan and the spooled candidates as one ResultCache (its rows handed
    over, not copied)."""
    grid, s = plan.cubes[0], job.cube_size
    rows = loop.rows
    cache = ResultCache(
        version=CACHE_VERSION,
        voxel_size=float(grid.voxel_size),
        floor=float(CANDIDATE_FLOOR),
        origin=grid.origin.astype(np.float64),
        grid_shape=grid.shape.astype(np.int64),
        cube_size=int(s),
        cube_margin=int(cube_margin(s)),
        cube_origins=chosen.origins.astype(np.int32),
        cube_pairs=chosen.pairs.astype(np.int16),
        cube_pair_weights=chosen.weights.astype(np.float32),
        voxel_coords=rows["coords"],
        voxel_cube=rows["cube"],
        voxel_core=rows["core"],
        voxel_pair_probs=rows["probs"],
        voxel_rays=rows["rays"],
        voxel_colors=rows["colors"],
        camera_names=np.array([c.name for c in job.cameras]),
        cube_done=loop.cube_done,
    )
    loop.rows = None
    return cache


def run_report(job: Job, plan: RunPlan, rt: Runtime, chosen: ChosenPairs, loop: LoopResult, cache: ResultCache,
               surface, clock: _Clock) -> dict:
    """Report stage: what the run planned, ran, found and took (report.json)."""
    grid, _, _, _, counts = plan.cubes
    p, spooled = job.params, loop.spooled
    report = {
        **counts,
        "cubes_rejected": int(chosen.pair_plan.counts["cubes_rejected"]),
        "view_selection": chosen.pair_plan.counts,
        **({"visibility_pass": {"cubes_repaired": int(chosen.repaired.sum()), "cubes_reused": int(chosen.reused.sum())}}
           if chosen.repaired is not None else {}),
        "cubes_processed": int(loop.cube_done.sum()),
        **({"candidates_on_backdrop": loop.on_backdrop} if job.config.backdrop_hull else {}),
        "shard": list(job.config.shard),
        "view_pairs": int((chosen.weights > 0).sum()),
        "candidate_voxels": int(len(cache.voxel_coords)),
        "memory_bytes": {"budget": int(plan.budget), "fixed": int(plan.need), "candidates_spooled": int(spooled),
                         "candidates_peak": int(candidate_memory(spooled))},
        "points": int(len(surface.points)),
        "views": len(job.cameras),
        "footprint": plan.footprints,
        "network_up": rt.frame.up,
        "camera_up_agreement": round(camera_up(job.cameras)[1], 3),
        "grid_shape": grid.shape.tolist(),
        "voxel_size": grid.voxel_size,
        "cube_size": job.cube_size,
        "params": {"tau": p.tau, "gamma": p.gamma, "beta": p.beta, "nv": chosen.nv, "subvoxel": p.subvoxel,
                   "verify_min": p.verify_min, "verify_share": p.verify_share},
        **rt.runtime.describe(),
        "devices": rt.devices,
        "threads": rt.threads,
        "method": job.config.method,
        "weights": job.weights or "shipped",
        "weights_meta": rt.weights_meta,
        "seconds": clock.seconds,
    }
    report["seconds"]["total"] = round(time.perf_counter() - clock.start, 3)
    return report


def _iter_views(job: Job, with_alpha: bool = False):
    """The job's images one at a time as (H, W, 3) uint8, each checked against its camera's
    size; with_alpha: (H, W, 4), alpha last, for those whose file has an alpha channel."""
    for cam in job.cameras:
        if not cam.image_path:
            raise InputError(f"camera {cam.name!r} has no image")
        rgb, alpha = load_image_with_alpha(cam.image_path, expected_size=(cam.width, cam.height))
        yield rgb if alpha is None or not with_alpha else np.dstack([rgb, alpha])


def _load_views(job: Job, progress=None, cameras=None):
    """The job's images as (H, W, 3) uint8, each checked against its camera's size and, when
    `cameras` (footprint.match_footprints) has a smaller size for it, shrunk to that."""
    images = []
    for i, img in enumerate(_iter_views(job)):
        images.append(shrink_image(img, cameras[i]) if cameras is not None else img)
        if progress:
            progress("load", i + 1, len(job.cameras))
    return images


def _spool_folder(job: Job) -> str | None:
    """Where the candidate spool goes: RunConfig.spool_dir, else the folder of the job's
    cache (the disk the user chose for the outputs), else the system's temporary folder."""
    if job.config.spool_dir:
        return job.config.spool_dir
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
