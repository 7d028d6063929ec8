"""Per-point passes over large arrays, a block at a time, on every core.

numpy's ufuncs, casts, gathers and ``einsum`` release the GIL on large arrays, so blocks of one pass run on
threads side by side: on the 2-core machine a 10 M-point rotation takes 0.32 s instead of 0.66 s. Each block is
computed exactly as it would be in a serial loop, so the results are the same to the bit.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

__all__ = ["for_blocks", "cores", "column_bounds", "openblas_libraries"]

_MIN_BLOCKS = 4  # fewer blocks than this: serial (a pool's start-up is not worth it)


def cores():
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1


def for_blocks(n, block, fn, *, threads=None):
    """Call ``fn(start, stop)`` for the blocks ``[0, block), [block, 2 block), ...`` of ``range(n)``.

    The calls may run on several threads at once, in any order: ``fn`` writes its block of preallocated outputs,
    or returns its block's result, and touches nothing else. A pool is made for the call and closed after it (a
    pool kept across calls would hang in a forked child, where its threads do not exist).

    Parameters
    ----------
    n : int
        Rows to cover.
    block : int
        Rows a block (> 0).
    fn : callable
        ``fn(start, stop)``.
    threads : int, optional
        At most this many threads; default: :func:`cores`, at most 4.

    Returns
    -------
    list
        What ``fn`` returned for each block, in the blocks' order.

    Raises
    ------
    ValueError
        ``block`` is not positive.
    """
    if block <= 0:
        raise ValueError(f"for_blocks: block must be > 0, got {block}")
    starts = range(0, n, block)
    nthreads = min(threads or min(cores(), 4), len(starts))
    if nthreads <= 1 or len(starts) < _MIN_BLOCKS:
        return [fn(s, min(s + block, n)) for s in starts]
    with ThreadPoolExecutor(nthreads) as pool:
        # list(): in order, and the first error of any block re-raised here
        return list(pool.map(lambda s: fn(s, min(s + block, n)), starts))


def openblas_libraries(match=""):
    """Paths of the OpenBLAS libraries this process has loaded (numpy, scipy and cvxopt each bring their own),
    those whose path holds ``match``, from ``/proc/self/maps``; [] where that does not exist."""
    try:
        with open("/proc/self/maps") as fh:
            return sorted({ln.split()[-1] for ln in fh if "openblas" in ln and ".so" in ln and match in ln})
    except OSError:  # pragma: no cover - not on Linux
        return []


def column_bounds(a, *, block=1 << 20):
    """Per-column minimum and maximum of ``a`` (N, K), N >= 1, a block of rows a thread (column by column: a
    reduction over axis 0 of a narrow array is several times slower than over one of its columns). NaN anywhere in
    a column makes both of its bounds NaN, as ``min`` and ``max`` do.

    Returns
    -------
    lo, hi : ndarray, shape (K,)
    """
    def bounds(s, e):
        cols = [a[s:e, j] for j in range(a.shape[1])]
        return [c.min() for c in cols], [c.max() for c in cols]

    lo, hi = (np.array(parts, dtype=a.dtype) for parts in zip(*for_blocks(len(a), block, bounds)))
    return lo.min(axis=0), hi.max(axis=0)
