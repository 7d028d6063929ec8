"""Synthetic 2-D point clouds with known holes, for the tests and the benchmark of
:mod:`stages.detect.sampling`.

Every generator returns ``(xy, holes)``: points (N, 2) and the list of :class:`Shape` that were cut out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Shape:
    """A removed region: ``kind`` in {'disc', 'ellipse', 'rect'}; ``size`` = (radius,) / (a, b) / (w, h)."""

    kind: str
    center: tuple
    size: tuple
    angle: float = 0.0

    @property
    def area(self):
        if self.kind == "disc":
            return float(np.pi * self.size[0] ** 2)
        if self.kind == "ellipse":
            return float(np.pi * self.size[0] * self.size[1])
        return float(self.size[0] * self.size[1])

    @property
    def radius(self):
        """Radius of the largest inscribed disc (the size that decides detectability)."""
        if self.kind == "disc":
            return float(self.size[0])
        return float(min(self.size)) / (1.0 if self.kind == "ellipse" else 2.0)

    def contains(self, xy):
        c, s = np.cos(self.angle), np.sin(self.angle)
        d = np.asarray(xy, dtype=float) - np.asarray(self.center, dtype=float)
        u = d[:, 0] * c + d[:, 1] * s
        v = -d[:, 0] * s + d[:, 1] * c
        if self.kind == "disc":
            return u * u + v * v < self.size[0] ** 2
        if self.kind == "ellipse":
            return (u / self.size[0]) ** 2 + (v / self.size[1]) ** 2 < 1.0
        return (np.abs(u) < self.size[0] / 2) & (np.abs(v) < self.size[1] / 2)


def cut(xy, shapes):
    """Remove the points inside any of ``shapes`` (remembers the uncut cloud for :func:`voronoi_areas`)."""
    keep = np.ones(len(xy), dtype=bool)
    if len(shapes) > 8:  # many shapes: test only the points near each (k-d tree)
        from scipy.spatial import cKDTree
        tree = cKDTree(xy)
        for sh in shapes:
            r = float(np.hypot(*sh.size)) if sh.kind == "rect" else float(max(sh.size))
            near = np.asarray(tree.query_ball_point(sh.center, r * 1.01), dtype=np.int64)
            if len(near):
                keep[near[sh.contains(xy[near])]] = False
    else:
        for sh in shapes:
            keep &= ~sh.contains(xy)
    _LAST["full"] = xy
    return xy[keep]


_LAST = {}


def voronoi_areas(shapes, full=None, *, per_nn=4.0):
    """Per shape: the area of the places whose nearest point of the *uncut* cloud was removed by the shape (the
    area of the removed points' Voronoi cells -- what the sampling can resolve), on a raster of 1/``per_nn``
    of the removed points' nearest-neighbour distance. Uses the last cloud cut by :func:`cut` by default."""
    from scipy.spatial import cKDTree
    full = _LAST["full"] if full is None else full
    tree = cKDTree(full)
    out = []
    for sh in shapes:
        c = np.asarray(sh.center, dtype=float)
        r = max(sh.size) * (1.0 if sh.kind != "rect" else 0.75)
        near = np.asarray(tree.query_ball_point(c, r * 1.5 + 1e-9), dtype=np.int64)
        removed = near[sh.contains(full[near])] if len(near) else near
        if len(removed) == 0:
            out.append(0.0)
            continue
        d_nn = tree.query(full[removed], k=2)[0][:, 1]
        h = float(np.median(d_nn)) / per_nn
        ext = r * 1.5 + 4 * float(np.max(d_nn))
        g = np.arange(-ext, ext, h) + h / 2
        X, Y = np.meshgrid(g + c[0], g + c[1])
        _, idx = tree.query(np.c_[X.ravel(), Y.ravel()])
        out.append(float(sh.contains(full[idx]).sum()) * h * h)
    return np.array(out)


def poisson(n, shapes, *, seed, extent=None, offset=(0.0, 0.0)):
    """``n`` uniform random points in the square [0, extent]^2 (default extent sqrt(n): density 1, spacing 1)."""
    rng = np.random.default_rng(seed)
    extent = np.sqrt(n) if extent is None else extent
    xy = rng.random((n, 2)) * extent + np.asarray(offset)
    return cut(xy, shapes), shapes


def density_step(n_right, shapes, *, seed, factor=4.0, width=None):
    """Rectangle [0, 2W] x [0, W]: right half density 1, left half density ``factor``."""
    rng = np.random.default_rng(seed)
    w = np.sqrt(n_right) if width is None else width
    n_left = int(round(n_right * factor))
    left = rng.random((n_left, 2)) * w
    right = rng.random((n_right, 2)) * w + np.array([w, 0.0])
    return cut(np.concatenate([left, right]), shapes), shapes


def falloff(n, shapes, *, seed, ratio=8.0):
    """Density falling smoothly with x (range fall-off): rho(x) ~ 1 / (1 + k x / L)^2 on [0, L]^2 with
    k = sqrt(ratio) - 1, so the spacing grows linearly by sqrt(ratio) across the cloud (1 at the sparse edge)."""
    rng = np.random.default_rng(seed)
    k = np.sqrt(ratio) - 1.0
    extent = falloff_extent(n, ratio)
    u = rng.random(n)
    t = u / (1 + k - k * u)  # inverse CDF of the density ~ 1 / (1 + k t)^2, t in [0, 1]
    xy = np.c_[t * extent, rng.random(n) * extent]
    return cut(xy, shapes), shapes


def falloff_spacing(x, *, n, ratio=8.0):
    """Local spacing 1/sqrt(rho) of :func:`falloff` at x: 1/sqrt(ratio) at x = 0, growing linearly to 1."""
    k = np.sqrt(ratio) - 1.0
    return (1 + k * np.asarray(x) / falloff_extent(n, ratio)) / np.sqrt(ratio)


def falloff_extent(n, ratio=8.0):
    return float(np.sqrt(n * np.sqrt(ratio) / ratio))


def scanlines(shapes, *, seed, along=1.0, across=5.0, length=2000.0, lines=160, jitter=0.1, overlap=0.4,
              phase=0.37):
    """Two swaths of parallel scanlines along x: points every ``along`` on lines ``across`` apart, jittered
    uniformly by +-``jitter`` x along along the line and normally by ``jitter`` x along across it. Swath 2 is
    shifted up by (1 - overlap) x its width plus ``phase`` x across, so the overlap has twice the density and
    lines that do not coincide."""
    rng = np.random.default_rng(seed)
    xs = np.arange(0.0, length, along)
    out = []
    for k in range(2):
        y0 = k * (1 - overlap) * lines * across + k * phase * across
        ys = y0 + np.arange(lines) * across
        X, Y = np.meshgrid(xs, ys)
        X = X.ravel() + rng.uniform(-jitter, jitter, X.size) * along
        Y = Y.ravel() + rng.normal(0.0, jitter * along, Y.size)
        out.append(np.c_[X, Y])
    return cut(np.concatenate(out), shapes), shapes


def jittered_grid(nx, ny, shapes, *, seed, pitch=1.0, jitter=0.15, origin=(0.0, 0.0)):
    """Grid nodes displaced uniformly by up to +-``jitter`` x pitch in x and y."""
    rng = np.random.default_rng(seed)
    X, Y = np.meshgrid(np.arange(nx) * pitch, np.arange(ny) * pitch)
    xy = np.c_[X.ravel(), Y.ravel()] + np.asarray(origin)
    xy = xy + rng.uniform(-jitter, jitter, xy.shape) * pitch
    return cut(xy, shapes), shapes


def exact_grid(nx, ny, removed_blocks, *, pitch=500.0, origin=(1_234_000.0, 5_678_000.0)):
    """Exact grid (a DEM's nodes); ``removed_blocks`` = list of (i0, j0, ni, nj) node blocks removed.
    Returns (xy, shapes) with each block's shape = its nodes' Voronoi rectangle (ni x nj pitches)."""
    X, Y = np.meshgrid(np.arange(nx), np.arange(ny))
    keep = np.ones(X.shape, dtype=bool)
    shapes = []
    for i0, j0, ni, nj in removed_blocks:
        keep[j0:j0 + nj, i0:i0 + ni] = False
        cx = origin[0] + (i0 + (ni - 1) / 2) * pitch
        cy = origin[1] + (j0 + (nj - 1) / 2) * pitch
        shapes.append(Shape("rect", (cx, cy), (ni * pitch, nj * pitch)))
    xy = np.c_[origin[0] + X[keep] * pitch, origin[1] + Y[keep] * pitch]
    return xy, shapes


def match(result, shapes):  # noqa: C901
    """Match detected holes to true shapes.

    Returns ``found`` (list of hole id or 0 per shape), ``area_ratio`` (per shape, NaN when missed) and
    ``false`` (ids of detected holes that match no shape). A detected hole matches a shape when the cell at the
    shape's centre belongs to it, or else when most of the hole's cells lie inside the shape.
    """
    lab = result.labels
    ny, nx = lab.shape
    found, ratio = [], []
    used = set()
    for sh in shapes:
        ij = result.cell_of(np.array([sh.center]))[0]
        k = 0
        if 0 <= ij[0] < ny and 0 <= ij[1] < nx:
            k = int(lab[ij[0], ij[1]])
        if k == 0:
            # centre not in a hole: look for a hole whose cells lie mostly inside the shape
            x0, x1, y0, y1 = (sh.center[0] - 2 * max(sh.size), sh.center[0] + 2 * max(sh.size),
                              sh.center[1] - 2 * max(sh.size), sh.center[1] + 2 * max(sh.size))
            (i0, j0), (i1, j1) = result.cell_of(np.array([[x0, y0], [x1, y1]]))
            i0, j0, i1, j1 = max(i0, 0), max(j0, 0), min(i1 + 1, ny), min(j1 + 1, nx)
            sub = lab[i0:i1, j0:j1]
            cand = np.unique(sub[sub > 0])
            for c in cand:
                rr, cc = np.nonzero(sub == c)
                ctr = result.cell_centers(rr + i0, cc + j0)
                if sh.contains(ctr).mean() > 0.5:
                    k = int(c)
                    break
        found.append(k)
        if k:
            used.add(k)
            ratio.append(result.area[k - 1] / sh.area)
        else:
            ratio.append(np.nan)
    false = [k for k in range(1, result.n_holes + 1) if k not in used]
    return found, np.array(ratio), false


# ----------------------------------------------------------------------------------------------------------------
# 3-D object clouds (for stages/detect/boundary.py): every generator returns ``(points, balls)``, points (N, 3) at
# local spacing ~1 (one point per unit area) and the balls cut out, each ``(centre (3,), radius)`` with the centre
# on the surface. ``noise`` is the standard deviation of a displacement along the surface normal.


def cut_balls(points, balls, *, normals=None):
    """Remove the points within any ball ``(centre, radius)``; with ``normals`` also return the kept normals."""
    from scipy.spatial import cKDTree
    keep = np.ones(len(points), dtype=bool)
    tree = cKDTree(points)
    for c, r in balls:
        keep[np.asarray(tree.query_ball_point(np.asarray(c, dtype=float), float(r)), dtype=np.int64)] = False
    if normals is None:
        return points[keep]
    return points[keep], normals[keep]


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def sphere_cloud(n, holes, *, seed, sampling="poisson", noise=0.1, jitter=0.3):
    """``n`` points on a sphere of area ``n`` (radius sqrt(n / 4 pi)); ``holes`` = list of (direction (3,), ball
    radius). ``sampling``: 'poisson' (uniform random) or 'jittered' (a Fibonacci lattice -- a near-hexagonal grid
    on the sphere -- each point moved tangentially by up to +-``jitter`` spacing in each direction)."""
    rng = np.random.default_rng(seed)
    R = float(np.sqrt(n / (4 * np.pi)))
    if sampling == "poisson":
        u = _unit(rng.normal(size=(n, 3)))
    elif sampling == "jittered":
        i = np.arange(n) + 0.5
        z = 1 - 2 * i / n
        phi = np.pi * (1 + 5 ** 0.5) * i
        rxy = np.sqrt(1 - z * z)
        u = np.c_[rxy * np.cos(phi), rxy * np.sin(phi), z]
        a = np.where((np.abs(u[:, 0]) < 0.9)[:, None], [1.0, 0, 0], [0, 1.0, 0])
        e1 = _unit(np.cross(u, a))
        e2 = np.cross(u, e1)
        sh = rng.uniform(-jitter, jitter, (n, 2))
        u = _unit(u + (sh[:, :1] * e1 + sh[:, 1:] * e2) / R)
    else:
        raise ValueError(f"unknown sampling {sampling!r}")
    pts = u * (R + noise * rng.normal(size=(n, 1)))
    balls = [(_unit(d) * R, float(r)) for d, r in holes]
    return cut_balls(pts, balls), balls


def torus_cloud(n, holes, *, seed, ratio=3.0, noise=0.1):
    """``n`` uniform random points on a torus of area ``n`` (tube radius = major radius / ``ratio``), axis z;
    ``holes`` = list of (u, v, ball radius) at angles u (around the axis) and v (around the tube, 0 = outer
    equator)."""
    rng = np.random.default_rng(seed)
    Rm = float(np.sqrt(ratio * n / (4 * np.pi ** 2)))
    r = Rm / ratio
    u = rng.uniform(0, 2 * np.pi, 3 * n)
    v = rng.uniform(0, 2 * np.pi, 3 * n)
    keep = rng.uniform(0, 1, 3 * n) < (Rm + r * np.cos(v)) / (Rm + r)  # area density ~ (R + r cos v)
    u, v = u[keep][:n], v[keep][:n]

    def surf(u, v, dr=0.0):
        rr = r + dr
        return np.c_[(Rm + rr * np.cos(v)) * np.cos(u), (Rm + rr * np.cos(v)) * np.sin(u), rr * np.sin(v)]

    pts = surf(u, v, noise * rng.normal(size=len(u)))
    balls = [(surf(np.array([hu]), np.array([hv]))[0], float(br)) for hu, hv, br in holes]
    return cut_balls(pts, balls), balls


def curved_sheet_cloud(nx, ny, holes, *, seed, bend=0.5, jitter=0.15, noise=0.1):
    """An open range-scan-like patch: a jittered ``nx`` x ``ny`` grid of pitch 1 wrapped isometrically onto a
    cylinder (axis y) so that it turns through ``bend`` radians across x; ``holes`` = list of (i, j, ball radius)
    at grid coordinates. Returns (points, balls)."""
    rng = np.random.default_rng(seed)
    X, Y = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float))
    xy = np.c_[X.ravel(), Y.ravel()] + rng.uniform(-jitter, jitter, (nx * ny, 2))
    Rc = nx / bend

    def surf(x, y, dz=0.0):
        a = (x - nx / 2) / Rc
        rr = Rc - dz
        return np.c_[rr * np.sin(a), y, Rc - rr * np.cos(a)]

    pts = surf(xy[:, 0], xy[:, 1], noise * rng.normal(size=len(xy)))
    balls = [(surf(np.array([i]), np.array([j]))[0], float(br)) for i, j, br in holes]
    return cut_balls(pts, balls), balls


