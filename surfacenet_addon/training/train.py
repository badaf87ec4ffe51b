"""The SurfaceNet training loop (paper sec. 3.2): class-balanced cross-entropy on the mean of
the predictions of n_pairs view pairs per cube, SGD with Nesterov momentum and L2, bf16 +
channels_last_3d on AMX CPUs (runtime.choose_runtime), resumable checkpoints, periodic
validation on fixed held-out cubes, and torch.distributed (torchrun) data parallelism.

RUN_DIR holds config.json, last.pt (checkpoint: model, optimiser, step, RNG states — plain
dicts, loadable with torch.load(weights_only=True)), metrics.jsonl (one JSON line per
validation) and best.pt (weights.save_weights, fp16) whenever the validation F improves.

The data stream is a pure function of (seed, rank, step): the scene pool at step k and the
cubes of step k are drawn from generators seeded by them, so a resumed run continues with
exactly the batches an uninterrupted run would have seen.
"""
from __future__ import annotations

import argparse
import collections
import json
import math
import os
import statistics
import sys
import time

import torch
import torch.nn.functional as F

from ..network.runtime import choose_runtime
from ..network.surfacenet import SurfaceNet, SurfaceNetConfig
from ..network.weights import load_weights, save_weights
from .blender_samples import BlenderPool, list_scenes, load_scene
from .config import TrainConfig
from .hard_cubes import HardCubes, per_cube_loss
from .samples import RenderedScene, SampleConfig, augmented_views, cube_inputs, make_batch, make_scene, sample_cube
from .widen import widen

CKPT_FORMAT = "surfacenet-train-checkpoint"
VAL_SEED = 10**9


# ---------------------------------------------------------------------------------------------
# Loss and metrics


def fused_probability(model, x: torch.Tensor, runtime) -> torch.Tensor:
    """x: (B, n_pairs, 6, s, s, s) → mean over pairs of the per-voxel probability (B, s, s, s)
    float32."""
    B, P = x.shape[:2]
    inp = runtime.prepare_input(x.reshape(B * P, *x.shape[2:]))
    with runtime.autocast():
        logits = model(inp, logits=True)
    p = torch.sigmoid(logits.float()).view(B, P, *x.shape[3:])
    return p.mean(1)


def balanced_bce(p: torch.Tensor, label: torch.Tensor, mask: torch.Tensor, pos_weight: float) -> torch.Tensor:
    """Class-balanced cross-entropy −Σ [α y log p + (1 − α)(1 − y) log(1 − p)] over the voxels
    of mask, divided by the total weight Σ [α y + (1 − α)(1 − y)] of those voxels (a weighted
    mean: the minimiser is the paper's, and the gradient has the scale of a plain BCE, so
    ordinary SGD learning rates apply). p, label, mask: (B, s, s, s)."""
    p = p.clamp(1e-6, 1 - 1e-6)
    y = label.float()
    m = mask.float()
    w = (pos_weight * y + (1 - pos_weight) * (1 - y)) * m
    l = -(y * torch.log(p) + (1 - y) * torch.log1p(-p))
    return (l * w).sum() / w.sum().clamp_min(1e-12)


def _dilate(v: torch.Tensor) -> torch.Tensor:
    return F.max_pool3d(v.float()[:, None], 3, 1, 1)[:, 0] > 0


def surface_counts(p: torch.Tensor, label: torch.Tensor, mask: torch.Tensor, tau: float) -> torch.Tensor:
    """Counts for per-voxel precision / recall with a 1-voxel tolerance (26-neighbourhood):
    precision = predicted voxels next to a true surface voxel / predicted voxels; recall = true
    surface voxels that count in the loss (mask) next to a predicted voxel / those voxels.
    → tensor [tp_pred, n_pred, tp_gt, n_gt]."""
    pred = p > tau
    gt_seen = label & mask
    return torch.stack([
        (pred & _dilate(label)).sum(), pred.sum(), (gt_seen & _dilate(pred)).sum(), gt_seen.sum(),
    ]).double()


def prf(c: torch.Tensor) -> dict:
    prec = float(c[0] / c[1]) if c[1] > 0 else 0.0
    rec = float(c[2] / c[3]) if c[3] > 0 else 0.0
    f = 2 * prec * rec / (prec + rec) if prec + rec > 0 else 0.0
    return {"precision": prec, "recall": rec, "f": f}


