"""C¹ minimal-energy hole filling with Powell-Sabin quadratic splines (Custódio, Fortes, Sajo-Castelli, Sec. 2).

Two steps, both linear:

1. **Fit** ``s_f`` on ``D − H*``: minimise ``J₁(v) = Σ_i (v(p_i) − z_i)² + τ₁|v|²_{1,D−H*} + τ₂|v|²_{2,D−H*}`` over the
   DOFs at the knots of ``T_{D−H*}`` (every knot except the interior knots of ``H*``), using only the data points
   in ``D − H*``.
2. **Fill** ``σ`` on ``H*``: keep ``s_f``'s Hermite data ``φ(s_f)`` at the boundary knots of ``H*`` and minimise
   ``J₂(v) = λ₀|v|²_{1,H*} + |v|²_{2,H*}`` over the interior DOFs α: ``M_n α = b_n`` with ``M_n = K_II``,
   ``b_n = −K_IB φ(s_f)``, ``K = λ₀K₁(H*) + K₂(H*)``.

``s_f`` and ``σ`` are pieces of one spline of S₂¹(D, T₆), so the result is C¹ on D.  Later constraints (area,
mean curvature) work on α: :meth:`PSFill.spline_from_alpha`, :meth:`PSFill.ordinates_affine` and
:meth:`PSFill.derivative_maps` give everything as affine functions of α.

``H*`` is the union of the closed macro triangles that meet the closed hole, decided by the region's exact
``meets_triangles`` test.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .spline import PSSpace

__all__ = ["fit_powell_sabin", "fill_hole_ps", "PSFill", "hstar_topology"]


def _check_region(hole, name="hole"):
    for attr in ("contains", "quadrature", "meets_triangles"):
        if not callable(getattr(hole, attr, None)):
            raise ValueError(f"{name} must be a region with contains(), quadrature() and meets_triangles(); "
                             f"{type(hole).__name__} has no {attr}()")


def _check_tau_lambda(tau, lambda0):
    t = np.asarray(tau, dtype=float).reshape(-1)
    if t.size != 2 or not np.all(np.isfinite(t)) or np.any(t < 0):
        raise ValueError(f"tau must be two finite numbers >= 0 (tau1, tau2), got {tau!r}")
    lam = float(lambda0)
    if not np.isfinite(lam) or lam < 0:
        raise ValueError(f"lambda0 must be finite and >= 0, got {lambda0!r}")
    return (float(t[0]), float(t[1])), lam


def hstar_topology(space, hole):
    """H* and its knots for a hole region on a :class:`PSSpace`.

    Returns
    -------
    dict with ``mask`` (T,) bool (macro triangles of H*), ``boundary_knots`` (s,) and ``interior_knots`` (n/3,)
    knot indices (ascending), ``touches_boundary`` (bool: a vertex of H* lies on ∂D).
    """
    V = space.tri_vertices
    cand = np.ones(space.n_triangles, dtype=bool)
    bounds = getattr(hole, "bounds", None)
    if bounds is not None:  # cheap exact pre-filter: a triangle outside the bounding box cannot meet the hole
        bx0, bx1, by0, by1 = (float(b) for b in bounds)
        lo, hi = V.min(axis=1), V.max(axis=1)
        cand = (lo[:, 0] <= bx1) & (hi[:, 0] >= bx0) & (lo[:, 1] <= by1) & (hi[:, 1] >= by0)
    mask = np.zeros(space.n_triangles, dtype=bool)
    if cand.any():
        hit = np.asarray(hole.meets_triangles(V[cand]), dtype=bool).reshape(-1)
        if hit.shape != (int(cand.sum()),):
            raise ValueError("hole.meets_triangles must return one bool per triangle")
        mask[cand] = hit
    inside = np.zeros(space.n_knots, dtype=bool)
    outside = np.zeros(space.n_knots, dtype=bool)
    inside[space.triangles[mask].ravel()] = True
    outside[space.triangles[~mask].ravel()] = True
    x0, x1, y0, y1 = space.domain
    kx, ky = space.knots[:, 0], space.knots[:, 1]
    ex, ey = 1e-9 * space.hx, 1e-9 * space.hy
    on_bd = ((np.abs(kx - x0) < ex) | (np.abs(kx - x1) < ex) | (np.abs(ky - y0) < ey) | (np.abs(ky - y1) < ey))
    return {"mask": mask,
            "boundary_knots": np.nonzero(inside & outside)[0],
            "interior_knots": np.nonzero(inside & ~outside)[0],
            "touches_boundary": bool(np.any(inside & on_bd))}


class PSFill:
    """Result of :func:`fit_powell_sabin`: the C¹ spline ``s_f`` on D − H* joined to the minimal-energy ``σ`` on H*.

    Attributes
    ----------
    space : PSSpace
    spline : PSSpline
        The whole reconstruction ``f̃`` (``s_f`` outside H*, ``σ`` inside), one spline of S₂¹(D, T₆).
    fit : PSSpline
        ``s_f``: the J₁ fit; its DOFs at the interior knots of H* are 0 (it is only meaningful on D − H*).
    hstar : ndarray (T,) bool;  hole_triangles : ndarray (T*, 3, 2)
    boundary_knots, interior_knots : ndarray (s, 2), (n/3, 2) coordinates; boundary_knot_ids, interior_knot_ids.
    boundary_dofs : (3s,) and interior_dofs : (n,) global DOFs (value, ∂x, ∂y per knot, knots ascending).
    phi : (3s,) boundary Hermite data of s_f;  alpha : (n,) the minimiser of J₂.
    M_n : (n, n) sparse CSR, b_n : (n,)  -- the linear system (6).
    lambda0, tau, weights, n_data, n_data_used.
    """

    def __init__(self, space, fit_coeffs, topo, *, lambda0, tau, weights, n_data, n_data_used):
        self.space = space
        self.hstar = topo["mask"]
        self.boundary_knot_ids = topo["boundary_knots"]
        self.interior_knot_ids = topo["interior_knots"]
        self.lambda0, self.tau, self.weights = lambda0, tau, tuple(weights)
        self.n_data, self.n_data_used = n_data, n_data_used
        self.boundary_dofs = (3 * self.boundary_knot_ids[:, None] + np.arange(3)).ravel()
        self.interior_dofs = (3 * self.interior_knot_ids[:, None] + np.arange(3)).ravel()
        self.fit = space.spline(fit_coeffs)
        self.phi = fit_coeffs[self.boundary_dofs].copy()
        K = lambda0 * space.assemble("grad", self.hstar) + space.assemble("hess", self.hstar, weights=weights)
        K = K.tocsr()
        I, B = self.interior_dofs, self.boundary_dofs
        self.M_n = K[I][:, I].tocsc()
        self._K_IB = K[I][:, B]
        self.b_n = -(self._K_IB @ self.phi)
        if len(I):
            self._lu = spla.splu(self.M_n)
            alpha = self._lu.solve(self.b_n)
        else:
            self._lu = None
            alpha = np.zeros(0)
        if not np.all(np.isfinite(alpha)):
            raise FloatingPointError("fit_powell_sabin: the fill system M_n alpha = b_n gave non-finite values")
        self.alpha = alpha
        self.spline = self.spline_from_alpha(alpha)
        # constraint outcome (filled in by fit_powell_sabin when area / curvature are given)
        self.area_target = self.area_estimate = self.mu = self.mu_estimate = self.E_r = None
        self.solver_status, self.iterations, self.elevation = "linear", 0, None
        self.formulation, self.branch, self.candidates, self.curvature_info = "C1", None, [], []

    # ---------------------------------------------------------------- geometry of H*
    @property
    def hole_triangles(self):
        """Macro triangles of H*, shape (T*, 3, 2)."""
        return self.space.tri_vertices[self.hstar]

    @property
    def boundary_knots(self):
        """Boundary knots t_1..t_s of H*, shape (s, 2)."""
        return self.space.knots[self.boundary_knot_ids]

    @property
    def interior_knots(self):
        """Interior knots ξ_i of H*, shape (n/3, 2)."""
        return self.space.knots[self.interior_knot_ids]

    @property
    def n_unknowns(self):
        return len(self.interior_dofs)

    # ---------------------------------------------------------------- building splines
    def coeffs_from_alpha(self, alpha, *, phi=None):
        """Global coefficient vector with ``s_f`` outside H*, boundary data ``phi`` (default φ(s_f)), interior α."""
        alpha = np.asarray(alpha, dtype=float).reshape(-1)
        if alpha.size != self.n_unknowns:
            raise ValueError(f"alpha must have {self.n_unknowns} entries, got {alpha.size}")
        c = self.fit.coeffs.copy()
        if phi is not None:
            c[self.boundary_dofs] = np.asarray(phi, dtype=float).reshape(-1)
        c[self.interior_dofs] = alpha
        return c

    def spline_from_alpha(self, alpha, *, phi=None):
        """``σ = Σ φ_i w_i⁰ + Σ α_j w_j`` (joined to s_f outside H*) -> PSSpline."""
        return self.space.spline(self.coeffs_from_alpha(alpha, phi=phi))

    def minimal_alpha(self, phi=None):
        """Minimiser of J₂ for other boundary data: solve ``M_n α = −K_IB phi`` (default phi = φ(s_f))."""
        if phi is None:
            return self.alpha.copy()
        phi = np.asarray(phi, dtype=float).reshape(-1)
        if phi.size != len(self.boundary_dofs):
            raise ValueError(f"phi must have {len(self.boundary_dofs)} entries, got {phi.size}")
        if self._lu is None:
            return np.zeros(0)
        return self._lu.solve(-(self._K_IB @ phi))

    def spline_from_hermite(self, values, gradients):
        """Any spline of the space from knot values (N,) and gradients (N, 2) -> PSSpline."""
        return self.space.spline(self.space.hermite_coeffs(values, gradients))

    def alpha_from_function(self, f, grad):
        """α of the Hermite data of a function at the interior knots (the paper's initialisation α̂)."""
        X = self.interior_knots
        return np.concatenate([np.asarray(f(X), float).reshape(-1, 1), np.asarray(grad(X), float).reshape(-1, 2)],
                              axis=1).ravel()

    # ---------------------------------------------------------------- evaluation
    def __call__(self, xy, *, piece=None):
        """f̃(xy), shape (K,)."""
        return self.spline(np.asarray(xy, dtype=float), piece=piece)

    def gradient(self, xy, *, piece=None):
        """∇f̃, shape (K, 2)."""
        return self.spline.gradient(np.asarray(xy, dtype=float), piece=piece)

    def hessian(self, xy, *, piece=None):
        """Hessian of f̃, shape (K, 2, 2) (piecewise constant; see ``spline`` for the piece taken on an edge)."""
        return self.spline.hessian(np.asarray(xy, dtype=float), piece=piece)

    def mean_curvature(self, xy, *, piece=None):
        """Mean curvature of the graph of f̃, shape (K,)."""
        return self.spline.mean_curvature(np.asarray(xy, dtype=float), piece=piece)

    def area(self, alpha=None, *, order=12, subdiv=2):
        """Area of the graph of σ over H* (see :meth:`.spline.PSSpace.graph_area` for the quadrature)."""
        s = self.spline if alpha is None else self.spline_from_alpha(alpha)
        return s.area(self.hstar, order=order, subdiv=subdiv)

    def bending_energy(self, alpha=None):
        """``J₂(σ) = λ₀|σ|²_{1,H*} + |σ|²_{2,H*}``, exact (summed element by element)."""
        s = self.spline if alpha is None else self.spline_from_alpha(alpha)
        return self.lambda0 * s.energy("grad", self.hstar) + s.energy("hess", self.hstar, weights=self.weights)

    def net_area(self, k=None, alpha=None):
        """Area of the k-elevated control nets of σ over H* (f_{n+1}; default k = the constraint's elevation, or 7)."""
        from .constraints import NetArea
        k = getattr(self, "elevation", 7) if k is None else k
        net = getattr(self, "_net", None)
        if net is None or net.k != k:
            net = NetArea(self, k)
        return net.value(self.alpha if alpha is None else alpha)

    # ---------------------------------------------------------------- affine maps in α (for constraints)
    def ordinates_affine(self):
        """Bézier ordinates over H* as ``O0 + OA @ α``.

        Returns
        -------
        O0 : ndarray (T*, 6, 6)   ordinates with α = 0 (boundary data φ(s_f) only)
        OA : ndarray (T*, 6, 6, n)
        micro_vertices : ndarray (T*, 6, 3, 2)
        """
        idx = np.nonzero(self.hstar)[0]
        O0 = self.space.ordinates(self.coeffs_from_alpha(np.zeros(self.n_unknowns)), idx)
        col = -np.ones(self.space.n_dofs, dtype=np.int64)
        col[self.interior_dofs] = np.arange(self.n_unknowns)
        OA = np.zeros(O0.shape + (self.n_unknowns,))
        dofs = self.space.tri_dofs[idx]  # (T*,9)
        G = self.space.G[idx]  # (T*,6,6,9)
        for a in range(9):
            cj = col[dofs[:, a]]
            ok = cj >= 0
            OA[np.nonzero(ok)[0], :, :, cj[ok]] += G[ok, :, :, a]
        return O0, OA, self.space.micro_vertices[idx]

    def derivative_maps(self, xy, *, piece=None):
        """Value and derivatives of σ at points as affine maps of ``ᾱ = (1, α)`` (the paper's α₀ = 1).

        Returns
        -------
        dict with keys "u", "u_x", "u_y", "u_xx", "u_xy", "u_yy", each (K, n + 1): column 0 is the fixed part.
        """
        xy = np.asarray(xy, dtype=float)
        rows, dofs, _ = self.space._rows(xy, piece=piece, deriv=2)
        col = -np.ones(self.space.n_dofs, dtype=np.int64)
        col[self.interior_dofs] = np.arange(self.n_unknowns)
        c0 = self.coeffs_from_alpha(np.zeros(self.n_unknowns))
        cj = col[dofs]  # (K,9)
        K = len(xy)
        stacks = {"u": rows["value"], "u_x": rows["grad"][:, 0], "u_y": rows["grad"][:, 1],
                  "u_xx": rows["hess"][:, 0], "u_xy": rows["hess"][:, 1], "u_yy": rows["hess"][:, 2]}
        out = {}
        for name, r in stacks.items():
            U = np.zeros((K, self.n_unknowns + 1))
            U[:, 0] = np.einsum("kd,kd->k", r, c0[dofs])
            kk, aa = np.nonzero(cj >= 0)
            np.add.at(U, (kk, 1 + cj[kk, aa]), r[kk, aa])
            out[name] = U
        return out


def fit_powell_sabin(xy, z, hole, *, domain=(0.0, 1.0, 0.0, 1.0), m=9, tau=(1e-4, 1e-5), lambda0=10.0,
                     weights=(1.0, 1.0, 1.0), space=None, area=None, elevation=7, curvature=None, mu="auto",
                     solver="ipopt", branch=None, area_method="band-const", max_iter=300):
    """Fit ``s_f`` on D − H* and fill H* with the C¹ minimal-energy Powell-Sabin patch.

    Parameters
    ----------
    xy : array_like, shape (q, 2)
        Data sites inside the closed domain.  Points in H* are ignored (the paper's P ⊂ D − H*).
    z : array_like, shape (q,)
        Data values.
    hole : region
        Anything with ``contains``, ``quadrature`` and ``meets_triangles`` (e.g. ``regions.Ellipse``,
        ``regions.CellRegion``).  H* = union of the macro triangles that meet it.
    domain : (x0, x1, y0, y1), keyword-only
    m : int or (int, int), keyword-only
        Squares per direction of Tᵐ.
    tau : (float, float), keyword-only
        (τ₁, τ₂) ≥ 0 of J₁.
    lambda0 : float, keyword-only
        λ₀ ≥ 0 of J₂.
    weights : (float, float, float), keyword-only
        Weights of (u_xx², u_xy², u_yy²) in |·|₂²: (1, 1, 1) is the paper's literal sum (default), (1, 2, 1) the
        rotation-invariant one.
    space : PSSpace, optional
        Use this space (e.g. with injected split points) instead of building ``PSSpace(m, domain=domain)``.
    area : None | float | "auto", keyword-only
        Prescribed area of the graph over H* (Sec. 4): the net area f_{n+1} of the ``elevation``-times elevated
        control nets is driven to it.  "auto": A^opt of eq. 14 (:func:`.constraints.estimate_area_opt` with
        ``area_method``), solved in its separable form (system (16)) as well.  None (default): no area constraint.
    elevation : int >= 0, keyword-only
        k of the control nets (default 7).
    curvature : None | [((x, y), K), ...], keyword-only
        Prescribed mean curvatures at points of H* (Sec. 5), each on the piece ``PSSpace.locate`` assigns to the
        point (see ``spline``: square to the upper right, lowest micro-triangle number) — the same piece is
        reported in ``curvature_info``.
    mu : "auto" | float in (0, 1), keyword-only
        Weight of the linear equations in O₁/O₂.  "auto": with an area target the anchored μ^opt of
        :func:`.constraints.estimate_mu`; with curvature only 1e-4 (the paper's best).
    solver : "newton" | "ipopt" | "least_squares", keyword-only
        See :func:`.constraints.solve_constrained`: "ipopt" (default) = IPOPT through casadi with the exact
        Hessian of the Lagrangian from numpy; "newton" = the same formulations by exact-Hessian Newton SQP / damped
        Newton in numpy (as fast, the same solutions); "least_squares" = O₁ by scipy's TRF only.
    branch : None | "above" | "below", keyword-only
        None (default): the candidate with the best E_r (eq. 18), whichever side of σ_sf it lies — right for
        non-symmetric data (Franke: the "above" family has E_r 122 vs 86 for A = 0.8).  "above" / "below": for
        symmetric cases with two families of solutions (the semisphere, Sec. 4.5), keep the family given by the
        sign of Σ_i (σ − σ_sf)(ξ_i) over the interior knots, as the paper does ("above").
    area_method : str, keyword-only
        See :func:`.constraints.estimate_area_opt`.
    max_iter : int, keyword-only
        Iteration cap of the non-linear solvers.

    With constraints the result's α/spline are the constrained solution; ``alpha_c1`` / ``spline_c1`` keep the C¹
    minimal-energy fill.  Extra attributes: ``area_target``, ``area_estimate`` (dict or None), ``mu``,
    ``mu_estimate``, ``elevation``, ``solver_status``, ``iterations``, ``E_r``, ``formulation``, ``branch``,
    ``candidates``, ``curvature_info`` (list of dicts: point, K target, achieved, piece, all pieces' K),
    ``min_net_area`` (smallest net area any α reaches — the net area is convex in α — computed by the chosen
    solver when the target lies below the C¹ fill's net area, else None; A^opt can lie below it).

    Returns
    -------
    PSFill

    Raises
    ------
    ValueError
        Bad shapes / non-finite input, data outside the domain, bad parameters, a hole that meets no triangle or
        whose H* touches ∂D, fewer than 3 data points outside H*, or a singular fit system.
    """
    xy = np.asarray(xy, dtype=float)
    z = np.asarray(z, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"xy must have shape (q, 2), got {xy.shape}")
    if z.shape != (len(xy),):
        raise ValueError(f"z must have shape ({len(xy)},), got {z.shape}")
    if not (np.all(np.isfinite(xy)) and np.all(np.isfinite(z))):
        raise ValueError("xy and z must be finite")
    _check_region(hole)
    tau, lambda0 = _check_tau_lambda(tau, lambda0)
    if space is None:
        if isinstance(m, bool) or not isinstance(m, (int, np.integer, tuple, list)):
            raise ValueError(f"m must be a positive integer, got {m!r}")
        space = PSSpace(m, domain=domain)
    elif not isinstance(space, PSSpace):
        raise ValueError("space must be a PSSpace")
    x0, x1, y0, y1 = space.domain
    tol = 1e-9 * max(x1 - x0, y1 - y0)
    outside = ((xy[:, 0] < x0 - tol) | (xy[:, 0] > x1 + tol) | (xy[:, 1] < y0 - tol) | (xy[:, 1] > y1 + tol))
    if outside.any():
        raise ValueError(f"{int(outside.sum())} data point(s) lie outside the domain {space.domain}")

    topo = hstar_topology(space, hole)
    if not topo["mask"].any():
        raise ValueError("the hole meets no triangle of the triangulation (is it inside the domain?)")
    if topo["touches_boundary"]:
        raise ValueError("H* touches the boundary of the domain; enlarge the domain or refine m")

    tri, micro, tau_b = space.locate(xy)
    keep = ~topo["mask"][tri]
    if keep.sum() < 3:
        raise ValueError(f"need at least 3 data points outside H*, got {int(keep.sum())}")
    tri, micro, tau_b, zk = tri[keep], micro[keep], tau_b[keep], z[keep]
    rows, dofs, _ = space._rows(xy[keep], piece=(tri, micro), deriv=0)
    q = len(zk)
    Phi = sp.csr_matrix((rows["value"].ravel(), (np.repeat(np.arange(q), 9), dofs.ravel())),
                        shape=(q, space.n_dofs))
    out_mask = ~topo["mask"]
    A = (Phi.T @ Phi) + tau[0] * space.assemble("grad", out_mask) \
        + tau[1] * space.assemble("hess", out_mask, weights=weights)
    rhs = Phi.T @ zk
    free = np.ones(space.n_dofs, dtype=bool)
    free[(3 * topo["interior_knots"][:, None] + np.arange(3)).ravel()] = False
    fidx = np.nonzero(free)[0]
    A = A.tocsr()[fidx][:, fidx].tocsc()
    try:
        with np.errstate(all="raise"):
            beta = spla.splu(A).solve(rhs[fidx])
    except (RuntimeError, FloatingPointError) as exc:
        raise ValueError(f"the fit system is singular (too few or collinear data points outside H*?): {exc}") from exc
    if not np.all(np.isfinite(beta)):
        raise ValueError("the fit system is singular (too few or collinear data points outside H*?)")
    coeffs = np.zeros(space.n_dofs)
    coeffs[fidx] = beta
    res = PSFill(space, coeffs, topo, lambda0=lambda0, tau=tau, weights=weights, n_data=len(xy), n_data_used=q)
    if area is None and not curvature:
        return res
    if len(res.alpha) == 0:
        # every knot of H* is on its boundary: the C1 fill is fixed by s_f's Hermite data, nothing is left to meet
        # an area or a curvature with
        raise ValueError("H* has no interior knot: no unknowns left for an area or curvature constraint "
                         "(the hole is smaller than a macro triangle; refine m or drop the constraint)")
    return _constrain(res, area=area, elevation=elevation, curvature=curvature, mu=mu, solver=solver, branch=branch,
                      area_method=area_method, max_iter=max_iter)


def _check_constraint_args(area, elevation, curvature, mu, solver, branch, max_iter):
    if not (area is None or area == "auto" or (isinstance(area, (int, float, np.integer, np.floating))
                                               and not isinstance(area, bool) and np.isfinite(area) and area > 0)):
        raise ValueError(f"area must be None, 'auto' or a finite number > 0, got {area!r}")
    if isinstance(elevation, bool) or not isinstance(elevation, (int, np.integer)) or elevation < 0:
        raise ValueError(f"elevation must be an integer >= 0, got {elevation!r}")
    if not (mu == "auto" or (isinstance(mu, (int, float, np.floating)) and not isinstance(mu, bool)
                             and 0 < mu < 1)):
        raise ValueError(f"mu must be 'auto' or a number in (0, 1), got {mu!r}")
    if solver not in ("newton", "ipopt", "least_squares"):
        raise ValueError(f"solver must be 'newton', 'ipopt' or 'least_squares', got {solver!r}")
    if branch not in ("above", "below", None):
        raise ValueError(f"branch must be 'above', 'below' or None, got {branch!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    pts = []
    for item in (curvature or []):
        try:
            (x, y), K = item
            x, y, K = float(x), float(y), float(K)
        except (TypeError, ValueError):
            raise ValueError(f"curvature must be a list of ((x, y), K), got item {item!r}") from None
        if not np.all(np.isfinite([x, y, K])):
            raise ValueError(f"curvature must be finite, got item {item!r}")
        pts.append(((x, y), K))
    return pts


def _constrain(res, *, area, elevation, curvature, mu, solver, branch, area_method, max_iter):
    """Replace the C¹ fill's α by the solution of (6)-(7) with the area / curvature constraints."""
    from . import constraints as pc

    curvature = _check_constraint_args(area, elevation, curvature, mu, solver, branch, max_iter)
    res.alpha_c1 = res.alpha.copy()
    res.spline_c1 = res.spline
    res.elevation = int(elevation)
    net = est = None
    d = None
    if area is not None:
        if area == "auto":
            est = pc.estimate_area_opt(res, res.elevation, method=area_method)
            net, d, target = est.pop("net"), est["d"], est["A"]
        else:
            net, target = pc.NetArea(res, res.elevation), float(area)
    else:
        target = None
    cons = []
    for (x, y), K in curvature:
        try:
            cons.append(pc.CurvatureConstraint(res, (x, y), K))
        except ValueError as err:
            raise ValueError(f"curvature point ({x:g}, {y:g}): {err}") from None
    mu_est = None
    with pc._SerialBLAS():  # many small dense products and factorisations: one BLAS thread (see constraints)
        mu_val, mu_est, sol = _solve(res, pc, target, d, net, cons, mu, solver, branch, max_iter)
    res.alpha = sol.alpha
    res.spline = res.spline_from_alpha(sol.alpha)
    res.area_target, res.area_estimate = target, est
    res.mu, res.mu_estimate = mu_val, mu_est
    res.solver_status, res.iterations, res.E_r = sol.status, sol.iterations, sol.E_r
    res.formulation, res.branch, res.candidates = sol.formulation, sol.branch, sol.candidates
    res.min_net_area = getattr(sol, "min_net_area", None)
    res._net = net
    res.curvature_info = [{"point": tuple(c.point.tolist()), "K": c.K, "achieved": c.value(sol.alpha),
                           "piece": c.piece, "c1": c.value(res.alpha_c1),
                           "pieces": {pc_: float(res.spline.mean_curvature(c.point[None], piece=pc_)[0])
                                      for pc_ in c.pieces}} for c in cons]
    return res


def _solve(res, pc, target, d, net, cons, mu, solver, branch, max_iter):
    mu_est = None
    if mu == "auto":
        if target is not None:
            mu_est = pc.estimate_mu(res, target)
            mu_val = mu_est["mu"]
        else:
            mu_val = 1e-4
    else:
        mu_val = float(mu)
    sol = pc.solve_constrained(res, area=target, d=d, net=net, curvature=cons, mu=mu_val, solver=solver,
                               branch=branch, max_iter=max_iter)
    return mu_val, mu_est, sol


# ====================================================================== pipeline helper
class _MappedRegion:
    """A region seen in normalised coordinates ``u = (x − origin) / scale``."""

    def __init__(self, region, origin, scale):
        self.region, self.origin, self.scale = region, np.asarray(origin, float), float(scale)

    def _back(self, u):
        return np.asarray(u, float) * self.scale + self.origin

    def contains(self, xy):
        return self.region.contains(self._back(xy))

    def quadrature(self):
        p, w = self.region.quadrature()
        return (np.asarray(p) - self.origin) / self.scale, np.asarray(w) / self.scale**2

    def meets_triangles(self, tri):
        return self.region.meets_triangles(self._back(tri))

    @property
    def bounds(self):
        b = np.asarray(self.region.bounds, float)
        return tuple(((b[:2] - self.origin[0]) / self.scale).tolist() + ((b[2:] - self.origin[1]) / self.scale).tolist())


class PSSurface:
    """The fill in the caller's coordinates: ``surface(xy) -> (K,)``, ``surface.gradient(xy) -> (K, 2)``."""

    def __init__(self, result, origin, scale, z0):
        self.result, self.origin, self.scale, self.z0 = result, np.asarray(origin, float), float(scale), float(z0)

    def _u(self, xy):
        xy = np.asarray(xy, dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ValueError(f"xy must have shape (K, 2), got {xy.shape}")
        return (xy - self.origin) / self.scale

    def __call__(self, xy):
        return self.result(self._u(xy)) * self.scale + self.z0

    def gradient(self, xy):
        return self.result.gradient(self._u(xy))

    def hessian(self, xy):
        return self.result.hessian(self._u(xy)) / self.scale

    def mean_curvature(self, xy):
        return self.result.mean_curvature(self._u(xy)) / self.scale


CONSTRAINED_KNOTS = 700  # knots of H* at most for a fill with an area or curvature constraint (see fill_hole_ps);
# the seconds of area = auto fills at knot counts around it, IPOPT and Newton: benchmarks/bench_ps.py writes them into
# benchmarks/results/ps.md ("Constrained fills of larger holes: the knot limit")


def _auto_m(ring_u, hole_bounds_u):
    """Squares per unit side from the ring density and the clearance between hole and domain edge.

    h ≈ 6 × (median nearest-neighbour spacing δ).  For scattered points of density ρ, δ ≈ 0.5/√ρ, so h ≈ 3/√ρ:
    about 9 points per square, 4-5 per macro triangle, so each triangle's 9 local DOFs are pinned by data plus
    the τ-regularisation (the DOFs are shared: ~1 knot, 3 DOFs, per square).  H* must keep ≥ 2 macro layers of data
    around it inside D, so h ≤ clearance / 2.5.  Clamped to [4, 64].
    """
    from scipy.spatial import cKDTree

    d, _ = cKDTree(ring_u).query(ring_u, k=2)
    d = d[:, 1][d[:, 1] > 0]  # duplicated scan points carry no spacing information
    spacing = float(np.median(d)) if len(d) else 0.0
    bx0, bx1, by0, by1 = hole_bounds_u
    clearance = min(bx0, by0, 1.0 - bx1, 1.0 - by1)
    h = 6.0 * spacing if spacing > 0 else clearance / 2.5
    h = min(h, clearance / 2.5)
    return int(np.clip(np.ceil(1.0 / max(h, 1e-12)), 4, 64))


def fill_hole_ps(ring_xy, ring_z, region, *, m="auto", tau=(1e-4, 1e-5), lambda0=10.0, area=None, elevation=7,
                 curvature=None, solver="ipopt", mu="auto", branch=None, area_method="band-const", max_iter=300,
                 curvature_outside="error", measure_area=True):
    """Fill one hole of a height field with a C¹ Powell-Sabin patch (pipeline entry point; pure arrays).

    Works in a square local domain around the hole and its ring, normalised internally by a translation and one
    uniform scale of x, y and z (so areas and curvatures are recovered exactly in scan units).

    Parameters
    ----------
    ring_xy : array_like, shape (M, 2)
        Scan points of the ring of known data around the hole (local frame, scan units).
    ring_z : array_like, shape (M,)
        Heights of those points (scan units).
    region : regions.CellRegion (or any region)
        The hole.
    m : "auto" or int, keyword-only
        Squares per side of the local Tᵐ; "auto" picks it from the ring density (see ``_auto_m``).
    tau : (float, float), keyword-only
        (τ₁, τ₂) of the fit, in the normalised unit-square frame.
    lambda0 : float, keyword-only
        λ₀ of J₂ (normalised frame).
    area : None | "auto" | float, keyword-only
        Prescribed graph area over H* in scan units² ("auto": A^opt, eq. 14).  It is reached by the net area of the
        ``elevation``-times elevated control nets (see :func:`fit_powell_sabin`).
    elevation, solver, mu, branch, area_method, max_iter : keyword-only
        As in :func:`fit_powell_sabin` (μ is dimensionless; the normalisation leaves it unchanged).
    curvature : None | [((x, y), K), ...], keyword-only
        Prescribed mean curvatures (1/units) at points in the caller's coordinates.
    curvature_outside : "error" | "ignore", keyword-only
        What to do with a target that cannot apply to this hole: raise ValueError (default) or drop it and say so
        (the pipeline stage, whose curvature points are given once for the whole scan). "ignore" drops curvature
        points outside H*, and every target when H* has no interior knot (a hole smaller than a macro triangle:
        the C¹ fill from the ring, with ``info["note"]`` saying the target was not applied).
    measure_area : bool, keyword-only
        Measure the patch's graph area over H* (``info["achieved"]["area_hstar"]``, a report figure; about 40 % of
        an unconstrained fill's time). False leaves it out: fill.auto's held-out problems read the surface alone.

    Returns
    -------
    surface : PSSurface
        ``surface(xy) -> (K,)`` and ``surface.gradient(xy) -> (K, 2)`` in the caller's coordinates; defined on the
        local domain ``info["params"]["domain"]``.
    info : dict
        ``{"params": {"m", "h", "tau", "lambda0", "domain", "n_ring", "n_ring_used", "n_unknowns"}, "target": {},
        "achieved": {"area_hstar": graph area over H* in units²}, "hole_triangles": (T, 3, 2) caller coordinates,
        "note": None or why a target was not applied}``.

    Raises
    ------
    ValueError
        Bad input (see :func:`fit_powell_sabin`), a curvature point outside H*.
    FloatingPointError
        If the fitted patch is not finite.
    RuntimeError
        If the constrained solve does not converge (no candidate formulation / start converged).

    With constraints, ``info["target"] = {"area_hstar": A or None, "curvature": [{"point", "K"}...]}``,
    ``info["achieved"]`` adds ``area_hstar`` (true graph area of the patch over H*), ``net_area`` (the elevated nets')
    and ``curvature`` (list of {"point", "K", "piece", "pieces"}), and ``info["params"]`` adds ``mu``,
    ``elevation``, ``solver``, ``formulation``, ``status``, ``iterations``, ``E_r``, ``branch``.  Without
    constraints ``info["target"]`` stays ``{}``.
    """
    ring_xy = np.asarray(ring_xy, dtype=float)
    ring_z = np.asarray(ring_z, dtype=float)
    if ring_xy.ndim != 2 or ring_xy.shape[1] != 2:
        raise ValueError(f"ring_xy must have shape (M, 2), got {ring_xy.shape}")
    if ring_z.shape != (len(ring_xy),):
        raise ValueError(f"ring_z must have shape ({len(ring_xy)},), got {ring_z.shape}")
    if len(ring_xy) < 3:
        raise ValueError(f"need at least 3 ring points, got {len(ring_xy)}")
    if not (np.all(np.isfinite(ring_xy)) and np.all(np.isfinite(ring_z))):
        raise ValueError("ring_xy and ring_z must be finite")
    _check_region(region, "region")
    if not (m == "auto" or (isinstance(m, (int, np.integer)) and not isinstance(m, bool) and m >= 1)):
        raise ValueError(f"m must be 'auto' or a positive integer, got {m!r}")
    tau, lambda0 = _check_tau_lambda(tau, lambda0)

    hb = np.asarray(region.bounds, dtype=float)
    lo = np.minimum(ring_xy.min(axis=0), [hb[0], hb[2]])
    hi = np.maximum(ring_xy.max(axis=0), [hb[1], hb[3]])
    side = float(np.max(hi - lo))
    if not side > 0:
        raise ValueError("ring_xy and the region span no area")
    side *= 1.0 + 1e-6  # keep every ring point strictly inside
    origin = 0.5 * (lo + hi) - 0.5 * side
    z0 = float(np.mean(ring_z))
    u = (ring_xy - origin) / side
    w = (ring_z - z0) / side
    hole_u = _MappedRegion(region, origin, side)
    if curvature_outside not in ("error", "ignore"):
        raise ValueError(f"curvature_outside must be 'error' or 'ignore', got {curvature_outside!r}")
    mm = _auto_m(u, hole_u.bounds) if m == "auto" else int(m)
    constrained = area is not None or bool(curvature)
    if constrained:
        # the non-linear solves grow fast with the interior unknowns (3 per knot of H*; Newton's steps are dense);
        # a 1400-cell hole at the data-driven m = 53 has ~4000 of them and ran for over 10 minutes: refuse (the
        # pipeline falls back) rather than hang, and say why
        knots = float(np.sum(region.quadrature()[1])) / side**2 * mm**2
        if knots > CONSTRAINED_KNOTS:
            raise ValueError(f"hole too large for a constrained Powell-Sabin fill: about {knots:.0f} knots of H* "
                             f"at m = {mm} (limit {CONSTRAINED_KNOTS}); fill it without area/curvature or "
                             "with a smaller m")
    cu = _check_constraint_args(area, elevation, curvature, mu, solver, branch, max_iter)
    area_u = area if area in (None, "auto") else float(area) / side**2
    cur_u = [(((x - origin[0]) / side, (y - origin[1]) / side), K * side) for (x, y), K in cu]
    space = PSSpace(mm, domain=(0.0, 1.0, 0.0, 1.0))
    note = None
    if constrained and curvature_outside == "ignore":
        topo = hstar_topology(space, hole_u)
        if len(topo["interior_knots"]) == 0:
            # a hole smaller than a macro triangle: the C¹ fill is fixed by the ring's Hermite data, no unknown is
            # left for a target; the pipeline fills it C¹ all the same and says the target was not applied
            note = ("area/curvature target not applied: H* has no interior knot (the hole is smaller than a macro "
                    "triangle), C¹ fill from the ring alone")
            area_u, cur_u, area, constrained = None, [], None, False
        inside = []
        for (p, K) in cur_u:
            if 0.0 <= p[0] <= 1.0 and 0.0 <= p[1] <= 1.0 and topo["mask"][space.locate(np.array([p]))[0][0]]:
                inside.append((p, K))
        cur_u = inside
        constrained = area is not None or bool(cur_u)
    res = fit_powell_sabin(u, w, hole_u, space=space, tau=tau, lambda0=lambda0,
                           area=area_u, elevation=elevation, curvature=cur_u, mu=mu, solver=solver, branch=branch,
                           area_method=area_method, max_iter=max_iter)
    area_val = area
    area = res.area() * side**2 if measure_area else 0.0
    if not (np.all(np.isfinite(res.spline.coeffs)) and np.isfinite(area)):
        raise FloatingPointError("fill_hole_ps: the Powell-Sabin patch is not finite")
    surface = PSSurface(res, origin, side, z0)
    info = {
        "params": {"m": mm, "h": side / mm, "tau": tau, "lambda0": lambda0,
                   "domain": (float(origin[0]), float(origin[0] + side), float(origin[1]), float(origin[1] + side)),
                   "n_ring": int(len(ring_xy)), "n_ring_used": int(res.n_data_used),
                   "n_unknowns": int(res.n_unknowns)},
        "target": {},
        "achieved": {"area_hstar": float(area)} if measure_area else {},
        "hole_triangles": res.hole_triangles * side + origin,
        "note": note,
    }
    if constrained:
        back = lambda p: (float(p[0] * side + origin[0]), float(p[1] * side + origin[1]))  # noqa: E731
        info["target"] = {"area_hstar": None if res.area_target is None else float(res.area_target * side**2),
                          "curvature": [{"point": back(c["point"]), "K": c["K"] / side} for c in res.curvature_info]}
        info["achieved"].update({
            "net_area": float(res.net_area() * side**2) if res.area_target is not None else None,
            "curvature": [{"point": back(c["point"]), "K": c["achieved"] / side, "piece": c["piece"],
                           "pieces": {str(k): v / side for k, v in c["pieces"].items()}} for c in res.curvature_info]})
        info["params"].update({"area": area_val, "mu": res.mu, "elevation": res.elevation, "solver": solver,
                               "formulation": res.formulation, "status": res.solver_status,
                               "iterations": res.iterations, "E_r": res.E_r, "branch": res.branch,
                               "area_method": area_method if area_val == "auto" else None})
    return surface, info
