"""stages.fill.spd: CHOLMOD's solves of the reweighted least-squares systems."""

import numpy as np
import pytest
from scipy import sparse
from scipy.sparse.linalg import spsolve

from stages.fill.spd import SPDSolver


def _laplacian_system(n, rng):
    """A (n*n, n*n) grid least-squares normal matrix A^T W A + tiny I, W random positive."""
    d = sparse.diags([np.ones(n - 1), -np.ones(n - 1)], [0, 1], shape=(n - 1, n))
    grad = sparse.vstack([sparse.kron(sparse.identity(n), d), sparse.kron(d, sparse.identity(n))]).tocsr()
    A = sparse.vstack([grad, sparse.identity(n * n) * 0.1]).tocsr()
    w = rng.uniform(0.1, 2.0, A.shape[0])
    return (A.T @ sparse.diags(w) @ A).tocsc(), A


def test_solves_as_lu_does_and_analyses_once():
    rng = np.random.default_rng(0)
    _, A = _laplacian_system(30, rng)
    absA = abs(A)
    solver = SPDSolver(pattern=absA.T @ absA)
    for _ in range(4):  # reweighted: one pattern, new values
        w = rng.uniform(0.1, 2.0, A.shape[0])
        M = (A.T @ sparse.diags(w) @ A).tocsc()
        b = rng.normal(size=M.shape[0])
        x = solver.solve(M, b)
        assert np.max(np.abs(x - spsolve(M, b))) <= 1e-10 * np.max(np.abs(x))
        assert np.max(np.abs(M @ x - b)) <= 1e-10 * np.max(np.abs(b))
    assert solver.analyses == 1 and solver.fallbacks == 0


def test_a_solver_reused_gives_the_bits_of_a_new_one():
    """Later solves set the values of the one cvxopt matrix of the pattern (no triplets to sort again): the same
    solution, bit for bit, as a solver made for that matrix alone; after a matrix outside the pattern too."""
    rng = np.random.default_rng(2)
    _, A = _laplacian_system(12, rng)
    absA = abs(A)
    pattern = absA.T @ absA
    reused = SPDSolver(pattern=pattern)
    for k in range(4):
        M = (A.T @ sparse.diags(rng.uniform(0.1, 2.0, A.shape[0])) @ A).tocsc()
        if k == 2:  # entries outside the pattern: analysed anew on M's, the matrix built anew
            M = (M + sparse.eye(M.shape[0], k=-40) * 1e-3 + sparse.eye(M.shape[0], k=40) * 1e-3).tocsc()
            pattern = M
        b = rng.normal(size=M.shape[0])
        assert np.array_equal(reused.solve(M, b), SPDSolver(pattern=pattern).solve(M, b))
    assert reused.analyses == 2


def test_an_entry_outside_the_pattern_is_analysed_anew():
    rng = np.random.default_rng(1)
    M, _ = _laplacian_system(8, rng)
    solver = SPDSolver(pattern=sparse.identity(M.shape[0]))
    b = rng.normal(size=M.shape[0])
    assert np.allclose(solver.solve(M, b), spsolve(M, b), rtol=1e-10, atol=1e-12)
    assert solver.analyses == 2


def test_not_positive_definite_falls_back_to_lu():
    M = sparse.csc_matrix(np.array([[1.0, 2.0], [2.0, 1.0]]))  # symmetric, indefinite
    solver = SPDSolver()
    x = solver.solve(M, np.array([3.0, 3.0]))
    assert np.allclose(x, [1.0, 1.0]) and solver.fallbacks == 1


def test_invalid_input():
    with pytest.raises(ValueError, match=r"^SPDSolver.solve: M must be square and b of its size, got \(2, 2\) and "
                                         r"\(3,\)$"):
        SPDSolver().solve(sparse.identity(2, format="csc"), np.ones(3))
