"""Non-linear constraints on Powell-Sabin fills: area of the elevated control nets, A^opt, μ^opt, mean curvature,
and the solvers (Custódio, Fortes, Sajo-Castelli, Secs. 3-5; maths in ``/work/shared/design/powell-sabin.md`` f-h).

**Control nets.**  Every micro-triangle ``t`` carries the six quadratic Bézier ordinates of the spline.  Elevated
``k`` times (degree ``N = k + 2``, eq. 11) its control net is a C⁰ piecewise linear surface over ``N²`` congruent
planar facets of area ``A_p = |t| / N²`` (``N(N+1)/2`` up facets ``{μ+e₁, μ+e₂, μ+e₃}``, ``|μ| = N−1``, and
``N(N−1)/2`` down facets ``{ν−e₁, ν−e₂, ν−e₃}``, ``|ν| = N+1``, ``ν ≥ 1``).  The slope of a facet is linear in the
ordinates, hence affine in the unknown Hermite data α of the interior knots of H*: ``∇ℓ_f = g0_f + B_f α`` where
``B_f`` touches only the 9 local DOFs of the macro triangle.  The facet area is ``a_f = A_p sqrt(1 + |∇ℓ_f|²)`` and

    a_f² = c00_f + c0_f·α + αᵀ C_f α,   c00 = A_p²(1 + |g0|²),  c0 = 2A_p² B_fᵀg0,  C = A_p² B_fᵀB_f,

so the net area ``f_{n+1}(α) = Σ_f a_f`` (eq. 13) has the exact gradient ``Σ A_p B_fᵀ∇ℓ_f / s_f`` and Hessian
``Σ A_p (B_fᵀB_f / s_f − (B_fᵀ∇ℓ_f)(B_fᵀ∇ℓ_f)ᵀ / s_f³)`` with ``s_f = sqrt(1 + |∇ℓ_f|²)``.  Everything is stored per
facet with its 9 local columns (``cols = −1`` for a fixed boundary DOF), so memory grows with H*, not with n².

**Scaling used by the solvers.**  Raw facet equations ``a_f² − d_f² = 0`` are of size ``A_p² ≈ 1e-10`` and would be
"satisfied" by any interior-point tolerance; the solvers use the equivalent ``s_f² − (d_f / A_p)² = 0`` (divided by
``A_p²``), i.e. squared area densities.  The linear part ``M_n α − b_n`` is used as it is.

**Solvers** (:func:`solve_constrained`).  Default ``solver="ipopt"``: IPOPT (casadi ``nlpsol``, MUMPS) on numpy
oracles — value, gradient, constraint Jacobian and the exact Hessian of the Lagrangian are handed to casadi as
Functions (``grad_f``, ``jac_g``, ``hess_lag``, :class:`_IpoptNLP`), so casadi builds no AD graph over the L facets
and IPOPT runs with the exact Hessian at every size (on its structural pattern: M_n plus the 9×9 macro-triangle
blocks for min J₂ s.t. f(α) = targets).  ``"newton"``: exact-Hessian numpy solvers on the same derivatives — Newton
SQP for ``min J₂ s.t. f(α) = targets`` (inertia-controlled on the null space of the constraint Jacobian, ℓ₁ merit)
and damped Newton (Gauss-Newton where the Hessian is indefinite) for O₁ and system (16).  Both reach the same E_r
(to ~1e-9 relative) in about the same time (measured in ``benchmarks/results/ps.md``).  All facets of a macro
triangle share its 9 DOFs, so slopes, gradients and Hessians are batched products per macro triangle; the mean
curvature's Hessian is ``Uᵀ H₅ U`` (H₅ the 5×5 Hessian in the derivatives).  Small dense factorisations run on one
BLAS thread (:class:`_SerialBLAS`).  ``"least_squares"`` remains for comparison (slow).
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.sparse as sp

from .spline import mean_curvature_from_derivs

__all__ = ["elevation_matrix", "net_facets", "NetArea", "net_geometry", "estimate_area_opt", "estimate_mu",
           "CurvatureConstraint", "solve_constrained", "ConstrainedSolution", "SOLVERS"]

_MULTI2 = np.array([(2, 0, 0), (1, 1, 0), (1, 0, 1), (0, 2, 0), (0, 1, 1), (0, 0, 2)])


def _multi_indices(N):
    """All (i, j, l) with i + j + l = N, in a fixed order (i descending, then j descending)."""
    return np.array([(i, j, N - i - j) for i in range(N, -1, -1) for j in range(N - i, -1, -1)], dtype=np.int64)


def elevation_matrix(k):
    """Multi-indices and the degree-elevation matrix of a quadratic (eq. 11).

    Parameters
    ----------
    k : int >= 0
        Elevation level (degree ``N = k + 2``).

    Returns
    -------
    mu : ndarray (P, 3) int, multi-indices with ``|μ| = N``
    E : ndarray (P, 6), ``b^{(k)} = E @ b`` with b in the order (200, 110, 101, 020, 011, 002)
    """
    k = _check_k(k)
    N = k + 2
    mu = _multi_indices(N)
    E = np.zeros((len(mu), 6))
    for o, lam in enumerate(_MULTI2):
        E[:, o] = np.prod([[math.comb(int(m[c]), int(lam[c])) for c in range(3)] for m in mu], axis=1)
    return mu, E / math.comb(N, 2)


def _check_k(k):
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
        raise ValueError(f"elevation must be an integer >= 0, got {k!r}")
    return int(k)


def net_facets(k):
    """Facets of the k-elevated net of one triangle.

    Returns
    -------
    idx : ndarray (F, 3) int
        Rows of :func:`elevation_matrix`'s ``mu`` at the three vertices (vertex a = μ + e_a or ν − e_a).
    sign : ndarray (F,)
        +1 for up facets, −1 for down facets: ``∇ℓ = sign · N · Σ_a z[idx[f, a]] ∇τ_a``.
    bary : ndarray (F, 3, 3)
        Barycentric coordinates of the facet vertices.
    """
    k = _check_k(k)
    N = k + 2
    mu, _ = elevation_matrix(k)
    where = {tuple(m): i for i, m in enumerate(mu.tolist())}
    eye = np.eye(3, dtype=np.int64)
    idx, sign = [], []
    for m in _multi_indices(N - 1):
        idx.append([where[tuple(m + eye[a])] for a in range(3)])
        sign.append(1.0)
    for v in _multi_indices(N + 1):
        if np.all(v >= 1):
            idx.append([where[tuple(v - eye[a])] for a in range(3)])
            sign.append(-1.0)
    idx = np.array(idx, dtype=np.int64)
    return idx, np.array(sign), mu[idx] / N


def _slope_maps(k):
    """S (F, 3, 6): facet slope = Σ_a ∇τ_a (S[f, a] @ b)."""
    idx, sign, _ = net_facets(k)
    _, E = elevation_matrix(k)
    return (k + 2) * sign[:, None, None] * E[idx]


def _incenters(P):
    """Incenters of triangles P (..., 3, 2)."""
    a = np.linalg.norm(P[..., [1, 2, 0], :] - P[..., [2, 0, 1], :], axis=-1)
    return np.einsum("...a,...ad->...d", a, P) / a.sum(axis=-1, keepdims=True)


def net_geometry(space, coeffs, triangles, k):
    """Facets of the k-elevated nets of a spline over some macro triangles (no α dependence).

    Returns
    -------
    dict with ``incenter`` (L, 2) of the planar facets, ``planar`` (L,) planar areas, ``area`` (L,) facet areas,
    ``density`` (L,) = area / planar, ``slope`` (L, 2) facet gradients.
    """
    idx = space._tri_index(triangles)
    S = _slope_maps(k)
    _, _, bary = net_facets(k)
    ords = space.ordinates(coeffs, idx)  # (T',6,6)
    gt = space.micro_gtau[idx]  # (T',6,3,2)
    g = np.einsum("tmad,fao,tmo->tmfd", gt, S, ords)
    N2 = (k + 2) ** 2
    planar = np.broadcast_to((space.micro_area[idx] / N2)[..., None], g.shape[:3])
    dens = np.sqrt(1.0 + np.sum(g**2, axis=-1))
    verts = np.einsum("fab,tmbd->tmfad", bary, space.micro_vertices[idx])
    return {"incenter": _incenters(verts).reshape(-1, 2), "planar": planar.reshape(-1).copy(),
            "area": (planar * dens).reshape(-1), "density": dens.reshape(-1), "slope": g.reshape(-1, 2)}


class NetArea:
    """Area of the k-elevated control nets of σ(α) over H*, with exact derivatives (see the module docstring).

    Parameters
    ----------
    fill : fit.PSFill
    k : int >= 0

    Attributes
    ----------
    k, n (unknowns), L (facets = 6 (k+2)² #T_{H*}); Ap (L,) planar facet areas; g0 (L, 2); B (L, 2, 9) local slope
    columns (zero where the DOF is fixed); cols (L, 9) α index (0 where fixed; B is 0 there); incenter (L, 2).

    All facets of one macro triangle share its 9 DOFs, so slopes, gradients and Hessians are evaluated per macro
    triangle as batched matrix products (``B`` is a view of a (T*, 6F·2, 9) array) and scattered into α once.
    """

    def __init__(self, fill, k):
        self.k = _check_k(k)
        space = fill.space
        tri = np.nonzero(fill.hstar)[0]
        S = _slope_maps(self.k)
        _, _, bary = net_facets(self.k)
        F = len(S)
        gt = space.micro_gtau[tri]  # (T*,6,3,2)
        G = space.G[tri]  # (T*,6,6,9)
        SG = np.matmul(S.reshape(1, 1, F * 3, 6), G).reshape(len(tri), 6, F, 3, 9)  # (T*,6,F,3,9)
        Bl = np.matmul(gt.transpose(0, 1, 3, 2)[:, :, None], SG)  # (T*,6,F,2,9)
        c0 = fill.coeffs_from_alpha(np.zeros(fill.n_unknowns))
        dofs = space.tri_dofs[tri]  # (T*,9)
        col = -np.ones(space.n_dofs, dtype=np.int64)
        col[fill.interior_dofs] = np.arange(fill.n_unknowns)
        cj = col[dofs]  # (T*,9)
        T = len(tri)
        self.n = fill.n_unknowns
        self.L = T * 6 * F
        self._T, self._per = T, 6 * F
        g0 = np.matmul(Bl.reshape(T, 12 * F, 9), c0[dofs][:, :, None]).reshape(self.L, 2)
        Bl = Bl * (cj >= 0)[:, None, None, None, :]
        self._B3 = np.ascontiguousarray(Bl.reshape(T, 12 * F, 9))  # rows (micro, facet, x/y) of each macro
        self.B = self._B3.reshape(self.L, 2, 9)  # view
        self.g0 = g0
        self._cm = np.maximum(cj, 0)  # (T*,9) per macro triangle
        self.Ap = np.broadcast_to((space.micro_area[tri] / (self.k + 2) ** 2)[:, :, None], (T, 6, F)) \
            .reshape(-1).copy()
        verts = np.einsum("fab,tmbd->tmfad", bary, space.micro_vertices[tri])
        self.incenter = _incenters(verts).reshape(-1, 2)
        self._Bsp = None

    @property
    def cols(self):
        """(L, 9) α index of each facet's 9 local columns (0 where fixed)."""
        return np.repeat(self._cm, self._per, axis=0)

    # ------------------------------------------------------------------ slopes
    def _check(self, alpha):
        a = np.asarray(alpha, dtype=float).reshape(-1)
        if a.size != self.n:
            raise ValueError(f"alpha must have {self.n} entries, got {a.size}")
        return a

    def slopes(self, alpha):
        a = self._check(alpha)
        return self.g0 + np.matmul(self._B3, a[self._cm][:, :, None]).reshape(self.L, 2)

    def facet_areas(self, alpha):
        """a_f (L,)."""
        g = self.slopes(alpha)
        return self.Ap * np.sqrt(1.0 + np.einsum("ld,ld->l", g, g))

    def value(self, alpha):
        """f_{n+1}(α) = Σ_f a_f."""
        return float(np.sum(self.facet_areas(alpha)))

    def _scatter(self, local):
        """Sum per-macro (T*, 9) local vectors into (n,)."""
        return np.bincount(self._cm.ravel(), weights=local.ravel(), minlength=self.n)

    def _Bt(self, v):
        """Σ_f B_fᵀ v_f per macro triangle: v (L, 2) -> (T*, 9)."""
        return np.matmul(self._B3.transpose(0, 2, 1), v.reshape(self._T, -1, 1))[:, :, 0]

    def _assemble(self, w1=None, u=None, w2=None):
        """Dense (n, n) ``Σ_f w1_f B_fᵀB_f + Σ_f w2_f u_f u_fᵀ`` (u (L, 9) local), summed per macro triangle."""
        T = self._T
        loc = np.zeros((T, 9, 9))
        if w1 is not None:
            Bw = self._B3 * np.repeat(w1.reshape(T, -1), 2, axis=1)[:, :, None]
            loc += np.matmul(self._B3.transpose(0, 2, 1), Bw)
        if u is not None:
            U = u.reshape(T, -1, 9)
            loc += np.matmul(U.transpose(0, 2, 1), U * w2.reshape(T, -1, 1))
        H = np.zeros(self.n * self.n)
        r = self._cm[:, :, None] * self.n + self._cm[:, None, :]
        np.add.at(H, r.ravel(), loc.ravel())
        return H.reshape(self.n, self.n)

    def gradient(self, alpha):
        g = self.slopes(alpha)
        s = np.sqrt(1.0 + np.einsum("ld,ld->l", g, g))
        return self._scatter(self._Bt((self.Ap / s)[:, None] * g))

    def hessian(self, alpha):
        """Dense (n, n) exact Hessian of f_{n+1}."""
        return self.derivatives(alpha)[2]

    def derivatives(self, alpha):
        """(value, gradient (n,), dense Hessian (n, n)) of f_{n+1} in one pass."""
        g = self.slopes(alpha)
        s = np.sqrt(1.0 + np.einsum("ld,ld->l", g, g))
        w = self.Ap / s
        u = self.B[:, 0, :] * g[:, :1] + self.B[:, 1, :] * g[:, 1:]  # B_fᵀ g_f
        grad = self._scatter((u * w[:, None]).reshape(self._T, -1, 9).sum(axis=1))
        H = self._assemble(w1=w, u=u, w2=-w / s**2)
        return float(np.dot(self.Ap, s)), grad, H

    def sys16(self, alpha, d):
        """Residuals of system (16) scaled by A_p² (squared density equations) with exact derivatives.

        ``r_f = |∇ℓ_f|² + 1 − (d_f / A_p)²``.  Returns (r (L,), Σ_f r_f ∇r_f (n,), Σ_f (∇r_f∇r_fᵀ + r_f ∇²r_f)
        (n, n)) — the pieces of the gradient and Hessian of ``½ Σ r_f²``.
        """
        g = self.slopes(alpha)
        r = 1.0 + np.einsum("ld,ld->l", g, g) - (np.asarray(d) / self.Ap) ** 2
        u = self.B[:, 0, :] * g[:, :1] + self.B[:, 1, :] * g[:, 1:]  # ∇r_f = 2 B_fᵀ g_f (local)
        grad = self._scatter((2.0 * u * r[:, None]).reshape(self._T, -1, 9).sum(axis=1))
        H = self._assemble(w1=2.0 * r, u=u, w2=np.full(self.L, 4.0))
        return r, grad, H

    # ------------------------------------------------------------------ quadratic coefficients (eq. 13 / 15)
    def coefficients(self, *, dense=False):
        """``a_f² = c00_f + c0_f·α + αᵀC_fα``.

        Returns
        -------
        c00 (L,), c0 (L, 9) local, C (L, 9, 9) local, cols (L, 9); with ``dense=True`` c0 (L, n) and C (L, n, n)
        (only for small problems).
        """
        A2 = self.Ap**2
        c00 = A2 * (1.0 + np.sum(self.g0**2, axis=1))
        c0 = 2.0 * A2[:, None] * np.einsum("lde,ld->le", self.B, self.g0)
        C = A2[:, None, None] * np.einsum("lde,ldf->lef", self.B, self.B)
        cols = self.cols
        if not dense:
            return c00, c0, C, cols
        c0d = np.zeros((self.L, self.n))
        np.add.at(c0d, (np.arange(self.L)[:, None], cols), c0)
        Cd = np.zeros((self.L, self.n, self.n))
        ll = np.arange(self.L)[:, None, None]
        np.add.at(Cd, (ll, cols[:, :, None], cols[:, None, :]), C)
        return c00, c0d, Cd, None

    def slope_matrix(self):
        """Sparse (2L, n) CSR map α -> slopes (rows 2f, 2f+1 = x, y slope of facet f), minus g0."""
        if self._Bsp is None:
            r = np.repeat(np.arange(2 * self.L), 9)
            c = np.broadcast_to(self.cols[:, None, :], (self.L, 2, 9)).ravel()
            self._Bsp = sp.csr_matrix((self.B.ravel(), (r, c)), shape=(2 * self.L, self.n))
            self._Bsp.sum_duplicates()
        return self._Bsp


# ====================================================================== A^opt (Sec. 4.3)
AREA_METHODS = ("band-const", "band-line", "all-const", "all-line", "all-quad")


def estimate_area_opt(fill, k, *, method="band-const", band=None):
    """Estimate of the optimum area of σ over H* from the elevated nets of s_f over D − H* (eq. 14).

    The paper regresses the facet areas of s_f's k-elevated net over D − H* on the distance of the facet's incenter
    to the centroid C of H*, and sums the regression over the facets of H*.  Variants (``method``):

    * ``"all-<deg>"``: the literal recipe over every facet of D − H* (deg = const / line / quad);
    * ``"band-<deg>"`` (default ``band-const``): only the facets whose incenter lies within ``band`` of H*'s farthest
      vertex distance from C (default one macro-triangle leg ``max(hx, hy)``) — the ring of data that touches the hole,
      so features far from the hole (the semisphere's infinite-slope rim at r = 0.5) do not leak in.

    In every variant the regression is on the **area density** a_f / A_p (facets of different micro-triangles have
    different planar areas, so raw areas mix two populations) and the prediction is clamped to ≥ 1 (a graph is never
    smaller than its projection): ``d_t = A_p,t · max(1, P(x_t))``.

    Returns
    -------
    dict with ``A`` (float), ``d`` (L,) per-facet targets over H* in :class:`NetArea` order, ``coef`` (regression,
    highest degree first), ``method``, ``centroid`` (2,), ``n_points`` (facets used).
    """
    if method not in AREA_METHODS:
        raise ValueError(f"area method must be one of {AREA_METHODS}, got {method!r}")
    space = fill.space
    hv = fill.hole_triangles.reshape(-1, 3, 2)
    e1, e2 = hv[:, 1] - hv[:, 0], hv[:, 2] - hv[:, 0]
    ta = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    C = np.sum(ta[:, None] * hv.mean(axis=1), axis=0) / ta.sum()
    out_tri = np.nonzero(~fill.hstar)[0]
    scope, deg_name = method.split("-")
    deg = {"const": 0, "line": 1, "quad": 2}[deg_name]
    if scope == "band":
        w = max(space.hx, space.hy) if band is None else float(band)
        rmax = float(np.max(np.linalg.norm(hv - C, axis=-1)))
        dmin = np.min(np.linalg.norm(space.tri_vertices[out_tri] - C, axis=-1), axis=1)
        out_tri = out_tri[dmin <= rmax + w]
    geo = net_geometry(space, fill.fit.coeffs, out_tri, k)
    x = np.linalg.norm(geo["incenter"] - C, axis=1)
    y = geo["density"]
    coef = np.polyfit(x, y, deg) if len(x) > deg else np.array([1.0])
    net = NetArea(fill, k)
    xt = np.linalg.norm(net.incenter - C, axis=1)
    d = net.Ap * np.maximum(1.0, np.polyval(coef, xt))
    return {"A": float(d.sum()), "d": d, "coef": coef, "method": method, "centroid": C, "n_points": int(len(x)),
            "net": net}


# ====================================================================== μ^opt (Sec. 4.1)
def estimate_mu(fill, A, *, samples=1600, spread=2.5, seed=0, order=2, subdiv=1):
    """μ from the (Area, J₂) cloud of random fills (Sec. 4.1), made well defined.

    The literal recipe fits ``E(A) = e₀ + e₁A + e₂A²`` to the cloud of ``samples`` random α ~ U[−spread, spread]ⁿ and
    sets ``μ = A / (A + E(A))``.  Every cloud point lies far above the targets (areas ≫ A^opt), so the fit is an
    extrapolation and E(A) is negative at A^opt and at A⁺.  Instead we fit the **anchored** quadratic
    ``E(A) = J₂* + e₂ (A − A*)²`` through the known minimum (A*, J₂*) of the C¹ fill (no fill has a smaller J₂) with one
    coefficient e₂ ≥ 0 by least squares over the cloud; E(A) ≥ J₂* > 0 for every A, so μ ∈ (0, 1).

    The cloud areas use a 4-node rule per micro-triangle (``order=2``): they only feed the one coefficient e₂, and
    they agree with the 16-node rule to ~0.1 % (μ changes in the 4th digit) at a quarter of the cost; the 1600
    samples are evaluated as batched products per macro triangle.

    Returns
    -------
    dict with ``mu``, ``E`` (anchored E(A)), ``e2``, ``literal_E`` (the unanchored quadratic at A), ``literal_mu``
    (None when literal_E ≤ −A), ``cloud_area`` (min, max), ``cloud_J2`` (min, max).
    """
    rng = np.random.default_rng(seed)
    n = fill.n_unknowns
    al = rng.uniform(-spread, spread, (samples, n))
    # J₂ exact and vectorised: J₂(α) = αᵀMα − 2 b·α + const (same as the element sum up to rounding)
    J0 = fill.bending_energy()
    M = fill.M_n
    d = al - fill.alpha
    J = J0 + np.einsum("si,si->s", d, (M @ d.T).T)
    areas = _areas_of(fill, al, order=order, subdiv=subdiv)
    A0 = fill.area()
    X = (areas - A0) ** 2
    e2 = max(float(np.dot(X, J - J0) / np.dot(X, X)), 0.0)
    E = J0 + e2 * (A - A0) ** 2
    lit = np.polyfit(areas, J, 2)
    lit_E = float(np.polyval(lit, A))
    return {"mu": float(A / (A + E)), "E": float(E), "e2": e2, "literal_E": lit_E,
            "literal_mu": float(A / (A + lit_E)) if lit_E > -A else None,
            "cloud_area": (float(areas.min()), float(areas.max())), "cloud_J2": (float(J.min()), float(J.max()))}


def _areas_of(fill, alphas, *, order, subdiv, chunk=256):
    """Graph areas over H* of many α at once (collapsed Gauss rule on each micro-triangle), batched per macro
    triangle: the node gradients of all samples are one (T*, 12Q, 9) @ (T*, 9, S) product."""
    from .spline import _PAIRS, _subdivided_rule
    space = fill.space
    idx = np.nonzero(fill.hstar)[0]
    bary, w = _subdivided_rule(order, subdiv)
    c0 = fill.coeffs_from_alpha(np.zeros(fill.n_unknowns))
    O0 = space.ordinates(c0, idx)
    gt = space.micro_gtau[idx]  # (T,6,3,2)
    # gradient at barycentric node q: 2 Σ_i b_i ∇τ_i with b_i = Σ_j τ_j c_ij
    Rq = np.zeros((len(bary), 3, 6))
    for o, (i, j) in enumerate(_PAIRS):
        Rq[:, i, o] += bary[:, j]
        if i != j:
            Rq[:, j, o] += bary[:, i]
    Gq = 2.0 * np.einsum("tmad,qao->tmqdo", gt, Rq)  # (T,6,Q,2,6)
    G = space.G[idx]
    col = -np.ones(space.n_dofs, dtype=np.int64)
    col[fill.interior_dofs] = np.arange(fill.n_unknowns)
    cj = col[space.tri_dofs[idx]]
    T, Q = len(idx), len(bary)
    # rows ordered (x/y, micro, node) so that |∇|² is the sum of two contiguous halves
    g0 = np.einsum("tmqdo,tmo->tdmq", Gq, O0).reshape(T, -1, 1)
    GA = (np.einsum("tmqdo,tmoe->tdmqe", Gq, G) * (cj >= 0)[:, None, None, None, :]).reshape(T, -1, 9)
    wA = (space.micro_area[idx][:, :, None] * w[None, None, :]).reshape(T, -1, 1)  # (T, 6Q, 1)
    cjc = np.maximum(cj, 0)
    alphas = np.asarray(alphas, dtype=float)
    out = np.empty(len(alphas))
    for s0 in range(0, len(alphas), chunk):
        a = alphas[s0:s0 + chunk]  # (S, n)
        loc = a[:, cjc].transpose(1, 2, 0)  # (T, 9, S)
        g = g0 + np.matmul(GA, loc)  # (T, 12Q, S): rows (x/y, micro, node)
        g *= g
        g2 = g[:, :6 * Q] + g[:, 6 * Q:]  # (T, 6Q, S)
        out[s0:s0 + chunk] = np.sum(wA * np.sqrt(1.0 + g2), axis=(0, 1))
    return out


# ====================================================================== curvature (Sec. 5)
class CurvatureConstraint:
    """Mean curvature of σ at a point, on one fixed polynomial piece, as a function of α (exact gradient).

    Parameters
    ----------
    fill : PSFill
    point : (x, y)
    K : float
        Prescribed value.
    piece : None | (macro, micro)
        None: the piece :meth:`.spline.PSSpace.locate` assigns to the point (the module rule of ``spline``:
        square to the upper right, lowest micro-triangle number).
    """

    def __init__(self, fill, point, K, piece=None):
        p = np.asarray(point, dtype=float).reshape(1, 2)
        if piece is None:
            tri, micro, _ = fill.space.locate(p)
            piece = (int(tri[0]), int(micro[0]))
        if not fill.hstar[piece[0]]:
            raise ValueError(f"curvature point ({p[0, 0]:g}, {p[0, 1]:g}) is not inside H*")
        self.point, self.K, self.piece = p[0], float(K), (int(piece[0]), int(piece[1]))
        maps = fill.derivative_maps(p, piece=self.piece)
        self.u = {kk: v[0] for kk, v in maps.items()}  # each (n + 1,)
        self.pieces = fill.space.pieces_at(p[0])

    def _parts(self, alpha):
        ab = np.r_[1.0, np.asarray(alpha, dtype=float).reshape(-1)]
        sx, sy = self.u["u_x"] @ ab, self.u["u_y"] @ ab
        sxx, sxy, syy = self.u["u_xx"] @ ab, self.u["u_xy"] @ ab, self.u["u_yy"] @ ab
        return sx, sy, sxx, sxy, syy

    def value(self, alpha):
        sx, sy, sxx, sxy, syy = self._parts(alpha)
        return float(mean_curvature_from_derivs(np.array([[sx, sy]]), np.array([[[sxx, sxy], [sxy, syy]]]))[0])

    def gradient(self, alpha):
        sx, sy, sxx, sxy, syy = self._parts(alpha)
        Nm = sxx * (1 + sy**2) - 2 * sx * sy * sxy + syy * (1 + sx**2)
        W = 1 + sx**2 + sy**2
        u = {kk: v[1:] for kk, v in self.u.items()}
        dN = (u["u_xx"] * (1 + sy**2) + sxx * 2 * sy * u["u_y"] - 2 * (u["u_x"] * sy * sxy + sx * u["u_y"] * sxy
              + sx * sy * u["u_xy"]) + u["u_yy"] * (1 + sx**2) + syy * 2 * sx * u["u_x"])
        dW = 2 * sx * u["u_x"] + 2 * sy * u["u_y"]
        return dN / (2 * W**1.5) - 1.5 * Nm * dW / (2 * W**2.5)

    def hessian(self, alpha):
        """Dense (n, n) exact Hessian: ``Uᵀ H₅ U`` with H₅ the Hessian of K in (σ_x, σ_y, σ_xx, σ_xy, σ_yy)."""
        s = np.array(self._parts(alpha))
        U = np.stack([self.u[kk][1:] for kk in ("u_x", "u_y", "u_xx", "u_xy", "u_yy")])  # (5, n)
        H5 = np.asarray(_k5_hessian()(s)).reshape(5, 5)
        return U.T @ H5 @ U


_K5H = None


def _k5_hessian():
    """casadi Function: exact 5×5 Hessian of the mean curvature in (σ_x, σ_y, σ_xx, σ_xy, σ_yy) (built once)."""
    global _K5H
    if _K5H is None:
        import casadi as ca
        s = ca.SX.sym("s", 5)
        sx, sy, sxx, sxy, syy = (s[i] for i in range(5))
        K = (sxx * (1 + sy**2) - 2 * sx * sy * sxy + syy * (1 + sx**2)) / (2 * (1 + sx**2 + sy**2) ** 1.5)
        _K5H = ca.Function("k5h", [s], [ca.hessian(K, s)[0]])
    return _K5H


# ====================================================================== solvers
class ConstrainedSolution:
    """Outcome of :func:`solve_constrained` (attributes documented there)."""

    def __init__(self, **kw):
        self.__dict__.update(kw)


IPOPT_OK = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
SOLVERS = ("newton", "ipopt", "least_squares")


class _SerialBLAS:
    """Context manager: run the loaded OpenBLAS libraries on one thread, then restore their thread counts.

    The Newton solvers factor many small dense matrices (n ≤ a few hundred); multi-threaded OpenBLAS is no faster
    there and, on a loaded machine, 5-10× slower (threads spin waiting for cores).  No-op where the OpenBLAS
    thread-control symbols are not found (other BLAS builds)."""

    _libs = None

    @classmethod
    def _find(cls):
        if cls._libs is None:
            import ctypes
            import re
            libs = []
            try:
                paths = sorted(set(re.findall(r"\S*openblas\S*\.so\S*", open("/proc/self/maps").read())))
            except OSError:
                paths = []
            for path in paths:
                try:
                    lib = ctypes.CDLL(path)
                except OSError:
                    continue
                for get, set_ in (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                                  ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
                                  ("openblas_get_num_threads", "openblas_set_num_threads")):
                    if hasattr(lib, get) and hasattr(lib, set_):
                        libs.append((getattr(lib, get), getattr(lib, set_)))
                        break
            cls._libs = libs
        return cls._libs

    def __enter__(self):
        self._saved = []
        for get, set_ in self._find():
            k = int(get())
            self._saved.append((set_, k))
            if k != 1:
                set_(1)
        return self

    def __exit__(self, *exc):
        for set_, k in self._saved:
            if k != 1:
                set_(k)
        return False


def _psd_solve(H, g, H_psd=None):
    """Newton direction ``d = −H⁻¹ g``; when H is not positive definite, the positive semi-definite Gauss-Newton
    matrix ``H_psd`` (if given) is used instead, else H + δI with the smallest δ = 1e-12·max|H_ii|·10^j that works."""
    from scipy.linalg import LinAlgError, cho_factor, cho_solve
    n = len(g)
    for A in (H, H_psd):
        if A is None:
            continue
        try:
            return -cho_solve(cho_factor(0.5 * (A + A.T)), g)
        except LinAlgError:
            pass
    A = 0.5 * (H + H.T) if H_psd is None else 0.5 * (H_psd + H_psd.T)
    s = max(float(np.max(np.abs(np.diag(A)))), 1e-300)
    delta = 1e-12 * s
    for _ in range(40):
        try:
            return -cho_solve(cho_factor(A + delta * np.eye(n)), g)
        except LinAlgError:
            delta *= 10.0
    raise FloatingPointError("Newton step: Hessian could not be made positive definite")


def _newton_min(fun, x0, *, max_iter, rtol=1e-13):
    """Damped Newton with exact Hessian for a smooth F ≥ 0: ``fun(x, True) -> (F, ∇F, ∇²F[, PSD Gauss-Newton
    part])``, ``fun(x, False) -> F``; where ∇²F is indefinite the Gauss-Newton matrix gives the step.

    Converged when the Newton decrement ``∇Fᵀ(∇²F)⁻¹∇F`` (≈ 2 (F − F*)) is below ``rtol·F``; Armijo backtracking.
    Returns (x, status, iterations, converged).
    """
    x = np.array(x0, dtype=float)
    out = fun(x, True)
    for it in range(max_iter + 1):
        f, g, H = out[:3]
        if not np.isfinite(f):
            return x, "non-finite objective", it, False
        d = _psd_solve(H, g, out[3] if len(out) > 3 else None)
        dec = -float(g @ d)
        if dec <= rtol * abs(f) or dec <= 1e-300:
            return x, "converged (Newton decrement)", it, True
        if it == max_iter:
            break
        t = 1.0
        while True:
            xn = x + t * d
            fn = fun(xn, False)
            if np.isfinite(fn) and fn <= f - 1e-4 * t * dec:
                break
            t *= 0.5
            if t < 1e-12:
                ok = dec <= 1e-8 * abs(f)
                return x, "converged (rounding floor)" if ok else "line search failed", it, ok
        x = xn
        out = fun(x, True)
    return x, "iteration cap", max_iter, False


def _sqp_eq(Md, a_sf, cons, cval, cscale, x0, *, max_iter, ctol=1e-10):
    """Newton SQP (exact Hessian of the Lagrangian, convexified on the null space of the constraint Jacobian, ℓ₁
    merit, backtracking) for ``min (α − α_sf)ᵀ M (α − α_sf)  s.t.  c(α) = 0`` with few constraints.

    ``cons(x) -> (c (m,), J (m, n), Hc (m, n, n))``, ``cval(x) -> c``; ``cscale`` (m,) scales of the constraints
    for the tolerance.
    Returns (x, status, iterations, converged).
    """
    from scipy.linalg import LinAlgError, cholesky
    x = np.array(x0, dtype=float)
    n = len(x)
    c, J, Hc = cons(x)
    m = len(c)
    lam = np.zeros(m)
    rho = 0.0
    M2 = 2.0 * Md

    def merit(xx, cc, r):
        dx = xx - a_sf
        return float(dx @ Md @ dx) + r * float(np.sum(np.abs(cc)))

    best_inf = np.inf
    for it in range(1, max_iter + 1):
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(J))):
            return x, "non-finite constraints", it - 1, False
        gq = M2 @ (x - a_sf)
        W = M2 + np.einsum("i,ijk->jk", lam, Hc)
        W = 0.5 * (W + W.T)
        # inertia control: Zᵀ(W + δ·2M)Z ≻ 0 on the null space Z of J, tested without forming Z.  With Q₁ an
        # orthonormal basis of range(Jᵀ) and P = I − Q₁Q₁ᵀ, the matrix P A P + s Q₁Q₁ᵀ (s > 0) is block-diagonal
        # in the basis (Z, Q₁) with blocks ZᵀAZ and sI, so it is positive definite iff ZᵀAZ is; O(m n²) + one Cholesky.
        Q1 = np.linalg.qr(J.T, mode="reduced")[0]

        def _proj(A):
            AQ = A @ Q1
            return A - Q1 @ AQ.T - AQ @ Q1.T + Q1 @ (Q1.T @ AQ) @ Q1.T

        PWP, PMP = _proj(W), _proj(M2)
        shift = max(float(np.max(np.abs(np.diag(M2)))), 1e-300) * (Q1 @ Q1.T)
        delta = 0.0
        for _ in range(40):
            try:
                cholesky(PWP + delta * PMP + shift)
                break
            except LinAlgError:
                delta = max(1e-8, 10.0 * delta)
        Wd = W + delta * M2
        K = np.block([[Wd, J.T], [J, np.zeros((m, m))]])
        try:
            sol = np.linalg.solve(K, -np.r_[gq, c])
        except np.linalg.LinAlgError:
            return x, "singular KKT matrix", it - 1, False
        d, lam_new = sol[:n], sol[n:]
        inf = float(np.max(np.abs(c) / cscale))
        if inf <= ctol and np.max(np.abs(d)) <= 1e-9 * (1.0 + np.max(np.abs(x))):
            return x, "converged (KKT)", it - 1, True
        best_inf = min(best_inf, inf)
        if it > 30 and best_inf > 1e-4:
            return x, f"stalled infeasible (|c|/scale = {best_inf:.2e}; target out of reach?)", it - 1, False
        rho = max(rho, 1.5 * float(np.max(np.abs(lam_new))) + 1e-12)
        phi0 = merit(x, c, rho)
        D = float(gq @ d) - rho * float(np.sum(np.abs(c)))
        if D >= 0:
            rho = 2.0 * rho + abs(D) / max(float(np.sum(np.abs(c))), 1e-300)
            phi0 = merit(x, c, rho)
            D = float(gq @ d) - rho * float(np.sum(np.abs(c)))
        t = 1.0
        while True:
            xn = x + t * d
            cn = cval(xn)
            if np.all(np.isfinite(cn)):
                if merit(xn, cn, rho) <= phi0 + 1e-4 * t * min(D, 0.0):
                    break
                if t == 1.0 and np.max(np.abs(cn) / cscale) <= 1e-6 and inf <= 1e-4:
                    break  # full Newton step near a feasible point (Maratos effect of the ℓ₁ merit)
            t *= 0.5
            if t < 1e-10:
                ok = inf <= ctol
                return x, "converged (rounding floor)" if ok else "line search failed", it - 1, ok
        x = xn
        c, J, Hc = cons(x)
        lam = lam + t * (lam_new - lam)
    inf = float(np.max(np.abs(c) / cscale))
    return x, "iteration cap", max_iter, False


