"""``project``: fit a frame and bin the scan into a height field."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from stages.base import Option, Stage
from stages.blocks import column_bounds, cores, for_blocks
from stages.types import Frame, HeightField, Scan
from stages.validate import auto_or, boolean, choice, number, vector3

__all__ = ["Project", "frame_from_normal", "fit_plane_frame", "axis_frame", "normal_frame", "median_spacing",
           "bin_heights", "folded_fraction", "face_coverage", "footprint_alignment", "aligned_to_footprint"]

_AGGREGATES = ("mean", "median", "min", "max")
_SAMPLE = 200_000  # points used to fit the frame: a plane is well determined long before that


def frame_from_normal(normal, origin):
    """Right-handed frame with local z = ``normal``; local x is the scan x axis projected on the plane (the scan
    y axis when the normal is close to x), so nearly equal normals give nearly equal frames."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    axis = np.eye(3)[0 if abs(n[0]) < 0.9 else 1]
    x = axis - (axis @ n) * n
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    return Frame(rotation=np.stack([x, y, n]), origin=origin)


def _sample(points, size, seed=0, *, drawn=None):
    """About ``size`` random rows (drawn with replacement: a permutation of 10 M rows costs more than the fit); the
    same rows for every array of the same length. ``drawn``: those rows, when the caller has them already (a
    gather of 200 k rows from 10 M costs 30 ms, and :class:`Project` needs them five times)."""
    if drawn is not None:
        return drawn
    if len(points) <= size:
        return points
    return points[_sorted_unique(np.random.default_rng(seed).integers(0, len(points), size=size))]


def _sorted_unique(a):
    """``np.unique`` of a 1-D integer array, by a sort (numpy 2's hash-based unique is 25x slower here)."""
    a = np.sort(a)
    keep = np.empty(len(a), dtype=bool)
    keep[:1] = True
    np.not_equal(a[1:], a[:-1], out=keep[1:])
    return a[keep]


def axis_frame(points, axis, *, drawn=None):
    """Frame whose height is the scan axis ``x``, ``y`` or ``z`` (local xy a cyclic permutation of the others).
    ``drawn``: as for :func:`fit_plane_frame`."""
    perm = {"x": (1, 2, 0), "y": (2, 0, 1), "z": (0, 1, 2)}[axis]
    origin = np.median(_sample(points, _SAMPLE, drawn=drawn), axis=0)
    return Frame(rotation=np.eye(3)[list(perm)], origin=origin)


def normal_frame(points, normal, *, drawn=None):
    """Frame whose height is along an explicit normal (3,). ``drawn``: as for :func:`fit_plane_frame`."""
    return frame_from_normal(normal, np.median(_sample(points, _SAMPLE, drawn=drawn), axis=0))


#: a fitted frame is turned in its plane when the footprint's tightest rectangle covers less than this share of its
#: box along the frame's axes (a swath at 45 degrees: 0.5): the grid, and every pass over its cells, shrinks with it
ALIGN_GAIN = 0.85


def footprint_alignment(xy):
    """The in-plane angle that turns 2-D points' tightest bounding rectangle to the axes.

    The rectangle of least area around the points' convex hull has a side along one of the hull's edges (rotating
    calipers): each edge direction is tried.

    Parameters
    ----------
    xy : ndarray, shape (N, 2)

    Returns
    -------
    angle : float
        Radians in [0, pi/2): new coordinates ``(x cos a + y sin a, -x sin a + y cos a)`` put the rectangle's sides
        along the axes.
    ratio : float
        The rectangle's area over the axis-aligned box's (1.0 when the points span no area).
    """
    from scipy.spatial import ConvexHull, QhullError

    xy = np.asarray(xy, dtype=np.float64)
    box = float(np.prod(np.ptp(xy, axis=0))) if len(xy) else 0.0
    if not box > 0:
        return 0.0, 1.0
    try:
        hull = xy[ConvexHull(xy).vertices]
    except QhullError:
        return 0.0, 1.0
    edge = np.roll(hull, -1, axis=0) - hull
    angles = np.unique(np.mod(np.arctan2(edge[:, 1], edge[:, 0]), np.pi / 2))
    c, s = np.cos(angles), np.sin(angles)
    u = hull[:, 0, None] * c + hull[:, 1, None] * s  # (hull vertices, angles)
    v = -hull[:, 0, None] * s + hull[:, 1, None] * c
    area = np.ptp(u, axis=0) * np.ptp(v, axis=0)
    best = int(np.argmin(area))
    return float(angles[best]), float(area[best] / box)


