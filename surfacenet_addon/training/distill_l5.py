"""A slimmer l5 for a trained SurfaceNet, distilled from its own l5 (issue 21: less work per cube).

l5 (two 3³ convolutions at full resolution on the four side outputs) is about two thirds of
the network's FLOPs at width 0.5 (bench.network_flops). Everything before it (l1-l4 and the
side layers) is kept as it is and frozen; a new l5 with fewer channels is started from the
teacher's most important channels and trained to give the teacher's probabilities on the
teacher's own side outputs. No labels are used: the student learns the teacher's function,
so it can only match the teacher (its F is chosen on the suite's dev half like any weights).

    python -m surfacenet_addon.training.distill_l5 --teacher surfacenet_addon/weights/surfacenet.pt \
        --out runs/distill --l5 24 --blender-data runs/blender_data --minutes 60 [--resume]

Cubes come from the training streams (training/train.py's ScenePool: Blender scenes from
--blender-data, else the torch renderer), never from the validation suite or ../shared; the
validation cubes from the scenes those streams hold out.
Resumable: OUT/last.pt (every few minutes and at the end), OUT/student.pt is the weights file.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import torch
import torch.nn.functional as F

from ..network.surfacenet import SurfaceNet, SurfaceNetConfig
from ..network.weights import load_weights, save_weights
from .config import TrainConfig
from .train import ScenePool, batch_generator, validation_set

CKPT_FORMAT = "surfacenet-distill-l5"


def side_outputs(net: SurfaceNet, x: torch.Tensor) -> torch.Tensor:
    """What the teacher's l5 reads, shared by teacher and student (SurfaceNet.side_outputs)."""
    return net.side_outputs(x)


def head_logits(net: SurfaceNet, sides: torch.Tensor) -> torch.Tensor:
    return net.y(net.l5(sides))


def _bn_scale(bn: torch.nn.BatchNorm3d) -> torch.Tensor:
    return (bn.weight / torch.sqrt(bn.running_var + bn.eps)).abs()


def pruned_student(teacher: SurfaceNet, l5: int) -> SurfaceNet:
    """A copy of teacher whose l5 has `l5` channels, started from the teacher's channels that
    matter most: a hidden channel's importance is the norm of the weights that make it times
    the norm of the (BN-scaled) weights that read it."""
    c_in = teacher.config.channels()["l5"]
    if not 1 <= l5 <= c_in:
        raise ValueError(f"l5 must be in 1..{c_in} (the teacher's l5), got {l5}")
    cfg = SurfaceNetConfig(width=teacher.config.width, l5_channels=l5)
    student = SurfaceNet(cfg)
    state = {k: v for k, v in teacher.state_dict().items() if not k.startswith(("l5.", "y."))}
    student.load_state_dict(state, strict=False)
    (bn1, conv1), (bn2, conv2), (bn3, conv3) = teacher.l5[0], teacher.l5[2], teacher.y
    w1, w2, w3 = conv1.weight.detach(), conv2.weight.detach(), conv3.weight.detach()
    # channels of the first l5 layer (read by the second), then of the second (read by y)
    imp1 = w1.flatten(1).norm(dim=1) * (w2 * _bn_scale(bn2)[None, :, None, None, None]).transpose(0, 1).flatten(1).norm(dim=1)
    keep1 = torch.sort(torch.topk(imp1, l5).indices).values
    imp2 = w2[:, keep1].flatten(1).norm(dim=1) * (w3[0, :, 0, 0, 0] * _bn_scale(bn3)).abs()
    keep2 = torch.sort(torch.topk(imp2, l5).indices).values
    with torch.no_grad():
        sb1, sc1 = student.l5[0]
        sb1.load_state_dict(bn1.state_dict())
        sc1.weight.copy_(w1[keep1])
        sc1.bias.copy_(conv1.bias[keep1])
        sb2, sc2 = student.l5[2]
        for name in ("weight", "bias", "running_mean", "running_var"):
            getattr(sb2, name).copy_(getattr(bn2, name)[keep1])
        sc2.weight.copy_(w2[keep2][:, keep1])
        sc2.bias.copy_(conv2.bias[keep2])
        sb3, sc3 = student.y
        for name in ("weight", "bias", "running_mean", "running_var"):
            getattr(sb3, name).copy_(getattr(bn3, name)[keep2])
        sc3.weight.copy_(w3[:, keep2])
        sc3.bias.copy_(conv3.bias)
    return student


def distill_loss(student_logits: torch.Tensor, teacher_logits: torch.Tensor, alpha: float = 0.9) -> torch.Tensor:
    """BCE of the student's probability against the teacher's, each voxel weighted
    alpha·p + (1 − alpha)·(1 − p) by the teacher's p, so that the few voxels the teacher
    calls surface weigh as much as the many it calls empty (the training loss's balance)."""
    p = torch.sigmoid(teacher_logits)
    w = alpha * p + (1 - alpha) * (1 - p)
    bce = F.binary_cross_entropy_with_logits(student_logits, p, reduction="none")
    return (w * bce).sum() / w.sum()


