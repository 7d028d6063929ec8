"""``detect``: holes are the empty regions inside the scan's footprint that the sampling does not explain.

A point cloud's holes are found by its own sampling (:mod:`.sampling`): a place is in a hole when it lies
farther from the scan than the local sampling leaves empty by chance (at most ``false_rate`` false holes per
point), so the chance gaps of random, scanline or uneven sampling are not holes. A hole's cells are the empty
cells of the height field (the fill's grid) whose centres lie in the detected region. A mesh's coverage is its
faces: its holes are the connected empty regions of the height field not connected to its border
(``gaps = "cells"``, which a cloud may ask for too).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from stages.base import Option, Stage
from stages.types import HeightField, Hole, Scan
from stages.validate import choice, integer, none_or, number

from .sampling import LATTICE_SQUARE, _points_where, detect_sampling_holes, enclosed_labels, grid_like, lattice_gaps

__all__ = ["Detect", "find_holes", "sampling_labels"]

_GAPS = ("auto", "sampling", "cells")

_EIGHT = np.ones((3, 3), dtype=bool)


def find_holes(known, *, ring_width=3):
    """Label the holes of an occupancy grid.

    Empty cells are grouped with 8-connectivity; a group that touches the grid border is outside the footprint.
    An island of data inside a hole stays data: the hole around it is one region (an annulus), not split.

    Parameters
    ----------
    known : ndarray of bool, shape (ny, nx)
    ring_width : int
        Cells of known data around each hole that belong to its ring.

    Returns
    -------
    labels : ndarray of int32, shape (ny, nx)
        0 for data and outside, k >= 1 for the cells of hole k.
    windows : list of (slice, slice)
        Per hole: its bounding box grown by ``ring_width`` (clipped to the grid).
    """
    labels, _ = enclosed_labels(~np.asarray(known, dtype=bool))
    return labels, _windows(labels, ring_width)


def _windows(labels, ring_width):
    """Per label 1..K: its bounding box grown by ``ring_width`` cells, clipped to the grid."""
    ny, nx = labels.shape
    return [(slice(max(rows.start - ring_width, 0), min(rows.stop + ring_width, ny)),
             slice(max(cols.start - ring_width, 0), min(cols.stop + ring_width, nx)))
            for rows, cols in ndimage.find_objects(labels)]


def sampling_labels(field: HeightField, local_xy, *, ring_width=3, false_rate=1e-6, min_spacings=3.0):
    """Label the holes of a point cloud's height field by its sampling.

    Parameters
    ----------
    field : HeightField
        The fill's grid.
    local_xy : ndarray, shape (N, 2)
        The scan's points in the field's local frame.
    ring_width : int
        Cells of known data around each hole that belong to its ring.
    false_rate, min_spacings : float
        As for :func:`~stages.detect.sampling.detect_sampling_holes`.

    Returns
    -------
    labels : ndarray of int32, shape (ny, nx)
        0 for data, chance gaps and outside; k >= 1 for the empty cells of hole k whose centres lie in the
        detected region.
    windows : list of (slice, slice)
        Per hole: its bounding box grown by ``ring_width`` (clipped to the grid).
    detection : dict
        The detection's parameters (local spacing, threshold, ...) and ``below_cell``: the holes found that hold
        no empty cell of the height field (smaller than a cell; :meth:`Detect.detect` cuts them in finer cells).
    found : SamplingHoles
        The detection itself, on its own grid.
    """
    det = detect_sampling_holes(local_xy, false_rate=false_rate, min_spacings=min_spacings)
    labels, present = _numbered(_detected_ids(field, det), det.n_holes)
    windows = _windows(labels, ring_width)
    detection = {"gaps": "sampling", **{k: v for k, v in det.summary().items() if k not in ("holes", "tail")},
                 "found": int(det.n_holes), "below_cell": int(det.n_holes - present[1:].sum())}
    return labels, windows, detection, det


def _detected_ids(field: HeightField, det):
    """Per cell of ``field``: the detected hole (id in ``det.labels``) its centre lies in; 0 elsewhere and on
    every cell holding points (data, whatever the detection grid says)."""
    ny, nx = field.shape
    h = field.cell_size
    jx = np.floor((field.grid_origin[0] + (np.arange(nx) + 0.5) * h - det.grid_origin[0]) / det.cell).astype(np.int64)
    iy = np.floor((field.grid_origin[1] + (np.arange(ny) + 0.5) * h - det.grid_origin[1]) / det.cell).astype(np.int64)
    okx = (jx >= 0) & (jx < det.shape[1])
    oky = (iy >= 0) & (iy < det.shape[0])
    # only the rows and columns that hold a hole: few holes gather a few cells, not the whole grid
    okx[okx] = det.labels.any(axis=0)[jx[okx]]
    oky[oky] = det.labels.any(axis=1)[iy[oky]]
    ids = np.zeros((ny, nx), dtype=np.int32)
    ids[np.ix_(oky, okx)] = det.labels[np.ix_(iy[oky], jx[okx])]
    ids[field.known] = 0
    return ids


def _numbered(ids, n):
    """Holes numbered 1.. in the order of their first cell, row by row, as the cell rule numbers them.

    Returns (labels, present): ``present[k]`` says detected hole k holds a cell of the grid (``present[0]`` is
    False)."""
    flat = ids.ravel()
    at = np.flatnonzero(flat)
    first = np.full(n + 1, flat.size, dtype=np.int64)
    np.minimum.at(first, flat[at], at)
    present = first < flat.size
    present[0] = False
    relabel = np.zeros(n + 1, dtype=np.int32)
    found = np.flatnonzero(present)
    relabel[found[np.argsort(first[found], kind="stable")]] = np.arange(1, len(found) + 1, dtype=np.int32)
    return relabel[ids], present


#: the finer grid of holes smaller than a cell: cells of about this many median spacings (1.5: a jittered grid's
#: cells of that size mostly hold a point, and a hole 3 spacings across holds an empty one; on random sampling
#: more of them are empty, unknowns of the window that the fills inpaint with the hole)
FINE_SPACINGS = 1.5


def fine_field(scan: Scan, field: HeightField) -> HeightField:
    """The scan binned on a grid nested in ``field``'s (same frame and origin), its cell divided by the integer
    nearest ``cell / (FINE_SPACINGS x spacing)`` (at least 2): where holes smaller than a cell are cut."""
    from stages.project import bin_heights

    h = field.cell_size / max(2, int(round(field.cell_size / (FINE_SPACINGS * max(field.spacing, 1e-300)))))
    origin, height, count, point_cell = bin_heights(field.frame.to_local(scan.points), cell_size=h,
                                                    aggregate=field.aggregate, grid_origin=field.grid_origin)
    return HeightField(frame=field.frame, grid_origin=origin, cell_size=h, height=height, count=count,
                       point_cell=point_cell, aggregate=field.aggregate, folded_fraction=field.folded_fraction,
                       spacing=field.spacing)


#: the lattice rule of holes smaller than a cell holds where the points' density is even: the points per known cell
#: of every tile of EVEN_TILE x EVEN_TILE cells (at least three quarters known), from the 1st to the 99th percentile
#: of the tiles, within EVEN_DENSITY of the median tile (a density step would make the squares of the global pitch
#: chance gaps of the sparser part; tiles, not single cells, so that holes smaller than a cell do not read as one)
EVEN_DENSITY = 1.25
EVEN_TILE = 8


def _tile_densities(field: HeightField, *, least_known):
    """The points a known cell of each tile of :data:`EVEN_TILE` x :data:`EVEN_TILE` cells that has at least the
    share ``least_known`` of its cells known, shape (T,)."""
    n = field.count
    ty, tx = n.shape[0] // EVEN_TILE, n.shape[1] // EVEN_TILE
    tiles = n[:ty * EVEN_TILE, :tx * EVEN_TILE].reshape(ty, EVEN_TILE, tx, EVEN_TILE)
    points, known = tiles.sum(axis=(1, 3)), (tiles > 0).sum(axis=(1, 3))
    judged = known >= least_known * EVEN_TILE ** 2
    return points[judged] / known[judged]


def _density_evenness(field: HeightField):
    """Whether a grid-like cloud's density is even: (True, None); (False, why) where the points per known cell of
    its tiles spread too far; (None, why) where there are too few tiles to judge them by."""
    density = _tile_densities(field, least_known=0.75)
    if len(density) < 4:
        return None, f"fewer than 4 tiles of {EVEN_TILE} x {EVEN_TILE} known cells to judge the density by"
    lo, mid, hi = np.percentile(density, [1, 50, 99])
    if not (hi <= EVEN_DENSITY * mid and lo >= mid / EVEN_DENSITY):
        return False, (f"the density is uneven (tiles of {EVEN_TILE} x {EVEN_TILE} cells from "
                       f"{lo / mid:.2f} to {hi / mid:.2f} x the median's points a cell)")
    return True, None


#: a grid-like cloud takes the sampling rule where its sparsest tiles of EVEN_TILE x EVEN_TILE cells (1st
#: percentile of those at least half known) hold less than this share of the median tile's points a known cell: a
#: density step the cell rule cannot take. Two jittered lattices side by side, pitch 1 and p: p = 2 gives 0.32 (the
#: cell rule: 997 chance holes in 170 k points), p = 3 0.21 (18); p = 1.5 0.59 (none). Real grid-like scans, whose
#: dropouts leave partly covered cells, 0.58-1.0 (the fidelity suite's disparity map 0.64, range scan 0.58, DEMs
#: 0.89-1.0; the sample scans 0.66-0.89)
DENSITY_STEP = 0.4


def _density_step(field: HeightField):
    """The sparsest tiles' points a known cell, as a share of the median tile's (see :data:`DENSITY_STEP`), or None
    when fewer than 4 tiles are at least half known."""
    density = _tile_densities(field, least_known=0.5)
    if len(density) < 4:
        return None
    lo, mid = np.percentile(density, [1, 50])
    return float(lo / mid)


def _lattice_gaps(field: HeightField, local_xy):
    """:func:`lattice_gaps` of a grid-like cloud of even density at its pitch (``sqrt(known area / points)``)."""
    points = len(local_xy) * _distinct_share(field, local_xy)
    pitch = field.cell_size * np.sqrt(float(field.known.sum()) / max(points, 1.0))
    return lattice_gaps(local_xy, pitch=pitch)


def _distinct_share(field: HeightField, local_xy, *, window=40, least=5000):
    """The share of the points at distinct places (a point given twice counts once: the pitch is the places'),
    counted on the points of a window of ``window`` x ``window`` cells at the grid's centre (all points when it holds
    fewer than ``least``, or the cloud is small)."""
    pts = local_xy
    if len(local_xy) > 50 * least:
        ny, nx = field.shape
        win = np.zeros(field.shape, dtype=bool)
        r0, c0 = max(ny // 2 - window // 2, 0), max(nx // 2 - window // 2, 0)
        win[r0:r0 + window, c0:c0 + window] = True
        sel = win.ravel()[field.point_cell]
        if sel.sum() >= least:
            pts = local_xy[sel]
    places = np.ascontiguousarray(pts, dtype=np.float64).view(np.complex128).ravel()
    return len(np.unique(places)) / max(len(pts), 1)


def _points_by_cell(point_cell, wanted_cells, n_cells):
    """Indices of the points lying in each of ``wanted_cells`` (flat cell ids below ``n_cells``, the grid's count),
    as (cells_sorted, starts, idx): the points of ``cells_sorted[k]`` are ``idx[starts[k]:starts[k+1]]``."""
    flag = np.zeros(n_cells, dtype=bool)
    flag[wanted_cells] = True
    cand = _points_where(flag, point_cell)
    order = np.argsort(point_cell[cand], kind="stable")
    cand = cand[order]
    cells = point_cell[cand]
    uniq, starts = np.unique(cells, return_index=True)
    return uniq, np.r_[starts, len(cand)], cand


_FOLDED_RING = 0.5  # fraction of a hole's judged ring cells that must be folded for it to be skipped as not 2.5D


def _folded_cells(field: HeightField, points, uniq, starts, idx):
    """Per ring cell (``uniq``, grouped as from :func:`_points_by_cell`): whether its points lie on several
    surfaces over the frame, and whether it holds enough points (>= 4) to tell.

    Same test as :func:`stages.project.folded_fraction`, per grid cell: the cell's sorted heights have a gap
    wider than half their spread and than 3 cell sizes (one sloped sheet spreads evenly; the two sheets of a
    closed object, or a surface and an overhang, leave a gap). Vectorised over all cells at once.
    """
    n = np.diff(starts)
    judged = n >= 4
    folded = np.zeros(len(uniq), dtype=bool)
    if not judged.any():
        return folded, judged
    z = field.frame.to_local(points[idx])[:, 2]
    group = np.repeat(np.arange(len(uniq)), n)
    order = np.lexsort((z, group))
    zs = z[order]
    last = starts[1:] - 1
    gaps = np.r_[np.diff(zs), 0.0]
    gaps[last] = 0.0  # no gap across cells
    max_gap = np.maximum.reduceat(gaps, starts[:-1])
    spread = zs[last] - zs[starts[:-1]]
    folded = judged & (max_gap > 0.5 * spread) & (max_gap > 3 * field.cell_size)
    return folded, judged


class Detect(Stage):
    name = "detect"
    kind = "detect"
    help = ("Find holes: empty regions inside the footprint that the local sampling does not explain (the "
            "chance gaps of random or scanline sampling are not holes).")
    options = (
        Option("gaps", "auto", "how a cloud's holes are told from its sampling gaps: sampling (by the local "
               "sampling's own chance gaps), cells (every enclosed empty cell region of the height field, as for "
               "meshes) or auto (cells for grid-like sampling, sampling for random, scanline and other sampling)",
               lambda v, *, name: choice(v, _GAPS, name=name)),
        Option("false_rate", 1e-6, "with gaps = sampling: expected false holes per point",
               lambda v, *, name: number(v, name=name, min=1e-12, max=1e-2)),
        Option("min_spacings", 3.0, "with gaps = sampling: smallest hole, in local spacings across",
               lambda v, *, name: number(v, name=name, min=0.0, max=100.0)),
        Option("min_area", None, "ignore holes smaller than this (scan units^2), or none",
               none_or(lambda v, *, name: number(v, name=name, min=0))),
        Option("max_area", None, "skip (report, do not fill) holes larger than this (scan units^2), or none",
               none_or(lambda v, *, name: number(v, name=name, min=0, min_exclusive=True))),
        Option("min_cells", 1, "ignore holes of fewer cells", lambda v, *, name: integer(v, name=name, min=1)),
        Option("max_cells", None, "skip (report, do not fill) holes of more cells, or none",
               none_or(lambda v, *, name: integer(v, name=name, min=1))),
        Option("ring_width", 3, "cells of known data around each hole handed to the fill",
               lambda v, *, name: integer(v, name=name, min=1, max=100)),
        Option("borders", "auto", "object scans (local frames): auto (a mesh boundary loop that encloses most of "
               "its part's area in its own plane, or a cloud's group of boundary points facing outward, is the "
               "scan's open border, not a hole) or fill (every loop or group is a hole: caps open borders too)",
               lambda v, *, name: choice(v, ("auto", "fill"), name=name)),
    )

    def validate(self):
        v = self.values
        if v["min_area"] is not None and v["max_area"] is not None and v["min_area"] > v["max_area"]:
            raise self.error(f"min_area ({v['min_area']:g}) is larger than max_area ({v['max_area']:g})")
        if v["max_cells"] is not None and v["min_cells"] > v["max_cells"]:
            raise self.error(f"min_cells ({v['min_cells']}) is larger than max_cells ({v['max_cells']})")

    def run(self, scan: Scan, field: HeightField) -> list[Hole]:
        return self.detect(scan, field)[0]

    def detect(self, scan: Scan, field: HeightField) -> tuple[list[Hole], dict]:
        """The holes, and the parameters the detection used (for the report)."""
        w = self["ring_width"]
        h = field.cell_size
        local_xy = None
        if field.covered is None:  # the projection's local coordinates when it kept them (the same values)
            local_xy = field.points_xy(scan.points)
        gaps = self["gaps"]
        lattice, stepped = False, False
        if gaps == "auto" and local_xy is not None:
            # chance gaps of a cell or more are rare on grid-like sampling, and the cell rule keeps each hole's
            # empty cells whole there; random and scanline sampling leave them everywhere
            lattice = len(local_xy) >= 3 and grid_like(local_xy)
            gaps = "cells" if len(local_xy) < 3 or lattice else "sampling"
            step = None if not lattice or field.gridded else _density_step(field)
            stepped = step is not None and step < DENSITY_STEP
            if stepped:
                # a density step: the cells of the denser part's spacing are chance gaps of the sparser part; the
                # sampling rule judges each place by its own spacing
                lattice, gaps = False, "sampling"
        if gaps == "sampling" and local_xy is not None:
            try:
                labels, windows, detection, det = sampling_labels(
                    field, local_xy, ring_width=w,
                    false_rate=self["false_rate"], min_spacings=self["min_spacings"])
            except ValueError as err:
                raise self.error(f"{scan.label}: {err}") from None
            if stepped:
                detection["auto"] = (f"grid-like sampling with a density step (tiles of {EVEN_TILE} x {EVEN_TILE} "
                                     f"cells down to {step:.2f} x the median's points a known cell, below "
                                     f"{DENSITY_STEP:g}): the sampling rule")
        else:
            det = None
            labels, windows = find_holes(field.known, ring_width=w)
            detection = {"gaps": "cells", "cell": float(h), "median_spacing": field.spacing, "found": len(windows),
                         "rule": "an enclosed region of empty cells" + (
                             " (auto: grid-like sampling)" if self["gaps"] == "auto" and local_xy is not None
                             else " (a mesh: its faces cover the cells)" if local_xy is None else "")}
        holes = self._holes(scan, field, labels, windows)
        if lattice and not field.gridded:
            # grid-like sampling of even density: holes smaller than a cell are the empty squares of two pitches
            even, why = _density_evenness(field)
            if not even:
                detection["below_cell_rule"] = f"not applied: {why}"
            else:
                det = _lattice_gaps(field, local_xy)
                _, on_scan_grid = _numbered(_detected_ids(field, det), det.n_holes)
                below = int(det.n_holes - on_scan_grid[1:].sum())
                detection.update(rule=detection["rule"] + f"; holes smaller than a cell: an empty square of "
                                 f"{LATTICE_SQUARE:g} pitches (the pitch {det.cell:.6g})", pitch=float(det.cell),
                                 found=detection["found"] + below, below_cell=below)
        if det is not None and detection["below_cell"]:
            # holes smaller than a cell of the fill's grid: cut in a finer grid of their own, filled at that
            # resolution (the detection grid is finer still, but its cells are not the data's)
            fine = fine_field(scan, field)
            ids = _detected_ids(fine, det)
            _, on_scan_grid = _numbered(_detected_ids(field, det), det.n_holes)
            ids[on_scan_grid[ids]] = 0
            fine_labels, _ = _numbered(ids, det.n_holes)
            fine_holes = self._holes(scan, fine, fine_labels, _windows(fine_labels, w), first_id=len(holes) + 1,
                                     fine=True)
            holes += fine_holes
            detection["fine_cell"] = float(fine.cell_size)
            detection["below_cell_cut"] = len(fine_holes)
        return holes, detection

    def _holes(self, scan: Scan, field: HeightField, labels, windows, *, first_id=1, fine=False) -> list[Hole]:
        """Holes numbered from ``first_id``, from a labelling of ``field`` and its windows, with their rings,
        sizes and skip reasons; with ``fine`` (``field`` is a finer grid than the scan's) each carries it as
        ``Hole.field``."""
        if not windows:
            return []
        w = self["ring_width"]
        h = field.cell_size
        own = field if fine else None
        cells_per_hole = np.bincount(labels.ravel())[1:]
        ny, nx = field.shape
        ring_masks = []
        ring_flat = []
        for k, (rows, cols) in enumerate(windows, start=1):
            sub = labels[rows, cols] == k
            ring = ndimage.binary_dilation(sub, structure=_EIGHT, iterations=w) & field.known[rows, cols]
            ring_masks.append(ring)
            rr, cc = np.nonzero(ring)
            ring_flat.append((rr + rows.start) * nx + (cc + cols.start))
        uniq, starts, idx = _points_by_cell(field.point_cell, np.unique(np.concatenate(ring_flat)), field.height.size)
        folded_cell, judged_cell = _folded_cells(field, scan.points, uniq, starts, idx)
        holes = []
        for k, ((rows, cols), ring, flat) in enumerate(zip(windows, ring_masks, ring_flat), start=1):
            cells = int(cells_per_hole[k - 1])
            area = cells * h * h
            if cells < self["min_cells"] or (self["min_area"] is not None and area < self["min_area"]):
                continue
            mask = labels[rows, cols] == k
            rr, cc = np.nonzero(mask)
            xy = field.cell_centers(rr + rows.start, cc + cols.start)
            pos = np.searchsorted(uniq, flat)
            # a mesh's ring cell can be covered by a face yet hold no vertex: it has no points (and no entry)
            hit = pos < len(uniq)
            hit[hit] = uniq[pos[hit]] == flat[hit]
            pos = pos[hit]
            lo, n_in = starts[pos], starts[pos + 1] - starts[pos]
            # gather the slices idx[lo:lo+n] of every ring cell at once
            ring_idx = idx[np.repeat(lo - np.cumsum(n_in) + n_in, n_in) + np.arange(n_in.sum())]
            reason = None
            if self["max_cells"] is not None and cells > self["max_cells"]:
                reason = f"{cells} cells exceeds max_cells = {self['max_cells']}"
            elif self["max_area"] is not None and area > self["max_area"]:
                reason = f"area {area:.6g} exceeds max_area = {self['max_area']:g}"
            elif len(ring_idx) < 3:
                reason = f"only {len(ring_idx)} known points around the hole"
            else:
                judged, folded = int(judged_cell[pos].sum()), int(folded_cell[pos].sum())
                if judged >= 3 and folded >= _FOLDED_RING * judged:
                    reason = (f"not 2.5D: {folded} of {judged} ring cells hold several surfaces (a closed or "
                              "overhanging part); a height-field patch would cut through it")
            holes.append(Hole(
                id=first_id + len(holes), window=(rows, cols), mask=mask, ring_mask=ring, cells=cells,
                area=float(area), centroid=xy.mean(axis=0),
                bbox=np.array([xy[:, 0].min() - h / 2, xy[:, 0].max() + h / 2,
                               xy[:, 1].min() - h / 2, xy[:, 1].max() + h / 2]),
                ring_indices=np.sort(ring_idx), skip_reason=reason, field=own))
        return holes