def aligned_to_footprint(frame, points, *, drawn=None):
    """``frame`` turned in its plane so that the points' footprint's tightest rectangle lies along its axes, where
    that shrinks the footprint's box below :data:`ALIGN_GAIN` of what it is; else ``frame`` itself. ``drawn``: as
    for :func:`fit_plane_frame`."""
    angle, ratio = footprint_alignment(frame.to_local(_sample(points, _SAMPLE, drawn=drawn))[:, :2])
    if not ratio < ALIGN_GAIN:
        return frame
    c, s = np.cos(angle), np.sin(angle)
    turn = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return Frame(rotation=turn @ frame.rotation, origin=frame.origin)


def _lmeds_plane(q, *, trials=300, seed=0):
    """Least-median-of-squares plane through (K, 3) points from random triples: robust to < 50 % outliers and
    needs no threshold. Returns (unit normal, point on the plane)."""
    rng = np.random.default_rng(seed)
    sub = q[rng.choice(len(q), size=min(len(q), 5000), replace=False)]
    tri = sub[rng.integers(0, len(sub), size=(trials, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12 * max(float(np.abs(sub).max()), 1.0) ** 2
    if not ok.any():
        if not np.ptp(sub, axis=0).any():
            raise ValueError("all points are at the same spot: no plane to project onto")
        raise ValueError("all points are on a line: no plane to project onto")
    n, tri = n[ok] / norm[ok, None], tri[ok]
    # the residuals of each trial plane as a row: a median along rows is 25 % faster than down columns
    med = np.median(np.ascontiguousarray(np.abs(sub @ n.T - np.einsum("tj,tj->t", tri[:, 0], n)).T), axis=1)
    best = int(np.argmin(med))
    return n[best], tri[best, 0]


def fit_plane_frame(points, *, iterations=5, seed=0, drawn=None):
    """Best-fit plane: a least-median-of-squares start (robust to outliers), then PCA with iterative Tukey
    reweighting of the residuals.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    iterations : int
        Reweighting rounds.
    seed : int
        Of the random sample of ``points`` the fit works on.
    drawn : ndarray, shape (K, 3), optional
        That sample, when the caller has drawn it (``_sample(points, 200_000, seed)``).

    Returns
    -------
    Frame
        Local z along the plane normal, oriented to the +z (or largest) scan component; origin at the weighted
        centroid of the sample.

    Raises
    ------
    ValueError
        All points on a line.
    """
    p = _sample(points, _SAMPLE, seed, drawn=drawn)
    origin = np.median(p, axis=0)
    q = p - origin  # relative to a nearby point: no precision lost to georeferenced offsets
    normal, on_plane = _lmeds_plane(q, seed=seed)
    c = on_plane
    w = np.ones(len(q))
    for _ in range(iterations):
        r = (q - c) @ normal
        scale = 1.4826 * np.median(np.abs(r - np.median(r)))
        if not scale > 0:
            break
        u = r / (4.685 * 3 * scale)  # generous cut: only gross outliers lose weight, curved scans stay whole
        w = np.where(np.abs(u) < 1, (1 - u**2) ** 2, 0.0)
        if w.sum() < 3:
            w = np.ones(len(q))
            break
        c = np.average(q, axis=0, weights=w)
        d = (q - c) * np.sqrt(w)[:, None]
        _, _, vt = np.linalg.svd(d.T @ d)
        normal = vt[2]
    big = int(np.argmax(np.abs(normal)))
    if normal[2] < 0 if abs(normal[2]) > 1e-6 else normal[big] < 0:
        normal = -normal
    return frame_from_normal(normal, origin + np.average(q, axis=0, weights=w))


def folded_fraction(local, *, seed=0, sample=200_000, per_cell=12, drawn=None):
    """Fraction of the footprint where the scan holds more than one surface over the frame (not 2.5D).

    On a subsample, binned coarsely enough to hold ~``per_cell`` points a cell: a cell is folded when the
    heights it holds split in two groups with a gap wider than half their spread and than 3 cell sizes (a single
    sloped surface spreads evenly, a closed or overhanging object leaves a gap between its sheets).

    Parameters
    ----------
    local : ndarray, shape (N, 3)
    drawn : ndarray, shape (K, 3), optional
        The subsample, when the caller has drawn it (``_sample(local, sample, seed)``).

    Returns
    -------
    float in [0, 1]
    """
    q = _sample(local, sample, seed, drawn=drawn)
    lo, hi = q[:, :2].min(axis=0), q[:, :2].max(axis=0)
    occupied_area = np.prod(np.maximum(hi - lo, 1e-300))
    h = np.sqrt(occupied_area * per_cell / len(q))
    for _ in range(3):  # shrink-wrap: the bounding box overstates the area of a round footprint
        ij = ((q[:, :2] - lo) / h).astype(np.int64)
        cell = ij[:, 1] * (int(ij[:, 0].max()) + 1) + ij[:, 0]
        _, counts = np.unique(cell, return_counts=True)
        if np.median(counts) >= per_cell / 2:
            break
        h *= 1.5
    order = np.lexsort((q[:, 2], cell))
    cs, zs = cell[order], q[order, 2]
    starts = np.flatnonzero(np.r_[True, cs[1:] != cs[:-1]])
    n = np.diff(np.r_[starts, len(cs)])
    gaps = np.r_[np.diff(zs), 0.0]
    gaps[np.r_[starts[1:] - 1, len(cs) - 1]] = 0.0  # no gap across cells
    max_gap = np.maximum.reduceat(gaps, starts)
    spread = zs[np.r_[starts[1:] - 1, len(cs) - 1]] - zs[starts]
    judged = n >= 4
    folded = judged & (max_gap > 0.5 * spread) & (max_gap > 3 * h)
    return float(folded.sum() / max(judged.sum(), 1))


def median_spacing(xy, *, windows=16, per_window=4000, seed=0):
    """Median nearest-neighbour distance of 2-D points, estimated in a few windows where it is exact (every
    point of a window and of its neighbours is in the tree, so subsampling does not inflate it).

    Parameters
    ----------
    xy : ndarray, shape (N, 2)

    Returns
    -------
    float
    """
    n = len(xy)
    if n < 2:
        raise ValueError("median_spacing: need at least 2 points")
    if n <= windows * per_window:
        return _nn_median(xy, xy)
    rng = np.random.default_rng(seed)
    probe = xy[rng.integers(0, n, size=20_000)]
    lo, hi = probe.min(axis=0), probe.max(axis=0)
    # coarse cells holding ~per_window points at the bounding box's mean density; windows are random occupied
    # cells (picked through random points, so dense regions are picked as often as they hold points)
    side = float(np.sqrt(np.prod(np.maximum(hi - lo, 1e-300)) * per_window / n))
    ncx = int((hi[0] - lo[0]) / side) + 3
    inv = 1.0 / side

    def cell_of(p):
        # floor of a product, in place: 6x faster than floor_divide; every point goes through this one function,
        # so windows and their neighbours stay consistent at cell edges
        cy = p[:, 1] - lo[1]
        cy *= inv
        np.floor(cy, out=cy)
        cx = p[:, 0] - lo[0]
        cx *= inv
        np.floor(cx, out=cx)
        cy *= ncx
        cy += cx
        cy += ncx + 1
        return cy.astype(np.int64)

    chosen = np.unique(cell_of(probe[rng.integers(0, len(probe), size=windows)]))
    block = (chosen[:, None] + (np.array([-1, 0, 1])[:, None] * ncx + np.array([-1, 0, 1])).ravel()).ravel()
    ncells = ncx * (int((hi[1] - lo[1]) / side) + 3)
    flag = np.zeros(ncells, dtype=np.int8)
    flag[block[(block >= 0) & (block < ncells)]] = 1
    flag[chosen] = 2

    def window_points(s, e):  # the points in the windows' blocks, a block of points a thread
        cells = cell_of(xy[s:e])
        np.clip(cells, 0, ncells - 1, out=cells)  # points beyond the probe's box join the edge cells
        tag = flag[cells]
        near = tag > 0
        return xy[s:e][near], tag[near] == 2

    pts, is_query = (np.concatenate(parts) for parts in zip(*for_blocks(n, 1 << 20, window_points)))
    return _windows_nn_median(pts, is_query, lo, inv, ncx, ncells // ncx, 3.0 * side / np.sqrt(per_window))


def _windows_nn_median(pts, is_query, lo, inv, ncx, ncy, margin):
    """:func:`_nn_median` of ``pts[is_query]`` in ``pts`` (the windows' cells and their 8 neighbours), the same
    value from a tree of far fewer points: the windows' points and the neighbours' points within ``margin`` of
    their own cell's edge (a query's nearest neighbour in another cell is within its distance of that cell's
    edge). Exact: used only when every query's nearest neighbour is nearer than ``margin`` (else the margin is
    grown to the largest distance found for the others, an upper bound of theirs), no point is duplicated and
    every query lies inside its window's cell (else the whole block is used, as :func:`_nn_median` does).

    Parameters
    ----------
    pts : ndarray, shape (M, 2)
    is_query : ndarray of bool, shape (M,)
        The windows' own points.
    lo, inv, ncx, ncy, margin
        The coarse cells (``floor((p - lo) * inv) + 1`` per axis, ``ncx x ncy`` of them) and the first margin
        (scan units).

    Returns
    -------
    float
    """
    query = pts[is_query]
    # cell coordinates as the windows' cell ids were computed (a query outside its cell's range was aliased
    # into a window by the id clipping: its neighbours are elsewhere)
    fx = pts[:, 0] - lo[0]
    fx *= inv
    fy = pts[:, 1] - lo[1]
    fy *= inv
    qx, qy = np.floor(fx[is_query]), np.floor(fy[is_query])
    if len(query) < 2 or not (qx.min() >= -1 and qx.max() < ncx - 1 and qy.min() >= -1 and qy.max() < ncy - 1):
        return _nn_median(pts, query)
    # distance to the nearest edge of the point's own cell, in cells
    fx -= np.floor(fx)
    fy -= np.floor(fy)
    edge = np.minimum(np.minimum(fx, 1.0 - fx), np.minimum(fy, 1.0 - fy))
    del fx, fy
    span = max(float(np.ptp(pts[:, 0])), float(np.ptp(pts[:, 1])), 0.0)
    d1 = None
    todo = np.arange(len(query))
    while len(todo):
        if margin * inv > 0.25:  # most of the block: all of it
            sub = slice(None)
        else:
            sub = is_query | (edge <= margin * inv * 1.01 + 1e-6)
        # an unbalanced tree builds twice as fast; its nearest distances are the same
        tree = cKDTree(pts[sub], balanced_tree=False, compact_nodes=False)
        d = tree.query(query[todo], k=2, workers=cores())[0][:, 1]  # each query alone: the same on threads
        if (d == 0).any():
            return _nn_median(pts, query)  # duplicates: merged over the whole block
        if d1 is None:
            d1 = d
        else:
            d1[todo] = d
        if isinstance(sub, slice):
            break
        bad = d > margin
        # a subset's nearest distance bounds the true one: the next margin holds the true neighbours
        margin = float(d[bad].max()) if bad.any() else margin
        todo = todo[bad]
    spacing = float(np.median(d1))
    if 0 < spacing <= 1e-9 * span:
        return _nn_median(pts, query)  # points coinciding to rounding: as over the whole block
    return spacing


def _nn_median(pts, query):
    """Median distance from ``query`` (a subset of ``pts``) to their nearest *distinct* neighbour in ``pts``.

    Duplicated points (a scan merged with itself, repeated returns) would otherwise make the median 0; the
    duplicates are merged only when there are any, so a scan without them pays nothing. 0.0 when fewer than two
    distinct points remain.
    """
    d, _ = cKDTree(pts).query(query, k=2)
    if (d[:, 1] == 0).any():
        pts = np.unique(pts, axis=0)
        query = np.unique(query, axis=0)
        if len(pts) < 2:
            return 0.0
        d, _ = cKDTree(pts).query(query, k=2)
    spacing = float(np.median(d[:, 1]))
    tol = 1e-9 * float(np.ptp(pts, axis=0).max(initial=0.0))
    if 0 < spacing <= tol:
        # points that coincide in xy to rounding (the two faces of a thin closed part seen edge-on): the spacing
        # is the distance to the nearest point not at the same spot
        d, _ = cKDTree(pts).query(query, k=min(16, len(pts)))
        d = np.where(d > tol, d, np.inf).min(axis=1)
        spacing = float(np.median(d[np.isfinite(d)])) if np.isfinite(d).any() else 0.0
    return spacing


def _raster(xy, *, drawn=None):
    """The lattice (pitch, x0, y0) of points that are a raster's nodes, or None (relative to their median: a
    georeferenced raster's coordinates keep their digits). ``drawn``: ``_sample(xy, _SAMPLE)``, when drawn."""
    from stages.detect.sampling import raster_lattice

    centre = np.median(_sample(xy, _SAMPLE, drawn=drawn), axis=0)
    lattice = raster_lattice(xy, offset=centre)
    return None if lattice is None else (lattice[0], lattice[1] + centre[0], lattice[2] + centre[1])


def _centred_origin(xy, lattice):
    """Grid origin that puts the lattice's nodes at cell centres, one empty cell of margin all round."""
    h, x0, y0 = lattice
    lo = xy.min(axis=0)
    return np.array([x0 + h * (np.rint((lo[0] - x0) / h) - 1.5), y0 + h * (np.rint((lo[1] - y0) / h) - 1.5)])


def bin_heights(local, *, cell_size, aggregate="mean", grid_origin=None):
    """Bin local points into a grid; vectorised (bincount / sort), no loop over points.

    Parameters
    ----------
    local : ndarray, shape (N, 3)
        Local coordinates, z = height.
    cell_size : float
    aggregate : {'mean', 'median', 'min', 'max'}
    grid_origin : ndarray, shape (2,), optional
        The lower-left corner of cell (0, 0), at least a cell below and left of every point; default: on a
        multiple of the cell size.

    Returns
    -------
    grid_origin : ndarray, shape (2,)
    height : ndarray, shape (ny, nx), NaN where empty
    count : ndarray, shape (ny, nx), int64
    point_cell : ndarray, shape (N,), int64
    """
    h = float(cell_size)
    x, y, z = local[:, 0], local[:, 1], local[:, 2]
    (x0, y0), (x_max, y_max) = column_bounds(local[:, :2])
    if grid_origin is None:
        # one empty cell of margin all round: the outside is then connected around the scan
        grid_origin = np.array([np.floor(x0 / h) * h - h, np.floor(y0 / h) * h - h])
    # a cell index is monotone in its coordinate (rounded subtraction and division are): the largest comes from
    # the largest coordinate, and the grid's size is known before the one pass over the points
    nx = int((x_max - grid_origin[0]) / h) + 2
    ny = int((y_max - grid_origin[1]) / h) + 2
    if nx * ny > 400_000_000:
        raise ValueError(f"grid of {ny} x {nx} cells is too large; raise cell_size (now {h:g})")
    point_cell = np.empty(len(local), dtype=np.int64)

    def cells_of_block(s, e):
        t = x[s:e] - grid_origin[0]
        t /= h
        ix = t.astype(np.int64)
        np.subtract(y[s:e], grid_origin[1], out=t)
        t /= h
        pc = point_cell[s:e]
        np.copyto(pc, t, casting="unsafe")  # truncation, as astype
        pc *= nx
        pc += ix

    for_blocks(len(local), 1 << 20, cells_of_block)
    size = nx * ny
    count = np.bincount(point_cell, minlength=size)
    if aggregate == "mean":  # the sums, divided in place (no third grid-sized array)
        empty = count == 0
        height = np.bincount(point_cell, weights=z, minlength=size)
        np.divide(height, count, out=height, where=~empty)
        height[empty] = np.nan
    else:
        order = np.lexsort((z, point_cell))
        cells_sorted = point_cell[order]
        starts = np.flatnonzero(np.r_[True, cells_sorted[1:] != cells_sorted[:-1]])
        occupied = cells_sorted[starts]
        counts = count[occupied]
        if aggregate == "min":
            pick = starts
        elif aggregate == "max":
            pick = starts + counts - 1
        else:
            pick = None
        height = np.full(size, np.nan)
        if pick is not None:
            height[occupied] = z[order[pick]]
        else:
            lo = z[order[starts + (counts - 1) // 2]]
            hi = z[order[starts + counts // 2]]
            height[occupied] = 0.5 * (lo + hi)
    return grid_origin, height.reshape(ny, nx), count.reshape(ny, nx), point_cell


def face_coverage(local_xy, faces, *, grid_origin, cell_size, shape):
    """Cells reached by triangles, sampled on a barycentric lattice finer than half a cell.

    Parameters
    ----------
    local_xy : ndarray, shape (V, 2)
    faces : ndarray, shape (F, 3)
    grid_origin, cell_size, shape
        The grid, as in :class:`~stages.types.HeightField`.

    Returns
    -------
    ndarray of bool, shape ``shape``
    """
    ny, nx = shape
    covered = np.zeros(ny * nx, dtype=bool)
    tri = local_xy[faces]  # (F, 3, 2)
    longest = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
    # subdivisions per edge so that lattice points are < cell/2 apart; a few groups, each vectorised
    n_sub = np.clip(np.ceil(longest / (0.5 * cell_size)).astype(np.int64), 1, 64)
    for n in np.unique(n_sub):
        t = tri[n_sub == n]
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1))
        keep = i + j <= n
        b = np.stack([i[keep], j[keep]], axis=1) / n  # (P, 2) barycentrics of vertices 1 and 2
        pts = t[:, None, 0] + b[None, :, 0, None] * (t[:, None, 1] - t[:, None, 0]) + \
            b[None, :, 1, None] * (t[:, None, 2] - t[:, None, 0])
        ix = np.clip(((pts[..., 0] - grid_origin[0]) / cell_size).astype(np.int64), 0, nx - 1)
        iy = np.clip(((pts[..., 1] - grid_origin[1]) / cell_size).astype(np.int64), 0, ny - 1)
        covered[(iy * nx + ix).ravel()] = True
    return covered.reshape(ny, nx)


class Project(Stage):
    name = "project"
    kind = "project"
    help = ("Fit a local frame (best plane or an axis) and bin the scan into a height field; for an object scan, a "
            "frame and a height field per hole.")
    options = (
        Option("frame", "auto", "auto (one robust best-fit plane where the scan is 2.5D over it; a frame of its "
               "own per hole for a closed mesh or a scan that is not), plane (one best-fit plane always), local "
               "(a frame per hole always), x, y, z, or an explicit normal [nx, ny, nz]",
               lambda v, *, name: vector3(v, name=name) if isinstance(v, (list, tuple))
               else choice(v, ("auto", "plane", "local", "x", "y", "z"), name=name)),
        Option("align", True, "with a fitted plane (frame auto or plane): turn the frame in its plane so that the "
               "footprint's tightest rectangle lies along the grid's axes, where that shrinks the grid below "
               f"{ALIGN_GAIN:g} of its cells (a swath at 45 degrees: half); false keeps the scan's x axis",
               lambda v, *, name: boolean(v, name=name)),
        Option("local_radius", 1.0, "local frames: a hole's neighbourhood reaches this many hole diameters from its "
               "rim along the surface (at least 12 edge lengths)",
               lambda v, *, name: number(v, name=name, min=0.2, max=10)),
        Option("max_rim_tilt", 37.0, "local frames: a hole whose rim faces tilt more than this (degrees, on average) "
               "in its frame is steep there and is closed by 3D fairing instead (stitch.fair)",
               lambda v, *, name: number(v, name=name, min=0, max=90)),
        Option("local_spacing_factor", 1.5, "local frames (meshes): cell size of a hole's height field as a multiple "
               "of its vertex spacing (the faces cover the cells, so cells need not hold several vertices)",
               lambda v, *, name: number(v, name=name, min=0.5, max=20)),
        Option("cell_size", "auto", "grid cell size in scan units, or auto (spacing_factor x median point spacing; "
               "a raster's own pitch when the points are a raster's nodes)",
               auto_or(lambda v, *, name: number(v, name=name, min=0, min_exclusive=True))),
        Option("spacing_factor", 3.0, "with cell_size = auto: cell size as a multiple of the median spacing",
               lambda v, *, name: number(v, name=name, min=0.5, max=20)),
        Option("aggregate", "mean", "height per cell: mean, median, min or max",
               lambda v, *, name: choice(v, _AGGREGATES, name=name)),
    )

    def global_frame(self, scan: Scan, *, drawn=None) -> Frame:
        """The one frame of the whole scan: the option's axis or normal, else the robust best-fit plane, turned in
        its plane to the footprint (:func:`aligned_to_footprint`). ``drawn``: as for :func:`fit_plane_frame`."""
        points, frame_opt = scan.points, self["frame"]
        drawn = _sample(points, _SAMPLE, drawn=drawn)
        if isinstance(frame_opt, list):
            return normal_frame(points, frame_opt, drawn=drawn)
        if frame_opt in ("x", "y", "z"):
            return axis_frame(points, frame_opt, drawn=drawn)
        if frame_opt == "auto" and not scan.is_mesh and _raster(points[:, :2], drawn=drawn[:, :2]) is not None:
            # a raster handed over as points (a DEM's nodes, a range image's pixels) is a height field over its
            # own grid: a fitted plane would tilt the grid, and the fill could no longer work on it
            return axis_frame(points, "z", drawn=drawn)
        try:
            frame = fit_plane_frame(points, drawn=drawn)
        except ValueError as err:
            raise self.error(f"{scan.label}: {err}") from None
        return aligned_to_footprint(frame, points, drawn=drawn) if self["align"] else frame

    def run(self, scan: Scan, frame: Frame | None = None) -> HeightField:
        """The scan's height field over the frame the options choose, or over ``frame`` (a hole's local frame)."""
        points = scan.points
        local_frame = frame is not None
        # one random sample of the points for every step that judges them by a sample (frame, raster, folds)
        drawn = _sample(points, _SAMPLE)
        if frame is None:
            frame = self.global_frame(scan, drawn=drawn)
        local = frame.to_local(points)
        # the same rows of local: to_local transforms each row alone
        local_drawn = local if drawn is points else frame.to_local(drawn)
        spacing = median_spacing(local[:, :2])
        lattice = None
        if self["cell_size"] == "auto":
            if not spacing > 0:
                raise self.error(f"{scan.label}: all points project to the same spot; cannot choose a cell size")
            lattice = None if scan.is_mesh else _raster(local[:, :2], drawn=local_drawn[:, :2])
            if lattice is not None:  # a raster is filled on its own grid: one node a cell, at its centre
                cell_size = lattice[0]
            else:  # a mesh's faces cover its cells: cells need not hold several vertices there
                cell_size = self["local_spacing_factor" if local_frame and scan.is_mesh else "spacing_factor"] * spacing
        else:
            cell_size = self["cell_size"]
        try:
            grid_origin, height, count, point_cell = bin_heights(
                local, cell_size=cell_size, aggregate=self["aggregate"],
                grid_origin=None if lattice is None else _centred_origin(local[:, :2], lattice))
        except ValueError as err:
            raise self.error(f"{scan.label}: {err}") from None
        covered = None
        if scan.is_mesh:
            covered = face_coverage(local[:, :2], scan.faces, grid_origin=grid_origin, cell_size=cell_size,
                                    shape=height.shape)
        return HeightField(frame=frame, grid_origin=grid_origin, cell_size=float(cell_size), height=height,
                           count=count, point_cell=point_cell, aggregate=self["aggregate"],
                           folded_fraction=folded_fraction(local, drawn=local_drawn), spacing=float(spacing),
                           covered=covered, gridded=lattice is not None, local_xy=local[:, :2])
