"""The fill contract shared by every ``fill.*`` stage.

A fill stage maps (scan, height field, one hole) to a :class:`~stages.types.Patch`. Holes are independent.
:meth:`FillStage.run` times the method, checks its result (finite, within a sane height range) and, when the
method fails, falls back to the biharmonic fill (:mod:`stages.fill.biharmonic`) with status ``fallback`` and the
reason, so one bad hole never sinks a scan.
"""

from __future__ import annotations

import contextlib
import time

import numpy as np

from stages.base import Option, Stage
from stages.types import HeightField, Hole, Patch, Scan
from stages.validate import auto_or, integer

from .regions import CellRegion

__all__ = ["FillStage", "one_blas_thread", "ClippedSurface", "hole_region", "ring_points", "ring_width", "rim_plane",
           "sane_height_range", "patch_measures", "method_params", "WORKERS"]

#: every fill stage's option: how many holes of a scan are filled at once (``pipeline/fill_pool.py``)
WORKERS = Option("workers", "auto", "processes filling a scan's holes at once: auto (one per core; 1 inside a "
                 "scanmend batch worker, which already runs a scan per core) or a number (1: one hole after "
                 "another); the result is the same", auto_or(lambda v, *, name: integer(v, name=name, min=1)))


def method_params(params: dict) -> dict:
    """A patch's parameters without ``workers`` (how many holes were filled at once is no parameter of the fill;
    the report's config has it)."""
    return {k: v for k, v in params.items() if k != WORKERS.name}


def hole_region(field: HeightField, hole: Hole, mask=None) -> CellRegion:
    """The hole (or ``mask`` of its window) as a CellRegion in the local frame."""
    return CellRegion(hole.mask if mask is None else mask, origin=hole.window_origin(field),
                      cell_size=field.cell_size)


def ring_points(scan: Scan, field: HeightField, hole: Hole) -> np.ndarray:
    """Raw scan points of the hole's ring in the local frame, shape (K, 3)."""
    return field.frame.to_local(scan.points[hole.ring_indices])


def ring_width(hole: Hole) -> int:
    """The ring width the detect stage used for this hole: the chessboard distance of its farthest ring cell (3
    without ring cells)."""
    from scipy import ndimage

    if not hole.ring_mask.any():
        return 3
    d = ndimage.distance_transform_cdt(~hole.mask, metric="chessboard")
    return int(max(1, d[hole.ring_mask].max()))


def rim_plane(ring):
    """Least-squares plane ``z = a + b x + c y`` through ring points (K, 3); returns (a, b, c). The reference
    of a hole's volume: the volume of a patch is that between it and this plane, whatever the frame."""
    A = np.c_[np.ones(len(ring)), ring[:, 0], ring[:, 1]]
    coef, *_ = np.linalg.lstsq(A, ring[:, 2], rcond=None)
    return coef


def sane_height_range(ring, hole: Hole):
    """A bound no plausible patch leaves: the ring's height range widened by twice that range plus the hole's
    diameter times the ring's steep-end slope (a dome or pit may rise past the ring, not by more than that)."""
    z = ring[:, 2]
    lo, hi = float(z.min()), float(z.max())
    span = hi - lo
    plane = rim_plane(ring)
    slope = float(np.hypot(plane[1], plane[2]))
    diameter = float(np.hypot(hole.bbox[1] - hole.bbox[0], hole.bbox[3] - hole.bbox[2]))
    margin = 2.0 * span + diameter * max(slope, 1.0)
    return lo - margin, hi + margin


def patch_measures(surface, region: CellRegion, plane):
    """Volume between the patch and the rim plane, and area of its graph, over the region (Gauss rule per cell).

    Returns
    -------
    dict with ``volume`` (units³) and ``area`` (units²).
    """
    pts, w = region.quadrature()
    z = surface(pts) - (plane[0] + plane[1] * pts[:, 0] + plane[2] * pts[:, 1])
    g = surface.gradient(pts)
    return {"volume": float(w @ z), "area": float(w @ np.sqrt(1.0 + np.einsum("ij,ij->i", g, g)))}


@contextlib.contextmanager
def one_blas_thread():
    """Every OpenBLAS (numpy's, scipy's) on one thread within the block, then as before: what
    :meth:`FillStage.run` fills on, and what work that re-runs fills outside it must run on too (the same bits
    wherever it runs)."""
    from .rbf_tension.kernel import _blas_set_local_threads

    prev = _blas_set_local_threads(1)
    try:
        yield
    finally:
        if prev is not None:
            _blas_set_local_threads(prev)


