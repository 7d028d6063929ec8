"""Sparse symmetric positive definite systems by a supernodal Cholesky factorisation (CHOLMOD, through cvxopt).

The reweighted least-squares fills (``fill.plateau``'s Huber-TGV) solve a sequence of normal equations with one
sparsity pattern. SuperLU factors each as a general matrix; CHOLMOD analyses the pattern once (fill-reducing
ordering, supernodes) and factors each matrix of it as ``L L^T``: on plateau's 8 561-unknown systems 15-20 ms a
solve against 150-180 ms, on 678 unknowns 0.6 against 2.7 ms; solutions agree to ~1e-12 relative
(``benchmarks/README.md``). A matrix that is not numerically positive definite falls back to SuperLU.

cvxopt's own OpenBLAS (which CHOLMOD's supernodes call) is held to one thread: its threads busy-wait, and a
solve's bits must not depend on how many cores the process found.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve

__all__ = ["SPDSolver"]

_CHOLMOD = None


def _cholmod():
    """cvxopt's CHOLMOD module, its OpenBLAS on one thread (once per process)."""
    global _CHOLMOD
    if _CHOLMOD is None:
        import ctypes

        import cvxopt
        import cvxopt.cholmod

        from stages.blocks import openblas_libraries

        for path in openblas_libraries("cvxopt"):  # its 0.3.15 has no per-thread count: the library's own
            fn = getattr(ctypes.CDLL(path), "openblas_set_num_threads", None)
            if fn is not None:
                fn.argtypes = [ctypes.c_int]
                fn(1)
        # supernodal (2), not simplicial (0): 15-20 against 54-66 ms on plateau's 8 561-unknown systems
        cvxopt.cholmod.options["supernodal"] = 2
        _CHOLMOD = (cvxopt, cvxopt.cholmod)
    return _CHOLMOD


def _lower(M):
    """The lower triangle of a sparse (n, n) matrix as sorted CSC pieces: (keys, rows, cols, values), ``keys =
    col * n + row`` ascending."""
    low = sparse.csc_matrix(M)
    low.sort_indices()
    n = low.shape[0]
    cols = np.repeat(np.arange(n, dtype=np.int64), np.diff(low.indptr))
    rows = low.indices.astype(np.int64)
    keep = rows >= cols
    rows, cols = rows[keep], cols[keep]
    return cols * n + rows, rows, cols, low.data[keep]


class SPDSolver:
    """Solves ``M x = b`` for a sequence of sparse symmetric positive definite ``M`` of one structure (the
    iterations of one reweighted least-squares problem): the symbolic analysis is made once, on ``pattern``
    (any matrix whose nonzeros include every ``M``'s: a product's exact cancellations drop entries from some ``M``
    and not from others), or on the first ``M``, and made again only for an ``M`` with an entry outside it.

    Parameters
    ----------
    pattern : sparse matrix, shape (n, n), optional
    """

    def __init__(self, pattern=None):
        self._keys = None  # the analysed lower triangle: keys, rows, cols (see _lower)
        self._symbolic = None
        self._matrix = None
        self.fallbacks = 0  # solves that went to SuperLU (not positive definite to CHOLMOD)
        self.analyses = 0
        if pattern is not None:
            keys, rows, cols, _ = _lower(pattern)
            self._analyse(keys, rows, cols)

    def _analyse(self, keys, rows, cols):
        """Take this lower-triangle pattern; CHOLMOD's analysis of it is made at the next solve."""
        self._keys, self._rows, self._cols = keys, rows, cols
        self._symbolic = None
        self._matrix = None  # cvxopt's matrix of the pattern, built at the first solve; later ones set its values
        self.analyses += 1

    def solve(self, M, b):
        """``x`` (n,) with ``M x = b``.

        Parameters
        ----------
        M : sparse matrix, shape (n, n)
            Symmetric positive definite; only its lower triangle is read.
        b : ndarray, shape (n,)

        Returns
        -------
        ndarray, shape (n,)

        Raises
        ------
        ValueError
            ``M`` is not square or ``b`` does not match it.
        """
        n = M.shape[0]
        b = np.asarray(b, dtype=np.float64)
        if M.shape != (n, n) or b.shape != (n,):
            raise ValueError(f"SPDSolver.solve: M must be square and b of its size, got {M.shape} and {b.shape}")
        cvxopt, cholmod = _cholmod()
        keys, rows, cols, vals = _lower(M)
        if self._keys is not None and np.array_equal(keys, self._keys):  # the pattern itself: the usual case
            values = vals
        else:
            pos = None if self._keys is None else np.searchsorted(self._keys, keys)
            if pos is not None and np.all(pos < len(self._keys)) and np.array_equal(self._keys[pos], keys):
                values = np.zeros(len(self._keys))  # M's entries in the analysed pattern, zeros where it has none
                values[pos] = vals
            else:
                self._analyse(keys, rows, cols)
                values = vals
        if self._matrix is None:
            self._matrix = cvxopt.spmatrix(values, self._rows, self._cols, (n, n))
        else:  # the values in the pattern's column-major order, which the keys' order is: no triplets to sort
            self._matrix.V = cvxopt.matrix(values)
        A = self._matrix
        if self._symbolic is None:
            self._symbolic = cholmod.symbolic(A)
        try:
            cholmod.numeric(A, self._symbolic)
        except ArithmeticError:  # not positive definite to rounding: LU
            self.fallbacks += 1
            self._symbolic = None  # the failed factor is not reused
            return spsolve(sparse.csc_matrix(M), b)
        x = cvxopt.matrix(b.copy())
        cholmod.solve(self._symbolic, x)
        return np.array(x).ravel()
