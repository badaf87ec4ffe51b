"""A stand-in for the backend interpreter in tests (a test fixture, not part of the add-on).

Called as `fake_worker.py -c SCRIPT` (the add-on's backend check: reports nothing missing)
or `fake_worker.py -m surfacenet_addon.worker JOB_DIR`, it follows the worker protocol of
docs/ARCHITECTURE.md in the mode named by $FAKE_WORKER_MODE:

  done       progress through every stage, a synthetic result cache (a sphere shell of
             candidate voxels with realistic rays), report.json, a `done` event
  error      an `error` event of kind input, exit 2
  internal   a traceback on stderr, an `error` event of kind internal, exit 1
  crash      some progress, then exit 1 with no event (a segfault-like death)
  killed     some progress, then SIGKILL to itself
  slow       progress for up to 60 s, with a child process; stops on JOB_DIR/cancel
             (event `cancelled`, exit 3)
  stubborn   like slow but ignores JOB_DIR/cancel and SIGTERM
  notorch    prints the traceback a worker without torch would, exit 1
Runs with numpy only (Blender's venv Python).
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time


def emit(event: str, **fields) -> None:
    sys.stdout.write(json.dumps({"event": event, **fields}) + "\n")
    sys.stdout.flush()


def synthetic_cache(job_dir: str):
    import numpy as np

    from surfacenet_addon.job import load_job
    from surfacenet_addon.io.result_cache import ResultCache

    job = load_job(job_dir)
    v = job.voxel_size
    lo, hi = job.bbox[:3], job.bbox[3:]
    shape = np.maximum(1, np.ceil((hi - lo) / v - 1e-9)).astype(int)
    origin = lo + v / 2
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1).reshape(-1, 3)
    centres = origin + idx * v
    mid = (lo + hi) / 2
    r = 0.3 * float(np.min(hi - lo))
    d = (np.linalg.norm(centres - mid, axis=1) - r) / v  # distance to the shell in voxels
    keep = np.abs(d) <= 2.0
    idx, centres, d = idx[keep], centres[keep], d[keep]
    M = len(idx)
    V = len(job.cameras)
    pairs = np.array([[[0, 1 % V], [min(2, V - 1), min(3, V - 1)]]], dtype=np.int16)
    rng = np.random.default_rng(0)
    base = np.clip(0.97 - 0.22 * np.abs(d), 0.0, 1.0)
    probs = np.stack([base, np.clip(base - 0.05 + 0.05 * rng.random(M), 0, 1)], 1).astype(np.float16)
    rays = np.full((M, 4), -1, np.int32)
    for k in range(2):
        for a in range(2):
            cam = job.cameras[int(pairs[0, k, a])]
            uv, depth = cam.project(centres)
            u, vv = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
            ok = (depth > 0) & (u >= 0) & (u < cam.width) & (vv >= 0) & (vv < cam.height)
            rays[ok, 2 * k + a] = (vv[ok] * cam.width + u[ok]).astype(np.int32)
    colors = np.clip((centres - lo) / (hi - lo) * 255, 0, 255).astype(np.uint8)
    s, m = job.cube_size, 3 * job.cube_size // 32
    return ResultCache(
        voxel_size=v, floor=0.46, origin=origin, grid_shape=shape, cube_size=s, cube_margin=m,
        cube_origins=np.array([[-m, -m, -m]], np.int32), cube_pairs=pairs,
        cube_pair_weights=np.array([[0.6, 0.4]], np.float32), voxel_coords=idx.astype(np.int32),
        voxel_cube=np.zeros(M, np.int32), voxel_core=np.ones(M, bool), voxel_pair_probs=probs,
        voxel_rays=rays, voxel_colors=colors, camera_names=np.array([c.name for c in job.cameras]),
    )


def cancelled(job_dir: str) -> bool:
    return os.path.exists(os.path.join(job_dir, "cancel"))


def main(argv) -> int:
    if argv[:1] == ["-c"]:
        print("")  # the add-on's quick check: nothing missing
        return 0
    if len(argv) != 3 or argv[0] != "-m":
        sys.stderr.write(f"fake worker: unexpected arguments {argv}\n")
        return 1
    job_dir = argv[2]
    mode = os.environ.get("FAKE_WORKER_MODE", "done")
    with open(os.path.join(job_dir, "fake_worker.pid"), "w") as f:
        f.write(str(os.getpid()))
    emit("log", message=f"fake worker, mode {mode}")
    emit("progress", stage="load", done=1, total=1, eta_s=0)
    if mode == "done":
        from surfacenet_addon.io.result_cache import save_cache

        for stage in ("select", "network", "extract"):
            for i in range(3):
                emit("progress", stage=stage, done=i + 1, total=3, eta_s=0.1 * (2 - i))
                time.sleep(0.02)
        cache = synthetic_cache(job_dir)
        save_cache(cache, os.path.join(job_dir, "result.npz"))
        with open(os.path.join(job_dir, "report.json"), "w") as f:
            json.dump({"candidates": int(cache.n_voxels)}, f)
        emit("progress", stage="write", done=1, total=1, eta_s=0)
        emit("done", ply=os.path.join(job_dir, "points.ply"), cache=os.path.join(job_dir, "result.npz"),
             report=os.path.join(job_dir, "report.json"), points=int(cache.n_voxels))
        return 0
    if mode == "error":
        emit("error", message="view pairs: no two cameras see the volume from a usable angle", kind="input")
        return 2
    if mode == "internal":
        sys.stderr.write("Traceback (most recent call last):\n  File \"pipeline.py\", line 1\nZeroDivisionError: division by zero\n")
        emit("error", message="internal error in the backend: ZeroDivisionError: division by zero", kind="internal")
        return 1
    if mode == "crash":
        sys.stderr.write("Fatal Python error: Segmentation fault\n")
        sys.stderr.flush()
        os._exit(1)
    if mode == "killed":
        os.kill(os.getpid(), signal.SIGKILL)
    if mode == "notorch":
        sys.stderr.write("Traceback (most recent call last):\nModuleNotFoundError: No module named 'torch'\n")
        return 1
    if mode in ("slow", "stubborn"):
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
        with open(os.path.join(job_dir, "child.pid"), "w") as f:
            f.write(str(child.pid))
        if mode == "stubborn":
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        else:
            signal.signal(signal.SIGTERM, lambda *a: (child.kill(), emit("cancelled"), os._exit(3)))
        t0 = time.monotonic()
        n = 600
        for i in range(n):
            if mode == "slow" and cancelled(job_dir):
                child.kill()
                emit("cancelled")
                return 3
            emit("progress", stage="network", done=i, total=n, eta_s=round(0.1 * (n - i), 1))
            time.sleep(0.1)
            if time.monotonic() - t0 > 60:
                break
        child.kill()
        return 1
    sys.stderr.write(f"fake worker: unknown mode {mode}\n")
    return 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