# ---------------------------------------------------------------------------------------------
# Data


def scene_seed(cfg: TrainConfig, rank: int, i: int) -> int:
    return cfg.seed * 10**7 + rank * 10**6 + i


class ScenePool:
    """The pool of rendered scenes at a given step (a pure function of the step)."""

    def __init__(self, cfg: TrainConfig, rank: int, device="cpu"):
        self.cfg, self.rank, self.device = cfg, rank, device
        self.cache: dict[int, RenderedScene] = {}
        self.render_s = 0.0
        # Blender/Cycles scenes from disk, for the blender_mix share of the cubes
        self.blender = (BlenderPool(cfg.blender_data, cfg.seed, rank, cfg.pool, cfg.refresh, cfg.blender_held_out)
                        if cfg.blender_mix > 0 else None)

    def at(self, step: int) -> list[RenderedScene]:
        last = step // self.cfg.refresh + self.cfg.pool
        ids = list(range(last - self.cfg.pool, last))
        for i in ids:
            if i not in self.cache:
                t0 = time.time()
                self.cache[i] = make_scene(scene_seed(self.cfg, self.rank, i), self.cfg.sample, self.device)
                self.render_s += time.time() - t0
        for i in list(self.cache):
            if i not in ids:
                del self.cache[i]
        return [self.cache[i] for i in ids]

    def batch(self, step: int, gen: torch.Generator, device) -> tuple:
        """The cubes of step `step` → x, label, mask (samples.make_batch): each cube comes from
        the Blender pool with probability blender_mix (no extra draw when it is 0, so runs
        without Blender data see the batches they always saw)."""
        cfg = self.cfg
        n_b = int((torch.rand(cfg.batch, generator=gen) < cfg.blender_mix).sum()) if self.blender else 0
        parts = []
        if n_b < cfg.batch:
            parts.append(make_batch(self.at(step), cfg.batch - n_b, cfg.sample, gen, device))
        if n_b:
            parts.append(make_batch(self.blender.at(step), n_b, cfg.sample, gen, device))
        return tuple(torch.cat(p) for p in zip(*parts))


def batch_generator(cfg: TrainConfig, rank: int, step: int) -> torch.Generator:
    return torch.Generator().manual_seed((cfg.seed * 1_000_003 + rank) * 10_000_019 + step)


class BatchStream(torch.utils.data.IterableDataset):
    """The batches of steps start, start + 1, … (each a pure function of its step), made in
    a DataLoader worker process so that rendering overlaps the optimiser steps.
    Yields (step, x, label, mask, cumulative render seconds)."""

    def __init__(self, cfg: TrainConfig, rank: int, start: int, device="cpu"):
        self.cfg, self.rank, self.start, self.device = cfg, rank, start, device

    def __iter__(self):
        pool = ScenePool(self.cfg, self.rank, self.device)
        k = self.start
        while True:
            gen = batch_generator(self.cfg, self.rank, k)
            x, label, mask = pool.batch(k, gen, self.device)
            yield k, x, label, mask, pool.render_s
            k += 1


def batches(trainer, workers: int):
    """Iterator over (step, x, label, mask, render_s) from trainer.step on."""
    if workers <= 0 or trainer.data_device.type != "cpu":
        pool = trainer.pool
        k = trainer.step
        while True:
            gen = batch_generator(trainer.cfg, trainer.rank, k)
            yield (k, *pool.batch(k, gen, trainer.data_device), pool.render_s)
            k += 1
    ds = BatchStream(trainer.cfg, trainer.rank, trainer.step)
    yield from torch.utils.data.DataLoader(ds, batch_size=None, num_workers=workers, prefetch_factor=2)


def held_out_blender_scenes(cfg: TrainConfig) -> list[str]:
    """The Blender scenes the validation draws from (blender_samples.list_scenes, held out),
    or [] when the run draws no Blender cubes or none is held out."""
    if cfg.blender_mix <= 0 or not cfg.blender_data or cfg.blender_held_out <= 0:
        return []
    return list_scenes(cfg.blender_data, cfg.blender_held_out, which="held_out")


