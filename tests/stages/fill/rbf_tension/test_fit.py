"""Tests of stages/fill/rbf_tension/ (kernel and fit): RBF under tension with a volume constraint (issue 4)."""

import math

import numpy as np
import pytest

import stages.fill.rbf_tension.fit as F
import stages.fill.rbf_tension.kernel as K
from stages.fill.rbf_tension import fill_hole_rbf, fit_rbf_tension, gram_matrices, rbf_kernel, ring_volume_estimate
from stages.fill.regions import CellRegion, Ellipse

UNIT = (0.0, 1.0, 0.0, 1.0)
VE = math.pi * (math.sin(0.09) - 0.09 * math.cos(0.09))  # exact int_{H1} f1


def f1(p):
    return np.cos((p[:, 0] - 0.5) ** 2 + (p[:, 1] - 0.5) ** 2) - np.cos(0.09)


H1 = Ellipse(center=(0.5, 0.5), semi_axes=(0.3, 0.3))


def sample_outside(rng, hole, m):
    out = np.empty((0, 2))
    while len(out) < m:
        p = rng.random((2 * m, 2))
        out = np.concatenate([out, p[~hole.contains(p)]])
    return out[:m]


@pytest.fixture(scope="module")
def paper_data():
    rng = np.random.default_rng(1)
    xy = sample_outside(rng, H1, 2000)
    test = sample_outside(rng, H1, 1000)
    return xy, f1(xy), test


# ------------------------------------------------------------------------------------------------ kernel
@pytest.mark.parametrize("kernel", ["raw", "reduced"])
@pytest.mark.parametrize("tau", [0.3, 1.0, 5.0])
def test_kernel_derivatives_match_finite_differences(kernel, tau):
    rng = np.random.default_rng(2)
    # offsets on both sides of the Taylor switch s = tau r = 0.5
    d = rng.normal(size=(200, 2))
    d *= (rng.uniform(0.02, 2.0, size=200) / np.linalg.norm(d, axis=1))[:, None]
    v, g, hss = rbf_kernel(d, tau, kernel=kernel, derivatives=2)
    e = 1e-5
    for k in range(2):
        step = np.zeros(2)
        step[k] = e
        vp, gp = rbf_kernel(d + step, tau, kernel=kernel, derivatives=1)
        vm, gm = rbf_kernel(d - step, tau, kernel=kernel, derivatives=1)
        scale_v = np.abs(v).max() + 1e-300
        # central differences: truncation O(e^2) and rounding O(eps |phi| / e)
        tol_g = 1e-8 * max(1.0, scale_v / 1e-2)
        assert np.allclose((vp - vm) / (2 * e), g[:, k], rtol=0, atol=tol_g)
        hcol = (gp - gm) / (2 * e)
        if k == 0:
            assert np.allclose(hcol[:, 0], hss[:, 0], atol=1e-7)
            assert np.allclose(hcol[:, 1], hss[:, 1], atol=1e-7)
        else:
            assert np.allclose(hcol[:, 0], hss[:, 1], atol=1e-7)
            assert np.allclose(hcol[:, 1], hss[:, 2], atol=1e-7)


@pytest.mark.parametrize("tau", [0.01, 1.0, 100.0])
def test_kernel_limit_at_r0(tau):
    zero = np.zeros((1, 2))
    v, g, hss = rbf_kernel(zero, tau, kernel="raw", derivatives=2)
    assert v[0] == pytest.approx(-1 / (2 * tau**3), rel=1e-15)
    assert np.all(g == 0)
    assert np.allclose(hss[0], [-1 / (2 * tau), 0, -1 / (2 * tau)], rtol=1e-15, atol=0)
    v, g, hss = rbf_kernel(zero, tau, kernel="reduced", derivatives=2)
    assert v[0] == 0 and np.all(g == 0) and np.all(hss == 0)
    # continuity: near r = 0, phi'' = -e^{-s}/(2 tau) ~ -1/(2 tau) + r/2 and phi'/r ~ -1/(2 tau) + r/4
    r = 1e-7
    _, _, h2 = rbf_kernel(np.array([[r, 0.0]]), tau, kernel="raw", derivatives=2)
    assert np.allclose(h2[0], [-1 / (2 * tau) + r / 2, 0, -1 / (2 * tau) + r / 4], rtol=1e-9, atol=0)
    _, g3, h3 = rbf_kernel(np.array([[r, 0.0]]), tau, kernel="reduced", derivatives=2)
    # reduced: phi~'' = (1 - e^-s)/(2 tau) ~ r/2 - tau r^2/4, phi~'/r = (1 - q1)/(2 tau) ~ r/4 - tau r^2/12
    assert np.allclose(h3[0], [r / 2 - tau * r * r / 4, 0, r / 4 - tau * r * r / 12], rtol=1e-9, atol=0)
    assert np.allclose(g3[0], [r * (r / 4 - tau * r * r / 12), 0], rtol=1e-9, atol=0)