def solve_constrained(fill, *, area=None, d=None, net=None, curvature=(), mu=1e-4, solver="ipopt",
                      branch=None, max_iter=300, starts=None, o1_only_as_fallback=True):
    """Solve (6)-(7) for α with an area target and/or mean-curvature targets; pick the best start by E_r (eq. 18).

    Parameters
    ----------
    fill : PSFill  (its α is the C¹ minimal-energy fill σ_sf)
    area : None | float
        Target of the net area f_{n+1} over H*.
    d : None | ndarray (L,)
        Per-facet targets (A^opt's separable form, eqs. 15-16); adds the formulation "sys16-O2"
        (μ Σ g_i² + (1−μ) Σ r_t² / L, r_t the facet equations scaled by A_p², i.e. squared area densities).
    net : NetArea (required with area)
    curvature : list of CurvatureConstraint
    mu : float in (0, 1)
    solver : "newton" | "ipopt" | "least_squares"
        Every solver runs, from every start, the formulations
        * **minJ2-eq**: ``min J₂(α) − J₂(σ_sf) = (α − α_sf)ᵀ M_n (α − α_sf)`` subject to the non-linear equations
          holding exactly (n ≫ #equations, so feasible unless the target is out of reach) — the μ -> 0 limit of
          O₁/O₂ in the M⁻¹ norm, which gives the best E_r whenever the target is reachable;
        * **O1**: O₁ in least-squares form ``min μ²|M_n α − b_n|² + (1−μ)²|f(α) − d|²`` (reaches the best
          compromise when the target is out of reach, e.g. A^opt below the smallest reachable net area);
        * **sys16-O2** (only with ``d``).
        "ipopt" (default): IPOPT through casadi ``nlpsol`` with the exact Hessian of the Lagrangian at every
        problem size, computed in numpy (per macro triangle, see :class:`NetArea`) and handed to casadi as the
        ``hess_lag`` Function together with ``grad_f`` and ``jac_g`` (:class:`_IpoptNLP`); the smallest reachable
        net area (below) is an IPOPT solve too.  "newton": exact-Hessian numpy solvers on the same derivatives —
        Newton SQP for minJ2-eq, damped Newton for O1 and sys16-O2.  Both are fast and reach the same points (the
        candidates' names say which solver ran).  For both, with ``o1_only_as_fallback`` (default) O1 runs, with an area
        target, from the C¹ start, and otherwise only where minJ2-eq did not converge (on the paper's cases minJ2-eq
        had the better E_r wherever both converged, but not on every scan hole: one of face000's, 43.9 against 0.019),
        and sys16-O2 runs from the C¹ start only (the bump starts reach the same point).
        "least_squares": ``scipy.optimize.least_squares`` (TRF, dense SVD steps: slow for n in the hundreds) on the
        O₁ residual vector only.
    branch : None | "above" | "below"
        None (default): the candidate with the best E_r, whichever side (bump starts on both sides).  "above" /
        "below": the issue's rule for symmetric cases — the sign of Σ_i (σ − σ_sf)(ξ_i) over the interior knots
        decides the family; only that bump start is used and a converged candidate of that family is taken if
        there is one (else the best).  Ignored without an area target.
    starts : None | list of α
        Initial vectors; default: α_sf and, with an area target above the C¹ fill's net area, α_sf ± t δ with δ
        the plate bubble ``M_n⁻¹ ∫ w_j`` and t so that the net area of the start equals A.

    Returns
    -------
    ConstrainedSolution with ``alpha``, ``status``, ``iterations``, ``E_r``, ``formulation``, ``branch``
    (achieved), ``converged``, ``candidates`` (list of dicts: formulation, start, status, iterations, E_r,
    net_area, curvature, branch, seconds).
    """
    from scipy.optimize import least_squares

    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    a_sf = fill.alpha.copy()
    M = fill.M_n.tocsr()
    b = fill.b_n
    J_sf = fill.bending_energy()
    n = fill.n_unknowns
    curvature = list(curvature)
    if area is not None and net is None:
        raise ValueError("solve_constrained: net is required with an area target")
    val_idx = np.arange(0, n, 3)

    def J2(a):
        dd = a - a_sf
        return J_sf + float(dd @ (M @ dd))

    def E_r(a):
        e = ((J2(a) - J_sf) / J_sf) ** 2
        if area is not None:
            e += ((net.value(a) - area) / area) ** 2
        for c in curvature:
            e += ((c.value(a) - c.K) / max(abs(c.K), 1.0)) ** 2
        return float(e)

    def nl_res(a):
        r = []
        if area is not None:
            r.append(net.value(a) - area)
        r += [c.value(a) - c.K for c in curvature]
        return np.array(r)

    def nl_jac(a):
        rows = []
        if area is not None:
            rows.append(net.gradient(a))
        rows += [c.gradient(a) for c in curvature]
        return np.array(rows).reshape(-1, n)

    def nl_all(a):
        """(c, J, Hc) of the non-linear equations."""
        cs, Js, Hs = [], [], []
        if area is not None:
            v, g, H = net.derivatives(a)
            cs.append(v - area), Js.append(g), Hs.append(H)
        for c in curvature:
            cs.append(c.value(a) - c.K), Js.append(c.gradient(a)), Hs.append(c.hessian(a))
        return np.array(cs), np.array(Js).reshape(-1, n), np.array(Hs).reshape(-1, n, n)

    cscale = np.array(([area] if area is not None else []) + [max(abs(c.K), 1.0) for c in curvature])

    # ---- starts
    if starts is None:
        starts = [("c1", a_sf)]
        if area is not None and area > net.value(a_sf):
            L = np.asarray(fill.space.assemble("mass", fill.hstar) @ np.where(
                np.isin(np.arange(fill.space.n_dofs) % 3, [0]), 1.0, 0.0))[fill.interior_dofs]
            delta = fill._lu.solve(L)
            delta /= max(np.max(np.abs(delta[val_idx])), 1e-300)
            for side in ((branch,) if branch is not None else ("above", "below")):
                sgn = 1.0 if side == "above" else -1.0
                t = _bisect_area(net, a_sf, sgn * delta, area)
                if t is not None:
                    starts.append(("bump-" + side, a_sf + t * sgn * delta))
    else:
        starts = [(f"start{i}", np.asarray(s, float)) for i, s in enumerate(starts)]

    cands = []
    min_net = [None]  # smallest reachable net area (computed by the chosen solver for targets below the C¹ fill's)

    def record(form, sname, a, status, iters, ok, t0):
        side = float(np.sum(a[val_idx] - a_sf[val_idx]))
        fin = bool(np.all(np.isfinite(a)))
        cands.append({"formulation": form, "start": sname, "status": status, "iterations": iters, "converged": ok,
                      "E_r": E_r(a) if fin else np.inf,
                      "net_area": net.value(a) if (area is not None and fin) else None,
                      "curvature": [c.value(a) for c in curvature] if fin else None,
                      "branch": "above" if side >= 0 else "below",
                      "seconds": time.perf_counter() - t0, "alpha": a})

    with _SerialBLAS():  # small dense factorisations and products: one BLAS thread
        if solver == "least_squares":
            Md = M.toarray()

            def o1_res(a):
                return np.r_[mu * (M @ a - b), (1 - mu) * nl_res(a)]

            def o1_jac(a):
                return np.vstack([mu * Md, (1 - mu) * nl_jac(a)])

            for sname, a0 in starts:
                t0 = time.perf_counter()
                r = least_squares(o1_res, a0, jac=o1_jac, method="trf", x_scale="jac", xtol=1e-12, ftol=1e-12,
                                  gtol=1e-12, max_nfev=max_iter)
                record("O1-ls", sname, r.x, f"least_squares status {r.status}: {r.message}", int(r.nfev),
                       r.status > 0, t0)
        else:
            Md = M.toarray()
            M2 = Md @ Md

            def o1(a, full):
                lin = Md @ a - b
                c, Jc, Hc = nl_all(a) if full else (nl_res(a), None, None)
                f = mu**2 * float(lin @ lin) + (1 - mu) ** 2 * float(c @ c)
                if not full:
                    return f
                g = 2 * mu**2 * (Md @ lin) + 2 * (1 - mu) ** 2 * (Jc.T @ c)
                Hgn = 2 * mu**2 * M2 + 2 * (1 - mu) ** 2 * (Jc.T @ Jc)
                return f, g, Hgn + 2 * (1 - mu) ** 2 * np.einsum("i,ijk->jk", c, Hc), Hgn

            def s16(a, full):
                lin = Md @ a - b
                if not full:
                    g_ = net.slopes(a)
                    r = 1.0 + np.einsum("ld,ld->l", g_, g_) - (np.asarray(d) / net.Ap) ** 2
                    return mu * float(lin @ lin) + (1 - mu) * float(r @ r) / net.L
                r, rg, rH = net.sys16(a, d)
                f = mu * float(lin @ lin) + (1 - mu) * float(r @ r) / net.L
                return f, 2 * mu * (Md @ lin) + 2 * (1 - mu) / net.L * rg, 2 * mu * M2 + 2 * (1 - mu) / net.L * rH

            if solver == "newton":
                suffix = "-newton"

                def run_min_net():
                    return _newton_min(lambda a, full: net.derivatives(a) if full else net.value(a), a_sf,
                                       max_iter=50, rtol=1e-12)[0]

                def run_eq(a0):
                    return _sqp_eq(Md, a_sf, nl_all, nl_res, cscale, a0, max_iter=min(max_iter, 100))

                def run_o1(a0):
                    return _newton_min(o1, a0, max_iter=max_iter)

                def run_s16(a0):
                    return _newton_min(s16, a0, max_iter=max_iter)
            else:
                # IPOPT (casadi nlpsol) on numpy oracles with exact derivatives: value / gradient / Jacobian and the
                # exact Hessian of the Lagrangian are supplied as casadi Functions (``grad_f``, ``jac_g``,
                # ``hess_lag``), so casadi builds no AD graph over the L facets; one nlpsol per formulation,
                # reused for every start.
                suffix = "-ipopt"
                ncon = len(cscale)
                pat = _hessian_pattern(Md, net if area is not None else None, curvature)

                H_eq = 2.0 * Md  # the objectives' Hessians are constant: built once

                def obj_eq(a, order):
                    dd = a - a_sf
                    Mdd = Md @ dd
                    f = float(dd @ Mdd)
                    return (f,) if order == 0 else (f, 2.0 * Mdd) if order == 1 else (f, 2.0 * Mdd, H_eq)

                def cons_nl(a, order):
                    if order == 0:
                        return (nl_res(a),)
                    if order == 1:
                        return nl_res(a), nl_jac(a)
                    return nl_all(a)

                # O1 lifted: x = (α, r) with r = f(α) − targets as equality constraints, so the objective
                # μ²|M α − b|² + (1−μ)²|r|² is separable and its Hessian sparse (M_n² plus a diagonal); on α alone
                # the (1−μ)² JᵀJ term makes it dense (a 1389-unknown hole: 178 s against 8 s for Newton)
                n_l = n + ncon
                H_o1 = np.zeros((n_l, n_l))
                H_o1[:n, :n] = 2 * mu**2 * M2
                H_o1[np.arange(n, n_l), np.arange(n, n_l)] = 2 * (1 - mu) ** 2

                def obj_o1(x, order):
                    a, r = x[:n], x[n:]
                    lin = Md @ a - b
                    f = mu**2 * float(lin @ lin) + (1 - mu) ** 2 * float(r @ r)
                    if order == 0:
                        return (f,)
                    g = np.r_[2 * mu**2 * (Md @ lin), 2 * (1 - mu) ** 2 * r]
                    return (f, g) if order == 1 else (f, g, H_o1)

                def cons_o1(x, order):
                    a, r = x[:n], x[n:]
                    if order == 0:
                        return (nl_res(a) - r,)
                    if order == 1:
                        c, J = nl_res(a) - r, nl_jac(a)
                    else:
                        c, J, Hc = nl_all(a)
                        c = c - r
                    J = np.hstack([J, -np.eye(ncon)])
                    if order == 1:
                        return c, J
                    Hl = np.zeros((ncon, n_l, n_l))
                    Hl[:, :n, :n] = Hc
                    return c, J, Hl

                def o1_pattern():
                    r_, c_ = _hessian_pattern(M2, net if area is not None else None, curvature)
                    extra = np.arange(n, n_l)
                    return np.r_[r_, extra], np.r_[c_, extra]

                def obj_s16(a, order):  # the gradient costs as much as the Hessian (both from net.sys16)
                    return (s16(a, False),) if order == 0 else s16(a, True)

                def obj_net(a, order):
                    if order == 0:
                        return (net.value(a),)
                    if order == 1:
                        return net.value(a), net.gradient(a)
                    return net.derivatives(a)

                nlps = {}

                def ipopt(key, a0):
                    if key not in nlps:
                        nlps[key] = {"eq": lambda: _IpoptNLP(n, obj_eq, cons_nl, ncon, pat, max_iter=max_iter),
                                     "o1": lambda: _IpoptNLP(n_l, obj_o1, cons_o1, ncon, o1_pattern(),
                                                             max_iter=max_iter),
                                     "s16": lambda: _IpoptNLP(n, obj_s16, None, 0, _hessian_pattern(M2, net, ()),
                                                              max_iter=max_iter),
                                     "net": lambda: _IpoptNLP(n, obj_net, None, 0, pat, max_iter=50)}[key]()
                    return nlps[key].solve(a0)

                def run_min_net():
                    return ipopt("net", a_sf)[0]

                def run_eq(a0):
                    return ipopt("eq", a0)

                def run_o1(a0):
                    x, *rest = ipopt("o1", np.r_[a0, nl_res(a0)])
                    return (x[:n], *rest)

                def run_s16(a0):
                    return ipopt("s16", a0)

            if area is not None and area < net.value(a_sf):
                # the net area is convex in α (a sum of norms of affine maps): its minimum tells whether the target
                # is reachable at all (A^opt can lie below it)
                min_net[0] = net.value(run_min_net())
            for sname, a0 in starts:
                t0 = time.perf_counter()
                if area is not None and min_net[0] is not None and area < min_net[0]:
                    record("minJ2-eq" + suffix, sname, a0, f"target {area:.6g} below the smallest reachable net area "
                           f"{min_net[0]:.6g}", 0, False, t0)
                else:
                    record("minJ2-eq" + suffix, sname, *run_eq(a0), t0)
                # with an area target O1 runs from the C¹ start always (a converged minJ2-eq is not always the
                # better one: a face000 hole, E_r 43.9 against O1's 0.019), elsewhere only where minJ2-eq failed
                # (curvature alone: minJ2-eq meets the targets exactly; O1 by IPOPT ran 300 iterations on T²²)
                if (sname == "c1" and area is not None) or not cands[-1]["converged"] or not o1_only_as_fallback:
                    t0 = time.perf_counter()
                    record("O1" + suffix, sname, *run_o1(a0), t0)
                if d is not None and area is not None and not curvature and sname == "c1":
                    t0 = time.perf_counter()
                    record("sys16-O2" + suffix, sname, *run_s16(a0), t0)
    ok = [c for c in cands if c["converged"] and np.isfinite(c["E_r"])]
    if not ok:
        why = "; ".join(f"{c['formulation']} from {c['start']}: {c['status']}" for c in cands)
        raise RuntimeError(f"Powell-Sabin constrained fill did not converge ({why})")
    pref = ok
    if branch is not None and area is not None:
        pref = [c for c in ok if c["branch"] == branch] or ok
    best = min(pref, key=lambda c: c["E_r"])
    return ConstrainedSolution(alpha=best["alpha"], status=best["status"], iterations=best["iterations"],
                               E_r=best["E_r"], formulation=best["formulation"], start=best["start"],
                               branch=best["branch"], converged=True, mu=mu, min_net_area=min_net[0],
                               candidates=[{k: v for k, v in c.items() if k != "alpha"} for c in cands])