def validation_set(cfg: TrainConfig, device="cpu", per_scene: int = 4, first_seed: int = VAL_SEED):
    """cfg.val_cubes fixed held-out cubes: from the held-out Blender scenes when the run has
    some (held_out_blender_scenes, taken in turn, scene i's cubes drawn with seed
    first_seed + i), else from validation scenes of the renderer (seeds first_seed + i; every
    seed ≥ 10⁹ is a validation seed, never used for training; other tools take their own
    range above the trainer's): x (N, val_pairs, 6, s, s, s) float16, label, mask (N, s, s, s)."""
    scfg = SampleConfig(**{**cfg.sample.__dict__, "n_pairs": cfg.val_pairs})
    held = held_out_blender_scenes(cfg)
    xs, labels, masks = [], [], []
    i = 0
    while sum(len(x) for x in xs) < cfg.val_cubes:
        if held:
            if i >= 20 * len(held):
                raise ValueError(f"the held-out Blender scenes of {cfg.blender_data} yield no validation cubes")
            rs = load_scene(held[i % len(held)])  # one at a time: a scene's photos and depth maps are large
        else:
            rs = make_scene(first_seed + i, scfg, device)
        gen = torch.Generator().manual_seed(first_seed + i)
        cubes = [c for c in (sample_cube(rs, scfg, gen) for _ in range(per_scene)) if c is not None]
        cubes = cubes[: cfg.val_cubes - sum(len(x) for x in xs)]
        i += 1
        if not cubes:
            continue
        views = augmented_views(rs, scfg, gen, device)
        xs.append(cube_inputs(views, cubes, scfg, None).half())
        labels += [c.label[None] for c in cubes]
        masks += [c.mask[None] for c in cubes]
    return torch.cat(xs), torch.cat(labels).to(device), torch.cat(masks).to(device)


@torch.no_grad()
def validate(model, val, cfg: TrainConfig, runtime, chunk: int = 4) -> dict:
    x, label, mask = val
    was = model.training
    model.eval()
    counts = torch.zeros(4, dtype=torch.float64)
    loss_sum, n = 0.0, 0
    for i in range(0, len(x), chunk):
        p = fused_probability(model, x[i : i + chunk].float(), runtime)
        lb, mk = label[i : i + chunk].to(p.device), mask[i : i + chunk].to(p.device)
        loss_sum += float(balanced_bce(p, lb, mk, cfg.pos_weight)) * len(p)
        n += len(p)
        counts += surface_counts(p, lb, mk, cfg.tau).cpu()
    model.train(was)
    return {"val_loss": loss_sum / max(n, 1), **{f"val_{k}": v for k, v in prf(counts).items()}}


def trivial_baselines(val, cfg: TrainConfig) -> dict:
    """Scores of predictors that know nothing: all-surface (p = 1) and the constant prior."""
    x, label, mask = val
    ones = torch.ones(label.shape)
    prior = float((label & mask).sum() / mask.sum())
    return {
        "all_surface": prf(surface_counts(ones, label, mask, cfg.tau)),
        "constant_prior_loss": float(balanced_bce(torch.full(label.shape, prior), label, mask, cfg.pos_weight)),
        "best_constant_loss": float(balanced_bce(torch.full(label.shape, _best_constant(label, mask, cfg.pos_weight)), label, mask, cfg.pos_weight)),
    }


def _best_constant(label, mask, a) -> float:
    npos = float((label & mask).sum())
    nneg = float((~label & mask).sum())
    return a * npos / (a * npos + (1 - a) * nneg)


# ---------------------------------------------------------------------------------------------
# Optimisation


def schedule_progress(cfg: TrainConfig, step: int, hours: float = 0.0) -> float:
    """Fraction of the cosine schedule done: by steps, or by training hours when
    cfg.lr_hours > 0 (for a run that must end at a wall-clock deadline), counted from
    cfg.lr_start_hours."""
    if cfg.lr_hours > 0:
        span = cfg.lr_hours - cfg.lr_start_hours
        return min(1.0, max(0.0, hours - cfg.lr_start_hours) / span) if span > 0 else 1.0
    return min(1.0, (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup))


