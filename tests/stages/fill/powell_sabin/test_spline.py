"""Tests of the Powell-Sabin spline space (stages/fill/powell_sabin/spline.py)."""

import numpy as np
import pytest

from stages.fill.powell_sabin.spline import PSSpace, integrate_over_triangles, triangle_rule

# q(x, y) = 1 + 2x - y + 3x² - xy + 2y²
HESS_Q = np.array([[6.0, -1.0], [-1.0, 4.0]])


def q(xy):
    x, y = xy[:, 0], xy[:, 1]
    return 1 + 2 * x - y + 3 * x**2 - x * y + 2 * y**2


def q_grad(xy):
    x, y = xy[:, 0], xy[:, 1]
    return np.stack([2 + 6 * x - y, -1 - x + 4 * y], axis=1)


def macro_edge_jumps(space, coeffs, ts=(0.05, 0.2, 0.37, 0.5, 0.63, 0.8, 0.95)):
    """Max |value jump| and |gradient jump| across every interior macro edge, relative to the data's scale.

    Each side is evaluated with its own polynomial piece (``piece=``), at points along the edge on both sides of R.
    """
    s = space.spline(coeffs)
    inner = np.nonzero(space.edge_triangles[:, 1] >= 0)[0]
    P, Q = space.knots[space.edges[inner, 0]], space.knots[space.edges[inner, 1]]
    tA, tB = space.edge_triangles[inner, 0], space.edge_triangles[inner, 1]

    def piece(tri, X):
        Xh = np.c_[X, np.ones(len(X))]
        taus = np.einsum("kmab,kb->kma", space.micro_map[tri], Xh)
        return np.argmax(taus.min(axis=2), axis=1)

    jv = jg = 0.0
    for t in ts:
        X = (1 - t) * P + t * Q
        pa, pb = (tA, piece(tA, X)), (tB, piece(tB, X))
        jv = max(jv, np.abs(s(X, piece=pa) - s(X, piece=pb)).max())
        jg = max(jg, np.abs(s.gradient(X, piece=pa) - s.gradient(X, piece=pb)).max())
    data = coeffs.reshape(-1, 3)
    return jv / np.abs(data[:, 0]).max(), jg / np.abs(data[:, 1:]).max()


@pytest.mark.parametrize("m, domain", [(6, (0, 1, 0, 1)), ((4, 7), (-1.0, 2.0, 0.5, 1.5))])
def test_c1_random_hermite_data(m, domain):
    rng = np.random.default_rng(11)
    S = PSSpace(m, domain=domain)
    c = rng.standard_normal(S.n_dofs)
    jv, jg = macro_edge_jumps(S, c)
    assert jv < 1e-10 and jg < 1e-10


def test_c1_with_injected_interior_points():
    # per-triangle random interior points: the default edge rule (crossing of Ω_T Ω_T') keeps C¹ ...
    rng = np.random.default_rng(3)
    S0 = PSSpace(5)
    b = rng.uniform(0.2, 0.5, size=(S0.n_triangles, 3))
    b /= b.sum(axis=1, keepdims=True)
    S = PSSpace(5, interior_point=b)
    assert np.abs(S.edge_lambda - 0.5).max() > 0.05  # the split really moved
    c = rng.standard_normal(S.n_dofs)
    jv, jg = macro_edge_jumps(S, c)
    assert jv < 1e-10 and jg < 1e-10
    # ... but forcing the midpoint (now off the Ω_T Ω_T' segments) breaks it
    Sbad = PSSpace(5, interior_point=b, edge_lambda=0.5)
    jv, jg = macro_edge_jumps(Sbad, c)
    assert jv < 1e-10  # values stay continuous (the edge curve only depends on the edge data)
    assert jg > 1e-2


def test_c1_check_fails_when_edge_points_move_off_incenter_segment():
    rng = np.random.default_rng(5)
    S = PSSpace(6, edge_lambda=0.4)
    c = rng.standard_normal(S.n_dofs)
    jv, jg = macro_edge_jumps(S, c)
    assert jv < 1e-10
    assert jg > 1e-2
    # quadratic data stay C¹ whatever the split (the design notes' remark)
    jv, jg = macro_edge_jumps(S, S.interpolant(q, q_grad).coeffs)
    assert jg < 1e-10


