"""The RBF-under-tension kernel, its trial space and the exact Gram matrices of its semi-norms (Duffy-split
Gauss rules on sub-squares aligned with the centres). See :mod:`stages.fill.rbf_tension` for the method."""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np

from stages.fill.regions import _leggauss

__all__ = ["rbf_kernel", "gram_matrices", "uniform_centers"]


_KERNELS = ("reduced", "raw")
_S0 = 0.5  # below s = tau r use Taylor series (direct formulas cancel)
_NT = 14  # Taylor terms: |error| < 0.5^14 / 17! ~ 2e-19 relative to 1/6
_TCOEF = np.array([-((-1.0) ** j) / math.factorial(j + 3) for j in range(_NT)])  # E3(s)/s^3 = sum c_j s^j
_CHUNK_ELEMS = 1 << 17  # elements (rows x basis functions) per assembly chunk (cache-sized)
_TAU_SHIFT = 3.0  # normalised tension above which "reduced" drops only the constant (see _Basis)


# ----------------------------------------------------------------------------------------------------- kernel
def _t_series(s):
    """``T(s) = E3(s) / s^3`` for small s by Horner (``E3(s) = e^-s - 1 + s - s^2/2``)."""
    out = np.full_like(s, _TCOEF[-1])
    for c in _TCOEF[-2::-1]:
        out *= s
        out += c
    return out


def _e3(s):
    """``E3(s) = e^-s - 1 + s - s^2/2`` accurate to a few ulps for all s >= 0."""
    out = np.expm1(-s)
    out += s
    out -= 0.5 * s * s
    small = s < _S0
    if small.any():
        ss = s[small]
        out[small] = ss * ss * ss * _t_series(ss)
    return out


def _phi(r, tau, kind):
    """Kernel value at distances ``r`` (any shape), tension ``tau``.

    ``kind``: "raw" (the paper's), "reduced" (``-E3(s)/(2 tau^3)``) or "shifted" (``-E1(s)/(2 tau^3)``,
    ``E1 = e^-s - 1 + s``, the raw kernel minus its constant; internal, better conditioned at large tau).
    """
    s = tau * r
    if kind == "raw":
        return -(np.exp(-s) + s) / (2.0 * tau**3)
    if kind == "shifted":
        return -(np.expm1(-s) + s) / (2.0 * tau**3)
    return _e3(s) * (-0.5 / tau**3)


def _g_h(r, tau, kind):
    """``g = phi'(r)/r`` and ``h = phi''(r) - g`` (so that ``Hess = g I + h u u^T``), bounded at r = 0."""
    s = tau * r
    small = s < _S0
    g = np.empty_like(s)
    h = np.empty_like(s)
    # large s: direct, no cancellation (q1 = (1 - e^-s)/s)
    sl = np.where(small, 1.0, s)
    q1 = -np.expm1(-sl) / sl
    g[:] = (1.0 - q1) / (2.0 * tau)
    h[:] = (q1 - np.exp(-sl)) / (2.0 * tau)
    if small.any():
        ss = s[small]
        t = _t_series(ss)
        # 1 - q1 = s/2 + s^2 T ;  q1 - e^-s = s/2 - s^2/2 - (1 + s) s^2 T
        g[small] = (0.5 * ss + ss * ss * t) / (2.0 * tau)
        h[small] = (0.5 * ss - 0.5 * ss * ss - (1.0 + ss) * ss * ss * t) / (2.0 * tau)
    if kind in ("raw", "shifted"):
        g -= 1.0 / (2.0 * tau)
    return g, h


def rbf_kernel(d, tau, *, kernel="reduced", derivatives=0):
    """Radial kernel under tension and its derivatives.

    ``raw``: ``Phi(x) = -(exp(-tau r) + tau r) / (2 tau^3)``; ``reduced``:
    ``Phi~ = Phi + 1/(2 tau^3) + r^2/(4 tau) = -E3(tau r) / (2 tau^3)``, ``r = |x|``.

    Parameters
    ----------
    d : array_like, shape (..., 2)
        Offsets ``x - c`` from the centre.
    tau : float
        Tension (> 0), in units of 1 / length of ``d``.
    kernel : {"reduced", "raw"}
    derivatives : {0, 1, 2}
        Highest derivative order returned.

    Returns
    -------
    value : ndarray, shape (...)
    grad : ndarray, shape (..., 2)
        Only if ``derivatives >= 1``.
    hess : ndarray, shape (..., 3)
        ``(d_xx, d_xy, d_yy)``, only if ``derivatives >= 2``. At ``r = 0``: grad 0, hess ``-I/(2 tau)`` (raw)
        or 0 (reduced).
    """
    if kernel not in _KERNELS:
        raise ValueError(f"kernel must be one of {_KERNELS}, got {kernel!r}")
    tau = float(tau)
    if not (np.isfinite(tau) and tau > 0):
        raise ValueError(f"tau must be finite and > 0, got {tau}")
    return _kernel(np.asarray(d, dtype=float), tau, kernel, derivatives)


