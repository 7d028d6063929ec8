"""Fidelity benchmark: scanmend's fill methods against the peer tools a scanner user would reach for, on holes
with known ground truth.

Cases: the seed papers' test functions with their holes, synthetic shapes (several holes, L-shaped, elongated, next
to the footprint border, over a peak and a valley), real height data with holes cut out of valid regions
(matplotlib's ``jacksboro_fault_dem`` and ``topobathy`` DEMs, scikit-image's ``motorcycle_disp`` disparity) and a
laser range scan (pymeshlab's ``face000.ply``) with holes cut into covered regions.  Sampling noise, fixed seeds.

Every method is evaluated at the centres of the detected hole's cells (those that held cut-out points, so the
truth is known there), in the local frame of the height field the pipeline built (``project.frame = "z"`` for
height fields: local z is the scan's z up to an offset).  scanmend's methods run through the fill stage's own
``run(scan, field, hole)`` (timing, checks and fallback included) on the holes ``pipeline.inspect`` detects.
Peers run the way their users run them: scikit-image ``inpaint_biharmonic`` (plain: it clips) and GDAL fill-nodata
(``rasterio.fill.fillnodata``, defaults) on the gridded height field; scipy ``CloughTocher2DInterpolator`` and
``RBFInterpolator`` (thin-plate spline, 64 neighbours) on the ring's raw points; pymeshlab ``meshing_close_holes``
and Open3D's tensor ``fill_holes`` on the meshed scan (per-case hole sizes chosen to close the cut holes and not
the outer border), sampled by barycentric interpolation of the filled mesh's xy projection.

Run:  .venv/bin/python benchmarks/fidelity.py [--quick] [--cases a,b] [--out benchmarks/results]
Writes ``fidelity.md`` (tables) and ``fidelity_errors.png`` (error maps) into ``--out``.  ``centre_heights.py`` beside
it runs ``fill.biharmonic``'s ``centre_heights`` comparison on the same holes.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time
import warnings
from dataclasses import dataclass, field as dc_field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "sample_scans"))  # the seed papers' test surfaces
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

from scipy import ndimage  # noqa: E402

import paper_surfaces as tf  # noqa: E402
from pipeline.registry import STAGES  # noqa: E402
from pipeline.runner import inspect, resolve_pipeline  # noqa: E402
from stages.fill.contract import hole_region, rim_plane, ring_points  # noqa: E402
from stages.types import Scan  # noqa: E402

_EIGHT = np.ones((3, 3), dtype=bool)

# --------------------------------------------------------------------------------------------------------------
# hole shapes: centres as fractions of the footprint's width/height, sizes as fractions of its shorter side


def shape_mask(spec, x, y, bounds):
    """Bool mask of the points (x, y) inside a hole ``spec`` over a footprint ``bounds = (x0, x1, y0, y1)``."""
    x0, x1, y0, y1 = bounds
    W, H = x1 - x0, y1 - y0
    S = min(W, H)
    kind = spec[0]
    if kind == "disc":
        _, fx, fy, r = spec
        return np.hypot((x - x0 - fx * W) / S, (y - y0 - fy * H) / S) < r
    if kind == "ellipse":
        _, fx, fy, a, b, deg = spec
        t = np.radians(deg)
        u, v = (x - x0 - fx * W) / S, (y - y0 - fy * H) / S
        p, q = u * np.cos(t) + v * np.sin(t), -u * np.sin(t) + v * np.cos(t)
        return (p / a) ** 2 + (q / b) ** 2 < 1
    if kind == "L":  # corner (fx, fy), arm lengths lx, ly and width w (fractions of S)
        _, fx, fy, lx, ly, w = spec
        u, v = (x - x0 - fx * W) / S, (y - y0 - fy * H) / S
        return ((u >= 0) & (u < lx) & (v >= 0) & (v < w)) | ((u >= 0) & (u < w) & (v >= 0) & (v < ly))
    raise ValueError(f"unknown hole shape {kind!r}")


@dataclass
class Case:
    """A scan with known truth and holes to cut.

    ``points`` (N, 3) scan coordinates of the complete scan; ``truth(x, y) -> z`` in scan coordinates (None for a
    mesh: the complete mesh is the truth); ``holes`` list of (label, shape spec); ``faces`` for a mesh scan;
    ``frame`` the project frame; ``shape_frame``: None (shapes over scan xy) or a Frame whose local xy the shapes
    are drawn in (range scan)."""

    name: str
    kind: str
    points: np.ndarray
    truth: object
    holes: list
    faces: np.ndarray | None = None
    frame: str = "z"
    shape_frame: object = None
    note: str = ""
    removed: list = dc_field(default_factory=list)


def _grid_points(nx, ny, dx, dy, *, seed, jitter=0.3):
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float))
    g = np.c_[gx.ravel(), gy.ravel()] + rng.uniform(-jitter, jitter, (nx * ny, 2))
    return g[:, 0] * dx, g[:, 1] * dy


def synthetic_case(name, f, holes, *, n=200, noise_rel=0.002, seed=0, note=""):
    """``z = f(x, y)`` on a jittered grid over the unit square, noise ``noise_rel`` x the range of z."""
    x, y = _grid_points(n, n, 1.0 / (n - 1), 1.0 / (n - 1), seed=seed)
    z = f(x, y)
    sigma = noise_rel * float(np.ptp(z))
    z = z + np.random.default_rng(seed + 1).normal(0, sigma, len(z))
    return Case(name, "synthetic", np.c_[x, y, z], f, holes, note=note or f"n = {n}², σ = {sigma:.2g}")


def raster_case(name, kind, raster, dx, dy, holes, *, noise, seed=0, step=1, exact=False, note=""):
    """A raster as a scan: pixel centres jittered by ±0.3 px (``exact``: on the pixel centres, as a DEM handed
    over as points), heights bilinear in the raster plus noise; the bilinear raster is the truth (NaN/inf pixels
    are no data)."""
    from scipy.interpolate import RegularGridInterpolator

    r = np.asarray(raster, dtype=float)[::step, ::step]
    r = np.where(np.isfinite(r), r, np.nan)
    ny, nx = r.shape
    dx, dy = dx * step, dy * step
    interp = RegularGridInterpolator((np.arange(ny) * dy, np.arange(nx) * dx), r, method="linear",
                                     bounds_error=False, fill_value=np.nan)

    def truth(x, y):
        return interp(np.c_[np.asarray(y).ravel(), np.asarray(x).ravel()]).reshape(np.shape(x))

    x, y = _grid_points(nx, ny, dx, dy, seed=seed, jitter=0.0 if exact else 0.3)
    x = np.clip(x, 0, (nx - 1) * dx)
    y = np.clip(y, 0, (ny - 1) * dy)
    z = truth(x, y)
    ok = np.isfinite(z)
    z = z + np.random.default_rng(seed + 1).normal(0, noise, len(z))
    return Case(name, kind, np.c_[x, y, z][ok], truth, holes,
                note=note or f"{nx}×{ny} px (step {step}), σ = {noise:g}")


def _valid_spots(valid, specs, bounds, xy_of, margin, min_valid=1.0):
    """Keep the hole specs whose region grown by ``margin`` (fraction of S) lies on valid data (at least the
    fraction ``min_valid`` of its samples), best first, not overlapping each other."""
    out = []
    for label, spec in specs:
        grown = list(spec)
        if spec[0] == "disc":
            grown[3] += margin
        elif spec[0] == "ellipse":
            grown[3] += margin
            grown[4] += margin
        inside = shape_mask(tuple(grown), xy_of[0], xy_of[1], bounds)
        if inside.any() and valid[inside].mean() >= min_valid:
            taken = any(shape_mask(tuple(grown), *xy_of, bounds)[shape_mask(s, *xy_of, bounds)].any()
                        for _, s in out)
            if not taken:
                out.append((label, spec))
    return out


def build_cases(quick=False):
    import matplotlib.cbook as cbook
    import skimage

    cases = []
    P = tf.PAPER_HOLES
    n = 120 if quick else 200
    cases.append(synthetic_case("franke_ps", tf.franke, [("disc r .225 [PS]", ("disc",) + P["franke"][:2]
                                                          + (P["franke"][2],))], n=n))
    cases.append(synthetic_case("semisphere_ps", tf.semisphere,
                                [("dome top, disc r .225 [PS]", ("disc", .5, .5, .225))], n=n))
    if quick:
        return cases
    cases.append(synthetic_case("cosine_f1_H1", tf.cosine_f1, [("large disc r .3 (28 %) [RBF H1]",
                                                               ("disc", .5, .5, .3))], n=n))
    cases.append(synthetic_case("sinusoid_H4", tf.sinusoid, [("ellipse .35×.25 [RBF H4]",
                                                              ("ellipse", .5, .5, .35, .25, 0))], n=n))
    cases.append(synthetic_case("nielson_H5", tf.nielson, [("disc r .15 [RBF H5]", ("disc", .6, .6, .15))], n=n))
    cases.append(synthetic_case("franke_shapes", tf.franke, [
        ("valley disc r .08", ("disc", 4 / 9, 7 / 9, .08)),
        ("L-shaped", ("L", .62, .12, .25, .25, .07)),
        ("elongated .22×.03 @30°", ("ellipse", .3, .35, .22, .03, 30)),
        ("next to border", ("disc", .78, .94, .04)),
    ], n=n, seed=3))

    def peak_pit(x, y):
        return 0.5 * np.exp(-((x - .3) ** 2 + (y - .5) ** 2) / .05) - 0.4 * np.exp(-((x - .72) ** 2 + (y - .5) ** 2) / .04)

    cases.append(synthetic_case("peak_and_pit", peak_pit, [("dome peak, disc r .15", ("disc", .3, .5, .15)),
                                                           ("valley, ellipse .12×.18", ("ellipse", .72, .5, .12, .18, 0))],
                                n=n, seed=5))
    # real DEMs (metres; 3″ ≈ 90 m, topobathy 2′ ≈ 2.4 km E-W x 3.7 km N-S at 49° N)
    dem = cbook.get_sample_data("jacksboro_fault_dem.npz")
    cases.append(raster_case("jacksboro_dem", "dem", dem["elevation"], 90.0, 90.0, [
        ("disc r .08", ("disc", .3, .6, .08)),
        ("ellipse .14×.05 @40°", ("ellipse", .65, .35, .14, .05, 40)),
        ("L-shaped", ("L", .6, .62, .2, .2, .06)),
        ("next to border", ("disc", .04, .3, .025)),
    ], noise=0.5, step=1))
    # the same DEM handed over as points on its nodes (issue 14): filled on its own grid, a cell a node
    cases.append(raster_case("jacksboro_grid", "dem", dem["elevation"], 90.0, 90.0, [
        ("disc r .035", ("disc", .3, .6, .035)),
        ("ellipse .05×.02 @40°", ("ellipse", .65, .35, .05, .02, 40)),
        ("small disc r .01", ("disc", .6, .62, .01)),
    ], noise=0.0, exact=True, note="403×344 nodes as exact points (a cell a node), no noise"))
    tb = cbook.get_sample_data("topobathy.npz")
    cases.append(raster_case("topobathy", "dem", tb["topo"], 2400.0, 3700.0, [
        ("large disc r .22 (≥10 %)", ("disc", .45, .5, .22)),
    ], noise=2.0))
    # real disparity: holes only where valid
    disp = np.load(os.path.join(os.path.dirname(skimage.__file__), "data", "motorcycle_disp.npz"))["arr_0"]
    c = raster_case("motorcycle_disp", "disparity", disp, 1.0, 1.0, [], noise=0.05, step=2)
    xy = (c.points[:, 0], c.points[:, 1])
    b = (xy[0].min(), xy[0].max(), xy[1].min(), xy[1].max())
    ny, nx = disp[::2, ::2].shape
    gx, gy = np.meshgrid(np.arange(nx) * 2.0, np.arange(ny) * 2.0)
    valid = np.isfinite(disp[::2, ::2]).ravel()
    # the disparity has speckle of invalid pixels everywhere (7 %): cut where the grown hole is >= 97 % valid,
    # trying a grid of centres, most valid first
    grid = [(fx, fy) for fy in np.arange(.15, .86, .05) for fx in np.arange(.12, .89, .04)]
    gxr, gyr = gx.ravel(), gy.ravel()

    def frac(spec):
        m = shape_mask(spec, gxr, gyr, b)
        return valid[m].mean() if m.any() else 0

    discs = sorted((("disc r .05", ("disc", fx, fy, .05)) for fx, fy in grid), key=lambda s: -frac(s[1]))
    ells = sorted((("ellipse .1×.035 @-20°", ("ellipse", fx, fy, .1, .035, -20)) for fx, fy in grid),
                  key=lambda s: -frac(s[1]))
    spots = _valid_spots(valid, discs[:40], b, (gxr, gyr), 0.02, min_valid=0.97)[:2]
    e = _valid_spots(valid, ells[:40], b, (gxr, gyr), 0.02, min_valid=0.97)
    e = [s for s in e if not any(shape_mask(s[1], gxr, gyr, b)[shape_mask(t[1], gxr, gyr, b)].any() for t in spots)]
    c.holes = spots + e[:1]
    cases.append(c)
    # range scan
    cases.append(range_case())
    return cases


def range_case():
    import open3d as o3d
    import pymeshlab

    from stages.project import fit_plane_frame

    path = os.path.join(os.path.dirname(pymeshlab.__file__), "tests", "sample_meshes", "rangemaps", "face000.ply")
    mesh = o3d.io.read_triangle_mesh(path)
    V = np.asarray(mesh.vertices, dtype=float)
    F = np.asarray(mesh.triangles, dtype=np.int64)
    frame = fit_plane_frame(V)
    L = frame.to_local(V)
    # the nose: the highest point of the central part
    centre = np.median(L[:, :2], axis=0)
    near = np.hypot(*(L[:, :2] - centre).T) < 30
    nose = L[near][np.argmax(L[near, 2])]
    b = (L[:, 0].min(), L[:, 0].max(), L[:, 1].min(), L[:, 1].max())
    W, H = b[1] - b[0], b[3] - b[2]
    f = ((nose[0] - b[0]) / W, (nose[1] - b[2]) / H)
    specs = [("nose (peak), disc r .07", ("disc", f[0], f[1], .07)),
             ("cheek, ellipse .08×.05", ("ellipse", f[0] + .17, f[1] - .05, .08, .05, 10)),
             ("cheek, ellipse .08×.05", ("ellipse", f[0] - .17, f[1] - .05, .08, .05, -10)),
             ("forehead, disc r .06", ("disc", f[0], f[1] + .25, .06))]
    # covered: every 1-unit cell within the grown hole holds a vertex
    h = 1.5
    ix = ((L[:, 0] - b[0]) / h).astype(int)
    iy = ((L[:, 1] - b[2]) / h).astype(int)
    occ = np.zeros((iy.max() + 1, ix.max() + 1), dtype=bool)
    occ[iy, ix] = True
    gy, gx = np.mgrid[0:occ.shape[0], 0:occ.shape[1]]
    cx, cy = b[0] + (gx.ravel() + .5) * h, b[2] + (gy.ravel() + .5) * h
    holes = _valid_spots(occ.ravel(), specs, b, (cx, cy), 0.04)[:3]
    return Case("face000_range", "range", V, None, holes, faces=F, frame="auto", shape_frame=frame,
                note=f"pymeshlab face000.ply, {len(V)} vertices, frame auto")


# --------------------------------------------------------------------------------------------------------------
# cutting holes and matching them to detected holes


def cut(case):
    """Scan with the case's holes cut out; sets ``case.removed`` (indices of removed points per hole)."""
    P = case.points
    if case.shape_frame is not None:
        q = case.shape_frame.to_local(P)
        x, y = q[:, 0], q[:, 1]
    else:
        x, y = P[:, 0], P[:, 1]
    bounds = (x.min(), x.max(), y.min(), y.max())
    gone = np.zeros(len(P), dtype=bool)
    case.removed = []
    for _, spec in case.holes:
        m = shape_mask(spec, x, y, bounds)
        case.removed.append(np.flatnonzero(m))
        gone |= m
    keep = np.flatnonzero(~gone)
    faces = None
    if case.faces is not None:
        new = np.full(len(P), -1, dtype=np.int64)
        new[keep] = np.arange(len(keep))
        f = new[case.faces]
        faces = f[(f >= 0).all(axis=1)]
    return Scan(points=P[keep], faces=faces), keep