def test_c1_across_micro_edges():
    rng = np.random.default_rng(8)
    S = PSSpace(4)
    s = S.spline(rng.standard_normal(S.n_dofs))
    # micro edges R_e-Ω and V_i-Ω of every macro triangle, points strictly inside the macro triangle
    mv = S.micro_vertices
    worst_v = worst_g = 0.0
    for t in (0.25, 0.5, 0.75):
        for e in range(3):
            X = (1 - t) * S.split_points[:, e] + t * S.omega  # on R_e Ω: micro 2e | 2e+1
            tri = np.arange(S.n_triangles)
            va, vb = s(X, piece=(tri, 2 * e)), s(X, piece=(tri, 2 * e + 1))
            ga, gb = s.gradient(X, piece=(tri, 2 * e)), s.gradient(X, piece=(tri, 2 * e + 1))
            worst_v, worst_g = max(worst_v, np.abs(va - vb).max()), max(worst_g, np.abs(ga - gb).max())
            Y = (1 - t) * mv[:, 2 * e + 1, 1] + t * S.omega  # on V_j Ω: micro 2e+1 | 2e+2
            n2 = (2 * e + 2) % 6
            va, vb = s(Y, piece=(tri, 2 * e + 1)), s(Y, piece=(tri, n2))
            ga, gb = s.gradient(Y, piece=(tri, 2 * e + 1)), s.gradient(Y, piece=(tri, n2))
            worst_v, worst_g = max(worst_v, np.abs(va - vb).max()), max(worst_g, np.abs(ga - gb).max())
    assert worst_v < 1e-10 * np.abs(s.coeffs).max()
    assert worst_g < 1e-10 * np.abs(s.coeffs).max()


def test_split_geometry_matches_design():
    S = PSSpace(5)
    assert S.n_triangles == 50 and S.n_knots == 36
    assert np.abs(S.edge_lambda - 0.5).max() < 1e-14
    np.testing.assert_allclose(S.beta[0], [np.sqrt(2) - 1, (2 - np.sqrt(2)) / 2, (2 - np.sqrt(2)) / 2], atol=1e-15)
    h = 0.2
    r = h * (1 - 1 / np.sqrt(2))
    np.testing.assert_allclose(S.omega[0], [r, r], atol=1e-15)  # L_00
    np.testing.assert_allclose(S.omega[1], [h - r, h - r], atol=1e-15)  # U_00
    T = h * h / 2
    np.testing.assert_allclose(np.sort(S.micro_area[0]), np.sort([0.146447, 0.146447, 0.207107, 0.207107,
                                                                  0.146447, 0.146447]) * T, rtol=1e-5)
    np.testing.assert_allclose(S.micro_area.sum(axis=1), T, rtol=1e-13)
    # anti-diagonal mesh: L_00 = [v00, v10, v01]
    np.testing.assert_allclose(S.tri_vertices[0], [[0, 0], [h, 0], [0, h]])


def test_quadratic_reproduced_by_hermite_interpolation():
    rng = np.random.default_rng(0)
    S = PSSpace((5, 3), domain=(-1, 1, 0, 2))
    s = S.interpolant(q, q_grad)
    P = np.r_[rng.uniform([-1, 0], [1, 2], size=(2000, 2)), S.knots, S.split_points.reshape(-1, 2),
              S.omega, [[1.0, 2.0], [-1.0, 0.0]]]
    assert np.abs(s(P) - q(P)).max() < 1e-12
    assert np.abs(s.gradient(P) - q_grad(P)).max() < 1e-12
    assert np.abs(s.hessian(P) - HESS_Q).max() < 1e-10


def test_collocation_matrix_matches_evaluation():
    rng = np.random.default_rng(1)
    S = PSSpace(7)
    c = rng.standard_normal(S.n_dofs)
    P = rng.random((500, 2))
    s = S.spline(c)
    np.testing.assert_allclose(S.collocation_matrix(P) @ c, s(P), atol=1e-12)
    np.testing.assert_allclose(S.collocation_matrix(P, deriv="dx") @ c, s.gradient(P)[:, 0], atol=1e-10)
    np.testing.assert_allclose(S.collocation_matrix(P, deriv="dy") @ c, s.gradient(P)[:, 1], atol=1e-10)
    assert S.collocation_matrix(P).getnnz(axis=1).max() <= 9


