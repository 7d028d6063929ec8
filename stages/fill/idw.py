"""``fill.idw``: inverse-distance weighting from the ring along rays, as GDAL's fill-nodata does (issue 15).

On rough terrain the peer that wins some holes is GDAL's ``FillNodata``: each empty pixel takes the inverse-distance
weighted mean of the first valid pixels met on a few search directions. A smooth fill carries the ring's slopes into
the hole and overshoots where the terrain is rough at every scale; the weighted mean of the nearest ring heights in
every direction does not (its values stay within the ring's), and bends toward the nearest side of the ring. This
stage does the same on the height field, with the ring cells at their centre heights (the cell mean corrected by
the local gradient, as ``fill.biharmonic``: GDAL reads cell means), on 16 rays rather than GDAL's four quadrant
searches, and joins the scan through the same C¹ grid surface as the other grid fills.

:func:`idw_fill` is the kernel, a pure function on a window.
"""

from __future__ import annotations

import numpy as np

from stages.base import Option
from stages.validate import integer, number

from .biharmonic import FillBiharmonic, GridSurface
from .contract import FillStage

__all__ = ["FillIDW", "idw_fill"]


def idw_fill(window, unknown, *, directions=16, power=2.0):
    """Fill the ``unknown`` cells of a grid window by inverse-distance weighting along rays.

    From each unknown cell, ``directions`` rays at equal angles are followed cell by cell (the cell nearest each
    step of one cell length) to the first known cell; the fill is the mean of those cells' heights weighted by
    ``1 / distance ** power`` (distances between cell centres). A ray that leaves the window without meeting a known
    cell does not count.

    Parameters
    ----------
    window : ndarray, shape (H, W)
        Heights; values at ``unknown`` cells are ignored.
    unknown : ndarray of bool, shape (H, W)
    directions : int
        Rays per cell (>= 4).
    power : float
        Exponent of the inverse distance (> 0).

    Returns
    -------
    ndarray, shape (H, W)
        ``window`` with its unknown cells filled.

    Raises
    ------
    ValueError
        Mismatched shapes, a non-finite known height, bad options, or an unknown cell no ray leads out of.
    """
    window = np.asarray(window, dtype=float)
    unknown = np.asarray(unknown, dtype=bool)
    if window.ndim != 2 or unknown.shape != window.shape:
        raise ValueError(f"idw_fill: window (H, W) and unknown of the same shape expected, got {window.shape} "
                         f"and {unknown.shape}")
    if int(directions) != directions or directions < 4:
        raise ValueError(f"idw_fill: directions must be an integer >= 4, got {directions!r}")
    if not power > 0:
        raise ValueError(f"idw_fill: power must be > 0, got {power!r}")
    if not np.all(np.isfinite(window[~unknown])):
        raise ValueError("idw_fill: the known heights must be finite")
    h, w = window.shape
    iy, ix = np.nonzero(unknown)
    num = np.zeros(len(iy))
    den = np.zeros(len(iy))
    reach = int(np.ceil(np.hypot(h, w))) + 1
    for a in np.arange(int(directions)) * (2.0 * np.pi / int(directions)):
        dx, dy = np.cos(a), np.sin(a)
        open_ = np.ones(len(iy), dtype=bool)  # rays still looking for a known cell
        for step in range(1, reach):
            k = np.flatnonzero(open_)
            if not len(k):
                break
            y = np.rint(iy[k] + step * dy).astype(np.int64)
            x = np.rint(ix[k] + step * dx).astype(np.int64)
            inside = (y >= 0) & (y < h) & (x >= 0) & (x < w)
            open_[k[~inside]] = False  # left the window
            k, y, x = k[inside], y[inside], x[inside]
            hit = ~unknown[y, x]
            k, y, x = k[hit], y[hit], x[hit]
            wt = np.hypot(y - iy[k], x - ix[k]) ** -float(power)
            num[k] += wt * window[y, x]
            den[k] += wt
            open_[k] = False
    if np.any(den == 0):
        raise ValueError(f"idw_fill: {int(np.sum(den == 0))} unknown cells see no known cell on any ray")
    out = window.copy()
    out[iy, ix] = num / den
    return out


class FillIDW(FillStage):
    name = "fill.idw"
    help = ("Inverse-distance weighted mean of the nearest ring heights along rays (GDAL fill-nodata's rule, at "
            "centre heights, 16 rays): for rough terrain, where a smooth fill overshoots the ring's slopes.")
    options = (
        Option("directions", 16, "rays from each hole cell to the first known cell",
               lambda v, *, name: integer(v, name=name, min=4, max=64)),
        Option("power", 2.0, "exponent of the inverse distance (GDAL: 2)",
               lambda v, *, name: number(v, name=name, min=0, min_exclusive=True, max=8)),
    )

    def fill(self, scan, field, hole):
        rows, cols = hole.window
        window = np.array(field.height[rows, cols], dtype=float)
        unknown = ~np.isfinite(window)
        window = FillBiharmonic._centre_heights(scan, field, hole, window)
        try:
            out = idw_fill(window, unknown, directions=self["directions"], power=self["power"])
        except ValueError as err:
            raise self.error(str(err)) from None
        surface = GridSurface(hole.window_origin(field), field.cell_size, out)
        return self.make_patch(field, hole, surface)
