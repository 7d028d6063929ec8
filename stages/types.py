"""Data types that flow between stages. All frozen: a stage returns new objects, never edits its input."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Callable

import numpy as np

from stages.blocks import for_blocks

__all__ = ["Scan", "Frame", "HeightField", "Hole", "Patch", "PATCH_STATUSES"]


def _readonly(a):
    """Freeze an array so that a stage cannot change data it was handed."""
    if a is not None:
        a = np.asarray(a)
        a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Scan:
    """A scan as loaded, in the file's own coordinates.

    Attributes
    ----------
    points : ndarray, shape (N, 3), float64
        Absolute coordinates as the file gives them (for LAS: ``X * scale + offset``).
    colors : ndarray, shape (N, 3), float64 in [0, 1], or None
    normals : ndarray, shape (N, 3), float64, or None
    intensity : ndarray, shape (N,), float64, or None
    faces : ndarray, shape (F, 3), int64, or None
        Triangles, when the source was a mesh (vertices are ``points``).
    source : Path or None
        The file it came from.
    format : str
        Lower-case extension of the source (``"ply"``, ``"las"``...), or ``""``.
    synthetic : ndarray, shape (N,), uint8, or None
        1 for points added by scanmend's stitch, 0 for original points. None before stitching.
    las : dict or None
        What a LAS/LAZ writer needs to round-trip the file (header scales/offsets, point format, the original
        integer records), kept by the loader.
    warnings : tuple of str
        What the loader could not keep (e.g. an attribute a reader dropped), one line each; the report lists them.
    """

    points: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None
    intensity: np.ndarray | None = None
    faces: np.ndarray | None = None
    source: Path | None = None
    format: str = ""
    synthetic: np.ndarray | None = None
    las: dict | None = None
    warnings: tuple = ()

    def __post_init__(self):
        for name in ("points", "colors", "normals", "intensity", "faces", "synthetic"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def is_mesh(self) -> bool:
        return self.faces is not None and len(self.faces) > 0

    @cached_property
    def welded(self) -> np.ndarray:
        """:func:`~stages.project.local_frames.weld` of the points, (N,) int64, computed once per scan (its
        points cannot change): the object-scan path reads it four times a repair (0.4 s at 655 k vertices)."""
        from stages.project.local_frames import weld

        return _readonly(weld(self.points))

    @property
    def label(self) -> str:
        return str(self.source) if self.source is not None else "<scan>"


@dataclass(frozen=True, eq=False)
class Frame:
    """A rigid frame: ``local = (p - origin) @ rotation.T``; local z is height.

    Attributes
    ----------
    rotation : ndarray, shape (3, 3)
        Rows are the local x, y, z axes expressed in scan coordinates (orthonormal, right-handed).
    origin : ndarray, shape (3,)
        A point of the scan near its centre; working relative to it keeps full precision for georeferenced
        coordinates (1e6-1e7) that would lose digits in float32 libraries and in squared sums.
    """

    rotation: np.ndarray
    origin: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "rotation", _readonly(np.asarray(self.rotation, dtype=np.float64)))
        object.__setattr__(self, "origin", _readonly(np.asarray(self.origin, dtype=np.float64)))

    # rows per block: the block's column temporaries stay in the cache whatever the scan's size
    _CHUNK = 1 << 16

    def to_local(self, p):
        """(K, 3) scan coordinates -> (K, 3) local coordinates."""
        p = np.asarray(p, dtype=np.float64)
        out = np.empty_like(p)
        r, o = self.rotation, self.origin

        def block(s, e):
            # column by column on contiguous temporaries: 2.7x faster than einsum on (K, 3) x (3, 3); each sum in
            # the order einsum took (terms 0 and 2 first), so the coordinates are those it gave, to the bit
            a, b, c = (np.subtract(p[s:e, j], o[j]) for j in range(3))
            t, u = np.empty_like(a), np.empty_like(a)
            for k in range(3):
                np.multiply(a, r[k, 0], out=t)
                t += np.multiply(c, r[k, 2], out=u)
                t += np.multiply(b, r[k, 1], out=u)
                out[s:e, k] = t

        for_blocks(len(p), self._CHUNK, block)
        return out

    def to_scan(self, q):
        """(K, 3) local coordinates -> (K, 3) scan coordinates."""
        q = np.asarray(q, dtype=np.float64)
        out = np.empty_like(q)
        r, o = self.rotation, self.origin

        def block(s, e):  # as to_local, each sum in einsum's order (terms 0, 1, 2)
            a, b, c = (np.ascontiguousarray(q[s:e, j]) for j in range(3))
            t, u = np.empty_like(a), np.empty_like(a)
            for k in range(3):
                np.multiply(a, r[0, k], out=t)
                t += np.multiply(b, r[1, k], out=u)
                t += np.multiply(c, r[2, k], out=u)
                t += o[k]
                out[s:e, k] = t

        for_blocks(len(q), self._CHUNK, block)
        return out

    @property
    def normal(self):
        """The height direction in scan coordinates, shape (3,)."""
        return self.rotation[2].copy()


@dataclass(frozen=True, eq=False)
class HeightField:
    """A scan projected to a regular grid in a local frame.

    Cell ``(iy, ix)`` covers local ``x in [x0 + ix*h, x0 + (ix+1)*h)``, ``y in [y0 + iy*h, y0 + (iy+1)*h)``.

    Attributes
    ----------
    frame : Frame
    grid_origin : ndarray, shape (2,)
        ``(x0, y0)``, the local xy of the lower-left corner of cell ``(0, 0)``.
    cell_size : float
        ``h``, in scan units.
    height : ndarray, shape (ny, nx), float64
        Aggregated local height per cell, NaN where the cell holds no point.
    count : ndarray, shape (ny, nx), int64
        Points per cell.
    point_cell : ndarray, shape (N,), int64
        Flat cell index (``iy * nx + ix``) of every scan point.
    aggregate : str
        How heights were aggregated (``mean``, ``median``, ``min``, ``max``).
    spacing : float
        Median nearest-neighbour distance of the points in the local xy plane (the scan's native spacing).
    covered : ndarray, shape (ny, nx), bool, or None
        For a mesh: cells whose area the mesh's faces reach (a mesh with vertices sparser than the grid still
        covers its cells; only its real holes stay empty). None for a point cloud.
    folded_fraction : float
        Fraction of occupied cells whose points spread over more than one surface (height spread far above the
        local noise): a measure of how far the scan is from 2.5D over this frame.
    gridded : bool
        The scan is a raster's nodes and the grid is its own: one node a cell, at the cell's centre (new points
        go on the missing nodes).
    local_xy : ndarray, shape (N, 2), float64, or None
        The scan's points in the frame's local xy (``frame.to_local(points)[:, :2]``), kept by the projection
        that binned them so that detection does not change their frame again; None when not kept.
    sheet : bool
        The field is one sheet of surface: an object scan's neighbourhood of a hole, taken along the surface
        (``pipeline/objects.py``) and a height field over its frame, so it has no depth edges (a step between
        cells is the surface's own curvature, not an occlusion).
    """

    frame: Frame
    grid_origin: np.ndarray
    cell_size: float
    height: np.ndarray
    count: np.ndarray
    point_cell: np.ndarray
    aggregate: str = "mean"
    folded_fraction: float = 0.0
    spacing: float = 0.0
    covered: np.ndarray | None = None
    gridded: bool = False
    local_xy: np.ndarray | None = None
    sheet: bool = False

    def __post_init__(self):
        for name in ("grid_origin", "height", "count", "point_cell", "covered", "local_xy"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.height.shape)

    def points_xy(self, points) -> np.ndarray:
        """``points`` (N, 3) in the frame's local xy, (N, 2): the projection's kept ``local_xy`` when it is of as
        many points (the same numbers), else the frame changed here."""
        if self.local_xy is not None and len(self.local_xy) == len(points):
            return self.local_xy
        return self.frame.to_local(points)[:, :2]

    @property
    def known(self) -> np.ndarray:
        """(ny, nx) bool, cells holding at least one point (or, for a mesh, reached by its faces)."""
        return self.count > 0 if self.covered is None else (self.count > 0) | self.covered

    def cell_centers(self, iy, ix):
        """Local xy of cell centres, shape (K, 2)."""
        iy = np.asarray(iy)
        ix = np.asarray(ix)
        h = self.cell_size
        return np.stack([self.grid_origin[0] + (ix + 0.5) * h, self.grid_origin[1] + (iy + 0.5) * h], axis=-1)


@dataclass(frozen=True, eq=False)
class Hole:
    """One hole: a connected empty region inside the footprint of a height field.

    Attributes
    ----------
    id : int
        1-based label.
    window : tuple of two slices
        ``(rows, cols)`` of the height field: the hole's bounding box grown by the ring width (clipped).
    mask : ndarray, shape (h, w), bool
        Hole cells within the window.
    ring_mask : ndarray, shape (h, w), bool
        Known cells within ``ring_width`` cells of the hole.
    cells : int
        Number of hole cells.
    area : float
        ``cells * cell_size**2``, scan units².
    centroid : ndarray, shape (2,)
        Local xy of the centroid of the hole cells.
    bbox : ndarray, shape (4,)
        Local ``(xmin, xmax, ymin, ymax)`` of the hole cells.
    ring_indices : ndarray, shape (K,), int64
        Indices into ``scan.points`` of the points in the ring cells.
    skip_reason : str or None
        Why the hole will not be filled (e.g. larger than ``max_area``); None for a hole to fill.
    field : HeightField or None
        The height field the hole is cut in when it is not the scan's: a hole the sampling finds that holds no
        empty cell of the scan's grid is cut in a grid of finer cells, in the same frame (``window``, ``mask``
        and ``cells`` are of that grid). None: the scan's height field. :meth:`own_field` picks.
    """

    id: int
    window: tuple
    mask: np.ndarray
    ring_mask: np.ndarray
    cells: int
    area: float
    centroid: np.ndarray
    bbox: np.ndarray
    ring_indices: np.ndarray
    skip_reason: str | None = None
    field: HeightField | None = None

    def own_field(self, field: HeightField) -> HeightField:
        """The height field the hole is cut in: its own finer one, or ``field`` (the scan's)."""
        return field if self.field is None else self.field

    def __post_init__(self):
        for name in ("mask", "ring_mask", "centroid", "bbox", "ring_indices"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))

    def window_origin(self, field: HeightField) -> np.ndarray:
        """Local xy of the lower-left corner of the window's first cell, shape (2,)."""
        rows, cols = self.window
        return field.grid_origin + field.cell_size * np.array([cols.start, rows.start], dtype=float)


