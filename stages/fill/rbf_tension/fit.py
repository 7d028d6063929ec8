"""Fitting and filling under tension with a volume constraint (issue 4's kernel).

Implements the method of Fortes, González, Palomares & Pasadas, "Fitting and filling of 3D datasets with volume
constraints using radial basis functions under tension" (``seeds/001``), with the corrections of
``design/rbf-tension.md``:

* trial space ``span{Phi_tau(. - x_i)} + {1, x, y, x^2, xy, y^2}`` (quadratic polynomial part);
* minimiser of ``J(v) = sum_i (v(a_i) - z_i)^2 + l0 (int_H v - V)^2 + l1 |v|_1^2 + l2 |v|_2^2`` (semi-norms over
  the rectangle ``Omega``, each multi-index once);
* the *reduced* kernel ``Phi~ = Phi + 1/(2 tau^3) + r^2/(4 tau) = -E3(tau r)/(2 tau^3)`` spans the same space and
  stays well conditioned as tau -> 0 (for normalised tension above 3 only the constant is dropped, the ``r^2`` part
  would dominate there); ``kernel="raw"`` keeps the paper's kernel to reproduce its conditioning artefact;
* Gram matrices by Gauss rules on sub-squares aligned with the centres, Duffy-transformed at a centre corner;
  the hole moments ``int_H omega_j`` by the region's rule, re-centred on every RBF centre inside the hole.

Internally everything is evaluated in normalised coordinates ``xi = (x - x0) / L`` (``L`` the longer side of
``Omega``) with tension ``tau * L``; since ``Phi_tau(x - c) = L^3 Phi_{tau L}(xi - xi_c)`` the trial space, and
hence the minimiser of ``J`` written in the caller's units, is unchanged.

Numerics: ``E3`` by its Taylor series below ``s = 0.5`` (the direct formula cancels); data assembled blockwise into
``P^T P`` (memory independent of M, two threads for large M, BLAS single-threaded inside them); Jacobi-scaled
Cholesky with an eigenvalue pseudo-inverse fallback; Gram matrices cached per normalised layout and tension.

Two entry points, both pure functions on arrays:

* :func:`fit_rbf_tension` -- the paper's fit, parameters in the caller's units;
* :func:`fill_hole_rbf` -- the pipeline helper: local domain, centres from the hole size, scale-free
  parameters chosen by cross-validation, optional automatic volume target.
"""

from __future__ import annotations

import inspect

import numpy as np
import scipy.linalg
from scipy.linalg import lapack as _lapack

from .kernel import (_CHUNK_ELEMS, _KERNELS, _Basis, _blas_set_local_threads, _chunks, _Frame, _gram, _phi,
                     uniform_centers)

__all__ = ["fit_rbf_tension", "fill_hole_rbf", "RBFSurface", "ring_volume_estimate"]

_THREADS = 2  # assembly threads for large M (numpy releases the GIL)
_BLOCK_ROWS = 8192  # rows per P^T P update


# -------------------------------------------------------------------------------------------------- solver
_COND_MAX = 1e15  # a Jacobi-scaled system with a larger 2-norm condition number is solved by the pseudo-inverse
_CERTAIN = 1e-3  # below this share of the limit, computed eigenvalues (errors ~ n eps lambda_max) stay below it


def _solve_spd(A, b, *, condition=True):
    """Jacobi-scaled Cholesky, falling back to an eigenvalue pseudo-inverse where the scaled system's condition
    number reaches ``_COND_MAX``. Returns (x, solver, cond).

    ``condition=False`` (the cross-validation's many small solves) gives the same x to the bit without the
    eigenvalues where the Cholesky factor L bounds the condition number far below the limit:
    ``lambda_max <= ||A||_1`` and ``1 / lambda_min <= trace(A^-1) = ||L^-1||_F^2`` (within a factor n^1.5 of the
    true number), under ``_CERTAIN`` x the limit, where rounding cannot carry the eigenvalues' ratio to it; the
    other systems take the eigenvalues. cond is then None."""
    d = np.sqrt(np.abs(np.diag(A)))
    d[d == 0] = 1.0
    As = A / d[:, None] / d[None, :]
    bs = b / d
    if not condition and np.all(np.isfinite(As)):
        c, info = _lapack.dpotrf(As, lower=1, clean=1)  # scipy.linalg.cho_factor's factor, its upper part zero
        if info == 0:
            linv, info = _lapack.dtrtri(c, lower=1)
            lf = linv.ravel()
            bound = np.abs(As).sum(axis=0).max() * float(lf @ lf) if info == 0 else np.inf
            if bound < _CERTAIN * _COND_MAX:
                y, info = _lapack.dpotrs(c, bs, lower=1)  # as scipy.linalg.cho_solve
                if info == 0 and np.all(np.isfinite(y)):
                    return y / d, "cholesky", None
    ev = np.linalg.eigvalsh(As)
    cond = float(ev[-1] / ev[0]) if ev[0] > 0 else float("inf")
    try:
        if not cond < _COND_MAX:
            raise np.linalg.LinAlgError("numerically singular")
        cf = scipy.linalg.cho_factor(As, lower=True, check_finite=True)
        y = scipy.linalg.cho_solve(cf, bs)
        solver = "cholesky"
        if not np.all(np.isfinite(y)):
            raise np.linalg.LinAlgError("non-finite cholesky solution")
    except (np.linalg.LinAlgError, ValueError):
        w, V = np.linalg.eigh(As)
        keep = w > w[-1] * 1e-15
        y = V[:, keep] @ ((V[:, keep].T @ bs) / w[keep])
        solver = "eigh-pinv"
    return y / d, solver, cond