def slab_cloud(nx, ny, holes, *, seed, thickness=2.0, sampling="poisson", noise=0.1, jitter=0.15):
    """A thin part: the two faces z = 0 and z = ``thickness`` of a slab, ``nx`` x ``ny`` each (points at density 1,
    Poisson or a jittered grid), no side walls; ``holes`` = list of (x, y, z, ball radius). Returns
    (points, balls)."""
    rng = np.random.default_rng(seed)
    faces = []
    for z in (0.0, thickness):
        if sampling == "poisson":
            xy = rng.random((nx * ny, 2)) * [nx, ny]
        else:
            X, Y = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float))
            xy = np.c_[X.ravel(), Y.ravel()] + rng.uniform(-jitter, jitter, (nx * ny, 2))
        faces.append(np.c_[xy, z + noise * rng.normal(size=len(xy))])
    pts = np.concatenate(faces)
    balls = [(np.array([x, y, z], dtype=float), float(br)) for x, y, z, br in holes]
    return cut_balls(pts, balls), balls


def density_step_sphere_cloud(n, holes, *, seed, factor=4.0, noise=0.1):
    """A Poisson sphere ``factor`` times denser for z > 0 than for z < 0 (a density step at the equator, like the
    overlap of two scans): ``n`` points before thinning the south (radius sqrt(n / 4 pi): spacing 1 in the north,
    sqrt(factor) in the south); ``holes`` as for :func:`sphere_cloud`."""
    rng = np.random.default_rng(seed + 1)
    pts, balls = sphere_cloud(n, [], seed=seed, noise=noise)
    pts = pts[(pts[:, 2] > 0) | (rng.random(len(pts)) < 1.0 / factor)]
    R = float(np.sqrt(n / (4 * np.pi)))
    balls = [(_unit(d) * R, float(r)) for d, r in holes]
    return cut_balls(pts, balls), balls


