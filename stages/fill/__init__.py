"""The ``fill.*`` stages: each maps (scan, height field, one hole) to a :class:`~stages.types.Patch`.

* :mod:`.contract` -- :class:`~stages.fill.contract.FillStage`, the base every fill stage derives from: timing,
  checks of the result, fallback to ``fill.biharmonic``, the patch's volume and area;
* :mod:`.regions` -- hole regions (:class:`~stages.fill.regions.Ellipse`, :class:`~stages.fill.regions.CellRegion`)
  and their quadrature, the protocol the kernels integrate over;
* :mod:`.biharmonic` -- ``fill.biharmonic``, thin-plate inpainting, the fallback of every method;
* :mod:`.rbf_tension` -- ``fill.rbf_tension``, RBF under tension with a volume constraint;
* :mod:`.powell_sabin` -- ``fill.powell_sabin``, Powell-Sabin splines with area and curvature constraints;
* :mod:`.kriging` -- ``fill.kriging``, universal kriging from the ring's raw points with a variogram fitted around
  the hole, for rough terrain (optionally a conditional simulation);
* :mod:`.idw` -- ``fill.idw``, inverse-distance weighting of the ring heights along rays (GDAL fill-nodata's
  rule), for terrain rough at every scale;
* :mod:`.plateau` -- ``fill.plateau``, edge-preserving (Huber-TGV) inpainting split along the depth edges that
  cross the hole, for piecewise-flat data (disparity maps, range images);
* :mod:`.auto` -- ``fill.auto``, per hole the method that best re-fills known data next to it.
"""