def test_reduced_kernel_is_raw_plus_quadratic_and_accurate():
    tau = 1.0
    r = np.logspace(-3, 1, 200)
    d = np.stack([r, np.zeros_like(r)], 1)
    raw = rbf_kernel(d, tau, kernel="raw")
    red = rbf_kernel(d, tau, kernel="reduced")
    assert np.allclose(red - raw, 1 / (2 * tau**3) + r**2 / (4 * tau), rtol=1e-13, atol=1e-13)
    # reduced = -E3(s)/2 against a compensated series sum_{k>=3} (-s)^k / k!
    s = np.logspace(-6, 1, 80)
    ref = np.array([-0.5 * math.fsum((-x) ** k / math.factorial(k) for k in range(3, 80)) for x in s])
    got = rbf_kernel(np.stack([s, 0 * s], 1), 1.0, kernel="reduced")
    assert np.max(np.abs(got / ref - 1)) < 1e-13


# ----------------------------------------------------------------------------------------- quadrature
def test_ellipse_rule_integrates_f1_to_exact_volume():
    p, w = H1.quadrature()
    assert abs(w @ f1(p) - VE) / VE <= 1e-10
    assert VE == pytest.approx(7.62789e-4, rel=1e-6)


def _polar_square_integral(phi, c, x0, x1, y0, y1, n=40):
    """Integral of a radial phi(|x - c|) over a rectangle holding c: polar Gauss rule on the 4 triangles."""
    g, w = np.polynomial.legendre.leggauss(n)
    corners = [(x1, y0), (x1, y1), (x0, y1), (x0, y0)]
    total = 0.0
    for k in range(4):
        a, b = np.subtract(corners[k - 1], c), np.subtract(corners[k], c)
        t0, t1 = np.arctan2(a[1], a[0]), np.arctan2(b[1], b[0])
        if t1 < t0:
            t1 += 2 * np.pi
        e = b - a
        nrm = np.array([e[1], -e[0]]) / np.hypot(*e)
        dist = abs(a @ nrm)
        th = 0.5 * (t1 - t0) * (g + 1) + t0
        rho = dist / np.abs(np.cos(th) * nrm[0] + np.sin(th) * nrm[1])
        r = 0.5 * (g[:, None] + 1) * rho[None, :]
        inner = (0.5 * w[:, None] * rho[None, :] * r * phi(r)).sum(0)
        total += 0.5 * (t1 - t0) * (w @ inner)
    return total


def test_cellregion_rule_split_at_a_centre():
    mask = np.zeros((6, 6), dtype=bool)
    mask[1:5, 1:5] = True  # the square [0.1, 0.5]^2
    reg = CellRegion(mask, origin=(0.0, 0.0), cell_size=0.1)
    c = np.array([0.237, 0.318])  # inside a cell: the kernel kinks there
    phi = lambda r: rbf_kernel(np.stack([r, 0 * r], -1), 2.0, kernel="reduced")  # noqa: E731
    ref = _polar_square_integral(phi, c, 0.1, 0.5, 0.1, 0.5)
    p, w = reg.quadrature(center=c)
    val = w @ phi(np.linalg.norm(p - c, axis=1))
    assert w.sum() == pytest.approx(reg.area, rel=1e-14)
    assert abs(val - ref) <= 1e-12 * abs(ref)
    p0, w0 = reg.quadrature()
    assert abs(w0 @ phi(np.linalg.norm(p0 - c, axis=1)) - ref) > 100 * abs(val - ref)  # plain rule is worse


