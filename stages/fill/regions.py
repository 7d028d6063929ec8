"""Hole regions: where a hole is, and accurate rules to integrate over it.

A region is anything with

* ``contains(xy) -> bool (K,)`` -- membership of points ``xy`` (K, 2);
* ``quadrature() -> (points (K, 2), weights (K,))`` -- a rule with ``sum(w * f(p)) ~ integral of f``; both
  regions here also take ``quadrature(center=c)``, a rule adapted to an integrand that kinks at ``c``;
* ``meets_triangles(tri) -> bool (T,)`` -- exact test whether each closed triangle ``tri`` (T, 3, 2)
  intersects the closed region (no sampling: a triangle that only grazes the region counts);
* ``bounds`` -- ``(x0, x1, y0, y1)``, the bounding box.

The fill kernels only use this protocol, so the paper's ellipses and the pipeline's holes made of grid cells
are interchangeable.
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["Ellipse", "CellRegion", "point_triangle_distance", "duffy_rectangle"]


@functools.lru_cache(maxsize=64)
def _leggauss_cached(n):
    g, w = np.polynomial.legendre.leggauss(n)
    g.flags.writeable = False
    w.flags.writeable = False
    return g, w


def _leggauss(n):
    """Gauss-Legendre nodes and weights on [-1, 1] (cached, read-only)."""
    return _leggauss_cached(int(n))


def point_triangle_distance(p, tri):
    """Euclidean distance from points to closed triangles (0 inside).

    Parameters
    ----------
    p : array_like, shape (2,) or (T, 2)
        One point, or one point per triangle.
    tri : array_like, shape (T, 3, 2)
        Triangle vertices (either orientation).

    Returns
    -------
    ndarray, shape (T,)
    """
    tri = np.asarray(tri, dtype=float)
    p = np.broadcast_to(np.asarray(p, dtype=float), (tri.shape[0], 2))
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]

    def cross(u, v):
        return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]

    s1, s2, s3 = cross(b - a, p - a), cross(c - b, p - b), cross(a - c, p - c)
    inside = ((s1 >= 0) & (s2 >= 0) & (s3 >= 0)) | ((s1 <= 0) & (s2 <= 0) & (s3 <= 0))

    def seg(u, v):
        d = v - u
        t = np.clip(np.einsum("ij,ij->i", p - u, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300), 0, 1)
        return np.linalg.norm(p - (u + t[:, None] * d), axis=1)

    dist = np.minimum(np.minimum(seg(a, b), seg(b, c)), seg(c, a))
    return np.where(inside, 0.0, dist)


def duffy_rectangle(corner, opposite, order):
    """Duffy rule on the axis-aligned rectangle spanned by ``corner`` and ``opposite``, singular at ``corner``.

    The rectangle is cut along its diagonal; each triangle is mapped from the unit square by
    ``X = hx u, Y = hy u v`` (resp. ``X = hx u v, Y = hy u``), Jacobian ``|hx hy| u``, and integrated by an
    ``order x order`` Gauss-Legendre rule. Integrands with an ``r * Theta(theta)`` kink at ``corner``
    become smooth in ``(u, v)``.

    Parameters
    ----------
    corner, opposite : (float, float)
    order : int

    Returns
    -------
    points : ndarray, shape (2 * order**2, 2)
    weights : ndarray, shape (2 * order**2,)
    """
    c = np.asarray(corner, dtype=float).reshape(2)
    hx, hy = np.asarray(opposite, dtype=float).reshape(2) - c
    g, w = _leggauss(int(order))
    g = 0.5 * (g + 1.0)
    w = 0.5 * w
    u, v = np.meshgrid(g, g, indexing="ij")
    wu = np.outer(w, w) * u * abs(hx * hy)
    u, v, wu = u.ravel(), v.ravel(), wu.ravel()
    p1 = np.stack([c[0] + hx * u, c[1] + hy * u * v], axis=1)
    p2 = np.stack([c[0] + hx * u * v, c[1] + hy * u], axis=1)
    return np.concatenate([p1, p2]), np.concatenate([wu, wu])


class Ellipse:
    """A closed, axis-aligned or rotated ellipse.

    Parameters
    ----------
    center : (float, float)
    semi_axes : (float, float)
        Semi-axes along the ellipse's own x and y directions (both > 0).
    angle : float, optional
        Rotation of the ellipse's x axis from the global x axis, radians.
    n_radial, n_angular : int, optional
        Gauss-Legendre nodes in the radius and trapezoid nodes in the angle of the polar rule. The defaults reach
        <= 1e-10 relative error on smooth integrands (the trapezoid rule is spectral for periodic ones).
    """

    def __init__(self, *, center, semi_axes, angle=0.0, n_radial=48, n_angular=160):
        self.center = np.asarray(center, dtype=float).reshape(2)
        self.semi_axes = np.asarray(semi_axes, dtype=float).reshape(2)
        if not np.all(np.isfinite(self.center)) or not np.all(np.isfinite(self.semi_axes)):
            raise ValueError("Ellipse: center and semi_axes must be finite")
        if np.any(self.semi_axes <= 0):
            raise ValueError(f"Ellipse: semi_axes must be > 0, got {tuple(self.semi_axes)}")
        self.angle = float(angle)
        c, s = np.cos(self.angle), np.sin(self.angle)
        self._rot = np.array([[c, -s], [s, c]])  # ellipse frame -> global
        self.n_radial = int(n_radial)
        self.n_angular = int(n_angular)

    def __repr__(self):
        return f"Ellipse(center={tuple(self.center)}, semi_axes={tuple(self.semi_axes)}, angle={self.angle})"

    @property
    def area(self):
        return float(np.pi * self.semi_axes[0] * self.semi_axes[1])

    @property
    def bounds(self):
        ax, ay = self.semi_axes
        c, s = np.cos(self.angle), np.sin(self.angle)
        hx = np.hypot(ax * c, ay * s)
        hy = np.hypot(ax * s, ay * c)
        return (self.center[0] - hx, self.center[0] + hx, self.center[1] - hy, self.center[1] + hy)

    def _to_unit(self, xy):
        """Affine map taking the ellipse to the unit disc (global -> normalised ellipse frame)."""
        xy = np.asarray(xy, dtype=float)
        local = (xy - self.center) @ self._rot  # rotate into the ellipse frame
        return local / self.semi_axes

    def contains(self, xy):
        u = self._to_unit(np.atleast_2d(xy))
        return np.einsum("...i,...i->...", u, u) <= 1.0

    def quadrature(self, center=None):
        """Polar rule, optionally centred on an interior point (e.g. an RBF centre, where the integrand kinks).

        Parameters
        ----------
        center : (float, float), optional
            Pole of the polar rule; must lie inside the ellipse. Default: the ellipse's centre.

        Returns
        -------
        points : ndarray, shape (n_radial * n_angular, 2)
        weights : ndarray, shape (n_radial * n_angular,)
        """
        xg, wg = _leggauss(self.n_radial)
        t = 0.5 * (xg + 1.0)
        wt = 0.5 * wg
        theta = 2 * np.pi * np.arange(self.n_angular) / self.n_angular
        dirs = np.stack([np.cos(theta), np.sin(theta)], axis=1)  # unit-disc frame
        if center is None:
            pole = np.zeros(2)
        else:
            pole = self._to_unit(np.asarray(center, dtype=float).reshape(1, 2))[0]
            if pole @ pole > 1.0:
                raise ValueError("Ellipse.quadrature: center must lie inside the ellipse")
        # distance from the pole to the unit circle along each direction
        pd = dirs @ pole
        rho = -pd + np.sqrt(pd**2 + 1.0 - pole @ pole)
        r = t[:, None] * rho[None, :]  # (nr, na)
        pts_unit = pole + r[..., None] * dirs[None, :, :]
        w = (wt[:, None] * rho[None, :]) * r * (2 * np.pi / self.n_angular)
        jac = self.semi_axes[0] * self.semi_axes[1]
        pts = (pts_unit.reshape(-1, 2) * self.semi_axes) @ self._rot.T + self.center
        return pts, (w * jac).reshape(-1)

    def meets_triangles(self, tri):
        """Exact: the affine map to the unit disc keeps intersections, so test distance(0, tri') <= 1."""
        tri = np.asarray(tri, dtype=float)
        tu = self._to_unit(tri.reshape(-1, 2)).reshape(tri.shape)
        return point_triangle_distance(np.zeros(2), tu) <= 1.0


class CellRegion:
    """A hole made of square grid cells (the pipeline's holes).

    Parameters
    ----------
    mask : array_like of bool, shape (ny, nx)
        ``mask[iy, ix]`` is True for a cell of the region. Cell ``(iy, ix)`` covers
        ``[x0 + ix*h, x0 + (ix+1)*h] x [y0 + iy*h, y0 + (iy+1)*h]``.
    origin : (float, float)
        ``(x0, y0)``, the lower-left corner of cell ``(0, 0)``.
    cell_size : float
        ``h`` > 0.
    order : int, optional
        Gauss-Legendre nodes per direction per cell (exact for polynomials of degree 2*order-1 per cell).
    """

    def __init__(self, mask, *, origin, cell_size, order=4):
        self.mask = np.asarray(mask, dtype=bool)
        if self.mask.ndim != 2:
            raise ValueError(f"CellRegion: mask must be 2-D, got shape {self.mask.shape}")
        if not self.mask.any():
            raise ValueError("CellRegion: mask has no cell")
        self.origin = np.asarray(origin, dtype=float).reshape(2)
        self.cell_size = float(cell_size)
        if not self.cell_size > 0:
            raise ValueError(f"CellRegion: cell_size must be > 0, got {cell_size}")
        self.order = int(order)

    def __repr__(self):
        return f"CellRegion(cells={int(self.mask.sum())}, origin={tuple(self.origin)}, cell_size={self.cell_size})"

    @property
    def area(self):
        return float(self.mask.sum()) * self.cell_size**2

    @property
    def cells(self):
        """(iy, ix) of every cell, shape (K, 2), in row-major order."""
        return np.argwhere(self.mask)

    @property
    def cell_centers(self):
        """Centres of the cells, shape (K, 2), same order as ``cells``."""
        iy, ix = self.cells.T
        return np.stack([self.origin[0] + (ix + 0.5) * self.cell_size,
                         self.origin[1] + (iy + 0.5) * self.cell_size], axis=1)

    @property
    def bounds(self):
        iy, ix = self.cells.T
        h = self.cell_size
        return (self.origin[0] + ix.min() * h, self.origin[0] + (ix.max() + 1) * h,
                self.origin[1] + iy.min() * h, self.origin[1] + (iy.max() + 1) * h)

    def contains(self, xy):
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        ix = np.floor((xy[:, 0] - self.origin[0]) / self.cell_size).astype(np.int64)
        iy = np.floor((xy[:, 1] - self.origin[1]) / self.cell_size).astype(np.int64)
        ny, nx = self.mask.shape
        ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        out = np.zeros(len(xy), dtype=bool)
        out[ok] = self.mask[iy[ok], ix[ok]]
        return out

    def quadrature(self, center=None, *, center_order=None):
        """Tensor Gauss-Legendre rule per cell, optionally split at an interior point.

        Parameters
        ----------
        center : (float, float), optional
            A point where the integrand kinks (e.g. an RBF centre). Every cell whose closed square holds it is
            cut at the point into up to four rectangles with the point at a corner, and each rectangle is
            integrated by the Duffy transform (two triangles, ``q x q`` Gauss each), which makes a
            ``r * Theta(theta)`` kink at the corner smooth. The neighbouring cells (closer than one cell size)
            are cut into 4 x 4 sub-cells with the order-``q`` rule; all other cells get order
            ``max(order, 6)``. The point may also lie outside the region (a kink just outside). Measured:
            ~1e-13 relative on a tension kernel centred in a cell of a 4 x 4-cell square (plain order 4: 5e-9).
        center_order : int, optional
            ``q`` of the Duffy rule; default ``max(order, 8)``.

        Returns
        -------
        points : ndarray, shape (P, 2)
            ``P = K * order**2`` without ``center``.
        weights : ndarray, shape (P,)
        """
        g, w = _leggauss(self.order)
        g = 0.5 * (g + 1.0)
        w = 0.5 * w
        gx, gy = np.meshgrid(g, g, indexing="xy")
        wxy = np.outer(w, w).reshape(-1) * self.cell_size**2
        corners = self.cell_centers - 0.5 * self.cell_size  # (K, 2)
        if center is not None:
            c = np.asarray(center, dtype=float).reshape(2)
            h = self.cell_size
            tol = 1e-12 * h
            q = int(center_order) if center_order is not None else max(self.order, 8)
            extra_p, extra_w = [], []
            hold = np.all((corners <= c + tol) & (corners + h >= c - tol), axis=1)
            for lo in corners[hold]:
                for ox in (lo[0], lo[0] + h):
                    for oy in (lo[1], lo[1] + h):
                        if abs(ox - c[0]) > tol and abs(oy - c[1]) > tol:
                            p_, w_ = duffy_rectangle(c, (ox, oy), q)
                            extra_p.append(p_)
                            extra_w.append(w_)
            # neighbours (Chebyshev gap to the point < h): analytic there, but the kink may sit just outside
            gap = np.max(np.maximum(np.maximum(corners - c, c - (corners + h)), 0.0), axis=1)
            near = (~hold) & (gap < h)
            if near.any():
                gs, ws = _leggauss(q)
                t = ((np.arange(4)[:, None] + 0.5 * (gs[None, :] + 1.0)) / 4.0).ravel()
                wt = np.tile(0.5 * ws, 4) / 4.0
                tx, ty = np.meshgrid(t, t, indexing="xy")
                offs_n = np.stack([tx.ravel(), ty.ravel()], axis=1) * h
                w_n = np.outer(wt, wt).ravel() * h * h
                extra_p.append((corners[near][:, None, :] + offs_n[None]).reshape(-1, 2))
                extra_w.append(np.tile(w_n, int(near.sum())))
            # all other cells: at least order 6 (order 4 leaves ~3e-10 on a tension kernel two cells away)
            far = corners[~(hold | near)]
            gf, wf = _leggauss(max(self.order, 6))
            gf = 0.5 * (gf + 1.0)
            wf = 0.5 * wf
            fx, fy = np.meshgrid(gf, gf, indexing="xy")
            offs_f = np.stack([fx.reshape(-1), fy.reshape(-1)], axis=1) * h
            pts = (far[:, None, :] + offs_f[None, :, :]).reshape(-1, 2)
            wfar = np.tile(np.outer(wf, wf).reshape(-1) * h * h, len(far))
            return np.concatenate([pts] + extra_p, axis=0), np.concatenate([wfar] + extra_w)
        offs = np.stack([gx.reshape(-1), gy.reshape(-1)], axis=1) * self.cell_size  # (q*q, 2)
        pts = (corners[:, None, :] + offs[None, :, :]).reshape(-1, 2)
        return pts, np.tile(wxy, len(corners))

    def meets_triangles(self, tri):
        """Exact separating-axis test of each closed triangle against the closed cells of the region."""
        tri = np.asarray(tri, dtype=float).reshape(-1, 3, 2)
        h = self.cell_size
        ny, nx = self.mask.shape
        out = np.zeros(len(tri), dtype=bool)
        if not len(tri):
            return out
        # (triangle, cell) pairs only for the cells near each triangle's bounding box (a cell of margin), all
        # tested at once: every cell against every triangle, a triangle at a time, was half a second on a large
        # hole
        vmins, vmaxs = tri.min(axis=1), tri.max(axis=1)
        i_lo = np.clip(np.floor((vmins - self.origin) / h).astype(np.int64) - 1, 0, [nx, ny])
        i_hi = np.clip(np.floor((vmaxs - self.origin) / h).astype(np.int64) + 2, 0, [nx, ny])
        span = i_hi - i_lo
        pair_t, pair_x, pair_y = [], [], []
        for dy in range(int(span[:, 1].max())):
            for dx in range(int(span[:, 0].max())):
                ok = (dx < span[:, 0]) & (dy < span[:, 1])
                t = np.flatnonzero(ok)
                ix, iy = i_lo[t, 0] + dx, i_lo[t, 1] + dy
                hit = self.mask[iy, ix]
                pair_t.append(t[hit])
                pair_x.append(ix[hit])
                pair_y.append(iy[hit])
        t = np.concatenate(pair_t)
        lo = self.origin + np.c_[np.concatenate(pair_x), np.concatenate(pair_y)] * h
        cand = np.all(lo <= vmaxs[t], axis=1) & np.all(lo + h >= vmins[t], axis=1)
        t, lo = t[cand], lo[cand]
        v = tri[t]  # (P, 3, 2)
        corners = np.stack([lo, lo + [h, 0], lo + [h, h], lo + [0, h]], axis=1)  # (P, 4, 2)
        separated = np.zeros(len(t), dtype=bool)
        for k in range(3):
            e = v[:, (k + 1) % 3] - v[:, k]
            n = np.stack([-e[:, 1], e[:, 0]], axis=1)  # (P, 2)
            tp = (v @ n[:, :, None])[..., 0]
            cp = (corners @ n[:, :, None])[..., 0]
            separated |= (cp.max(axis=1) < tp.min(axis=1)) | (cp.min(axis=1) > tp.max(axis=1))
        out[t[~separated]] = True
        return out
