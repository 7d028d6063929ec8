"""Tests of the non-linear Powell-Sabin constraints (stages/fill/powell_sabin/constraints.py, fit_powell_sabin(area=, curvature=))."""

import numpy as np
import pytest

from stages.fill.powell_sabin import constraints as pc
from stages.fill.powell_sabin import fit_powell_sabin
from stages.fill.powell_sabin.spline import integrate_over_triangles
from stages.fill.regions import Ellipse

DISK = Ellipse(center=(0.5, 0.5), semi_axes=(0.225, 0.225))
_G = (np.arange(100) + 0.5) / 100
GRID = np.stack(np.meshgrid(_G, _G, indexing="ij"), axis=-1).reshape(-1, 2)


def franke(xy):
    x, y = xy[:, 1], xy[:, 0]
    return (0.75 * np.exp(-((9 * x - 2) ** 2 + (9 * y - 2) ** 2) / 4) + 0.75 * np.exp(-(9 * x + 1) ** 2 / 49
            - (9 * y + 1) / 10) + 0.5 * np.exp(-((9 * x - 7) ** 2 + (9 * y - 3) ** 2) / 4)
            - 0.2 * np.exp(-(9 * x - 4) ** 2 - (9 * y - 7) ** 2))


def semisphere(xy):
    return np.sqrt(np.maximum(0.25 - np.sum((xy - 0.5) ** 2, axis=1), 0.0))


@pytest.fixture(scope="module")
def franke9():
    return fit_powell_sabin(GRID, franke(GRID), DISK, m=9)


def test_elevation_matrix_and_facets():
    for k in (0, 1, 4, 7):
        mu, E = pc.elevation_matrix(k)
        N = k + 2
        assert len(mu) == (N + 1) * (N + 2) // 2 and np.allclose(E.sum(axis=1), 1.0)
        idx, sign, _ = pc.net_facets(k)
        assert len(idx) == N**2 and (sign > 0).sum() == N * (N + 1) // 2
    with pytest.raises(ValueError, match=r"^elevation must be an integer >= 0, got -1$"):
        pc.elevation_matrix(-1)


def test_net_area_exact_derivatives_and_coefficients(franke9):
    net = pc.NetArea(franke9, 2)
    rng = np.random.default_rng(0)
    a = franke9.alpha + rng.normal(0, 0.5, franke9.n_unknowns)
    v = rng.normal(size=franke9.n_unknowns)
    e = 1e-6
    fd = (net.value(a + e * v) - net.value(a - e * v)) / (2 * e)
    assert abs(fd - net.gradient(a) @ v) < 1e-7 * max(1, abs(fd))
    fdh = (net.gradient(a + e * v) - net.gradient(a - e * v)) / (2 * e)
    assert np.abs(fdh - net.hessian(a) @ v).max() < 1e-6 * np.abs(fdh).max()
    c00, c0, C, _ = net.coefficients(dense=True)
    ar2 = net.facet_areas(a) ** 2
    assert np.abs(c00 + c0 @ a + np.einsum("i,lij,j->l", a, C, a) - ar2).max() < 1e-12 * ar2.max()
    assert net.L == 6 * 16 * 38


def test_net_area_decreases_to_graph_area(franke9):
    vals = [franke9.net_area(k) for k in (0, 4, 7, 20)]
    A = franke9.area()
    assert all(v1 > v2 for v1, v2 in zip(vals, vals[1:])) and vals[-1] > A
    assert vals[2] - A < 0.02 * A  # measured: 0.42797 vs 0.42702 at k = 7


@pytest.mark.parametrize("f, A, branch, lo, hi", [(franke, 0.8, None, 0.784, 0.816),
                                                  (franke, 1.8, None, 1.764, 1.836),
                                                  (semisphere, 0.7, "above", 0.686, 0.714)])