def test_gram_matrices_against_independent_fine_quadrature():
    centers = K.uniform_centers(UNIT, 4)
    for kernel in ("raw", "reduced"):
        G1, G2 = gram_matrices(UNIT, centers, 1.0, kernel=kernel)
        # independent rule: 96 x 96 plain 4x4 Gauss cells (no Duffy); lines at multiples of 1/3 are cell edges
        n, q = 96, 4
        g, w = np.polynomial.legendre.leggauss(q)
        t = (np.arange(n)[:, None] + 0.5 * (g[None, :] + 1)).ravel() / n
        wt = np.tile(0.5 * w, n) / n
        X, Y = np.meshgrid(t, t, indexing="xy")
        rule = (np.stack([X.ravel(), Y.ravel()], 1), np.outer(wt, wt).ravel())
        R1, R2 = gram_matrices(UNIT, centers, 1.0, kernel=kernel, rule=rule)
        # measured: the fine rule's own error is ~1e-9 relative (O(h^3) from the kinks), Duffy-rule ~1e-15
        assert np.max(np.abs(G1 - R1)) <= 1e-8 * np.max(np.abs(R1))
        assert np.max(np.abs(G2 - R2)) <= 1e-8 * np.max(np.abs(R2))
        assert np.allclose(G1, G1.T) and np.allclose(G2, G2.T)
    # analytic entries (reduced basis: monomials in e = 2 xi - 1 on the unit square)
    N = 16
    assert G1[N + 1, N + 1] == pytest.approx(4.0, rel=1e-14)  # |grad e_x|^2 = 4
    assert G2[N + 3, N + 3] == pytest.approx(64.0, rel=1e-14)  # (d2 e_x^2 / dx2)^2 = 8^2
    assert G2[N + 4, N + 4] == pytest.approx(16.0, rel=1e-14)  # (d2 e_x e_y / dxdy)^2 = 4^2 (counted once)


# --------------------------------------------------------------------------------------------------- fit
def test_raw_and_reduced_kernels_give_the_same_surface_at_tau_1(paper_data):
    xy, z, test = paper_data
    kw = dict(domain=UNIT, centers=5, tau=1.0, smoothing=(1e3, 1e-11, 1e-11), volume=VE)
    raw = fit_rbf_tension(xy, z, H1, kernel="raw", **kw)
    red = fit_rbf_tension(xy, z, H1, kernel="reduced", **kw)
    scale = np.abs(f1(test)).max()
    # the same minimiser: they differ by the raw system's rounding, at most its condition number (3e11) x eps
    # relative (2.4e-8 measured on an AMD EPYC, under 1e-8 on the machine this test was first run on; a wrong
    # reduction differs by 1e-2 or more)
    assert np.max(np.abs(raw(test) - red(test))) <= raw.condition * np.finfo(float).eps * scale
    assert raw.hole_volume == pytest.approx(red.hole_volume, rel=1e-6)
    assert red.condition < raw.condition


def test_quadratic_data_are_reproduced_as_smoothing_vanishes():
    rng = np.random.default_rng(3)
    xy = sample_outside(rng, H1, 800)
    quad = lambda p: 0.3 + p[:, 0] - 2 * p[:, 1] + 1.5 * p[:, 0] ** 2 - p[:, 0] * p[:, 1] + 0.7 * p[:, 1] ** 2  # noqa
    test = rng.random((500, 2))
    errs = []
    for lam in (1e-4, 1e-7, 1e-10, 0.0):
        s = fit_rbf_tension(xy, quad(xy), H1, domain=UNIT, centers=5, tau=1.0, smoothing=(0, lam, lam))
        errs.append(np.max(np.abs(s(test) - quad(test))))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 2e-8 and errs[3] < 1e-9  # measured 6.6e-9 and 1.9e-10 (normal equations, cond ~1e9)


def test_hole_volume_moves_monotonically_toward_target(paper_data):
    xy, z, _ = paper_data
    V = 1e-2  # far from the exact 7.6e-4
    gaps = []
    for lam0 in (0.0, 1e-2, 1.0, 1e2, 1e4, 1e6):
        s = fit_rbf_tension(xy, z, H1, domain=UNIT, centers=5, tau=1.0, smoothing=(lam0, 1e-11, 1e-11),
                            volume=V if lam0 > 0 else None)
        gaps.append(abs(s.hole_volume - V))
    assert all(a >= b for a, b in zip(gaps, gaps[1:]))
    assert gaps[-1] < 1e-3 * gaps[0]