class FillStage(Stage):
    """Base of every ``fill.*`` stage. Subclasses implement :meth:`fill`; each gets the ``workers`` option
    (:data:`WORKERS`) after its own."""

    kind = "fill"
    options = (WORKERS,)

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if all(o.name != WORKERS.name for o in cls.options):
            cls.options = tuple(cls.options) + (WORKERS,)

    def fill(self, scan: Scan, field: HeightField, hole: Hole) -> Patch:  # pragma: no cover - abstract
        raise NotImplementedError

    def fill_surface(self, scan: Scan, field: HeightField, hole: Hole):
        """The surface :meth:`fill` gives, alone: what fill.auto's held-out problems read. A stage whose patch
        carries figures that cost time of their own (fill.powell_sabin's graph area) leaves them out here."""
        return self.fill(scan, field, hole).surface

    def run(self, scan: Scan, field: HeightField, hole: Hole) -> Patch:
        """:meth:`fill`, checked, timed, with the fallback, on one BLAS thread: a hole's systems are small and
        OpenBLAS's threads spin (every candidate on the sample scans' 12 cross-validated holes, shared 2-core
        machine at load 4-5: 56 s against 98 s on two threads), holes filled at once keep to a core each
        (``pipeline/fill_pool.py``), and a fill gives the same bits wherever it runs (Dask starts the workers of
        ``scanmend batch`` with ``OPENBLAS_NUM_THREADS=1``)."""
        with one_blas_thread():
            return self._run(scan, field, hole)

    def _run(self, scan: Scan, field: HeightField, hole: Hole) -> Patch:
        from .biharmonic import FillBiharmonic  # the fallback, itself a FillStage

        t0 = time.perf_counter()
        ring = ring_points(scan, field, hole)
        try:
            patch = self.fill(scan, field, hole)
            try:
                self._check(patch, ring, hole)
            except RuntimeError as err:
                # the last resort leaves the sane range: clip it to the bound (and say so) rather than fail
                if not (isinstance(self, FillBiharmonic) and getattr(err, "sane_range", None)):
                    raise
                patch = _clipped(patch, *err.sane_range)
        except Exception as err:  # any failure of this hole's method: fall back, never sink the scan
            if isinstance(self, FillBiharmonic):
                return Patch(hole_id=hole.id, method=self.name, params=method_params(self.values), surface=None,
                             mask=np.zeros_like(hole.mask), heights=np.zeros(0), status="failed",
                             reason=_reason(err), seconds=time.perf_counter() - t0)
            fallback = FillBiharmonic().run(scan, field, hole)
            status = "fallback" if fallback.status == "filled" else "failed"
            return Patch(hole_id=hole.id, method=fallback.method, params=fallback.params, surface=fallback.surface,
                         mask=fallback.mask, heights=fallback.heights, target=fallback.target,
                         achieved=fallback.achieved, status=status,
                         reason=f"{self.name} failed: {_reason(err)}"
                                + (f"; {fallback.reason}" if fallback.reason else ""),
                         seconds=time.perf_counter() - t0,
                         extra={"failed_method": self.name})
        return Patch(hole_id=patch.hole_id, method=patch.method, params=method_params(patch.params),
                     surface=patch.surface, mask=patch.mask, heights=patch.heights, target=patch.target,
                     achieved={**patch_measures(patch.surface, hole_region(field, hole), rim_plane(ring)),
                               **patch.achieved},
                     status=patch.status, reason=patch.reason, seconds=time.perf_counter() - t0, extra=patch.extra)

    def _check(self, patch: Patch, ring, hole: Hole):
        if patch.heights.shape != (int(patch.mask.sum()),):
            raise RuntimeError(f"patch has {patch.heights.shape} heights for {int(patch.mask.sum())} cells")
        if not np.all(np.isfinite(patch.heights)):
            raise RuntimeError(f"{int((~np.isfinite(patch.heights)).sum())} non-finite heights")
        lo, hi = sane_height_range(ring, hole)
        zmin, zmax = float(patch.heights.min()), float(patch.heights.max())
        if zmin < lo or zmax > hi:
            err = RuntimeError(f"heights [{zmin:.6g}, {zmax:.6g}] leave the sane range [{lo:.6g}, {hi:.6g}]")
            err.sane_range = (lo, hi)
            raise err

    def make_patch(self, field: HeightField, hole: Hole, surface, *, mask=None, params=None, target=None,
                   achieved=None, extra=None, reason=None) -> Patch:
        """A Patch whose heights are ``surface`` at the centres of ``mask`` (default: the hole's cells); ``reason``
        is a note on a filled patch (e.g. a constraint not applied)."""
        mask = hole.mask if mask is None else mask
        centres = hole_region(field, hole, mask).cell_centers
        return Patch(hole_id=hole.id, method=self.name, params=dict(self.values) if params is None else params,
                     surface=surface, mask=mask, heights=np.asarray(surface(centres), dtype=float),
                     target=target or {}, achieved=achieved or {}, reason=reason, extra=extra or {})


class ClippedSurface:
    """``surface`` clipped to ``[lo, hi]`` (gradient 0 where clipped): the bound of :func:`sane_height_range`."""

    def __init__(self, surface, lo, hi):
        self.surface, self.lo, self.hi = surface, float(lo), float(hi)

    def __call__(self, xy):
        return np.clip(self.surface(xy), self.lo, self.hi)

    def gradient(self, xy):
        z = self.surface(xy)
        g = np.array(self.surface.gradient(xy), dtype=float)
        g[(z < self.lo) | (z > self.hi)] = 0.0
        return g


def _clipped(patch: Patch, lo, hi) -> Patch:
    """``patch`` with its heights and surface clipped to ``[lo, hi]``, the clip reported in ``reason``."""
    z = patch.heights
    n = int(((z < lo) | (z > hi)).sum())
    note = (f"heights [{float(z.min()):.6g}, {float(z.max()):.6g}] clipped to the sane range [{lo:.6g}, {hi:.6g}] "
            f"({n} of {len(z)} cells)")
    return Patch(hole_id=patch.hole_id, method=patch.method, params=patch.params,
                 surface=ClippedSurface(patch.surface, lo, hi), mask=patch.mask, heights=np.clip(z, lo, hi),
                 target=patch.target, achieved=patch.achieved, status=patch.status,
                 reason=f"{patch.reason}; {note}" if patch.reason else note, seconds=patch.seconds,
                 extra={**patch.extra, "clipped_cells": n, "sane_range": [lo, hi]})


def _reason(err: Exception) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0]}" if text else type(err).__name__
