"""``fill.biharmonic``: thin-plate (biharmonic) inpainting of the hole's window of the height field
(scikit-image, without its clip to the known range); the fallback of every other fill method."""

from __future__ import annotations

import numpy as np
from scipy.interpolate import RectBivariateSpline

from stages.base import Option
from stages.validate import boolean

from .contract import FillStage, ring_points

__all__ = ["FillBiharmonic", "GridSurface", "inpaint_biharmonic_unclipped"]


class GridSurface:
    """Bicubic spline through values at cell centres of a window; ``surface(xy)``, ``surface.gradient(xy)``.

    Parameters
    ----------
    origin : (float, float)
        Lower-left corner of the window's first cell.
    cell_size : float
    values : ndarray, shape (h, w)
        Heights at the cell centres (finite).
    """

    def __init__(self, origin, cell_size, values):
        values = np.asarray(values, dtype=float)
        ny, nx = values.shape
        self.x = origin[0] + (np.arange(nx) + 0.5) * cell_size
        self.y = origin[1] + (np.arange(ny) + 0.5) * cell_size
        ky, kx = min(3, ny - 1), min(3, nx - 1)
        if kx < 1 or ky < 1:
            # a window one cell wide: constant along that direction
            values = np.repeat(np.repeat(values, 2 if ny == 1 else 1, 0), 2 if nx == 1 else 1, 1)
            if ny == 1:
                self.y = np.array([self.y[0] - cell_size / 2, self.y[0] + cell_size / 2])
            if nx == 1:
                self.x = np.array([self.x[0] - cell_size / 2, self.x[0] + cell_size / 2])
            ky, kx = max(ky, 1), max(kx, 1)
        self._spline = RectBivariateSpline(self.y, self.x, values, kx=kx, ky=ky, s=0)

    def __call__(self, xy):
        xy = np.atleast_2d(xy)
        return self._spline.ev(xy[:, 1], xy[:, 0])

    def gradient(self, xy):
        xy = np.atleast_2d(xy)
        return np.stack([self._spline.ev(xy[:, 1], xy[:, 0], dy=1), self._spline.ev(xy[:, 1], xy[:, 0], dx=1)],
                        axis=1)


def inpaint_biharmonic_unclipped(image, unknown):
    """scikit-image's ``inpaint_biharmonic`` without its clip to the known range.

    scikit-image clips the result to the min/max of the known pixels, so a hole over a peak or a pit comes out
    flat at the clip value. Padding with a known border (radius of the biharmonic stencil plus one) whose two
    corners carry extreme values widens the clip range without touching the solution inside.

    Parameters
    ----------
    image : ndarray, shape (h, w)
        Values; anything where ``unknown``.
    unknown : ndarray of bool, shape (h, w)

    Returns
    -------
    ndarray, shape (h, w)
    """
    from skimage.restoration import inpaint_biharmonic

    image = np.asarray(image, dtype=float)
    known_vals = image[~unknown]
    lo, hi = known_vals.min(), known_vals.max()
    spread = 1e3 * max(hi - lo, abs(hi), abs(lo), 1.0)
    pad = 3
    img = np.pad(np.where(unknown, lo, image), pad, mode="edge")
    msk = np.pad(unknown, pad, mode="constant", constant_values=False)
    img[0, 0], img[-1, -1] = lo - spread, hi + spread
    out = inpaint_biharmonic(img, msk)
    return out[pad:-pad, pad:-pad]


def _nan_gradient(z, h):
    """Gradient of a grid with NaN cells: central differences where both neighbours are known, one-sided
    where one is, 0 where none is. Returns (gx, gy), each shaped like ``z``."""
    zp = np.pad(z, 1, constant_values=np.nan)

    def along(prev, nxt):
        central, fwd, back = (nxt - prev) / (2 * h), (nxt - z) / h, (z - prev) / h
        return np.where(np.isfinite(central), central,
                        np.where(np.isfinite(fwd), fwd, np.where(np.isfinite(back), back, 0.0)))

    return along(zp[1:-1, :-2], zp[1:-1, 2:]), along(zp[:-2, 1:-1], zp[2:, 1:-1])


class FillBiharmonic(FillStage):
    name = "fill.biharmonic"
    help = "Biharmonic (thin-plate) inpainting of the hole's window (scikit-image); also the fallback."
    options = (
        # measured on the fidelity suite's 22 holes: centre heights win on 15 (smooth surfaces, the range scan:
        # 1.15-3.7x lower error), cell means on 7 (the disparity map's plateaus and edges, where a gradient from
        # neighbouring cells is no slope inside the cell: 1.4-3.1x; DEM holes: up to 1.2x)
        Option("centre_heights", True, "known cells at their centre height (cell mean corrected by the local "
               "gradient times the points' offset) rather than the plain cell mean", boolean),
    )

    def fill(self, scan, field, hole):
        rows, cols = hole.window
        window = np.array(field.height[rows, cols], dtype=float)
        unknown = ~np.isfinite(window)
        if self["centre_heights"]:
            window = self._centre_heights(scan, field, hole, window)
        out = inpaint_biharmonic_unclipped(window, unknown)
        surface = GridSurface(hole.window_origin(field), field.cell_size, out)
        return self.make_patch(field, hole, surface)

    @staticmethod
    def _centre_heights(scan, field, hole, window):
        """Heights at the ring cells' centres rather than cell means: a cell's points are not centred in it,
        and on a slope their mean height is off by gradient x offset (peers.md: gridding alone costs accuracy).
        """
        rows, cols = hole.window
        h, w = window.shape
        ring = ring_points(scan, field, hole)
        origin = hole.window_origin(field)
        ix = np.clip(((ring[:, 0] - origin[0]) / field.cell_size).astype(np.int64), 0, w - 1)
        iy = np.clip(((ring[:, 1] - origin[1]) / field.cell_size).astype(np.int64), 0, h - 1)
        flat = iy * w + ix
        n = np.bincount(flat, minlength=h * w)
        has = n > 0
        mx = np.bincount(flat, weights=ring[:, 0], minlength=h * w)[has] / n[has]
        my = np.bincount(flat, weights=ring[:, 1], minlength=h * w)[has] / n[has]
        mz = np.bincount(flat, weights=ring[:, 2], minlength=h * w)[has] / n[has]
        gx, gy = _nan_gradient(window, field.cell_size)
        cy, cx = np.divmod(np.flatnonzero(has), w)
        centre_x = origin[0] + (cx + 0.5) * field.cell_size
        centre_y = origin[1] + (cy + 0.5) * field.cell_size
        out = window.copy().ravel()
        out[has] = mz - gx.ravel()[has] * (mx - centre_x) - gy.ravel()[has] * (my - centre_y)
        return out.reshape(h, w)
