"""Training of the learned view selection (paper sec. 4.1 and 5), in three stages, on the
project's generated scenes (scene_generator + renderer, seeds VIEW_PAIR_SEED + i, a range
SurfaceNet training never draws; held-out checks use seeds ≥ HELD_OUT_SEED):

1. e(·), the triplet embedding (embedding.py). A triplet is a surface point (a random
   rendered pixel back-projected) seen unoccluded by views a and b: the anchor and positive
   are its patches in a and b; the negative is the patch of a third visible view (possibly a
   or b) shifted by 1/4 to 3/4 of the patch side. Augmentation: per-patch illumination
   (gain, tint, gamma), Gaussian noise, rotation (σ 10°), scale (±15 %), translation (±1/16
   of the side for anchor and positive). Loss: triplet margin on the L2 distance.
2. The logistic model on d (rejection.py). Positives: pairs that both see the surface at
   the cube centre; negatives: pairs where one view is occluded, or whose cube is empty
   (centre 0.6–1.5 cube edges off the surface and no surface inside the cube), fitted with
   the smallest positive class weight for which ≥ 99.5 % of held-out cubes that hold
   surface (centre within ±0.4 edge of a surface point) keep a similar candidate pair. The
   cube rule is then calibrated where the pipeline uses it: on held-out ring scenes
   (CALIBRATION_SCENES, the pipeline's tiling and candidate pairs), N_min ∈ {1, 2, 3} and
   the distance d_max at which p = 0.5 are chosen to skip the most empty cubes while no cube
   holding surface (a reference point in its core) is lost, plus a margin of 0.05 on d_max;
   the fitted slope is kept, the bias moved.
3. r(θ, d, e_i, e_j) (weighting.py), after SurfaceNet and e: for training cubes (the
   SurfaceNet training distribution: centre within ±1/4 cube of a surface point, axis-aligned
   grids), K candidate pairs among all views the cube projects into (occluded ones included)
   with θ in the candidate range; SurfaceNet (the best checkpoint, weights.load_weights)
   predicts each pair once; r is trained so that the softmax-weighted mean of the K
   predictions minimises SurfaceNet's own class-balanced cross-entropy. Without a SurfaceNet
   checkpoint, a proxy replaces the predictions: each pair's "prediction" is the visibility
   of the cube's surface voxels in both views (1 where both see it, 0.5 elsewhere on the
   surface, 0 off it), which rewards pairs without occlusion — documented in the weights'
   meta as target "visibility-proxy". Last, the softmax temperature of the fusion weights is
   chosen on every other held-out cube (calibrate_temperature) and the fusion figures are
   reported on the others.

    nice -n 19 python -m surfacenet_addon.training.view_pairs_training OUT.pt \
        [--surfacenet runs/main/best.pt] [--minutes 8] [--scenes 40] [--r-cubes 240]

Writes OUT.pt (models.save_view_pair_weights, fp16) and OUT.json (the figures).
Checkpoints the embedding every minute to OUT.embedding.ckpt (resumed with --resume).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

from ..view_selection.weighting import PairWeightConfig, PairWeightNet, cube_softmax
from ..view_selection.rejection import RejectionModel
from .rejection_fit import fit_logistic
from ..view_selection.embedding import EmbeddingConfig, PatchSampler, ViewEmbedding, embed
from ..view_selection.models import ViewPairModels, save_view_pair_weights
from ..view_selection.geometric import PairRule
from .samples import Cube, RenderedScene, SampleConfig, _local_grid, augmented_views, cube_inputs, in_image, make_scene, visibility
from .renderer import Renders
from .scene_generator import distance_estimate, random_rig, random_scene
from ..run_config import Params

VIEW_PAIR_SEED = 5_000_000
HELD_OUT_SEED = 960_000
S = 32  # cube edge in voxels (the shipped SurfaceNet's)


def log(msg: str) -> None:
    print(time.strftime("%H:%M:%S ") + msg, flush=True)


# ---------------------------------------------------------------------------------------------
# Scenes and surface points


def scene_config() -> SampleConfig:
    return SampleConfig(max_views=8, image_sizes=((128, 96), (112, 112), (128, 128)))


def cached_scene(seed: int, cache_dir: str | None) -> RenderedScene:
    """make_scene(seed), with the renders kept in cache_dir/SEED.pt (images and depth only;
    the scene and rig are pure functions of the seed) so that later stages do not render
    again."""
    cfg = scene_config()
    tag = f"{cfg.max_views}v" + "_".join(f"{w}x{h}" for w, h in cfg.image_sizes)
    path = os.path.join(cache_dir, f"{seed}_{tag}.pt") if cache_dir else None
    if path and os.path.exists(path):
        r = torch.load(path, weights_only=True)
        scene = random_scene(seed)
        rig = random_rig(seed, max_views=cfg.max_views, sizes=cfg.image_sizes)
        # the 3×3 pooled depth exactly as samples.render_scene makes it
        fin = torch.isfinite(r["depth"])
        d = torch.where(fin, r["depth"], torch.full_like(r["depth"], -1.0))
        dp = F.max_pool2d(d[:, None], 3, 1, 1)[:, 0]
        dp = torch.where(dp < 0, torch.full_like(dp, 1e6), dp)
        return RenderedScene(scene, rig, Renders(r["images"], r["depth"]), dp)
    rs = make_scene(seed, cfg)
    if path:
        os.makedirs(cache_dir, exist_ok=True)
        torch.save({"images": rs.renders.images, "depth": rs.renders.depth}, path + ".tmp")
        os.replace(path + ".tmp", path)
    return rs


class PatchScene:
    """One rendered scene with its (illumination-augmented) views, a patch sampler and a
    pool of surface points with the views that see each of them."""

    def __init__(self, seed: int, n_points: int = 400, footprint=(1.0, 4.0), cache_dir: str | None = None,
                 rendered: RenderedScene | None = None):
        cfg = scene_config()
        self.seed = seed
        self.rs: RenderedScene = rendered if rendered is not None else cached_scene(seed, cache_dir)
        gen = torch.Generator().manual_seed(seed + 1)
        self.views = augmented_views(self.rs, cfg, gen)
        self.sampler = PatchSampler(self.views)
        rig, depth = self.rs.rig, self.rs.renders.depth
        V = len(rig)
        vv, pp = [], []
        for v in range(V):
            hits = torch.isfinite(depth[v].reshape(-1)).nonzero().squeeze(1)
            if len(hits):
                k = hits[torch.randint(0, len(hits), (n_points // V + 1,), generator=gen)]
                vv.append(torch.full_like(k, v))
                pp.append(k)
        vv, pp = torch.cat(vv), torch.cat(pp)
        z = depth.reshape(V, -1)[vv, pp].double()
        u, v_ = (pp % rig.width).double() + 0.5, (pp // rig.width).double() + 0.5
        xc = torch.einsum("nij,nj->ni", torch.linalg.inv(rig.K[vv]), torch.stack([u, v_, torch.ones_like(u)], 1)) * z[:, None]
        self.points = torch.einsum("nji,nj->ni", rig.R[vv], xc - rig.t[vv])  # Rᵀ (x − t)
        fp = torch.exp(math.log(footprint[0]) + (math.log(footprint[1]) - math.log(footprint[0])) * torch.rand(len(z), generator=gen, dtype=torch.float64))
        self.voxel = fp * z / rig.K[vv, 0, 0]
        self.edge = self.voxel * S
        self.visible = visibility(self.rs, self.points, 2.0 * self.voxel).T  # (N, V)
        self.inimage = in_image(self.rs, self.points).T
        self.cam = rig.centers
        ang = self.angles(self.points)
        rule = PairRule()
        self.pair_ok = (self.visible[:, :, None] & self.visible[:, None, :] & (ang >= rule.min_angle) & (ang <= rule.max_angle))
        """(N, V, V): both views see the point and their angle is in the candidate range."""

    def angles(self, pts: torch.Tensor) -> torch.Tensor:
        """(N, 3) → (N, V, V) degrees between the views' rays to each point."""
        r = pts[:, None, :] - self.cam[None]
        r = r / r.norm(dim=-1, keepdim=True)
        return torch.rad2deg(torch.acos((r @ r.transpose(1, 2)).clamp(-1, 1)))