def test_prescribed_area_met_within_2_percent_k7(f, A, branch, lo, hi):
    r = fit_powell_sabin(GRID, f(GRID), DISK, m=9, area=A, elevation=7, branch=branch)
    assert r.area_target == A and abs(r.net_area() - A) < 1e-3 * A
    assert lo < r.area() < hi  # measured 0.7958 / 1.7900 / 0.6966 (paper 0.798 / 1.787 / 0.689)
    assert r.E_r is not None and r.iterations > 0 and r.formulation == "minJ2-eq-ipopt"
    conv = [c for c in r.candidates if c["converged"]]
    if branch is None:  # default: the best E_r of every start (bumps on both sides) and formulation
        assert {c["start"] for c in r.candidates} == {"c1", "bump-above", "bump-below"}
        assert r.E_r == min(c["E_r"] for c in conv)
    else:
        assert r.branch == branch and {c["start"] for c in r.candidates} == {"c1", "bump-" + branch}
        assert r.E_r == min(c["E_r"] for c in conv if c["branch"] == branch)


def test_newton_matches_ipopt_and_least_squares():
    """The three solvers agree on the minimisers they share (Franke T⁵, A = 0.8, k = 2, μ = 1e-3)."""
    P = GRID[::4]
    fill = fit_powell_sabin(P, franke(P), DISK, m=5)
    net = pc.NetArea(fill, 2)
    out = {}
    for solver in ("newton", "ipopt", "least_squares"):
        s = pc.solve_constrained(fill, area=0.8, net=net, mu=1e-3, solver=solver, o1_only_as_fallback=False)
        out[solver] = {(c["formulation"].split("-")[0], c["start"]): c for c in s.candidates}
        assert all(c["converged"] for c in s.candidates)
    for key in (("O1", "c1"), ("O1", "bump-below"), ("O1", "bump-above")):
        e = [out[s][key]["E_r"] for s in ("newton", "ipopt", "least_squares")]
        assert max(e) - min(e) < 1e-4 * max(e)
    for start in ("c1", "bump-above"):
        e = [out[s][("minJ2", start)]["E_r"] for s in ("newton", "ipopt")]
        assert abs(e[0] - e[1]) < 1e-6 * e[1]
        assert e[0] < out["newton"][("O1", start)]["E_r"]  # minJ2-eq beats O₁ where both converge


def test_auto_area_franke_within_10_percent(franke9):
    true = integrate_over_triangles(lambda xy: np.sqrt(1 + np.sum(np.stack([
        (franke(xy + [1e-6, 0]) - franke(xy - [1e-6, 0])) / 2e-6,
        (franke(xy + [0, 1e-6]) - franke(xy - [0, 1e-6])) / 2e-6], 1) ** 2, 1)), franke9.hole_triangles, order=16)
    est = pc.estimate_area_opt(franke9, 7)
    assert abs(est["A"] / true - 1) < 0.10  # measured -1.9 % (band-const); straight line +22.9 %


def test_curvature_t22_semisphere_met():
    pts = [((0.36, 0.5), 5.0), ((0.64, 0.5), 5.0)]
    r = fit_powell_sabin(GRID, semisphere(GRID), DISK, m=22, curvature=pts)
    for c in r.curvature_info:
        assert abs(c["achieved"] - 5.0) < 1e-6 and c["piece"] in c["pieces"]  # paper: 4.734 / 4.812
        assert abs(r.mean_curvature(np.array([c["point"]]), piece=c["piece"])[0] - c["achieved"]) < 1e-9
    assert r.mu == 1e-4 and r.formulation == "minJ2-eq-ipopt"


def test_invalid_constraint_inputs():
    with pytest.raises(ValueError, match=r"^area must be None, 'auto' or a finite number > 0, got -1$"):
        fit_powell_sabin(GRID, franke(GRID), DISK, m=5, area=-1)
    with pytest.raises(ValueError, match=r"^solver must be 'newton', 'ipopt' or 'least_squares', got 'knitro'$"):
        fit_powell_sabin(GRID, franke(GRID), DISK, m=5, area=1.0, solver="knitro")
    with pytest.raises(ValueError, match=r"^mu must be 'auto' or a number in \(0, 1\), got 2$"):
        fit_powell_sabin(GRID, franke(GRID), DISK, m=5, area=1.0, mu=2)
    with pytest.raises(ValueError, match=r"^curvature point \(0\.05, 0\.05\): curvature point \(0\.05, 0\.05\) is "
                                         r"not inside H\*$"):
        fit_powell_sabin(GRID, franke(GRID), DISK, m=5, curvature=[((0.05, 0.05), 1.0)])