def _kernel(d, tau, kernel, derivatives, value=True):
    """:func:`rbf_kernel` on checked input; ``value=False`` leaves the value out (None): the Gram matrices and
    gradients read only the derivatives."""
    r = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)
    val = _phi(r, tau, kernel) if value or derivatives <= 0 else None
    if derivatives <= 0:
        return val
    g, h = _g_h(r, tau, kernel)
    grad = g[..., None] * d
    if derivatives == 1:
        return val, grad
    rr = np.where(r > 0, r, 1.0)
    ux, uy = d[..., 0] / rr, d[..., 1] / rr
    hess = np.stack([g + h * ux * ux, h * ux * uy, g + h * uy * uy], axis=-1)
    return val, grad, hess


# ----------------------------------------------------------------------------------------------------- basis
class _Basis:
    """The N + 6 basis functions in normalised coordinates ``xi = (x - origin) / L``.

    Kernels ``Phi_{tau_n}(xi - xi_i)``; monomials in ``eta = pscale * (xi - pshift)`` -- the paper's
    ``x, y`` (origin at ``Omega``'s corner) for the raw kernel, centred on ``Omega`` and scaled to [-1, 1]
    for the reduced kernel. Both span the same space.
    """

    def __init__(self, centers_n, tau_n, kind, extent):
        self.c = np.ascontiguousarray(centers_n, dtype=float)
        self.tau = float(tau_n)
        # "reduced" = the well-conditioned representation of the same space: -E3/(2 tau^3) (the kernel minus
        # its constant and r^2 parts) up to tau_n = 3; beyond, -E1/(2 tau^3) (constant only), because there the
        # r^2/(4 tau) part dominates E3 and would cost ~(tau_n / 2)^2 in conditioning.
        self.requested = kind
        self.kind = kind if kind == "raw" else ("reduced" if self.tau <= _TAU_SHIFT else "shifted")
        self._tc = np.ascontiguousarray((self.tau * self.c).T)  # (2, N) scaled centres
        self.extent = extent  # (a, b) sides of the normalised Omega
        if kind == "raw":
            self.pshift = np.zeros(2)
            self.pscale = 1.0
        else:
            self.pshift = 0.5 * np.asarray(extent, dtype=float)
            self.pscale = 2.0
        self.n = len(self.c) + 6

    def values(self, xi, out=None, work=None, pointwise=True):
        """(K, N + 6) values at ``xi`` (K, 2); ``out`` (>= K rows) and ``work`` (3 arrays >= (K, N)) are reused.

        ``pointwise=False`` (data assembly and moments) skips the Taylor branch of ``E3`` when ``tau_n >= 0.5``: the
        direct formula's absolute error ``~eps s / (2 tau^3)`` is then below ``6 eps / s_max^2 < 1e-14`` of the
        column's size (``s_max >= 0.35`` on the normalised domain), which is all a least-squares column needs;
        it halves the cost of the assembly and of the hole moments. Point values (the surface, the kernel API)
        always use the series.
        """
        N, K = len(self.c), len(xi)
        if out is None:
            out = np.empty((K, self.n))
        out = out[:K]
        if work is None:
            work = [np.empty((K, N)) for _ in range(3)]
        a, b, t = (w_[:K] for w_ in work)
        tau = self.tau
        np.subtract.outer(tau * xi[:, 0], self._tc[0], out=a)
        np.multiply(a, a, out=a)
        np.subtract.outer(tau * xi[:, 1], self._tc[1], out=b)
        np.multiply(b, b, out=b)
        a += b
        np.sqrt(a, out=a)  # s = tau r
        np.negative(a, out=t)
        if self.kind == "raw":
            np.exp(t, out=t)
            t += a
        else:
            np.expm1(t, out=t)
            t += a  # E1(s)
            if self.kind == "reduced":
                np.multiply(a, a, out=b)
                b *= 0.5
                t -= b  # E3(s)
                small = a < _S0 if (pointwise or tau < 0.5) else None
                ss = a[small] if small is not None else a[:0]
                if ss.size:
                    v = _t_series(ss)
                    v *= ss * ss * ss
                    t[small] = v
        np.multiply(t, -0.5 / tau**3, out=out[:, :N])
        ex = (xi[:, 0] - self.pshift[0]) * self.pscale
        ey = (xi[:, 1] - self.pshift[1]) * self.pscale
        out[:, N] = 1.0
        out[:, N + 1] = ex
        out[:, N + 2] = ey
        out[:, N + 3] = ex * ex
        out[:, N + 4] = ex * ey
        out[:, N + 5] = ey * ey
        return out

    def derivatives(self, xi, order=2):
        """Gradients (K, N+6, 2) and, if ``order == 2``, Hessians (K, N+6, 3) w.r.t. ``xi``."""
        N, K = len(self.c), len(xi)
        d = xi[:, None, :] - self.c[None, :, :]
        res = _kernel(d, self.tau, self.kind, order, value=False)
        grad = np.zeros((K, self.n, 2))
        grad[:, :N] = res[1]
        k = self.pscale
        ex = (xi[:, 0] - self.pshift[0]) * k
        ey = (xi[:, 1] - self.pshift[1]) * k
        grad[:, N + 1, 0] = k
        grad[:, N + 2, 1] = k
        grad[:, N + 3, 0] = 2 * k * ex
        grad[:, N + 4, 0] = k * ey
        grad[:, N + 4, 1] = k * ex
        grad[:, N + 5, 1] = 2 * k * ey
        if order < 2:
            return grad
        hess = np.zeros((K, self.n, 3))
        hess[:, :N] = res[2]
        hess[:, N + 3, 0] = 2 * k * k
        hess[:, N + 4, 1] = k * k
        hess[:, N + 5, 2] = 2 * k * k
        return grad, hess