def _choice(mask_row: torch.Tensor, gen, k: int = 1):
    idx = mask_row.nonzero().squeeze(1)
    return idx[torch.randint(0, len(idx), (k,), generator=gen)]


def augment_fn(gen: torch.Generator):
    """Per-patch illumination and noise: raw (N, 3, P, P) in [0, 1] → same."""

    def f(raw):
        N = raw.shape[0]
        gain = 1 + 0.25 * (torch.rand(N, 1, 1, 1, generator=gen) * 2 - 1)
        tint = 1 + 0.1 * (torch.rand(N, 3, 1, 1, generator=gen) * 2 - 1)
        gamma = torch.exp(0.25 * (torch.rand(N, 1, 1, 1, generator=gen) * 2 - 1))
        sig = 0.03 * torch.rand(N, 1, 1, 1, generator=gen)
        out = raw.clamp(0, 1) ** gamma * gain * tint
        return out + sig * torch.randn(raw.shape, generator=gen)

    return f


def triplets(sc: PatchScene, n: int, gen: torch.Generator, augment: bool = True):
    """n triplets of patches from one scene → anchor, positive, negative (n, 4, P, P).
    Anchor and positive views form a pair the pipeline could choose (both see the point,
    angle within the candidate range); the negative's view is any view that sees it."""
    V = sc.visible.shape[1]
    flat = sc.pair_ok.reshape(len(sc.points), -1)
    idx = flat.any(1).nonzero().squeeze(1)
    if len(idx) == 0:
        return None
    pts = idx[torch.randint(0, len(idx), (n,), generator=gen)]
    va, vp, vn = [], [], []
    for i in pts.tolist():
        q = int(_choice(flat[i], gen)[0])
        va.append(q // V)
        vp.append(q % V)
        vn.append(int(_choice(sc.visible[i], gen)[0]))
    view = torch.tensor(va + vp + vn)
    P3 = pts.repeat(3)
    m = len(pts)
    jit = (torch.rand(3 * m, 2, generator=gen) * 2 - 1) / 16
    ang = torch.rand(3 * m, generator=gen) * 2 * math.pi
    mag = 0.25 + 0.5 * torch.rand(m, generator=gen)
    jit[2 * m :] += torch.stack([torch.cos(ang[2 * m :]), torch.sin(ang[2 * m :])], 1) * mag[:, None]
    rot = torch.randn(3 * m, generator=gen) * math.radians(10) if augment else None
    scale = torch.exp(0.15 * (torch.rand(3 * m, generator=gen) * 2 - 1)) if augment else None
    x, _ = sc.sampler.patches(sc.points[P3], view, sc.edge[P3], shift=jit, angle=rot, scale=scale,
                              augment=augment_fn(gen) if augment else None)
    return x[:m], x[m : 2 * m], x[2 * m :]


def triplet_accuracy(net, scenes, n_per_scene: int = 64, seed: int = 0) -> dict:
    """Fraction of held-out triplets with d(anchor, positive) < d(anchor, negative), and the
    mean distances (no augmentation but the negative shift)."""
    gen = torch.Generator().manual_seed(seed)
    dp, dn = [], []
    for sc in scenes:
        t = triplets(sc, n_per_scene, gen, augment=False)
        if t is None:
            continue
        a, p, n = (embed(net, x) for x in t)
        dp.append((a - p).norm(dim=1))
        dn.append((a - n).norm(dim=1))
    dp, dn = torch.cat(dp), torch.cat(dn)
    return {"triplet_accuracy": float((dp < dn).float().mean()), "d_pos_mean": float(dp.mean()), "d_neg_mean": float(dn.mean()), "n": len(dp)}


def train_embedding(net, scenes, minutes: float, ckpt: str | None, batch: int = 48, lr: float = 2e-3, margin: float = 0.4,
                    val_scenes=None, state=None) -> dict:
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    step = 0
    if state:
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        step = state["step"]
    gen = torch.Generator().manual_seed(1234 + step)
    net.train()
    t0 = last = time.time()
    losses = []
    while time.time() - t0 < 60 * minutes:
        sc = scenes[int(torch.randint(0, len(scenes), (1,), generator=gen))]
        t = triplets(sc, batch, gen)
        if t is None:
            continue
        a, p, n = t
        e = net(torch.cat([a, p, n]))
        ea, ep, en = e.split(len(a))
        loss = F.triplet_margin_loss(ea, ep, en, margin=margin)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss))
        step += 1
        if step % 25 == 0:
            log(f"embedding step {step} loss {np.mean(losses[-25:]):.4f}")
        if ckpt and time.time() - last > 60:
            torch.save({"model": net.state_dict(), "optimizer": opt.state_dict(), "step": step}, ckpt + ".tmp")
            os.replace(ckpt + ".tmp", ckpt)
            last = time.time()
    net.eval()
    out = {"steps": step, "loss_last": float(np.mean(losses[-25:])) if losses else None}
    if val_scenes:
        out.update(triplet_accuracy(net, val_scenes))
    if ckpt:
        torch.save({"model": net.state_dict(), "optimizer": opt.state_dict(), "step": step}, ckpt)
    return out


