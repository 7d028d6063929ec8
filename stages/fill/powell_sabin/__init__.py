"""``fill.powell_sabin``: C¹ quadratic Powell-Sabin splines of minimal bending energy, with optional area and
mean-curvature constraints (seed paper 000).

* :mod:`.spline` -- the spline space S₂¹(D, T₆) on Δ¹ triangulations (PS-6 split, Hermite DOFs, exact rules);
* :mod:`.fit` -- :func:`fit_powell_sabin` (fit on D − H*, minimal-energy fill of H*) and :func:`fill_hole_ps` (the
  pipeline helper);
* :mod:`.constraints` -- control nets, their area, A^opt, μ^opt, mean curvature, and the solvers (IPOPT with
  exact Hessians, Newton, least squares);
* :mod:`.stage` -- the stage.

Maths and where the paper is ambiguous: ``shared/design/powell-sabin.md``.
"""

from .fit import CONSTRAINED_KNOTS, PSFill, fill_hole_ps, fit_powell_sabin, hstar_topology
from .spline import PSSpace, PSSpline, integrate_over_triangles, triangle_rule
from .stage import FillPowellSabin

__all__ = ["FillPowellSabin", "fit_powell_sabin", "fill_hole_ps", "PSFill", "hstar_topology", "CONSTRAINED_KNOTS",
           "PSSpace", "PSSpline", "integrate_over_triangles", "triangle_rule"]
