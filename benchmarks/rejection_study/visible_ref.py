import sys, numpy as np, bpy
from mathutils.bvhtree import BVHTree
sys.path.insert(0, "benchmarks"); sys.path.insert(0, ".")
from cycles_scenes import sample_surface, visible_counts
from surfacenet_addon.job import load_job
from surfacenet_addon.geometry.volume import scaled_box
for sc in sys.argv[1:]:
    tris = np.load(f"runs/rejection_study/{sc}_tris.npy")
    job = load_job(f"runs/cycles_val/{sc}/job.json")
    bvh = BVHTree.FromPolygons(tris.reshape(-1, 3).tolist(), np.arange(len(tris) * 3).reshape(-1, 3).tolist(), all_triangles=True)
    rng = np.random.default_rng(1)
    pts, nrm = sample_surface(tris, 4.0 / job.voxel_size**2, rng, scaled_box(job.bbox, 3))
    cnt = visible_counts(pts, nrm, job.cameras, bvh, need=2, eps=0.01 * job.voxel_size, order=rng.permutation(len(job.cameras)))
    np.save(f"runs/rejection_study/{sc}_visible_x3.npy", pts[cnt >= 2])
    print(sc, len(pts), int((cnt >= 2).sum()), flush=True)