# ---------------------------------------------------------------------------------------------
# Stage 2: the logistic model on d


def _pair_distance(net, sc: PatchScene, pts: torch.Tensor, edge: torch.Tensor, vi: torch.Tensor, vj: torch.Tensor) -> torch.Tensor:
    x, _ = sc.sampler.patches(torch.cat([pts, pts]), torch.cat([vi, vj]), torch.cat([edge, edge]))
    e = embed(net, x)
    return (e[: len(pts)] - e[len(pts) :]).norm(dim=1)


def _angle_ok(sc, pts, vi, vj, rule: PairRule):
    a = sc.angles(pts)[torch.arange(len(pts)), vi, vj]
    return (a >= rule.min_angle) & (a <= rule.max_angle)


def rejection_data(net, scenes, n_per_scene: int, gen, rule: PairRule = PairRule()):
    """d of positive pairs, occluded pairs and empty-cube pairs → (d, y, kind)."""
    ds, ys, kinds = [], [], []
    for sc in scenes:
        V = sc.visible.shape[1]
        N = len(sc.points)
        i = torch.randint(0, N, (n_per_scene,), generator=gen)
        vi = torch.randint(0, V, (n_per_scene,), generator=gen)
        vj = (vi + torch.randint(1, V, (n_per_scene,), generator=gen)) % V
        pts, edge = sc.points[i], sc.edge[i]
        ok = _angle_ok(sc, pts, vi, vj, rule) & sc.inimage[i, vi] & sc.inimage[i, vj]
        both = sc.visible[i, vi] & sc.visible[i, vj]
        one = sc.visible[i, vi] ^ sc.visible[i, vj]
        for sel, y, kind in ((ok & both, 1, 0), (ok & one, 0, 1)):
            if sel.any():
                ds.append(_pair_distance(net, sc, pts[sel], edge[sel], vi[sel], vj[sel]))
                ys.append(torch.full((int(sel.sum()),), y))
                kinds.append(torch.full((int(sel.sum()),), kind))
        # empty cubes
        dirn = torch.randn(n_per_scene, 3, generator=gen, dtype=torch.float64)
        dirn = dirn / dirn.norm(dim=1, keepdim=True)
        c = pts + dirn * edge[:, None] * (0.6 + 0.9 * torch.rand(n_per_scene, 1, generator=gen, dtype=torch.float64))
        dist = distance_estimate(sc.rs.scene, c.float(), band=float(edge.max())).double()
        img = in_image(sc.rs, c).T
        sel = (dist > 0.5 * math.sqrt(3) * edge) & img[torch.arange(n_per_scene), vi] & img[torch.arange(n_per_scene), vj]
        sel &= _angle_ok(sc, c, vi, vj, rule)
        if sel.any():
            ds.append(_pair_distance(net, sc, c[sel], edge[sel], vi[sel], vj[sel]))
            ys.append(torch.zeros(int(sel.sum())))
            kinds.append(torch.full((int(sel.sum()),), 2))
    return torch.cat(ds).numpy(), torch.cat(ys).numpy(), torch.cat(kinds).numpy()


