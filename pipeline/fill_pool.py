"""Fill holes in parallel: holes are independent, so a scan with many holes can use every core.

:func:`fill_holes` runs ``fill.run(scan, field, hole)`` for each job, on ``workers`` forked processes (each job's
scan, height field and hole reach the children through the fork, not through a pipe; only the patches travel back,
pickled), and returns the patches in job order.  The result is the same, to the bit, as filling the jobs one after
another: each hole's fill reads only its own job, and the children run the same code on the same inputs.

Processes rather than threads: a fill is mostly Python between numpy calls on small arrays, under the GIL; on the
2-core machine two threads filled a scan's holes 0.9-1.5x as fast as one, two processes 1.7-2.2x
(``benchmarks/README.md``, "Parallel holes").  The cost is a fork per worker and the patches' pickles: +0.1 s on
a 1 M-point scan with 5 small holes.

Nested parallelism: inside a ``scanmend batch`` Dask worker, which already runs one scan per core,
``workers = "auto"`` is one process (:func:`serial_in_this_context`, entered by ``pipeline/batch/task.py``); a
daemonic process (a Dask worker, a ``multiprocessing`` pool worker) may not fork children, so it always fills
serially.
"""

from __future__ import annotations

import contextlib
import contextvars
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Sequence

from stages.blocks import cores

__all__ = ["fill_holes", "resolve_workers", "serial_in_this_context"]

#: set inside a batch worker: "auto" means one process there (the batch already uses every core)
_NESTED_CAP: contextvars.ContextVar[int | None] = contextvars.ContextVar("scanmend_fill_workers_cap", default=None)

#: the jobs a forked child fills, by index (inherited through the fork: a 1 M-point scan is not pickled per hole)
_FORKED: tuple | None = None


@contextlib.contextmanager
def serial_in_this_context(cap: int = 1):
    """Within the block, ``workers = "auto"`` resolves to at most ``cap`` processes (a batch worker: 1)."""
    token = _NESTED_CAP.set(cap)
    try:
        yield
    finally:
        _NESTED_CAP.reset(token)


def resolve_workers(workers, n_jobs: int) -> int:
    """Processes to fill ``n_jobs`` holes with: ``workers`` (an int, or ``"auto"``: one per core, capped inside a
    batch worker), never more than the jobs, and 1 where this process may not fork (daemonic)."""
    if n_jobs <= 1 or mp.current_process().daemon:
        return 1
    if workers == "auto":
        n = cores()
        cap = _NESTED_CAP.get()
        if cap is not None:
            n = min(n, cap)
    else:
        n = int(workers)
    return max(1, min(n, n_jobs))


def _die_with_parent(parent: int):
    """Pool initializer: the worker is killed when the process that forked it dies (Linux ``PR_SET_PDEATHSIG``):
    a repair killed mid-fill (SIGKILL, out of memory) leaves no idle workers behind, which would otherwise wait
    for work forever (each holds the others' ends of the pool's pipes open)."""
    try:
        import ctypes
        import signal

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass
    if os.getppid() != parent:  # the parent died before the call above
        os._exit(1)


def _fill_forked(k: int):
    fill, jobs = _FORKED
    return k, fill.run(*jobs[k])


def fill_holes(fill, jobs: Sequence[tuple], *, workers="auto", progress: Callable[[str], None] | None = None):
    """Fill every job with ``fill.run(scan, field, hole)``; the patches, in the order of ``jobs``.

    Parameters
    ----------
    fill : FillStage
    jobs : sequence of (Scan, HeightField, Hole)
        Each hole with the scan and height field it belongs to (they need not be shared between jobs).
    workers : int or "auto"
        Processes to fill with (:func:`resolve_workers`); 1 fills in this process, one job after another.
    progress : callable, optional
        Called with a line now and then ("filling hole k/N with NAME").
    """
    global _FORKED
    say = progress or (lambda msg: None)
    jobs = list(jobs)
    n = len(jobs)

    def tell(done):
        if done == 1 or done % 50 == 0 or done == n:
            say(f"filling hole {done}/{n} with {fill.name}")

    n_proc = resolve_workers(workers, n)
    patches = [None] * n
    if n_proc > 1:
        # largest holes first (the longest fills start early; cells are a rough cost): the order of the results
        # is the jobs' order whatever the order of the fills
        order = sorted(range(n), key=lambda k: -int(jobs[k][2].cells))
        _FORKED = (fill, jobs)
        try:
            with ProcessPoolExecutor(max_workers=n_proc, mp_context=mp.get_context("fork"),
                                     initializer=_die_with_parent, initargs=(os.getpid(),)) as pool:
                futures = [pool.submit(_fill_forked, k) for k in order]
                done = 0
                for fut in futures:
                    k, patch = fut.result()
                    patches[k] = patch
                    done += 1
                    tell(done)
        except BrokenProcessPool:  # a child died (killed, out of memory): the holes it left are filled here
            pass
        finally:
            _FORKED = None
    left = [k for k in range(n) if patches[k] is None]
    for done, k in enumerate(left, start=n - len(left) + 1):
        tell(done)
        patches[k] = fill.run(*jobs[k])
    return patches