def learning_rate(cfg: TrainConfig, step: int, hours: float = 0.0) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    t = schedule_progress(cfg, step, hours)
    return cfg.lr * (cfg.lr_min_ratio + (1 - cfg.lr_min_ratio) * 0.5 * (1 + math.cos(math.pi * t)))


def make_optimizer(cfg: TrainConfig, model) -> torch.optim.Optimizer:
    if cfg.optimizer == "adam":
        return torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    return torch.optim.SGD(model.parameters(), lr=cfg.lr, momentum=cfg.momentum, nesterov=True, weight_decay=cfg.weight_decay)


def train_step(model, opt, x, label, mask, cfg: TrainConfig, runtime, step: int, hours: float = 0.0,
               hard: HardCubes | None = None) -> float:
    """One SGD step on the batch, and on hard.take()'s cubes with it when there is a hard pool;
    the batch (and the replayed cubes) then go back to the pool with their losses."""
    for g in opt.param_groups:
        g["lr"] = learning_rate(cfg, step, hours)
    if cfg.bn_frozen:  # every step: validate() puts the model back in training mode
        for m in model.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.eval()
    replay = hard.take() if hard is not None else None
    n_fresh = len(x)
    if replay is not None:
        x = torch.cat([x, replay[0].to(x)])
        label, mask = torch.cat([label, replay[1].to(label.device)]), torch.cat([mask, replay[2].to(mask.device)])
    p = fused_probability(model, x, runtime)
    label, mask = label.to(p.device), mask.to(p.device)
    loss = balanced_bce(p, label, mask, cfg.pos_weight)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    if hard is not None:
        per_cube = per_cube_loss(p, label, mask, cfg.pos_weight)
        hard.offer(x[:n_fresh], label[:n_fresh], mask[:n_fresh], per_cube[:n_fresh])
        if replay is not None:
            hard.offer(x[n_fresh:], label[n_fresh:], mask[n_fresh:], per_cube[n_fresh:], replay[3])
    return float(loss.detach())


class Trainer:
    """State of one training process (one rank)."""

    def __init__(self, cfg: TrainConfig, run_dir: str | None, device: str = "auto", rank: int = 0, world: int = 1,
                 distributed: bool = False, precision: str = "auto"):
        self.cfg, self.run_dir, self.rank, self.world = cfg, run_dir, rank, world
        self.runtime = choose_runtime(device, precision)
        torch.manual_seed(cfg.seed * 1000 + rank)
        self.net = SurfaceNet(SurfaceNetConfig(width=cfg.width, l5_channels=cfg.l5_channels))
        self.net = self.runtime.prepare_model(self.net)
        self.model = self.net
        if distributed:
            dev_ids = [self.runtime.device.index] if self.runtime.device.type == "cuda" else None
            self.model = torch.nn.parallel.DistributedDataParallel(self.net, device_ids=dev_ids)
        self.opt = make_optimizer(cfg, self.model)
        self.step = 0
        self.samples = 0
        self.elapsed = 0.0
        self.best_f = -1.0
        data_dev = self.runtime.device
        self.pool = ScenePool(cfg, rank, data_dev)
        self.data_device = data_dev
        self.hard = HardCubes(cfg.hard_pool, cfg.hard_per_step) if cfg.hard_per_step > 0 else None

    # checkpoints -------------------------------------------------------------------------
    def state(self) -> dict:
        return {
            "format": CKPT_FORMAT,
            "config": self.cfg.to_dict(),
            "model": {k: v.detach().cpu() for k, v in self.net.state_dict().items()},
            "optimizer": self.opt.state_dict(),
            "step": self.step,
            "samples": self.samples,
            "elapsed_s": self.elapsed,
            "best_f": self.best_f,
            "torch_rng": torch.get_rng_state(),
            **({"hard": self.hard.state_dict()} if self.hard is not None and len(self.hard) else {}),
        }

    def save(self, path: str) -> None:
        tmp = path + ".tmp"
        torch.save(self.state(), tmp)
        os.replace(tmp, path)

    def load(self, path: str) -> None:
        st = torch.load(path, map_location="cpu", weights_only=True)
        if st.get("format") != CKPT_FORMAT:
            raise ValueError(f"{path} is not a training checkpoint")
        self.net.load_state_dict(st["model"])
        self.opt.load_state_dict(st["optimizer"])
        self.step, self.samples, self.elapsed, self.best_f = st["step"], st["samples"], st["elapsed_s"], st["best_f"]
        torch.set_rng_state(st["torch_rng"])
        if self.hard is not None and "hard" in st:
            self.hard.load_state_dict(st["hard"])

    def init_from_weights(self, path: str) -> None:
        """Start from a weights file's network (same width and l5), e.g. to fine-tune the shipped
        SurfaceNet on a changed data mix; the optimiser and the schedule start afresh. A file
        narrower than the run is widened (widen.py: the wide network starts as the narrow one)."""
        net, _meta = load_weights(path)
        if net.config.width < self.cfg.width:
            widen(net.float(), self.net)
            return
        if net.config.width != self.cfg.width:
            raise ValueError(f"{path} has width {net.config.width}, the run {self.cfg.width}")
        if net.config.l5_channels != self.cfg.l5_channels:
            def channels(n):
                return f"{n} channels" if n else "the width's own channels"
            raise ValueError(f"{path} has an l5 of {channels(net.config.l5_channels)}, the run "
                             f"{channels(self.cfg.l5_channels)}: add --set l5_channels={json.dumps(net.config.l5_channels)}")
        self.net.load_state_dict({k: v.float() for k, v in net.state_dict().items()})

    # one step ----------------------------------------------------------------------------
    def next_batch(self):
        gen = batch_generator(self.cfg, self.rank, self.step)
        return self.pool.batch(self.step, gen, self.data_device)

    def step_once(self) -> float:
        x, label, mask = self.next_batch()
        loss = train_step(self.model, self.opt, x, label, mask, self.cfg, self.runtime, self.step, hard=self.hard)
        self.step += 1
        self.samples += self.cfg.batch * self.world
        return loss