def surface_cube_pairs(net, scenes, n_per_scene: int, gen, rule: PairRule = PairRule()):
    """Cubes that hold surface (centre within ±0.4 edge of a surface point per axis) → a list
    of per-cube arrays of candidate-pair distances."""
    out = []
    for sc in scenes:
        N, V = sc.visible.shape
        i = torch.randint(0, N, (n_per_scene,), generator=gen)
        c = sc.points[i] + (torch.rand(n_per_scene, 3, generator=gen, dtype=torch.float64) * 2 - 1) * 0.4 * sc.edge[i, None]
        img = in_image(sc.rs, c).T  # (n, V)
        ang = sc.angles(c)
        iu, ju = torch.triu_indices(V, V, 1)
        cand = img[:, iu] & img[:, ju] & (ang[:, iu, ju] >= rule.min_angle) & (ang[:, iu, ju] <= rule.max_angle)
        cc, qq = cand.nonzero(as_tuple=True)
        if len(cc) == 0:
            continue
        d = _pair_distance(net, sc, c[cc], sc.edge[i][cc], iu[qq], ju[qq])
        for k in range(n_per_scene):
            if bool(cand[k].any()):
                out.append(d[cc == k].numpy())
    return out


def fit_rejection(d, y, cube_d, target_recall: float = 0.995, n_min: int = 1):
    """The smallest positive class weight whose model keeps ≥ target_recall of the surface
    cubes (cube_d: per-cube candidate distances)."""
    best = None
    for pw in (0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995):
        coef, bias = fit_logistic(d, y, pos_weight=pw)
        m = RejectionModel(coef, bias, n_min=n_min, pos_weight=pw)
        kept = np.mean([(m.probability(x) >= 0.5).sum() >= n_min for x in cube_d])
        best = (m, float(kept))
        if kept >= target_recall:
            break
    return best


#: Held-out ring scenes the rejection rule is calibrated on, as the pipeline sees them
#: (seed, views, image size, voxel size); none is used by tests or benchmarks.
CALIBRATION_SCENES = ((900_201, 8, (96, 72), 0.03), (900_202, 16, (160, 120), 0.02),
                      (900_203, 8, (160, 120), 0.02), (900_204, 12, (128, 96), 0.025))


def calibration_rows(net, work_dir: str, scenes=CALIBRATION_SCENES, rule: PairRule = PairRule()):
    """Per cube of each calibration scene (synthetic_scene.write_scene, the pipeline's own
    tiling and candidate pairs): its surface voxel count and its three smallest candidate
    distances (9 where fewer candidates). → (C, 4) array [surface voxels, d1, d2, d3]."""
    from ..network.colored_voxel_cube import ViewStack
    from ..io.images import load_image
    from ..job import load_job
    from ..view_selection.weighting import candidate_pairs
    from ..pipeline import plan_cubes
    from ..view_selection.rejection import informative_pairs
    from .rejection_fit import surface_voxels_per_cube
    from .synthetic_scene import write_scene
    from ..view_selection.embedding import cube_view_embeddings
    from ..view_selection.geometric import cube_test_points, pair_angles, spread_views, view_coverage
    from ..geometry.volume import cube_margin

    rows = []
    for seed, n_views, size, vox in scenes:
        path = os.path.join(work_dir, f"cal_{seed}_{n_views}")
        if not os.path.exists(os.path.join(path, "job.json")):
            write_scene(path, seed=seed, n_views=n_views, size=size, voxel_size=vox)
        job = load_job(path)
        ref = np.load(os.path.join(path, "reference.npy"))
        grid, origins, _, _, _ = plan_cubes(job, rule)
        cams, s = job.cameras, job.cube_size
        K, R, t = (np.stack([getattr(c, k) for c in cams]) for k in ("K", "R", "t"))
        views = ViewStack([load_image(c.image_path) for c in cams], K, R, t)
        pts = cube_test_points(origins, grid.origin, grid.voxel_size, s)
        cov = torch.as_tensor(view_coverage(pts, K, R, t, np.array([[c.width, c.height] for c in cams], float)))
        ang = torch.as_tensor(pair_angles(pts[:, -1], np.stack([c.center for c in cams])))
        usable = torch.as_tensor(spread_views((cov >= rule.min_coverage).numpy(), cov.numpy(), ang.numpy(), rule.max_learned_views))
        cand, _, iu, ju = candidate_pairs(cov, ang, rule, usable)  # as the pipeline forms them
        emb, _, contrast = cube_view_embeddings(net, views, torch.as_tensor(pts[:, -1]), s * grid.voxel_size, usable)
        # pairs of flat patches never count as similar (rejection.informative_pairs)
        ok = cand & informative_pairs(contrast, iu, ju)
        d = torch.where(ok, (emb[:, iu] - emb[:, ju]).norm(dim=-1), torch.full(cand.shape, 9.0))
        d3 = torch.sort(d, 1).values[:, :3]
        d3 = torch.cat([d3, torch.full((len(d3), max(0, 3 - d3.shape[1])), 9.0)], 1)
        surf = surface_voxels_per_cube(origins, grid.origin, grid.voxel_size, s, cube_margin(s), ref, grid.shape)
        rows.append(np.concatenate([surf[:, None].astype(np.float64), d3.numpy()], 1))
    return np.concatenate(rows)