def scanline_sheet_cloud(holes, *, seed, along=1.0, across=3.0, size=400.0, sag=0.0005, jitter=0.1, noise=0.1):
    """An open range-scan patch sampled in scanlines: points every ``along`` on lines ``across`` apart (jittered by
    +-``jitter`` along and ``jitter`` (normal) across), on the bowl z = sag (x - size/2)^2; ``holes`` = list of
    (x, y, ball radius). Returns (points, balls)."""
    rng = np.random.default_rng(seed)
    X, Y = np.meshgrid(np.arange(0.0, size, along), np.arange(0.0, size, across))
    xy = np.c_[X.ravel(), Y.ravel()]
    xy = xy + np.c_[rng.uniform(-jitter, jitter, len(xy)) * along, rng.normal(0.0, jitter, len(xy)) * along]
    pts = np.c_[xy, noise * rng.normal(size=len(xy)) + sag * (xy[:, 0] - size / 2) ** 2]
    balls = [(np.array([x, y, sag * (x - size / 2) ** 2]), float(r)) for x, y, r in holes]
    return cut_balls(pts, balls), balls


def cube_cloud(side, holes, *, seed, noise=0.1):
    """Uniform random points on the 6 faces of the cube [0, side]^3 (sharp edges and corners; ``6 side^2`` points,
    spacing 1); ``holes`` = list of (centre on a face (3,), ball radius). Returns (points, balls)."""
    rng = np.random.default_rng(seed)
    n = int(6 * side * side)
    face = rng.integers(0, 6, n)
    uv = rng.random((n, 2)) * side
    pts = np.empty((n, 3))
    axis, level = face // 2, (face % 2) * float(side)
    for a in range(3):
        m = axis == a
        o = [i for i in range(3) if i != a]
        pts[m, a] = level[m] + noise * rng.normal(size=int(m.sum()))
        pts[m, o[0]], pts[m, o[1]] = uv[m, 0], uv[m, 1]
    balls = [(np.asarray(c, dtype=float), float(r)) for c, r in holes]
    return cut_balls(pts, balls), balls
