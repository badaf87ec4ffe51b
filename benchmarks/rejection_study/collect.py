"""Per cube of Cycles scenes in enlarged boxes: candidate pair distances d, candidate mask,
ground-truth surface voxels (from the scene's triangles). For calibrating early rejection."""
import sys, copy, numpy as np, torch
from surfacenet_addon.job import load_job
from surfacenet_addon.pipeline import plan_cubes, _load_views
from surfacenet_addon.view_selection.geometric import PairRule, cube_test_points, pair_angles, view_coverage
from surfacenet_addon.network.colored_voxel_cube import ViewStack
from surfacenet_addon.view_selection.weighting import candidate_pairs
from surfacenet_addon.view_selection.embedding import cube_view_embeddings
from surfacenet_addon.view_selection.models import load_view_pair_weights
from surfacenet_addon.training.rejection_fit import surface_voxels_per_cube
from surfacenet_addon.geometry.volume import cube_margin
torch.set_num_threads(1)
rng = np.random.default_rng(0)
models = load_view_pair_weights(None)
rule = PairRule()
def sample(tris, spacing):
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    n = rng.poisson(area / spacing**2)
    idx = np.repeat(np.arange(len(tris)), n)
    u, v = rng.random(len(idx)), rng.random(len(idx))
    flip = u + v > 1; u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    return a[idx] + u[:, None] * (b - a)[idx] + v[:, None] * (c - a)[idx]
out = {}
for sc in sys.argv[1:]:
    job0 = load_job(f"runs/cycles_val/{sc}/job.json")
    tris = np.load(f"runs/rejection_study/{sc}_tris.npy")
    imgs = _load_views(job0)
    K = np.stack([c.K for c in job0.cameras]); R = np.stack([c.R for c in job0.cameras]); t = np.stack([c.t for c in job0.cameras])
    sizes = np.array([[c.width, c.height] for c in job0.cameras], float); cc = np.stack([c.center for c in job0.cameras])
    views = ViewStack(imgs, K, R, t)
    for f in (1.0, 2.0, 3.0):
        job = copy.deepcopy(job0); b = np.asarray(job.bbox, float); ctr = (b[:3] + b[3:]) / 2; h = (b[3:] - b[:3]) / 2 * f
        job.bbox = np.concatenate([ctr - h, ctr + h])
        grid, origins, _, _, counts = plan_cubes(job, rule)
        s = job.cube_size
        pts_gt = sample(tris, grid.voxel_size / 4)
        gt = surface_voxels_per_cube(origins, grid.origin, grid.voxel_size, s, cube_margin(s), pts_gt, grid.shape)
        ds, cs = [], []
        for a0 in range(0, len(origins), 256):
            sl = slice(a0, a0 + 256)
            pts = cube_test_points(origins[sl], grid.origin, grid.voxel_size, s)
            cov = torch.as_tensor(view_coverage(pts, K, R, t, sizes)); ang = torch.as_tensor(pair_angles(pts[:, -1], cc))
            cand, theta, iu, ju = candidate_pairs(cov, ang, rule)
            emb, _, _ = cube_view_embeddings(models.embedding, views, torch.as_tensor(pts[:, -1]), s * grid.voxel_size, cov >= rule.min_coverage)
            ds.append((emb[:, iu] - emb[:, ju]).norm(dim=-1).numpy().astype(np.float16)); cs.append(cand.numpy())
        key = f"{sc}_x{f:g}"
        out[key + "_d"] = np.concatenate(ds); out[key + "_cand"] = np.concatenate(cs); out[key + "_gt"] = gt
        print(key, len(origins), "surface cubes", int((gt > 0).sum()), flush=True)
np.savez_compressed(f"runs/rejection_study/collect_{'_'.join(sys.argv[1:])}.npz", **out)