def calibrate_rule(model: RejectionModel, rows: np.ndarray, margin: float = 0.1, n_mins=(1,)) -> tuple[RejectionModel, dict]:
    """The (N_min ∈ n_mins, d_max) that skips the most empty calibration cubes while no cube
    holding surface is lost, with d_max raised by `margin` for safety; the fitted slope is
    kept and the bias moved so that p = 0.5 at d_max. → (model, figures).
    N_min = 1 only by default: larger N_min skipped a few more calibration cubes but lost
    surface cubes on other scenes (the margin it leaves is thinner)."""
    surf = rows[:, 0]
    n_cand = (rows[:, 1:] < 9).sum(1)  # candidates counted up to 3
    best = None
    for n_min in n_mins:
        k = np.clip(np.minimum(n_min, n_cand), 1, 3)  # rejection.reject_cubes' rule
        dn = rows[np.arange(len(rows)), k]
        need = dn[surf > 0].max() + margin  # every surface cube keeps n_min similar pairs
        skipped = float(((dn > need) & (surf == 0)).sum() / max((surf == 0).sum(), 1))
        if best is None or skipped > best[2] + 1e-9:
            best = (n_min, float(need), skipped)
    n_min, d_max, skipped = best
    out = RejectionModel(model.coef, -model.coef * d_max, n_min=n_min, pos_weight=model.pos_weight)
    return out, {"n_min": n_min, "d_max": d_max, "calibration_cubes": int(len(rows)),
                 "calibration_surface_cubes": int((surf > 0).sum()), "calibration_empty_skipped": skipped,
                 "fitted_d_max": model.d_max}


# ---------------------------------------------------------------------------------------------
# Stage 3: r(·)


def r_cubes(sc: PatchScene, n: int, K: int, gen, rule: PairRule = PairRule()):
    """Training cubes of one scene with K candidate pairs each → list of samples.Cube."""
    cubes = []
    N, V = sc.visible.shape
    iu, ju = torch.triu_indices(V, V, 1)
    for _ in range(4 * n):
        if len(cubes) == n:
            break
        i = int(torch.randint(0, N, (1,), generator=gen))
        vox = float(sc.voxel[i])
        centre = sc.points[i] + (torch.rand(3, generator=gen, dtype=torch.float64) * 2 - 1) * 0.25 * S * vox
        img = in_image(sc.rs, centre[None])[:, 0]
        ang = sc.angles(centre[None])[0, iu, ju]
        cand = (img[iu] & img[ju] & (ang >= rule.min_angle) & (ang <= rule.max_angle)).nonzero().squeeze(1)
        if len(cand) < 2:
            continue
        pick = cand[torch.randperm(len(cand), generator=gen)[:K]]
        if len(pick) < K:
            pick = torch.cat([pick, pick[torch.randint(0, len(pick), (K - len(pick),), generator=gen)]])
        pairs = torch.stack([iu[pick], ju[pick]], 1)
        centers = centre + _local_grid(S) * vox
        pts = centers.reshape(-1, 3)
        dist = distance_estimate(sc.rs.scene, pts.float(), band=2.0 * vox).double()
        label = dist < vox / 2
        if int(label.sum()) < 20:
            continue
        vis = visibility(sc.rs, pts, 1.5 * vox)
        pair_vis = vis[pairs[:, 0]] & vis[pairs[:, 1]]  # (K, N)
        mask = ~label | pair_vis.any(0)
        c = Cube(centers, vox, label.view(S, S, S), mask.view(S, S, S), pairs)
        c.pair_vis = pair_vis.view(K, S, S, S)
        c.centre = centre
        cubes.append(c)
    return cubes


def r_dataset(net, scenes, per_scene: int, K: int, surfacenet, runtime, gen, rule: PairRule = PairRule()):
    """Per cube: θ (K,), d (K,), e_i, e_j (K, dim), per-pair probabilities (K, s³) fp16,
    label, mask (s³,) bool, geometric score (K,) for the baseline."""
    data = []
    for sc in scenes:
        cubes = r_cubes(sc, per_scene, K, gen, rule)
        if not cubes:
            continue
        if surfacenet is not None:
            cfg = SampleConfig(s=S, n_pairs=K)
            probs = []
            for a in range(0, len(cubes), 2):
                x = cube_inputs(sc.views, cubes[a : a + 2], cfg, None)
                B = x.shape[0]
                with torch.inference_mode(), runtime.autocast():
                    y = surfacenet(runtime.prepare_input(x.reshape(B * K, 6, S, S, S))).float()
                probs.append(y.view(B, K, -1).half())
            probs = torch.cat(probs)
        else:
            probs = torch.stack([_proxy(c) for c in cubes]).half()
        for k, c in enumerate(cubes):
            vi, vj = c.pairs[:, 0], c.pairs[:, 1]
            ctr = c.centre[None].expand(K, 3)
            x, _ = sc.sampler.patches(torch.cat([ctr, ctr]), torch.cat([vi, vj]), torch.full((2 * K,), S * c.voxel, dtype=torch.float64))
            e = embed(net, x)
            ang = sc.angles(c.centre[None])[0, vi, vj]
            data.append({
                "theta": torch.deg2rad(ang).float(), "d": (e[:K] - e[K:]).norm(dim=1), "ei": e[:K], "ej": e[K:],
                "probs": probs[k], "label": c.label.reshape(-1), "mask": c.mask.reshape(-1), "angle_deg": ang.float(),
            })
    return data