def _hessian_pattern(Md, net, curvature):
    """Structural pattern (rows, cols of the upper triangle, row <= col) of a Lagrangian Hessian: the nonzeros of
    the dense matrix ``Md`` (M_n for minJ2-eq, M_n² for sys16-O2), the 9×9 blocks of the macro triangles of the net
    (all facets of one macro triangle share its 9 DOFs) and the DOFs of each curvature constraint's piece (rank-5
    Hessian ``Uᵀ H₅ U``).  Exact up to DOFs that are structurally present but numerically zero."""
    n = Md.shape[0]
    mask = Md != 0
    if net is not None:
        cm = net._cm
        r = np.broadcast_to(cm[:, :, None], (len(cm), 9, 9)).ravel()
        c = np.broadcast_to(cm[:, None, :], (len(cm), 9, 9)).ravel()
        mask[r, c] = True
    for cc in curvature:
        j = np.nonzero(np.any(np.stack([cc.u[k][1:] for k in ("u_x", "u_y", "u_xx", "u_xy", "u_yy")]) != 0,
                              axis=0))[0]
        mask[np.ix_(j, j)] = True
    mask |= np.eye(n, dtype=bool)
    return np.nonzero(np.triu(mask | mask.T))


def _py_function(name, fn, sp_in, sp_out):
    """casadi Function evaluated by a Python callable ``fn(*numpy arrays) -> list of DM`` (a ``casadi.Callback``;
    the object is returned and must be kept alive while casadi uses it)."""
    import casadi as ca

    class _Fn(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.construct(name, {})

        def get_n_in(self):
            return len(sp_in)

        def get_n_out(self):
            return len(sp_out)

        def get_sparsity_in(self, i):
            return sp_in[i]

        def get_sparsity_out(self, i):
            return sp_out[i]

        def eval(self, arg):
            return fn(*[np.asarray(a.full()).reshape(-1) for a in arg])

    return _Fn()


_IPOPT_PRINT_LEVEL = 0  # IPOPT's own log (0 = silent); for debugging


class _IpoptNLP:
    """``min f(α) s.t. c(α) = 0`` by IPOPT (casadi ``nlpsol``) with exact first and second derivatives from numpy.

    ``fobj(α, order)`` returns ``(f,)``, ``(f, ∇f)`` or ``(f, ∇f, ∇²f dense)`` for order 0 / 1 / 2; ``cons(α, order)``
    (None without constraints) returns ``(c,)``, ``(c, J (m, n))`` or ``(c, J, H (m, n, n))``.  casadi only sees
    the four Functions ``f``/``g`` (the NLP), ``grad_f``, ``jac_g`` and ``hess_lag``
    (``σ ∇²f + Σ λ_i ∇²c_i``, upper triangle on ``pattern``), so it differentiates nothing itself.
    The last evaluation of each order is cached (IPOPT asks for f, ∇f, c, J and the Hessian at the same point).
    """

    def __init__(self, n, fobj, cons, m, pattern, *, max_iter, tol=1e-10):
        import casadi as ca
        self.n, self.m = n, m
        Hsp = ca.Sparsity.triplet(n, n, [int(v) for v in pattern[0]], [int(v) for v in pattern[1]])
        hr, hc = Hsp.get_triplet()  # casadi's (column-major) order of the nonzeros
        self._hr, self._hc = np.asarray(hr, dtype=np.int64), np.asarray(hc, dtype=np.int64)
        cache = {}

        def ev(which, fn, a, order):
            # cache: per function and order, the last point; an oracle may return more than asked (e.g. the
            # Hessian with the gradient when they cost the same), a higher order at the same point serves lower ones
            for o in range(order, 3):
                hit = cache.get((which, o))
                if hit is not None and np.array_equal(hit[0], a):
                    return hit[1]
            out = fn(a, order)
            cache[(which, len(out) - 1)] = (a.copy(), out)
            return out

        dn, d0, d1 = ca.Sparsity.dense(n, 1), ca.Sparsity.dense(0, 1), ca.Sparsity.dense(1, 1)
        dm = ca.Sparsity.dense(m, 1)

        def f_(a, p):
            return [ca.DM(ev("f", fobj, a, 0)[0])]

        def g_(a, p):
            return [ca.DM(ev("c", cons, a, 0)[0]) if m else ca.DM(0, 1)]

        def grad_f(a, p):
            out = ev("f", fobj, a, 1)
            return [ca.DM(out[0]), ca.DM(out[1])]

        def jac_g(a, p):
            if not m:
                return [ca.DM(0, 1), ca.DM(0, n)]
            out = ev("c", cons, a, 1)
            return [ca.DM(out[0]), ca.DM(np.asarray(out[1]).reshape(m, n))]

        def hess(a, p, lam_f, lam_g):
            H = float(lam_f[0]) * ev("f", fobj, a, 2)[2] if lam_f[0] != 0 else np.zeros((n, n))
            if m:
                H = H + np.einsum("i,ijk->jk", lam_g, ev("c", cons, a, 2)[2])
            return [ca.DM(Hsp, H[self._hr, self._hc])]

        self._fns = [_py_function("nlp_f_np", f_, [dn, d0], [d1]),
                     _py_function("nlp_g_np", g_, [dn, d0], [dm]),
                     _py_function("grad_f_np", grad_f, [dn, d0], [d1, dn]),
                     _py_function("jac_g_np", jac_g, [dn, d0], [dm, ca.Sparsity.dense(m, n)]),
                     _py_function("hess_lag_np", hess, [dn, d0, d1, dm], [Hsp])]
        x = ca.MX.sym("a", n)
        nlp = {"x": x, "f": self._fns[0](x, ca.MX(0, 1)), "g": self._fns[1](x, ca.MX(0, 1))}
        # tol 1e-10 on the NLP error; "acceptable" (1e-5, constraint violation ≤ 1e-9 and objective change ≤ 1e-12
        # relative, on 2 consecutive iterations: a stationary objective at a feasible point) ends the solves whose
        # gradient has a rounding floor above 1e-10 (sys16-O2 on pipeline holes: 6e-9, where IPOPT otherwise
        # backtracks 15 more iterations; above 1e-7 on a 1389-unknown hole, where it ran its 300 iterations at the
        # solution Newton reaches in 3)
        opts = {"ipopt.print_level": _IPOPT_PRINT_LEVEL, "print_time": 0, "ipopt.sb": "yes",
                "ipopt.max_iter": int(max_iter), "ipopt.tol": tol, "ipopt.acceptable_tol": 1e-5,
                "ipopt.acceptable_iter": 2, "ipopt.acceptable_obj_change_tol": 1e-12,
                "ipopt.acceptable_constr_viol_tol": 1e-9, "no_nlp_grad": True, "calc_lam_p": False,
                "grad_f": self._fns[2], "jac_g": self._fns[3], "hess_lag": self._fns[4]}
        self.solver = ca.nlpsol("ps_ipopt", "ipopt", nlp, opts)

    def solve(self, a0):
        """Returns (α, IPOPT return status, iterations, converged)."""
        args = {"x0": np.asarray(a0, dtype=float)}
        if self.m:
            args.update(lbg=np.zeros(self.m), ubg=np.zeros(self.m))
        r = self.solver(**args)
        st = self.solver.stats()
        status = st.get("return_status", "?")
        return np.asarray(r["x"]).reshape(-1), status, int(st.get("iter_count", -1)), status in IPOPT_OK


def _bisect_area(net, a0, delta, A):
    """Smallest t > 0 with net area of a0 + t delta = A (None if not bracketed).  The net area is convex in t and
    below A at t = 0, so there is one such t; it is bracketed by doubling and found by Brent's method."""
    from scipy.optimize import brentq
    f = lambda t: net.value(a0 + t * delta) - A  # noqa: E731
    if f(0.0) >= 0:
        return None
    lo, hi = 0.0, 1e-3
    while f(hi) < 0:
        lo, hi = hi, 2 * hi
        if hi > 1e8:
            return None
    return float(brentq(f, lo, hi, xtol=1e-14 * hi, rtol=1e-14, maxiter=200))