@dataclass
class EvalHole:
    label: str
    hole: object
    eval_mask: np.ndarray  # (h, w) in the hole's window: hole cells that held cut points
    xy: np.ndarray  # (K, 2) local centres of the eval cells
    truth: np.ndarray  # (K,)
    truth_fn: object  # local xy -> local z
    merged: bool = False


def _truth_local(case, field, removed_idx):
    """Truth as a function of local xy (in ``field``'s frame)."""
    frame = field.frame
    if case.truth is None:  # mesh: piecewise linear through the complete scan's vertices near the hole
        from scipy.interpolate import LinearNDInterpolator

        L = frame.to_local(case.points)
        c = L[removed_idx]
        lo, hi = c[:, :2].min(axis=0), c[:, :2].max(axis=0)
        pad = 0.3 * (hi - lo).max() + 5 * field.cell_size
        near = np.all((L[:, :2] > lo - pad) & (L[:, :2] < hi + pad), axis=1)
        lin = LinearNDInterpolator(L[near, :2], L[near, 2])
        return lambda xy: lin(np.atleast_2d(xy))

    def fn(xy):
        xy = np.atleast_2d(xy)
        p = frame.to_scan(np.c_[xy, np.zeros(len(xy))])
        z = case.truth(p[:, 0], p[:, 1])
        return frame.to_local(np.c_[p[:, :2], z])[:, 2]
    return fn