def _proxy(c: Cube) -> torch.Tensor:
    """The visibility proxy of a pair's prediction (see the module docstring) → (K, s³)."""
    lab = c.label.reshape(1, -1).float()
    vis = c.pair_vis.reshape(c.pair_vis.shape[0], -1).float()
    return lab * (0.5 + 0.5 * vis)


def balanced_bce(p, label, mask, pos_weight: float = 0.96):
    p = p.clamp(1e-6, 1 - 1e-6)
    y = label.float()
    w = (pos_weight * y + (1 - pos_weight) * (1 - y)) * mask.float()
    l = -(y * torch.log(p) + (1 - y) * torch.log1p(-p))
    return (l * w).sum(-1) / w.sum(-1).clamp_min(1e-12)


def train_r(data, epochs: int = 300, lr: float = 3e-3, seed: int = 0, voxels: int = 4096,
            weight_decay: float = 0.0, holdout: float = 0.0):
    """Fit r on the cached per-pair predictions (voxel subsample per cube: all surface
    voxels of the loss mask first, the rest random). holdout > 0 keeps that fraction of the
    cubes out of the fit and returns r at the epoch where their fused loss was lowest (early
    stopping: r overfits a few hundred cubes); weight_decay is Adam's L2 term."""
    torch.manual_seed(seed)
    net = PairWeightNet(PairWeightConfig(dim=data[0]["ei"].shape[1]))
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    sub = []
    for d in data:
        idx = torch.nonzero(d["mask"]).squeeze(1)
        pos = idx[d["label"][idx]]
        neg = idx[~d["label"][idx]]
        neg = neg[torch.randperm(len(neg))[: max(0, voxels - len(pos))]]
        sub.append(torch.cat([pos, neg])[:voxels])
    n = min(len(s) for s in sub)
    sub = [s[:n] for s in sub]
    T = {k: torch.stack([d[k] for d in data]) for k in ("theta", "d", "ei", "ej")}
    probs = torch.stack([d["probs"][:, s].float() for d, s in zip(data, sub)])  # (B, K, n)
    label = torch.stack([d["label"][s] for d, s in zip(data, sub)])
    mask = torch.ones_like(label)
    cand = torch.ones(T["d"].shape, dtype=torch.bool)
    n_fit = len(data) - int(round(holdout * len(data))) if holdout > 0 else len(data)
    fit, held = slice(0, n_fit), slice(n_fit, len(data))

    def fused_loss(rows):
        w = cube_softmax(net(T["theta"][rows], T["d"][rows], T["ei"][rows], T["ej"][rows]), cand[rows])  # (B, K)
        return balanced_bce((w[:, :, None] * probs[rows]).sum(1), label[rows], mask[rows]).mean()

    best = (float("inf"), None, -1)
    for ep in range(epochs):
        loss = fused_loss(fit)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if n_fit < len(data) and ep % 5 == 0:
            with torch.no_grad():
                h = float(fused_loss(held))
            if h < best[0]:
                best = (h, {k: v.clone() for k, v in net.state_dict().items()}, ep)
        if ep % 100 == 0:
            log(f"r epoch {ep} loss {float(loss.detach()):.4f}" + (f" held-out {best[0]:.4f} (best at {best[2]})" if best[1] else ""))
    if best[1] is not None:
        net.load_state_dict(best[1])
        log(f"r: early stop at epoch {best[2]} (held-out loss {best[0]:.4f})")
    return net.eval()


def _dilate(v):
    return F.max_pool3d(v.float()[:, None], 3, 1, 1)[:, 0] > 0


def fused_f(data, weights_fn, nv: int, tau: float = Params.tau) -> float:
    """Per-voxel F (1-voxel tolerance, over the loss mask's surface voxels) of the fusion of
    nv pairs per cube, chosen and weighted by weights_fn(sample) → (K,) weights (0 = unused)."""
    c = torch.zeros(4, dtype=torch.float64)
    for d in data:
        w = weights_fn(d).float()
        top = torch.argsort(-w, stable=True)[:nv]
        ww = w[top]
        ww = ww / ww.sum().clamp_min(1e-12)
        p = (ww[:, None] * d["probs"][top].float()).sum(0).view(1, S, S, S)
        lab = d["label"].view(1, S, S, S)
        mk = d["mask"].view(1, S, S, S)
        pred = p > tau
        c += torch.stack([(pred & _dilate(lab)).sum(), pred.sum(), (lab & mk & _dilate(pred)).sum(), (lab & mk).sum()]).double()
    prec = float(c[0] / c[1]) if c[1] > 0 else 0.0
    rec = float(c[2] / c[3]) if c[3] > 0 else 0.0
    return 2 * prec * rec / (prec + rec) if prec + rec > 0 else 0.0


def geometric_score(angle_deg: torch.Tensor, rule: PairRule = PairRule()) -> torch.Tensor:
    """The geometric rule's angle bell (coverage is 1 for these cubes)."""
    return torch.exp(-0.5 * ((angle_deg - rule.best_angle) / rule.angle_sigma) ** 2)


def learned_weights(r_net, temperature: float | None = None):
    """weights_fn for fused_f: the softmax of r over a cube's K pairs, at r's configured
    temperature unless one is given."""
    t = r_net.config.temperature if temperature is None else temperature

    def weights(d):
        with torch.no_grad():
            return torch.softmax(r_net(d["theta"], d["d"], d["ei"], d["ej"]) / t, 0)

    return weights