def test_non_convergence_raises():
    with pytest.raises(RuntimeError, match=r"^Powell-Sabin constrained fill did not converge \(O1-ls from c1"):
        fit_powell_sabin(GRID, franke(GRID), DISK, m=5, area=1.5, solver="least_squares", max_iter=1)
    with pytest.raises(RuntimeError, match=r"^Powell-Sabin constrained fill did not converge \(minJ2-eq-newton "
                                           r"from c1: iteration cap; O1-newton from c1: iteration cap"):
        fit_powell_sabin(GRID, franke(GRID), DISK, m=5, area=1.5, mu=1e-3, max_iter=1, solver="newton")
    with pytest.raises(RuntimeError, match=r"^Powell-Sabin constrained fill did not converge \(minJ2-eq-ipopt "
                                           r"from c1: Maximum_Iterations_Exceeded; O1-ipopt from c1: "
                                           r"Maximum_Iterations_Exceeded; minJ2-eq-ipopt from bump-above: "):
        fit_powell_sabin(GRID, franke(GRID), DISK, m=5, area=1.5, mu=1e-3, max_iter=1)


def test_ipopt_exact_hessian_above_the_old_size_limit():
    """IPOPT runs itself (exact Hessian from numpy, no hand-over to Newton) on a problem with n·L = 4.0e6, twice the
    former EXACT_HESSIAN_LIMIT of 2e6 (Franke T¹⁵, k = 7: n = 96, L = 41 796; ~2 s in all), and reaches the same
    KKT points as the Newton SQP.  Tolerance: both stop at |net − A| ≲ 1e-10 with a vanishing step, so E_r agrees
    to rounding (measured 2e-14 relative); 1e-8 leaves room for rounding on other BLAS builds while the starts'
    KKT points differ by > 20 % (604.3 / 791.4 for the bump starts), so a solver on another branch fails.  With a
    curvature constraint added both constraints are met and IPOPT's best E_r is no worse than Newton's (measured
    666.63 vs 666.94: Newton's SQP from the C¹ start stalls there and its O1 fallback is worse)."""
    fill = fit_powell_sabin(GRID, franke(GRID), DISK, m=15)
    net = pc.NetArea(fill, 7)
    assert fill.n_unknowns * net.L > 2_000_000
    out = {s: pc.solve_constrained(fill, area=0.8, net=net, mu=1e-3, solver=s) for s in ("newton", "ipopt")}
    ip = out["ipopt"]
    assert ip.formulation == "minJ2-eq-ipopt" and all(c["formulation"].endswith("-ipopt") for c in ip.candidates)
    assert abs(net.value(ip.alpha) - 0.8) < 1e-9
    assert abs(ip.E_r - out["newton"].E_r) < 1e-8 * out["newton"].E_r
    by_start = {s: {c["start"]: c for c in out[s].candidates if c["formulation"].startswith("minJ2")} for s in out}
    for start in ("bump-above", "bump-below"):
        e = [by_start[s][start]["E_r"] for s in ("newton", "ipopt")]
        assert abs(e[0] - e[1]) < 1e-8 * e[0]
    cons = [pc.CurvatureConstraint(fill, (0.5, 0.5), 2.0)]
    both = {s: pc.solve_constrained(fill, area=0.8, net=net, curvature=cons, mu=1e-3, solver=s)
            for s in ("newton", "ipopt")}
    ip = both["ipopt"]
    assert ip.formulation == "minJ2-eq-ipopt" and abs(net.value(ip.alpha) - 0.8) < 1e-9
    assert abs(cons[0].value(ip.alpha) - 2.0) < 1e-9
    assert ip.E_r <= both["newton"].E_r * (1 + 1e-8)


def test_constraint_on_a_hole_without_interior_knots_is_refused():
    from stages.fill.regions import Ellipse

    tiny = Ellipse(center=(0.5, 0.5), semi_axes=(0.01, 0.01))
    with pytest.raises(ValueError, match=r"^H\* has no interior knot: no unknowns left for an area or curvature "
                                         r"constraint"):
        fit_powell_sabin(GRID, franke(GRID), tiny, m=5, area=1.0)
