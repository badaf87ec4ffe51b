"""The backend process the add-on starts: `python -m surfacenet_addon.worker JOB_DIR`.

Reads JOB_DIR/job.json, runs the reconstruction and streams events on stdout (protocol in
docs/ARCHITECTURE.md). Stops cleanly, writing nothing, when JOB_DIR/cancel appears or on
SIGTERM. Exit codes: 0 done, 1 internal error, 2 user error, 3 cancelled.
"""
from __future__ import annotations

import os
import signal
import sys
import traceback

from .errors import Cancelled, SurfaceNetError
from .events import EventWriter, Progress

EXIT_OK, EXIT_INTERNAL, EXIT_USER, EXIT_CANCELLED = 0, 1, 2, 3


def run_worker(job_dir: str, out=None) -> int:
    events = EventWriter(out)
    stop = {"flag": False}

    def on_term(signum, frame):
        stop["flag"] = True

    signal.signal(signal.SIGTERM, on_term)
    cancel_file = os.path.join(job_dir, "cancel")

    def cancelled() -> bool:
        return stop["flag"] or os.path.exists(cancel_file)

    try:
        # Imported here so that a backend without torch still reports a readable error.
        try:
            import torch  # noqa: F401
        except ImportError:
            raise SurfaceNetError(
                f"the backend interpreter {sys.executable} has no torch; install the backend "
                "(make setup) or point the add-on's preferences at a Python with torch"
            ) from None
        from .job import load_job
        from .pipeline import reconstruct, write_outputs

        job = load_job(job_dir)
        events.emit("log", message=f"{len(job.cameras)} views, voxel size {job.voxel_size:g}")
        progress = Progress(events.emit)
        rec = reconstruct(  # twice when job.visibility_pass
            job,
            progress=progress,
            log=lambda m: events.emit("log", message=m),
            cancel=cancelled,
        )
        if cancelled():
            raise Cancelled("cancelled")
        progress("write", 0, 1)
        paths = write_outputs(job, rec)
        events.emit("done", points=rec.report["points"], **paths)
        return EXIT_OK
    except Cancelled:
        events.emit("cancelled")
        return EXIT_CANCELLED
    except SurfaceNetError as e:
        events.emit("error", message=str(e), kind=e.kind)
        return EXIT_USER
    except MemoryError:
        events.emit("error", message="the backend ran out of memory: use a larger voxel size or a smaller volume", kind="resource")
        return EXIT_USER
    except Exception as e:  # anything else is a bug: say so, keep the traceback on stderr
        traceback.print_exc()
        events.emit("error", message=f"internal error in the backend: {type(e).__name__}: {e}", kind="internal")
        return EXIT_INTERNAL


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        sys.stderr.write("usage: python -m surfacenet_addon.worker JOB_DIR\n")
        return EXIT_USER
    return run_worker(argv[0])


if __name__ == "__main__":
    sys.exit(main())