def match_holes(case, scan, field, holes):
    """For each cut hole: the detected hole holding most of its removed points, and the cells to evaluate."""
    ny, nx = field.shape
    labels = np.zeros((ny, nx), dtype=np.int64)
    for k, h in enumerate(holes):
        if h.field is not None:  # smaller than a cell, in a finer grid: no case cuts such holes
            continue
        rows, cols = h.window
        sub = labels[rows, cols]
        sub[h.mask] = k + 1
    out = []
    for (label, _), idx in zip(case.holes, case.removed):
        q = field.frame.to_local(case.points[idx])
        ix = np.floor((q[:, 0] - field.grid_origin[0]) / field.cell_size).astype(int)
        iy = np.floor((q[:, 1] - field.grid_origin[1]) / field.cell_size).astype(int)
        ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        lab = labels[iy[ok], ix[ok]]
        if not (lab > 0).any():
            out.append(None)
            continue
        k = np.bincount(lab[lab > 0]).argmax()
        h = holes[k - 1]
        rows, cols = h.window
        hit = np.zeros((ny, nx), dtype=bool)
        hit[iy[ok], ix[ok]] = True
        ev = h.mask & hit[rows, cols]
        rr, cc = np.nonzero(ev)
        xy = field.cell_centers(rr + rows.start, cc + cols.start)
        fn = _truth_local(case, field, idx)
        z = fn(xy)
        good = np.isfinite(z)
        if not good.all():
            ev[rr[~good], cc[~good]] = False
            xy, z = xy[good], z[good]
        out.append(EvalHole(label, h, ev, xy, z, fn, merged=bool(ev.sum() < 0.9 * h.cells)))
    return out