def log(msg: str) -> None:
    print(time.strftime("%H:%M:%S ") + msg, flush=True)


class StepClock:
    """The training-hours clock (what lr_hours' cosine and the reports count): each step's wall
    time, except that a step taking more than PAUSE_FACTOR times the median of the recent ones
    counts as that much. A run stopped for a while (SIGSTOP, a suspended laptop, another job
    holding the cores) would otherwise age its schedule by the pause without learning."""

    PAUSE_FACTOR = 4.0
    WINDOW = 64

    def __init__(self):
        self.recent: collections.deque[float] = collections.deque(maxlen=self.WINDOW)

    def count(self, dt: float) -> float:
        """A step's wall time → the seconds it adds to the clock."""
        counted = min(dt, self.PAUSE_FACTOR * statistics.median(self.recent)) if len(self.recent) >= 8 else dt
        self.recent.append(dt)
        return counted


def fit(trainer: Trainer, steps: int, max_minutes: float | None = None, val=None, workers: int = 0) -> None:
    """Train until `steps` (total) or max_minutes of wall time; validate, checkpoint, log.
    workers > 0: make the batches in that many DataLoader processes (CPU only)."""
    cfg, main_rank = trainer.cfg, trainer.rank == 0
    run_dir = trainer.run_dir
    t_start = time.time()
    last_ckpt = time.time()
    window_t, window_n, window_loss, window_data = time.time(), 0, 0.0, 0.0
    render_s = window_render = 0.0
    stream = batches(trainer, workers)
    clock = StepClock()
    while trainer.step < steps:
        if cfg.lr_hours > 0 and trainer.elapsed / 3600 >= cfg.lr_hours:
            break
        if max_minutes is not None and time.time() - t_start > 60 * max_minutes:
            break
        t0 = time.time()
        k, x, label, mask, render_s = next(stream)
        assert k == trainer.step, (k, trainer.step)
        t_data = time.time() - t0
        loss = train_step(trainer.model, trainer.opt, x, label, mask, cfg, trainer.runtime, trainer.step,
                          trainer.elapsed / 3600, trainer.hard)
        trainer.step += 1
        trainer.samples += cfg.batch * trainer.world
        trainer.elapsed += clock.count(time.time() - t0)
        window_n += 1
        window_loss += loss
        window_data += t_data
        if main_rank and trainer.step % cfg.log_every == 0:
            w = time.time() - window_t
            log(
                f"step {trainer.step}/{steps} loss {window_loss / window_n:.4f} lr {learning_rate(cfg, trainer.step, trainer.elapsed / 3600):.4g} "
                f"{window_n * cfg.batch * trainer.world / w:.2f} cubes/s "
                f"({window_n * cfg.batch * cfg.sample.n_pairs * trainer.world / w:.1f} pairs/s, data {100 * window_data / w:.0f} %, "
                f"rendering {100 * (render_s - window_render) / w:.0f} %) "
                f"samples {trainer.samples} elapsed {trainer.elapsed / 60:.1f} min"
            )
            window_t, window_n, window_loss, window_data = time.time(), 0, 0.0, 0.0
            window_render = render_s
        if main_rank and run_dir and val is not None and (trainer.step % cfg.val_every == 0 or trainer.step == steps):
            tv = time.time()
            m = validate(trainer.net, val, cfg, trainer.runtime)
            m.update(step=trainer.step, samples=trainer.samples, train_hours=trainer.elapsed / 3600, time=time.strftime("%Y-%m-%dT%H:%M:%S"))
            improved = m["val_f"] > trainer.best_f
            if improved:
                trainer.best_f = m["val_f"]
                save_weights(os.path.join(run_dir, "best.pt"), trainer.net, meta={
                    "step": trainer.step, "samples": trainer.samples, "train_hours": trainer.elapsed / 3600,
                    "val_f": m["val_f"], "val_precision": m["val_precision"], "val_recall": m["val_recall"],
                    "val_loss": m["val_loss"], "s": cfg.sample.s, "tau": cfg.tau, "n_pairs": cfg.sample.n_pairs,
                })
            m["best"] = improved
            with open(os.path.join(run_dir, "metrics.jsonl"), "a") as f:
                f.write(json.dumps(m) + "\n")
            log(f"val step {trainer.step}: loss {m['val_loss']:.4f} P {m['val_precision']:.3f} R {m['val_recall']:.3f} "
                f"F {m['val_f']:.3f}{' (best)' if improved else ''} [{time.time() - tv:.0f} s]")
            trainer.save(os.path.join(run_dir, "last.pt"))
            last_ckpt = time.time()
        if main_rank and run_dir and time.time() - last_ckpt > 60 * cfg.ckpt_minutes:
            trainer.save(os.path.join(run_dir, "last.pt"))
            last_ckpt = time.time()
    if main_rank and run_dir:
        trainer.save(os.path.join(run_dir, "last.pt"))