def test_hole_volume_is_accurate_and_gradient_consistent(paper_data):
    xy, z, test = paper_data
    s = fit_rbf_tension(xy, z, H1, domain=UNIT, centers=5, tau=1.0, smoothing=(1e3, 1e-11, 1e-11), volume=VE)
    fine = Ellipse(center=(0.5, 0.5), semi_axes=(0.3, 0.3), n_radial=200, n_angular=800)
    p, w = fine.quadrature()
    assert s.hole_volume == pytest.approx(w @ s(p), rel=1e-8)
    e = 1e-6
    g = s.gradient(test[:50])
    gx = (s(test[:50] + [e, 0]) - s(test[:50] - [e, 0])) / (2 * e)
    gy = (s(test[:50] + [0, e]) - s(test[:50] - [0, e])) / (2 * e)
    assert np.allclose(g, np.stack([gx, gy], 1), atol=1e-8)


def test_fit_is_scale_equivariant(paper_data):
    xy, z, test = paper_data
    a, b = 30.0, 0.01  # x scale, z scale
    s1 = fit_rbf_tension(xy, z, H1, domain=UNIT, centers=5, tau=1.0, smoothing=(1e3, 1e-5, 1e-5), volume=VE)
    H = Ellipse(center=(0.5 * a, 0.5 * a), semi_axes=(0.3 * a, 0.3 * a))
    s2 = fit_rbf_tension(xy * a, z * b, H, domain=(0, a, 0, a), centers=5, tau=1.0 / a,
                         smoothing=(1e3 / a**4, 1e-5, 1e-5 * a**2), volume=VE * a * a * b)
    assert np.allclose(s2(test * a) / b, s1(test), rtol=0, atol=1e-10)
    assert s2.hole_volume / (a * a * b) == pytest.approx(s1.hole_volume, rel=1e-8)


def test_chunked_threaded_assembly_matches_dense(monkeypatch):
    rng = np.random.default_rng(4)
    xy, z = rng.random((5000, 2)), rng.random(5000)
    frame = K._Frame(UNIT)
    basis = K._Basis(K.uniform_centers(UNIT, 5), 1.0, "reduced", frame.extent)
    P = basis.values(frame.to_n(xy))
    monkeypatch.setattr(F, "_CHUNK_ELEMS", 31 * 37)
    monkeypatch.setattr(F, "_BLOCK_ROWS", 500)
    monkeypatch.setattr(F, "_THREADS", 2)
    PtP, Ptz = F._assemble_data(basis, frame, xy, z)
    assert np.allclose(PtP, P.T @ P, rtol=1e-12, atol=1e-12)
    assert np.allclose(Ptz, P.T @ z, rtol=1e-12, atol=1e-12)


def test_cross_validation_solve_skips_the_eigenvalues_and_gives_the_same_bits():
    """``_solve_spd(condition=False)`` (the parameter search's solves) clears the condition number from the
    Cholesky factor where it can; its solution and solver are those of the eigenvalue check, bit for bit, on
    well- and ill-conditioned, singular and indefinite systems."""
    rng = np.random.default_rng(1)
    fast, pinv = 0, 0
    for trial in range(400):
        n = int(rng.integers(5, 80))
        X = rng.normal(size=(int(rng.integers(2, 3 * n)), n)) * rng.uniform(0.1, 10, n)
        G = rng.normal(size=(n, n))
        A = X.T @ X + 10.0 ** rng.uniform(-16, 2) * (G @ G.T)
        if trial % 7 == 0:
            A[:, 0] = A[0, :] = 0.0  # singular
        if trial % 11 == 0:
            A[1, 1] = -A[1, 1]  # indefinite
        b = rng.normal(size=n)
        x0, solver0, cond0 = F._solve_spd(A, b)
        x1, solver1, cond1 = F._solve_spd(A, b, condition=False)
        assert np.array_equal(x0, x1) and solver1 == solver0
        if cond1 is None:  # cleared without the eigenvalues: well inside the limit
            assert solver0 == "cholesky" and cond0 < 2 * F._CERTAIN * F._COND_MAX
            fast += 1
        else:
            assert cond1 == cond0
        pinv += solver0 == "eigh-pinv"
    assert 200 < fast < 400 and pinv > 20  # both ways, and the fallback, were taken


