import sys, os, copy, numpy as np, torch, time
from surfacenet_addon.job import load_job, Params
from surfacenet_addon.pipeline import plan_cubes, reconstruct
from surfacenet_addon.view_selection.geometric import PairRule
from surfacenet_addon.geometry.volume import cube_margin as _m
from surfacenet_addon.extraction.surface_extraction import Extractor
from surfacenet_addon.io.result_cache import save_cache, load_cache
from surfacenet_addon.training.rejection_fit import surface_voxels_per_cube
from surfacenet_addon.geometry.volume import cube_margin, scaled_box


def coarse_job(job, factor, nv):
    """The same job at factor x the voxel size with nv pairs (a copy)."""
    j = job.with_config()  # its own RunConfig and Params
    j.voxel_size = job.voxel_size * factor; j.params.nv = min(nv, job.params.nv)
    return j


def fine_cubes_near(points, grid, fine_origins, s, reach):
    """(C,) bool: fine cubes whose core comes within `reach` (per axis) of any point."""
    m = _m(s); core = s - 2 * m
    pos_of_cube = (np.asarray(fine_origins, np.int64) + m) // core
    idx = (np.asarray(points) - grid.origin) / grid.voxel_size
    r = reach / grid.voxel_size
    marked = set()
    for o in np.stack(np.meshgrid(*[[-r, 0.0, r]] * 3, indexing="ij"), -1).reshape(-1, 3):
        pos = np.floor_divide(np.floor(idx + o + 0.5).astype(np.int64) + m, core)
        marked.update(map(tuple, np.unique(pos, axis=0).tolist()))
    return np.fromiter((tuple(p) in marked for p in pos_of_cube.tolist()), bool, len(pos_of_cube))

torch.set_num_threads(int(os.environ.get("T", "1")))
rule = PairRule()
weights = os.environ.get("W")
for sc in sys.argv[1].split(","):
    job0 = load_job(f"runs/cycles_val/{sc}/job.json")
    job = copy.deepcopy(job0); job.bbox = scaled_box(job.bbox, 3)
    if weights: job.weights = weights
    grid, origins, _, _, _ = plan_cubes(job, rule)
    vis = np.load(f"runs/rejection_study/{sc}_visible_x3.npy")
    gt = surface_voxels_per_cube(origins, grid.origin, grid.voxel_size, 32, cube_margin(32), vis, grid.shape)
    cj = coarse_job(job, 2, 2)
    path = f"runs/rejection_study/{sc}_coarse{'_' + os.path.basename(weights) if weights else ''}.npz"
    if os.path.exists(path):
        cache = load_cache(path)
    else:
        t0 = time.time()
        rec = reconstruct(cj.with_config(pairs="geometric", fusion="mean", rejection=False, threads=int(os.environ.get("T", "1"))))
        print("coarse run", round(time.time() - t0, 1), "s", rec.report["seconds"], flush=True)
        save_cache(rec.cache, path); cache = rec.cache
    ex = Extractor(cache)
    print(sc, "fine cubes", len(origins), "visible-surface cubes", int((gt > 0).sum()))
    for tau, gamma in ((0.5, 0.0), (0.5, 0.5), (0.7, 0.0), (0.7, 0.5), (0.7, 0.8), (0.9, 0.0)):
        surf = ex.extract(Params(tau=tau, gamma=gamma, beta=None, nv=2))
        for dil in (1, 2):
            k = fine_cubes_near(surf.points, grid, origins, job.cube_size, dil * cj.voxel_size)
            print(f"  tau {tau} gamma {gamma} dilate {dil}: pts {len(surf.points)} kept {int(k.sum())}/{len(origins)}; surface voxels kept {gt[k].sum()/gt.sum():.4f}; surface cubes lost {int(((gt>0)&~k).sum())}; empty skipped {int(((gt==0)&~k).sum())}/{int((gt==0).sum())}", flush=True)
