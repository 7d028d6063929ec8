"""``fill.auto``: per hole, the fill method that best re-fills known data next to the hole (cross-validation).

No ground truth is needed.  For each hole the stage builds a few *pseudo-holes*: copies of the hole's own shape
translated to the nearest places where the copy, its ring and as much again are fully known (the surface there is
the local character of the scan; scaled down when no full-size copy fits), and a *band* problem: the hole grown by
a quarter of its radius (1-6 cells of its ring), held out point by point.  Copies empty what the real hole
empties: the copied cells, and the points of the cells around them that fall, translated back, where the real ring
has no point nearby (the real rim cells are only partly covered; a grid-aligned copy would flatter grid methods).
Every candidate fills every problem through its own ``fill_surface`` (the code that fills the real hole) on a copy of
the height field without the held-out data; its error on a problem is the RMSE of its residuals at the held-out
raw points, averaged per cell (that shrinks the sampling noise).  The candidate with the lowest geometric mean of
these errors over the problems, the band weighing twice the copies together (``BAND_WEIGHT``), fills the real hole
(each problem counts as a factor: a quadratic mean let the one problem where every candidate errs most decide, a
copy over a depth edge of a disparity map, say, and chose a smooth fill 3.3-3.8x worse than the edge-following one
the other problems preferred); if it raises there, the next best
does (status ``fallback``, the failure in ``reason``).  Candidates run cheapest first, and one stops once it is
behind the best finished candidate, on the problems both ran, by more than ``CV_STOP_FACTOR`` for every problem it
has still to run; a candidate that refines another's method (``_REFINES``: rbf_volume_auto rbf's, powell_sabin
biharmonic's) does not run where that one's band error is more than ``CV_STOP_FACTOR`` x the best so far (issue 15;
``benchmarks/README.md``, "fill.auto's cost").  Holes of at most
``tiny_cells`` cells take ``fill.biharmonic`` without any cross-validation (every method agrees on them; the
choice costs more than it gains).

With ``blend`` (off by default: on the fidelity suite's real DEM and disparity holes the blends it chose did
worse than the single best candidate) the stage fills with a convex blend of the candidates instead when one cross-validates at
least 3 % better than the best single candidate and no worse on any problem: the weights minimise the blend's
held-out error (the residual of a convex blend is the blend of the residuals, so no extra fill is needed to find
them); a blend of C¹ patches that each match the ring is C¹ and matches it too.

The report carries the choice: ``params = {"method"`` (a stage name or ``"blend"``), ``"candidate"`` (the best, or
the heaviest in a blend), ``"weights", "method_params", "cv_rmse"`` (per candidate; None for one that failed or
stopped), ``"cv_stopped"`` (per stopped candidate: problems run, of how many, its geometric mean so far, the
candidate it fell behind and by what factor on those problems; for one not run, 0 problems, None, the best on the
band, the factor its base method was behind there and that method under ``"refines"``),
``"cv_rmse_blend", "problems", "reason"}`` and ``extra["auto_cv"]`` with the per-problem errors (None where not
run).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy import ndimage

from stages.base import Option
from stages.types import Hole
from stages.validate import OptionError, boolean, integer

from .biharmonic import FillBiharmonic
from .contract import FillStage, _reason, method_params, ring_width

__all__ = ["FillAuto", "CANDIDATES", "AUTO_CANDIDATES", "BlendSurface", "pseudo_hole", "cross_validation_problems",
           "score", "held_out_error", "usable_problem", "band_width"]

_EIGHT = np.ones((3, 3), dtype=bool)

#: candidate key -> (stage name, options)
CANDIDATES = {
    "biharmonic": ("fill.biharmonic", {}),
    "plateau": ("fill.plateau", {}),
    "rbf": ("fill.rbf_tension", {}),
    "kriging": ("fill.kriging", {}),
    "idw": ("fill.idw", {}),
    "rbf_volume_auto": ("fill.rbf_tension", {"volume": "auto"}),
    "powell_sabin": ("fill.powell_sabin", {}),
}
#: ``candidates = "auto"``: all but idw, which joined the fidelity suite's cross-validations without changing a
#: choice (stopped once behind on 22 of its 25 holes, beaten on the other 3) and is there for a list that names it
AUTO_CANDIDATES = tuple(k for k in CANDIDATES if k != "idw")


def _candidates(value, *, name):
    if value == "auto":
        return "auto"
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)) or not value:
        raise OptionError(f"option '{name}' must be \"auto\" or a non-empty list of {sorted(CANDIDATES)}, "
                          f"got {value!r}")
    out = []
    for item in value:
        if item not in CANDIDATES:
            raise OptionError(f"option '{name}': unknown candidate {item!r} (choose from {sorted(CANDIDATES)})")
        if item not in out:
            out.append(item)
    return out


def _registered(stage_name):
    from pipeline.registry import STAGES

    return STAGES.get(stage_name)


# --- pseudo-holes -----------------------------------------------------------------------------------------------

_CELL_INDEX: dict = {}


def _points_in_cells(field, flat_cells):
    """Indices of the scan points lying in the given flat cells (sorted index of point_cell, cached per field)."""
    key = id(field.point_cell)  # a masked copy of the field shares its point_cell
    entry = _CELL_INDEX.get(key)
    if entry is None or entry[0] is not field.point_cell:
        order = np.argsort(field.point_cell, kind="stable")
        _CELL_INDEX.clear()
        entry = (field.point_cell, order, field.point_cell[order])
        _CELL_INDEX[key] = entry
    _, order, sorted_cells = entry
    flat_cells = np.unique(np.asarray(flat_cells, dtype=np.int64))
    lo = np.searchsorted(sorted_cells, flat_cells, side="left")
    hi = np.searchsorted(sorted_cells, flat_cells, side="right")
    n = hi - lo
    if n.sum() == 0:
        return np.zeros(0, dtype=np.int64)
    idx = np.repeat(lo - np.cumsum(n) + n, n) + np.arange(n.sum())
    return np.sort(order[idx])


def pseudo_hole(field, tight, iy0, ix0, ring_width, hole_id=0):
    """A :class:`Hole` whose cells are ``tight`` (bool (bh, bw)) placed with its corner at grid cell (iy0, ix0).

    The cells may hold data (they are the held-out part); the ring is the known cells within ``ring_width``.
    Returns (hole, held-out flat cell ids).
    """
    ny, nx = field.shape
    bh, bw = tight.shape
    rows = slice(max(iy0 - ring_width, 0), min(iy0 + bh + ring_width, ny))
    cols = slice(max(ix0 - ring_width, 0), min(ix0 + bw + ring_width, nx))
    mask = np.zeros((rows.stop - rows.start, cols.stop - cols.start), dtype=bool)
    oy, ox = iy0 - rows.start, ix0 - cols.start
    mask[oy:oy + bh, ox:ox + bw] = tight
    known = field.known[rows, cols]
    ring = ndimage.binary_dilation(mask, structure=_EIGHT, iterations=ring_width) & known & ~mask
    rr, cc = np.nonzero(ring)
    ring_flat = (rr + rows.start) * nx + (cc + cols.start)
    hr, hc = np.nonzero(mask)
    held_flat = (hr + rows.start) * nx + (hc + cols.start)
    h = field.cell_size
    xy = field.cell_centers(hr + rows.start, hc + cols.start)
    hole = Hole(id=hole_id, window=(rows, cols), mask=mask, ring_mask=ring, cells=int(mask.sum()),
                area=float(mask.sum() * h * h), centroid=xy.mean(axis=0),
                bbox=np.array([xy[:, 0].min() - h / 2, xy[:, 0].max() + h / 2,
                               xy[:, 1].min() - h / 2, xy[:, 1].max() + h / 2]),
                ring_indices=_points_in_cells(field, ring_flat))
    return hole, held_flat


def _without(field, flat_cells):
    """The height field with the held-out cells emptied (a candidate must not see the data it is tested on)."""
    height = np.array(field.height, dtype=float)
    count = np.array(field.count)
    height.ravel()[flat_cells] = np.nan
    count.ravel()[flat_cells] = 0
    covered = None
    if field.covered is not None:
        covered = np.array(field.covered)
        covered.ravel()[flat_cells] = False
    return replace(field, height=height, count=count, covered=covered)


def _placements(field, tight, ring_width, hole, folds):
    """Up to ``folds`` corners (iy0, ix0) where ``tight`` and its ring lie on fully occupied cells, nearest the hole
    first and not overlapping each other."""
    occupied = field.count > 0
    ny, nx = occupied.shape
    # the copy, its ring and as much again all on occupied cells (a copy against the footprint's border would
    # test the fill of a border hole, not of this one)
    m = 2 * ring_width
    foot = ndimage.binary_dilation(np.pad(tight, m), structure=_EIGHT, iterations=m)
    fh, fw = foot.shape
    if fh >= ny or fw >= nx:
        return []
    # number of empty cells under the footprint at each placement (valid part of the correlation)
    bad = _valid_correlation((~occupied).astype(float), foot.astype(float))
    ok = np.argwhere(bad < 0.5)  # (k, 2): footprint corner
    if len(ok) == 0:
        return []
    rows, cols = hole.window
    hr, hc = np.nonzero(hole.mask)
    here = np.array([hr.min() + rows.start - m, hc.min() + cols.start - m], dtype=float)
    dist = np.hypot(*(ok - here).T)
    chosen = []
    sep = 0.75 * max(fh, fw)
    for k in np.argsort(dist, kind="stable"):
        p = ok[k]
        if all(np.hypot(*(p - q)) >= sep for q in chosen):
            chosen.append(p)
            if len(chosen) == folds:
                break
    return [(int(p[0]) + m, int(p[1]) + m) for p in chosen]


def _valid_correlation(image, kernel):
    """``scipy.signal.fftconvolve(image, kernel[::-1, ::-1], mode="valid")`` through scipy.fft (importing
    scipy.signal costs 0.3-0.8 s: it imports scipy.stats)."""
    import scipy.fft as sfft

    (ah, aw), (kh, kw) = image.shape, kernel.shape
    shape = [sfft.next_fast_len(ah + kh - 1, real=True), sfft.next_fast_len(aw + kw - 1, real=True)]
    full = sfft.irfft2(sfft.rfft2(image, shape) * sfft.rfft2(kernel[::-1, ::-1], shape), shape)
    return full[kh - 1:ah, kw - 1:aw]


def _faithful_copy(scan, field, hole, tight, iy0, ix0, rw, tree):
    """A copy of the hole at corner (iy0, ix0) that empties what the real hole empties: every point of the copied
    cells, and in the cells around them the points that fall, translated back, where the real hole's ring has no
    point nearby (the real rim cells are only partly covered; a grid-aligned copy would flatter grid methods).
    Returns (pseudo Hole, held-out point indices, masked field) or None."""
    ny, nx = field.shape
    rows, cols = hole.window
    hr, hc = np.nonzero(hole.mask)
    shift = np.array([ix0 - (hc.min() + cols.start), iy0 - (hr.min() + rows.start)], dtype=float) * field.cell_size
    big = ndimage.binary_dilation(np.pad(tight, 1), structure=_EIGHT)
    rr, cc = np.nonzero(big)
    rr, cc = rr + iy0 - 1, cc + ix0 - 1
    inside = (rr >= 0) & (rr < ny) & (cc >= 0) & (cc < nx)
    flat = rr[inside] * nx + cc[inside]
    tr, tc = np.nonzero(tight)
    core = (tr + iy0) * nx + (tc + ix0)
    idx = _points_in_cells(field, flat)
    if len(idx) == 0:
        return None
    loc = field.frame.to_local(scan.points[idx])
    dist, _ = tree.query(loc[:, :2] - shift)
    held = np.isin(field.point_cell[idx], core) | (dist > 0.6 * field.spacing)
    return _held_out(field, hole, idx, loc, held, rw, np.zeros(0, dtype=np.int64))


def _held_out(field, hole, idx, loc, held, rw, extra_cells):
    """Pseudo-hole from held-out points: ``idx`` (points of the cells concerned), ``loc`` their local coordinates,
    ``held`` which of them are held out; cells left empty (plus ``extra_cells``, already empty) form the hole,
    partly emptied cells keep the mean of their remaining points.  Returns (Hole, held-out indices, masked field)."""
    ny, nx = field.shape
    cell = field.point_cell[idx]
    uc, inv = np.unique(cell, return_inverse=True)
    n_all = np.bincount(inv)
    n_held = np.bincount(inv, weights=held.astype(float)).astype(np.int64)
    keep = ~held
    z_keep = np.bincount(inv, weights=np.where(keep, loc[:, 2], 0.0))
    height = np.array(field.height, dtype=float)
    count = np.array(field.count)
    full = n_held == n_all
    part = (n_held > 0) & ~full
    height.ravel()[uc[full]] = np.nan
    count.ravel()[uc[full]] = 0
    height.ravel()[uc[part]] = z_keep[part] / (n_all - n_held)[part]
    count.ravel()[uc[part]] = (n_all - n_held)[part]
    covered = None
    if field.covered is not None:
        covered = np.array(field.covered)
        covered.ravel()[uc[full]] = False
    masked = replace(field, height=height, count=count, covered=covered)
    fy, fx = np.divmod(np.union1d(uc[full], extra_cells), nx)
    if len(fy) == 0:
        return None
    y0, x0 = int(fy.min()), int(fx.min())
    t = np.zeros((fy.max() - y0 + 1, fx.max() - x0 + 1), dtype=bool)
    t[fy - y0, fx - x0] = True
    ph, _ = pseudo_hole(masked, t, y0, x0, rw, hole_id=hole.id)
    held_idx = idx[held]
    ph = replace(ph, ring_indices=np.setdiff1d(ph.ring_indices, held_idx))
    return ph, held_idx, masked


def _problems(scan, field, hole, folds):
    """Cross-validation problems: list of (pseudo Hole, held-out point indices, masked field, description)."""
    from scipy.spatial import cKDTree

    rw = ring_width(hole)
    hr, hc = np.nonzero(hole.mask)
    tight = hole.mask[hr.min():hr.max() + 1, hc.min():hc.max() + 1]
    out = []
    ring_xy = field.frame.to_local(scan.points[hole.ring_indices])[:, :2]
    tree = cKDTree(ring_xy) if len(ring_xy) else None
    for scale in (1.0, 0.7, 0.5, 0.35):
        t = tight if scale == 1.0 else ndimage.zoom(tight.astype(float), scale, order=0) > 0.5
        if t.sum() < 4:
            break
        for iy0, ix0 in _placements(field, t, rw, hole, folds):
            got = None
            if scale == 1.0 and tree is not None:
                got = _faithful_copy(scan, field, hole, t, iy0, ix0, rw, tree)
            if got is None:
                ph, held = pseudo_hole(field, t, iy0, ix0, rw, hole_id=hole.id)
                got = (ph, _points_in_cells(field, held), _without(field, held))
            out.append(got + (f"copy x{scale:g} at cell ({iy0}, {ix0})",))
        if out:
            break
    # band problem (always): the real hole grown by a band of b cells of its ring, held out point by point (the
    # band's far edge cuts cells as the real rim does); it tests each method on this hole's own surroundings
    band = _band(scan, field, hole, rw)
    if band is not None:
        out.append(band + (BAND_LABEL,))
    return out


BAND_LABEL = "band of the ring"


def cross_validation_problems(scan, field, hole, *, folds=2):
    """fill.auto's problems for a hole: a list of (pseudo Hole, held-out point indices, masked field, description),
    the copies of the hole first, the band of its ring last (see the module's docstring); one with no held-out
    point or fewer than 3 ring points is not used (its error None)."""
    return _problems(scan, field, hole, folds)


def usable_problem(problem) -> bool:
    """Whether fill.auto can score a problem (an entry of :func:`cross_validation_problems`): it holds out a point
    and leaves its pseudo-hole at least 3 ring points."""
    ph, idx = problem[0], problem[1]
    return bool(len(idx)) and len(ph.ring_indices) >= 3


def band_width(radius) -> int:
    """The band problem's width (cells, or rings of a mesh's vertices) for a hole of equivalent ``radius`` in the
    same units: a quarter of it, 1 to 6 (its inner part lies as far from the remaining ring as a large hole's
    interior does)."""
    return int(np.clip(round(0.25 * radius), 1, 6))


def score(errors, problems):
    """A candidate's score: the weighted geometric mean of its ``errors`` (one per problem, None where not run) over
    the ``problems``, the band weighing ``BAND_WEIGHT`` x the copies; inf if it failed on one."""
    return _scores({"": errors}, _problem_weights(problems))[""]


def held_out_error(field, idx, residuals):
    """A fill's error on held-out points ``idx`` (indices into the scan, ``field``'s ``point_cell``) with
    ``residuals`` (K,), fill minus data: the RMS over the held-out cells of the residuals averaged per cell (the
    sampling noise shrinks, the fill's error does not). Returns (error, per-cell mean residuals)."""
    _, cell, n_cell = np.unique(field.point_cell[idx], return_inverse=True, return_counts=True)
    e = np.bincount(cell, weights=residuals) / n_cell
    return float(np.sqrt(np.mean(e * e))), e


def _band(scan, field, hole, rw):
    from scipy.spatial import cKDTree

    b = band_width(np.sqrt(hole.cells / np.pi))
    rows, cols = hole.window
    ny, nx = field.shape
    grown = ndimage.binary_dilation(np.pad(hole.mask, b + 1), structure=_EIGHT, iterations=b + 1)
    rr, cc = np.nonzero(grown)
    rr, cc = rr + rows.start - b - 1, cc + cols.start - b - 1
    inside = (rr >= 0) & (rr < ny) & (cc >= 0) & (cc < nx)
    idx = _points_in_cells(field, rr[inside] * nx + cc[inside])
    if len(idx) == 0:
        return None
    loc = field.frame.to_local(scan.points[idx])
    hr, hc = np.nonzero(hole.mask)
    centres = field.cell_centers(hr + rows.start, hc + cols.start)
    d, _ = cKDTree(centres).query(loc[:, :2])
    held = d < (b + 0.5) * field.cell_size
    if not held.any():
        return None
    return _held_out(field, hole, idx, loc, held, rw, (hr + rows.start) * nx + (hc + cols.start))


#: the order candidates are cross-validated in: cheapest first (seconds a problem on the fidelity holes: biharmonic
#: 0.01, plateau 0.05-0.4, rbf 0.1-0.4, kriging 0.1-0.6, rbf_volume_auto 0.05-0.3, powell_sabin 0.05-2.5), so the
#: cheap ones set the bound early
_CV_COST = {"biharmonic": 0, "idw": 0.5, "plateau": 1, "rbf": 2, "kriging": 3, "rbf_volume_auto": 4,
            "powell_sabin": 5}

#: a candidate stops once it is behind the best finished one, on the problems both have run, by more than this factor
#: for each problem it has still to run (geometric means): to win it would have to beat that candidate by more than
#: this factor on every remaining problem. Simulated on full cross-validations (every candidate on every problem,
#: each fill's CPU seconds) of the 79 holes of the sample scans and the fidelity suite: factors 1.25 to 4 keep every
#: choice, 1.1 changes one (a disparity hole to a fill whose score is 26 % worse); the fills' seconds plus the chosen
#: one's fill: 80.4 s at 4, 69.7 s at 1.5, 67.2 s at 1.25 (benchmarks/README.md, "fill.auto's cost")
CV_STOP_FACTOR = 1.25

#: a candidate that is another's method with something added runs only where that one, on the band (which every
#: candidate runs first), is within ``CV_STOP_FACTOR`` of the best band error so far: rbf_volume_auto is rbf with a
#: volume prior, powell_sabin a bending-energy fill as biharmonic is. Simulated as above: every choice kept (gates of
#: 1.1 to 2 alike), the 79 holes' fills 67.2 -> 55.5 s, within issue 15's budget 40 -> 54 of 79
_REFINES = {"rbf_volume_auto": "rbf", "powell_sabin": "biharmonic"}
_TINY = 1e-300  # an exact refit (error 0) as a finite log

#: the band problem's weight in a score, per copy of the hole: the band is the hole's own surroundings, where a
#: copy elsewhere may not see what matters (a bump at the rim that an RBF rings on: tests/stages/fill/test_auto.py
#: needs more than 1.5); on the fidelity suite's 25 holes, 1 to 3 give the same median ratio to the best peer
#: (0.44) and worst (1.74), the band alone 0.48 (benchmarks/README.md, "fill.auto's cost")
BAND_WEIGHT = 2.0


def _problem_weights(problems):
    """Per problem its weight in a score: 1 a copy, ``BAND_WEIGHT`` x the copies (at least 1) the band."""
    copies = sum(1 for p in problems if p[-1] != BAND_LABEL)
    return [BAND_WEIGHT * max(copies, 1) if p[-1] == BAND_LABEL else 1.0 for p in problems]


def _scores(errors, weights):
    """Per candidate: the weighted geometric mean of its errors over the problems (``weights``, per problem); inf
    if it failed on one. Each problem counts as a factor: in a quadratic mean, the one problem where every candidate
    errs most, a copy over a depth edge of a disparity map say, decides alone."""
    out = {}
    for key, errs in errors.items():
        run = [(e, w) for e, w in zip(errs, weights) if e is not None]
        vals = np.array([e for e, _ in run], dtype=float)
        w = np.array([w for _, w in run], dtype=float)
        ok = len(vals) and np.all(np.isfinite(vals))
        out[key] = float(np.exp(w @ np.log(np.maximum(vals, _TINY)) / w.sum())) if ok else float("inf")
    return out


class FillAuto(FillStage):
    name = "fill.auto"
    help = ("Per hole, the method that best re-fills held-out known data next to it (cross-validation on copies of "
            "the hole's shape); candidates' errors in the report.")
    options = (
        Option("candidates", "auto", "auto (biharmonic, plateau, rbf, kriging, rbf_volume_auto, powell_sabin when "
               "registered) or a list of those and idw", _candidates),
        Option("folds", 2, "pseudo-holes per hole (copies of its shape where the scan is known)",
               lambda v, *, name: integer(v, name=name, min=1, max=6)),
        Option("blend", False, "fill with the convex blend of candidates that cross-validates best, when it beats "
               "the best single candidate by 3 % or more and loses on no problem",
               lambda v, *, name: boolean(v, name=name)),
        Option("tiny_cells", 12, "holes of at most this many cells take fill.biharmonic without cross-validation",
               lambda v, *, name: integer(v, name=name, min=0)),
    )

    def _stages(self):
        keys = list(AUTO_CANDIDATES) if self["candidates"] == "auto" else list(self["candidates"])
        out = {}
        for key in keys:
            stage_name, opts = CANDIDATES[key]
            cls = _registered(stage_name)
            if cls is not None:
                out[key] = cls(**opts)
        if not out:
            out["biharmonic"] = FillBiharmonic()
        return out

    def fill(self, scan, field, hole):
        stages = self._stages()
        if hole.cells <= self["tiny_cells"] or len(stages) == 1:
            key = "biharmonic" if "biharmonic" in stages else next(iter(stages))
            patch = stages[key].fill(scan, field, hole)
            reason = "tiny hole" if hole.cells <= self["tiny_cells"] else "one candidate"
            return self._wrap(field, hole, patch, key, {}, [], reason, {})
        problems = _problems(scan, field, hole, self["folds"])
        errors, resid, scores, stopped = self._cross_validate(scan, field, stages, problems)
        weights = _blend_weights(resid, scores) if self["blend"] else {}
        # best first; a stopped candidate after every finished one, the least far behind first
        order = sorted(stages, key=lambda k: (scores[k], stopped.get(k, {}).get("behind_by", 0.0),
                                              list(stages).index(k)))
        failures = []  # what failed on the real hole before the fill that stands: the report says so
        if len(weights) > 2:  # two candidates or more, plus "_cv"
            parts = {k: v for k, v in weights.items() if k != "_cv"}
            try:
                patches = {k: stages[k].fill(scan, field, hole) for k in parts}
                surface = BlendSurface([patches[k].surface for k in parts], list(parts.values()))
                patch = self.make_patch(field, hole, surface)
                return self._wrap(field, hole, patch, max(parts, key=parts.get), scores, problems,
                                  "cross-validation", errors, weights=weights, stopped=stopped)
            except Exception as err:  # a blended candidate failed on the real hole: the best single one
                failures.append(f"blend of {', '.join(parts)} failed: {_reason(err)}")
        last = None
        for key in order:
            try:
                patch = stages[key].fill(scan, field, hole)
            except Exception as err:  # next best
                failures.append(f"{CANDIDATES[key][0]} (candidate {key}) failed: {_reason(err)}")
                last = err
                continue
            out = self._wrap(field, hole, patch, key, scores, problems, "cross-validation", errors,
                             stopped=stopped)
            if failures:
                note = f"; {out.reason}" if out.reason else ""
                out = replace(out, status="fallback",
                              reason="; ".join(failures) + f"; filled by candidate {key}, the next best{note}")
            return out
        raise last

    def _cross_validate(self, scan, field, stages, problems, *, stop=True):
        """Each candidate's error on each usable problem, the cheapest candidates first (the first on the problems
        with the fewest held-out cells first, the others where the best so far errs most).  A candidate stops once
        its errors so far are, in product, more than ``CV_STOP_FACTOR`` per problem left behind those of the best
        finished candidate on the same problems: to win it would have to beat that one by more than the factor on
        every remaining problem (``stop=False`` runs them all, and so does ``blend``, which needs every residual).

        Returns (errors, resid, scores, stopped): per candidate its error and residuals per problem (None where
        unusable or not run), its score (:func:`_scores`; inf if it failed on a problem or stopped) and, for the
        stopped ones, ``{"problems": run, "of": usable, "cv_rmse_so_far": geometric mean of its errors so far,
        "best": the finished candidate it fell behind, "behind_by": by what factor on those problems}``.
        """
        n = len(problems)
        errors = {key: [None] * n for key in stages}
        resid = {key: [None] * n for key in stages}  # per problem: residuals per held-out cell
        usable = [j for j, p in enumerate(problems) if usable_problem(p)]
        usable.sort(key=lambda j: problems[j][0].cells)  # cheap fills first, and the first chances to stop
        held = {}

        def measure(stage, j):
            ph, idx, masked, _ = problems[j]
            if j not in held:
                held[j] = field.frame.to_local(scan.points[idx])
            pts = held[j]
            try:
                surface = stage.fill_surface(scan, masked, ph)
                r, e = held_out_error(field, idx, surface(pts[:, :2]) - pts[:, 2])
            except Exception:  # a candidate that fails on a problem loses it
                return float("inf"), None
            return (r, e) if np.isfinite(r) else (float("inf"), None)

        stopped = {}
        weights = _problem_weights(problems)
        self._run_candidates(stages, usable, weights, problems, measure, errors, resid, stopped, stop)
        scores = _scores(errors, weights)
        for key in stopped:
            scores[key] = float("inf")
        return errors, resid, scores, stopped

    def _run_candidates(self, stages, usable, weights, problems, measure, errors, resid, stopped, stop):
        """The loop of :meth:`_cross_validate`: fills ``errors``, ``resid`` and ``stopped`` in place."""
        bound, best = float("inf"), None  # the lowest whole sum of log errors of a finished candidate
        band = next((j for j in usable if problems[j][-1] == BAND_LABEL), None)
        for key in sorted(stages, key=lambda k: _CV_COST.get(k, len(_CV_COST))):
            stage, total, behind = stages[key], 0.0, 0.0
            base = _REFINES.get(key)
            ran_band = {} if base is None or not stop or self["blend"] or band is None or best is None else \
                {k: errors[k][band] for k in stages if errors[k][band] is not None}
            if base in ran_band:  # its base has run the band: gated on it
                lead = min(ran_band, key=ran_band.get)
                if ran_band[base] > CV_STOP_FACTOR * max(ran_band[lead], _TINY):
                    stopped[key] = {"problems": 0, "of": len(usable), "cv_rmse_so_far": None, "best": lead,
                                    "behind_by": float(ran_band[base] / max(ran_band[lead], _TINY)),
                                    "refines": base}
                    continue
            # the band first (most of the score: a rival far behind there stops before its copies; simulated on the
            # 25 fidelity holes' full cross-validations at a stop factor of 2, 295 of 438 fills against 361 copies
            # first, the same choices), then where the best so far errs most for the cost (cells squared: a
            # Powell-Sabin fill's cost grows faster than its cells)
            order = usable if best is None else sorted(
                usable, key=lambda j: (-weights[j], -errors[best][j] ** 2 / max(problems[j][0].cells, 1) ** 2))
            left = sum(weights[j] for j in usable)  # weight of the problems still to run
            done = 0.0
            for ran, j in enumerate(order, start=1):
                r, e = measure(stage, j)
                errors[key][j], resid[key][j] = r, e
                if not np.isfinite(r):
                    break
                w = weights[j]
                total += w * np.log(max(r, _TINY))
                done += w
                left -= w
                if best is None:
                    continue
                behind += w * (np.log(max(r, _TINY)) - np.log(max(errors[best][j], _TINY)))
                if stop and not self["blend"] and ran < len(usable) and \
                        behind > left * np.log(CV_STOP_FACTOR) + 1e-12:
                    stopped[key] = {"problems": ran, "of": len(usable), "cv_rmse_so_far": float(np.exp(total / done)),
                                    "best": best, "behind_by": float(np.exp(behind / done))}
                    break
            else:
                if total < bound:
                    bound, best = total, key

    def _wrap(self, field, hole, patch, key, scores, problems, reason, errors, weights=None, stopped=None):
        blend = weights is not None and len(weights) > 1
        params = {"method": "blend" if blend else CANDIDATES[key][0], "candidate": key,
                  "weights": {k: round(float(w), 4) for k, w in (weights or {key: 1.0}).items() if k != "_cv"},
                  "method_params": {} if blend else method_params(patch.params),
                  "cv_rmse": {k: (None if not np.isfinite(v) else v) for k, v in scores.items()},
                  "problems": [p[-1] for p in problems], "reason": reason}
        if stopped:  # candidates whose cross-validation stopped once they could not win (cv_rmse None)
            params["cv_stopped"] = stopped
        if blend:
            params["cv_rmse_blend"] = weights.get("_cv", None)
        return self.make_patch(field, hole, patch.surface, mask=patch.mask, params=params, target=patch.target,
                               achieved=patch.achieved, extra={**patch.extra, "auto_cv": errors},
                               reason=patch.reason)  # the candidate's own note


class BlendSurface:
    """A convex combination of patch surfaces (C¹ if each is): ``surface(xy)`` and ``surface.gradient(xy)``."""

    def __init__(self, surfaces, weights):
        self.surfaces = list(surfaces)
        self.weights = np.asarray(weights, dtype=float)

    def __call__(self, xy):
        return sum(w * s(xy) for w, s in zip(self.weights, self.surfaces))

    def gradient(self, xy):
        return sum(w * s.gradient(xy) for w, s in zip(self.weights, self.surfaces))


def _blend_weights(resid, scores, *, min_weight=0.1):
    """Convex weights minimising the blend's mean over the problems of its mean squared residual (the residual of
    a convex blend is the blend of the residuals).  Candidates that failed anywhere are left out; weights below
    ``min_weight`` are dropped and the rest renormalised.  Returns {} when no blend beats the best single
    candidate by at least 3 % overall and on every problem."""
    from scipy.optimize import minimize

    keys = [k for k in resid if np.isfinite(scores[k]) and all(r is not None for r in resid[k])]
    if len(keys) < 2:
        return {}
    n_prob = len(resid[keys[0]])
    G = np.zeros((len(keys), len(keys)))
    for j in range(n_prob):
        E = np.stack([resid[k][j] for k in keys])  # (K, cells)
        G += E @ E.T / E.shape[1]
    G /= max(n_prob, 1)
    K = len(keys)
    res = minimize(lambda w: w @ G @ w, np.full(K, 1.0 / K), jac=lambda w: 2 * G @ w, method="SLSQP",
                   bounds=[(0, 1)] * K, constraints=[{"type": "eq", "fun": lambda w: w.sum() - 1}])
    w = np.clip(res.x, 0, None)
    w[w < min_weight] = 0
    if w.sum() <= 0:
        return {}
    w /= w.sum()
    blended = float(np.sqrt(w @ G @ w))
    best = float(np.sqrt(np.min(np.diag(G))))
    if (w > 0).sum() < 2 or not blended < 0.97 * best:
        return {}
    # and it must not lose to the best single candidate on any problem (an average gain from one problem that
    # the blend fits well is not enough: the problems must agree)
    kb = int(np.argmin(np.diag(G)))
    for j in range(n_prob):
        E = np.stack([resid[k][j] for k in keys])
        if np.mean((w @ E) ** 2) > np.mean(E[kb] ** 2):
            return {}
    out = {k: float(v) for k, v in zip(keys, w) if v > 0}
    out["_cv"] = blended
    return out