# ------------------------------------------------------------------------------------------ validation
@pytest.mark.parametrize("kwargs, match", [
    (dict(xy=np.zeros((10, 3))), r"^xy must have shape \(M, 2\), got \(10, 3\)$"),
    (dict(z=np.zeros(9)), r"^z must have shape \(10,\) to match xy, got \(9,\)$"),
    (dict(z=np.r_[np.nan, np.zeros(9)]), r"^z must be finite$"),
    (dict(xy=np.r_[[[np.inf, 0]], np.zeros((9, 2))]), r"^xy must be finite$"),
    (dict(tau=0.0), r"^tau must be finite and > 0, got 0.0$"),
    (dict(tau=-1.0), r"^tau must be finite and > 0, got -1.0$"),
    (dict(domain=(0, 1, 1, 0)), r"^domain must satisfy x1 > x0 and y1 > y0, got \(0.0, 1.0, 1.0, 0.0\)$"),
    (dict(domain=(0, 1, 0)), r"^domain must be 4 finite numbers"),
    (dict(centers=1), r"^centers: a grid needs k >= 2, got 1$"),
    (dict(centers=np.zeros((4, 3))), r"^centers must be an int k or an array of shape \(N, 2\), got shape"),
    (dict(smoothing=(1, -1, 1)), r"^smoothing must be 3 finite numbers >= 0, got \(1, -1, 1\)$"),
    (dict(smoothing=(1, 1)), r"^smoothing must be 3 finite numbers >= 0"),
    (dict(volume=np.nan), r"^volume must be finite or None, got nan$"),
    (dict(kernel="tps"), r"^kernel must be one of \('reduced', 'raw'\), got 'tps'$"),
    (dict(hole=object()), r"^hole must provide contains\(xy\) and quadrature\(\)$"),
    (dict(xy=np.zeros((5, 2)), z=np.zeros(5)), r"^xy: too few points for unisolvency: need >= 6 points"),
])
def test_invalid_inputs(kwargs, match):
    rng = np.random.default_rng(5)
    args = dict(xy=sample_outside(rng, H1, 10), z=np.zeros(10), hole=H1, domain=UNIT, centers=3, tau=1.0,
                smoothing=(1e3, 1e-3, 1e-3), volume=None, kernel="reduced")
    args.update(kwargs)
    xy, z, hole = args.pop("xy"), args.pop("z"), args.pop("hole")
    with pytest.raises(ValueError, match=match):
        fit_rbf_tension(xy, z, hole, **args)


def test_points_on_a_conic_are_rejected():
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    xy = 0.5 + 0.45 * np.stack([np.cos(t), np.sin(t)], 1)  # all on one circle
    with pytest.raises(ValueError, match=r"^xy: points are not unisolvent for quadratics \(they lie on one conic\)"):
        fit_rbf_tension(xy, np.zeros(40), H1, domain=UNIT, centers=3)


# -------------------------------------------------------------------------------------- pipeline helper
def make_ring_case(f, *, scale=1.0, zscale=1.0, h=0.05, R=0.5, ring=4, dens=6, seed=0):
    """Disc hole of grid cells (radius R) and `dens` random scan points per cell of a `ring`-cell-wide ring."""
    n = int(np.ceil(2 * (R + ring * h + h) / h))
    origin = np.full(2, -n * h / 2)
    ix, iy = np.meshgrid(np.arange(n), np.arange(n))
    cc = origin + (np.stack([ix, iy], -1) + 0.5) * h
    rho = np.hypot(cc[..., 0], cc[..., 1])
    mask = rho < R
    ringm = (~mask) & (rho < R + ring * h)
    rng = np.random.default_rng(seed)
    cells = np.argwhere(ringm)[:, ::-1]  # (ix, iy)
    xy = (origin + (np.repeat(cells, dens, axis=0) + rng.random((len(cells) * dens, 2))) * h)
    reg = CellRegion(mask, origin=origin * scale, cell_size=h * scale)
    return xy * scale, f(xy) * zscale, reg


def in_hole_error(f, surf, reg, scale, zscale):
    """RMSE in the hole relative to the std of the true heights there (offset-free, scale-free)."""
    p, w = reg.quadrature()
    t = f(p / scale) * zscale
    mean = w @ t / w.sum()
    return np.sqrt(w @ (surf(p) - t) ** 2 / w.sum()) / np.sqrt(w @ (t - mean) ** 2 / w.sum()), w @ t


def smooth(p):
    return 0.3 * np.sin(2 * p[:, 0] + 0.5) * np.cos(1.5 * p[:, 1]) + 0.2 * p[:, 0] * p[:, 1]


