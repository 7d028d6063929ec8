"""The detect stage's kernel: sampling-aware hole detection for 2-D (projected) point clouds.

A pure numerical kernel (numpy and scipy only, no I/O, no global state except optional stage timings):
``detect_sampling_holes(xy) -> SamplingHoles``.

Why one fixed cell fails
------------------------
Gridding at 3 x the median spacing and calling every enclosed empty cell region a hole mistakes *chance gaps*
for holes: for a Poisson process of density rho a given disc of radius r is empty with probability
exp(-pi rho r^2), so the largest chance gap among N points grows like sqrt(log N / (pi rho)); scanlines leave
empty strips between lines; swath overlaps and range fall-off change the density from place to place; and a
jittered grid has almost no chance gaps, so holes of 3-4 spacings are real there and a coarse cell hides them.

The statistic: the distance to the scan
---------------------------------------
Everything is decided on D(x), the distance from x to the nearest point (the radius of the largest empty disc
centred at x), on a fine grid, relative to what the *local* sampling leaves empty.

1. Grid and D. Cell = 0.9 x the local spacing of the densest 10 % of the points (0.55 x for regular sampling:
   nearest-neighbour distance CV < 0.35, i.e. grids, jittered grids, scanlines; 0.75 x for regular sampling with
   anisotropic neighbour offsets, scanlines, see "Cost"; exactly gridded input uses its pitch, see below). Each
   occupied cell keeps one of its points; every cell takes its nearest occupied cell
   (``ndimage.distance_transform_edt``'s feature transform, ties included; computed by a ring search where the
   nearest is within 5 cells, the transform itself on windows elsewhere) and D is the distance from the cell
   centre to that cell's point. This over-estimates the exact distance by at most sqrt(2) cells; every decision
   that matters is re-measured exactly (k-d tree of the nearby points).
2. Local statistics per tile (~1024 points; 16 sub-tiles each), area-based so they do not depend on the grid
   resolution: the footprint is the cells inside the points' bounding box within 4 x the tile's median D; the
   local spacing s = sqrt(footprint area / points) = 1/sqrt(rho); the local gap scale g = 90th percentile of
   D over the footprint. g measures what the sampling leaves empty (Poisson: 0.86 s; scanlines: ~0.9 x half
   the line spacing; jittered grid: ~0.6 pitch), so it follows density steps, fall-off, scanline anisotropy
   and swath overlaps alike. Tiles mostly covered by a hole or by the outside are not valid and take their
   nearest valid tile's values; tile values are limited to 1.25 x their 3x3 median (a hole over-estimates its
   tile's statistics); each tile then uses the largest g and s of its 3x3 neighbourhood (conservative at
   density steps). The grid's bias on g (D_grid^2 ~ D^2 + k cell^2, k measured with exact distances in the
   tail sample) is taken out, so that g is comparable between regions of different spacing / cell.
3. Tail of the chance gaps, per point. Gaps are the local maxima of D. In a sample of ~250k points (4 blocks
   of tiles) the largest gaps are re-measured exactly (max exact D over the gap's cell and its 4 neighbours)
   and normalised, v = D/g. The rate Lambda(v) of chance gaps per point with size above v is fitted as
   ``ln Lambda(v) = ln lambda2 - beta (v^2 - q2^2)`` through Lambda(q1) = lambda1 = 1e-2 and
   Lambda(q2) = lambda2 = 1e-3 per point: a Gaussian/Rayleigh tail, the form of Poisson sampling's
   (u = pi rho D^2: rate ~ (1 + u) exp(-u)); jittered and scanline sampling have bounded gaps, for which the
   fit is conservative. Real holes must be much rarer than 1e-3 per point not to move q2; for regular
   sampling, gaps deeper than the min_spacings floor (which chance gaps never reach there) are left out of
   the fit, so that many small holes (e.g. 441 in 1M points) do not inflate it. Below 2000 sample points the
   Poisson tail is used.
4. Threshold. A hole core is a cell whose exact D exceeds ``T = max(t* g, min_spacings / 2 x s)`` with
   ``t*^2 = q2^2 + ln(lambda2 / false_rate) / beta`` (t* >= 1.1 q2): the expected number of chance gaps above
   T is ``false_rate`` per point (default 1e-6, so that "at most 3 per million" holds with margin; each false
   hole needs a chance gap above T). Poisson: T ~ 2.2-2.3 s. The ``min_spacings`` floor (an empty disc at
   least 3 local spacings across) binds for regular sampling, where t* g is ~1.1 x the largest regular gap.
5. Hole region and area. Seeds: the components of {D >= r_o}, r_o = 1.3 g (g on the grid distance; above the
   largest regular gaps, so they do not percolate along scanline strips), that hold a core and do not touch
   the grid border (the outside of the footprint is never a hole). The region is the union of the empty discs
   of radius r_o centred in the seeds (the r_o-opening of the empty space) cut to {D > r_a}, r_a = f x the
   sub-tile's mean distance to the scan. f is calibrated on the cloud's own sampling: synthetic disc holes (3
   and 8 local spacings) are cut in up to 12 hole-free tiles, detected the same way, and f is the level at
   which their area equals the area the sampling resolves, the area of the removed points' Voronoi cells (the
   disc's area on average for Poisson sampling; whole line segments or nodes for scanlines and grids).
   Area = cells x cell^2.

Exactly gridded input (all x and all y on one axis-aligned lattice of one pitch, e.g. DEM nodes) is
recognised and handled at the lattice's own resolution: the detection grid is the lattice (each node a cell
centre), D is exact, a hole is an 8-connected region of missing nodes not connected to the border whose
deepest node is at least ``min_spacings / 2`` pitches from every present node (3 x 3 missing nodes for the
default), and its area is missing nodes x pitch^2.

Cost. The full-grid arrays are D (float32), the occupancy and the ring pass's codes and unresolved cells (a byte
a cell each), the points kept by the occupied cells, the seed mask and the labels (int32); everything else is
formed a block at a time (a row of tiles or sub-tiles, ~128k cells, or 2**20 points). The nearest occupied cell is
kept as a code per cell (its offset's index in the 5-cell ring; the far cells listed apart) and D is computed
from it block by block; the point kept by an occupied cell is held by its coordinates (8 bytes a cell) where the
grid has at most 2 cells a point, else by its index (4 bytes a cell), whose memory D then takes over one block
behind; the seed mask {D >= r_o}, the candidate cores (D > T, with float32 thresholds that compare alike) and the
sub-tiles' sums are one pass; the seeds' boxes come from windows grown around their cores, and the labels take the
seed labels' memory. The results are those of the whole-grid computation to the bit (labels, areas, depths,
thresholds, tail fit: checked on the test clouds, ``bench_detect.py``'s and the sample scans). 10 M points,
in-process best of 3 at load 1-2, against the whole-grid code: random (Poisson, 15 M cells) 1.95-2.17 ->
1.44-1.57 s, traced peak 392 -> 256 MiB; scanlines 1 x 5, two swaths (57 M cells) 5.83-6.25 -> 2.65-2.78 s,
1411 -> 546 MiB. The points' sub-tile indices (4 bytes a point) are let go once the cores are checked, before the
labels are formed (the peak on scanlines: 546 -> 508 MiB). ``grid_like`` finds the points of its boxes a chunk of
points at a time (their rows once, the columns of the candidates within the chunk): the same points in the same
order, 10 M random 0.195 -> 0.154 s.

Scanlines take a coarser cell. The fine cell of regular sampling (0.55 x) makes the cores (exact D > T) of a grid's
smallest holes, discs ~0.3 pitch across, hold a cell centre. On scanlines the densest 10 % of the points are where
swaths overlap, so that cell is 0.39 x a single swath's spacing, ~6 cells a point (10 M points at 1 x 5, two swaths:
57 M cells). Regular sampling with anisotropic neighbour offsets (anisotropy >= 1.5 in the 12 windows; grids 1.0,
1 x 5 scanlines 2.3-2.9) takes 0.75 x: ~0.53 x a single swath's spacing (a grid's resolution) and 0.75 x in the
overlaps, where T (the min_spacings floor, 1.5 spacings) is 2 cells. Square cells keep every step's isotropic
metric (ring offsets, scipy's ties, discs, k-d trees) whatever the lines' direction, so no rotation into their
frame is needed; rectangular cells would need the metric in each of those steps. Where the windows all fall in
overlaps (which can look isotropic) the 0.55 x cell stays. Measured against 0.55 x: the test cloud's 12 holes
(radius 4-20, one swath and overlap) all found, 0 false, areas / true 0.77-1.25 (0.85-1.21); 4 M scanlines of
``bench_detect.py`` 3/3, 0 false; discs just above the floor (radius 1.6-2.5 local spacings, 1 x 5 and 1 x 8 lines,
axis-aligned and rotated 0.5 rad, 8 clouds) 54/64 found (58/64), 6 false holes on 1 x 8 lines (10); 14 hole-free
clouds of 1-2 M points (1 x 4 to 1 x 10, rotated 0-1.2 rad) 1 false hole (2), all at the ragged ends of rotated lines
(edge tiles' statistics), none inside. 10 M scanlines, in-process best of 3 at load 0.4-0.8: 2.71 -> 1.60 s, traced
peak 508 -> 280 MiB (32 M cells).

Measured false-hole rates, areas and timings: ``benchmarks/bench_detect.py`` -> ``benchmarks/results/detect.md``.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from stages.blocks import column_bounds, cores, for_blocks

__all__ = ["raster_lattice", "SamplingHoles", "detect_sampling_holes", "grid_like", "LatticeGaps", "lattice_gaps",
           "enclosed_labels"]

_EIGHT = np.ones((3, 3), dtype=bool)
_L1, _L2 = 0.01, 0.001          # tail-fit levels: chance gaps per point above q1, q2
_R_OPEN = 1.3                   # seed level r_o, in units of the local gap scale g
_R_AREA = 1.45                  # area level r_a in units of the mean distance to the scan, when not calibrated
_T_MIN_FACTOR = 1.1             # t* >= 1.1 q2 (a margin above the observed tail)
_SUB = 4                        # sub-tiles per tile side for the area level
_CAL_TILES = 12                 # tiles with a synthetic hole for the area-level calibration
_CELL = 0.9                     # detection cell, in local spacings of the densest 10 % of the points ...
_CELL_REGULAR = 0.55            # ... finer for regular sampling, where holes of 3 spacings are detectable
_CELL_ANISO = 0.75              # ... and 0.75 x for anisotropic regular sampling (scanlines), see the docstring
_REGULAR_CV = 0.35              # NN-distance coefficient of variation below which sampling is 'regular'
_GRID_ANISOTROPY = 1.5          # neighbour-offset anisotropy below which regular sampling is grid-like
_MARGIN = 4                     # empty cells of margin around the points' bounding box
_TAIL_POINTS = 250_000           # points in the tiles sampled for the exact tail ...
_TAIL_BLOCKS = 4                # ... in this many square blocks of tiles
_LIMIT = 1.25                   # tile statistics are limited to 1.25 x their 3x3 neighbourhood median
_MED_MAX = 2.5                  # a valid tile's median distance is below 2.5 x sqrt(area / points)
_CAP = 4.0                      # footprint: cells within 4 x the median distance to the scan
_MIN_TAIL_POINTS = 2000          # fewer points in the tail sample: Poisson tail
_LN10 = float(np.log(10.0))     # Poisson: g = q90 of D = sqrt(ln 10 / (pi rho)), so u = ln(10) v^2
_NBINS = 256                    # histogram bins (1/16 octave) for the per-tile quantiles of D, ...
_BIN_LO = 0.125                 # ... from 1/8 cell up (16 octaves)
_BIN_BASE = int(np.array(_BIN_LO, dtype=np.float32).view(np.int32)) >> 19
_CHUNK = 1 << 20                # points a chunk where per-point work goes in chunks (small temporaries)


@dataclass(frozen=True, eq=False)
class SamplingHoles:
    """Result of :func:`detect_sampling_holes`.

    Grid: cell ``(i, j)`` (row i, column j) covers ``x in [x0 + j*cell, x0 + (j+1)*cell)``,
    ``y in [y0 + i*cell, y0 + (i+1)*cell)`` with ``(x0, y0) = grid_origin``. Tiles are blocks of
    ``tile x tile`` cells; tile ``(I, J)`` holds cells ``[I*tile, (I+1)*tile) x [J*tile, (J+1)*tile)``.

    Attributes
    ----------
    cell : float
        Detection grid cell, scan units.
    grid_origin : ndarray, shape (2,)
    shape : (int, int)
        ``(ny, nx)``.
    labels : ndarray of int32, shape (ny, nx)
        0 = not a hole (data, chance gap or outside the footprint), k >= 1 = cells of hole k.
    n_holes : int
    area : ndarray, shape (K,)
        Hole areas (cells x cell^2), scan units^2.
    cells : ndarray of int64, shape (K,)
    centroid : ndarray, shape (K, 2)
    bbox : ndarray, shape (K, 4)
        ``(x_min, x_max, y_min, y_max)`` of each hole's cells.
    depth : ndarray, shape (K,)
        Largest distance from the hole to the scan (radius of its largest empty disc), scan units.
    expected_chance : ndarray, shape (K,)
        Expected number of chance gaps in the whole cloud at least as deep, relative to their local gap scale,
        from the fitted tail (0 for gridded input): a hole's significance (real holes: << 1; a hole near 1 may
        be a chance gap).
    tile : int
        Tile side, in cells.
    local_spacing : ndarray, shape (nty, ntx)
        Local point spacing 1/sqrt(density) per tile, scan units (density = points / footprint area of the
        tile; tiles without enough data take their nearest valid tile's value).
    gap_scale : ndarray, shape (nty, ntx)
        Local gap scale g per tile (90th percentile of the distance to the scan over the tile's footprint),
        scan units, after the 3x3 maximum.
    threshold : ndarray, shape (nty, ntx)
        Detection threshold T per tile: a hole needs a point farther than T from the scan, scan units.
    tile_valid : ndarray of bool, shape (nty, ntx)
        Tiles with enough data for their own statistics.
    n_points : int
    median_spacing : float
        Median nearest-neighbour distance (exact, in a few windows of ~64 points).
    spacing : float
        Median local spacing over the points (point-weighted median of ``local_spacing``).
    threshold_factor : float
        t*, the threshold in units of g from the tail fit.
    median_threshold : float
        Point-weighted median of ``threshold``, scan units.
    tail : dict
        The chance-gap tail fit: ``lambda1, lambda2`` (gaps per point), ``q1, q2`` (their normalised sizes),
        ``beta``, ``sample_points``, and the calibrated ``area_level`` f with ``area_calibration_tiles``.
    expected_false : float
        Expected number of false (chance) holes at the thresholds used, from the fitted tail.
    false_rate, min_spacings : float
        The options used.
    gridded : bool
        Whether the input was recognised as an exact grid.
    pitch : float or None
        The grid pitch when gridded.
    anisotropy : float
        Diagnostic: sqrt of the eigenvalue ratio of the covariance of offsets to the 8 nearest neighbours
        (1 for isotropic sampling, large for scanlines).
    direction : float
        Diagnostic: angle (radians, from +x) of the principal neighbour-offset direction.
    regular : bool
        Whether the sampling was judged regular (nearest-neighbour distance CV < 0.35: grids, jittered grids,
        scanlines), which selects the finer detection cell (0.55 x; 0.75 x with ``anisotropy`` >= 1.5).
    nn_cv : float
        Coefficient of variation of the nearest-neighbour distance (0.52 for Poisson sampling).
    distance : ndarray of float32, shape (ny, nx), or None
        D in scan units, when asked for (``return_distance=True``).
    """

    cell: float
    grid_origin: np.ndarray
    shape: tuple
    labels: np.ndarray
    n_holes: int
    area: np.ndarray
    cells: np.ndarray
    centroid: np.ndarray
    bbox: np.ndarray
    depth: np.ndarray
    expected_chance: np.ndarray
    tile: int
    local_spacing: np.ndarray
    gap_scale: np.ndarray
    threshold: np.ndarray
    tile_valid: np.ndarray
    n_points: int
    median_spacing: float
    spacing: float
    threshold_factor: float
    median_threshold: float
    tail: dict
    expected_false: float
    false_rate: float
    min_spacings: float
    gridded: bool
    pitch: float | None
    anisotropy: float
    direction: float
    regular: bool
    nn_cv: float
    distance: np.ndarray | None = None

    def cell_of(self, xy):
        """Grid ``(row, col)`` of points ``xy`` (K, 2) -> int64 (K, 2) (may be outside the grid)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return np.floor((xy[:, ::-1] - self.grid_origin[::-1]) / self.cell).astype(np.int64)

    def cell_centers(self, rows, cols):
        """Centres (K, 2) of cells ``(rows, cols)``."""
        return np.stack([self.grid_origin[0] + (np.asarray(cols) + 0.5) * self.cell,
                         self.grid_origin[1] + (np.asarray(rows) + 0.5) * self.cell], axis=-1)

    def per_cell(self, tile_field):
        """Expand a per-tile field (nty, ntx) to the grid (ny, nx)."""
        f = np.repeat(np.repeat(np.asarray(tile_field), self.tile, axis=0), self.tile, axis=1)
        return f[:self.shape[0], :self.shape[1]]

    def summary(self):
        """Detection parameters and holes as a plain dict (for a report)."""
        return {
            "n_points": self.n_points, "gridded": self.gridded, "pitch": self.pitch, "cell": self.cell,
            "median_spacing": self.median_spacing, "local_spacing_median": self.spacing,
            "local_spacing_range": [float(np.nanmin(self.local_spacing)), float(np.nanmax(self.local_spacing))],
            "regular": self.regular, "nn_cv": self.nn_cv,
            "threshold_factor": None if np.isnan(self.threshold_factor) else self.threshold_factor,
            "threshold_median": self.median_threshold,
            "threshold_range": [float(np.nanmin(self.threshold)), float(np.nanmax(self.threshold))],
            "false_rate": self.false_rate, "expected_false": self.expected_false,
            "min_spacings": self.min_spacings, "anisotropy": self.anisotropy, "tail": self.tail,
            "holes": [{"id": k + 1, "area": float(self.area[k]), "cells": int(self.cells[k]),
                       "centroid": self.centroid[k].tolist(), "bbox": self.bbox[k].tolist(),
                       "depth": float(self.depth[k]), "expected_chance": float(self.expected_chance[k])}
                      for k in range(self.n_holes)],
        }


def detect_sampling_holes(xy, *, cell=None, false_rate=1e-6, min_spacings=3.0, tile_points=1024,
                          detect_grid=True, max_cells=None, return_distance=False):
    """Find the holes of a 2-D point sampling: places farther from every point than the local sampling explains.

    Parameters
    ----------
    xy : array_like, shape (N, 2)
        Point coordinates in the local plane, N >= 3, finite.
    cell : float, optional
        Detection grid cell. Default: 0.9 x (0.55 x for regular sampling, 0.75 x for regular sampling with
        anisotropic neighbour offsets: scanlines) the local spacing of the densest 10 % of the points, enlarged
        if needed so the grid has at most ``max_cells`` cells; for gridded input, the grid pitch. Giving ``cell``
        forces the statistical (non-gridded) path.
    false_rate : float, optional
        Target expected number of false (chance) holes per point; default 1e-6 (1 per million points, so that
        at most 3 per million holds with margin).
    min_spacings : float, optional
        A hole must hold an empty disc at least this many local spacings (1/sqrt(density)) across (gridded
        input: a missing node at least ``min_spacings / 2`` pitches from every present node). Default 3. Binds
        only for regular sampling; 0 reports every missing node of a grid.
    tile_points : int, optional
        Points per tile (at the median density) for the local statistics. Default 1024 (fewer for clouds under
        16k points: at least ~16 tiles).
    detect_grid : bool, optional
        Recognise exactly gridded input (default True).
    max_cells : int, optional
        Largest detection grid; default ``max(16 N, 2**22)``, at most 2.5e8.
    return_distance : bool, optional
        Keep the distance field D (ny, nx) float32 in the result.

    Returns
    -------
    SamplingHoles

    Raises
    ------
    ValueError
        If ``xy`` is not of shape (N, 2), has fewer than 3 points, holds NaN or inf, spans no area, or an option
        is out of range.
    """
    xy, box = _check(xy, cell=cell, false_rate=false_rate, min_spacings=min_spacings, tile_points=tile_points)
    n = len(xy)
    if max_cells is None:
        max_cells = int(min(max(16 * n, 1 << 22), 250_000_000))
    if detect_grid and cell is None:
        lattice = _detect_lattice(xy)
        if lattice is not None:
            return _gridded(xy, lattice, min_spacings=min_spacings, false_rate=false_rate,
                            return_distance=return_distance)
    return _statistical(xy, box, cell=cell, false_rate=false_rate, min_spacings=min_spacings,
                        tile_points=int(tile_points), max_cells=int(max_cells), return_distance=return_distance)


# ----------------------------------------------------------------------------------------------------------------
# input checks


def _check(xy, *, cell, false_rate, min_spacings, tile_points):
    arr = np.asarray(xy)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"detect_sampling_holes: xy must have shape (N, 2), got {arr.shape}")
    if arr.shape[0] < 3:
        raise ValueError(f"detect_sampling_holes: need at least 3 points, got {arr.shape[0]}")
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise ValueError(f"detect_sampling_holes: xy must be real numbers, got dtype {arr.dtype}")
    arr = np.asarray(arr, dtype=np.float64)
    lo, hi = column_bounds(arr)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):  # NaN propagates through min and max; so does inf
        bad = ~np.isfinite(arr)
        if bad.any():
            rows = np.flatnonzero(bad.any(axis=1))
            raise ValueError(f"detect_sampling_holes: xy holds non-finite values (NaN or inf) in {len(rows)} "
                             f"point(s), first at row {rows[0]}")
    ext = hi - lo
    if not (ext > 0).all():
        raise ValueError(f"detect_sampling_holes: the points span no area (extent {ext[0]:g} x {ext[1]:g})")
    if cell is not None and not (np.isfinite(cell) and cell > 0):
        raise ValueError(f"detect_sampling_holes: cell must be a positive finite number, got {cell!r}")
    if not (0 < false_rate < 1):
        raise ValueError(f"detect_sampling_holes: false_rate must be in (0, 1), got {false_rate!r}")
    if not (np.isfinite(min_spacings) and min_spacings >= 0):
        raise ValueError(f"detect_sampling_holes: min_spacings must be >= 0, got {min_spacings!r}")
    if not (int(tile_points) == tile_points and tile_points >= 16):
        raise ValueError(f"detect_sampling_holes: tile_points must be an integer >= 16, got {tile_points!r}")
    return arr, (lo, hi)