TEMPERATURES = (1.0, 1.5, 2.0, 3.0, 4.0)


def calibrate_temperature(r_net, data, nv: int = 5, temperatures=TEMPERATURES,
                          tau: float = Params.tau) -> tuple[float, dict]:
    """The softmax temperature (of `temperatures`) whose fusion of nv pairs gives the best
    fused_f at τ on data, and F for each. r's ranking does not depend on it, only how evenly
    the chosen pairs are averaged."""
    f = {t: fused_f(data, learned_weights(r_net, t), nv, tau) for t in temperatures}
    best = max(temperatures, key=lambda t: (f[t], -abs(t - 1.0)))
    return best, {str(t): v for t, v in f.items()}


def compare_fusion(r_net, data, nvs=(1, 3, 5, 6)) -> dict:
    """F of learned (top-N_v by r, weighted at r's temperature), learned pairs with the plain
    mean, geometric pairs with the plain mean, and random pairs with the plain mean."""
    gen = torch.Generator().manual_seed(0)
    rand = {id(d): torch.rand(len(d["d"]), generator=gen) for d in data}
    learned = learned_weights(r_net)

    def learned_mean(d):
        w = learned(d)
        return 1 + 1e-3 * w / w.max()  # ranking by w, weights ≈ 1

    out = {}
    for nv in nvs:
        out[str(nv)] = {
            "learned": fused_f(data, learned, nv),
            "learned_pairs_mean": fused_f(data, learned_mean, nv),
            "geometric_mean": fused_f(data, lambda d: 1 + 1e-3 * geometric_score(d["angle_deg"]), nv),
            "random_mean": fused_f(data, lambda d: 1 + 1e-3 * rand[id(d)], nv),
        }
    return out


# ---------------------------------------------------------------------------------------------