def dome(p):
    return np.exp(-(p[:, 0] ** 2 + p[:, 1] ** 2) / (2 * 0.35**2))


@pytest.mark.parametrize("scale", [1.0, 0.01, 30.0])
def test_fill_hole_rbf_smooth_surface(scale):
    xy, z, reg = make_ring_case(smooth, scale=scale, zscale=scale)
    surf, info = fill_hole_rbf(xy, z, reg)
    err, vtrue = in_hole_error(smooth, surf, reg, scale, scale)
    # measured 4.65e-3 at every scale (the helper is scale-free); threshold ~2x the measured value
    assert err < 1e-2
    assert set(info) == {"params", "target", "achieved", "cv"}
    assert info["target"]["volume"] is None
    assert info["achieved"]["volume"] == pytest.approx(surf.hole_volume)
    assert info["achieved"]["volume"] == pytest.approx(vtrue, rel=1e-2)  # measured 0.24 % off
    assert len(info["cv"]["candidates"]) == 45 and info["cv"]["folds"] == 5
    assert info["params"]["tau"] == pytest.approx(info["params"]["tau_normalised"] / info["params"]["L"])
    # volume="auto": the target and what was achieved are reported
    surf_a, info_a = fill_hole_rbf(xy, z, reg, volume="auto")
    err_a, _ = in_hole_error(smooth, surf_a, reg, scale, scale)
    assert info_a["target"]["volume"] == pytest.approx(ring_volume_estimate(xy, z, reg))
    assert info_a["achieved"]["volume"] == pytest.approx(info_a["target"]["volume"], rel=1e-3)
    # measured: auto 3.46e-2 vs none 4.65e-3 -- the ring regression misses the volume by 2.5 % and the fill
    # bends to meet it; only assert the bound measured (x2)
    assert err_a < 7e-2


def fine_volume(surf, reg, n=10):
    """int of ``surf`` over the region's cells by an n x n midpoint rule per cell (not the region's Gauss rule)."""
    h = reg.cell_size
    u = (np.arange(n) + 0.5) / n - 0.5
    pts = (reg.cell_centers[:, None, :] + h * np.stack(np.meshgrid(u, u), -1).reshape(1, -1, 2)).reshape(-1, 2)
    return float(surf(pts).sum() * h * h / n**2)


@pytest.fixture(scope="module")
def dome_fills():
    xy, z, reg = make_ring_case(dome)
    return xy, z, reg, fill_hole_rbf(xy, z, reg, volume=None), fill_hole_rbf(xy, z, reg, volume="auto")


def test_fill_hole_rbf_without_measuring_the_volume_gives_the_same_surface():
    # the achieved volume is a report figure without a target: skipping the hole's moments leaves the surface
    xy, z, reg = make_ring_case(smooth)
    surf, info = fill_hole_rbf(xy, z, reg)
    bare, bare_info = fill_hole_rbf(xy, z, reg, measure_volume=False)
    q = reg.quadrature()[0]
    np.testing.assert_array_equal(bare(q), surf(q))
    assert math.isnan(bare.hole_volume) and math.isnan(bare_info["achieved"]["volume"])
    assert np.isfinite(surf.hole_volume)
    # with a target the moments enter the fit, and it is measured whatever the flag
    target = 1.1 * surf.hole_volume
    kept, _ = fill_hole_rbf(xy, z, reg, volume=target, measure_volume=False)
    assert kept.hole_volume == pytest.approx(target, rel=1e-3)