# ----------------------------------------------------------------------------------------------------------------
# gridded input


def _axis_pitch(v, sample):
    """Pitch and a node coordinate if every value of ``v`` is on one 1-D lattice, else None."""
    u = np.unique(sample)
    if len(u) < 2:
        return None
    scale = max(abs(float(u[0])), abs(float(u[-1])), 1e-300)
    d = np.diff(u)
    d = d[d > 1e-12 * scale]
    if len(d) == 0:
        return None
    h = float(d.min())
    k = d / h
    if np.abs(k - np.rint(k)).max() > 1e-6:
        return None
    span = float(u[-1] - u[0])
    h = span / np.rint(span / h)  # the span's pitch: least rounding error
    r = (v - u[0]) * (1.0 / h)
    if np.abs(r - np.rint(r)).max() > 1e-6:
        return None
    return h, float(u[0])


def _detect_lattice(xy, sample=20_000):
    """(pitch, x0, y0) if all points lie on one axis-aligned square lattice, else None."""
    n = len(xy)
    idx = np.arange(n) if n <= sample else np.random.default_rng(0).choice(n, sample, replace=False)
    sx = _axis_pitch(xy[:, 0], xy[idx, 0])
    if sx is None:
        return None
    sy = _axis_pitch(xy[:, 1], xy[idx, 1])
    if sy is None or abs(sx[0] - sy[0]) > 1e-9 * max(sx[0], sy[0]):
        return None
    return sx[0], sx[1], sy[1]


def raster_lattice(xy, *, min_fill=0.25, offset=None):
    """The lattice of a raster handed over as points: ``(pitch, x0, y0)`` when every point lies on one
    axis-aligned square lattice (to 1e-6 of the pitch) and the points hold at least ``min_fill`` of its nodes in
    their bounding box, else None. The fill test keeps out clouds whose coordinates are merely quantised (LAS
    integers at 1 mm lie on a lattice too, with one node in millions taken).

    Parameters
    ----------
    xy : ndarray, shape (N, 2)
    offset : ndarray, shape (2,), optional
        Judge ``xy - offset`` (the same answer), formed only when a sample of it lies on a lattice: most clouds
        fail on the sample and never pay for the subtraction.
    """
    if len(xy) < 4:
        return None
    if offset is not None:
        n = len(xy)
        idx = np.arange(n) if n <= 20_000 else np.random.default_rng(0).choice(n, 20_000, replace=False)
        if _detect_lattice(xy[idx] - offset, sample=len(idx)) is None:  # the sample alone fails: so does xy
            return None
        xy = xy - offset
    lattice = _detect_lattice(xy)
    if lattice is None:
        return None
    h = lattice[0]
    nodes = np.prod(np.rint(np.ptp(xy, axis=0) / h) + 1)
    return lattice if len(xy) >= min_fill * nodes else None