# ---------------------------------------------------------------------------------------------
# CLI


def parse_args(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="surfacenet_addon train", description="Train SurfaceNet on generated scenes.")
    ap.add_argument("--config", help="JSON file of TrainConfig fields (defaults otherwise)")
    ap.add_argument("--out", required=True, help="run directory (checkpoints, metrics, best.pt)")
    ap.add_argument("--resume", action="store_true", help="continue from RUN_DIR/last.pt if it exists")
    ap.add_argument("--init", metavar="WEIGHTS", help="fine-tune: start a new run (step 0, fresh optimiser) from these "
                    "SurfaceNet weights (weights.save_weights), e.g. the shipped ones; ignored when resuming")
    ap.add_argument("--steps", type=int, help="total steps (overrides the config)")
    ap.add_argument("--width", type=float, help="network width multiplier (overrides the config)")
    ap.add_argument("--device", default="auto", help="auto | cpu | cuda | cuda:N | mps")
    ap.add_argument("--precision", default="auto", choices=["auto", "fp32", "bf16", "fp16"],
                    help="auto: the best precision the device runs natively (bf16 on AMX CPUs, fp32 on AVX2)")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = all cores)")
    ap.add_argument("--workers", type=int, default=1, help="data processes (CPU; 0 = make batches in the training process)")
    ap.add_argument("--max-minutes", type=float, help="stop after this much wall time (single process only)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=JSON", help="override a config field, e.g. lr=0.01 or sample.n_pairs=6")
    ap.add_argument("--export", metavar="WEIGHTS", help="write RUN_DIR/last.pt's network as a weights file (fp16, like "
                    "the shipped one; what --weights and the suite take) and exit: no training")
    return ap.parse_args(argv)