# --------------------------------------------------------------------------------------------------------------
# methods


def _with_timeout(fn, timeout):
    """Run ``fn()`` in a forked child; its (picklable) result, or raise TimeoutError."""
    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)

    def child():
        try:
            send.send(("ok", fn()))
        except Exception as err:  # pragma: no cover - reported to the parent
            send.send(("err", f"{type(err).__name__}: {err}"))

    p = ctx.Process(target=child)
    p.start()
    send.close()
    if recv.poll(timeout):
        tag, val = recv.recv()
        p.join()
        if tag == "err":
            raise RuntimeError(val)
        return val
    p.kill()
    p.join()
    raise TimeoutError(f"no result in {timeout:g} s")


def scanmend_method(stage_name, opts=None, *, truth_option=None, timeout=None):
    """A method running a registered fill stage's ``run``. ``truth_option``: "volume" or "area" set from truth."""

    def run(ctx, eh):
        o = dict(opts or {})
        if truth_option == "volume":
            o["volume"] = true_volume(ctx, eh)
        elif truth_option == "area":
            o["area"] = true_area_hstar(ctx, eh)

        def go():
            stage = STAGES[stage_name](**o)
            patch = stage.run(ctx.scan, ctx.field, eh.hole)
            z = patch.surface(eh.xy) if patch.surface is not None else np.full(len(eh.xy), np.nan)
            return {"z": np.asarray(z, float), "seconds": patch.seconds, "status": patch.status,
                    "reason": patch.reason, "params": _small(patch.params)}

        return _with_timeout(go, timeout) if timeout else go()

    return run


def _small(params):
    keep = ("method", "candidate", "cv_rmse", "volume", "area", "m", "tau", "smoothing")
    return {k: v for k, v in params.items() if k in keep}


def true_volume(ctx, eh):
    """Volume between the truth and the ring's plane over the hole cells (the rbf stage's definition)."""
    region = hole_region(ctx.field, eh.hole)
    plane = rim_plane(ring_points(ctx.scan, ctx.field, eh.hole))
    qp, qw = region.quadrature()
    z = eh.truth_fn(qp)
    z = np.where(np.isfinite(z), z, np.nanmean(z))
    return float(qw @ (z - (plane[0] + plane[1] * qp[:, 0] + plane[2] * qp[:, 1])))


def true_area_hstar(ctx, eh):
    """Graph area of the truth over the Powell-Sabin H* of this hole (triangles from the kernel)."""
    import stages.fill.powell_sabin.stage as ps

    seen = {}
    orig = ps.fill_hole_ps

    def spy(*a, **k):
        s, info = orig(*a, **k)
        seen["tri"] = info["hole_triangles"]
        return s, info

    ps.fill_hole_ps = spy
    try:
        STAGES["fill.powell_sabin"]().fill(ctx.scan, ctx.field, eh.hole)
    finally:
        ps.fill_hole_ps = orig
    tri = np.asarray(seen["tri"], float)
    # 4x4 sub-triangles' centroids per triangle, gradient by central differences
    bary = np.array([(i + 1 / 3, j + 1 / 3) for i in range(4) for j in range(4 - i)] +
                    [(i + 2 / 3, j + 2 / 3) for i in range(3) for j in range(3 - i)]) / 4
    pts = (tri[:, None, 0] + bary[None, :, :1] * (tri[:, None, 1] - tri[:, None, 0])
           + bary[None, :, 1:] * (tri[:, None, 2] - tri[:, None, 0])).reshape(-1, 2)
    d = 1e-3 * ctx.field.cell_size
    gx = (eh.truth_fn(pts + [d, 0]) - eh.truth_fn(pts - [d, 0])) / (2 * d)
    gy = (eh.truth_fn(pts + [0, d]) - eh.truth_fn(pts - [0, d])) / (2 * d)
    dens = np.sqrt(1 + gx ** 2 + gy ** 2)
    dens = np.where(np.isfinite(dens), dens, np.nanmean(dens))
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    return float((dens.reshape(len(tri), -1).mean(axis=1) * area).sum())


def _grid_window(ctx, eh, pad=6):
    rows, cols = eh.hole.window
    ny, nx = ctx.field.shape
    r = slice(max(rows.start - pad, 0), min(rows.stop + pad, ny))
    c = slice(max(cols.start - pad, 0), min(cols.stop + pad, nx))
    img = np.array(ctx.field.height[r, c], dtype=float)
    unknown = ~ctx.field.known[r, c] | ~np.isfinite(img)
    img[unknown] = 0.0
    er, ec = np.nonzero(eh.eval_mask)
    return img, unknown, er + rows.start - r.start, ec + cols.start - c.start


def peer_skimage(ctx, eh):
    from skimage.restoration import inpaint_biharmonic

    t = time.perf_counter()
    img, unknown, er, ec = _grid_window(ctx, eh)
    out = inpaint_biharmonic(img, unknown)
    return {"z": out[er, ec], "seconds": time.perf_counter() - t}


def peer_gdal(ctx, eh):
    from rasterio.fill import fillnodata

    t = time.perf_counter()
    img, unknown, er, ec = _grid_window(ctx, eh)
    dist = max(100.0, float(np.hypot(*img.shape)))
    out = fillnodata(img.copy(), mask=(~unknown).astype(np.uint8), max_search_distance=dist, smoothing_iterations=0)
    return {"z": np.asarray(out)[er, ec], "seconds": time.perf_counter() - t}


def _ring(ctx, eh):
    r = ring_points(ctx.scan, ctx.field, eh.hole)
    return r[:, :2], r[:, 2]


def _nearest_fill(z, xy, rxy, rz):
    bad = ~np.isfinite(z)
    if bad.any():
        from scipy.spatial import cKDTree

        z = z.copy()
        z[bad] = rz[cKDTree(rxy).query(xy[bad])[1]]
    return z


def peer_clough_tocher(ctx, eh):
    from scipy.interpolate import CloughTocher2DInterpolator

    t = time.perf_counter()
    rxy, rz = _ring(ctx, eh)
    z = CloughTocher2DInterpolator(rxy, rz)(eh.xy)
    return {"z": _nearest_fill(z, eh.xy, rxy, rz), "seconds": time.perf_counter() - t}


def peer_rbf64(ctx, eh):
    from scipy.interpolate import RBFInterpolator

    t = time.perf_counter()
    rxy, rz = _ring(ctx, eh)
    z = RBFInterpolator(rxy, rz, kernel="thin_plate_spline", neighbors=64)(eh.xy)
    return {"z": z, "seconds": time.perf_counter() - t}