def test_fill_hole_rbf_dome_auto_volume_vs_none(dome_fills):
    """The ring only sees the dome's tails. Each fill beats the crude ones; volume="auto" meets its target."""
    xy, z, reg, (s_none, i_none), (s_auto, i_auto) = dome_fills
    e_none, vtrue = in_hole_error(dome, s_none, reg, 1, 1)
    e_auto, _ = in_hole_error(dome, s_auto, reg, 1, 1)
    # in_hole_error (rms / std of the truth in the hole) measured: none 0.503, auto 1.292; a ring quadric 1.124,
    # the ring's least-squares plane 2.369, a flat fill at the ring's mean 2.369 (>= 1 for any constant)
    assert e_none < 0.7
    assert e_auto < 1.6  # a ring quadric passes this one: test_fill_hole_rbf_dome_auto_volume_beats_a_ring_quadric
    # the target is the ring regression's (measured 0.3584, the true volume 0.4935), and it is met (5e-5 relative)
    assert i_auto["target"]["volume"] == pytest.approx(ring_volume_estimate(xy, z, reg), rel=1e-12)
    assert i_auto["achieved"]["volume"] == pytest.approx(i_auto["target"]["volume"], rel=1e-3)
    # the achieved volumes are the surfaces' (10 x 10 midpoint rule per cell: measured 3e-6 relative); without a
    # target the fill's volume is its own (0.5338 against the true 0.4935)
    for s, i in ((s_none, i_none), (s_auto, i_auto)):
        assert i["achieved"]["volume"] == pytest.approx(fine_volume(s, reg), rel=3e-5)
    assert i_none["target"]["volume"] is None
    assert vtrue == pytest.approx(fine_volume(dome, reg), rel=3e-5)


@pytest.mark.xfail(strict=True, reason="weakness of volume='auto' on a dome whose ring sees only its tails: the ring "
                   "regression's target (0.358, true 0.4935) is about the ring quadric's own volume (0.359), and "
                   "the fill that meets it (error 1.29) does worse than that quadric (1.12) and than no target (0.50)")
def test_fill_hole_rbf_dome_auto_volume_beats_a_ring_quadric(dome_fills):
    xy, z, reg, _, (s_auto, _) = dome_fills
    e_auto, _ = in_hole_error(dome, s_auto, reg, 1, 1)
    assert e_auto < 1.0  # measured 1.29; a ring quadric 1.124, ring plane and flat 2.369


def test_fill_hole_rbf_prescribed_volume_is_met():
    xy, z, reg = make_ring_case(smooth)
    surf, info = fill_hole_rbf(xy, z, reg, volume=0.12)
    assert info["target"]["volume"] == 0.12
    assert info["achieved"]["volume"] == pytest.approx(0.12, rel=1e-3)


def test_fill_hole_rbf_fixed_parameters_and_small_ring():
    xy, z, reg = make_ring_case(smooth)
    surf, info = fill_hole_rbf(xy, z, reg, centers=4, tau=1.0, smoothing=(0.0, 0.0, 1e-8))
    assert info["params"]["centers"] == (4, 4) and info["cv"]["candidates"] == []
    rng = np.random.default_rng(0)
    keep = rng.choice(len(xy), 40, replace=False)
    surf, info = fill_hole_rbf(xy[keep], z[keep], reg)
    assert "skipped" in info["cv"] and np.isfinite(info["achieved"]["volume"])


def test_fill_hole_rbf_invalid_inputs_and_failure(monkeypatch):
    xy, z, reg = make_ring_case(smooth)
    with pytest.raises(ValueError, match=r"^ring_z must have shape \(\d+,\) to match ring_xy"):
        fill_hole_rbf(xy, z[:-1], reg)
    with pytest.raises(ValueError, match=r"^volume must be None, a float or 'auto', got 'big'$"):
        fill_hole_rbf(xy, z, reg, volume="big")
    with pytest.raises(ValueError, match=r"^ring_xy: too few points to fill a hole: need >= 10, got M=5$"):
        fill_hole_rbf(xy[:5], z[:5], reg)
    with pytest.raises(ValueError, match=r"^tau must be 'auto' or a float > 0, got 'x'$"):
        fill_hole_rbf(xy, z, reg, tau="x")
    with pytest.raises(ValueError, match=r"^centers must be 'auto' or an int >= 2, got 1$"):
        fill_hole_rbf(xy, z, reg, centers=1)
    real = F._solve_spd
    monkeypatch.setattr(F, "_solve_spd", lambda A, b: (real(A, b)[0] * np.nan, "x", 1.0))
    with pytest.raises(RuntimeError, match=r"^fill_hole_rbf: non-finite surface$"):
        fill_hole_rbf(xy, z, reg, tau=1.0, smoothing=(0, 0, 1e-8))
    monkeypatch.setattr(F, "_solve_spd", lambda A, b: (real(A, b)[0] * 1e6, "x", 1.0))
    with pytest.raises(RuntimeError, match=r"^fill_hole_rbf: surface explodes in the hole"):
        fill_hole_rbf(xy, z, reg, tau=1.0, smoothing=(0, 0, 1e-8))