def _square_integral(f, domain, n=8):
    """Tensor Gauss-Legendre over a rectangle (exact for degree <= 2n-1 per variable)."""
    x0, x1, y0, y1 = domain
    g, w = np.polynomial.legendre.leggauss(n)
    xs, ys = x0 + (g + 1) * (x1 - x0) / 2, y0 + (g + 1) * (y1 - y0) / 2
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    W = np.outer(w, w) * (x1 - x0) * (y1 - y0) / 4
    return float(np.sum(W * f(np.c_[X.ravel(), Y.ravel()]).reshape(X.shape)))


def test_element_matrices_exact_on_polynomials():
    dom = (-0.5, 1.5, 0.0, 1.0)
    S = PSSpace((4, 3), domain=dom)
    s = S.interpolant(q, q_grad)
    c = s.coeffs
    area = 2.0
    # mass: ∫ q², and a cross term ∫ q·p with p = x - 3y
    p = lambda xy: xy[:, 0] - 3 * xy[:, 1]
    pg = lambda xy: np.tile([1.0, -3.0], (len(xy), 1))
    cp = S.interpolant(p, pg).coeffs
    M = S.assemble("mass")
    np.testing.assert_allclose(c @ M @ c, _square_integral(lambda xy: q(xy) ** 2, dom), rtol=1e-12)
    np.testing.assert_allclose(cp @ M @ c, _square_integral(lambda xy: q(xy) * p(xy), dom), rtol=1e-12)
    np.testing.assert_allclose(S.energy(c, "mass"), _square_integral(lambda xy: q(xy) ** 2, dom), rtol=1e-12)
    # |q|₁² = ∫ |∇q|²
    g2 = _square_integral(lambda xy: np.sum(q_grad(xy) ** 2, axis=1), dom)
    np.testing.assert_allclose(S.energy(c, "grad"), g2, rtol=1e-12)
    np.testing.assert_allclose(c @ S.assemble("grad") @ c, g2, rtol=1e-10)
    np.testing.assert_allclose(cp @ S.assemble("grad") @ c,
                               _square_integral(lambda xy: np.sum(q_grad(xy) * pg(xy), axis=1), dom), rtol=1e-12)
    # |q|₂² with the literal (1,1,1) and rotation-invariant (1,2,1) weights; ∫ (Δq)²
    np.testing.assert_allclose(S.energy(c, "hess"), (36 + 1 + 16) * area, rtol=1e-12)
    np.testing.assert_allclose(S.energy(c, "hess", weights=(1, 2, 1)), (36 + 2 + 16) * area, rtol=1e-12)
    np.testing.assert_allclose(c @ S.assemble("hess") @ c, 53 * area, rtol=1e-9)
    np.testing.assert_allclose(S.energy(c, "laplace"), 100 * area, rtol=1e-12)
    np.testing.assert_allclose(c @ S.assemble("laplace") @ c, 100 * area, rtol=1e-9)
    # restriction to a subset of triangles
    half = np.zeros(S.n_triangles, dtype=bool)
    half[::2] = True  # every L_ij = half the area
    np.testing.assert_allclose(S.energy(c, "hess", half), 53 * area / 2, rtol=1e-12)


def test_element_matrix_symmetric_psd_and_kernel():
    S = PSSpace(3)
    K2 = S.element_matrices("hess")
    assert np.abs(K2 - np.swapaxes(K2, 1, 2)).max() < 1e-9 * np.abs(K2).max()
    ev = np.linalg.eigvalsh(K2[0])
    assert ev.min() > -1e-9 * ev.max()
    assert np.sum(ev < 1e-9 * ev.max()) == 3  # kernel of |·|₂ on one macro element: the linears


