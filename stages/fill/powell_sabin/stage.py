"""``fill.powell_sabin``: the C¹ quadratic Powell-Sabin fill of H* as a pipeline stage, with an optional prescribed
area (auto-estimated A^opt) and prescribed mean curvatures (Custódio, Fortes, Sajo-Castelli).

The maths lives beside it: :mod:`.spline` (the spline space), :mod:`.fit` (linear C¹ fill, ``fill_hole_ps``) and
:mod:`.constraints` (control nets, A^opt, μ, solvers).  Any failure (including a non-converged constrained solve, RuntimeError) makes
:meth:`FillStage.run` fall back to the biharmonic fill with status ``fallback`` and the reason.

**Coordinates.**  ``curvature`` points are given in scan coordinates ``(x, y)`` and mapped to the local frame with
``field.frame.to_local([x, y, origin_z])[:, :2]``: exact when the frame's z axis is a scan axis (the ``x``/``y``/``z``
frames, or an auto frame that came out axis-aligned); for a tilted frame the point is taken at the height of the
frame origin, i.e. the local point is the projection of (x, y, origin_z) and not of the surface point above (x, y).
Only the points inside this hole's H* are used (others belong to other holes or to no hole).  Curvatures are in
1/scan-units (rigid frames preserve them).  Cells of the hole's window whose centre lies in H* also take the patch.
"""

from __future__ import annotations

import copy

import numpy as np

from stages.base import Option
from stages.fill.contract import FillStage, hole_region, ring_points
from stages.validate import OptionError, auto_or, choice, integer, list_of, none_or, number

from .fit import PSSurface, fill_hole_ps

__all__ = ["FillPowellSabin", "points_in_triangles", "PatchSurface"]


def _area_check(value, *, name):
    if value is None or value == "none":
        return None
    if value == "auto":
        return "auto"
    try:
        return number(value, name=name, min=0.0, min_exclusive=True)
    except OptionError as err:
        raise OptionError(f"{err} (or \"none\" or \"auto\")") from None


def _triple(value, *, name):
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)) or len(value) != 3:
        raise OptionError(f"option '{name}' must be [x, y, K], got {value!r}")
    return [number(v, name=name) for v in value]


def _tau_check(value, *, name):
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)) or len(value) != 2:
        raise OptionError(f"option '{name}' must be [tau1, tau2], got {value!r}")
    return [number(v, name=name, min=0.0) for v in value]


def points_in_triangles(pts, tri, *, tol=1e-12):
    """Bool (K,): point inside (or on) any of the triangles (T, 3, 2)."""
    pts = np.asarray(pts, dtype=float).reshape(-1, 2)
    tri = np.asarray(tri, dtype=float).reshape(-1, 3, 2)
    if len(pts) == 0 or len(tri) == 0:
        return np.zeros(len(pts), dtype=bool)
    # only the (point, triangle) pairs whose point lies in the triangle's bounding box (points bucketed in a grid
    # of about one triangle a bucket): every pair against every triangle was 0.3-0.9 s on a large hole's window
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    size = float(np.median(np.max(hi - lo, axis=1)))
    p0 = pts.min(axis=0)
    size = size if size > 0 else float(np.ptp(pts, axis=0).max()) + 1.0
    nb = (np.floor((pts.max(axis=0) - p0) / size).astype(np.int64) + 1)
    bucket = np.floor((pts - p0) / size).astype(np.int64)
    flat = bucket[:, 1] * nb[0] + bucket[:, 0]
    order = np.argsort(flat, kind="stable")
    starts = np.searchsorted(flat[order], np.arange(nb[0] * nb[1] + 1))
    b_lo = np.clip(np.floor((lo - tol - p0) / size).astype(np.int64), 0, nb - 1)
    b_hi = np.clip(np.floor((hi + tol - p0) / size).astype(np.int64), 0, nb - 1)
    pair_t, pair_p = [], []
    for dy in range(int((b_hi - b_lo)[:, 1].max()) + 1):
        for dx in range(int((b_hi - b_lo)[:, 0].max()) + 1):
            by, bx = b_lo[:, 1] + dy, b_lo[:, 0] + dx
            ok = (by <= b_hi[:, 1]) & (bx <= b_hi[:, 0])
            b = by[ok] * nb[0] + bx[ok]
            n = starts[b + 1] - starts[b]
            pair_t.append(np.repeat(np.flatnonzero(ok), n))
            pair_p.append(order[np.repeat(starts[b] - np.cumsum(n) + n, n) + np.arange(n.sum())])
    t, k = np.concatenate(pair_t), np.concatenate(pair_p)
    A, B, C, p = tri[t, 0], tri[t, 1], tri[t, 2], pts[k]
    det = (B[:, 0] - A[:, 0]) * (C[:, 1] - A[:, 1]) - (C[:, 0] - A[:, 0]) * (B[:, 1] - A[:, 1])
    l1 = ((B[:, 0] - p[:, 0]) * (C[:, 1] - p[:, 1]) - (C[:, 0] - p[:, 0]) * (B[:, 1] - p[:, 1])) / det
    l2 = ((C[:, 0] - p[:, 0]) * (A[:, 1] - p[:, 1]) - (A[:, 0] - p[:, 0]) * (C[:, 1] - p[:, 1])) / det
    l3 = 1.0 - l1 - l2
    inside = np.zeros(len(pts), dtype=bool)
    inside[k[(l1 >= -tol) & (l2 >= -tol) & (l3 >= -tol)]] = True
    return inside


