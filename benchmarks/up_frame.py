"""Does the network's frame follow the scene's up (network_frame.py)? The Cycles validation
scenes are z-up like every Blender scene; here each is also turned so that its up is another
grid axis (the same photos and reference, the cameras and box rotated with the world), and
reconstructed with the network in the grid's own frame (`--up +z`, the behaviour before
network_frame) and with the frame chosen from the cameras (`--up auto`, the default).

    PYTHONPATH=. .venv-backend/bin/python benchmarks/up_frame.py [--scenes runs/cycles_val] \
        [--turns -x,-z] [--out runs/up_frame] [--threads 2]

Prints a table like validate.py's (voxels; F at one voxel) per scene, turn and frame.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

from validate import Reference, find_scenes, measure, reconstruct_command, run_reconstruction  # noqa: E402

from surfacenet_addon.job import load_job  # noqa: E402
from surfacenet_addon.network.network_frame import turn_world  # noqa: E402

ROW = "{:9s} {:5s} {:5s} {:>8s} {:>8s} {:>10s} {:>9s} {:>7s} {:>7s} {:>7s}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default=os.path.join(ROOT, "runs", "cycles_val"))
    ap.add_argument("--turns", default="-x,-z", help="comma-separated ups to turn the scenes to (+z: as made)")
    ap.add_argument("--out", default=os.path.join(ROOT, "runs", "up_frame"))
    ap.add_argument("--weights", default=None)
    ap.add_argument("--threads", type=int, default=None)
    a = ap.parse_args(argv)
    rows = []
    print(ROW.format("scene", "turn", "frame", "acc", "acc med", "compl", "compl med", "F@1", "points", "up"))
    for scene in find_scenes(a.scenes):
        name = os.path.basename(scene)
        job0 = load_job(os.path.join(scene, "job.json"))
        ref0 = np.load(os.path.join(scene, "reference.npy"))
        for up in a.turns.split(","):
            job, Q = turn_world(job0, up)
            folder = os.path.join(a.out, name, up.replace("+", "p").replace("-", "m"))
            os.makedirs(folder, exist_ok=True)
            for c in job.cameras:  # the job file is written elsewhere: absolute image paths
                c.image_path = os.path.abspath(os.path.join(job0.base_dir, c.image_path))
            job.save(os.path.join(folder, "job.json"))
            ref = Reference(ref0 @ Q.T, job.voxel_size)
            for frame in ("+z", "auto"):
                ply = os.path.join(folder, f"{frame.replace('+', 'p')}.ply")
                cmd = reconstruct_command(os.path.join(folder, "job.json"), ply, weights=a.weights, threads=a.threads,
                                          extra=["--up", frame])
                rep = run_reconstruction(cmd, ply)
                if "error" in rep:
                    print(f"{name} {up} {frame}: {rep['error']}")
                    continue
                from surfacenet_addon.io.ply import read_ply

                m = measure(read_ply(ply)[0], ref)
                rows.append({"scene": name, "turn": up, "frame": frame, "network_up": rep.get("network_up"), **m})
                print(ROW.format(name, up, frame, f"{m['accuracy_mean_vox']:.3f}", f"{m['accuracy_median_vox']:.3f}",
                                 f"{m['completeness_mean_vox']:.3f}", f"{m['completeness_median_vox']:.3f}",
                                 f"{m['fscore_1vox']:.3f}", str(m["points"]), str(rep.get("network_up"))), flush=True)
    for up in a.turns.split(","):
        for frame in ("+z", "auto"):
            sel = [r for r in rows if r["turn"] == up and r["frame"] == frame]
            if sel:
                mean = {k: float(np.mean([r[k] for r in sel])) for k in
                        ("accuracy_mean_vox", "accuracy_median_vox", "completeness_mean_vox", "completeness_median_vox",
                         "fscore_1vox", "points")}
                print(ROW.format("mean", up, frame, *(f"{mean[k]:.3f}" for k in list(mean)[:5]),
                                 f"{mean['points']:.0f}", ""))
    with open(os.path.join(a.out, "summary.json"), "w") as f:
        json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
