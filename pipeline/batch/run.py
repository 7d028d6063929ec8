"""``run_batch``: plan the jobs, send them to the cluster, record each in the manifest, write the index page."""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field as dc_field
from pathlib import Path

import click

from stages.load import SUPPORTED_EXTENSIONS

from pipeline.runner import resolve_pipeline

from .cluster import _threads, dask_client
from .index_page import write_index
from .jobs import Job, config_hash, find_scans, plan_jobs
from .manifest import MANIFEST, ManifestWriter, latest_entries
from .progress import _Progress, _print_summary
from .task import repair_task


@dataclass
class BatchResult:
    entries: dict            # rel -> manifest entry of this run (or {"status": "not run"})
    jobs: list
    seconds: float
    index: Path | None = None
    counts: dict = dc_field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        return 1 if self.counts.get("failed") else 0


def _file_size(job) -> int:
    """The scan's size in bytes (-1 when it is gone since it was listed: its task reports that)."""
    try:
        return os.path.getsize(job.src)
    except OSError:
        return -1


def _killed_entry(job: Job, chash, err) -> dict:
    from distributed import KilledWorker

    text = " ".join(str(err).split())[:200]
    if isinstance(err, KilledWorker):
        why = "the worker died while repairing it, again after a retry (out of memory? a crash in a library?)"
    else:
        why = f"the task failed on the cluster ({type(err).__name__}: {text})"
    return {"input": job.rel, "path": job.src, "size": None, "sha256": None, "config_hash": chash,
            "status": "failed", "outputs": [], "output_sizes": [], "seconds": 0.0, "holes": None,
            "filled": None, "fallback": None, "hole_failed": None,
            "error": why}


def run_batch(input_dir, outdir, *, config=None, pattern=None, recursive=False, workers=None, scheduler=None,
              resume=False, fail_fast=False, overwrite=False, live: bool | None = None, echo=None) -> BatchResult:
    """Repair every scan under ``input_dir`` into ``outdir``; see the module docstring.

    Raises ConfigError (bad config) or click.BadParameter (usage) before any scan is touched.
    """
    t_start = time.perf_counter()
    echo = echo or click.echo
    pipe = resolve_pipeline(config)  # validated once, before any scan is looked at
    chash = config_hash(pipe)
    input_dir, outdir = Path(input_dir), Path(outdir)
    if resume and overwrite:
        raise click.BadParameter("--resume and --overwrite exclude each other", param_hint="'--resume'")
    if not input_dir.is_dir():
        raise click.BadParameter(f"{input_dir}: {'not a directory' if input_dir.exists() else 'not found'}",
                                 param_hint="INPUT_DIR")
    if outdir.exists() and not outdir.is_dir():
        raise click.BadParameter(f"{outdir} is not a directory", param_hint="'-o' / '--outdir'")
    if outdir.resolve() == input_dir.resolve():
        raise click.BadParameter(f"{outdir} is the input folder (choose another output folder)",
                                 param_hint="'-o' / '--outdir'")
    if workers is not None and workers < 1:
        raise click.BadParameter("must be at least 1", param_hint="'--workers'")
    if workers is not None and scheduler not in (None, "local"):
        echo(f"scanmend: warning: --workers is ignored with --scheduler {scheduler} (the cluster's workers run "
             "the scans)", err=True)
    scans = find_scans(input_dir, pattern, recursive=recursive, exclude=[outdir])
    if not scans:
        what = f"matching '{pattern}'" if pattern else f"({', '.join(SUPPORTED_EXTENSIONS)})"
        raise click.BadParameter(f"no scans {what} in {input_dir}{'' if recursive else ' (try --recursive)'}",
                                 param_hint="INPUT_DIR")
    jobs = plan_jobs(scans, input_dir, outdir, pipe)
    if not (resume or overwrite):
        existing = [t for j in jobs for t in j.targets if (outdir / t).exists()]
        if existing:
            raise click.BadParameter(f"{outdir / existing[0]} exists ({len(existing)} output(s) of these scans in "
                                     f"{outdir}; use --resume to continue the batch or --overwrite to redo it)",
                                     param_hint="'-o' / '--outdir'")
    outdir.mkdir(parents=True, exist_ok=True)
    manifest_path = outdir / MANIFEST
    prior = latest_entries(manifest_path) if resume else {}
    for j in jobs:
        j.prior = prior.get(j.rel)
    tables = pipe.describe()
    live = sys.stderr.isatty() if live is None else live
    entries: dict = {}
    writer = ManifestWriter(manifest_path)
    progress = _Progress(len(jobs), live)
    stopped = False
    try:
        with dask_client(scheduler, workers) as client:
            from distributed import as_completed

            # the largest files first (popped from the end; equal sizes in path order): the longest scans start
            # early and the workers finish together (the sample scans, 2 workers: 54 -> 49 s wall)
            pending = sorted(jobs, key=lambda j: j.rel, reverse=True)
            pending.sort(key=_file_size)
            running = {}
            ac = as_completed()

            def submit_more():
                # only as many tasks in flight as worker threads: the display shows what really runs, and
                # --fail-fast has little to cancel
                while pending and len(running) < _threads(client):
                    job = pending.pop()
                    fut = client.submit(repair_task, job, tables, chash, resume, key=f"scanmend-{job.rel}-"
                                        f"{os.urandom(4).hex()}", pure=False)
                    running[fut.key] = (job, fut)
                    ac.add(fut)
                    progress.started(job.rel)

            submit_more()
            for fut in ac:
                job, _ = running.pop(fut.key)
                try:
                    entry = fut.result()
                except Exception as err:  # KilledWorker, or the worker could not unpickle the task
                    entry = _killed_entry(job, chash, err)
                entries[job.rel] = entry
                writer.append(entry)  # after the worker wrote (atomically) every output of the scan
                progress.finished(job.rel, entry)
                if fail_fast and entry["status"] == "failed":
                    stopped = True
                    for other, other_fut in running.values():
                        progress.dropped(other.rel)
                    client.cancel([f for _, f in running.values()])
                    break
                submit_more()
    finally:
        progress.stop()
        writer.close()
    for j in jobs:
        entries.setdefault(j.rel, {"input": j.rel, "status": "not run", "outputs": [], "error": None})
    counts = {s: sum(e["status"] == s for e in entries.values()) for s in ("repaired", "failed", "skipped",
                                                                             "not run")}
    result = BatchResult(entries=entries, jobs=jobs, seconds=time.perf_counter() - t_start, counts=counts)
    result.index = write_index(outdir, jobs, entries, pipe, chash, result, source=str(config or pipe.source))
    _print_summary(echo, jobs, entries)
    if stopped:
        echo(f"scanmend: --fail-fast: stopped at the first failure; {counts['not run']} scan(s) not run", err=True)
    echo(f"index: {result.index}")
    echo(f"{counts['repaired']} repaired, {counts['failed']} failed, {counts['skipped']} skipped")
    return result
