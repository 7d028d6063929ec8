"""Per-point passes over large arrays, a block at a time, on every core.

numpy's ufuncs, casts, gathers and ``einsum`` release the GIL on large arrays, so blocks of one pass run on
threads side by side: on the 2-core machine a 10 M-point rotation takes 0.32 s instead of 0.66 s. Each block is
computed exactly as it would be in a serial loop, so the results are the same to the bit.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

__all__ = ["for_blocks", "cores", "column_bounds"]

_MIN_BLOCKS = 4  # fewer blocks than this: serial (a pool's start-up is not worth it)


def cores():
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1


def for_blocks(n, block, fn, *, threads=None):
    """Call ``fn(start, stop)`` for the blocks ``[0, block), [block, 2 block), ...`` of ``range(n)``.

    The calls may run on several threads at once, in any order: ``fn`` writes its block of preallocated outputs
    and nothing else (its return value is dropped). A pool is made for the call and closed after it (a pool
    kept across calls would hang in a forked child, where its threads do not exist).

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
        for s in starts:
            fn(s, min(s + block, n))
        return
    with ThreadPoolExecutor(nthreads) as pool:
        # list(): re-raise the first error of any block here
        list(pool.map(lambda s: fn(s, min(s + block, n)), starts))


def column_bounds(a, *, block=1 << 20):
    """Per-column minimum and maximum of ``a`` (N, K), N >= 1, a block of rows a thread (column by column: a
    reduction over axis 0 of a narrow array is several times slower than over one of its columns). NaN anywhere in
    a column makes both of its bounds NaN, as ``min`` and ``max`` do.

    Returns
    -------
    lo, hi : ndarray, shape (K,)
    """
    n, k = a.shape
    starts = range(0, n, block)
    lo = np.empty((len(starts), k), dtype=a.dtype)
    hi = np.empty((len(starts), k), dtype=a.dtype)

    def bounds(s, e):
        for j in range(k):
            col = a[s:e, j]
            lo[s // block, j] = col.min()
            hi[s // block, j] = col.max()

    for_blocks(n, block, bounds)
    return lo.min(axis=0), hi.max(axis=0)
