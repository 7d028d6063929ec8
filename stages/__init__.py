"""The stages of the repair pipeline and their numerical kernels. A stage's type is its module path:
``fill.rbf_tension`` lives in ``stages/fill/rbf_tension/``, its kernel beside it.

Data flow (types in :mod:`stages.types`)::

    file --load--> Scan --project--> HeightField --detect--> [Hole] --fill.*--> [Patch] --stitch--> Stitched
         --export--> mesh, points, report, preview

* :mod:`stages.types`, :mod:`stages.base`, :mod:`stages.validate` -- the data types, the stage contract (name, kind,
  declared options) and the option checks, shared by all; :mod:`stages.blocks`, per-point passes a block at a
  time on every core;
* :mod:`stages.load` -- the ``load`` stage and scan I/O, one module per format family, atomic writes;
* :mod:`stages.project` -- fit a frame, bin the scan into a height field;
* :mod:`stages.detect` -- holes: empty regions inside the footprint that the local sampling does not explain;
* :mod:`stages.fill` -- the fill contract and the ``fill.*`` methods;
* :mod:`stages.stitch` -- new points at the scan's density, meshed into the scan;
* :mod:`stages.export` -- the ``export`` stage and the previews.
"""
