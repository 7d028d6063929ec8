"""``read_scan``: one entry point for every scan format, dispatching on the extension."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from stages.types import Scan

from .e57 import _read_e57
from .errors import _MIN_POINTS, ScanReadError
from .las import _read_las
from .meshes import _read_mesh_o3d, _read_obj
from .open3d_io import _read_cloud_o3d
from .ply import _read_ply


SUPPORTED_EXTENSIONS = (".e57", ".las", ".laz", ".obj", ".off", ".pcd", ".ply", ".pts", ".stl", ".xyz")


_MESH_EXTENSIONS = (".obj", ".off", ".stl")


def read_scan(path) -> Scan:
    """Read a point cloud or a mesh from a scan file.

    Parameters
    ----------
    path : str or Path
        A file with one of :data:`SUPPORTED_EXTENSIONS` (case-insensitive).

    Returns
    -------
    Scan
        ``points`` (N, 3) float64 absolute coordinates; ``colors`` (N, 3) in [0, 1], ``normals`` (N, 3),
        ``intensity`` (N,) and ``synthetic`` (N,) uint8 when the file has them; ``faces`` (F, 3) int64 for
        meshes (OBJ, STL, OFF, PLY with faces); ``las`` for LAS/LAZ (see :func:`write_las`).

    Raises
    ------
    ScanReadError
        Missing, directory, unreadable, empty, corrupt, unsupported extension, fewer than 3 points, or
        NaN / infinite coordinates.

    Notes
    -----
    STL duplicates each vertex once per triangle; duplicates are merged so that ``points`` holds each surface
    point once. The input file is opened read-only and never modified.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in SUPPORTED_EXTENSIONS:
        shown = f"'{path.suffix}'" if path.suffix else "none"
        raise ScanReadError(path, f"unsupported extension {shown} (supported: {', '.join(SUPPORTED_EXTENSIONS)})")
    if not path.exists():
        raise ScanReadError(path, "file not found")
    if path.is_dir():
        raise ScanReadError(path, "is a directory")
    if not os.access(path, os.R_OK):
        raise ScanReadError(path, "permission denied")
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:  # access() can pass where open() fails (ACLs, root-squashed mounts)
            head = f.read(1)
    except PermissionError:
        raise ScanReadError(path, "permission denied") from None
    except OSError as exc:
        raise ScanReadError(path, exc.strerror or exc) from None
    if size == 0 or not head:
        raise ScanReadError(path, "file is empty")

    fmt = ext[1:]
    if ext == ".ply":
        fields = _read_ply(path)
    elif ext in (".las", ".laz"):
        fields = _read_las(path)
    elif ext == ".e57":
        fields = _read_e57(path)
    elif ext == ".obj":
        fields = _read_obj(path)
    elif ext in _MESH_EXTENSIONS:
        fields = _read_mesh_o3d(path, merge_duplicates=(ext == ".stl"))
    else:  # .pcd .xyz .pts
        fields = _read_cloud_o3d(path)
    return _finish(path, fmt, fields)


def _finish(path, fmt, fields) -> Scan:
    """Validate what a reader returned and build the Scan."""
    pts = np.ascontiguousarray(fields.pop("points"), dtype=np.float64).reshape(-1, 3)
    n = len(pts)
    if n < _MIN_POINTS:
        raise ScanReadError(path, f"{n} point{'s' if n != 1 else ''}, at least {_MIN_POINTS} are needed")
    bad = int(np.count_nonzero(~np.isfinite(pts).all(axis=1)))
    if bad:
        # Rejected rather than dropped: silently removing points would shift indices a LAS writer relies on.
        raise ScanReadError(path, f"{bad} of {n} points have NaN or infinite coordinates")
    faces = fields.get("faces")
    if faces is not None:
        faces = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
        if len(faces) and (faces.min() < 0 or faces.max() >= n):
            raise ScanReadError(path, f"faces reference vertex {int(faces.max())} but there are only {n} vertices")
        if len(faces) == 0:
            faces = None
    out = {}
    for name, width in (("colors", 3), ("normals", 3)):
        a = fields.get(name)
        if a is not None:
            a = np.asarray(a, dtype=np.float64).reshape(-1, width)
            out[name] = a if len(a) == n else None
    for name, dtype in (("intensity", np.float64), ("synthetic", np.uint8)):
        a = fields.get(name)
        if a is not None:
            a = np.asarray(a).reshape(-1).astype(dtype)
            out[name] = a if len(a) == n else None
    return Scan(points=pts, faces=faces, source=path, format=fmt, las=fields.get("las"),
                warnings=tuple(fields.get("warnings", ())), **out)