def _gridded(xy, lattice, *, min_spacings, false_rate, return_distance):
    h, x0, y0 = lattice
    n = len(xy)
    i = np.rint((xy[:, 0] - x0) / h).astype(np.int64)
    j = np.rint((xy[:, 1] - y0) / h).astype(np.int64)
    imin, jmin = int(i.min()), int(j.min())
    col = i - imin + 1
    row = j - jmin + 1
    nx, ny = int(col.max()) + 2, int(row.max()) + 2
    origin = np.array([x0 + (imin - 1) * h - 0.5 * h, y0 + (jmin - 1) * h - 0.5 * h])
    occ = np.zeros(ny * nx, dtype=bool)
    occ[row * nx + col] = True
    occ = occ.reshape(ny, nx)
    empty = ~occ
    dist = ndimage.distance_transform_edt(empty).astype(np.float32)  # exact node-to-node distances / h
    lab, m = ndimage.label(empty, structure=_EIGHT)
    t_min = 0.5 * float(min_spacings)
    outside = np.zeros(m + 1, dtype=bool)
    outside[np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))] = True
    outside[0] = True
    deep = ndimage.maximum(dist, lab, np.arange(1, m + 1)) if m else np.zeros(0)
    keep = np.zeros(m + 1, dtype=bool)
    keep[1:] = np.asarray(deep) >= t_min - 1e-6
    keep &= ~outside
    relabel = np.zeros(m + 1, dtype=np.int32)
    relabel[keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
    labels = relabel[lab]
    tile = 32
    nty, ntx = -(-ny // tile), -(-nx // tile)
    tcount = np.bincount((row // tile) * ntx + col // tile, minlength=nty * ntx).reshape(nty, ntx)
    valid = tcount > 0
    spacing = np.where(valid, h, np.nan)
    thr = np.where(valid, max(t_min, 0.0) * h, np.nan)
    holes = _hole_table(labels, origin, h, dist, None, 1)
    return SamplingHoles(
        cell=float(h), grid_origin=origin, shape=(ny, nx), labels=labels, n_holes=holes["n"],
        area=holes["cells"] * h * h, cells=holes["cells"], centroid=holes["centroid"], bbox=holes["bbox"],
        depth=holes["depth"] * h, expected_chance=np.zeros(holes["n"]), tile=tile, local_spacing=spacing,
        gap_scale=np.where(valid, h * np.sqrt(0.5), np.nan), threshold=thr, tile_valid=valid, n_points=n,
        median_spacing=float(h), spacing=float(h), threshold_factor=float("nan"),
        median_threshold=float(t_min * h), tail={}, expected_false=0.0, false_rate=float(false_rate),
        min_spacings=float(min_spacings), gridded=True, pitch=float(h), anisotropy=1.0, direction=0.0,
        regular=True, nn_cv=0.0,
        distance=(dist * np.float32(h)) if return_distance else None)


# ----------------------------------------------------------------------------------------------------------------
# scattered input


def _weighted_quantile(values, weights, q):
    order = np.argsort(values)
    cw = np.cumsum(weights[order], dtype=np.float64)
    return values[order][min(np.searchsorted(cw, q * cw[-1]), len(cw) - 1)]


def _fill_nearest(field, valid):
    """Give invalid tiles the value of their nearest valid tile."""
    if valid.all() or not valid.any():
        return field.copy()
    idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
    return field[idx[0], idx[1]]


def _block_bincount(idx, size):
    """``np.bincount(idx, minlength=size)`` of 4-byte indices, a block at a time: no 8-byte copy of all of them
    (whole where the grid is larger than a block, where a block's counts would cost more than its indices)."""
    if size > _CHUNK:
        return np.bincount(idx, minlength=size)
    count = np.zeros(size, dtype=np.int64)
    for s in range(0, len(idx), _CHUNK):
        count += np.bincount(idx[s:s + _CHUNK], minlength=size)
    return count


def _nonzero2d(mask):
    """``np.nonzero`` of a 2-D mask, the same (rows, cols) in the same order: from the flat indices, which numpy
    finds 4-30x faster than the 2-D ones (the sparser the mask, the larger the gain). Two index arrays at a time,
    as numpy's: the columns take the flat indices' memory."""
    flat = np.flatnonzero(mask)
    rows = flat // mask.shape[1]
    return rows, np.remainder(flat, mask.shape[1], out=flat)


def _blocks(a, k):
    """Expand a per-block field (by, bx) to per-cell (by*k, bx*k)."""
    return np.repeat(np.repeat(a, k, axis=0), k, axis=1)


def _statistical(xy, box, *, cell, false_rate, min_spacings, tile_points, max_cells, return_distance):
    n = len(xy)
    x, y = xy[:, 0], xy[:, 1]
    lo, hi = box  # the points' bounding box, from the input checks
    ext = hi - lo

    # --- coarse density (cells of ~64 points at the bounding box's mean density): typical and dense spacing
    c0 = max(float(np.sqrt(ext[0] * ext[1] * 64.0 / n)), float(ext.max()) / 4096.0)
    ncx = int(ext[0] / c0) + 1
    ncy = int(ext[1] / c0) + 1
    cid = np.empty(n, dtype=np.int32 if ncx * ncy < 2 ** 31 else np.int64)

    def coarse_block(s, e):  # blocks of points (small temporaries), on threads
        t = y[s:e] - lo[1]
        t *= 1.0 / c0
        cy = t.astype(cid.dtype)
        np.minimum(cy, ncy - 1, out=cy)
        cy *= ncx
        np.subtract(x[s:e], lo[0], out=t)
        t *= 1.0 / c0
        cx = t.astype(cid.dtype)
        np.minimum(cx, ncx - 1, out=cx)
        np.add(cy, cx, out=cid[s:e])

    for_blocks(n, _CHUNK, coarse_block)
    ccount = _block_bincount(cid, ncx * ncy)
    cc_occ = ccount[ccount > 0].astype(np.float64)
    rho_med = _weighted_quantile(cc_occ, cc_occ, 0.5) / c0 ** 2
    rho_hi = _weighted_quantile(cc_occ, cc_occ, 0.9) / c0 ** 2
    # nearest-neighbour statistics in a few windows of coarse cells: median spacing, regularity, anisotropy
    med_nn, nn_cv, aniso, direction = _nn_stats(xy, cid, ncx, ncy)
    cid = None  # (its memory back; the block function above refers to it)
    regular = nn_cv < _REGULAR_CV
    # regular sampling whose neighbour offsets are anisotropic (scanlines) takes a coarser cell; grid-like sampling
    # (and scanlines whose windows all fall where swaths overlap and look isotropic) keeps the finer one
    factor = (_CELL_ANISO if not aniso < _GRID_ANISOTROPY else _CELL_REGULAR) if regular else _CELL
    c = float(cell) if cell is not None else factor / np.sqrt(rho_hi)
    need = (ext[0] / c + 2 * _MARGIN + 1) * (ext[1] / c + 2 * _MARGIN + 1)
    if need > max_cells:
        c *= float(np.sqrt(need / max_cells)) * 1.01
    tp = min(tile_points, max(n // 16, 256))  # small clouds: at least ~16 tiles
    tc = _SUB * int(np.clip(np.rint(np.sqrt(tp / rho_med) / c / _SUB), 2, 128))

    # --- the fine grid, padded to whole tiles
    ntx = -(-(int(ext[0] / c) + 1 + 2 * _MARGIN) // tc)
    nty = -(-(int(ext[1] / c) + 1 + 2 * _MARGIN) // tc)
    nx, ny = ntx * tc, nty * tc
    origin = lo - _MARGIN * c
    D, psub = _distance_field(xy, origin, c, ny, nx, tc // _SUB, ntx * _SUB)
    nsub = _block_bincount(psub, nty * ntx * _SUB * _SUB).reshape(nty * _SUB, ntx * _SUB)
    ntile = nsub.reshape(nty, _SUB, ntx, _SUB).sum(axis=(1, 3))

    bbox_cells = (_MARGIN, min(int((hi[1] - origin[1]) / c) + 1, ny),
                  _MARGIN, min(int((hi[0] - origin[0]) / c) + 1, nx))
    ctx = dict(bbox_cells=bbox_cells, D=D, xy=xy, psub=psub, nsub=nsub, regular=bool(regular),
               origin=origin, c=c, tc=tc, ntx=ntx, nty=nty, ntile=ntile,
               n=n, false_rate=false_rate, min_spacings=min_spacings, tile_points=tp)
    del psub  # held by ctx alone: _find drops it before the labels are formed
    st = _tile_stats(ctx)
    labels, windows = _find(ctx, st)

    g_eff, T, valid, s = st["g_eff"], st["T"], st["valid"], st["s"]
    holes = _hole_table(labels, origin, c, D, g_eff, tc, windows)
    if holes["n"]:  # significance: expected chance gaps at least as deep (relative to g) in the whole cloud
        chance = np.minimum(n * _tail_rate(holes["vmax"], st), n)
    else:
        chance = np.zeros(0)

    wts = ntile.ravel().astype(np.float64)
    return SamplingHoles(
        cell=c, grid_origin=origin, shape=(ny, nx), labels=labels, n_holes=holes["n"],
        area=holes["cells"] * c * c, cells=holes["cells"], centroid=holes["centroid"], bbox=holes["bbox"],
        depth=holes["depth"] * c, expected_chance=chance, tile=tc, local_spacing=s,
        gap_scale=g_eff * c, threshold=T * c, tile_valid=valid, n_points=n, median_spacing=med_nn,
        spacing=float(_weighted_quantile(s.ravel(), wts, 0.5)), threshold_factor=float(st["t_star"]),
        median_threshold=float(_weighted_quantile(T.ravel() * c, wts, 0.5)),
        tail={"lambda1": st["l1"], "lambda2": st["l2"], "q1": st["q1"], "q2": st["q2"], "beta": st["beta"],
              "sample_points": st["n_s"], "grid_bias_k": st["k_bias"], "area_level": st["f_area"],
              "area_calibration_tiles": st["n_cal"]},
        expected_false=st["expected_false"], false_rate=float(false_rate), min_spacings=float(min_spacings),
        gridded=False, pitch=None, anisotropy=aniso, direction=direction, regular=bool(regular),
        nn_cv=float(nn_cv),
        distance=(D * np.float32(c)) if return_distance else None)


def _distance_field(xy, origin, c, ny, nx, ts, nsx):
    """D (float32 (ny, nx), grid units): distance from each cell centre to the point kept by its nearest occupied
    cell (nearest by EDT over cell centres), and every point's sub-tile index (sub-tiles of ``ts`` cells, ``nsx``
    per row)."""
    inv = np.float32(1.0 / c)
    # relative coordinates in float64 first (inputs may be ~1e6 with spacings ~0.1), then grid units in float32
    # (exact to ~1e-3 cell on grids < 16k cells wide)
    n_pts, n = len(xy), ny * nx
    fxy = np.empty((n_pts, 2), dtype=np.float32)  # interleaved: one gather fetches both coordinates
    pxy = fxy.view(np.uint64).ravel()  # a point's two coordinates as one item: a 1-D gather is 4x faster
    # the occupancy with the ring pass's margin of _RING empty cells around it (its shifted views need them)
    W = nx + 2 * _RING
    ptype = np.int64 if (ny + 2 * _RING) * W >= 2 ** 31 else np.int32
    occ_flat = np.zeros((ny + 2 * _RING) * W, dtype=bool)
    psub = np.empty(n_pts, dtype=np.int32)

    def grid_block(s, e):  # blocks of points on threads: each writes its own rows, and True to the occupancy
        fxy[s:e, 0] = np.subtract(xy[s:e, 0], origin[0])
        fxy[s:e, 1] = np.subtract(xy[s:e, 1], origin[1])
        fxy[s:e] *= inv
        ix = fxy[s:e, 0].astype(np.int32)
        iy = fxy[s:e, 1].astype(np.int32)
        fp = (iy + _RING).astype(ptype, copy=False) * ptype(W)
        fp += ix
        fp += _RING
        occ_flat[fp] = True
        ix //= ts
        iy //= ts
        iy *= nsx
        np.add(iy, ix, out=psub[s:e])

    for_blocks(n_pts, _CHUNK, grid_block)
    occp = occ_flat.reshape(ny + 2 * _RING, W)
    occ_flat = None  # (the block function above refers to it)
    near = _nearest_codes(occp[_RING:ny + _RING, _RING:nx + _RING], occp)  # scipy's feature transform, cheaply
    del occp
    # one point per occupied cell (the last one written): its coordinates on the grid where the grid has at most
    # 2 cells a point (8 bytes a cell; the gathers below then run along the grid, not across the points), else
    # its index (4 bytes a cell), whose memory D then takes over
    itype = np.int64 if n >= 2 ** 31 else np.int32
    by_index = n > 2 * n_pts
    src = np.zeros(n, dtype=np.int64 if n_pts >= 2 ** 31 else np.int32) if by_index else np.empty(n, np.uint64)

    def flat_cells(s):
        e = min(s + _CHUNK, n_pts)
        flat = fxy[s:e, 1].astype(np.int32).astype(itype, copy=False) * itype(nx)
        flat += fxy[s:e, 0].astype(np.int32)
        return flat

    # in chunks of points, in order (the last point of a cell is kept); the next chunk's cells are computed on a
    # second thread while this chunk is written
    with ThreadPoolExecutor(1) as pool:
        nxt = pool.submit(flat_cells, 0)
        for s in range(0, n_pts, _CHUNK):
            e = min(s + _CHUNK, n_pts)
            flat = nxt.result()
            if e < n_pts:
                nxt = pool.submit(flat_cells, e)
            src[flat] = np.arange(s, e, dtype=src.dtype) if by_index else pxy[s:e]
    del flat
    if not by_index:
        del fxy, pxy
    compact = not isinstance(near, np.ndarray)
    # D in the index array's memory, one block of rows behind: a block's nearest cells lie within _RING rows of
    # it (the far ones are gathered first), so the rows overwritten are read no more
    in_place = by_index and compact and src.dtype == np.int32
    D = src.view(np.float32) if in_place else np.empty(n, dtype=np.float32)
    if compact:
        fix_idx, fix_val = near[2], near[3]
        fix_p = pxy[src[fix_val]] if by_index else src[fix_val]
    xc = np.arange(nx, dtype=np.float32) + np.float32(0.5)
    yc = np.arange(ny, dtype=np.float32) + np.float32(0.5)
    # in blocks of rows, so that the nearest cells' indices and the coordinates' temporaries stay small
    rows = max(_RING, (1 << 17) // nx)
    buf = [np.empty(rows * nx, dtype=np.float32) for _ in range(2)]
    pending = None

    def distance_rows(r0, r1):  # a block of rows, vectorised
        nonlocal pending
        s, e = r0 * nx, r1 * nx
        if compact:
            fl = np.arange(s, e, dtype=np.int64)
            fl += np.take(near[1], near[0][s:e])  # the far cells' code is 0: themselves, replaced below
        else:
            fl = near[s:e].astype(np.int64)
        p = pxy[src[fl]] if by_index else src[fl]
        if compact:
            a, b = np.searchsorted(fix_idx, (s, e))
            p[fix_idx[a:b] - s] = fix_p[a:b]
        p = p.view(np.float32).reshape(r1 - r0, nx, 2)
        dx = np.subtract(p[:, :, 0], xc)  # contiguous temporaries: twice as fast as in place on p's strides
        dy = np.subtract(p[:, :, 1], yc[r0:r1, None])
        dx *= dx
        dy *= dy
        dx += dy
        out = buf[(r0 // rows) % 2][:e - s] if in_place else D[s:e]
        np.sqrt(dx, out=out.reshape(r1 - r0, nx))
        if in_place:
            if pending is not None:
                D[pending[0]:pending[1]] = pending[2]
            pending = (s, e, out)

    if in_place:  # each block overwrites the indices of the one before it: in order
        for r0 in range(0, ny, rows):
            distance_rows(r0, min(r0 + rows, ny))
    else:  # each block writes its own rows of D: on threads
        for_blocks(ny, rows, distance_rows)
    if pending is not None:
        D[pending[0]:pending[1]] = pending[2]
    return D.reshape(ny, nx), psub


_RING = 5  # the ring pass resolves cells whose nearest occupied cell is within 5 cells
_RING_OFFSETS = sorted(((dr, dc) for dr in range(-_RING, _RING + 1) for dc in range(-_RING, _RING + 1)
                        if dr * dr + dc * dc <= _RING * _RING), key=lambda o: (o[0] ** 2 + o[1] ** 2, o[1], o[0]))
_RING_LIMITS = {2: 0.6, 4: 0.45, 5: 0.3, 8: 0.2, 9: 0.15}  # before the offsets at squared distance d2: more
_LIST_FRACTION = 0.05                                      # cells than this left, one full feature transform;
#                                                            fewer than _LIST_FRACTION: on to the list of them
_WINDOW_FRACTION = 0.5  # windows covering more of the grid than this: one full feature transform
_RING_BLOCK = 1 << 17   # cells per block of rows in the ring pass: its few arrays stay in the cache


def _feature_transform(occ, itype):
    """scipy's feature transform of the occupancy (ny, nx) as flat indices (ny * nx,) of ``itype``."""
    jy, jx = ndimage.distance_transform_edt(~occ, return_distances=False, return_indices=True)
    fl = jy.astype(itype, copy=False)
    fl *= itype(occ.shape[1])
    fl += jx
    return fl.ravel()


def _near_block(near, s, e):
    """Flat indices (int64) of the nearest occupied cells of cells [s, e), from :func:`_nearest_codes`."""
    if isinstance(near, np.ndarray):
        return near[s:e].astype(np.int64)
    code, off, fix_idx, fix_val = near
    fl = np.arange(s, e, dtype=np.int64)
    fl += np.take(off, code[s:e])
    a, b = np.searchsorted(fix_idx, (s, e))
    fl[fix_idx[a:b] - s] = fix_val[a:b]
    return fl


def _nearest_occupied(occ):
    """Nearest occupied cell of every cell of an occupancy grid, as scipy's feature transform gives it.

    The same flat indices as ``ndimage.distance_transform_edt(~occ, return_indices=True)`` (``jy * nx + jx``),
    ties included (see :func:`_nearest_codes`).

    Parameters
    ----------
    occ : ndarray of bool, shape (ny, nx)
        At least one cell occupied.

    Returns
    -------
    ndarray of int32 (int64 for grids of 2**31 cells or more), shape (ny * nx,)
    """
    n = occ.size
    itype = np.int64 if n >= 2 ** 31 else np.int32
    near = _nearest_codes(occ)
    if isinstance(near, np.ndarray):
        return near
    out = np.empty(n, dtype=itype)
    for s in range(0, n, 1 << 20):  # in blocks: the temporaries stay small
        e = min(s + (1 << 20), n)
        out[s:e] = _near_block(near, s, e)
    return out


def _nearest_codes(occ, occp=None):
    """Nearest occupied cell of every cell of an occupancy grid, as scipy's feature transform gives it, in a
    compact form: ``(code, off, fix_idx, fix_val)`` -- cell ``i``'s nearest is ``i + off[code[i]]``, except at the
    sorted flat indices ``fix_idx`` (int64), whose nearest are ``fix_val`` (int64) -- or, where scipy's transform
    ran on the whole grid, its flat indices (ny * nx,) of int32 (int64 for grids of 2**31 cells or more).

    The nearest by Euclidean distance between cell centres, ties to the smaller column, then the smaller row (how
    scipy's separable transform resolves them). Most cells lie within a few cells of an occupied one: those are
    found by testing the offsets within 5 cells in that order (on the whole grid by shifted views, in blocks of
    rows for each distance, while more than 5 % of the cells are left; then on the list of those left); the
    others (the grid's margins beyond the occupied rows and columns, holes) by scipy's transform on windows around
    them, kept where the window holds the whole disc up to the distance found (so no nearer or tied cell lies
    outside it), else on larger windows. An occupancy with many cells far from any occupied one takes scipy's
    transform on the whole grid. ``occp``, optional: ``occ`` with a margin of ``_RING`` empty cells, of which
    ``occ`` may be a view.
    """
    ny, nx = occ.shape
    n = ny * nx
    itype = np.int64 if n >= 2 ** 31 else np.int32
    if not occ.any():
        return _feature_transform(occ, itype)
    R = _RING
    W = nx + 2 * R
    ptype = np.int64 if (ny + 2 * R) * W >= 2 ** 31 else np.int32
    if occp is None:
        occp = np.zeros((ny + 2 * R, W), dtype=bool)
        occp[R:ny + R, R:nx + R] = occ
    code = np.zeros((ny, nx), dtype=np.uint8)  # per cell: index of its nearest's offset in _RING_OFFSETS
    # cells beyond the occupied rows and columns (the grid's margins) go to the windows at once
    rows_any = np.flatnonzero(occ.any(axis=1))
    cols_any = np.flatnonzero(occ.any(axis=0))
    box = (int(rows_any[0]), int(rows_any[-1]), int(cols_any[0]), int(cols_any[-1]))
    cols_out = np.r_[np.arange(box[2]), np.arange(box[3] + 1, nx)].astype(np.int64)
    out = np.concatenate([np.arange(box[0] * nx, dtype=np.int64),
                          (np.arange(box[0], box[1] + 1, dtype=np.int64)[:, None] * nx + cols_out).ravel(),
                          np.arange((box[1] + 1) * nx, n, dtype=np.int64)])
    unres = ~occ
    unres[:box[0]], unres[box[1] + 1:], unres[:, :box[2]], unres[:, box[3] + 1:] = False, False, False, False
    # the nearest offsets on the whole grid, by shifted views, while many cells are left: one distance (its 4 or 8
    # offsets) at a time, in blocks of rows
    rows = max(1, _RING_BLOCK // nx)
    starts = list(range(0, ny, rows))
    m = np.empty((rows, nx), dtype=bool)
    mk = np.empty((rows, nx), dtype=np.uint8)
    groups = []
    for k in range(1, len(_RING_OFFSETS)):
        d2 = _RING_OFFSETS[k][0] ** 2 + _RING_OFFSETS[k][1] ** 2
        if groups and groups[-1][0] == d2:
            groups[-1][1].append(k)
        else:
            groups.append((d2, [k]))
    k = len(_RING_OFFSETS)
    for d2, ks in groups:  # a loop over the ~17 distances within the ring
        left = np.count_nonzero(unres)
        if left <= _LIST_FRACTION * n:
            k = ks[0]
            break
        if left > _RING_LIMITS.get(d2, _LIST_FRACTION if d2 > 2 else 1.0) * n:
            return _feature_transform(occ, itype)  # many cells far from any occupied one: not worth it
        for r0 in starts:  # a loop over the blocks of rows
            r1 = min(r0 + rows, ny)
            ub, cb = unres[r0:r1], code[r0:r1]
            mb, mkb = m[:r1 - r0], mk[:r1 - r0]
            for kk in ks:  # the offsets at this distance, in scipy's tie order
                dr, dc = _RING_OFFSETS[kk]
                np.logical_and(ub, occp[R + dr + r0:R + dr + r1, R + dc:R + dc + nx], out=mb)
                np.multiply(mb.view(np.uint8), np.uint8(kk), out=mkb)
                cb += mkb
                ub ^= mb
    del m, mk
    u = np.flatnonzero(unres).astype(itype, copy=False)
    del unres
    # the other offsets on the list of cells still unresolved
    rr, cc = np.divmod(u, itype(nx))
    up = (rr.astype(ptype) + ptype(R)) * ptype(W) + (cc.astype(ptype) + ptype(R))
    del rr, cc
    occf = occp.ravel()
    codef = code.ravel()
    for k in range(k, len(_RING_OFFSETS)):  # a loop over the ~80 further offsets, each vectorised
        if not len(up):
            break
        dr, dc = _RING_OFFSETS[k]
        hit = occf[up + ptype(dr * W + dc)]
        codef[u[hit]] = k
        miss = ~hit
        up, u = up[miss], u[miss]
    del occp, occf, up
    off = np.array([dr * nx + dc for dr, dc in _RING_OFFSETS], dtype=np.int64)
    fix_idx = np.concatenate([u.astype(np.int64), out])
    fix_val = np.empty(len(fix_idx), dtype=np.int64)
    if len(fix_idx):
        rr, cc = np.divmod(fix_idx, nx)
        if not _far_cells(occ, rr, cc, fix_val, box):
            fix_val[:] = _feature_transform(occ, itype)[fix_idx]
        order = np.argsort(fix_idx, kind="stable")
        fix_idx, fix_val = fix_idx[order], fix_val[order]
    return codef, off, fix_idx, fix_val


def _far_cells(occ, rr, cc, vals, box):
    """Nearest occupied cells (flat indices) of the cells the ring pass left, from scipy's transform on windows.

    The cells beyond the occupied rows / columns (the grid's margins) take four strips along the grid's sides,
    the others blocks of ``2 x pad`` cells grown by ``pad``; a cell is kept where its window holds its whole disc
    up to the distance found (then no nearer or tied occupied cell lies outside it), the others are retried with
    twice the pad.

    Parameters
    ----------
    occ : ndarray of bool, shape (ny, nx)
    rr, cc : ndarray of int64, shape (K,)
        The cells to fill.
    vals : ndarray of int64, shape (K,)
        Filled in place: the flat index of each cell's nearest occupied cell.
    box : (int, int, int, int)
        First and last occupied row, first and last occupied column.

    Returns
    -------
    bool
        False when the windows would cover most of the grid (then some cells are not filled).
    """
    ny, nx = occ.shape
    rmin, rmax, cmin, cmax = box
    pad = 2 * _RING + 6
    idx = np.arange(len(rr))
    while len(rr):
        if pad >= max(ny, nx):
            return False
        wins = []
        side = np.where(rr > rmax, 0, np.where(rr < rmin, 1, np.where(cc < cmin, 2, np.where(cc > cmax, 3, 4))))
        for s in range(4):
            if (side == s).any():
                sel = np.flatnonzero(side == s)
                if s == 0:
                    wins.append((sel, max(rmax + 1 - pad, 0), ny, 0, nx))
                elif s == 1:
                    wins.append((sel, 0, min(rmin + pad, ny), 0, nx))
                elif s == 2:
                    wins.append((sel, 0, ny, 0, min(cmin + pad, nx)))
                else:
                    wins.append((sel, 0, ny, max(cmax + 1 - pad, 0), nx))
        inner = np.flatnonzero(side == 4)
        if len(inner):  # blocks of 2 x pad cells holding far cells, each with a margin of pad
            B = 2 * pad
            bid = (rr[inner] // B) * (nx // B + 1) + cc[inner] // B
            order = np.argsort(bid, kind="stable")
            inner, bid = inner[order], bid[order]
            starts = np.flatnonzero(np.r_[True, bid[1:] != bid[:-1]])
            for a, b in zip(starts, np.r_[starts[1:], len(bid)]):  # a loop over the blocks holding far cells
                sel = inner[a:b]
                wins.append((sel, max(int(rr[sel].min()) - pad, 0), min(int(rr[sel].max()) + pad + 1, ny),
                             max(int(cc[sel].min()) - pad, 0), min(int(cc[sel].max()) + pad + 1, nx)))
        if sum((r1 - r0) * (c1 - c0) for _, r0, r1, c0, c1 in wins) > _WINDOW_FRACTION * ny * nx:
            return False
        fail = []
        for sel, r0, r1, c0, c1 in wins:  # a loop over at most 4 strips and the blocks
            sub = occ[r0:r1, c0:c1]
            if not sub.any():
                fail.append(sel)
                continue
            jy, jx = ndimage.distance_transform_edt(~sub, return_distances=False, return_indices=True)
            i, j = rr[sel] - r0, cc[sel] - c0
            fy, fx = jy[i, j].astype(np.int64), jx[i, j].astype(np.int64)
            d2 = (fy - i) ** 2 + (fx - j) ** 2
            ok = np.ones(len(sel), dtype=bool)
            if r0 > 0:
                ok &= (i + 1) ** 2 > d2
            if r1 < ny:
                ok &= (r1 - r0 - i) ** 2 > d2
            if c0 > 0:
                ok &= (j + 1) ** 2 > d2
            if c1 < nx:
                ok &= (c1 - c0 - j) ** 2 > d2
            vals[idx[sel[ok]]] = (fy[ok] + r0) * nx + fx[ok] + c0
            fail.append(sel[~ok])
        fail = np.concatenate(fail) if fail else np.zeros(0, dtype=np.int64)
        rr, cc, idx = rr[fail], cc[fail], idx[fail]
        pad *= 2
    return True


def _tail_rate(v, st):
    """Fitted chance-gap rate per point: expected gaps per point with normalised size above ``v``."""
    v = np.asarray(v, dtype=float)
    if st["poisson"]:  # Poisson: maxima of D above r ~ (1 + u) exp(-u) per point, u = pi rho r^2 = ln(10) v^2
        u = _LN10 * v * v
        return np.minimum((1 + u) * np.exp(-u), 1.0)
    l2, q2, beta = st["l2"], st["q2"], st["beta"]
    with np.errstate(over="ignore", invalid="ignore"):
        if np.isfinite(beta):
            return np.minimum(l2 * np.exp(-beta * (v * v - q2 * q2)), 1.0)
        return np.where(v > q2, 0.0, l2)


def _tile_stats(ctx):
    """Per-tile spacing, gap scale and levels (grid units), the tail fit and the area calibration."""
    D, tc, ntx, nty, ntile = (ctx[k] for k in ("D", "tc", "ntx", "nty", "ntile"))
    c = ctx["c"]
    ntiles = nty * ntx
    area_t = float(tc * tc)
    nt = ntile.astype(np.float64)
    # --- histogram of log D per tile (area-based statistics, independent of the grid's resolution); the bins
    # are the top bits of the float32 (exponent + 4 mantissa bits: 1/16 octave, piecewise log-linear). Cells
    # outside the points' bounding box (the grid's margin and padding) are outside the footprint: they go to the
    # last bin, which is dropped. One row of tiles at a time (the temporaries stay small), with each tile's max D
    hist, dmax = _tile_histograms(D, tc, ctx["bbox_cells"])
    hist = hist.reshape(ntiles, _NBINS)
    hist[:, -1] = 0
    ar = np.arange(ntiles)

    def quantile(h, q):
        cum = np.cumsum(h, axis=1)
        target = q * cum[:, -1]
        k = np.minimum((cum < target[:, None]).sum(axis=1), _NBINS - 1)
        prev = np.where(k > 0, cum[ar, k - 1], 0)
        pos = k + np.clip((target - prev) / np.maximum(h[ar, k], 1), 0, 1) + _BIN_BASE
        return (np.rint(pos * 2.0 ** 19).astype(np.int32)).view(np.float32).astype(np.float64)

    # footprint: cells within cap = 4 x the tile's median distance to the scan (~2 local spacings). The median
    # is robust while holes and the outside cover less than half of the tile; tiles where they cover more show
    # a median far above their whole-tile spacing sqrt(area / points) and are not valid (they take their
    # nearest valid tile's statistics); so are tiles with less than 3/4 of their 16 sub-tiles holding points
    med = quantile(hist, 0.5).reshape(nty, ntx)
    s0 = np.sqrt(area_t / np.maximum(nt, 1.0))
    cap = _CAP * med
    cb = np.minimum((np.maximum(cap.ravel(), _BIN_LO).astype(np.float32).view(np.int32) >> 19) - _BIN_BASE,
                    _NBINS - 1)
    hist[np.arange(_NBINS)[None, :] > cb[:, None]] = 0
    fp = hist.sum(axis=1).reshape(nty, ntx)
    s = np.sqrt(np.maximum(fp, 1) / np.maximum(nt, 1.0))  # density spacing, grid units
    occupied = (ctx["nsub"] > 0).reshape(nty, _SUB, ntx, _SUB).mean(axis=(1, 3))
    valid = (ntile >= max(ctx["tile_points"] // 16, 8)) & (med <= _MED_MAX * s0) & (occupied >= 0.75)
    if not valid.any():
        valid = ntile > 0
    # local gap scale g: 90th percentile of D over the footprint
    g = quantile(hist, 0.9).reshape(nty, ntx)
    g = _fill_nearest(g, valid)
    s = _fill_nearest(s, valid)
    # a tile mostly covered by a hole over-estimates both: limit them to 1.25 x their neighbourhood's median
    # (a 3x3 median follows a density step, whose side holds the majority of the 9 tiles)
    g = np.minimum(g, _LIMIT * ndimage.median_filter(g, size=3, mode="nearest"))
    s = np.minimum(s, _LIMIT * ndimage.median_filter(s, size=3, mode="nearest"))
    s_eff = ndimage.maximum_filter(s, size=3, mode="nearest")

    # --- exact distances in a sample of tiles: the largest gaps, and the grid's bias on g. The grid distance
    # exceeds the exact one by an error of the cell's scale, D_grid^2 ~ D^2 + k cell^2; k is measured there and
    # taken out of g, which makes g (and v = D / g) independent of the resolution cell / spacing, which varies
    # across a cloud of varying density
    g_grid = ndimage.maximum_filter(g, size=3, mode="nearest")  # on the grid distance (for the seed level)
    de, dti, dtj, n_s, k_bias = _exact_tail(ctx, g_grid, valid, cap)
    g = np.sqrt(np.maximum(g * g - k_bias, 0.25 * g * g))
    g_eff = ndimage.maximum_filter(g, size=3, mode="nearest")
    if ctx["regular"] and len(de):
        # regular sampling has no chance gaps near the min_spacings floor: gaps that deep are hole candidates
        # and are left out of the tail (many small holes would otherwise inflate it)
        floor = max(0.5 * ctx["min_spacings"], 1.0) * s_eff[dti, dtj]
        keep = de < floor
        de, dti, dtj = de[keep], dti[keep], dtj[keep]
    vs = np.sort(de / g_eff[dti, dtj])[::-1] if len(de) else np.zeros(0)
    l2 = max(_L2, 20.0 / max(n_s, 1))
    l1 = max(_L1, 200.0 / max(n_s, 1))
    k1, k2 = int(l1 * n_s), int(l2 * n_s)
    if len(vs) > k1:
        q1, q2 = float(vs[k1]), float(vs[k2])
    else:  # too few gaps to fit: take the largest one seen
        q1 = q2 = float(vs[0]) if len(vs) else 1.0
    fr = ctx["false_rate"]
    if n_s >= _MIN_TAIL_POINTS:
        beta = float(np.log(l1 / l2) / (q2 * q2 - q1 * q1)) if q2 > q1 * (1 + 1e-6) else np.inf
        t_star = q2 if fr >= l2 else float(np.sqrt(q2 * q2 + np.log(l2 / fr) / beta))
        t_star = max(t_star, _T_MIN_FACTOR * q2)
        st = {"l1": l1, "l2": l2, "q1": q1, "q2": q2, "beta": beta, "t_star": t_star, "n_s": n_s,
              "poisson": False}
    else:  # too few points to fit a tail: Poisson sampling's (the heaviest of the usual ones)
        u = float(np.log(1.0 / fr)) + 3.0
        for _ in range(30):  # Newton on u - ln(1 + u) = ln(1 / fr), i.e. (1 + u) exp(-u) = fr
            u -= (u - np.log1p(u) - np.log(1.0 / fr)) / (1.0 - 1.0 / (1.0 + u))
        st = {"l1": l1, "l2": l2, "q1": q1, "q2": q2, "beta": _LN10, "n_s": n_s, "poisson": True,
              "t_star": float(np.sqrt(max(u, 0.0) / _LN10))}
    t_star = st["t_star"]

    # --- levels (grid units): threshold T, seed level r_o; expected false holes at T
    r_o = _R_OPEN * g_grid  # seeds are cut from the grid distance
    T = np.maximum(t_star * g_eff, 0.5 * ctx["min_spacings"] * s_eff)
    T = np.maximum(T, r_o * 1.0001)
    expected_false = float(np.sum(nt * _tail_rate(T / g_eff, st)))

    # --- per sub-tile mean distance over cells below r_o (the scale of the area level)
    ts = tc // _SUB
    r_o_sub = _blocks(r_o, _SUB)
    seed = np.empty(D.shape, dtype=bool)  # the seed mask {D >= r_o}, for the hole regions
    nd_s, sd_s, core_r, core_c = _sub_tile_pass(D, ts, r_o_sub, seed, T, tc)  # and the candidate cores
    mean_t = _fill_nearest(np.where(valid, sd_s.reshape(nty, _SUB, ntx, _SUB).sum(axis=(1, 3)) /
                                    np.maximum(nd_s.reshape(nty, _SUB, ntx, _SUB).sum(axis=(1, 3)), 1), 0.0),
                           valid)
    valid_s = (nd_s >= 0.25 * ts * ts) & _blocks(valid, _SUB)
    mean_s = (_fill_nearest(np.where(valid_s, sd_s / np.maximum(nd_s, 1), 0.0), valid_s) if valid_s.any()
              else _blocks(mean_t, _SUB))

    # --- area level r_a = f x mean distance, f calibrated on synthetic holes in interior hole-free tiles
    inner = ndimage.minimum_filter(valid, size=3, mode="constant", cval=False)
    inner &= fp >= 0.9 * area_t
    inner &= dmax <= T
    f_area, n_cal = _calibrate_area(ctx, r_o, inner, mean_t, s * c)
    if f_area is None:
        f_area = _R_AREA
    r_a = np.minimum(f_area * mean_s, 0.95 * r_o_sub)
    st.update({"g_eff": g_eff, "valid": valid, "s": s * c, "T": T, "r_o": r_o, "r_a": r_a, "seed": seed,
               "cores": (core_r, core_c), "f_area": f_area, "n_cal": n_cal, "expected_false": expected_false,
               "k_bias": k_bias})
    return st


def _tile_histograms(D, tc, bbox_cells):
    """Per tile of ``tc x tc`` cells: the histogram (nty, ntx, _NBINS) of the bins of D (the float32's top bits,
    from ``_BIN_LO`` up; cells outside the rows / columns ``bbox_cells = (r0, r1, c0, c1)`` in the last bin) and
    the largest D (nty, ntx). One row of tiles at a time."""
    ny, nx = D.shape
    nty, ntx = ny // tc, nx // tc
    r0, r1, c0, c1 = bbox_cells
    hist = np.empty((nty, ntx, _NBINS), dtype=np.int64)
    dmax = np.empty((nty, ntx), dtype=np.float32)
    colbin = ((np.arange(nx, dtype=np.int32) // tc) * _NBINS - _BIN_BASE).astype(np.int32)
    top = _BIN_BASE + _NBINS - 1
    for ti in range(nty):  # a loop over the rows of tiles, each vectorised
        blk = D[ti * tc:(ti + 1) * tc]
        dmax[ti] = blk.max(axis=0).reshape(ntx, tc).max(axis=1)
        # the bits' order is the values' for floats >= 0 (and negative ones clip to the first bin), so clipping
        # the shifted bits is max(D, _BIN_LO)'s bin, limited to the last but one
        b = blk.view(np.int32) >> 19
        np.clip(b, _BIN_BASE, top - 1, out=b)
        a0, a1 = min(max(r0 - ti * tc, 0), tc), min(max(r1 - ti * tc, 0), tc)
        b[:a0], b[a1:], b[:, :c0], b[:, c1:] = top, top, top, top
        b += colbin
        hist[ti] = np.bincount(b.ravel(), minlength=ntx * _NBINS).reshape(ntx, _NBINS)
    return hist, dmax


def _f32_round(t, *, up):
    """float32 of float64 ``t`` rounded up (down): for every float32 x, ``x < t`` iff ``x < t32`` and ``x >= t``
    iff ``x >= t32`` (rounded down: ``x > t`` iff ``x > t32``)."""
    t = np.asarray(t, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        t32 = t.astype(np.float32)
        off = t32 < t if up else t32 > t
    t32[off] = np.nextafter(t32[off], np.float32(np.inf if up else -np.inf))
    return t32


def _sub_tile_pass(D, ts, level, above, T, tc):
    """One pass over D, a row of sub-tiles (``ts x ts`` cells) at a time. Per sub-tile: the number of cells with D
    below ``level`` (nsy, nsx: one value a sub-tile) and the sum of their D (float64); the other cells
    (D >= level) are set in ``above`` (ny, nx), the rest cleared. And the cells with D above ``T`` (one value a
    tile of ``tc x tc`` cells), as rows and columns in row-major order."""
    ny, nx = D.shape
    nsy, nsx = ny // ts, nx // ts
    nd = np.empty((nsy, nsx), dtype=np.int64)
    sd = np.empty((nsy, nsx), dtype=np.float64)
    rows, cols = [], []
    # float32 thresholds giving the same comparisons with float32 D as the float64 ones (2x faster)
    level32, T32 = _f32_round(level, up=True), _f32_round(T, up=False)
    for si in range(nsy):  # a loop over the rows of sub-tiles, each vectorised
        blk = D[si * ts:(si + 1) * ts]
        low = blk < np.repeat(level32[si], ts)[None, :]
        np.logical_not(low, out=above[si * ts:(si + 1) * ts])
        # counts as uint8 sums (4x faster than over bool); D x low is D or +0 (D >= 0): the same sums as np.where
        nd[si] = low.view(np.uint8).sum(axis=0, dtype=np.uint16).reshape(nsx, ts).sum(axis=1)
        sd[si] = np.multiply(blk, low).sum(axis=0, dtype=np.float64).reshape(nsx, ts).sum(axis=1)
        rr, cc = _nonzero2d(blk > np.repeat(T32[si * ts // tc], tc)[None, :])
        rows.append(rr + si * ts)
        cols.append(cc)
    return nd, sd, np.concatenate(rows), np.concatenate(cols)


def _points_where(mask, psub):
    """Indices (ascending) of the points whose sub-tile (or cell) is set in ``mask`` (bool, one per sub-tile;
    ``psub`` the points' sub-tiles), a block of points a thread."""
    parts = for_blocks(len(psub), _CHUNK, lambda s, e: np.flatnonzero(mask[psub[s:e]]) + s)
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.intp)


def _exact_tail(ctx, g_eff, valid, cap):
    """Exact normalised sizes of the largest gaps in a sample of ~``_TAIL_POINTS`` points (``_TAIL_BLOCKS``
    square blocks of valid tiles around random valid tiles; all valid tiles in a smaller cloud).

    Gaps are the local maxima of the grid distance D. D over-estimates the exact distance (it is measured to
    one point of the nearest occupied cell), so the gaps whose grid value ranks in the top ``2 * _L1`` per
    point of the sample (at least 400 gaps) are re-measured: the largest exact distance (k-d tree of the
    sample's points) over the gap's cell and its 4 neighbours -- what the core decision uses. Also measures
    the grid's bias on the gap scale, k = median over the sampled tiles of q90(D_grid)^2 - q90(D_exact)^2
    (grid units, on 121 cells per tile). Returns (exact D of those gaps, their tile rows and columns, number
    of points in the sample, k).
    """
    D, xy, psub, origin, c, tc, ntx, nty, ntile = (
        ctx[k] for k in ("D", "xy", "psub", "origin", "c", "tc", "ntx", "nty", "ntile"))
    ny, nx = D.shape
    nv = int(ntile[valid].sum())
    if nv > _TAIL_POINTS:
        per_tile = max(nv / max(int(valid.sum()), 1), 1.0)
        side = max(int(np.ceil(np.sqrt(_TAIL_POINTS / _TAIL_BLOCKS / per_tile))), 1)
        rng = np.random.default_rng(2)
        boxes = []
        for t in rng.choice(np.flatnonzero(valid.ravel()), _TAIL_BLOCKS):  # a few blocks
            ti, tj = divmod(int(t), ntx)
            i0 = min(max(ti - side // 2, 0), max(nty - side, 0))
            j0 = min(max(tj - side // 2, 0), max(ntx - side, 0))
            boxes.append((i0, min(i0 + side, nty), j0, min(j0 + side, ntx)))
    else:
        boxes = [(0, nty, 0, ntx)]
    pick = np.zeros((nty, ntx), dtype=bool)
    for i0, i1, j0, j1 in boxes:
        pick[i0:i1, j0:j1] = True
    pick &= valid
    n_s = int(ntile[pick].sum())
    if n_s == 0:
        return np.zeros(0), np.zeros(0, int), np.zeros(0, int), 0, 0.0
    # gaps (local maxima of D, ties included) inside the picked tiles, block by block
    rows, cols = [], []
    for i0, i1, j0, j1 in boxes:
        r0, r1, c0, c1 = i0 * tc, i1 * tc, j0 * tc, j1 * tc
        R0, R1, C0, C1 = max(r0 - 1, 0), min(r1 + 1, ny), max(c0 - 1, 0), min(c1 + 1, nx)
        w = D[R0:R1, C0:C1]
        h, wd = w.shape
        m = np.ones((h, wd), dtype=bool)
        m[0], m[-1], m[:, 0], m[:, -1] = False, False, False, False
        for dy, dx in ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)):
            a = (slice(max(dy, 0), h + min(dy, 0)), slice(max(dx, 0), wd + min(dx, 0)))
            bb = (slice(max(-dy, 0), h + min(-dy, 0)), slice(max(-dx, 0), wd + min(-dx, 0)))
            m[a] &= w[a] >= w[bb]
        m &= w > np.float32(0.72)  # not an occupied cell (whose point is within 0.71 of its centre)
        rr, cc = _nonzero2d(m)
        rows.append(rr + R0)
        cols.append(cc + C0)
    rr, cc = np.concatenate(rows), np.concatenate(cols)
    ti, tj = rr // tc, cc // tc
    keep = pick[ti, tj]
    rr, cc, ti, tj = rr[keep], cc[keep], ti[keep], tj[keep]
    if len(rr) == 0:
        return np.zeros(0), np.zeros(0, int), np.zeros(0, int), n_s, 0.0
    v = D[rr, cc] / g_eff[ti, tj]
    l1 = max(_L1, 200.0 / n_s)  # as in the fit: at least 20 gaps above q2 and 200 above q1
    ntop = min(len(v), int(np.ceil(2 * l1 * n_s)) + 1)
    top = np.argpartition(-v, ntop - 1)[:ntop]
    rr, cc, ti, tj = rr[top], cc[top], ti[top], tj[top]
    # the picked tiles' points, with a margin of sub-tiles reaching past the largest re-measured gap
    ts = tc // _SUB
    reach = int(np.ceil((float(D[rr, cc].max()) + 2.0) / ts))
    flag = ndimage.binary_dilation(_blocks(pick, _SUB), structure=_EIGHT, iterations=reach)
    pts = (xy[_points_where(flag.ravel(), psub)] - origin) / c
    off = np.array([(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)])
    qx = (cc[:, None] + off[None, :, 1] + 0.5).ravel()
    qy = (rr[:, None] + off[None, :, 0] + 0.5).ravel()
    tree = cKDTree(pts, balanced_tree=False, compact_nodes=False)  # builds 2x faster; the same distances
    d = tree.query(np.c_[qx, qy], k=1, workers=cores())[0].reshape(len(rr), len(off)).max(axis=1)
    # the grid's bias on the 90th percentile of D over the footprint, on an 11 x 11 lattice of cells per tile
    pt = np.flatnonzero(pick.ravel())
    lat = (np.arange(11) * tc) // 11 + tc // 22
    li = (pt // ntx)[:, None, None] * tc + lat[None, :, None]
    lj = (pt % ntx)[:, None, None] * tc + lat[None, None, :]
    li, lj = np.broadcast_arrays(li, lj)
    dg = D[li, lj].reshape(len(pt), -1).astype(np.float64)
    dx = tree.query(np.c_[lj.ravel() + 0.5, li.ravel() + 0.5], k=1, workers=cores())[0].reshape(len(pt), -1)
    inside = dg <= cap.ravel()[pt][:, None]
    # per sampled tile with >= 60 cells inside; np.quantile along rows of the tiles with as many cells (the same
    # values as one call per tile), a loop over the distinct counts (at most 62)
    cnt = inside.sum(axis=1)
    ks = []
    for m_n in np.unique(cnt[cnt >= 60]):
        rows_n = np.flatnonzero(cnt == m_n)
        sel_n = inside[rows_n]
        qa = np.quantile(dg[rows_n][sel_n].reshape(len(rows_n), m_n), 0.9, axis=1)
        qb = np.quantile(dx[rows_n][sel_n].reshape(len(rows_n), m_n), 0.9, axis=1)
        ks.append(qa ** 2 - qb ** 2)
    ks = np.concatenate(ks) if ks else []
    k_bias = float(np.clip(np.median(ks), 0.0, 1.0)) if len(ks) else 0.0
    return d, ti, tj, n_s, k_bias


def _window_distance(pts, origin, c, r0, c0, h, w):
    """D (grid units) on the window rows [r0, r0+h), cols [c0, c0+w) of the detection grid, from ``pts`` alone,
    built like the full field (one point per cell, nearest occupied cell by EDT), and the index into ``pts`` of
    the point each cell's distance is measured to."""
    fx = (pts[:, 0] - origin[0]) / c - c0
    fy = (pts[:, 1] - origin[1]) / c - r0
    ix, iy = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
    ok = np.flatnonzero((ix >= 0) & (ix < w) & (iy >= 0) & (iy < h))
    if len(ok) == 0:
        return np.full((h, w), np.inf, dtype=np.float32), np.zeros((h, w), dtype=np.int64)
    flat = iy[ok] * w + ix[ok]
    occ = np.zeros(h * w, dtype=bool)
    occ[flat] = True
    rep = np.zeros(h * w, dtype=np.int64)
    rep[flat] = ok
    jy, jx = ndimage.distance_transform_edt(~occ.reshape(h, w), return_distances=False, return_indices=True)
    near = rep[(jy * w + jx).ravel()]
    dx = fx[near].reshape(h, w) - (np.arange(w) + 0.5)
    dy = fy[near].reshape(h, w) - (np.arange(h)[:, None] + 0.5)
    return np.sqrt(dx * dx + dy * dy).astype(np.float32), near.reshape(h, w)


def _calibrate_area(ctx, r_o, inner, mean_t, s_tile):
    """Area level factor f (r_a = f x mean distance to the scan), measured on the cloud's own sampling.

    Synthetic disc holes (radii 3 and 8 local spacings, alternately) are cut at the centres of up to
    ``_CAL_TILES`` random interior hole-free tiles (whose 3x3 blocks do not overlap). Each is seeded as the real
    ones are (the component of {D >= r_o} at its centre, then the union of the empty discs of radius r_o centred
    in it), and f is the level at which the area of {D > f x mean distance} in that union equals the area the
    sampling resolves: the area of the removed points' Voronoi cells (the disc's area on average for Poisson
    sampling; whole line segments or nodes for scanlines and grids). Returns (median f, tiles used), or
    (None, 0) without usable tiles.
    """
    cand = np.flatnonzero(inner.ravel())
    if len(cand) == 0:
        return None, 0
    xy, psub, origin, c, tc, ntx, nty = (ctx[k] for k in ("xy", "psub", "origin", "c", "tc", "ntx", "nty"))
    ny, nx = nty * tc, ntx * tc
    rng = np.random.default_rng(1)
    taken = np.zeros((nty, ntx), dtype=bool)
    chosen = []
    for t in rng.permutation(cand):  # a loop over candidate tiles, stopping after _CAL_TILES
        ti, tj = divmod(int(t), ntx)
        if taken[ti, tj]:
            continue
        chosen.append((ti, tj))
        taken[max(ti - 2, 0):ti + 3, max(tj - 2, 0):tj + 3] = True
        if len(chosen) == _CAL_TILES:
            break
    blk = np.full(nty * ntx, -1, dtype=np.int32)
    ti_c = np.array([t[0] for t in chosen])
    tj_c = np.array([t[1] for t in chosen])
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            blk[(ti_c + dy) * ntx + tj_c + dx] = np.arange(len(chosen))
    blk_sub = _blocks(blk.reshape(nty, ntx), _SUB).ravel()
    sel = _points_where(blk_sub >= 0, psub)
    pb = blk_sub[psub[sel]]
    order = np.argsort(pb, kind="stable")
    sel = sel[order]
    starts = np.searchsorted(pb[order], np.arange(len(chosen) + 1))
    found = []
    for k, (ti, tj) in enumerate(chosen):  # one synthetic hole per chosen tile (at most _CAL_TILES)
        pts = xy[sel[starts[k]:starts[k + 1]]]
        sp = float(s_tile[ti, tj])
        radius = min((3.0 if k % 2 == 0 else 8.0) * sp, 0.45 * tc * c)
        ro = float(r_o[ti, tj])
        half = int(np.ceil(radius / c + ro + 4.0 * sp / c)) + 2
        mr, mcol = int((ti + 0.5) * tc), int((tj + 0.5) * tc)
        r0, c0 = max(mr - half, 0), max(mcol - half, 0)
        h, w = min(mr + half, ny) - r0, min(mcol + half, nx) - c0
        centre = origin + np.array([(mcol + 0.5) * c, (mr + 0.5) * c])
        removed = np.hypot(pts[:, 0] - centre[0], pts[:, 1] - centre[1]) < radius
        dw = _window_distance(pts[~removed], origin, c, r0, c0, h, w)[0]
        target = float(removed[_window_distance(pts, origin, c, r0, c0, h, w)[1]].sum())
        lab = ndimage.label(dw >= ro, structure=_EIGHT)[0]
        comp = lab[mr - r0, mcol - c0]
        if comp == 0:
            continue
        seeds = lab == comp
        within = ndimage.distance_transform_edt(~seeds) <= ro
        du = np.sort(dw[within])[::-1]
        if len(du) <= target:
            continue
        found.append(float(du[int(target)]) / float(mean_t[ti, tj]))
    if not found:
        return None, 0
    return float(np.median(found)), len(found)


def _union_of_discs(seeds, mask, ro_cell, reach):
    """Cells of ``mask`` within ``ro_cell`` (Euclidean, between cell centres) of a seed cell, connected to the
    seeds: seeds are at least r_o from the scan, so this is the union of the empty discs of radius r_o centred
    in the seeds (the r_o-opening of the empty space around them), cut to ``mask``. Candidates come from a
    geodesic dilation within ``mask`` (Chebyshev reach >= Euclidean), exact distances from a k-d tree of the
    seeds' boundary cells."""
    cand = ndimage.binary_dilation(seeds, structure=_EIGHT, iterations=reach, mask=mask)
    cand &= ~seeds
    cr, cc = _nonzero2d(cand)
    region = seeds.copy()
    if len(cr):
        edge = seeds & ~ndimage.binary_erosion(seeds, structure=_EIGHT, border_value=0)
        er, ec = _nonzero2d(edge)
        d, _ = cKDTree(np.c_[er, ec]).query(np.c_[cr, cc], k=1, distance_upper_bound=reach + 1.0)
        ok = d <= ro_cell[cr, cc]
        region[cr[ok], cc[ok]] = True
    lab, _ = ndimage.label(region, structure=_EIGHT)
    keep = np.zeros(int(lab.max()) + 1, dtype=bool)
    keep[np.unique(lab[seeds])] = True
    keep[0] = False
    return keep[lab]


def _find(ctx, st):
    """Hole labels (ny, nx): cores (exact D > T), their seed components of {D >= r_o} not touching the grid
    border, each grown to the union of empty discs of radius r_o cut to {D > r_a}."""
    D, tc = ctx["D"], ctx["tc"]
    ny, nx = D.shape
    nty, ntx = ctx["nty"], ctx["ntx"]
    T, r_o, r_a = st["T"], st["r_o"], st["r_a"]
    seed = st.pop("seed")  # the seed mask {D >= r_o} and the candidate cores (D > T), from _tile_stats
    rows, cols = st.pop("cores")
    rows, cols = _exact_cores(rows, cols, D, T, ctx["xy"], ctx.pop("psub"), ctx["origin"], ctx["c"], tc, ntx, nty)
    # the points' sub-tiles are not needed past here: their memory (4 bytes a point) is free for the labels
    if len(rows) == 0:
        return np.zeros((ny, nx), dtype=np.int32), []
    lab, nlab = ndimage.label(seed, structure=_EIGHT)
    del seed
    out_tab = np.zeros(nlab + 1, dtype=bool)
    out_tab[np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))] = True
    out_tab[0] = False
    core_lab, first = np.unique(lab[rows, cols], return_index=True)
    kept = ~out_tab[core_lab] & (core_lab > 0)
    kept, first = core_lab[kept], first[kept]
    if len(kept) == 0:
        return np.zeros((ny, nx), dtype=np.int32), []
    ts = tc // _SUB
    reach = int(np.ceil(float(r_o.max()))) + 1
    windows = []
    for lk, i in zip(kept, first):  # a loop over the holes
        r0, r1, c0, c1 = _component_box(lab, lk, int(rows[i]), int(cols[i]))
        windows.append((slice(max(r0 - reach, 0), min(r1 + reach, ny)), slice(max(c0 - reach, 0), min(c1 + reach, nx))))
    # the component labels of the windows only; the labels' memory then holds the holes
    lab_w = [lab[w].copy() for w in windows]
    if lab.dtype == np.int32:
        labels = lab
        labels.fill(0)
    else:
        labels = np.zeros((ny, nx), dtype=np.int32)
    del lab
    # one small window per detected hole: a loop over the holes (not the gaps), each step vectorised
    for k, (lk, w, lw) in enumerate(zip(kept, windows, lab_w), start=1):
        rr, cc = np.arange(w[0].start, w[0].stop), np.arange(w[1].start, w[1].stop)
        ra_w = r_a[(rr // ts)[:, None], (cc // ts)[None, :]]
        ro_w = r_o[(rr // tc)[:, None], (cc // tc)[None, :]]
        mask = (D[w] > ra_w) & ~out_tab[lw]
        region = _union_of_discs(lw == lk, mask, ro_w, reach)
        region &= labels[w] == 0
        labels[w][region] = k
    return labels, windows


def _component_box(lab, k, r, c):
    """Bounding box ``(r0, r1, c0, c1)`` (stops exclusive) of label ``k`` of ``lab``, an 8-connected component
    holding cell (r, c), as ``ndimage.find_objects`` gives it, from windows around (r, c) grown until the label
    no longer touches their sides inside the grid (a path out of a window crosses its sides): no pass over the
    whole grid."""
    ny, nx = lab.shape
    r0, r1, c0, c1 = r, r + 1, c, c + 1
    pad = 16
    while True:  # a loop doubling the window's margin, a few times at most
        R0, R1, C0, C1 = max(r0 - pad, 0), min(r1 + pad, ny), max(c0 - pad, 0), min(c1 + pad, nx)
        m = lab[R0:R1, C0:C1] == k
        rr, cc = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
        r0, r1, c0, c1 = R0 + int(rr[0]), R0 + int(rr[-1]) + 1, C0 + int(cc[0]), C0 + int(cc[-1]) + 1
        if (r0 > R0 or R0 == 0) and (r1 < R1 or R1 == ny) and (c0 > C0 or C0 == 0) and (c1 < C1 or C1 == nx):
            return r0, r1, c0, c1
        pad *= 2


_D_SLACK = 1.5  # D (grid) <= D (exact) + sqrt(2) cells: the nearest occupied cell is at most one cell diagonal off


def _exact_cores(rows, cols, D, T, xy, psub, origin, c, tc, ntx, nty):
    """Keep the core cells whose exact distance to the scan exceeds T: the grid value D over-estimates it by at
    most ``_D_SLACK`` cells, so only cells with T < D <= T + slack are checked, with a k-d tree of the points
    of their sub-tiles and of the sub-tiles within reach."""
    t_cell = T[rows // tc, cols // tc]
    amb = D[rows, cols] <= t_cell + _D_SLACK
    if not amb.any():
        return rows, cols
    ar, ac, at = rows[amb], cols[amb], t_cell[amb]
    ts = tc // _SUB
    reach = int(np.ceil((float(at.max()) + _D_SLACK + 1) / ts))
    flag = np.zeros((nty * _SUB, ntx * _SUB), dtype=bool)
    flag[ar // ts, ac // ts] = True
    flag = ndimage.binary_dilation(flag, structure=_EIGHT, iterations=reach)
    sel = _points_where(flag.ravel(), psub)
    if len(sel) == 0:
        return rows[~amb], cols[~amb]
    pts = (xy[sel] - origin) / c
    d, _ = cKDTree(pts, balanced_tree=False, compact_nodes=False).query(np.c_[ac + 0.5, ar + 0.5], k=1)
    ok = ~amb
    ok[np.flatnonzero(amb)[d > at]] = True
    return rows[ok], cols[ok]


def _hole_table(labels, origin, c, D, g_tile, tc, windows=None):
    """Per-hole cells, centroid, bbox, depth (max D, grid units) and max D/g, vectorised over the holes.
    ``windows``: per hole 1..K, a window (slice, slice) holding all its cells, so that the whole grid is not
    scanned (each hole's cells in the same order, so the same sums)."""
    if windows is None:
        rr, cc = _nonzero2d(labels)
        lab = labels[rr, cc].astype(np.int64)
    else:
        parts = [_nonzero2d(labels[w] == k) for k, w in enumerate(windows, start=1)]  # a loop over the holes
        rr = np.concatenate([p[0] + w[0].start for p, w in zip(parts, windows)] + [np.zeros(0, np.intp)])
        cc = np.concatenate([p[1] + w[1].start for p, w in zip(parts, windows)] + [np.zeros(0, np.intp)])
        lab = np.repeat(np.arange(1, len(windows) + 1, dtype=np.int64), [len(p[0]) for p in parts])
    nh = int(lab.max()) if len(lab) else 0
    cells = np.bincount(lab, minlength=nh + 1)[1:]
    if nh == 0:
        z = np.zeros((0, 2))
        return {"n": 0, "cells": cells, "centroid": z, "bbox": np.zeros((0, 4)), "depth": np.zeros(0),
                "vmax": np.zeros(0)}
    cx = np.bincount(lab, weights=cc, minlength=nh + 1)[1:] / cells
    cy = np.bincount(lab, weights=rr, minlength=nh + 1)[1:] / cells
    centroid = np.stack([origin[0] + (cx + 0.5) * c, origin[1] + (cy + 0.5) * c], axis=1)
    big = np.iinfo(np.int64).max
    mins = np.full((2, nh + 1), big, dtype=np.int64)
    maxs = np.full((2, nh + 1), -1, dtype=np.int64)
    np.minimum.at(mins[0], lab, cc)
    np.minimum.at(mins[1], lab, rr)
    np.maximum.at(maxs[0], lab, cc)
    np.maximum.at(maxs[1], lab, rr)
    bbox = np.stack([origin[0] + mins[0, 1:] * c, origin[0] + (maxs[0, 1:] + 1) * c,
                     origin[1] + mins[1, 1:] * c, origin[1] + (maxs[1, 1:] + 1) * c], axis=1)
    d = D[rr, cc].astype(np.float64)
    depth = np.zeros(nh + 1)
    np.maximum.at(depth, lab, d)
    vmax = np.zeros(nh + 1)
    if g_tile is not None:
        np.maximum.at(vmax, lab, d / g_tile[rr // tc, cc // tc])
    return {"n": nh, "cells": cells.astype(np.int64), "centroid": centroid, "bbox": bbox, "depth": depth[1:],
            "vmax": vmax[1:]}


@dataclass(frozen=True)
class LatticeGaps:
    """Result of :func:`lattice_gaps`: the places of a grid-like sampling that hold an empty square of two pitches.

    Grid: cell ``(i, j)`` covers ``x in [x0 + j*cell, x0 + (j+1)*cell)``, ``y in [y0 + i*cell, ...)`` with
    ``(x0, y0) = grid_origin`` (the attributes :func:`stages.detect.stage._detected_ids` reads of a detection).

    Attributes
    ----------
    cell : float
        The grid's cell, the sampling's pitch, scan units.
    grid_origin : ndarray, shape (2,)
    shape : (int, int)
    labels : ndarray of int32, shape (ny, nx)
        0 where the points explain the gap, k >= 1 on the cells of gap k (the union of its empty squares).
    n_holes : int
    """

    cell: float
    grid_origin: np.ndarray
    shape: tuple
    labels: np.ndarray
    n_holes: int


#: the side of the empty squares :func:`lattice_gaps` looks for, in pitches (2 x 2 cells of one pitch). Measured on
#: 1 M-point jittered lattices (uniform jitter of +-a pitches in each axis, turned 0, 0.3 rad and 45 degrees against
#: the cells), 200 disc holes of 3 pitches across each: the holes found 130-200 of 131-200 (all at a <= 0.3), chance
#: squares 0 per million points at a <= 0.3, up to 10 at a = 0.4 and 40 at a = 0.45 (45 degrees); with squares of
#: 1.8 pitches every hole was found but up to 700 chance squares per million at a = 0.45
LATTICE_SQUARE = 2.0


def lattice_gaps(xy, *, pitch):
    """Gaps of a grid-like sampling smaller than the cells of a coarser grid: the places where a square of
    :data:`LATTICE_SQUARE` pitches, on a grid of one pitch, holds no point.

    On a lattice jittered by up to 0.3 pitches, every square of two pitches holds a point (its four nodes' cells
    cannot all empty); a hole 3 pitches across holds one. Squares connected through squares to those outside the
    footprint (its border, a bay open to it) are outside, not gaps.

    Parameters
    ----------
    xy : ndarray, shape (N, 2)
        The points, in any frame.
    pitch : float
        The sampling's pitch (scan units), e.g. ``sqrt(footprint area / N)``.

    Returns
    -------
    LatticeGaps
    """
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 3:
        raise ValueError(f"lattice_gaps: xy must have shape (N, 2) with N >= 3, got {xy.shape}")
    if not (np.isfinite(pitch) and pitch > 0):
        raise ValueError(f"lattice_gaps: pitch must be a positive finite number, got {pitch!r}")
    c = float(pitch) * LATTICE_SQUARE / 2
    lo, hi = column_bounds(xy)
    lo = lo - 2 * c  # two empty columns and rows round the points: the squares outside the footprint ring it
    nx = int((hi[0] - lo[0]) / c) + 3
    ny = int((hi[1] - lo[1]) / c) + 3
    if nx * ny > 400_000_000:
        raise ValueError(f"lattice_gaps: grid of {ny} x {nx} cells is too large for pitch {pitch:g}")
    occ = np.zeros(ny * nx, dtype=bool)

    def mark(s, e):  # small blocks on threads (their temporaries, not the cloud's size); a cell marked twice is True
        t = xy[s:e, 1] - lo[1]
        t /= c
        flat = t.astype(np.int64)
        flat *= nx
        np.subtract(xy[s:e, 0], lo[0], out=t)
        t /= c
        flat += t.astype(np.int64)
        occ[flat] = True

    for_blocks(len(xy), 1 << 16, mark)
    occ = occ.reshape(ny, nx)
    empty = ~occ
    square = empty[:-1, :-1] & empty[1:, :-1] & empty[:-1, 1:] & empty[1:, 1:]
    region = np.zeros_like(empty)
    for dy in (0, 1):
        for dx in (0, 1):
            region[dy:ny - 1 + dy, dx:nx - 1 + dx] |= square
    # the outside: the squares connected to the grid's border through squares (the footprint's border and its bays;
    # through single empty cells the chance gaps of a jittered lattice would connect nearly everything)
    del empty, square
    labels, n = enclosed_labels(region)
    return LatticeGaps(cell=c, grid_origin=lo, shape=(ny, nx), labels=labels, n_holes=n)


def enclosed_labels(mask):
    """The 8-connected components of ``mask`` (bool (ny, nx)) that do not touch the grid's border, numbered 1..K in
    the order scipy labels them; 0 elsewhere. Returns (labels, int32 (ny, nx); K)."""
    labels, n = ndimage.label(mask, structure=_EIGHT)
    outside = np.zeros(n + 1, dtype=bool)
    outside[np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])] = True
    outside[0] = True
    keep = np.flatnonzero(~outside)
    relabel = np.zeros(n + 1, dtype=np.int32)
    relabel[keep] = np.arange(1, len(keep) + 1, dtype=np.int32)
    np.take(relabel, labels, out=labels)  # in place: one grid of labels
    return labels, int(len(keep))


def grid_like(xy, *, boxes=6) -> bool:
    """Whether a 2-D sampling is grid-like everywhere: regular (nearest-neighbour distance coefficient of
    variation below 0.35; Poisson sampling has 0.52) and isotropic (neighbour offsets spread in every direction:
    anisotropy below 1.5; measured 1.0 for jittered grids, 2.9 for scanlines 5 times denser along than across), in
    a few boxes of ~16k points around random points: the coefficient of variation over all of them, the isotropy in
    each (where swaths of scanlines overlap, their lines may look isotropic), with the neighbour statistics the
    detection uses.

    Parameters
    ----------
    xy : ndarray, shape (N, 2)
    boxes : int
        Boxes to judge.
    """
    xy = np.asarray(xy, dtype=np.float64)
    rng = np.random.default_rng(0)
    probe = xy[rng.integers(0, len(xy), size=min(len(xy), 4096))]
    lo, hi = probe.min(axis=0), probe.max(axis=0)
    side = float(np.sqrt(max(np.prod(hi - lo), 1e-300) * 16384 / len(xy)))
    # the points' cells in a grid of boxes; the boxes judged are those of random points. The row of every point
    # first, the column only of the points in the chosen boxes' rows
    ncx = int((hi[0] - lo[0]) / side) + 3
    ncy = int((hi[1] - lo[1]) / side) + 3

    def index(v, o, m):  # box row (column) of coordinates v: floor((v - o) / side) + 1, clipped to [0, m)
        t = v - o
        t /= side
        np.floor(t, out=t)
        t += 1
        np.clip(t, 0, m - 1, out=t)
        return t.astype(np.int64)

    pick = rng.integers(0, len(xy), size=boxes)
    chosen = np.unique(index(xy[pick, 1], lo[1], ncy) * ncx + index(xy[pick, 0], lo[0], ncx))
    row_flag = np.zeros(ncy, dtype=bool)
    row_flag[chosen // ncx] = True
    flag = np.zeros(ncx * ncy, dtype=bool)
    flag[chosen] = True

    def box_points(s, e):  # blocks of points: small temporaries, gathers within the block; on threads
        row = index(xy[s:e, 1], lo[1], ncy)
        cand = np.flatnonzero(row_flag[row])
        cc = row[cand] * ncx + index(xy[cand + s, 0], lo[0], ncx)
        keep = flag[cc]
        return cand[keep] + s, cc[keep]

    near, cell = (np.concatenate(parts) for parts in zip(*for_blocks(len(xy), _CHUNK, box_points)))
    order = np.argsort(cell, kind="stable")
    near, cell = near[order], cell[order]
    starts = np.searchsorted(cell, chosen)
    cvs = []
    for k in range(len(chosen)):
        box = xy[near[starts[k]:starts[k + 1] if k + 1 < len(chosen) else len(near)]]
        if len(box) < 64:
            continue
        blo, bhi = box.min(axis=0), box.max(axis=0)
        ext = bhi - blo
        c0 = max(float(np.sqrt(max(ext[0] * ext[1], 1e-300) * 64.0 / len(box))), float(ext.max()) / 4096.0, 1e-300)
        ncx, ncy = int(ext[0] / c0) + 1, int(ext[1] / c0) + 1
        cid = np.minimum(((box[:, 1] - blo[1]) * (1.0 / c0)).astype(np.int64), ncy - 1) * ncx
        cid += np.minimum(((box[:, 0] - blo[0]) * (1.0 / c0)).astype(np.int64), ncx - 1)
        _, nn_cv, anisotropy, _ = _nn_stats(box, cid, ncx, ncy, windows=8, interior=True)
        if not anisotropy < _GRID_ANISOTROPY:
            return False
        cvs.append(nn_cv)
    # regularity pooled over the boxes (a tilted frame spreads a grid's projection where the surface is steep);
    # isotropy in each box
    return bool(cvs) and float(np.mean(cvs)) < _REGULAR_CV


def _nn_stats(xy, cid, ncx, ncy, windows=12, seed=0, interior=False):
    """Median nearest-neighbour distance, its coefficient of variation and the neighbour-offset anisotropy,
    exact in a few windows of coarse cells (~64 points each): every point of a window's cell and of its 8
    neighbours is in the tree. Duplicated points are skipped (the nearest *distinct* neighbour counts)."""
    rng = np.random.default_rng(seed)
    n = len(xy)
    pool = None  # all points
    if interior:  # windows whose 8 neighbours lie inside the points' box: none of their neighbours is cut off
        cy, cx = np.divmod(cid, ncx)
        pool = np.flatnonzero((cy > 0) & (cy < ncy - 1) & (cx > 0) & (cx < ncx - 1))
        if len(pool) == 0:
            pool = None
    pick = rng.integers(0, n if pool is None else len(pool), size=windows)
    chosen = np.unique(cid[pick if pool is None else pool[pick]])
    cy, cx = np.divmod(chosen, ncx)
    flag = np.zeros(ncx * ncy, dtype=np.int8)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            yy, xx = cy + dy, cx + dx
            ok = (yy >= 0) & (yy < ncy) & (xx >= 0) & (xx < ncx)
            flag[yy[ok] * ncx + xx[ok]] = 1
    flag[chosen] = 2
    near = _points_where(flag > 0, cid)
    pts = xy[near]
    q = xy[near[flag[cid[near]] == 2]]
    if len(pts) < 3 or len(q) == 0:
        return float("nan"), 1.0, 1.0, 0.0
    k = min(9, len(pts))
    d, i = cKDTree(pts).query(q, k=k, workers=cores())  # each query alone: the same on threads
    d = d[:, 1:]
    i = i[:, 1:]
    first = np.argmax(d > 0, axis=1)  # nearest distinct neighbour
    d1 = d[np.arange(len(q)), first]
    good = d1 > 0
    if not good.any():
        return float("nan"), 1.0, 1.0, 0.0
    d1 = d1[good]
    med = float(np.median(d1))
    cv = float(np.std(d1) / max(np.mean(d1), 1e-300))
    off = (pts[i[good]] - q[good][:, None, :]).reshape(-1, 2)
    off = off[np.any(off != 0, axis=1)]
    cov = off.T @ off / max(len(off), 1)
    w, vec = np.linalg.eigh(cov)
    aniso = float(np.sqrt(w[1] / max(w[0], 1e-300 * w[1]))) if w[1] > 0 else 1.0
    direction = float(np.arctan2(vec[1, 1], vec[0, 1]))
    return med, cv, aniso, direction
