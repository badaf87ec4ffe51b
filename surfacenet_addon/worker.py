"""The backend process the add-on starts: `python -m surfacenet_addon.worker JOB_DIR`.

Reads JOB_DIR/job.json, runs the reconstruction and streams events on stdout (protocol in
docs/ARCHITECTURE.md). Stops promptly and cleanly, writing nothing (or, when the signal
comes during the final renames, everything: output_paths.write_set), on SIGTERM or SIGINT,
when JOB_DIR/cancel appears, or when the process that started it goes away (its parent
pid changes): the run ends with a `cancelled` event and exit code 3. Its outputs are
checked (output_paths.check_outputs) before any work. Exit codes: 0 done, 1 internal
error, 2 user error, 3 cancelled.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import traceback

from .errors import Cancelled, SurfaceNetError
from .events import EventWriter, Progress

EXIT_OK, EXIT_INTERNAL, EXIT_USER, EXIT_CANCELLED = 0, 1, 2, 3
#: Seconds between the watchdog's looks at the cancel file and the parent process.
WATCH_INTERVAL_S = 0.2


def _watch(cancel_file: str, stop: dict, parent: int) -> None:
    """A daemon thread: a cancel file or a vanished parent (the pid it was started by is no
    longer its parent) becomes a SIGTERM to this process, handled like the user's own."""
    ev = threading.Event()
    while not ev.wait(WATCH_INTERVAL_S):
        if stop["flag"]:
            return
        why = "cancel" if os.path.exists(cancel_file) else "parent" if os.getppid() != parent else None
        if why:
            stop["why"] = why
            os.kill(os.getpid(), signal.SIGTERM)
            return


def run_worker(job_dir: str, out=None) -> int:
    events = EventWriter(out)
    stop = {"flag": False, "raised": False, "why": None}

    def on_signal(signum, frame):
        # The first signal stops the run where it is (the next Python instruction); later ones
        # only mark it, so that the clean-up it starts is not cut short. KeyboardInterrupt, not
        # Cancelled: an `except Exception` on the way (a weights loader's) must not swallow it.
        stop["flag"] = True
        if not stop["raised"]:
            stop["raised"] = True
            raise KeyboardInterrupt

    cancel_file = os.path.join(job_dir, "cancel")
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
        threading.Thread(target=_watch, args=(cancel_file, stop, os.getppid()), name="surfacenet-watchdog",
                         daemon=True).start()

    def cancelled() -> bool:
        return stop["flag"] or os.path.exists(cancel_file)

    try:
        from .job import load_job
        from .io.output_paths import check_outputs

        # The job and its outputs first: a bad job is refused before torch is even imported.
        job = load_job(job_dir)
        job.outputs = check_outputs({k: job.output_path(k) for k in ("ply", "cache", "report")},
                                    _job_inputs(job, job_dir))
        # Imported here so that a backend without torch still reports a readable error.
        try:
            import torch  # noqa: F401
        except ImportError:
            raise SurfaceNetError(
                f"the backend interpreter {sys.executable} has no torch; install the backend "
                "(make setup) or point the add-on's preferences at a Python with torch"
            ) from None
        from .pipeline import reconstruct, write_outputs

        events.emit("log", message=f"{len(job.cameras)} views, voxel size {job.voxel_size:g}")
        progress = Progress(events.emit)
        rec = reconstruct(  # with the job's RunConfig: twice when it has the visibility pass
            job,
            progress=progress,
            log=lambda m: events.emit("log", message=m),
            cancel=cancelled,
        )
        if cancelled():
            raise Cancelled("cancelled")
        progress("write", 0, 1)
        paths = write_outputs(job, rec)
        stop["raised"] = True  # written: a signal from here on only marks
        events.emit("done", points=rec.report["points"], **paths)
        return EXIT_OK
    except (Cancelled, KeyboardInterrupt) as e:
        stop["raised"] = True  # a signal from here on only marks
        written = getattr(e, "written", None)
        why = {"parent": "the process that started the backend went away",
               "cancel": "cancel requested"}.get(stop["why"] or "", "stopped by a signal" if stop["raised"] else
                                                  "cancel requested")
        events.emit("log", message=f"{why}: " + ("every output was written" if written else "nothing was written"))
        events.emit("cancelled", written=written or [])
        return EXIT_CANCELLED
    except SurfaceNetError as e:
        stop["raised"] = True
        events.emit("error", message=str(e), kind=e.kind)
        return EXIT_USER
    except MemoryError:
        stop["raised"] = True
        events.emit("error", message="the backend ran out of memory: use a larger voxel size or a smaller volume", kind="resource")
        return EXIT_USER
    except Exception as e:  # anything else is a bug: say so, keep the traceback on stderr
        stop["raised"] = True
        traceback.print_exc()
        events.emit("error", message=f"internal error in the backend: {type(e).__name__}: {e}", kind="internal")
        return EXIT_INTERNAL


def _job_inputs(job, job_dir: str) -> list:
    """Files the run reads, which no output may replace."""
    shipped = os.path.join(os.path.dirname(os.path.abspath(__file__)), "weights")
    return [os.path.join(job_dir, "job.json"), job.weights or os.path.join(shipped, "surfacenet.pt"),
            job.config.view_pair_weights or os.path.join(shipped, "view_pairs.pt"),
            *(c.image_path for c in job.cameras if c.image_path)]


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        sys.stderr.write("usage: python -m surfacenet_addon.worker JOB_DIR\n")
        return EXIT_USER
    return run_worker(argv[0])


if __name__ == "__main__":
    sys.exit(main())