def _chunks(n_rows, n_cols, target=_CHUNK_ELEMS):
    step = max(1, int(target // max(n_cols, 1)))
    for i in range(0, n_rows, step):
        yield slice(i, min(n_rows, i + step))


# ----------------------------------------------------------------------------------------------- quadrature
def _duffy_unit(q):
    """Duffy nodes on the unit square with the singular corner at (0, 0): (2 q^2, 2) points, weights."""
    g, w = _leggauss(q)
    g = 0.5 * (g + 1.0)
    w = 0.5 * w
    u, v = np.meshgrid(g, g, indexing="ij")
    wu = (np.outer(w, w) * u).ravel()
    u, v = u.ravel(), v.ravel()
    pts = np.concatenate([np.stack([u, u * v], 1), np.stack([u * v, u], 1)])
    return pts, np.concatenate([wu, wu])


def _graded_corner(hx, hy):
    """Split ``[0, hx] x [0, hy]`` (singular corner at 0) into a Duffy square and geometrically graded strips.

    Returns ``(duffy, plain)``: lists of ``(x0, y0, wx, wy)`` in local coordinates. A Duffy rule on a flat
    rectangle converges slowly (``|(X, Y)|`` has complex zeros at ``v ~ i hx / hy``), so only the square
    ``[0, m]^2``, ``m = min(hx, hy)``, gets it; the rest is cut into strips ``[a, 2a]`` along the long side, each
    as far from the corner as it is wide, where plain Gauss converges at a fixed rate.
    """
    if hx <= 2.0 * hy and hy <= 2.0 * hx:
        return [(0.0, 0.0, hx, hy)], []
    flip = hy > hx
    L, m = (hy, hx) if flip else (hx, hy)
    plain = []
    lo = m
    while lo < L:
        hi = min(2.0 * lo, L)
        if L - hi < 0.5 * lo:
            hi = L
        plain.append((lo, 0.0, hi - lo, m))
        lo = hi
    duffy = [(0.0, 0.0, m, m)]
    if flip:
        plain = [(y, x, wy, wx) for x, y, wx, wy in plain]
    return duffy, plain


def _refine_near_centres(rects, centers, ratio=0.5, max_iter=40):
    """Split plain rectangles ``(x0, y0, wx, wy)`` closer to a centre than ``ratio`` times their longer side.

    A kernel centred just outside a rectangle is analytic in it, but Gauss converges slowly when the distance is
    small against the side; halving (the long side, or both when near-square) until the ratio holds keeps the
    rate fixed. Centres never touch a plain rectangle (they are corners of the Duffy squares), so this stops.
    """
    done = []
    for _ in range(max_iter):
        if not len(rects):
            break
        lo, wh = rects[:, None, :2], rects[:, None, 2:]
        gap = np.maximum(np.maximum(lo - centers[None], centers[None] - (lo + wh)), 0.0)
        dist = np.sqrt((gap**2).sum(-1)).min(axis=1) if len(centers) else np.full(len(rects), np.inf)
        side = rects[:, 2:].max(axis=1)
        bad = dist < ratio * side
        done.append(rects[~bad])
        r = rects[bad]
        if not len(r):
            rects = r
            break
        splitx = r[:, 2] >= 0.5 * r[:, 3]
        splity = r[:, 3] >= 0.5 * r[:, 2]
        nx = np.where(splitx, 2, 1)
        ny = np.where(splity, 2, 1)
        new = []
        for ix in range(2):
            for iy in range(2):
                m = (ix < nx) & (iy < ny)
                wx, wy = r[m, 2] / nx[m], r[m, 3] / ny[m]
                new.append(np.stack([r[m, 0] + ix * wx, r[m, 1] + iy * wy, wx, wy], 1))
        rects = np.concatenate(new)
    return np.concatenate(done + [rects])


def _omega_rule(centers_n, extent, sub=2, q=8, hmax=0.125):
    """Rule on ``[0, a] x [0, b]`` exact to ~1e-14 for products of kernel derivatives (kinks at the centres).

    Lines through every centre inside the rectangle cut it into cells; sides longer than ``hmax`` are cut
    further. A cell with two or more centres at its corners is cut into ``sub x sub`` pieces (``sub >= 2``, so a
    piece has at most one). A piece with a centre at a corner gets the Duffy rule on two triangles -- on its
    corner square only, if it is flat (:func:`_graded_corner`); all other pieces get a ``q x q`` Gauss rule after
    :func:`_refine_near_centres`. Measured against ``sub = 4, q = 14, hmax / 2``: ~3e-15 relative on uniform
    grids (N = 25 ... 100, tau_n = 0.01 ... 100) and <= 6e-14 on random layouts of 25 and 49 centres.
    """
    a, b = extent
    tol = 1e-12
    cx = centers_n[:, 0][(centers_n[:, 0] > tol) & (centers_n[:, 0] < a - tol)]
    cy = centers_n[:, 1][(centers_n[:, 1] > tol) & (centers_n[:, 1] < b - tol)]
    X = np.unique(np.concatenate([[0.0, a], cx]))
    Y = np.unique(np.concatenate([[0.0, b], cy]))
    # merge lines closer than tol
    X = X[np.concatenate([[True], np.diff(X) > tol])]
    Y = Y[np.concatenate([[True], np.diff(Y) > tol])]
    sub = max(2, int(sub))

    def refine(B):
        parts = []
        for lo, hi in zip(B[:-1], B[1:]):
            n = max(1, int(np.ceil((hi - lo) / hmax - 1e-9)))
            parts.append(lo + (hi - lo) * np.arange(n) / n)
        return np.concatenate(parts + [B[-1:]])

    Xs, Ys = refine(X), refine(Y)
    # which breakpoints are centres
    ix_c = np.searchsorted(Xs, centers_n[:, 0])
    iy_c = np.searchsorted(Ys, centers_n[:, 1])
    nc = np.zeros((len(Ys), len(Xs)), dtype=bool)
    for i, j, c in zip(ix_c, iy_c, centers_n):
        for ii in (i - 1, i):
            for jj in (j - 1, j):
                if 0 <= ii < len(Xs) and 0 <= jj < len(Ys) and abs(Xs[ii] - c[0]) <= tol \
                        and abs(Ys[jj] - c[1]) <= tol:
                    nc[jj, ii] = True
    x0, y0 = np.meshgrid(Xs[:-1], Ys[:-1], indexing="xy")
    hx, hy = np.meshgrid(np.diff(Xs), np.diff(Ys), indexing="xy")
    # centre flags of the 4 corners of every cell: (lo,lo), (hi,lo), (lo,hi), (hi,hi)
    flags = np.stack([nc[:-1, :-1], nc[:-1, 1:], nc[1:, :-1], nc[1:, 1:]], -1).reshape(-1, 4)
    x0, y0, hx, hy = (t.ravel() for t in (x0, y0, hx, hy))
    multi = flags.sum(1) >= 2
    # cells with >= 2 centre corners -> sub x sub pieces; a piece inherits the flag of the cell corner it touches
    cells = [np.stack([x0[~multi], y0[~multi], hx[~multi], hy[~multi]], 1)]
    cflags = [flags[~multi]]
    if multi.any():
        for i in range(sub):
            for j in range(sub):
                px = np.stack([x0[multi] + i * hx[multi] / sub, y0[multi] + j * hy[multi] / sub,
                               hx[multi] / sub, hy[multi] / sub], 1)
                f = np.zeros((int(multi.sum()), 4), dtype=bool)
                f[:, 0] = flags[multi, 0] & (i == 0) & (j == 0)
                f[:, 1] = flags[multi, 1] & (i == sub - 1) & (j == 0)
                f[:, 2] = flags[multi, 2] & (i == 0) & (j == sub - 1)
                f[:, 3] = flags[multi, 3] & (i == sub - 1) & (j == sub - 1)
                cells.append(px)
                cflags.append(f)
    cells = np.concatenate(cells)
    cflags = np.concatenate(cflags)
    sing = cflags.any(1)
    plain = [cells[~sing]]
    duffy = []  # (cx, cy, sx * m, sy * m): singular corner and signed sides
    for i in np.flatnonzero(sing):
        k = int(np.argmax(cflags[i]))
        fx, fy = k % 2, k // 2
        cx0, cy0, wx0, wy0 = cells[i]
        cxk, cyk = cx0 + fx * wx0, cy0 + fy * wy0
        sx, sy = (1.0 if fx == 0 else -1.0), (1.0 if fy == 0 else -1.0)
        dsq, strips = _graded_corner(wx0, wy0)
        for _, _, wx, wy in dsq:
            duffy.append((cxk, cyk, sx * wx, sy * wy))
        for lx, ly, wx, wy in strips:
            gx0 = cxk + lx if sx > 0 else cxk - lx - wx
            gy0 = cyk + ly if sy > 0 else cyk - ly - wy
            plain.append(np.array([[gx0, gy0, wx, wy]]))
    plain = _refine_near_centres(np.concatenate(plain), centers_n)
    g, w = _leggauss(q)
    g = 0.5 * (g + 1.0)
    w = 0.5 * w
    gu, gv = np.meshgrid(g, g, indexing="ij")
    plain_uv = np.stack([gu.ravel(), gv.ravel()], 1)
    plain_w = np.outer(w, w).ravel()
    duffy_uv, duffy_w = _duffy_unit(q)
    pts = [(plain[:, None, :2] + plain_uv[None] * plain[:, None, 2:]).reshape(-1, 2)]
    wts = [(plain_w[None] * (plain[:, 2] * plain[:, 3])[:, None]).ravel()]
    if duffy:
        D = np.array(duffy)
        pts.append((D[:, None, :2] + duffy_uv[None] * D[:, None, 2:]).reshape(-1, 2))
        wts.append((duffy_w[None] * np.abs(D[:, 2] * D[:, 3])[:, None]).ravel())
    return np.concatenate(pts), np.concatenate(wts)


_GRAM_CACHE: "OrderedDict[tuple, tuple]" = OrderedDict()
_GRAM_CACHE_SIZE = 32


def _gram(basis, rule=None):
    """Semi-norm Gram matrices ``G1, G2`` (N+6, N+6) over normalised Omega, cached by layout and tension."""
    key = (basis.kind, round(basis.tau, 12), tuple(np.round(basis.extent, 12)),
           np.round(basis.c, 12).tobytes())
    hit = _GRAM_CACHE.get(key) if rule is None else None
    if hit is not None:
        _GRAM_CACHE.move_to_end(key)
        return hit
    pts, wts = _omega_rule(basis.c, basis.extent, hmax=min(0.125, 3.0 / basis.tau)) if rule is None else rule
    n = basis.n
    G1 = np.zeros((n, n))
    G2 = np.zeros((n, n))
    prev = _blas_set_local_threads(1)  # many small rank updates: OpenBLAS threads only spin
    try:
        for sl in _chunks(len(wts), 5 * n * 2):
            grad, hess = basis.derivatives(pts[sl])
            sw = np.sqrt(wts[sl])[:, None]
            for comp in range(2):
                a = grad[:, :, comp] * sw
                G1 += a.T @ a
            for comp in range(3):
                a = hess[:, :, comp] * sw
                G2 += a.T @ a
    finally:
        if prev is not None:
            _blas_set_local_threads(prev)
    G1 = 0.5 * (G1 + G1.T)
    G2 = 0.5 * (G2 + G2.T)
    if rule is None:
        _GRAM_CACHE[key] = (G1, G2)
        while len(_GRAM_CACHE) > _GRAM_CACHE_SIZE:
            _GRAM_CACHE.popitem(last=False)
    return G1, G2


def uniform_centers(domain, kx, ky=None):
    """``kx x ky`` uniform grid on the rectangle ``domain = (x0, x1, y0, y1)``, boundary included: (kx*ky, 2)."""
    ky = kx if ky is None else ky
    x0, x1, y0, y1 = domain
    gx, gy = np.meshgrid(np.linspace(x0, x1, kx), np.linspace(y0, y1, ky), indexing="xy")
    return np.stack([gx.ravel(), gy.ravel()], 1)


class _Frame:
    """Normalisation of a rectangle Omega: ``xi = (x - (x0, y0)) / L``, ``L`` = longer side."""

    def __init__(self, domain):
        x0, x1, y0, y1 = (float(v) for v in domain)
        self.domain = (x0, x1, y0, y1)
        self.origin = np.array([x0, y0])
        self.L = max(x1 - x0, y1 - y0)
        self.extent = ((x1 - x0) / self.L, (y1 - y0) / self.L)

    def to_n(self, xy):
        return (np.asarray(xy, dtype=float) - self.origin) / self.L


def gram_matrices(domain, centers, tau, *, kernel="reduced", rule=None):
    """Semi-norm Gram matrices of the basis, in the normalised basis used by :class:`RBFSurface`.

    Parameters
    ----------
    domain : (x0, x1, y0, y1)
    centers : int or array_like, shape (N, 2)
    tau : float
        Tension in the units of ``domain``.
    kernel : {"reduced", "raw"}
    rule : (points (Q, 2), weights (Q,)), optional
        Quadrature over the *normalised* Omega ``[0, a] x [0, b]`` to use instead of the aligned Duffy rule
        (for testing); not cached.

    Returns
    -------
    G1, G2 : ndarray, shape (N + 6, N + 6)
        ``(omega_i, omega_j)_1`` and ``(omega_i, omega_j)_2`` over normalised Omega (in the caller's units
        ``|v|_1^2`` is the same and ``|v|_2^2`` is divided by ``L^2``).
    """
    frame = _Frame(domain)
    c = uniform_centers(domain, int(centers)) if np.isscalar(centers) else np.asarray(centers, dtype=float)
    basis = _Basis(frame.to_n(c), tau * frame.L, kernel, frame.extent)
    return _gram(basis, rule)


_BLAS_LOCAL = None


def _blas_set_local_threads(n):
    """Set the OpenBLAS thread count of the *calling thread only*, in every OpenBLAS the process uses (numpy's and
    scipy's are separate libraries: scipy.linalg's factorisations, kriging's say, ran on scipy's two threads while
    numpy's were held to one, so a fill's last bits depended on how the process was started); returns the previous
    counts (pass them back to restore) or None.

    ``n``: a count for every library, or what an earlier call returned. Uses ``openblas_set_num_threads_local``
    (OpenBLAS >= 0.3.27) of each library found in ``/proc/self/maps`` (scipy.linalg imported first, so that its
    library is loaded); a no-op elsewhere. Needed because OpenBLAS's own threads busy-wait: on a loaded machine 122
    multi-threaded 8192 x 106 rank updates took 3.7 s against 0.33 s single-threaded.
    """
    global _BLAS_LOCAL
    if _BLAS_LOCAL is None:
        _BLAS_LOCAL = []
        try:
            import ctypes

            import scipy.linalg  # noqa: F401  (loads scipy's OpenBLAS)

            from stages.blocks import openblas_libraries

            for path in openblas_libraries():
                fn = getattr(ctypes.CDLL(path), "openblas_set_num_threads_local", None)
                if fn is not None:
                    fn.restype = ctypes.c_int
                    fn.argtypes = [ctypes.c_int]
                    _BLAS_LOCAL.append(fn)
        except (OSError, AttributeError):
            _BLAS_LOCAL = []
    if not _BLAS_LOCAL:
        return None
    counts = [n] * len(_BLAS_LOCAL) if np.isscalar(n) else list(n)
    return [int(fn(int(c))) for fn, c in zip(_BLAS_LOCAL, counts)]
