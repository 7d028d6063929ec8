"""Tests of the C¹ Powell-Sabin fit and minimal-energy fill (stages/fill/powell_sabin/fit.py)."""

import numpy as np
import pytest

from stages.fill.powell_sabin import fit as fps
from stages.fill.powell_sabin import fill_hole_ps, fit_powell_sabin
from stages.fill.powell_sabin.spline import PSSpace, integrate_over_triangles
from stages.fill.regions import CellRegion, Ellipse

DISK = Ellipse(center=(0.5, 0.5), semi_axes=(0.225, 0.225))
_G = (np.arange(100) + 0.5) / 100
GRID = np.stack(np.meshgrid(_G, _G, indexing="ij"), axis=-1).reshape(-1, 2)  # the 100 x 100 cell centres


def franke(xy):  # the paper's h1 (Franke with x and y swapped; H* is symmetric, so scalars agree)
    x, y = xy[:, 1], xy[:, 0]
    return (0.75 * np.exp(-((9 * x - 2) ** 2 + (9 * y - 2) ** 2) / 4) + 0.75 * np.exp(-(9 * x + 1) ** 2 / 49
            - (9 * y + 1) / 10) + 0.5 * np.exp(-((9 * x - 7) ** 2 + (9 * y - 3) ** 2) / 4)
            - 0.2 * np.exp(-(9 * x - 4) ** 2 - (9 * y - 7) ** 2))


def franke_area_density(xy, e=1e-6):
    gx = (franke(xy + [e, 0]) - franke(xy - [e, 0])) / (2 * e)
    gy = (franke(xy + [0, e]) - franke(xy - [0, e])) / (2 * e)
    return np.sqrt(1 + gx**2 + gy**2)


def semisphere(xy):
    return np.sqrt(np.maximum(0.25 - np.sum((xy - 0.5) ** 2, axis=1), 0.0))


def semisphere_area_density(xy):
    return np.sqrt(0.25 / (0.25 - np.sum((xy - 0.5) ** 2, axis=1)))


def quad(xy, c):
    x, y = xy[:, 0], xy[:, 1]
    return c[0] + c[1] * x + c[2] * y + c[3] * x**2 + c[4] * x * y + c[5] * y**2


def quad_grad(xy, c):
    x, y = xy[:, 0], xy[:, 1]
    return np.stack([c[1] + 2 * c[3] * x + c[4] * y, c[2] + c[4] * x + 2 * c[5] * y], axis=1)


# ------------------------------------------------------------------ the paper's set-up
@pytest.mark.parametrize("m, s, n, ntri, area, interior", [
    (5, 10, 12, 16, 0.32, {(2, 2), (2, 3), (3, 2), (3, 3)}),
    (9, 16, 36, 38, 19 / 81, {(3, 4), (3, 5), (4, 3), (4, 4), (4, 5), (4, 6), (5, 3), (5, 4), (5, 5), (5, 6),
                              (6, 4), (6, 5)}),
])
def test_paper_hstar_counts(m, s, n, ntri, area, interior):
    res = fit_powell_sabin(GRID, franke(GRID), DISK, m=m)
    assert len(res.boundary_knots) == s
    assert res.n_unknowns == n and len(res.alpha) == n and res.M_n.shape == (n, n)
    assert len(res.hole_triangles) == ntri
    tri = res.hole_triangles
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    assert abs(0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum() - area) < 1e-12
    assert {tuple(v) for v in np.rint(res.interior_knots * m).astype(int)} == interior
    assert res.n_data_used == {5: 6800, 9: 7612}[m]
    if m == 5:  # all of squares 1..3 minus L_11 and U_33
        assert not np.any(np.all(np.isclose(tri, [[0.2, 0.2], [0.4, 0.2], [0.2, 0.4]]), axis=(1, 2)))


