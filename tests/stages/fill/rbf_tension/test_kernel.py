"""The RBF kernel module's helpers: the per-thread BLAS thread count every fill runs under."""

import pytest


def test_blas_threads_are_held_in_every_openblas_the_process_uses():
    """numpy and scipy each bring an OpenBLAS: a fill held to one thread in numpy's alone ran scipy.linalg's
    factorisations on two, so `scanmend repair` and `scanmend batch` (one thread everywhere) wrote different bits."""
    import scipy.linalg  # noqa: F401

    from stages.fill.rbf_tension.kernel import _blas_set_local_threads

    prev = _blas_set_local_threads(1)
    if prev is None:  # no OpenBLAS with per-thread counts here
        pytest.skip("no openblas_set_num_threads_local")
    assert len(prev) >= 2  # numpy's and scipy's (casadi's, loaded later by IPOPT, may come on top)
    assert _blas_set_local_threads(prev) == [1] * len(prev)
    assert _blas_set_local_threads(prev) == prev