def mesh_heights(V, F, xy):
    """Heights of the mesh (V local, F) at local xy by barycentric interpolation in the xy projection (the
    smallest covering triangle where several cover a point); NaN where none does."""
    xy = np.atleast_2d(xy)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    T = V[F]
    tmin, tmax = T[:, :, :2].min(axis=1), T[:, :, :2].max(axis=1)
    sel = np.all((tmax >= lo) & (tmin <= hi), axis=1)
    T = T[sel]
    z = np.full(len(xy), np.nan)
    if len(T) == 0:
        return z
    A, B, C = T[:, 0], T[:, 1], T[:, 2]
    det = (B[:, 0] - A[:, 0]) * (C[:, 1] - A[:, 1]) - (C[:, 0] - A[:, 0]) * (B[:, 1] - A[:, 1])
    good = np.abs(det) > 1e-300
    A, B, C, det = A[good], B[good], C[good], det[good]
    for s in range(0, len(xy), 512):
        p = xy[s:s + 512, None, :]
        l1 = ((B[:, 0] - p[..., 0]) * (C[:, 1] - p[..., 1]) - (C[:, 0] - p[..., 0]) * (B[:, 1] - p[..., 1])) / det
        l2 = ((C[:, 0] - p[..., 0]) * (A[:, 1] - p[..., 1]) - (A[:, 0] - p[..., 0]) * (C[:, 1] - p[..., 1])) / det
        l3 = 1 - l1 - l2
        inside = (l1 >= -1e-9) & (l2 >= -1e-9) & (l3 >= -1e-9)
        zz = l1 * A[:, 2] + l2 * B[:, 2] + l3 * C[:, 2]
        has = inside.any(axis=1)
        # several covering triangles (a cap over a cap): the smallest one is the local surface
        k = np.where(inside, np.abs(det)[None, :], np.inf).argmin(axis=1)
        z[s:s + 512][has] = zz[np.flatnonzero(has), k[has]]
    return z


def scan_mesh(scan, field):
    """The scan as a mesh in the local frame: its own faces, or a Delaunay triangulation of the points in xy
    without triangles whose longest edge exceeds 2.5 x the spacing (the holes open up)."""
    V = field.frame.to_local(scan.points)
    if scan.is_mesh:
        return V, np.asarray(scan.faces, dtype=np.int64)
    from scipy.spatial import Delaunay

    F = Delaunay(V[:, :2]).simplices.astype(np.int64)
    e = np.stack([np.linalg.norm(V[F[:, i], :2] - V[F[:, (i + 1) % 3], :2], axis=1) for i in range(3)], 1)
    return V, F[e.max(axis=1) < 2.5 * field.spacing]