def test_triangle_rule_exact():
    tri = np.array([[[0.1, 0.2], [1.3, 0.0], [0.4, 0.9]]])
    bary, w = triangle_rule(6)
    assert abs(w.sum() - 1) < 1e-14
    # ∫ x^a y^b for a + b <= 10 against a high-order reference
    for a, b in [(0, 0), (3, 2), (5, 5), (10, 0)]:
        f = lambda xy: xy[:, 0] ** a * xy[:, 1] ** b
        ref = integrate_over_triangles(f, tri, order=20)
        assert abs(integrate_over_triangles(f, tri, order=6) - ref) < 1e-13 * max(1, abs(ref))


def test_graph_area_of_plane_and_convergence():
    S = PSSpace(4)
    plane = S.interpolant(lambda xy: 2 * xy[:, 0] - xy[:, 1], lambda xy: np.tile([2.0, -1.0], (len(xy), 1)))
    assert abs(plane.area() - np.sqrt(6.0)) < 1e-13
    rng = np.random.default_rng(2)
    s = S.spline(rng.standard_normal(S.n_dofs))
    # random data give a near-cone integrand (|∇s| with ∇s ≈ 0 and |∇²s| ~ 1/h²): slow but steady convergence
    ref = s.area(order=30, subdiv=5)
    assert abs(s.area() - ref) < 1e-7 * ref


def test_pieces_and_mean_curvature_of_semisphere():
    # (0.5, 0.5) is the split point of a hypotenuse for odd m (4 pieces) and a knot for even m (12 pieces)
    assert len(PSSpace(5).pieces_at((0.5, 0.5))) == 4
    S = PSSpace(40)
    assert len(S.pieces_at((0.5, 0.5))) == 12

    # only the knots around (0.5, 0.5) matter there; keep the data finite near the rim r = 0.5
    def h2(xy):
        return np.sqrt(np.maximum(0.25 - np.sum((xy - 0.5) ** 2, axis=1), 1e-4))

    def h2g(xy):
        return -(xy - 0.5) / h2(xy)[:, None]

    s = S.interpolant(h2, h2g)
    K = np.array(list(s.mean_curvature_pieces((0.5, 0.5)).values()))
    assert np.abs(K + 2.0).max() < 5e-3  # exact -2; the Hessian is piecewise constant, pieces differ by ~1e-3


def test_default_piece_rule_on_edges():
    S = PSSpace(2)
    tri, micro, tau = S.locate(np.array([[0.5, 0.0], [0.25, 0.25], [1.0, 1.0], [0.0, 0.0]]))
    # (0.5, 0): square (1, 0) -> L_10 = 2; anti-diagonal point (0.25, 0.25) -> L_00; (1, 1) -> U_11 (clamped)
    assert tri.tolist() == [4, 0, 7, 0]
    assert np.all(tau >= -1e-12)


def test_invalid_inputs():
    with pytest.raises(ValueError, match=r"^PSSpace: m must be a positive integer or a pair of them, got 0$"):
        PSSpace(0)
    with pytest.raises(ValueError, match=r"^PSSpace: domain must be finite \(x0, x1, y0, y1\) with x0 < x1"):
        PSSpace(3, domain=(1, 0, 0, 1))
    with pytest.raises(ValueError, match=r"^PSSpace: edge split parameters must lie strictly inside \(0, 1\)$"):
        PSSpace(3, edge_lambda=1.5)
    with pytest.raises(ValueError, match=r"^PSSpace: interior_point must be 'incenter', 'centroid' or barycentrics"):
        PSSpace(3, interior_point="orthocenter")
    S = PSSpace(3)
    with pytest.raises(ValueError, match=r"^1 point\(s\) lie outside the domain \(0.0, 1.0, 0.0, 1.0\)$"):
        S.locate(np.array([[0.5, 0.5], [1.5, 0.5]]))
    with pytest.raises(ValueError, match=r"^xy must have shape \(K, 2\), got \(3,\)$"):
        S.locate(np.zeros(3))
    with pytest.raises(ValueError, match=r"^PSSpline: expected 48 coefficients, got 5$"):
        S.spline(np.zeros(5))
    with pytest.raises(ValueError, match=r"^micro_matrices: kind must be"):
        S.assemble("bogus")