def export_checkpoint(ckpt: str, out: str) -> dict:
    """A training checkpoint's network → a weights file (weights.save_weights, fp16), so that any
    step can be scored or shipped, not only the best.pt the trainer's own validation picked.
    Returns the meta written with it (step, samples, training hours)."""
    st = torch.load(ckpt, map_location="cpu", weights_only=True)
    if not isinstance(st, dict) or st.get("format") != CKPT_FORMAT:
        raise ValueError(f"{ckpt} is not a training checkpoint")
    net = SurfaceNet(SurfaceNetConfig.from_dict(st["config"]))
    net.load_state_dict(st["model"])
    meta = {"step": st["step"], "samples": st["samples"], "train_hours": st["elapsed_s"] / 3600,
            "s": st["config"]["sample"]["s"], "n_pairs": st["config"]["sample"]["n_pairs"], "source": os.path.abspath(ckpt)}
    save_weights(out, net, meta=meta)
    return meta


def _apply_overrides(d: dict, sets: list[str]) -> dict:
    for item in sets:
        key, _, val = item.partition("=")
        target = d
        *path, leaf = key.split(".")
        for k in path:
            target = target[k]
        target[leaf] = json.loads(val)
    return d


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    if args.export:
        ckpt = os.path.join(args.out, "last.pt")
        if not os.path.exists(ckpt):
            print(f"no checkpoint to export: {ckpt} does not exist", file=sys.stderr)
            return 2
        meta = export_checkpoint(ckpt, args.export)
        print(f"wrote {args.export} (step {meta['step']}, {meta['samples']:,} cubes, {meta['train_hours']:.2f} h)")
        return 0
    if args.threads:
        torch.set_num_threads(args.threads)
    # torchrun sets WORLD_SIZE / RANK / LOCAL_RANK / MASTER_ADDR / MASTER_PORT
    distributed = "WORLD_SIZE" in os.environ
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    device = args.device
    if distributed:
        import torch.distributed as dist

        backend = "nccl" if (device.startswith("cuda") or (device == "auto" and torch.cuda.is_available())) else "gloo"
        dist.init_process_group(backend)
        if backend == "nccl":
            local = int(os.environ.get("LOCAL_RANK", "0"))
            torch.cuda.set_device(local)
            device = f"cuda:{local}"
    os.makedirs(args.out, exist_ok=True)
    cfg_path = os.path.join(args.out, "config.json")
    ckpt = os.path.join(args.out, "last.pt")
    if args.resume and os.path.exists(ckpt):
        d = torch.load(ckpt, map_location="cpu", weights_only=True)["config"]
    elif args.config:
        with open(args.config) as f:
            d = json.load(f)
    else:
        d = TrainConfig().to_dict()
    d = TrainConfig.from_dict(d).to_dict()
    if args.steps:
        d["steps"] = args.steps
    if args.width:
        d["width"] = args.width
    cfg = TrainConfig.from_dict(_apply_overrides(d, args.set))
    trainer = Trainer(cfg, args.out, device, rank, world, distributed, precision=args.precision)
    if args.resume and os.path.exists(ckpt):
        trainer.load(ckpt)
        log(f"resumed from {ckpt} at step {trainer.step}")
    elif args.init:
        trainer.init_from_weights(args.init)
        log(f"initialised from {args.init}")
    if rank == 0:
        with open(cfg_path, "w") as f:
            json.dump(cfg.to_dict(), f, indent=1)
        log(f"runtime {trainer.runtime.describe()} threads {torch.get_num_threads()} world {world} "
            f"params {sum(p.numel() for p in trainer.net.parameters()) / 1e6:.2f} M config {json.dumps(cfg.to_dict())}")
    val = None
    if rank == 0:
        t0 = time.time()
        val = validation_set(cfg, trainer.data_device)
        held = held_out_blender_scenes(cfg)
        source = f"{len(held)} held-out Blender scenes" if held else "the renderer's validation scenes"
        log(f"validation set: {len(val[0])} cubes from {source} in {time.time() - t0:.0f} s; "
            f"trivial predictors {json.dumps(trivial_baselines(val, cfg))}")
    fit(trainer, cfg.steps, None if distributed else args.max_minutes, val, args.workers)
    if distributed:
        import torch.distributed as dist

        dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