PATCH_STATUSES = ("filled", "fallback", "failed")


@dataclass(frozen=True, eq=False)
class Patch:
    """What a fill stage returns for one hole.

    Attributes
    ----------
    hole_id : int
    method : str
        The stage that made the surface (``fill.biharmonic`` for a fallback).
    params : dict
        The parameters used (after any automatic choice).
    surface : callable or None
        ``surface(xy (K, 2)) -> (K,)`` local heights, with ``surface.gradient(xy) -> (K, 2)``. None if failed.
    mask : ndarray, shape (h, w), bool
        Cells of the hole's window that take the patch (the hole, and for Powell-Sabin also the cells of H*).
    heights : ndarray, shape (mask.sum(),)
        Local heights at the centres of the ``mask`` cells, in row-major order.
    target, achieved : dict
        ``volume`` (units³, of the patch above the local plane z = 0, over the hole cells) and ``area``
        (units², of the graph over the hole cells) where the method has them.
    status : str
        ``filled``, ``fallback`` or ``failed``.
    reason : str or None
        Why a fallback or failure happened.
    seconds : float
    """

    hole_id: int
    method: str
    params: dict
    surface: Callable | None
    mask: np.ndarray
    heights: np.ndarray
    target: dict = field(default_factory=dict)
    achieved: dict = field(default_factory=dict)
    status: str = "filled"
    reason: str | None = None
    seconds: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.status not in PATCH_STATUSES:
            raise ValueError(f"Patch status must be one of {PATCH_STATUSES}, got {self.status!r}")
        for name in ("mask", "heights"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))
