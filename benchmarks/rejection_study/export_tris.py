import sys, numpy as np, bpy
sys.path.insert(0, "benchmarks")
from cycles_scenes import _evaluated_triangles
for sc in sys.argv[1:]:
    bpy.ops.wm.open_mainfile(filepath=f"runs/cycles_val/{sc}/scene.blend")
    dg = bpy.context.evaluated_depsgraph_get()
    tris = [_evaluated_triangles(o, dg) for o in bpy.data.objects if o.type == "MESH"]
    np.save(f"runs/rejection_study/{sc}_tris.npy", np.concatenate(tris))
    print(sc, sum(len(t) for t in tris))
