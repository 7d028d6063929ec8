"""Powell-Sabin C¹ quadratic splines on Δ¹ triangulations (the space S₂¹(D, T₆)).

Maths: ``/work/shared/design/powell-sabin.md`` (sections a-d).  Summary of the conventions used here:

* **Mesh Tᵐ** of the rectangle ``D = [x0, x1] × [y0, y1]``: ``mx × my`` squares of size ``hx × hy``, each cut by its
  *anti-diagonal* (the lines of the mesh are ``x = const``, ``y = const``, ``x/hx + y/hy = const``).
  Knot ``k = i (my + 1) + j`` sits at ``(x0 + i hx, y0 + j hy)``.  Square ``(i, j)`` gives the macro triangles
  ``2 (i my + j)``  = ``L_ij = [v_ij, v_{i+1,j}, v_{i,j+1}]`` and ``2 (i my + j) + 1`` = ``U_ij = [v_{i+1,j+1}, v_{i,j+1},
  v_{i+1,j}]``, both counter-clockwise.
* **PS-6 split** of a macro triangle ``T = [V1, V2, V3]``: interior point ``Ω_T`` (default: the incenter) and one split
  point ``R_e = (1 - λ) V_i + λ V_j`` on each edge ``e = (i, j)`` ∈ {12, 23, 31} (default: where the segment
  ``Ω_T Ω_T'`` crosses the edge, the edge midpoint on ∂D).  Both are injectable (``interior_point=``,
  ``edge_lambda=``) so that tests can break the C¹ property on purpose.
* **Micro-triangles** of ``T``, numbered ``2e`` = ``(V_i, R_e, Ω)`` and ``2e + 1`` = ``(R_e, V_j, Ω)``.
* **DOFs**: global DOF ``3k + d``, ``d = 0`` value, ``1`` ∂x, ``2`` ∂y at knot ``k``.  Local DOFs of a macro triangle:
  ``(f1, ∂x f1, ∂y f1, f2, …, ∂y f3)`` (9 of them).  ``G[T, t]`` (6 × 9) maps them to the six Bézier ordinates of
  micro-triangle ``t`` in the order (200, 110, 101, 020, 011, 002).
* **Which piece on an edge**: a point on a square boundary belongs to the square to its upper right (the last square
  on ``x = x1`` / ``y = y1``); on the anti-diagonal to ``L_ij``; on a micro edge to the lowest-numbered micro-triangle
  containing it (ties within ``1e-12`` in barycentric coordinates).  Values and gradients are continuous, the Hessian is
  not: use :meth:`PSSpace.pieces_at` and ``piece=`` to evaluate every piece meeting a point.

Everything is vectorised over points and triangles; global matrices are ``scipy.sparse`` CSR.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["PSSpace", "PSSpline", "triangle_rule", "integrate_over_triangles", "mean_curvature_from_derivs"]

# ordinate order (200, 110, 101, 020, 011, 002) as barycentric index pairs
_PAIRS = np.array([(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)])
_EDGES = ((0, 1), (1, 2), (2, 0))
_MULTI = np.array([(2, 0, 0), (1, 1, 0), (1, 0, 1), (0, 2, 0), (0, 1, 1), (0, 0, 2)])


def triangle_rule(order):
    """Collapsed (Duffy) Gauss-Legendre rule on a triangle.

    Parameters
    ----------
    order : int
        Gauss-Legendre points per direction (``order²`` points; exact for polynomials of degree ``2 order - 2``).

    Returns
    -------
    bary : ndarray, shape (order², 3)
        Barycentric coordinates of the nodes.
    weights : ndarray, shape (order²,)
        Weights summing to 1 (multiply by the triangle's area).
    """
    order = int(order)
    if order < 1:
        raise ValueError(f"triangle_rule: order must be >= 1, got {order}")
    g, w = np.polynomial.legendre.leggauss(order)
    g = 0.5 * (g + 1.0)
    w = 0.5 * w
    s, t = np.meshgrid(g, g, indexing="ij")
    ws, wt = np.meshgrid(w, w, indexing="ij")
    s, t = s.ravel(), t.ravel()
    bary = np.stack([1.0 - s, s * (1.0 - t), s * t], axis=1)
    return bary, 2.0 * (ws * wt).ravel() * s


def integrate_over_triangles(func, tri, *, order=12):
    """Integrate ``func`` over a union of triangles with the collapsed Gauss rule.

    Parameters
    ----------
    func : callable
        ``func(xy (K, 2)) -> (K,)``.
    tri : array_like, shape (T, 3, 2)
    order : int, optional

    Returns
    -------
    float
    """
    tri = np.asarray(tri, dtype=float)
    bary, w = triangle_rule(order)
    pts = np.einsum("qa,tad->tqd", bary, tri).reshape(-1, 2)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    vals = np.asarray(func(pts), dtype=float).reshape(len(tri), -1)
    return float(np.sum(area[:, None] * w[None, :] * vals))


def mean_curvature_from_derivs(grad, hess):
    """Mean curvature of a graph ``z = s(x, y)`` (convention of the paper: positive for a convex-up graph).

    Parameters
    ----------
    grad : ndarray, shape (K, 2)
    hess : ndarray, shape (K, 2, 2)

    Returns
    -------
    ndarray, shape (K,)
    """
    sx, sy = grad[:, 0], grad[:, 1]
    sxx, sxy, syy = hess[:, 0, 0], hess[:, 0, 1], hess[:, 1, 1]
    num = sxx * (1 + sy**2) - 2 * sx * sy * sxy + syy * (1 + sx**2)
    return num / (2.0 * (1 + sx**2 + sy**2) ** 1.5)


def _bernstein_rows(tau, gtau):
    """Value (K,6), gradient (K,2,6) rows of the quadratic Bernstein basis at barycentrics tau (K,3).

    gtau : (K, 3, 2) barycentric gradients of the micro-triangle holding each point.
    """
    i, j = _PAIRS[:, 0], _PAIRS[:, 1]
    mult = np.where(i == j, 1.0, 2.0)
    val = mult * tau[:, i] * tau[:, j]
    grad = mult[None, :, None] * (tau[:, i, None] * gtau[:, j, :] + tau[:, j, None] * gtau[:, i, :])  # (K,6,2)
    return val, np.swapaxes(grad, 1, 2)


def _hess_rows(gtau):
    """Rows (…, 3, 6) mapping ordinates to (p_xx, p_xy, p_yy); gtau (…, 3, 2)."""
    i, j = _PAIRS[:, 0], _PAIRS[:, 1]
    gi, gj = gtau[..., i, :], gtau[..., j, :]  # (…,6,2)
    same = (i == j)
    # 2 * sum over ordered pairs: i == j -> 2 gi gi^T; i != j -> 2 (gi gj^T + gj gi^T)
    xx = np.where(same, 2 * gi[..., 0] * gi[..., 0], 2 * (2 * gi[..., 0] * gj[..., 0]))
    yy = np.where(same, 2 * gi[..., 1] * gi[..., 1], 2 * (2 * gi[..., 1] * gj[..., 1]))
    xy = np.where(same, 2 * gi[..., 0] * gi[..., 1], 2 * (gi[..., 0] * gj[..., 1] + gj[..., 0] * gi[..., 1]))
    return np.stack([xx, xy, yy], axis=-2)


class PSSpace:
    """The Powell-Sabin spline space S₂¹(D, T₆) on a Δ¹ (anti-diagonal) triangulation of a rectangle.

    Parameters
    ----------
    m : int or (int, int)
        Squares per direction (``mx = my = m``) or ``(mx, my)``.  ``h = (x1 - x0) / mx``.
    domain : (float, float, float, float), optional
        ``(x0, x1, y0, y1)``.
    interior_point : "incenter" | "centroid" | array_like, optional
        Split point Ω_T: a rule, or barycentric coordinates, shape (3,) for every triangle or (T, 3) per triangle.
    edge_lambda : None | float | array_like, optional
        Edge split parameters.  ``None`` (default): the crossing of ``Ω_T Ω_T'`` on interior edges and the midpoint on
        ∂D (the paper's rule).  Otherwise one value for all edges or an array (E,), measured from ``edges[:, 0]`` to
        ``edges[:, 1]``.  Any value other than the crossing breaks C¹ across that edge (kept for tests).

    Attributes
    ----------
    knots : ndarray (N, 2); triangles : ndarray (T, 3) knot indices; tri_vertices : (T, 3, 2);
    tri_dofs : (T, 9) global DOFs; omega : (T, 2); beta : (T, 3); edges : (E, 2) (sorted knot pairs);
    edge_triangles : (E, 2) (−1 on ∂D); edge_lambda : (E,); tri_lambda : (T, 3) local λ of edges 12, 23, 31;
    split_points : (T, 3, 2); micro_vertices : (T, 6, 3, 2); micro_area : (T, 6); micro_gtau : (T, 6, 3, 2)
    barycentric gradients; G : (T, 6, 6, 9) ordinates of each micro-triangle from the 9 local DOFs;
    hess_rows : (T, 6, 3, 6).

    Treat an instance as immutable: element matrices are cached on it.
    """

    def __init__(self, m, *, domain=(0.0, 1.0, 0.0, 1.0), interior_point="incenter", edge_lambda=None):
        mm = np.atleast_1d(np.asarray(m))
        if mm.size == 1:
            mm = np.repeat(mm, 2)
        if mm.size != 2 or not np.all(mm == np.round(mm)) or np.any(mm < 1):
            raise ValueError(f"PSSpace: m must be a positive integer or a pair of them, got {m!r}")
        self.mx, self.my = int(mm[0]), int(mm[1])
        dom = np.asarray(domain, dtype=float).reshape(-1)
        if dom.size != 4 or not np.all(np.isfinite(dom)) or not (dom[1] > dom[0] and dom[3] > dom[2]):
            raise ValueError(f"PSSpace: domain must be finite (x0, x1, y0, y1) with x0 < x1 and y0 < y1, got {domain!r}")
        self.domain = tuple(float(v) for v in dom)
        x0, x1, y0, y1 = self.domain
        self.hx, self.hy = (x1 - x0) / self.mx, (y1 - y0) / self.my
        mx, my = self.mx, self.my

        ii, jj = np.meshgrid(np.arange(mx + 1), np.arange(my + 1), indexing="ij")
        self.knots = np.stack([x0 + ii.ravel() * self.hx, y0 + jj.ravel() * self.hy], axis=1)
        self.n_knots = len(self.knots)
        self.n_dofs = 3 * self.n_knots

        def k(i, j):
            return i * (my + 1) + j

        si, sj = np.meshgrid(np.arange(mx), np.arange(my), indexing="ij")
        si, sj = si.ravel(), sj.ravel()
        L = np.stack([k(si, sj), k(si + 1, sj), k(si, sj + 1)], axis=1)
        U = np.stack([k(si + 1, sj + 1), k(si, sj + 1), k(si + 1, sj)], axis=1)
        self.triangles = np.stack([L, U], axis=1).reshape(-1, 3)
        self.n_triangles = len(self.triangles)
        V = self.knots[self.triangles]  # (T,3,2)
        self.tri_vertices = V
        self.tri_dofs = (3 * self.triangles[:, :, None] + np.arange(3)).reshape(-1, 9)

        # ---- edges and adjacency
        loc = np.array(_EDGES)
        pairs = self.triangles[:, loc]  # (T,3,2)
        spairs = np.sort(pairs, axis=2).reshape(-1, 2)
        self.edges, inv = np.unique(spairs, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        self.tri_edges = inv.reshape(-1, 3)
        self.tri_edge_flip = (pairs[:, :, 0] > pairs[:, :, 1])  # local direction opposite to global
        E = len(self.edges)
        et = -np.ones((E, 2), dtype=np.int64)
        tid = np.repeat(np.arange(self.n_triangles), 3)
        order = np.argsort(inv, kind="stable")
        inv_s, tid_s = inv[order], tid[order]
        first = np.r_[True, inv_s[1:] != inv_s[:-1]]
        et[inv_s[first], 0] = tid_s[first]
        et[inv_s[~first], 1] = tid_s[~first]
        self.edge_triangles = et

        # ---- interior points
        if isinstance(interior_point, str):
            if interior_point == "incenter":
                a = np.linalg.norm(V[:, [1, 2, 0]] - V[:, [2, 0, 1]], axis=2)  # side opposite each vertex
                beta = a / a.sum(axis=1, keepdims=True)
            elif interior_point == "centroid":
                beta = np.full((self.n_triangles, 3), 1.0 / 3.0)
            else:
                raise ValueError(f"PSSpace: interior_point must be 'incenter', 'centroid' or barycentrics, "
                                 f"got {interior_point!r}")
        else:
            beta = np.broadcast_to(np.asarray(interior_point, dtype=float), (self.n_triangles, 3)).copy()
            if np.any(beta <= 0) or not np.allclose(beta.sum(axis=1), 1.0):
                raise ValueError("PSSpace: interior_point barycentrics must be > 0 and sum to 1")
        self.beta = beta
        self.omega = np.einsum("ta,tad->td", beta, V)

        # ---- edge split parameters (global orientation edges[:,0] -> edges[:,1])
        P, Q = self.knots[self.edges[:, 0]], self.knots[self.edges[:, 1]]
        if edge_lambda is None:
            lam = np.full(E, 0.5)
            inner = et[:, 1] >= 0
            o1, o2 = self.omega[et[inner, 0]], self.omega[et[inner, 1]]
            d = Q[inner] - P[inner]
            # solve P + lam d = o1 + s (o2 - o1)
            A = np.stack([d, o1 - o2], axis=2)  # (Ei,2,2)
            sol = np.linalg.solve(A, (o1 - P[inner])[..., None])[..., 0]
            lam[inner] = sol[:, 0]
        else:
            lam = np.broadcast_to(np.asarray(edge_lambda, dtype=float), (E,)).copy()
        if np.any(~np.isfinite(lam)) or np.any(lam <= 0) or np.any(lam >= 1):
            raise ValueError("PSSpace: edge split parameters must lie strictly inside (0, 1)")
        self.edge_lambda = lam
        self.tri_lambda = np.where(self.tri_edge_flip, 1.0 - lam[self.tri_edges], lam[self.tri_edges])
        Vi, Vj = V[:, loc[:, 0]], V[:, loc[:, 1]]  # (T,3,2)
        self.split_points = (1 - self.tri_lambda)[..., None] * Vi + self.tri_lambda[..., None] * Vj

        self._build_element()

    # ------------------------------------------------------------------ element
    def _build_element(self):
        T = self.n_triangles
        V, Om, R, lam, beta = self.tri_vertices, self.omega, self.split_points, self.tri_lambda, self.beta
        C = np.zeros((T, 19, 9))

        def tangent(i, X):  # ordinate rows f_i + 1/2 g_i.(X - V_i), X (T,2)
            row = np.zeros((T, 9))
            row[:, 3 * i] = 1.0
            row[:, 3 * i + 1:3 * i + 3] = 0.5 * (X - V[:, i])
            return row

        for i in range(3):
            C[:, i, 3 * i] = 1.0  # V_i
            C[:, 3 + i] = tangent(i, Om)  # (V_i + Ω)/2
        for e, (i, j) in enumerate(_EDGES):
            Re, le = R[:, e], lam[:, e][:, None]
            C[:, 6 + e] = tangent(i, Re)  # (V_i + R)/2
            C[:, 9 + e] = tangent(j, Re)  # (V_j + R)/2
            C[:, 12 + e] = (1 - le) * C[:, 6 + e] + le * C[:, 9 + e]  # R
            C[:, 15 + e] = (1 - le) * C[:, 3 + i] + le * C[:, 3 + j]  # (R + Ω)/2
        C[:, 18] = np.einsum("ta,tak->tk", beta, C[:, 3:6])  # Ω
        self.C19 = C

        sel = np.zeros((6, 6), dtype=np.int64)
        mv = np.zeros((T, 6, 3, 2))
        for e, (i, j) in enumerate(_EDGES):
            sel[2 * e] = [i, 6 + e, 3 + i, 12 + e, 15 + e, 18]
            sel[2 * e + 1] = [12 + e, 9 + e, 15 + e, j, 3 + j, 18]
            mv[:, 2 * e] = np.stack([V[:, i], R[:, e], Om], axis=1)
            mv[:, 2 * e + 1] = np.stack([R[:, e], V[:, j], Om], axis=1)
        self.G = C[:, sel]  # (T,6,6,9)
        self.micro_vertices = mv
        # barycentric maps: tau = Minv @ (x, y, 1)
        Mx = np.concatenate([np.swapaxes(mv, 2, 3), np.ones((T, 6, 1, 3))], axis=2)  # (T,6,3,3) columns = vertices
        self.micro_map = np.linalg.inv(Mx)  # (T,6,3,3): tau = inv @ [x,y,1]
        self.micro_gtau = self.micro_map[..., :, :2]  # (T,6,3,2)
        self.micro_area = 0.5 * np.abs(np.linalg.det(Mx))
        self.hess_rows = _hess_rows(self.micro_gtau)  # (T,6,3,6)

    # ------------------------------------------------------------------ location
    def locate(self, xy, *, tol=1e-9):
        """Macro triangle, micro-triangle and barycentrics of each point (rules in the module docstring).

        Parameters
        ----------
        xy : array_like, shape (K, 2)
        tol : float, optional
            Relative tolerance for points just outside D (they are clamped onto the boundary pieces).

        Returns
        -------
        tri : ndarray (K,) int; micro : ndarray (K,) int; tau : ndarray (K, 3)
        """
        xy = np.asarray(xy, dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ValueError(f"xy must have shape (K, 2), got {xy.shape}")
        if not np.all(np.isfinite(xy)):
            raise ValueError("xy must be finite")
        x0, x1, y0, y1 = self.domain
        ex, ey = tol * (x1 - x0), tol * (y1 - y0)
        out = (xy[:, 0] < x0 - ex) | (xy[:, 0] > x1 + ex) | (xy[:, 1] < y0 - ey) | (xy[:, 1] > y1 + ey)
        if np.any(out):
            raise ValueError(f"{int(out.sum())} point(s) lie outside the domain {self.domain}")
        u = (xy[:, 0] - x0) / self.hx
        v = (xy[:, 1] - y0) / self.hy
        i = np.clip(np.floor(u).astype(np.int64), 0, self.mx - 1)
        j = np.clip(np.floor(v).astype(np.int64), 0, self.my - 1)
        up = (u - i) + (v - j) > 1.0
        tri = 2 * (i * self.my + j) + up
        X = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        taus = np.einsum("kmab,kb->kma", self.micro_map[tri], X)  # (K,6,3)
        mins = taus.min(axis=2)
        best = mins.max(axis=1, keepdims=True)
        micro = np.argmax(mins >= best - 1e-12, axis=1)
        tau = taus[np.arange(len(xy)), micro]
        return tri, micro, tau

    def pieces_at(self, point, *, tol=1e-12):
        """All (macro, micro) pieces whose closed micro-triangle contains ``point`` (2,).

        Returns
        -------
        list of (int, int)
        """
        p = np.asarray(point, dtype=float).reshape(2)
        X = np.r_[p, 1.0]
        taus = np.einsum("tmab,b->tma", self.micro_map, X)
        t, mi = np.nonzero(taus.min(axis=2) >= -tol)
        return list(zip(t.tolist(), mi.tolist()))

    def _rows(self, xy, piece=None, deriv=2):
        """Local rows (K,9) for value, (K,2,9) gradient, (K,3,9) Hessian (xx,xy,yy) and DOFs (K,9)."""
        if piece is None:
            tri, micro, tau = self.locate(xy)
        else:
            tri, micro = (np.broadcast_to(np.asarray(a, dtype=np.int64), (len(xy),)) for a in piece)
            X = np.concatenate([np.asarray(xy, dtype=float), np.ones((len(xy), 1))], axis=1)
            tau = np.einsum("kab,kb->ka", self.micro_map[tri, micro], X)
        G = self.G[tri, micro]  # (K,6,9)
        gt = self.micro_gtau[tri, micro]
        val, grad = _bernstein_rows(tau, gt)
        out = {"value": np.einsum("ko,kod->kd", val, G)}
        if deriv >= 1:
            out["grad"] = np.einsum("kco,kod->kcd", grad, G)
        if deriv >= 2:
            out["hess"] = np.einsum("kco,kod->kcd", self.hess_rows[tri, micro], G)
        return out, self.tri_dofs[tri], tri

    # ------------------------------------------------------------------ matrices
    def collocation_matrix(self, xy, *, deriv="value"):
        """Sparse Φ with ``Φ[i, 3k+d] = w_{k,d}(p_i)`` (at most 9 non-zeros per row).

        Parameters
        ----------
        xy : array_like, shape (K, 2)
        deriv : "value" | "dx" | "dy"

        Returns
        -------
        scipy.sparse.csr_matrix, shape (K, n_dofs)
        """
        rows, dofs, _ = self._rows(xy, deriv=0 if deriv == "value" else 1)
        if deriv == "value":
            r = rows["value"]
        elif deriv in ("dx", "dy"):
            r = rows["grad"][:, 0 if deriv == "dx" else 1]
        else:
            raise ValueError(f"collocation_matrix: deriv must be 'value', 'dx' or 'dy', got {deriv!r}")
        K = len(r)
        return sp.csr_matrix((r.ravel(), (np.repeat(np.arange(K), 9), dofs.ravel())), shape=(K, self.n_dofs))

    def micro_matrices(self, kind, *, weights=(1.0, 1.0, 1.0)):
        """Exact 6 × 6 matrices on each micro-triangle, in the Bernstein ordinates.

        Parameters
        ----------
        kind : "mass" | "grad" | "hess" | "laplace"
            ``∫ u v``, ``∫ ∇u·∇v`` (|·|₁), ``∫ w_xx u_xx v_xx + w_xy u_xy v_xy + w_yy u_yy v_yy`` (|·|₂; the paper's
            literal sum over |β| = 2 is ``weights = (1, 1, 1)``, the rotation-invariant form ``(1, 2, 1)``),
            ``∫ Δu Δv``.

        Returns
        -------
        ndarray, shape (T, 6, 6, 6)
        """
        A = self.micro_area
        if kind == "mass":
            al = _MULTI[:, None, :] + _MULTI[None, :, :]
            from math import comb
            num = np.array([[np.prod([comb(int(al[a, b, c]), int(_MULTI[a, c])) for c in range(3)])
                             for b in range(6)] for a in range(6)], dtype=float)
            base = num / (comb(4, 2) * comb(6, 2))
            return A[..., None, None] * base
        if kind == "grad":
            mids = np.array([(0.5, 0.5, 0.0), (0.0, 0.5, 0.5), (0.5, 0.0, 0.5)])
            out = 0.0
            gt = self.micro_gtau.reshape(-1, 3, 2)
            for mq in mids:
                tau = np.broadcast_to(mq, (len(gt), 3))
                _, gr = _bernstein_rows(tau, gt)  # (n,2,6)
                out = out + np.einsum("nco,ncp->nop", gr, gr)
            return (A.reshape(-1)[:, None, None] / 3.0 * out).reshape(A.shape + (6, 6))
        if kind == "hess":
            w = np.asarray(weights, dtype=float).reshape(3)
            H = self.hess_rows
            return A[..., None, None] * np.einsum("tmco,c,tmcp->tmop", H, w, H)
        if kind == "laplace":
            lap = self.hess_rows[..., 0, :] + self.hess_rows[..., 2, :]
            return A[..., None, None] * lap[..., :, None] * lap[..., None, :]
        raise ValueError(f"micro_matrices: kind must be 'mass', 'grad', 'hess' or 'laplace', got {kind!r}")

    def element_matrices(self, kind, *, weights=(1.0, 1.0, 1.0)):
        """Exact 9 × 9 macro element matrices ``K_T = Σ_t G_tᵀ k_t G_t``, shape (T, 9, 9) (cached per kind)."""
        key = (kind, tuple(float(w) for w in np.asarray(weights, dtype=float).reshape(-1)))
        cache = self.__dict__.setdefault("_element_cache", {})
        if key not in cache:
            k = self.micro_matrices(kind, weights=weights)
            kg = k @ self.G  # (T,6,6,9)
            cache[key] = np.sum(np.swapaxes(self.G, 2, 3) @ kg, axis=1)
        return cache[key]

    def assemble(self, kind, triangles=None, *, weights=(1.0, 1.0, 1.0)):
        """Global sparse matrix ``Σ_{T ∈ triangles} K_T`` (CSR, n_dofs × n_dofs).

        Parameters
        ----------
        kind : see :meth:`micro_matrices`
        triangles : None | bool mask (T,) | int indices
        """
        idx = self._tri_index(triangles)
        Ke = self.element_matrices(kind, weights=weights)[idx]
        d = self.tri_dofs[idx]
        r = np.repeat(d, 9, axis=1).ravel()
        c = np.tile(d, (1, 9)).ravel()
        return sp.csr_matrix((Ke.ravel(), (r, c)), shape=(self.n_dofs, self.n_dofs))

    def _tri_index(self, triangles):
        if triangles is None:
            return np.arange(self.n_triangles)
        t = np.asarray(triangles)
        if t.dtype == bool:
            if t.shape != (self.n_triangles,):
                raise ValueError(f"triangle mask must have shape ({self.n_triangles},), got {t.shape}")
            return np.nonzero(t)[0]
        return t.astype(np.int64).ravel()

    # ------------------------------------------------------------------ splines
    def spline(self, coeffs):
        """The spline with global Hermite data ``coeffs`` (n_dofs,) or (N, 3) -> :class:`PSSpline`."""
        return PSSpline(self, coeffs)

    def hermite_coeffs(self, values, gradients):
        """Pack knot values (N,) and gradients (N, 2) into the coefficient vector (3N,)."""
        values = np.asarray(values, dtype=float).reshape(self.n_knots, 1)
        gradients = np.asarray(gradients, dtype=float).reshape(self.n_knots, 2)
        return np.concatenate([values, gradients], axis=1).ravel()

    def interpolant(self, f, grad):
        """Hermite interpolant of ``f(xy) -> (N,)`` with gradient ``grad(xy) -> (N, 2)`` -> :class:`PSSpline`."""
        return self.spline(self.hermite_coeffs(f(self.knots), grad(self.knots)))

    def ordinates(self, coeffs, triangles=None):
        """Bézier ordinates of every micro-triangle, shape (T', 6, 6): (macro, micro, ordinate)."""
        c = np.asarray(coeffs, dtype=float).reshape(-1)
        idx = self._tri_index(triangles)
        return np.einsum("tmod,td->tmo", self.G[idx], c[self.tri_dofs[idx]])

    def micro_gradients_at_vertices(self, coeffs, triangles=None):
        """Gradient of each micro polynomial at its three vertices, shape (T', 6, 3, 2) (it is linear)."""
        ords = self.ordinates(coeffs, triangles)
        idx = self._tri_index(triangles)
        gt = self.micro_gtau[idx]  # (T',6,3,2)
        # at vertex a (tau = e_a): grad = 2 sum_i b_i grad tau_i with b_i = c_{ia}
        cmat = np.zeros(ords.shape[:2] + (3, 3))
        for o, (i, j) in enumerate(_PAIRS):
            cmat[..., i, j] = ords[..., o]
            cmat[..., j, i] = ords[..., o]
        return 2.0 * np.einsum("tmai,tmid->tmad", cmat, gt)

    def energy(self, coeffs, kind, triangles=None, *, weights=(1.0, 1.0, 1.0)):
        """Exact energy summed element by element (no assembled-matrix cancellation).

        ``kind="grad"`` -> |v|₁², ``"hess"`` -> |v|₂² (with ``weights``), ``"laplace"`` -> ∫(Δv)², ``"mass"`` -> ∫v².
        """
        ords = self.ordinates(coeffs, triangles)
        idx = self._tri_index(triangles)
        A = self.micro_area[idx]
        if kind == "hess":
            w = np.asarray(weights, dtype=float).reshape(3)
            h = np.einsum("tmco,tmo->tmc", self.hess_rows[idx], ords)
            return float(np.sum(A[..., None] * w * h**2))
        if kind == "laplace":
            h = np.einsum("tmco,tmo->tmc", self.hess_rows[idx], ords)
            return float(np.sum(A * (h[..., 0] + h[..., 2]) ** 2))
        if kind == "grad":
            g = self.micro_gradients_at_vertices(coeffs, triangles)  # (T',6,3,2)
            s = np.einsum("tmad,tmbd->tmab", g, g)
            tot = s.sum(axis=(2, 3)) + np.einsum("tmaa->tm", s)
            return float(np.sum(A / 12.0 * tot))
        if kind == "mass":
            k = self.micro_matrices("mass")[idx]
            return float(np.einsum("tmo,tmop,tmp->", ords, k, ords))
        raise ValueError(f"energy: kind must be 'mass', 'grad', 'hess' or 'laplace', got {kind!r}")

    def graph_area(self, coeffs, triangles=None, *, order=12, subdiv=2):
        """Area of the graph ``∫ sqrt(1 + |∇s|²)`` over the given macro triangles.

        The gradient is linear on each micro-triangle, so the integrand is analytic there, but it is nearly a cone
        (|∇s|) where ∇s passes close to 0 with a large Hessian.  Each micro-triangle is cut into ``subdiv²``
        congruent pieces with a collapsed Gauss rule of ``order²`` nodes on each.  Measured against a
        57 600-node-per-micro-triangle reference, the defaults (576 nodes) reach ~1e-8 relative on random splines
        (Hessians of size 1/h², near-cone integrand) and 1e-13-1e-16 on the paper's C¹ fills.
        """
        g = self.micro_gradients_at_vertices(coeffs, triangles)  # (T',6,3,2)
        idx = self._tri_index(triangles)
        bary, w = _subdivided_rule(order, subdiv)
        # the gradient at the nodes by matrix products (einsum's loop was most of a large hole's area: 0.4 s)
        gx, gy = bary @ g[..., 0, None], bary @ g[..., 1, None]  # (T', 6, Q, 1) each
        integrand = np.sqrt(1.0 + gx[..., 0] ** 2 + gy[..., 0] ** 2)
        return float(np.sum(self.micro_area[idx] * (integrand @ w)))


def _subdivided_rule(order, subdiv):
    """Collapsed Gauss rule repeated on the subdiv² congruent sub-triangles of the reference triangle."""
    bary, w = triangle_rule(order)
    n = int(subdiv)
    if n < 1:
        raise ValueError(f"subdiv must be >= 1, got {subdiv}")
    subs = []
    for i in range(n):
        for j in range(n - i):
            a, b, c = np.array([i, j]), np.array([i + 1, j]), np.array([i, j + 1])
            subs.append((a, b, c))
            if i + j < n - 1:
                subs.append((np.array([i + 1, j + 1]), c, b))
    pts = []
    for a, b, c in subs:
        # sub-triangle vertices in (τ2, τ3) coordinates scaled by 1/n
        V = np.stack([a, b, c]) / n  # (3,2)
        t23 = bary @ V
        pts.append(np.c_[1.0 - t23.sum(axis=1), t23])
    return np.concatenate(pts), np.tile(w, len(subs)) / len(subs)


class PSSpline:
    """One spline of S₂¹(D, T₆), given by its Hermite data.

    Parameters
    ----------
    space : PSSpace
    coeffs : array_like, shape (n_dofs,) or (N, 3)
        ``coeffs[3k + d]``: value (d = 0), ∂x (1), ∂y (2) at knot k.
    """

    def __init__(self, space, coeffs):
        c = np.asarray(coeffs, dtype=float).reshape(-1)
        if c.size != space.n_dofs:
            raise ValueError(f"PSSpline: expected {space.n_dofs} coefficients, got {c.size}")
        self.space = space
        self.coeffs = c

    def _eval(self, xy, piece, deriv):
        xy = np.asarray(xy, dtype=float)
        rows, dofs, _ = self.space._rows(xy, piece=piece, deriv=deriv)
        cl = self.coeffs[dofs]
        return rows, cl

    def __call__(self, xy, *, piece=None):
        """Values, shape (K,). ``piece=(tri, micro)`` forces the polynomial piece (scalars or (K,) arrays)."""
        rows, cl = self._eval(xy, piece, 0)
        return np.einsum("kd,kd->k", rows["value"], cl)

    def gradient(self, xy, *, piece=None):
        """Gradients, shape (K, 2)."""
        rows, cl = self._eval(xy, piece, 1)
        return np.einsum("kcd,kd->kc", rows["grad"], cl)

    def hessian(self, xy, *, piece=None):
        """Hessians, shape (K, 2, 2) (constant on each micro-triangle; see the module docstring for edges)."""
        rows, cl = self._eval(xy, piece, 2)
        h = np.einsum("kcd,kd->kc", rows["hess"], cl)
        return np.stack([np.stack([h[:, 0], h[:, 1]], 1), np.stack([h[:, 1], h[:, 2]], 1)], 1)

    def mean_curvature(self, xy, *, piece=None):
        """Mean curvature of the graph, shape (K,)."""
        return mean_curvature_from_derivs(self.gradient(xy, piece=piece), self.hessian(xy, piece=piece))

    def mean_curvature_pieces(self, point):
        """Mean curvature of every piece meeting ``point`` -> dict {(tri, micro): K}."""
        p = np.asarray(point, dtype=float).reshape(1, 2)
        return {pc: float(self.mean_curvature(p, piece=pc)[0]) for pc in self.space.pieces_at(p[0])}

    @property
    def hermite_data(self):
        """(N, 3): value, ∂x, ∂y at every knot."""
        return self.coeffs.reshape(-1, 3)

    def ordinates(self, triangles=None):
        """Bézier ordinates, shape (T', 6, 6)."""
        return self.space.ordinates(self.coeffs, triangles)

    def area(self, triangles=None, *, order=12, subdiv=2):
        """Graph area over the given macro triangles (all by default); see :meth:`PSSpace.graph_area`."""
        return self.space.graph_area(self.coeffs, triangles, order=order, subdiv=subdiv)

    def energy(self, kind, triangles=None, *, weights=(1.0, 1.0, 1.0)):
        """See :meth:`PSSpace.energy`."""
        return self.space.energy(self.coeffs, kind, triangles, weights=weights)