def fit_and_calibrate_rejection(net, scenes, val, out, report) -> RejectionModel:
    """Stage 2: the logistic model on d, fitted on half the training scenes and calibrated on
    the ring scenes next to OUT; its figures go into report["rejection"]."""
    gen = torch.Generator().manual_seed(7)
    d, y, kind = rejection_data(net, scenes[: max(1, len(scenes) // 2)], 200, gen)
    cube_d = surface_cube_pairs(net, val, 60, gen)
    rej, kept = fit_rejection(d, y, cube_d)
    rej, cal = calibrate_rule(rej, calibration_rows(net, os.path.dirname(os.path.abspath(out))))
    vd, vy, vk = rejection_data(net, val, 200, gen)
    p = rej.probability(vd) >= 0.5
    report["rejection"] = {
        **rej.to_dict(), "d_max": rej.d_max, "surface_cubes_kept_at_fit": kept, "surface_cubes": len(cube_d), "calibration": cal,
        "heldout_pairs": {"positive_similar": float(p[vy == 1].mean()), "occluded_similar": float(p[vk == 1].mean()) if (vk == 1).any() else None,
                          "empty_similar": float(p[vk == 2].mean()) if (vk == 2).any() else None,
                          "n": [int((vy == 1).sum()), int((vk == 1).sum()), int((vk == 2).sum())]},
    }
    log(f"rejection: {report['rejection']}")
    return rej


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m surfacenet_addon.training.view_pairs_training", description=__doc__.splitlines()[0])
    ap.add_argument("out", help="weights file to write (e.g. surfacenet_addon/weights/view_pairs.pt)")
    ap.add_argument("--scenes", type=int, default=40, help="training scenes")
    ap.add_argument("--val-scenes", type=int, default=6, help="held-out scenes")
    ap.add_argument("--minutes", type=float, default=8.0, help="embedding training time")
    ap.add_argument("--surfacenet", default="runs/main/best.pt", help="SurfaceNet weights for r (proxy target if absent)")
    ap.add_argument("--r-cubes", type=int, default=6, help="training cubes per scene for r")
    ap.add_argument("--r-pairs", type=int, default=8, help="candidate pairs per cube for r")
    ap.add_argument("--r-weight-decay", type=float, default=0.0, help="Adam's L2 term for r")
    ap.add_argument("--r-holdout", type=float, default=0.0,
                    help="fraction of r's training cubes kept out for early stopping (0: fixed 300 epochs)")
    ap.add_argument("--r-data", default=None, metavar="FILE",
                    help="keep r's training and test cubes (with SurfaceNet's predictions) here, and reuse them")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--scene-cache", default=None, help="folder keeping the renders between runs")
    ap.add_argument("--resume", action="store_true", help="continue the embedding from OUT.embedding.ckpt")
    ap.add_argument("--skip-embedding", action="store_true", help="use OUT.embedding.ckpt as it is")
    ap.add_argument("--embedding-from", default=None, metavar="FILE",
                    help="refit r only: keep e and the rejection model of this view-pair weights file "
                         "(e.g. the shipped one) and report its r beside the new one")
    ap.add_argument("--keep-r", action="store_true",
                    help="with --embedding-from and --r-data: keep that file's r as well and only choose "
                         "its softmax temperature on the held-out cubes")
    ap.add_argument("--recalibrate", action="store_true",
                    help="only redo the cube rule's calibration (stage 2, last step) of the weights in OUT")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    if a.recalibrate:
        from ..view_selection.models import load_view_pair_weights

        models = load_view_pair_weights(a.out)
        fitted = models.meta.get("rejection", {}).get("calibration", {}).get("fitted_d_max", models.rejection.d_max)
        models.rejection, cal = calibrate_rule(models.rejection, calibration_rows(models.embedding, os.path.dirname(os.path.abspath(a.out))))
        cal["fitted_d_max"] = fitted
        models.meta["rejection"] = {**models.meta.get("rejection", {}), **models.rejection.to_dict(), "d_max": models.rejection.d_max,
                                    "calibration": cal}
        save_view_pair_weights(a.out, models)
        log(f"recalibrated: {cal}")
        return 0
    torch.manual_seed(0)
    t_all = time.time()
    report: dict = {"args": vars(a)}

    t0 = time.time()
    scenes = [PatchScene(VIEW_PAIR_SEED + i, cache_dir=a.scene_cache) for i in range(a.scenes)]
    val = [PatchScene(HELD_OUT_SEED + i, cache_dir=a.scene_cache) for i in range(a.val_scenes)]
    log(f"{len(scenes)} training and {len(val)} held-out scenes rendered in {time.time() - t0:.0f} s")

    net = ViewEmbedding(EmbeddingConfig())
    ckpt = a.out + ".embedding.ckpt"
    state = torch.load(ckpt, weights_only=True) if (a.resume or a.skip_embedding) and os.path.exists(ckpt) else None
    previous = None
    if a.embedding_from:
        from ..view_selection.models import load_view_pair_weights

        previous = load_view_pair_weights(a.embedding_from)
        net, rej = previous.embedding, previous.rejection
        net.eval()
        report["embedding"] = previous.meta.get("embedding", {})
        report["rejection"] = previous.meta.get("rejection", {})
        log(f"e and the rejection model kept from {a.embedding_from}")
    elif a.skip_embedding and state:
        net.load_state_dict(state["model"])
        net.eval()
        report["embedding"] = {"steps": state["step"], **triplet_accuracy(net, val)}
    else:
        report["embedding"] = train_embedding(net, scenes, a.minutes, ckpt, val_scenes=val, state=state)
    log(f"embedding: {report['embedding']}")

    if previous is None:
        rej = fit_and_calibrate_rejection(net, scenes, val, a.out, report)

    surfacenet, runtime, target = None, None, "visibility-proxy"
    reuse = bool(a.r_data) and os.path.exists(a.r_data)  # SurfaceNet's predictions are in it already
    if a.surfacenet and os.path.exists(a.surfacenet) and not reuse:
        from ..network.runtime import choose_runtime
        from ..network.weights import load_weights

        runtime = choose_runtime("cpu")
        surfacenet, meta = load_weights(a.surfacenet)
        surfacenet = runtime.prepare_model(surfacenet)
        target = f"surfacenet:{a.surfacenet}"
        report["surfacenet_meta"] = meta
    t0 = time.time()
    gen = torch.Generator().manual_seed(11)
    n_train = max(1, len(scenes) * 3 // 4)
    if reuse:
        blob = torch.load(a.r_data, weights_only=True)
        train_data, test_data, target = blob["train"], blob["test"], blob["target"]
    else:
        train_data = r_dataset(net, scenes[:n_train], a.r_cubes, a.r_pairs, surfacenet, runtime, gen)
        test_data = r_dataset(net, val + scenes[n_train:], a.r_cubes, a.r_pairs, surfacenet, runtime, gen)
        if a.r_data:
            torch.save({"train": train_data, "test": test_data, "target": target}, a.r_data)
    log(f"r data: {len(train_data)} training, {len(test_data)} test cubes × {a.r_pairs} pairs in {time.time() - t0:.0f} s ({target})")
    if a.keep_r:
        if previous is None or not reuse:
            raise SystemExit("--keep-r needs --embedding-from and an existing --r-data file")
        r_net = previous.pair_weight
        report["pair_weight"] = {k: v for k, v in previous.meta.get("pair_weight", {}).items() if not k.startswith("temperature")}
    else:
        r_net = train_r(train_data, weight_decay=a.r_weight_decay, holdout=a.r_holdout)
        report["pair_weight"] = {"target": target, "train_cubes": len(train_data), "test_cubes": len(test_data),
                                 "pairs_per_cube": a.r_pairs, "f_train": compare_fusion(r_net, train_data, (3,))}
    # The temperature is chosen on half the held-out cubes; the figures come from the other half.
    calib, held = test_data[0::2], test_data[1::2]
    r_net.config = dataclasses.replace(r_net.config, temperature=1.0)
    f_t1 = compare_fusion(r_net, held)
    best_t, f_by_t = calibrate_temperature(r_net, calib)
    r_net.config = dataclasses.replace(r_net.config, temperature=best_t)
    report["pair_weight"].update({"temperature": best_t, "temperature_f_calibration_nv5": f_by_t,
                                  "temperature_target": target, "f_test_half": compare_fusion(r_net, held),
                                  "f_test_half_temperature_1": f_t1})
    if previous is not None and not a.keep_r:
        report["pair_weight"]["f_test_previous_r"] = compare_fusion(previous.pair_weight, held)
    log(f"r: {json.dumps(report['pair_weight'])}")

    report["seconds"] = round(time.time() - t_all, 1)
    models = ViewPairModels(net, r_net, rej, meta={k: report[k] for k in ("embedding", "rejection", "pair_weight")})
    save_view_pair_weights(a.out, models)
    with open(os.path.splitext(a.out)[0] + ".json", "w") as f:
        json.dump(report, f, indent=1, default=float)
    log(f"wrote {a.out} ({os.path.getsize(a.out) / 1e3:.0f} kB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
