"""``fill.rbf_tension``: radial basis functions under tension with an optional volume constraint (seed paper 001).

* :mod:`.kernel` -- the kernel ``Phi_tau`` (reduced and raw), the trial space, the exact Gram matrices of the
  semi-norms (Duffy-split Gauss rules);
* :mod:`.fit` -- :func:`fit_rbf_tension` (the paper's fit, volume constraint included) and :func:`fill_hole_rbf`
  (the pipeline helper: local domain, centres from the hole size, cross-validated tension and smoothing, automatic
  volume target);
* :mod:`.stage` -- the stage, fitted to the raw ring points of each hole.

Maths and the corrections to the paper: ``shared/design/rbf-tension.md``.
"""

from .fit import RBFSurface, fill_hole_rbf, fit_rbf_tension, ring_volume_estimate
from .kernel import gram_matrices, rbf_kernel, uniform_centers
from .stage import FillRBFTension

__all__ = ["FillRBFTension", "fit_rbf_tension", "fill_hole_rbf", "RBFSurface", "ring_volume_estimate",
           "rbf_kernel", "gram_matrices", "uniform_centers"]
