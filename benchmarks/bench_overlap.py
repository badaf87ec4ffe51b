"""Does building the next batch's colored voxel cubes in a second thread, while the network
runs the current batch, save time? 25 batches of 4 DTU scan 9 cubes (geometric pairs,
N_v 3), the network on 2 torch threads; the prefetch thread's torch ops on 2 threads or
pinned to 1. Prints seconds for sequential / overlapped / overlapped_1t, twice.

    PYTHONPATH=. .venv-backend/bin/python benchmarks/bench_overlap.py   # needs ../shared/data/dtu_scan9
"""
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from surfacenet_addon.io.datasets import load_dataset
from surfacenet_addon.job import Job, Params, RunConfig
from surfacenet_addon import pipeline as pl
from surfacenet_addon.network import colored_voxel_cube as cvc_mod
from surfacenet_addon.network.runtime import choose_runtime, set_threads
from surfacenet_addon.network.weights import load_weights
from surfacenet_addon.network.inference import optimise
from surfacenet_addon.view_selection.geometric import PairRule
nb = 25
ds = load_dataset(os.path.join(ROOT, "..", "shared", "data", "dtu_scan9"), "dtu")
job = Job(cameras=ds.cameras, bbox=ds.bbox, voxel_size=1.0, config=RunConfig(params=Params(nv=3)), outputs={})
grid, origins, pairs, weights, counts = pl.plan_cubes(job, PairRule())
set_threads(2)
rt = choose_runtime("cpu", "auto")
model = optimise(load_weights(None, device="cpu")[0], rt)
images = pl._load_views(job)
K = np.stack([c.K for c in job.cameras]); R = np.stack([c.R for c in job.cameras]); t = np.stack([c.t for c in job.cameras])
views = cvc_mod.ViewStack(images, K, R, t)
sel = np.arange(len(origins))[len(origins)//3:]
def prep(a):
    b = sel[a*4:(a+1)*4]; P = pairs[b]
    keys = sorted({(i, int(v)) for i in range(len(b)) for v in np.unique(P[i][P[i] >= 0])}, key=lambda k: (k[1], k[0]))
    samples = {k: i for i, k in enumerate(keys)}
    raw, valid = cvc_mod.build_grid_cvcs(views, grid.origin, grid.voxel_size, torch.as_tensor(origins[b])[torch.tensor([k[0] for k in keys])], 32, torch.tensor([k[1] for k in keys]), subtract_mean=False)
    cvc = cvc_mod.subtract_cube_mean(raw, valid)
    sb, sk = np.nonzero(weights[b] > 0)
    first = torch.tensor([samples[(i, int(P[i, k, 0]))] for i, k in zip(sb, sk)]); second = torch.tensor([samples[(i, int(P[i, k, 1]))] for i, k in zip(sb, sk)])
    return cvc, first, second
def net(x):
    cvc, first, second = x
    with torch.inference_mode(), rt.autocast():
        for a in range(0, len(first), 8):
            model(cvc_mod.pair_input(cvc, first[a:a+8], second[a:a+8]))
def sequential():
    for a in range(nb):
        net(prep(a))


def overlapped(prefetch_threads=None):
    """The next batch's CVCs in a second thread (its torch ops on prefetch_threads threads,
    None: as many as the network's) while the network runs the current one."""
    def job(a):
        if prefetch_threads:
            torch.set_num_threads(prefetch_threads)  # applies to the calling thread's parallel regions
        return prep(a)

    with ThreadPoolExecutor(1) as ex:
        fut = ex.submit(job, 0)
        for a in range(nb):
            x = fut.result()
            if a + 1 < nb:
                fut = ex.submit(job, a + 1)
            net(x)


sequential()
runs = [("sequential", sequential), ("overlapped", overlapped), ("overlapped_1t", lambda: overlapped(1))]
for name, f in runs + runs:
    t0 = time.perf_counter()
    f()
    print(name, round(time.perf_counter() - t0, 2), flush=True)
    set_threads(2)