# ------------------------------------------------------------------------------------------------- surface
class RBFSurface:
    """The fitted function ``sigma`` (returned by :func:`fit_rbf_tension`).

    Call it on points ``xy`` (K, 2) for values (K,); ``gradient(xy)`` gives (K, 2) in the caller's units.

    Attributes
    ----------
    coefficients : ndarray, shape (N + 6,)
        Coefficients of the *normalised* basis: ``Phi_{tau L}(xi - xi_i)`` for the N centres, then the monomials
        ``1, ex, ey, ex^2, ex ey, ey^2`` with ``e = pscale * (xi - pshift)`` (see :attr:`poly_frame`);
        ``xi = (x - (x0, y0)) / L``.
    centers : ndarray, shape (N, 2)
    tau : float
        Tension in the caller's units (``tau_normalised = tau * L``).
    smoothing : (float, float, float)
    volume_target : float or None
    hole_volume : float
        ``int_H sigma`` by the accurate rule (NaN where it was not measured).
    domain : (x0, x1, y0, y1)
    kernel : str
    solver : str
        ``"cholesky"`` or ``"eigh-pinv"`` (fallback for a numerically singular system).
    condition : float
        2-norm condition number of the Jacobi-scaled system matrix.
    volume_weights : ndarray, shape (N + 6,)
        ``w_j = int_H omega_j``.
    """

    def __init__(self, basis, frame, beta, *, z_offset=0.0, **attrs):
        self._basis = basis
        self._frame = frame
        self.coefficients = np.asarray(beta, dtype=float)
        self.z_offset = float(z_offset)
        for k, v in attrs.items():
            setattr(self, k, v)

    @property
    def L(self):
        return self._frame.L

    @property
    def tau_normalised(self):
        return self._basis.tau

    @property
    def poly_frame(self):
        return {"pshift": self._basis.pshift.copy(), "pscale": self._basis.pscale}

    def __repr__(self):
        return (f"RBFSurface(N={len(self.centers)}, tau={self.tau:g}, kernel={self.kernel!r}, "
                f"smoothing={self.smoothing}, hole_volume={self.hole_volume:.6g})")

    def __call__(self, xy):
        xy = _as_points(xy, "xy")
        out = np.empty(len(xy))
        n, N = self._basis.n, len(self._basis.c)
        rows = max(1, int(_CHUNK_ELEMS // n))
        buf = np.empty((min(rows, len(xy)), n))
        wk = [np.empty((min(rows, len(xy)), N)) for _ in range(3)]
        for sl in _chunks(len(xy), n):
            out[sl] = self._basis.values(self._frame.to_n(xy[sl]), out=buf, work=wk) @ self.coefficients
        return out + self.z_offset

    def gradient(self, xy):
        xy = _as_points(xy, "xy")
        out = np.empty((len(xy), 2))
        for sl in _chunks(len(xy), 2 * self._basis.n * 4):
            grad = self._basis.derivatives(self._frame.to_n(xy[sl]), order=1)
            out[sl] = np.einsum("kjc,j->kc", grad, self.coefficients) / self._frame.L
        return out

    def basis_values(self, xy):
        """Values of the N + 6 normalised basis functions at ``xy``: (K, N + 6)."""
        return self._basis.values(self._frame.to_n(_as_points(xy, "xy")))


# -------------------------------------------------------------------------------------------- validation
def _as_points(xy, name):
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"{name} must have shape (M, 2), got {xy.shape}")
    if not np.all(np.isfinite(xy)):
        raise ValueError(f"{name} must be finite")
    return xy


def _check_region(hole, name="hole"):
    if not (callable(getattr(hole, "contains", None)) and callable(getattr(hole, "quadrature", None))):
        raise ValueError(f"{name} must provide contains(xy) and quadrature()")


def _accepts_center(hole):
    try:
        return "center" in inspect.signature(hole.quadrature).parameters
    except (TypeError, ValueError):
        return False


def _hole_moments(basis, frame, hole):
    """``w_j = int_H omega_j`` (caller's area units); kernels centred inside H use a rule centred on them."""
    pts, wts = hole.quadrature()
    pts = np.asarray(pts, dtype=float)
    wts = np.asarray(wts, dtype=float)
    w = np.zeros(basis.n)
    for sl in _chunks(len(wts), basis.n):  # integrals need column-relative accuracy only (see _Basis.values)
        w += wts[sl] @ basis.values(frame.to_n(pts[sl]), pointwise=False)
    N = len(basis.c)
    cen = basis.c * frame.L + frame.origin
    if N and _accepts_center(hole):
        # centres inside the hole, or (for regions that accept it) just outside: the kink at the centre limits
        # the plain rule; re-integrate those kernels with a rule adapted to the centre
        cand = hole.contains(cen)
        bounds = getattr(hole, "bounds", None)
        if bounds is not None:
            x0, x1, y0, y1 = bounds
            m = 0.1 * max(x1 - x0, y1 - y0)
            m = min(m, 2 * getattr(hole, "cell_size", m))
            cand |= (cen[:, 0] > x0 - m) & (cen[:, 0] < x1 + m) & (cen[:, 1] > y0 - m) & (cen[:, 1] < y1 + m)
        for j in np.flatnonzero(cand):
            try:
                p, q = hole.quadrature(center=cen[j])
            except ValueError:  # e.g. Ellipse: the pole must lie inside
                continue
            r = np.linalg.norm(frame.to_n(p) - basis.c[j], axis=1)
            w[j] = np.asarray(q, dtype=float) @ _phi(r, basis.tau, basis.kind)
    return w


def _parse_centers(centers, domain):
    if isinstance(centers, (int, np.integer)) and not isinstance(centers, bool):
        k = int(centers)
        if k < 2:
            raise ValueError(f"centers: a grid needs k >= 2, got {k}")
        return uniform_centers(domain, k)
    c = np.asarray(centers, dtype=float)
    if c.ndim != 2 or c.shape[1] != 2 or len(c) < 1:
        raise ValueError(f"centers must be an int k or an array of shape (N, 2), got shape {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("centers must be finite")
    return c


def _parse_domain(domain):
    try:
        dom = tuple(float(v) for v in domain)
    except TypeError:
        raise ValueError(f"domain must be (x0, x1, y0, y1), got {domain!r}") from None
    if len(dom) != 4 or not all(np.isfinite(dom)):
        raise ValueError(f"domain must be 4 finite numbers (x0, x1, y0, y1), got {domain!r}")
    if not (dom[1] > dom[0] and dom[3] > dom[2]):
        raise ValueError(f"domain must satisfy x1 > x0 and y1 > y0, got {dom}")
    return dom


def _parse_smoothing(smoothing):
    try:
        lam = tuple(float(v) for v in smoothing)
    except TypeError:
        raise ValueError(f"smoothing must be (lambda0, lambda1, lambda2), got {smoothing!r}") from None
    if len(lam) != 3 or not all(np.isfinite(lam)) or min(lam) < 0:
        raise ValueError(f"smoothing must be 3 finite numbers >= 0, got {smoothing!r}")
    return lam


# ----------------------------------------------------------------------------------------------- assembly
def _assemble_data(basis, frame, xy, z):
    """``P^T P``, ``P^T z`` block by block: memory O(block), independent of M.

    Basis values are computed in cache-sized chunks (``_CHUNK_ELEMS`` values) into a block of
    ``_BLOCK_ROWS`` rows, and each block enters ``P^T P`` through one BLAS call. For large M, ``_THREADS``
    threads (numpy releases the GIL) each own a block buffer and accumulators and take every other block; BLAS
    runs single-threaded inside them (see :func:`_blas_set_local_threads`).
    """
    n, N, M = basis.n, len(basis.c), len(xy)
    rows = max(1, int(_CHUNK_ELEMS // n))
    brows = min(M, max(rows, _BLOCK_ROWS))
    starts = list(range(0, M, brows))
    nthreads = min(_THREADS, len(starts)) if M * n > 8 * _CHUNK_ELEMS else 1

    def work(tid):
        prev = _blas_set_local_threads(1)
        try:
            PtP = np.zeros((n, n))
            Ptz = np.zeros(n)
            block = np.empty((brows, n))
            wk = [np.empty((rows, N)) for _ in range(3)]
            for b0 in starts[tid::nthreads]:
                b1 = min(M, b0 + brows)
                for i in range(b0, b1, rows):
                    j = min(b1, i + rows)
                    basis.values(frame.to_n(xy[i:j]), out=block[i - b0:j - b0], work=wk, pointwise=False)
                P = block[:b1 - b0]
                PtP += P.T @ P
                Ptz += z[b0:b1] @ P
            return PtP, Ptz
        finally:
            if prev is not None:
                _blas_set_local_threads(prev)

    if nthreads == 1:
        return work(0)
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(nthreads) as ex:
        parts = list(ex.map(work, range(nthreads)))
    return sum(p[0] for p in parts), sum(p[1] for p in parts)


def _check_unisolvent(PtP, M):
    Q = PtP[-6:, -6:]
    d = np.sqrt(np.diag(Q))
    if M < 6 or np.any(d == 0):
        raise ValueError(f"xy: too few points for unisolvency: need >= 6 points not on one conic, got M={M}")
    ev = np.linalg.eigvalsh(Q / d[:, None] / d[None, :])
    if ev[0] < 1e-12 * ev[-1]:
        raise ValueError("xy: points are not unisolvent for quadratics (they lie on one conic); "
                         f"need >= 6 points in general position, got M={M}")


def fit_rbf_tension(xy, z, hole, *, domain, centers=5, tau=1.0, smoothing=(1e3, 1e-11, 1e-11), volume=None,
                    kernel="reduced"):
    """Fit and fill with radial basis functions under tension and a volume constraint (the paper's method).

    Minimises ``J(v) = sum_i (v(a_i) - z_i)^2 + l0 (int_H v - V)^2 + l1 |v|_1^2 + l2 |v|_2^2`` over
    ``v in span{Phi_tau(. - x_i)} + Pi_2``, semi-norms over the rectangle ``domain``.

    Parameters
    ----------
    xy : array_like, shape (M, 2)
        Sample sites (outside the hole).
    z : array_like, shape (M,)
        Heights at ``xy``.
    hole : region
        Anything with ``contains(xy) -> bool (K,)`` and ``quadrature() -> (points (K, 2), weights (K,))``
        (e.g. :class:`stages.fill.regions.Ellipse`, :class:`stages.fill.regions.CellRegion`). If ``quadrature`` takes a
        ``center`` keyword, moments of kernels centred inside the hole use a rule centred on them.
    domain : (x0, x1, y0, y1)
        The rectangle Omega of the semi-norms.
    centers : int or array_like, shape (N, 2)
        ``k`` for a ``k x k`` uniform grid on Omega, boundary included (default 5, the paper's N = 25), or the
        centres themselves.
    tau : float
        Tension (> 0), in 1 / (units of ``xy``).
    smoothing : (float, float, float)
        ``(lambda0, lambda1, lambda2)`` >= 0. ``lambda0`` is ignored when ``volume`` is None.
    volume : float or None
        Target ``V`` of ``int_H sigma``; None drops the volume term.
    kernel : {"reduced", "raw"}
        ``"reduced"`` (same trial space, well conditioned for all tau) or ``"raw"`` (the paper's ``Phi``, to
        reproduce its conditioning artefact).

    Returns
    -------
    RBFSurface
        ``surf(xy) -> (K,)``, ``surf.gradient(xy) -> (K, 2)``, ``surf.hole_volume``, ``surf.coefficients``, ...

    Raises
    ------
    ValueError
        Bad shapes or values, too few / non-unisolvent data.
    """
    xy = _as_points(xy, "xy")
    z = np.asarray(z, dtype=float)
    if z.shape != (len(xy),):
        raise ValueError(f"z must have shape ({len(xy)},) to match xy, got {z.shape}")
    if not np.all(np.isfinite(z)):
        raise ValueError("z must be finite")
    _check_region(hole)
    dom = _parse_domain(domain)
    c = _parse_centers(centers, dom)
    tau = float(tau)
    if not (np.isfinite(tau) and tau > 0):
        raise ValueError(f"tau must be finite and > 0, got {tau}")
    lam = _parse_smoothing(smoothing)
    if volume is not None:
        volume = float(volume)
        if not np.isfinite(volume):
            raise ValueError(f"volume must be finite or None, got {volume}")
    if kernel not in _KERNELS:
        raise ValueError(f"kernel must be one of {_KERNELS}, got {kernel!r}")
    if len(xy) < 6:
        raise ValueError(f"xy: too few points for unisolvency: need >= 6 points not on one conic, got M={len(xy)}")

    frame = _Frame(dom)
    basis = _Basis(frame.to_n(c), tau * frame.L, kernel, frame.extent)
    G1, G2 = _gram(basis)
    PtP, Ptz = _assemble_data(basis, frame, xy, z)
    _check_unisolvent(PtP, len(xy))
    w = _hole_moments(basis, frame, hole)
    return _solve_fit(basis, frame, PtP, Ptz, G1, G2, w, lam, volume,
                      centers=c, tau=tau, domain=dom, kernel=kernel)


def _solve_fit(basis, frame, PtP, Ptz, G1, G2, w, lam, volume, *, z_offset=0.0, **attrs):
    l0, l1, l2 = lam
    A = PtP + l1 * G1 + (l2 / frame.L**2) * G2
    b = Ptz.copy()
    if volume is not None:
        A = A + l0 * np.outer(w, w)
        b = b + l0 * volume * w
    beta, solver, cond = _solve_spd(A, b)
    hole_volume = float("nan") if w is None else float(w @ beta)  # (not measured)
    return RBFSurface(basis, frame, beta, z_offset=z_offset, hole_volume=hole_volume, smoothing=tuple(lam),
                      volume_target=volume, solver=solver, condition=cond, volume_weights=w, **attrs)


# ------------------------------------------------------------------------------------------ pipeline helper
def ring_volume_estimate(ring_xy, ring_z, region):
    """Volume of the hole predicted from its surroundings (``volume="auto"`` of :func:`fill_hole_rbf`).

    Least-squares regression of the ring heights on ``1, dx, dy, rho^2`` (``d`` = offset from the hole's
    centroid, ``rho = |d|``): a tilted plane plus an isotropic paraboloid -- the heights regressed against the
    distance to the hole centroid, with a tilt. The fitted model is integrated over the region by its
    quadrature. Properties: exact for planes and paraboloids of revolution about the centroid; for a disc-like
    hole and a ring symmetric about it the regression recovers the mean curvature of any quadratic, so the
    volume of every quadratic is (nearly) exact (measured 0.05 % off for a tilted saddle on a grid-cell disc);
    four parameters, well determined by any ring that surrounds the hole. One robust re-fit drops points with
    residuals above 3.5 robust sigmas (outliers of scan data).

    Measured limits: it extrapolates the ring's curvature, so it misses features the ring does not see -- on a
    Gaussian dome whose peak lies inside the hole it gives 0.36 for a true 0.49 (the unconstrained RBF fill:
    0.53); on smooth surfaces it is 1-3 % off, worse than the unconstrained fill's 0.2-0.3 %.

    Parameters
    ----------
    ring_xy : array_like, shape (M, 2)
    ring_z : array_like, shape (M,)
    region : region with ``quadrature()``

    Returns
    -------
    float
        Estimated ``int_H z`` (units^3).
    """
    ring_xy = _as_points(ring_xy, "ring_xy")
    ring_z = np.asarray(ring_z, dtype=float)
    pts, wts = region.quadrature()
    pts = np.asarray(pts, dtype=float)
    wts = np.asarray(wts, dtype=float)
    area = wts.sum()
    cen = (wts @ pts) / area
    scale = max(np.ptp(ring_xy, axis=0).max(), np.sqrt(abs(area)), 1e-300)
    zc = np.median(ring_z)

    def design(p):
        d = (p - cen) / scale
        return np.stack([np.ones(len(d)), d[:, 0], d[:, 1], d[:, 0] ** 2 + d[:, 1] ** 2], 1)

    X = design(ring_xy)
    y = ring_z - zc
    keep = np.ones(len(y), dtype=bool)
    coef = None
    for _ in range(2):
        coef, *_ = np.linalg.lstsq(X[keep], y[keep], rcond=None)
        res = y - X @ coef
        mad = np.median(np.abs(res[keep] - np.median(res[keep])))
        if not mad > 0:
            break
        new_keep = np.abs(res) <= 3.5 * 1.4826 * mad
        if new_keep.sum() < 8 or np.array_equal(new_keep, keep):
            break
        keep = new_keep
    return float(wts @ (design(pts) @ coef) + zc * area)


def _auto_grid(dom, hole_bounds, M):
    """Centre grid ``kx x ky``: spacing a third of the hole's size, at most ~M/4 unknowns."""
    x0, x1, y0, y1 = dom
    hb = hole_bounds
    D = max(hb[1] - hb[0], hb[3] - hb[2])
    delta = D / 3.0
    kx = int(np.clip(round((x1 - x0) / delta) + 1, 3, 14))
    ky = int(np.clip(round((y1 - y0) / delta) + 1, 3, 14))
    while kx * ky + 6 > max(M / 4.0, 15) and max(kx, ky) > 2:
        if kx >= ky:
            kx -= 1
        else:
            ky -= 1
    return kx, ky


_CV_MODE = "random"  # measured: "sector" folds were not better on 12 synthetic holes (see _cv_folds)


def _cv_folds(ring_xy, qp, qw, n_folds, seed):
    """Fold index (M,) of every ring point.

    "random" (default): 5 random folds (fixed seed). "sector" (kept for experiments): the ring is cut into
    ``2 n_folds`` angular sectors about the hole's centroid (random start angle from ``seed``) and sectors ``i, i + n_folds`` form fold ``i``; a held-out fold is
    a pair of gaps in the ring, so the score measures how the fit bridges missing data -- what a fill does --
    rather than short-range interpolation between neighbouring scan points. On 12 synthetic holes (6 surfaces,
    with and without noise) it picked better parameters 3 times and worse 4 times, so random folds stay.
    """
    M = len(ring_xy)
    rng = np.random.default_rng(seed)
    if _CV_MODE == "random":
        return rng.permutation(M) % n_folds
    cen = (qw @ qp) / qw.sum()
    ang = np.arctan2(ring_xy[:, 1] - cen[1], ring_xy[:, 0] - cen[0])
    ang = np.mod(ang - rng.uniform(0, 2 * np.pi), 2 * np.pi)
    sector = np.minimum((ang / (2 * np.pi) * 2 * n_folds).astype(int), 2 * n_folds - 1)
    return sector % n_folds


_TAU_GRID = (0.3, 3.0, 30.0)
_MU1_GRID = (0.0, 1e-6, 1e-3)
_MU2_GRID = (1e-10, 1e-8, 1e-6, 1e-4, 1e-2)
_TAU_DEFAULT = 0.3  # used when the ring is too small for cross-validation
_MU_DEFAULT = (0.0, 1e-8)
_CV_MIN_POINTS = 60
_CV_DENSE_ELEMS = 4_000_000  # rings with M (N + 6) above this use per-fold normal matrices (no M x n array)
_MU0_AUTO = 1.0  # volume weight for the automatic target (an estimate: moderate weight)
_MU0_GIVEN = 100.0  # volume weight for a prescribed target


def fill_hole_rbf(ring_xy, ring_z, region, *, centers="auto", tau="auto", smoothing="auto", volume=None,
                  seed=0, measure_volume=True, domain=None):
    """Fill one pipeline hole from the ring of scan points around it.

    Works in normalised coordinates (``xi = (x - x0) / L``, heights minus their median) and returns a surface
    in the caller's units. Omega is ``domain``, by default the hole's bounding box grown to cover the ring's
    bounding box.

    Scale-free parameters (what ``tau`` / ``smoothing`` numbers mean): ``tau_n = tau * L`` and
    ``lambda0 = M mu0 / |H|^2``, ``lambda1 = M mu1``, ``lambda2 = M mu2 L^2`` -- i.e. ``mu1, mu2`` weigh the
    semi-norms over the normalised Omega against the *mean* squared residual, and ``mu0`` weighs the squared
    *mean-height* error in the hole against it. The chosen values in both forms go into ``info``.

    Parameters
    ----------
    ring_xy : array_like, shape (M, 2)
        Ring points in a local frame (any units).
    ring_z : array_like, shape (M,)
        Heights.
    region : CellRegion (or any region with ``contains``, ``quadrature``, ``bounds``)
        The hole.
    centers : "auto" or int
        ``k`` for a ``k x k`` grid on Omega, or "auto": ``kx x ky`` grid with spacing about a third of the
        hole's size over the box of the hole and the ring points, limited to about ``M / 4`` unknowns.
    tau : "auto" or float
        Normalised tension ``tau * L``; "auto" picks from ``(0.3, 3, 30)`` by cross-validation.
    smoothing : "auto" or (mu0, mu1, mu2)
        Normalised weights; "auto" picks ``mu1`` from ``(0, 1e-6, 1e-3)`` and ``mu2`` from
        ``(1e-10, ..., 1e-2)`` by cross-validation, with ``mu0 = 1`` for ``volume="auto"`` (the target is an
        estimate) and ``mu0 = 100`` for a prescribed volume.
    volume : None, float or "auto"
        Target of ``int_H sigma`` (units^3, signed); None drops the volume term; "auto" uses
        :func:`ring_volume_estimate` (regression of the ring heights on a tilted plane plus ``c rho^2``).
        With the default weights the target is met to ~1e-4 relative. Measured on synthetic holes "auto" did
        not beat None (see ``tests/stages/fill/rbf_tension/test_fit.py``); it is a prior for when the ring data are unreliable,
        not an accuracy improvement.
    seed : int
        Seed of the cross-validation folds (5 random folds of the ring points; 60 points at least).
    measure_volume : bool
        Integrate the surface over the hole (``surface.hole_volume``, ``info["achieved"]["volume"]``). Without a
        volume target it is a report figure: False leaves it NaN and skips the hole's moments (fill.auto's
        held-out problems read the surface alone; the surface is the same).
    domain : (x0, x1, y0, y1), optional
        Omega, the rectangle of the centres and of the semi-norms; it must hold the hole's bounds and every ring
        point. The Gram matrices depend on Omega only through its shape (they are cached by it): holes of one
        shape on a grid, given their cells' rectangle grown by the ring's width, share them.

    Returns
    -------
    surface : RBFSurface
    info : dict
        ``{"params": {...}, "target": {"volume": V or None, ...}, "achieved": {"volume": ...},
        "cv": {...candidate errors...}}``.

    Raises
    ------
    ValueError
        Bad inputs.
    RuntimeError
        Non-finite or exploding result (the pipeline falls back).
    """
    ring_xy = _as_points(ring_xy, "ring_xy")
    ring_z = np.asarray(ring_z, dtype=float)
    if ring_z.shape != (len(ring_xy),):
        raise ValueError(f"ring_z must have shape ({len(ring_xy)},) to match ring_xy, got {ring_z.shape}")
    if not np.all(np.isfinite(ring_z)):
        raise ValueError("ring_z must be finite")
    _check_region(region, "region")
    M = len(ring_xy)
    if M < 10:
        raise ValueError(f"ring_xy: too few points to fill a hole: need >= 10, got M={M}")
    hb = tuple(float(v) for v in region.bounds)
    rb = (ring_xy[:, 0].min(), ring_xy[:, 0].max(), ring_xy[:, 1].min(), ring_xy[:, 1].max())
    dom = (min(hb[0], rb[0]), max(hb[1], rb[1]), min(hb[2], rb[2]), max(hb[3], rb[3]))
    if domain is not None:
        given = tuple(float(v) for v in np.asarray(domain, dtype=float).ravel())
        if len(given) != 4 or not all(np.isfinite(given)) or not (given[0] < given[1] and given[2] < given[3]):
            raise ValueError(f"domain must be finite (x0, x1, y0, y1) with x0 < x1 and y0 < y1, got {domain!r}")
        tol = 1e-9 * max(given[1] - given[0], given[3] - given[2])
        if given[0] > dom[0] + tol or given[1] < dom[1] - tol or given[2] > dom[2] + tol or given[3] < dom[3] - tol:
            raise ValueError(f"domain {given} must hold the hole and the ring points, which span "
                             f"({dom[0]:.6g}, {dom[1]:.6g}, {dom[2]:.6g}, {dom[3]:.6g})")
    data_dom, dom = dom, (dom if domain is None else given)
    frame = _Frame(dom)
    L = frame.L
    qp, qw = region.quadrature()
    area = float(np.sum(qw))

    # centres
    if isinstance(centers, str):
        if centers != "auto":
            raise ValueError(f"centers must be 'auto' or an int, got {centers!r}")
        kx, ky = _auto_grid(data_dom, hb, M)  # as many centres as the data's box asks for, spread over Omega
    elif isinstance(centers, (int, np.integer)) and not isinstance(centers, bool) and centers >= 2:
        kx = ky = int(centers)
    else:
        raise ValueError(f"centers must be 'auto' or an int >= 2, got {centers!r}")
    cen = uniform_centers(dom, kx, ky)
    cen_n = frame.to_n(cen)

    # volume target
    if isinstance(volume, str):
        if volume != "auto":
            raise ValueError(f"volume must be None, a float or 'auto', got {volume!r}")
        V = ring_volume_estimate(ring_xy, ring_z, region)
        vsource = "auto: ring regression on 1, dx, dy, rho^2 about the hole centroid"
        mu0_default = _MU0_AUTO
    elif volume is None:
        V, vsource, mu0_default = None, "none", 0.0
    else:
        V = float(volume)
        if not np.isfinite(V):
            raise ValueError(f"volume must be finite, got {volume}")
        vsource = "given"
        mu0_default = _MU0_GIVEN

    # candidate parameters
    if isinstance(tau, str):
        if tau != "auto":
            raise ValueError(f"tau must be 'auto' or a float > 0, got {tau!r}")
        taus = _TAU_GRID
    else:
        t = float(tau)
        if not (np.isfinite(t) and t > 0):
            raise ValueError(f"tau must be finite and > 0, got {tau}")
        taus = (t,)
    if isinstance(smoothing, str):
        if smoothing != "auto":
            raise ValueError(f"smoothing must be 'auto' or (mu0, mu1, mu2), got {smoothing!r}")
        mu0 = mu0_default
        mus = [(m1, m2) for m1 in _MU1_GRID for m2 in _MU2_GRID]
    else:
        mu0, m1, m2 = _parse_smoothing(smoothing)
        mus = [(m1, m2)]

    zc = float(np.median(ring_z))
    zs = float(np.std(ring_z))
    zs = zs if zs > 0 else 1.0
    zn = (ring_z - zc) / zs  # normalised heights; volume in normalised units too
    Vn = None if V is None else (V - zc * area) / zs

    def lam(mu1, mu2, m):
        return (m * mu0 / area**2, m * mu1, m * mu2 * L**2)

    made = {}  # tau -> (basis, G1, G2, hole moments or None): built once, for the folds and the final fit

    def prepared(tn, *, moments):
        basis, G1, G2, w = made.get(tn) or (_Basis(cen_n, tn, "reduced", frame.extent), None, None, None)
        if G1 is None:
            G1, G2 = _gram(basis)
        if w is None and moments:  # the volume term's moments; without a volume only the final fit reports them
            w = _hole_moments(basis, frame, region)
        made[tn] = (basis, G1, G2, w)
        return made[tn]

    # cross-validation (only over candidates that differ); prefactorised per tau
    cv = {"folds": 0, "candidates": []}
    best = (taus[0], mus[0])
    if len(taus) * len(mus) > 1 and M < _CV_MIN_POINTS:
        # too few points to hold any out: fall back to the values CV picks most often on synthetic holes
        best = (taus[0] if len(taus) == 1 else _TAU_DEFAULT, mus[0] if len(mus) == 1 else _MU_DEFAULT)
        cv["skipped"] = f"M={M} < {_CV_MIN_POINTS} ring points"
    elif len(taus) * len(mus) > 1:
        n_folds = 5
        fold = _cv_folds(ring_xy, qp, qw, n_folds, seed)
        cv["folds"] = n_folds
        best_err = np.inf
        for tn in taus:
            basis, G1, G2, w = prepared(tn, moments=Vn is not None)
            explicit = M * basis.n <= _CV_DENSE_ELEMS
            if explicit:  # small ring: keep P, residuals computed directly
                P = basis.values(frame.to_n(ring_xy))
                parts = []
                for f in range(n_folds):
                    tr = fold != f
                    parts.append((P[tr].T @ P[tr], P[tr].T @ zn[tr], (P[~tr], zn[~tr]), int(tr.sum())))
            else:  # large ring: per-fold P^T P only (memory independent of M), residuals as quadratic forms
                stats = []
                for f in range(n_folds):
                    te = fold == f
                    A_f, b_f = _assemble_data(basis, frame, ring_xy[te], zn[te])
                    stats.append((A_f, b_f, float(zn[te] @ zn[te]), int(te.sum())))
                A_all = sum(t_[0] for t_ in stats)
                b_all = sum(t_[1] for t_ in stats)
                parts = [(A_all - A_f, b_all - b_f, (A_f, b_f, c_f), M - m_f) for A_f, b_f, c_f, m_f in stats]
            for mu1, mu2 in mus:
                sq = 0.0
                for PtP, Ptz, test, mtr in parts:
                    A = PtP + mtr * mu1 * G1 + mtr * mu2 * G2  # (l2 / L^2) G2 with l2 = m mu2 L^2
                    b = Ptz.copy()
                    if Vn is not None:
                        l0 = mtr * mu0 / area**2
                        A = A + l0 * np.outer(w, w)
                        b = b + l0 * Vn * w
                    beta, _, _ = _solve_spd(A, b, condition=False)
                    if explicit:
                        sq += float(np.sum((test[0] @ beta - test[1]) ** 2))
                    else:
                        sq += max(float(beta @ test[0] @ beta - 2 * beta @ test[1] + test[2]), 0.0)
                err = np.sqrt(sq / M)  # relative to std(z)
                cv["candidates"].append({"tau": tn, "mu1": mu1, "mu2": mu2, "rmse_rel": err})
                if err < best_err * (1 - 1e-9):
                    best_err, best = err, (tn, (mu1, mu2))
        cv["best"] = {"tau": best[0], "mu1": best[1][0], "mu2": best[1][1], "rmse_rel": best_err}
    tn, (mu1, mu2) = best

    # final fit on all ring points, in the caller's units (z shifted by its median for accuracy)
    lam_final = lam(mu1, mu2, M)
    basis, G1, G2, _ = prepared(tn, moments=False)
    PtP, Ptz = _assemble_data(basis, frame, ring_xy, ring_z - zc)
    _check_unisolvent(PtP, M)
    w = prepared(tn, moments=measure_volume or V is not None)[3]
    Vs = None if V is None else V - zc * area
    surf = _solve_fit(basis, frame, PtP, Ptz, G1, G2, w, lam_final, Vs, z_offset=zc, centers=cen, tau=tn / L,
                      domain=dom, kernel="reduced")
    surf.hole_volume = float(surf.hole_volume + zc * area)
    surf.volume_target = V

    # sanity: finite and not exploding inside the hole
    vals = surf(qp)
    if not (np.all(np.isfinite(vals)) and np.all(np.isfinite(surf.coefficients))
            and (w is None or np.isfinite(surf.hole_volume))):
        raise RuntimeError("fill_hole_rbf: non-finite surface")
    span = float(np.ptp(ring_z))
    lo, hi = float(ring_z.min()), float(ring_z.max())
    if V is not None:
        lo, hi = min(lo, V / area), max(hi, V / area)
    slack = 5.0 * max(span, abs(hi - lo), 1e-12 * max(1.0, abs(zc)))
    if vals.min() < lo - slack or vals.max() > hi + slack:
        raise RuntimeError(f"fill_hole_rbf: surface explodes in the hole (range [{vals.min():.4g}, "
                           f"{vals.max():.4g}] vs ring heights [{ring_z.min():.4g}, {ring_z.max():.4g}])")
    info = {
        "params": {"centers": (kx, ky), "n_centers": kx * ky, "tau": tn / L, "tau_normalised": tn,
                   "smoothing": lam_final, "smoothing_normalised": (mu0 if V is not None else 0.0, mu1, mu2),
                   "domain": dom, "L": L, "solver": surf.solver, "condition": surf.condition},
        "target": {"volume": V, "source": vsource},
        "achieved": {"volume": surf.hole_volume},
        "cv": cv,
    }
    return surf, info
