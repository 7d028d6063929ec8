"""One scan's repair, as a Dask task: run on a worker, which reads the input and writes the outputs itself."""

from __future__ import annotations

import datetime as _dt
import os
import socket
import time
from pathlib import Path

from pipeline.runner import resolve_pipeline

from .jobs import Job, file_digest
from .manifest import DONE, _outputs_intact, _remove_stale_temps


def repair_task(job: Job, stage_tables: list, chash: str, resume: bool) -> dict:
    """Run on a worker: hash the input, skip it if --resume finds it done, else repair it. Never raises: the
    manifest entry says what happened (a worker that dies is seen by the scheduler instead)."""
    from stages.base import StageError
    from stages.load import ScanReadError, ScanWriteError

    t0 = time.perf_counter()
    entry = {"input": job.rel, "path": job.src, "size": None, "sha256": None, "config_hash": chash,
             "status": "failed", "outputs": [], "output_sizes": [], "seconds": 0.0, "error": None,
             "holes": None, "filled": None, "fallback": None, "hole_failed": None,
             "worker": f"{socket.gethostname()}:{os.getpid()}"}

    def done(**kw):
        entry.update(kw, seconds=round(time.perf_counter() - t0, 3),
                     finished=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
        return entry

    try:
        entry["size"], entry["sha256"] = file_digest(job.src)
    except OSError as err:
        return done(error=f"cannot read the scan ({err.strerror or err})")
    prior = job.prior
    if (resume and prior and prior.get("status") in DONE and prior.get("sha256") == entry["sha256"]
            and prior.get("size") == entry["size"] and prior.get("config_hash") == chash
            and sorted(prior.get("outputs") or []) == sorted(job.targets) and _outputs_intact(prior, job.root)):
        keep = {k: prior.get(k) for k in ("outputs", "output_sizes", "holes", "filled", "fallback", "hole_failed")}
        return done(status="skipped", **keep, repaired_seconds=prior.get("repaired_seconds", prior.get("seconds")))
    try:
        from pipeline.fill_pool import serial_in_this_context
        from pipeline.runner import repair

        Path(job.outdir).mkdir(parents=True, exist_ok=True)
        _remove_stale_temps(job)
        with serial_in_this_context():  # the batch runs a scan per core: fill.workers = "auto" is 1 here
            result = repair(job.src, resolve_pipeline(stage_tables), outdir=job.outdir, stem=job.stem)
    except ScanReadError as err:
        return done(error=err.cause)
    except (ScanWriteError, StageError) as err:
        return done(error=str(err))
    except MemoryError:
        return done(error="out of memory (try a larger project.cell_size)")
    except Exception as err:  # a bug: still one line
        return done(error=" ".join(f"internal error: {type(err).__name__}: {err}".split()))
    holes = result.report["holes"]
    count = {s: sum(h["status"] == s for h in holes) for s in ("filled", "fallback", "failed")}
    outs = [Path(p).resolve().relative_to(Path(job.root)).as_posix() for p in result.outputs]
    sizes = [(Path(job.root) / p).stat().st_size for p in outs]
    failed = count["failed"]
    return done(status="failed" if failed else "repaired", outputs=outs, output_sizes=sizes, holes=len(holes),
                filled=count["filled"], fallback=count["fallback"], hole_failed=failed,
                error=f"{failed} hole(s) could not be filled (see the report)" if failed else None,
                repaired_seconds=round(time.perf_counter() - t0, 3))
