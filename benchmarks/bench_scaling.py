"""How a reconstruction scales with the volume and with N_v (issue 6).

    nice -n 19 .venv-backend/bin/python benchmarks/bench_scaling.py [--scene DIR] [--scales 1,1.5,2,3]
        [--nvs 1,2,3,4,5,6] [--nv 5] [--voxel-size V] [--threads 2] [--weights PATH]
        [--json OUT.json] [--plot OUT.png] [--quick]

The same object is reconstructed inside boxes of growing size (the scene's box scaled about
its centre, the voxel size kept), at N_v = --nv, and then in the scene's own box with N_v in
--nvs. Without --scene a scene is rendered first (synthetic_scene.write_scene: a ring of
views around a generated object, in a temporary folder); --scene takes any folder with a
job.json, e.g. runs/cycles_val/scene_00 (benchmarks/cycles_scenes.py).

Each run is its own process, `python -m surfacenet_addon reconstruct JOB --format json`,
so that its peak RSS (os.wait4's ru_maxrss, that process alone) is the run's own. Per run it
prints cubes in the volume, seen by a view pair, rejected early, processed by the network,
the candidate voxels, the seconds per stage from the run's report, the process's wall time
and peak RSS. --json writes every row (and the conditions: load average, threads, scene);
--plot draws wall time against cubes in the volume and against processed cubes, wall time
against N_v, and peak RSS against cubes in the volume (matplotlib, requirements-bench.txt).

--quick: a small rendered scene, scales 1 and 2, N_v 1 and 3 (a few minutes on a loaded
2-core machine; a smoke test, not figures).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.environ.get("SURFACENET_ROOT") or os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

STAGES = ("select", "load", "cvc", "network", "gather", "rays", "extract", "write", "total")


def run_one(job_path: str, out_dir: str, tag: str, bbox, voxel: float, nv: int, threads: int | None,
            weights: str | None, extra=()) -> dict:
    """One reconstruction in its own process. Returns the report's figures, the wall time
    and the peak RSS of that process."""
    ply = os.path.join(out_dir, tag + ".ply")
    report = os.path.join(out_dir, tag + ".report.json")
    cmd = [sys.executable, "-m", "surfacenet_addon", "reconstruct", job_path, "--format", "json",
           "--bbox", *map(repr, bbox), "--voxel-size", repr(voxel), "--nv", str(nv), "--out", ply,
           "--report", report, "--quiet"]
    if threads:
        cmd += ["--threads", str(threads)]
    if weights:
        cmd += ["--weights", weights]
    cmd += list(extra)
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with open(os.path.join(out_dir, tag + ".log"), "w+") as log:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=env)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        log.seek(0)
        text = log.read()
    row = {"tag": tag, "bbox": [round(x, 6) for x in bbox], "voxel_size": voxel, "nv": nv, "rc": proc.returncode,
           "wall_s": round(wall, 3), "peak_rss_mb": round(usage.ru_maxrss / 1024, 1)}  # ru_maxrss: KiB on Linux
    if proc.returncode != 0:
        row["error"] = text.strip().splitlines()[-1] if text.strip() else f"exit code {proc.returncode}"
        return row
    rep = json.load(open(report))
    row.update(
        grid_shape=rep["grid_shape"],
        cubes_in_volume=rep["cubes_in_volume"],
        cubes_seen=rep["cubes_in_volume"] - rep["cubes_unseen"],
        cubes_rejected=rep["cubes_rejected"],
        cubes_processed=rep["cubes_processed"],
        candidate_voxels=rep["candidate_voxels"],
        points=rep["points"],
        seconds={k: round(float(v), 3) for k, v in rep["seconds"].items()},
        memory_bytes=rep.get("memory_bytes"),
        device=rep.get("device"),
        precision=rep.get("precision"),
    )
    for p in (ply, report, os.path.splitext(ply)[0] + ".npz"):
        if os.path.exists(p):
            os.remove(p)
    return row


HEADER = (f"{'sweep':6s} {'scale':>5s} {'nv':>2s} {'cubes':>6s} {'seen':>6s} {'rej':>5s} {'proc':>5s} "
          f"{'cand':>9s} {'points':>7s} " + " ".join(f"{s[:7]:>7s}" for s in STAGES) + f" {'wall':>7s} {'rss MB':>7s}")


def format_row(r: dict) -> str:
    head = f"{r['sweep']:6s} {r['scale']:5.2f} {r['nv']:2d} "
    if r["rc"] != 0:
        return head + f"FAILED (rc {r['rc']}): {r.get('error', '')}  wall {r['wall_s']:.1f}s rss {r['peak_rss_mb']:.0f} MB"
    sec = r["seconds"]
    return (head + f"{r['cubes_in_volume']:6d} {r['cubes_seen']:6d} {r['cubes_rejected']:5d} {r['cubes_processed']:5d} "
            f"{r['candidate_voxels']:9d} {r['points']:7d} " + " ".join(f"{sec.get(s, 0.0):7.2f}" for s in STAGES)
            + f" {r['wall_s']:7.2f} {r['peak_rss_mb']:7.0f}")


def plot(rows: list[dict], out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if r["rc"] == 0]
    scale_rows = [r for r in ok if r["sweep"] == "box"]
    nv_rows = [r for r in ok if r["sweep"] == "nv"]
    fig, ax = plt.subplots(1, 4, figsize=(18, 4.2))
    x = [r["cubes_in_volume"] for r in scale_rows]
    ax[0].plot(x, [r["wall_s"] for r in scale_rows], "o-", label="process wall")
    ax[0].plot(x, [r["seconds"]["total"] for r in scale_rows], "s--", label="pipeline total")
    ax[0].plot(x, [r["seconds"].get("network", 0) for r in scale_rows], "^:", label="network")
    for r in scale_rows:
        ax[0].annotate(f"{r['scale']:g}×", (r["cubes_in_volume"], r["wall_s"]), textcoords="offset points", xytext=(4, 4))
    ax[0].set(xlabel="cubes in the volume", ylabel="seconds", title="box of growing size")
    runs = list({r["tag"]: r for r in ok}.values())  # the scale-1 run may be in both sweeps
    ax[1].plot([r["cubes_processed"] for r in runs], [r["wall_s"] for r in runs], "o")
    for r in runs:
        ax[1].annotate(f"{r['scale']:g}×, N_v {r['nv']}", (r["cubes_processed"], r["wall_s"]), fontsize=7,
                       textcoords="offset points", xytext=(3, 3))
    ax[1].set(xlabel="cubes processed by the network", ylabel="wall seconds", title="all runs")
    ax[2].plot([r["nv"] for r in nv_rows], [r["wall_s"] for r in nv_rows], "o-", label="process wall")
    ax[2].plot([r["nv"] for r in nv_rows], [r["seconds"]["total"] for r in nv_rows], "s--", label="pipeline total")
    ax[2].plot([r["nv"] for r in nv_rows], [r["seconds"].get("network", 0) for r in nv_rows], "^:", label="network")
    ax[2].set(xlabel="N_v (view pairs per cube)", ylabel="seconds", title="N_v, the scene's box")
    ax[3].plot(x, [r["peak_rss_mb"] for r in scale_rows], "o-")
    ax[3].set(xlabel="cubes in the volume", ylabel="peak RSS, MB", title="memory, box of growing size")
    for a in ax[[0, 2]]:
        a.legend(fontsize=8)
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=120)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", help="folder with a job.json (default: render one)")
    p.add_argument("--views", type=int, default=16, help="views of the rendered scene")
    p.add_argument("--size", type=int, nargs=2, default=(160, 120), help="image size of the rendered scene")
    p.add_argument("--voxel-size", type=float, default=None, help="default: the scene's")
    p.add_argument("--scales", default="1,1.5,2,3")
    p.add_argument("--nv", type=int, default=5, help="N_v of the box sweep")
    p.add_argument("--nvs", default="1,2,3,4,5,6", help="N_v of the N_v sweep (in the scene's box)")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--weights", default=None, help="SurfaceNet weights (default: the shipped ones)")
    p.add_argument("--json", default=None, help="write every row here")
    p.add_argument("--plot", default=None, help="draw the figures here (PNG)")
    p.add_argument("--keep", default=None, help="keep each run's log in this folder (default: a temporary one, removed)")
    p.add_argument("--quick", action="store_true", help="small scene, scales 1 and 2, N_v 1 and 3")
    a = p.parse_args(argv)
    if a.quick:
        a.views, a.size = 8, (96, 72)
        a.scales, a.nvs, a.nv = "1,2", "1,3", 3
        a.voxel_size = a.voxel_size or 0.06
    work = tempfile.mkdtemp(prefix="bench_scaling_")
    try:
        return _run(a, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _run(a, work: str) -> int:
    from surfacenet_addon.job import load_job

    scene = a.scene
    if scene is None:
        from surfacenet_addon.training.synthetic_scene import HELD_OUT_SEED_BASE, write_scene

        scene = os.path.join(work, "scene")
        write_scene(scene, seed=HELD_OUT_SEED_BASE + 600, n_views=a.views, size=tuple(a.size))
    job_path = os.path.join(scene, "job.json")
    job = load_job(scene)
    voxel = a.voxel_size or job.voxel_size
    runs_dir = a.keep or os.path.join(work, "runs")
    os.makedirs(runs_dir, exist_ok=True)
    scales = [float(x) for x in a.scales.split(",")]
    nvs = [int(x) for x in a.nvs.split(",")]
    plan = [("box", sc, a.nv) for sc in scales] + [("nv", 1.0, nv) for nv in nvs if nv != a.nv or 1.0 not in scales]

    load0 = os.getloadavg()
    print(f"scene {scene}: {len(job.cameras)} views {job.cameras[0].width}×{job.cameras[0].height}, box "
          f"{[round(x, 3) for x in job.bbox]}, voxel {voxel:g}; load average {load0[0]:.1f}", file=sys.stderr)
    print(HEADER)
    rows = []
    for sweep, sc, nv in plan:
        row = run_one(job_path, runs_dir, f"{sweep}_{sc:g}_nv{nv}", scaled_box(job.bbox, sc).tolist(), voxel, nv, a.threads,
                      a.weights)
        row.update(sweep=sweep, scale=sc)
        rows.append(row)
        print(format_row(row), flush=True)
    # The box sweep's run at scale 1 is also the N_v sweep's point at N_v = --nv.
    if 1.0 in scales and a.nv in nvs:
        rows.append({**next(r for r in rows if r["sweep"] == "box" and r["scale"] == 1.0), "sweep": "nv"})
        print(format_row(rows[-1]) + "  (the box run at scale 1)", flush=True)
    rows.sort(key=lambda r: (r["sweep"], r["scale"], r["nv"]))
    load1 = os.getloadavg()
    print(f"load average {load0[0]:.1f} before, {load1[0]:.1f} after", file=sys.stderr)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"scene": scene, "rendered": a.scene is None, "views": len(job.cameras), "voxel_size": voxel, "threads": a.threads,
                       "quick": a.quick, "loadavg_before": load0, "loadavg_after": load1, "cpu_count": os.cpu_count(),
                       "rows": rows}, f, indent=1)
    if a.plot:
        plot(rows, a.plot)
        print(f"wrote {a.plot}", file=sys.stderr)
    return 0 if all(r["rc"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