@pytest.mark.parametrize("m, a1, a2", [(5, 0.5832, 0.3656), (9, 0.4260, 0.2562)])
def test_paper_exact_areas_over_hstar(m, a1, a2):
    res = fit_powell_sabin(GRID, franke(GRID), DISK, m=m)
    A1 = integrate_over_triangles(franke_area_density, res.hole_triangles, order=16)
    A2 = integrate_over_triangles(semisphere_area_density, res.hole_triangles, order=16)
    # the paper truncates to 4 digits (0.58328 -> 0.5832)
    assert np.floor(A1 * 1e4) / 1e4 == pytest.approx(a1, abs=1e-12)
    assert np.floor(A2 * 1e4) / 1e4 == pytest.approx(a2, abs=1e-12)


def subdivided(tri, levels):
    """Each triangle of ``tri`` (T, 3, 2) cut into 4**levels by its edge midpoints (blind to the PS split)."""
    for _ in range(levels):
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
        tri = np.concatenate([np.stack(t, axis=1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    return tri


def fd_area_density(f, e=1e-6):
    """sqrt(1 + |∇f|²) with ∇f by central differences of the values of ``f`` (not its own gradient)."""
    def density(xy):
        gx = (f(xy + [e, 0]) - f(xy - [e, 0])) / (2 * e)
        gy = (f(xy + [0, e]) - f(xy - [0, e])) / (2 * e)
        return np.sqrt(1 + gx**2 + gy**2)
    return density


def test_c1_fill_regression_values():
    """This implementation's own numbers, pinned against regressions: the design notes' prototype (grid data P,
    w = (1,1,1)) got the same, but the paper publishes none of them (no area of the C¹ fill; its curvature of the
    C¹ fill, -0.731, is checked in test_paper_c1_fill_curvature_of_the_semisphere)."""
    for m, want in ((5, 0.6281), (9, 0.4270)):
        res = fit_powell_sabin(GRID, franke(GRID), DISK, m=m)
        assert round(res.area(), 4) == want, m  # A(C¹ fill of h1) over H*
        # the area is the patch's: a quadrature over H* cut blind to the PS split, slopes by central differences
        # of the patch's values (measured relative differences 8e-6 / 3e-6, the kinks of the cut cells; the
        # true area of h1 over H* is 0.58328 / 0.42601, 7 % / 0.2 % away)
        ref = integrate_over_triangles(fd_area_density(res), subdivided(res.hole_triangles, 2), order=6)
        assert abs(res.area() - ref) < 2e-5 * ref, (m, res.area(), ref)
    # K(0.5, 0.5) of the C¹ fill of h2: for odd m four micro-triangles meet there (design notes, h)
    for m, want in ((5, {0.036, 0.026}), (9, {-0.844})):
        K = fit_powell_sabin(GRID, semisphere(GRID), DISK, m=m).spline.mean_curvature_pieces((0.5, 0.5))
        assert len(K) == 4 and {round(k, 3) for k in K.values()} == want, (m, K)


@pytest.mark.xfail(strict=True, reason="does not reproduce (design notes, appendix): the paper's Table 8 gives the "
                   "C¹ filling of the semisphere K(0.5, 0.5) = -0.731; with the design notes' grid data P this fill "
                   "gets +0.036 / +0.026 on T⁵ (-0.844 on T⁹). The paper does not state P or its τ scaling, on "
                   "which K depends strongly; no defect of the code is known")
def test_paper_c1_fill_curvature_of_the_semisphere():
    """The paper's published number for the C¹ fill, to its printed 3 decimals (Table 8; the paper's own
    exact areas over H* are test_paper_exact_areas_over_hstar)."""
    K = fit_powell_sabin(GRID, semisphere(GRID), DISK, m=5).spline.mean_curvature_pieces((0.5, 0.5))
    assert any(round(k, 3) == -0.731 for k in K.values()), K


# ------------------------------------------------------------------ reproduction of quadratics
QUAD = np.array([0.3, -1.0, 0.5, 2.0, -1.5, 1.0])  # Δq = 2·2 + 2·1 = 6 ≠ 0
HARM = np.array([0.3, -1.0, 0.5, 1.5, 2.0, -1.5])  # Δq = 3 - 3 = 0


@pytest.mark.parametrize("tau", [(0.0, 0.0), (1e-12, 1e-12)])
def test_fit_reproduces_quadratic_as_tau_to_zero(tau):
    res = fit_powell_sabin(GRID, quad(GRID, QUAD), DISK, m=5, tau=tau)
    out = GRID[~res.hstar[res.space.locate(GRID)[0]]]  # s_f lives on D - H*
    assert np.abs(res.fit(out) - quad(out, QUAD)).max() < 1e-9
    np.testing.assert_allclose(res.phi.reshape(-1, 3)[:, 0], quad(res.boundary_knots, QUAD), atol=1e-9)
    np.testing.assert_allclose(res.phi.reshape(-1, 3)[:, 1:], quad_grad(res.boundary_knots, QUAD), atol=1e-8)


def test_fit_with_paper_tau_is_not_exact_for_quadratic():
    # τ₂|v|₂² penalises the (constant, non-zero) Hessian, so s_f is biased: the reproduction needs τ → 0
    res = fit_powell_sabin(GRID, quad(GRID, QUAD), DISK, m=5, tau=(1e-4, 1e-5))
    out = GRID[~res.hstar[res.space.locate(GRID)[0]]]
    assert np.abs(res.fit(out) - quad(out, QUAD)).max() > 1e-8


def test_fill_reproduces_quadratic_when_lambda0_zero():
    # J₂ = |v|₂²: first variation Σ ∫ q_ab w_ab = 0 for every w with w = ∇w = 0 on ∂H* (q_ab constant), so q is it
    for w in [(1, 1, 1), (1, 2, 1)]:
        res = fit_powell_sabin(GRID, quad(GRID, QUAD), DISK, m=9, tau=(0.0, 0.0), lambda0=0.0, weights=w)
        inside = GRID[DISK.contains(GRID)]
        assert np.abs(res(inside) - quad(inside, QUAD)).max() < 1e-9
        np.testing.assert_allclose(res.alpha, res.alpha_from_function(lambda X: quad(X, QUAD),
                                                                      lambda X: quad_grad(X, QUAD)), atol=1e-8)


def test_fill_with_lambda0_reproduces_only_harmonic_quadratics():
    # λ₀ > 0 adds λ₀∫∇q·∇w = −λ₀∫Δq w (w = 0 on ∂H*): zero for every w iff Δq = 0.
    inside = GRID[DISK.contains(GRID)]
    res = fit_powell_sabin(GRID, quad(GRID, HARM), DISK, m=9, tau=(0.0, 0.0), lambda0=10.0)
    assert np.abs(res(inside) - quad(inside, HARM)).max() < 1e-9
    res = fit_powell_sabin(GRID, quad(GRID, QUAD), DISK, m=9, tau=(0.0, 0.0), lambda0=10.0)
    err = np.abs(res(inside) - quad(inside, QUAD)).max()
    assert err > 1e-3  # the fill sags against Δq = 6 (measured 3.6e-3)
    # and it is the J₂ minimiser: the quadratic's own α has a larger J₂
    aq = res.alpha_from_function(lambda X: quad(X, QUAD), lambda X: quad_grad(X, QUAD))
    assert res.bending_energy(aq) > res.bending_energy()
    # same answer from the exact boundary data (minimal_alpha with phi = Hermite data of q)
    Xb = res.boundary_knots
    phi = np.c_[quad(Xb, QUAD), quad_grad(Xb, QUAD)].ravel()
    np.testing.assert_allclose(res.minimal_alpha(phi), res.alpha, atol=1e-9)


# ------------------------------------------------------------------ structure of the result
@pytest.fixture(scope="module")
def franke9():
    return fit_powell_sabin(GRID, franke(GRID), DISK, m=9)


def test_reconstruction_is_c1_across_hstar_boundary(franke9):
    S, res = franke9.space, franke9
    inner = np.nonzero(S.edge_triangles[:, 1] >= 0)[0]
    a, b = S.edge_triangles[inner].T
    cross = inner[res.hstar[a] != res.hstar[b]]
    assert len(cross) > 0
    P, Q = S.knots[S.edges[cross, 0]], S.knots[S.edges[cross, 1]]
    for t in (0.2, 0.5, 0.8):
        X = (1 - t) * P + t * Q
        vals = []
        for tri in S.edge_triangles[cross].T:
            taus = np.einsum("kmab,kb->kma", S.micro_map[tri], np.c_[X, np.ones(len(X))])
            mic = np.argmax(taus.min(axis=2), axis=1)
            vals.append((res(X, piece=(tri, mic)), res.gradient(X, piece=(tri, mic))))
        assert np.abs(vals[0][0] - vals[1][0]).max() < 1e-12
        assert np.abs(vals[0][1] - vals[1][1]).max() < 1e-10


def test_fill_minimises_j2(franke9):
    res = franke9
    rng = np.random.default_rng(4)
    j0 = res.bending_energy()
    c = res.spline.coeffs
    K = res.lambda0 * res.space.assemble("grad", res.hstar) + res.space.assemble("hess", res.hstar)
    np.testing.assert_allclose(c @ K @ c, j0, rtol=1e-9)
    for _ in range(5):
        d = 1e-3 * rng.standard_normal(res.n_unknowns)
        assert res.bending_energy(res.alpha + d) > j0
    # the gradient of J₂ in α vanishes: M_n α = b_n
    np.testing.assert_allclose(res.M_n @ res.alpha, res.b_n, atol=1e-9 * np.abs(res.b_n).max())


def test_affine_maps_in_alpha(franke9):
    res = franke9
    O0, OA, mv = res.ordinates_affine()
    np.testing.assert_allclose(O0 + OA @ res.alpha, res.spline.ordinates(res.hstar), atol=1e-12)
    assert mv.shape == (len(res.hole_triangles), 6, 3, 2)
    pts = np.array([[0.5, 0.5], [0.45, 0.52], [0.6, 0.38]])
    D = res.derivative_maps(pts)
    ab = np.r_[1.0, res.alpha]
    np.testing.assert_allclose(D["u"] @ ab, res(pts), atol=1e-12)
    np.testing.assert_allclose(np.c_[D["u_x"] @ ab, D["u_y"] @ ab], res.gradient(pts), atol=1e-10)
    H = res.hessian(pts)
    np.testing.assert_allclose(np.c_[D["u_xx"] @ ab, D["u_xy"] @ ab, D["u_yy"] @ ab],
                               np.c_[H[:, 0, 0], H[:, 0, 1], H[:, 1, 1]], atol=1e-8)
    # building from any α / any Hermite data
    s = res.spline_from_alpha(np.zeros(res.n_unknowns))
    assert np.all(s.coeffs[res.interior_dofs] == 0)
    assert np.all(s.coeffs[res.boundary_dofs] == res.phi)
    s2 = res.spline_from_hermite(res.spline.hermite_data[:, 0], res.spline.hermite_data[:, 1:])
    np.testing.assert_array_equal(s2.coeffs, res.spline.coeffs)


def test_area_and_curvature_api(franke9):
    """Each measure against an independent computation from the patch's values alone."""
    res = franke9
    assert abs(res.area() - res.area(order=30, subdiv=4)) < 1e-12 * res.area()
    # area: quadrature over H* cut blind to the PS split, slopes by central differences (measured 2.7e-6 relative)
    ref = integrate_over_triangles(fd_area_density(res), subdivided(res.hole_triangles, 2), order=6)
    assert abs(res.area() - ref) < 1e-5 * ref, (res.area(), ref)
    # derivatives at 20 random points of H* (inside a micro-triangle, where σ is one quadratic, so differences are
    # exact but for rounding): measured 2e-10 (|∇σ| <= 2.2), 6e-10 (|∇²σ| <= 31), 2e-7 (|K| <= 17)
    rng = np.random.default_rng(1)
    tri = res.hole_triangles
    pts = np.einsum("ka,kad->kd", rng.dirichlet([1, 1, 1], 20), tri[rng.integers(0, len(tri), 20)])
    e = 1e-5
    g = np.c_[(res(pts + [e, 0]) - res(pts - [e, 0])) / (2 * e), (res(pts + [0, e]) - res(pts - [0, e])) / (2 * e)]
    assert res.gradient(pts).shape == (20, 2) and np.abs(res.gradient(pts) - g).max() < 1e-8
    H = np.stack([(res.gradient(pts + [e, 0]) - res.gradient(pts - [e, 0])) / (2 * e),
                  (res.gradient(pts + [0, e]) - res.gradient(pts - [0, e])) / (2 * e)], axis=1)
    assert res.hessian(pts).shape == (20, 2, 2) and np.abs(res.hessian(pts) - H).max() < 1e-7
    d = 1e-4  # second differences of the values, into the paper's formula for K
    fxx = (res(pts + [d, 0]) - 2 * res(pts) + res(pts - [d, 0])) / d**2
    fyy = (res(pts + [0, d]) - 2 * res(pts) + res(pts - [0, d])) / d**2
    fxy = (res(pts + [d, d]) - res(pts + [d, -d]) - res(pts + [-d, d]) + res(pts - [d, d])) / (4 * d**2)
    gx, gy = g.T
    K = (fxx * (1 + gy**2) - 2 * gx * gy * fxy + fyy * (1 + gx**2)) / (2 * (1 + gx**2 + gy**2) ** 1.5)
    assert res.mean_curvature(pts).shape == (20,) and np.abs(res.mean_curvature(pts) - K).max() < 1e-5
    assert res.mean_curvature(np.array([[0.5, 0.5]])).shape == (1,)
    # s_f: the J₁ fit of the data outside H* (the whole reconstruction there), near h1 (measured rms 7.9e-4 and
    # max 7.1e-3 against h1's range of 1.2; at the first three grid points 5.5e-4, 8.9e-5, 3.5e-4)
    out = GRID[~res.hstar[res.space.locate(GRID)[0]]]
    assert np.array_equal(res.fit(out), res(out))
    assert np.sqrt(np.mean((res.fit(out) - franke(out)) ** 2)) < 2e-3
    assert res.fit(GRID[:3]).shape == (3,) and np.abs(res.fit(GRID[:3]) - franke(GRID[:3])).max() < 2e-3


def test_injected_space_is_used():
    S = PSSpace(9, interior_point="centroid")
    res = fit_powell_sabin(GRID, franke(GRID), DISK, space=S)
    assert res.space is S and res.n_unknowns == 36


# ------------------------------------------------------------------ invalid input
@pytest.mark.parametrize("kwargs, msg", [
    (dict(xy=np.zeros((5, 3))), r"^xy must have shape \(q, 2\), got \(5, 3\)$"),
    (dict(z=np.zeros(4)), r"^z must have shape \(10000,\), got \(4,\)$"),
    (dict(z=np.full(10000, np.nan)), r"^xy and z must be finite$"),
    (dict(hole=object()), r"^hole must be a region with contains\(\), quadrature\(\) and meets_triangles\(\); "
                          r"object has no contains\(\)$"),
    (dict(tau=(-1.0, 0.0)), r"^tau must be two finite numbers >= 0 \(tau1, tau2\), got \(-1.0, 0.0\)$"),
    (dict(tau=1e-4), r"^tau must be two finite numbers >= 0 \(tau1, tau2\), got 0.0001$"),
    (dict(lambda0=-2.0), r"^lambda0 must be finite and >= 0, got -2.0$"),
    (dict(m=2.5), r"^m must be a positive integer, got 2.5$"),
    (dict(m=0), r"^PSSpace: m must be a positive integer or a pair of them, got 0$"),
    (dict(xy=GRID + 0.5), r"^7500 data point\(s\) lie outside the domain \(0.0, 1.0, 0.0, 1.0\)$"),
    (dict(hole=Ellipse(center=(3.0, 3.0), semi_axes=(0.1, 0.1))),
     r"^the hole meets no triangle of the triangulation \(is it inside the domain\?\)$"),
    (dict(hole=Ellipse(center=(0.5, 0.5), semi_axes=(0.45, 0.45))),
     r"^H\* touches the boundary of the domain; enlarge the domain or refine m$"),
    (dict(xy=np.array([[0.1, 0.1], [0.9, 0.9], [0.5, 0.5]]), z=np.zeros(3)),
     r"^need at least 3 data points outside H\*, got 2$"),
    (dict(xy=np.array([[0.1, 0.1], [0.9, 0.9], [0.1, 0.9]]), z=np.zeros(3), tau=(0.0, 0.0)),
     r"^the fit system is singular \(too few or collinear data points outside H\*\?\)"),
])
def test_invalid_input(kwargs, msg):
    args = dict(xy=GRID, z=franke(GRID), hole=DISK)
    args.update(kwargs)
    xy, z, hole = args.pop("xy"), args.pop("z"), args.pop("hole")
    with pytest.raises(ValueError, match=msg):
        fit_powell_sabin(xy, z, hole, **args)


# ------------------------------------------------------------------ pipeline helper
def _scan_surface(xy):
    """A smooth height field in mm (amplitudes ~3 mm over a 20 mm patch)."""
    x, y = xy[:, 0], xy[:, 1]
    return 3.0 * np.sin(x / 7.0) * np.cos(y / 9.0) + 0.02 * x * y + 0.5


def _synthetic_hole(seed=0, cell=0.5, n=40, radius=4.0, ring=4.0, per_cell=4):
    """Disc hole of grid cells at (10, 10) mm, ring of jittered scan points (per_cell per cell) around it."""
    rng = np.random.default_rng(seed)
    centres = (np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 2)[:, ::-1]
               + 0.5) * cell  # (ix, iy) order -> (x, y)
    d = np.linalg.norm(centres - 10.0, axis=1)
    mask = (d <= radius).reshape(n, n)  # mask[iy, ix] (row-major iy-major: centres built with ix fastest)
    region = CellRegion(mask, origin=(0.0, 0.0), cell_size=cell)
    ring_cells = centres[(d > radius) & (d <= radius + ring)]
    pts = (ring_cells[:, None, :] + rng.uniform(-0.5, 0.5, (len(ring_cells), per_cell, 2)) * cell).reshape(-1, 2)
    pts = pts[~region.contains(pts)]
    return region, pts, _scan_surface(pts), centres[mask.ravel()]


def test_fill_hole_ps_synthetic_surface():
    region, ring_xy, ring_z, hole_centres = _synthetic_hole()
    surface, info = fill_hole_ps(ring_xy, ring_z, region)
    truth = _scan_surface(hole_centres)
    rmse = np.sqrt(np.mean((surface(hole_centres) - truth) ** 2))
    rel = rmse / np.ptp(truth)
    # Measured: rel = 2.3e-3 (auto m = 22, h = 0.73 mm, 4 points per 0.5 mm cell in a 4 mm ring); over seeds 0-3
    # and 1 / 4 / 9 points per cell it stays in 1.5e-3 .. 3.3e-3.  This floor is the method, not noise: the
    # minimal-energy fill of an 8 mm disc under a 3 mm-amplitude surface flattens it (λ₀∫|∇σ|² penalises slope,
    # the quadratic case above sags likewise).  1e-2 leaves a 3x margin.
    assert rel < 1e-2
    g = surface.gradient(hole_centres)
    assert g.shape == (len(hole_centres), 2) and np.all(np.isfinite(g))
    p = info["params"]
    assert set(p) >= {"m", "tau", "lambda0", "domain"} and info["target"] == {}
    assert p["tau"] == (1e-4, 1e-5) and p["lambda0"] == 10.0
    # hole triangles are in the caller's coordinates and cover every hole cell
    tri = info["hole_triangles"]
    assert tri.ndim == 3 and tri.shape[1:] == (3, 2)
    assert np.all(region.meets_triangles(tri))
    x0, x1, y0, y1 = p["domain"]
    assert x0 <= ring_xy[:, 0].min() and ring_xy[:, 0].max() <= x1 and y0 <= ring_xy[:, 1].min()
    # area in mm² against the true surface's area over the same H*
    e = 1e-6

    def dens(xy):
        gx = (_scan_surface(xy + [e, 0]) - _scan_surface(xy - [e, 0])) / (2 * e)
        gy = (_scan_surface(xy + [0, e]) - _scan_surface(xy - [0, e])) / (2 * e)
        return np.sqrt(1 + gx**2 + gy**2)

    a_true = integrate_over_triangles(dens, tri, order=8)
    assert abs(info["achieved"]["area_hstar"] - a_true) < 5e-3 * a_true
    # without the area measure (fill.auto's held-out problems): the same patch, no area in the report
    bare, bare_info = fill_hole_ps(ring_xy, ring_z, region, measure_area=False)
    assert np.array_equal(bare(hole_centres), surface(hole_centres)) and bare_info["achieved"] == {}


def test_fill_hole_ps_scale_equivariant():
    region, ring_xy, ring_z, hole_centres = _synthetic_hole(per_cell=2)
    s1, i1 = fill_hole_ps(ring_xy, ring_z, region, m=10)
    k = 7.0
    region_k = CellRegion(region.mask, origin=(0.0, 0.0), cell_size=region.cell_size * k)
    s2, i2 = fill_hole_ps(ring_xy * k, ring_z * k, region_k, m=10)
    np.testing.assert_allclose(s2(hole_centres * k), k * s1(hole_centres), rtol=1e-8, atol=1e-8 * k)
    np.testing.assert_allclose(s2.gradient(hole_centres * k), s1.gradient(hole_centres), atol=1e-8)
    np.testing.assert_allclose(i2["achieved"]["area_hstar"], k**2 * i1["achieved"]["area_hstar"], rtol=1e-10)
    np.testing.assert_allclose(i2["hole_triangles"], k * i1["hole_triangles"], rtol=1e-10, atol=1e-9)


def test_fill_hole_ps_invalid_and_nonfinite(monkeypatch):
    region, ring_xy, ring_z, _ = _synthetic_hole(per_cell=1)
    with pytest.raises(ValueError, match=r"^ring_xy must have shape \(M, 2\), got \(3,\)$"):
        fill_hole_ps(np.zeros(3), ring_z, region)
    with pytest.raises(ValueError, match=r"^ring_z must have shape"):
        fill_hole_ps(ring_xy, ring_z[:-1], region)
    with pytest.raises(ValueError, match=r"^m must be 'auto' or a positive integer, got 'fine'$"):
        fill_hole_ps(ring_xy, ring_z, region, m="fine")
    with pytest.raises(ValueError, match=r"^region must be a region with contains\(\)"):
        fill_hole_ps(ring_xy, ring_z, None)
    with pytest.raises(ValueError, match=r"^ring_xy and ring_z must be finite$"):
        fill_hole_ps(ring_xy, np.where(np.arange(len(ring_z)) == 0, np.inf, ring_z), region)

    real = fps.fit_powell_sabin

    def broken(*a, **k):
        res = real(*a, **k)
        res.spline.coeffs[res.interior_dofs[0]] = np.nan
        return res

    monkeypatch.setattr(fps, "fit_powell_sabin", broken)
    with pytest.raises(FloatingPointError, match=r"^fill_hole_ps: the Powell-Sabin patch is not finite$"):
        fill_hole_ps(ring_xy, ring_z, region)