def agreement(student_logits: torch.Tensor, teacher_logits: torch.Tensor, tau: float) -> dict:
    """How far the student's surface (p ≥ τ) is from the teacher's: the share of voxels either
    calls surface on which they disagree, and the mean |Δp| where the teacher's p ≥ 0.05."""
    ps, pt = torch.sigmoid(student_logits), torch.sigmoid(teacher_logits)
    a, b = ps >= tau, pt >= tau
    either = (a | b).sum().clamp_min(1)
    near = pt >= 0.05
    return {"disagree": float((a ^ b).sum() / either),
            "mean_abs_dp": float((ps - pt).abs()[near].mean()) if near.any() else 0.0}


def _lr(t: float, peak: float, floor: float = 0.01) -> float:
    """Cosine from peak to floor·peak over the run's fraction t in [0, 1]."""
    return peak * (floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * min(1.0, max(0.0, t)))))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--teacher", required=True, help="weights file of the trained network")
    p.add_argument("--out", required=True, help="run folder (last.pt, student.pt, log.jsonl)")
    p.add_argument("--l5", type=int, required=True, help="channels of the student's l5")
    p.add_argument("--blender-data", default="", help="Blender training scenes (datagen/); default: the torch renderer")
    p.add_argument("--minutes", type=float, default=60.0, help="training minutes of the whole run (its cosine)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--batch", type=int, default=4, help="cubes per step (2 view pairs each)")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--seed", type=int, default=21)
    p.add_argument("--resume", action="store_true")
    a = p.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    os.makedirs(a.out, exist_ok=True)
    teacher, meta = load_weights(a.teacher)
    teacher.eval()
    for q in teacher.parameters():
        q.requires_grad_(False)
    student = pruned_student(teacher, a.l5)
    student.eval()  # BN statistics stay the teacher's; only l5 and y learn
    params = [q for n, q in student.named_parameters() if n.startswith(("l5.", "y."))]
    for n, q in student.named_parameters():
        q.requires_grad_(n.startswith(("l5.", "y.")))
    opt = torch.optim.Adam(params, lr=a.lr)
    step, elapsed = 0, 0.0
    ckpt = os.path.join(a.out, "last.pt")
    if a.resume and os.path.exists(ckpt):
        st = torch.load(ckpt, map_location="cpu", weights_only=True)
        if st.get("format") != CKPT_FORMAT or st["l5"] != a.l5:
            raise SystemExit(f"{ckpt} is not a distillation checkpoint of l5 = {a.l5}")
        student.load_state_dict(st["model"])
        opt.load_state_dict(st["optimizer"])
        step, elapsed = st["step"], st["elapsed_s"]
    cfg = TrainConfig(width=teacher.config.width, batch=a.batch, seed=a.seed, blender_data=a.blender_data,
                      blender_mix=1.0 if a.blender_data else 0.0)
    pool = ScenePool(cfg, 0)
    # held-out cubes, (16, pairs, 6, s, s, s): of the held-out Blender scenes with --blender-data
    # (TrainConfig.blender_held_out; the pool never trains on them), else of the renderer's
    val_x = validation_set(cfg)[0][:16]
    with torch.no_grad():
        vx = val_x.reshape(-1, *val_x.shape[2:]).float()
        v_sides = side_outputs(teacher, vx)
        v_teacher = head_logits(teacher, v_sides)

    def save():
        state = {"format": CKPT_FORMAT, "l5": a.l5, "model": student.state_dict(), "optimizer": opt.state_dict(),
                 "step": step, "elapsed_s": elapsed, "teacher": os.path.abspath(a.teacher)}
        torch.save(state, ckpt + ".tmp")
        os.replace(ckpt + ".tmp", ckpt)
        out_meta = {**meta, "distilled_from": os.path.basename(a.teacher), "distill_step": step,
                    "distill_cubes": step * a.batch, "distill_hours": round(elapsed / 3600, 3)}
        save_weights(os.path.join(a.out, "student.pt"), student, meta=out_meta)

    log_path = os.path.join(a.out, "log.jsonl")
    last_save = time.time()
    total_s = a.minutes * 60
    while elapsed < total_s:
        t0 = time.time()
        x, _label, _mask = pool.batch(step, batch_generator(cfg, 0, step), torch.device("cpu"))
        x = x.reshape(-1, *x.shape[2:]).float()  # cubes are stored as fp16
        with torch.no_grad():
            sides = side_outputs(teacher, x)
            target = head_logits(teacher, sides)
        for g in opt.param_groups:
            g["lr"] = _lr(elapsed / total_s, a.lr)
        loss = distill_loss(head_logits(student, sides), target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        elapsed += time.time() - t0
        if step % 20 == 0:
            with torch.no_grad():
                agree = agreement(head_logits(student, v_sides), v_teacher, 0.6)
            row = {"step": step, "cubes": step * a.batch, "minutes": round(elapsed / 60, 2), "loss": round(float(loss.detach()), 5),
                   "lr": opt.param_groups[0]["lr"], **{k: round(v, 5) for k, v in agree.items()}}
            with open(log_path, "a") as f:
                f.write(json.dumps(row) + "\n")
            print(json.dumps(row), flush=True)
        if time.time() - last_save > 180:
            save()
            last_save = time.time()
    save()
    print(f"wrote {os.path.join(a.out, 'student.pt')} after {step} steps", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