def boundary_loops(F, nv):
    """Boundary loops of a triangle mesh: list of vertex-index arrays (one per connected boundary component)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    uniq, cnt = np.unique(e, axis=0, return_counts=True)
    b = uniq[cnt == 1]
    if len(b) == 0:
        return [], b
    g = coo_matrix((np.ones(len(b)), (b[:, 0], b[:, 1])), shape=(nv, nv))
    _, lab = connected_components(g, directed=False)
    verts = np.unique(b)
    comp = lab[verts]
    return [verts[comp == c] for c in np.unique(comp)], b


def mesh_peers(ctx, ehs):
    """Close the cut holes with pymeshlab and Open3D once per case; returns {name: (V, F, seconds)}."""
    V, F = scan_mesh(ctx.scan, ctx.field)
    loops, bedges = boundary_loops(F, len(V))
    # loops of the cut holes: those with vertices inside the hole's grown bbox
    sizes, radii, outer, outer_r = [], [], 0, 0.0
    for loop in loops:
        p = V[loop, :2]
        n_edges = len(loop)
        if n_edges > outer:
            outer, outer_r = n_edges, float(np.max(np.hypot(*(p - p.mean(axis=0)).T)))
        for eh in ehs:
            if eh is None:
                continue
            x0, x1, y0, y1 = eh.hole.bbox
            pad = 2 * ctx.field.cell_size
            near = (p[:, 0] >= x0 - pad) & (p[:, 0] <= x1 + pad) & (p[:, 1] >= y0 - pad) & (p[:, 1] <= y1 + pad)
            if near.mean() > 0.8:  # the loop lies around this hole (not the outer border around everything)
                c = np.mean(p, axis=0)
                sizes.append(n_edges)
                radii.append(float(np.max(np.hypot(*(p - c).T))))
    out = {}
    if not sizes:
        return out
    maxhole = int(max(sizes) * 1.1) + 2
    if maxhole >= outer:  # never close the outer border
        maxhole = max(sizes) + 1
    import pymeshlab

    t = time.perf_counter()
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    ms.meshing_repair_non_manifold_edges()
    ms.meshing_repair_non_manifold_vertices()
    try:
        ms.meshing_close_holes(maxholesize=maxhole)
        m = ms.current_mesh()
        out["pymeshlab close_holes"] = (m.vertex_matrix().astype(float), m.face_matrix().astype(np.int64),
                                        time.perf_counter() - t, f"maxholesize={maxhole}")
    except Exception as err:  # reported as a failed method
        out["pymeshlab close_holes"] = (None, None, time.perf_counter() - t, str(err))
    import open3d as o3d

    t = time.perf_counter()
    tm = o3d.t.geometry.TriangleMesh()
    tm.vertex.positions = o3d.core.Tensor(V)
    tm.triangle.indices = o3d.core.Tensor(F)
    # VTK's hole size is compared with the loop's bounding box (half diagonal up to sqrt 2 x its radius)
    R = min(1.5 * max(radii), 0.95 * outer_r)
    filled = tm.fill_holes(hole_size=R)
    out["open3d fill_holes"] = (filled.vertex.positions.numpy().astype(float),
                                filled.triangle.indices.numpy().astype(np.int64), time.perf_counter() - t,
                                f"hole_size={R:.4g}")
    return out


PS_TIMEOUT = 120  # seconds per hole for fill.powell_sabin without a target (then a failed row)
PS_AREA_TIMEOUT = 60  # the same for fill.powell_sabin with an area target


def ps_limits_text():
    """What the Powell-Sabin rows ran under, from the constants (the stage's knot limit and the timeouts above)."""
    from stages.fill.powell_sabin import CONSTRAINED_KNOTS

    return (f"`fill.powell_sabin area=*` run on every hole: a hole whose H* has more than {CONSTRAINED_KNOTS} knots "
            "(the stage's limit for a constrained fill, `CONSTRAINED_KNOTS`) falls back to fill.biharmonic and is "
            f"counted under fallbacks; each run has a {PS_AREA_TIMEOUT:g} s limit per hole ({PS_TIMEOUT:g} s without "
            "a target), past which it is a failed row")


def method_table():
    m = {}
    m["fill.biharmonic"] = scanmend_method("fill.biharmonic")
    m["fill.rbf_tension"] = scanmend_method("fill.rbf_tension")
    m["fill.rbf_tension volume=auto"] = scanmend_method("fill.rbf_tension", {"volume": "auto"})
    m["fill.rbf_tension volume=true"] = scanmend_method("fill.rbf_tension", truth_option="volume")
    if "fill.powell_sabin" in STAGES:
        m["fill.powell_sabin"] = scanmend_method("fill.powell_sabin", timeout=PS_TIMEOUT)
        # holes past the stage's knot limit fall back to fill.biharmonic (reported), the rest get PS_AREA_TIMEOUT
        m["fill.powell_sabin area=auto"] = scanmend_method("fill.powell_sabin", {"area": "auto"},
                                                           timeout=PS_AREA_TIMEOUT)
        m["fill.powell_sabin area=true"] = scanmend_method("fill.powell_sabin", truth_option="area",
                                                           timeout=PS_AREA_TIMEOUT)
    # the rough-terrain (kriging, inverse-distance) and plateau-and-edge fills (issue 15), where registered
    for extra in ("fill.kriging", "fill.plateau", "fill.idw"):
        if extra in STAGES:
            m[extra] = scanmend_method(extra)
    m["fill.auto"] = scanmend_method("fill.auto")
    m["skimage inpaint_biharmonic"] = peer_skimage
    m["gdal fillnodata"] = peer_gdal
    m["scipy CloughTocher"] = peer_clough_tocher
    m["scipy RBF tps k=64"] = peer_rbf64
    return m


SCANMEND = ("fill.",)


def is_peer(name):
    return not name.startswith("fill.")


def is_oracle(name):
    """Methods handed the ground truth's volume or area: a bound on what the constraint can give, not a user's
    setting; left out of the goal comparisons."""
    return name.endswith("=true")


# --------------------------------------------------------------------------------------------------------------
# metrics


def metrics(ctx, eh, z):
    """RMSE (absolute, relative to the true height range), max error, volume error (relative to the true volume
    above the ring plane), area error (relative), rim step (RMS error on the eval cells next to known data)."""
    t = eh.truth
    e = z - t
    rmse = float(np.sqrt(np.mean(e ** 2)))
    span = float(np.ptp(t)) or 1.0
    h2 = ctx.field.cell_size ** 2
    plane = rim_plane(ring_points(ctx.scan, ctx.field, eh.hole))
    above = t - (plane[0] + plane[1] * eh.xy[:, 0] + plane[2] * eh.xy[:, 1])
    vol_t = float(np.abs(above.sum()) * h2)
    vol_err = float(abs(e.sum()) * h2)
    rows, cols = eh.hole.window
    known = ctx.field.known[rows, cols]
    rim = eh.eval_mask & ndimage.binary_dilation(known, structure=_EIGHT)
    rr, cc = np.nonzero(eh.eval_mask)
    sel = rim[rr, cc]
    rim_step = float(np.sqrt(np.mean(e[sel] ** 2))) if sel.any() else float("nan")
    # area of the triangulated graph over the quads of eval-cell centres (truth on the other corners)
    H, Wd = eh.eval_mask.shape
    gt = np.full((H, Wd), np.nan)
    gm = np.full((H, Wd), np.nan)
    gt[rr, cc], gm[rr, cc] = t, z
    grow = ndimage.binary_dilation(eh.eval_mask, structure=_EIGHT)
    br, bc = np.nonzero(grow & ~eh.eval_mask)
    if len(br):
        hxy = ctx.field.cell_centers(br + rows.start, bc + cols.start)
        tb = eh.truth_fn(hxy)
        gt[br, bc] = tb
        gm[br, bc] = tb
    a_t, a_m = _grid_area(gt, ctx.field.cell_size), _grid_area(gm, ctx.field.cell_size)
    return {"rmse": rmse, "rel": rmse / span, "max": float(np.max(np.abs(e))), "vol_err": vol_err,
            "vol_rel": vol_err / vol_t if vol_t > 0 else float("nan"),
            "area_rel": abs(a_m - a_t) / a_t if a_t > 0 else float("nan"), "rim": rim_step}


def _grid_area(g, h):
    a, b, c, d = g[:-1, :-1], g[:-1, 1:], g[1:, :-1], g[1:, 1:]
    ok = np.isfinite(a) & np.isfinite(b) & np.isfinite(c) & np.isfinite(d)

    def tri(z0, z1, z2):  # right triangle legs h along x (z0->z1) and y (z0->z2)
        return 0.5 * np.sqrt(h ** 4 + h ** 2 * (z1 - z0) ** 2 + h ** 2 * (z2 - z0) ** 2)

    return float(np.nansum(np.where(ok, tri(a, b, c) + tri(d, c, b), 0.0)))


# --------------------------------------------------------------------------------------------------------------
# driver


@dataclass
class Ctx:
    case: Case
    scan: Scan
    field: object


def run_case(case, methods, *, log=print, meshes=True):
    """Cut the case's holes, detect them and fill each with every method (and, with ``meshes``, the mesh peers
    once per case); returns (ctx, the matched holes, result rows)."""
    seen = {}
    for k, (label, spec) in enumerate(case.holes):  # labels name the rows: make them unique
        seen[label] = seen.get(label, 0) + 1
        if seen[label] > 1:
            case.holes[k] = (f"{label} #{seen[label]}", spec)
    scan, _ = cut(case)
    pipe = resolve_pipeline(None, settings={"project.frame": case.frame})
    found = inspect(scan, pipe)
    ctx = Ctx(case, found.scan, found.field)
    ehs = match_holes(case, found.scan, found.field, found.holes)
    rows = []
    meshed = mesh_peers(ctx, ehs) if meshes else {}
    total_cells = sum(eh.hole.cells for eh in ehs if eh is not None) or 1
    for (label, _), eh in zip(case.holes, ehs):
        if eh is None:
            log(f"  {case.name}: hole {label!r} was not detected (touches the border?)")
            continue
        for name, fn in methods.items():
            r = {"case": case.name, "hole": label, "method": name, "cells": eh.hole.cells, "status": "filled"}
            try:
                t = time.perf_counter()
                res = fn(ctx, eh)
                if res.get("status") == "skipped":
                    r.update(status="skipped", reason=res["reason"])
                    rows.append(r)
                    continue
                z = np.asarray(res["z"], float)
                r["seconds"] = res.get("seconds", time.perf_counter() - t)
                r["status"] = res.get("status", "filled")
                r["reason"] = res.get("reason")
                r["params"] = res.get("params")
                if not np.all(np.isfinite(z)):
                    raise RuntimeError(f"{int((~np.isfinite(z)).sum())} non-finite heights")
                r.update(metrics(ctx, eh, z))
                r["_z"] = z
            except Exception as err:  # a method failing is a result, not a crash
                r.update(status="failed", reason=f"{type(err).__name__}: {str(err)[:120]}")
            rows.append(r)
        for name, (V, F, secs, note) in meshed.items():
            r = {"case": case.name, "hole": label, "method": name, "cells": eh.hole.cells, "params": note}
            if V is None:
                r.update(status="failed", reason=note)
            else:
                z = mesh_heights(V, F, eh.xy)
                unc = int((~np.isfinite(z)).sum())
                rxy, rz = _ring(ctx, eh)
                z = _nearest_fill(z, eh.xy, rxy, rz)
                r.update(status="filled", seconds=secs * eh.hole.cells / total_cells, uncovered=unc,
                         **metrics(ctx, eh, z))
                r["_z"] = z
            rows.append(r)
        best = min((r for r in rows if r["hole"] == label and "rmse" in r), key=lambda r: r["rmse"])
        auto = next((r for r in rows if r["hole"] == label and r["method"] == "fill.auto"), {})
        log(f"  {case.name} / {label}: {eh.hole.cells} cells; best {best['method']} rel {best['rel']:.3g}; "
            f"fill.auto {auto.get('params', {}) and auto['params'].get('candidate')} rel {auto.get('rel', float('nan')):.3g}")
    return ctx, ehs, rows


def rank_rows(rows):
    """Per hole: rank 1 = lowest RMSE; failed/skipped methods share the last rank."""
    from collections import defaultdict

    by = defaultdict(list)
    for r in rows:
        by[(r["case"], r["hole"])].append(r)
    def comp_rank(r, pool):  # 1 + methods strictly better: equal results (fill.auto = its choice) tie
        return 1 + sum(q["rmse"] < r["rmse"] * (1 - 1e-9) for q in pool)

    for group in by.values():
        ok = sorted((r for r in group if "rmse" in r), key=lambda r: r["rmse"])
        real = [r for r in ok if not is_oracle(r["method"])]
        n_real = sum(not is_oracle(r["method"]) for r in group)
        for r in ok:
            r["rank"] = comp_rank(r, ok)
            if not is_oracle(r["method"]):
                r["rank_real"] = comp_rank(r, real)  # the summary's ranks leave the oracles out
        for r in group:
            if "rmse" not in r:
                r["rank"] = len(group)
                if not is_oracle(r["method"]):
                    r["rank_real"] = n_real
    return by


def summary(rows):
    by = rank_rows(rows)
    names = list(dict.fromkeys(r["method"] for r in rows))
    out = []
    for n in names:
        mine = [r for r in rows if r["method"] == n]
        ranks = [r["rank_real"] if "rank_real" in r else r["rank"] for r in mine]
        rel = [r["rel"] if "rel" in r else float("inf") for r in mine]
        out.append({"method": n, "median_rank": float(np.median(ranks)), "wins": sum(r == 1 for r in ranks),
                    "median_rel": float(np.median(rel)), "failed": sum("rmse" not in r for r in mine),
                    "fallback": sum(r.get("status") == "fallback" for r in mine),
                    "median_s": float(np.median([r.get("seconds", np.nan) for r in mine if "seconds" in r] or [np.nan]))})
    # fill.auto against the best peer, per hole
    ratios = []
    for (case, hole), group in by.items():
        peers = [r["rmse"] for r in group if is_peer(r["method"]) and "rmse" in r]
        auto = next((r for r in group if r["method"] == "fill.auto" and "rmse" in r), None)
        real = [r for r in group if "rmse" in r and not is_oracle(r["method"])]
        if peers and auto:
            best = min(real, key=lambda r: r["rmse"])
            ratios.append((case, hole, auto["rmse"] / min(peers), auto["rmse"] / best["rmse"],
                           auto.get("params", {}).get("method"), best["method"]))
    return out, ratios


def fmt(v, p=3):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    return f"{v:.{p}g}"


def write_markdown(path, cases, rows, seconds, load, png_name):
    summ, ratios = summary(rows)
    L = ["# Fidelity benchmark — scanmend's fills against peer tools",
         "",
         f"Generated by `benchmarks/fidelity.py` (fixed seeds) on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} "
         f"in {seconds:.0f} s on the shared {os.cpu_count()}-core machine "
         f"(load average at start {load[0]:.1f}, at end {load[1]:.1f}; times are wall-clock under that load).",
         "",
         "Errors at the centres of each detected hole's cells (those that held cut-out points), in the height "
         "field's local frame. `rel` = RMSE / the true height range over the hole; `max` = max |error|; `vol` = "
         "|∫(fill − truth)| / |∫(truth − ring plane)|; `area` = relative error of the graph area over the hole's "
         "cells; `rim` = RMS error on the hole cells next to known data (the height step where the patch meets "
         "the scan). Ranks by RMSE per hole (equal RMSE, e.g. fill.auto and the method it chose, share a rank and a "
         "win); failed or skipped methods share the last rank. Mesh peers' seconds "
         "are their whole-scan time shared among the case's holes by cell count. Summary ranks and wins leave out "
         "the oracles (`volume=true`, `area=true`: handed the ground truth's volume or area); the per-hole tables "
         f"rank everything. {ps_limits_text()}; "
         "`volume=true`/`area=true` are given the ground truth's volume/area (an oracle, not a user setting).",
         "",
         "## Summary",
         "",
         "| method | median rank | wins | median rel. RMSE | failed/skipped | fallbacks | median s |",
         "|---|---|---|---|---|---|---|"]
    for s in sorted(summ, key=lambda s: (is_oracle(s["method"]), s["median_rank"], s["median_rel"])):
        if is_oracle(s["method"]):
            s = {**s, "method": s["method"] + " (oracle)", "median_rank": float("nan"), "wins": "–"}
        L.append(f"| {s['method']} | {fmt(s['median_rank'])} | {s['wins']} | {fmt(s['median_rel'])} | {s['failed']} | "
                 f"{s['fallback']} | {fmt(s['median_s'], 2)} |")
    L += ["", f"Holes: {len(ratios)} in {len(cases)} cases.", "",
          "### fill.auto against the best peer, per hole", "",
          "`ratio` = fill.auto's RMSE / the best peer's (≤ 1.10 is the goal); `vs best` = / the best method's "
          "(oracles left out).", "",
          "| case | hole | fill.auto chose | ratio to best peer | ratio to best | best method |",
          "|---|---|---|---|---|---|"]
    for case, hole, rp, rb, cand, best in ratios:
        flag = " **✗**" if rp > 1.10 else ""
        L.append(f"| {case} | {hole} | {cand} | {rp:.3f}{flag} | {rb:.3f} | {best} |")
    bad = [r for r in ratios if r[2] > 1.10]
    L += ["", f"fill.auto is within 10 % of the best peer on {len(ratios) - len(bad)} of {len(ratios)} holes"
          + (f"; it falls short on: {', '.join(f'{c} / {h} ({rp:.2f}×)' for c, h, rp, *_ in bad)}." if bad else "."),
          "", f"![error maps]({png_name})", ""]
    for case in cases:
        mine = [r for r in rows if r["case"] == case.name]
        if not mine:
            continue
        holes = list(dict.fromkeys(r["hole"] for r in mine))
        L += [f"## {case.name}", "", f"{case.kind}; {case.note}.", ""]
        for hole in holes:
            g = [r for r in mine if r["hole"] == hole]
            L += [f"**{hole}** — {g[0]['cells']} cells", "",
                  "| method | rank | RMSE | rel | max | vol | area | rim | s | note |", "|---|---|---|---|---|---|---|---|---|---|"]
            for r in sorted(g, key=lambda r: r["rank"]):
                note = r.get("reason") or ""
                if r["method"] == "fill.auto" and r.get("params"):
                    cv = r["params"].get("cv_rmse") or {}
                    note = f"chose {r['params'].get('candidate')}" + (
                        "; CV " + ", ".join(f"{k} {fmt(v)}" for k, v in cv.items()) if cv else "")
                elif r.get("uncovered"):
                    note = f"{r['uncovered']} cells not covered by the mesh (nearest ring height)"
                if r.get("status") not in ("filled", None) and r["status"] != "failed" and not note:
                    note = r["status"]
                if "rmse" not in r:
                    L.append(f"| {r['method']} | {r['rank']} | {r['status']} | | | | | | | {note} |")
                    continue
                L.append(f"| {r['method']} | {r['rank']} | {fmt(r['rmse'])} | {fmt(r['rel'])} | {fmt(r['max'])} | "
                         f"{fmt(r['vol_rel'])} | {fmt(r['area_rel'])} | {fmt(r['rim'])} | {fmt(r.get('seconds'), 2)} | "
                         f"{note} |")
            L.append("")
    Path(path).write_text("\n".join(L) + "\n")


def figure(path, picks, rows):
    """Error maps: one row per picked hole (truth above the ring plane, then error maps per method)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    show = ["fill.auto", "fill.biharmonic", "fill.rbf_tension", "fill.powell_sabin", "skimage inpaint_biharmonic",
            "gdal fillnodata", "scipy RBF tps k=64", "pymeshlab close_holes"]
    fig, axes = plt.subplots(len(picks), len(show) + 1, figsize=(2.1 * (len(show) + 1), 2.2 * len(picks)),
                             squeeze=False)
    for i, (ctx, eh) in enumerate(picks):
        g = {r["method"]: r for r in rows if r["case"] == ctx.case.name and r["hole"] == eh.label}
        rr, cc = np.nonzero(eh.eval_mask)
        plane = rim_plane(ring_points(ctx.scan, ctx.field, eh.hole))

        def img(vals):
            a = np.full(eh.eval_mask.shape, np.nan)
            a[rr, cc] = vals
            return a

        ax = axes[i, 0]
        t = eh.truth - (plane[0] + plane[1] * eh.xy[:, 0] + plane[2] * eh.xy[:, 1])
        ax.imshow(img(t), origin="lower", cmap="viridis")
        ax.set_title(f"{ctx.case.name}\n{eh.label[:26]}\ntruth − ring plane", fontsize=6)
        errs = [g[m]["_z"] - eh.truth for m in show if m in g and "_z" in g[m]]
        vmax = max(float(np.percentile(np.abs(np.concatenate(errs)), 98)), 1e-12) if errs else 1
        for j, m in enumerate(show, start=1):
            ax = axes[i, j]
            if m in g and "_z" in g[m]:
                im = ax.imshow(img(g[m]["_z"] - eh.truth), origin="lower", cmap="RdBu_r", vmin=-vmax, vmax=vmax)
                ax.set_title(f"{m.replace('inpaint_biharmonic', 'inpaint')}\nrel {g[m]['rel']:.3g}", fontsize=6)
            else:
                ax.set_title(f"{m}\n(n/a)", fontsize=6)
            if j == len(show):
                cb = fig.colorbar(im, ax=ax, fraction=0.046)
                cb.ax.tick_params(labelsize=5)
        for ax in axes[i]:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle("fill − truth over the hole's cells (red: too high, blue: too low; one colour scale per row)",
                 fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two small synthetic cases only")
    ap.add_argument("--cases", default="", help="comma-separated case names (default: all)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore")
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    cases = build_cases(quick=args.quick)
    if args.cases:
        want = set(args.cases.split(","))
        cases = [c for c in cases if c.name in want]
    methods = method_table()
    rows, picks = [], []
    for case in cases:
        tc = time.perf_counter()
        print(f"{case.name}: {len(case.points)} points, {len(case.holes)} holes", flush=True)
        ctx, ehs, r = run_case(case, methods)
        rows += r
        good = [eh for eh in ehs if eh is not None]
        if good:
            picks.append((ctx, max(good, key=lambda e: e.hole.cells)))
        print(f"  {time.perf_counter() - tc:.1f} s", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    png = "fidelity_errors.png"
    sel = picks if len(picks) <= 6 else [picks[k] for k in np.linspace(0, len(picks) - 1, 6).round().astype(int)]
    figure(out / png, sel, rows)
    write_markdown(out / "fidelity.md", cases, rows, time.perf_counter() - t0, (load0, os.getloadavg()[0]), png)
    summ, ratios = summary(rows)
    for s in sorted(summ, key=lambda s: (is_oracle(s["method"]), s["median_rank"], s["median_rel"])):
        print(f"{s['method']:<32} median rank {s['median_rank']:4g}  wins {s['wins']:2d}  median rel {s['median_rel']:.3g}")
    print(f"wrote {out / 'fidelity.md'} and {out / png} in {time.perf_counter() - t0:.0f} s")
    return rows


if __name__ == "__main__":
    main()