class PatchSurface(PSSurface):
    """The stage's surface: a :class:`.fit.PSSurface` (the whole fit in ``result``) that pickles as one whose
    ``result`` is the fit's spline alone (:class:`.spline.PSSpline`, which the fit evaluates through: the same
    numbers), without the solver state (a sparse LU factorisation does not pickle) or the space's cache of element
    matrices (rebuilt on demand), so a patch filled in a worker process travels back (``pipeline/fill_pool.py``)."""

    def __reduce__(self):
        spline = copy.copy(self.result.spline)
        spline.space = copy.copy(spline.space)
        spline.space.__dict__.pop("_element_cache", None)
        return PSSurface, (spline, self.origin, self.scale, self.z0)


class FillPowellSabin(FillStage):
    name = "fill.powell_sabin"
    help = "C1 quadratic Powell-Sabin fill of H*; optional prescribed area (auto-estimated) and mean curvature."
    options = (
        Option("m", "auto", "squares per side of the local mesh T^m, or auto (from the ring density)",
               auto_or(lambda v, *, name: integer(v, name=name, min=4, max=64))),
        Option("area", None, "none | auto | number (scan units^2, over H*)", _area_check),
        Option("elevation", 7, "elevations k of the Bezier control nets whose area approximates the graph's",
               lambda v, *, name: integer(v, name=name, min=0, max=20)),
        Option("curvature", None, "[[x, y, K], ...] in scan coordinates", none_or(list_of(_triple, min_len=1))),
        Option("solver", "ipopt", "ipopt (casadi + IPOPT with the exact Hessian, default), newton (numpy "
               "exact-Hessian SQP, as fast) or least_squares (non-linear constraints only)",
               lambda v, *, name: choice(v, ("newton", "ipopt", "least_squares"), name=name)),
        Option("mu", "auto", "weight of the fairness equations in (0, 1), or auto",
               auto_or(lambda v, *, name: number(v, name=name, min=0.0, max=0.5, min_exclusive=True))),
        Option("max_iter", 300, "iteration cap of the non-linear solvers",
               lambda v, *, name: integer(v, name=name, min=1)),
        Option("tau", [1e-4, 1e-5], "[tau1, tau2] of the fit outside H* (normalised frame)", _tau_check),
        Option("lambda0", 10.0, "lambda0 of the fill energy (normalised frame)",
               lambda v, *, name: number(v, name=name, min=0.0)),
    )

    def validate(self):
        if self["area"] is None and self["curvature"] is None:
            for key, default in (("solver", "ipopt"), ("mu", "auto"), ("max_iter", 300), ("elevation", 7)):
                if self[key] != default:
                    raise self.error(f"option '{key}' needs a constraint (set 'area' or 'curvature')")
        if self["curvature"] is None and self["area"] is None:
            return
        if self["curvature"] is not None and self["area"] is None and self["elevation"] != 7:
            raise self.error("option 'elevation' needs 'area' (it sets the control nets of the area constraint)")

    def fill(self, scan, field, hole):
        surface, info = self._fit(scan, field, hole)
        h, w = hole.mask.shape
        origin = hole.window_origin(field)
        iy, ix = np.mgrid[0:h, 0:w]
        centres = np.c_[origin[0] + (ix.ravel() + 0.5) * field.cell_size, origin[1] + (iy.ravel() + 0.5) * field.cell_size]
        in_h = points_in_triangles(centres, info["hole_triangles"]).reshape(h, w)
        mask = hole.mask | in_h
        params = {**dict(self.values), **info["params"]}
        params["curvature_used"] = len(info.get("target", {}).get("curvature", []))
        return self.make_patch(field, hole, surface, mask=mask, params=params, target=info["target"],
                               achieved=info["achieved"], reason=info["note"] or None)

    def fill_surface(self, scan, field, hole):
        # without the graph area over H*, a report figure (about 40 % of an unconstrained fill)
        return self._fit(scan, field, hole, measure_area=False)[0]

    def _fit(self, scan, field, hole, *, measure_area=True):
        ring = ring_points(scan, field, hole)
        region = hole_region(field, hole)
        curv = None
        if self["curvature"] is not None:
            xyK = np.asarray(self["curvature"], dtype=float)
            pts = np.c_[xyK[:, :2], np.full(len(xyK), field.frame.origin[2])]
            loc = field.frame.to_local(pts)[:, :2]
            curv = [((float(p[0]), float(p[1])), float(K)) for p, K in zip(loc, xyK[:, 2])]
        surface, info = fill_hole_ps(ring[:, :2], ring[:, 2], region, m=self["m"], tau=tuple(self["tau"]),
                                     lambda0=self["lambda0"], area=self["area"], elevation=self["elevation"],
                                     curvature=curv, solver=self["solver"], mu=self["mu"],
                                     max_iter=self["max_iter"], curvature_outside="ignore",
                                     measure_area=measure_area)
        return PatchSurface(surface.result, surface.origin, surface.scale, surface.z0), info