def test_fill_hole_rbf_domain_given():
    xy, z, reg = make_ring_case(smooth)
    hb = reg.bounds
    box = (min(hb[0], xy[:, 0].min()), max(hb[1], xy[:, 0].max()), min(hb[2], xy[:, 1].min()),
           max(hb[3], xy[:, 1].max()))
    q = reg.quadrature()[0]
    # the default Omega handed over: the same surface, bit for bit
    surf, info = fill_hole_rbf(xy, z, reg)
    same, _ = fill_hole_rbf(xy, z, reg, domain=box)
    np.testing.assert_array_equal(same(q), surf(q))
    # a larger Omega spreads as many centres over it (their count is the data's box's) and still fills the hole
    wide = (box[0] - 0.1, box[1] + 0.1, box[2] - 0.1, box[3] + 0.1)
    grown, grown_info = fill_hole_rbf(xy, z, reg, domain=wide)
    assert grown_info["params"]["centers"] == info["params"]["centers"]
    assert in_hole_error(smooth, grown, reg, 1, 1)[0] < 1e-2  # 4.65e-3 on the default Omega (above)
    short = (box[0] + 0.05, box[1], box[2], box[3])
    with pytest.raises(ValueError) as err:
        fill_hole_rbf(xy, z, reg, domain=short)
    assert str(err.value) == (f"domain {tuple(float(v) for v in short)} must hold the hole and the ring points, "
                              f"which span ({box[0]:.6g}, {box[1]:.6g}, {box[2]:.6g}, {box[3]:.6g})")
    with pytest.raises(ValueError, match=r"^domain must be finite \(x0, x1, y0, y1\) with x0 < x1 and y0 < y1, "
                                         r"got \(1, 0, 0, 1\)$"):
        fill_hole_rbf(xy, z, reg, domain=(1, 0, 0, 1))


def test_fill_hole_rbf_large_ring_cv_path_matches_dense(monkeypatch):
    xy, z, reg = make_ring_case(smooth)
    _, info_dense = fill_hole_rbf(xy, z, reg)
    monkeypatch.setattr(F, "_CV_DENSE_ELEMS", 0)  # force the memory-bounded CV path
    _, info_blocked = fill_hole_rbf(xy, z, reg)
    assert info_blocked["params"] == info_dense["params"]
    e_dense = [c["rmse_rel"] for c in info_dense["cv"]["candidates"]]
    e_blocked = [c["rmse_rel"] for c in info_blocked["cv"]["candidates"]]
    assert np.allclose(e_blocked, e_dense, rtol=1e-4)


def _star_integral(f, c, n=60):
    """Integral over the unit square of f, singular only at c: Duffy rule on the 4 triangles (c, edge)."""
    g, w = np.polynomial.legendre.leggauss(n)
    U, V = np.meshgrid(0.5 * (g + 1), 0.5 * (g + 1), indexing="ij")
    W = np.outer(0.5 * w, 0.5 * w)
    corners = [(1, 0), (1, 1), (0, 1), (0, 0)]
    total = 0.0
    for k in range(4):
        a, b = np.subtract(corners[k - 1], c), np.subtract(corners[k], c)
        P = c + U[..., None] * (a + V[..., None] * (b - a))
        jac = abs(a[0] * (b - a)[1] - a[1] * (b - a)[0]) * U
        total += np.sum(W * jac * f(P.reshape(-1, 2)).reshape(U.shape))
    return total


def test_gram_diagonal_on_a_random_layout_against_star_rule():
    c = np.random.default_rng(1).random((25, 2))
    G1, G2 = gram_matrices(UNIT, c, 1.0, kernel="reduced")
    inner = np.flatnonzero(np.all((c > 0.15) & (c < 0.85), axis=1))[:6]  # the star rule needs c off the edges
    for j in inner:
        def hess2(p):
            return np.sum(rbf_kernel(p - c[j], 1.0, kernel="reduced", derivatives=2)[2] ** 2, axis=-1)

        def grad2(p):
            return np.sum(rbf_kernel(p - c[j], 1.0, kernel="reduced", derivatives=1)[1] ** 2, axis=-1)
        # measured <= 2.2e-13 (the star rule itself limits it; before the graded corner rule: ~1e-10 here)
        assert G2[j, j] == pytest.approx(_star_integral(hess2, c[j]), rel=1e-12)
        assert G1[j, j] == pytest.approx(_star_integral(grad2, c[j]), rel=1e-12)
