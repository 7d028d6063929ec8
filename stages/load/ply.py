"""PLY: the header parsed and checked before any reader trusts it, vertices read with numpy, and the binary
PLY writer.

open3d reads a truncated binary PLY without complaint (garbage points) and its legacy reader drops extra
properties (intensity, ``synthetic``): headers and record sizes are checked here, binary point PLYs read with
numpy (no open3d import; keeps ushort intensity and mixed float/double coordinates), the rest through open3d's
tensor API."""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np

from .atomic import atomic_write
from .errors import _MIN_POINTS, ScanReadError, _as_attr, _as_points, _colors_u
from .open3d_io import _INTENSITY_NAMES, _open3d, _quiet_stdio

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}

def _parse_ply_header(path):
    """Parse a PLY header.

    Returns
    -------
    dict
        ``format`` ('ascii', 'binary_little_endian', 'binary_big_endian'), ``header_bytes``, ``elements``: list of
        ``(name, count, props)`` with props a list of ``(name, type)`` or ``(name, ('list', count_t, item_t))``.
    """
    with open(path, "rb") as f:
        first = f.readline(64)
        if first.rstrip(b"\r\n") != b"ply":
            raise ScanReadError(path, "not a PLY file (missing 'ply' magic line)")
        fmt = None
        elements = []
        for _ in range(100000):
            raw = f.readline(4096)
            if not raw:
                raise ScanReadError(path, "bad PLY header (no end_header line)")
            line = raw.decode("ascii", "replace").strip()
            words = line.split()
            if not words or words[0] in ("comment", "obj_info"):
                continue
            if not raw.isascii():  # open3d hands property names to Python as UTF-8 and fails on other bytes
                raise ScanReadError(path, f"bad PLY header (non-ASCII bytes in {line!r})")
            key = words[0]
            if key == "end_header":
                break
            if key == "format" and len(words) >= 2:
                fmt = words[1]
            elif key == "element" and len(words) == 3 and words[2].isdigit():
                elements.append((words[1], int(words[2]), []))
            elif key == "property" and elements:
                if words[-1] in (pname for pname, _ in elements[-1][2]):
                    raise ScanReadError(path, f"bad PLY header (property {words[-1]!r} declared twice in element "
                                              f"{elements[-1][0]!r})")
                if len(words) == 5 and words[1] == "list":
                    if words[2] not in _PLY_TYPES or words[3] not in _PLY_TYPES:
                        raise ScanReadError(path, f"bad PLY header (unknown type in {line!r})")
                    elements[-1][2].append((words[4], ("list", _PLY_TYPES[words[2]], _PLY_TYPES[words[3]])))
                elif len(words) == 3 and words[1] in _PLY_TYPES:
                    elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
                else:
                    raise ScanReadError(path, f"bad PLY header (cannot parse {line!r})")
            else:
                raise ScanReadError(path, f"bad PLY header (cannot parse {line!r})")
        else:
            raise ScanReadError(path, "bad PLY header (no end_header line)")
        header_bytes = f.tell()
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise ScanReadError(path, f"bad PLY header (unknown format {fmt!r})")
    return {"format": fmt, "header_bytes": header_bytes, "elements": elements}

def _check_ply_size(path, hdr):
    """Catch truncated files and headers that lie about counts (open3d reads garbage or silently stops)."""
    have = path.stat().st_size - hdr["header_bytes"]
    counts = ", ".join(f"{c} {name}" for name, c, _ in hdr["elements"])
    if hdr["format"] == "ascii":
        with open(path, "rb") as f:
            f.seek(hdr["header_bytes"])
            lines = sum(1 for line in f if line.strip())
        need = sum(c for _, c, _ in hdr["elements"])
        if lines < need:
            raise ScanReadError(path, f"truncated PLY: header declares {counts} ({need} lines) but only {lines} follow")
        if lines > need:
            raise ScanReadError(path, f"PLY header declares {counts} ({need} lines) but {lines} follow")
        return
    need = 0
    exact = True
    for _, count, props in hdr["elements"]:
        rec = 0
        for _, t in props:
            if isinstance(t, tuple):
                # A list holds at least 3 items (a triangle): a lower bound on the size.
                rec += np.dtype(t[1]).itemsize + 3 * np.dtype(t[2]).itemsize
                exact = False
            else:
                rec += np.dtype(t).itemsize
        need += rec * count
    if have < need:
        raise ScanReadError(path, f"truncated PLY: header declares {counts} ({need} bytes) but only {have} bytes follow")
    if exact and have > need:
        raise ScanReadError(path, f"PLY header declares {counts} ({need} bytes) but {have} bytes follow")

def _check_ply_records(path, hdr, n_vertices):
    """Walk every record of a PLY with list properties and check what open3d's reader trusts.

    open3d (RPly) segfaults on a face list with no index, and reads an ASCII row with a token too few or too
    many by shifting every later value (garbage points, faces pointing anywhere): rows must hold exactly their
    properties' tokens, faces at least 3 indices, each a vertex. ASCII point clouds are checked too (under a
    second per million rows, a fraction of open3d's own parse of the text).
    """
    is_ascii = hdr["format"] == "ascii"
    endian = ">" if hdr["format"] == "binary_big_endian" else "<"
    with open(path, "rb") as f:
        f.seek(hdr["header_bytes"])
        data = f.read()

    def bad(msg):
        return ScanReadError(path, f"corrupt PLY: {msg}")

    def check_face(name, rec, idx):
        if name != "face":
            return
        if len(idx) < 3:
            raise bad(f"face {rec} has {len(idx)} vertex indices (at least 3 are needed)")
        lo, hi = min(idx), max(idx)
        if lo < 0 or hi >= n_vertices:
            raise bad(f"face {rec} references vertex {lo if lo < 0 else hi} but there are {n_vertices} vertices")

    if is_ascii:
        rows = [r for r in data.split(b"\n") if r.strip()]
        at = 0
        for name, count, props in hdr["elements"]:
            has_list = any(isinstance(t, tuple) for _, t in props)
            for rec in range(count):
                tok = rows[at + rec].split()
                if not has_list:
                    if len(tok) != len(props):
                        raise bad(f"{name} {rec} has {len(tok)} values, the header declares {len(props)}")
                    continue
                k = 0
                for pname, t in props:
                    if not isinstance(t, tuple):
                        k += 1
                        continue
                    try:
                        m = int(tok[k])
                        idx = [int(v) for v in tok[k + 1:k + 1 + m]]
                    except (IndexError, ValueError):
                        raise bad(f"{name} {rec}: unreadable list '{pname}'") from None
                    if m < 0 or len(idx) != m:
                        raise bad(f"{name} {rec}: list '{pname}' declares {m} items, {len(idx)} follow")
                    if pname in ("vertex_indices", "vertex_index"):
                        check_face(name, rec, idx)
                    k += 1 + m
                if k != len(tok):
                    raise bad(f"{name} {rec} has {len(tok)} values, its properties take {k}")
            at += count
        return

    off = 0
    for name, count, props in hdr["elements"]:
        if not any(isinstance(t, tuple) for _, t in props):
            off += count * sum(np.dtype(t).itemsize for _, t in props)
            continue
        if len(props) == 1:  # the usual face element: one list; fast path when every face is a triangle
            pname, (_, ct, it) = props[0]
            dt = np.dtype([("n", endian + ct), ("v", endian + it, (3,))])
            if len(data) - off >= count * dt.itemsize:
                rec = np.frombuffer(data, dtype=dt, count=count, offset=off)
                if (rec["n"] == 3).all():
                    if name == "face" and pname in ("vertex_indices", "vertex_index") and count:
                        v = rec["v"].astype(np.int64)
                        if v.min() < 0 or v.max() >= n_vertices:
                            r = int(np.flatnonzero(((v < 0) | (v >= n_vertices)).any(axis=1))[0])
                            check_face(name, r, v[r].tolist())
                    off += count * dt.itemsize
                    continue
        for rec in range(count):  # general walk, record by record
            for pname, t in props:
                if not isinstance(t, tuple):
                    off += np.dtype(t).itemsize
                    continue
                _, ct, it = t
                cdt, idt = np.dtype(endian + ct), np.dtype(endian + it)
                if off + cdt.itemsize > len(data):
                    raise ScanReadError(path, f"truncated PLY: {name} {rec} of {count} is cut off")
                m = int(np.frombuffer(data, dtype=cdt, count=1, offset=off)[0])
                off += cdt.itemsize
                if m < 0 or off + m * idt.itemsize > len(data):
                    raise ScanReadError(path, f"truncated PLY: {name} {rec} of {count} is cut off")
                idx = np.frombuffer(data, dtype=idt, count=m, offset=off).astype(np.int64).tolist()
                off += m * idt.itemsize
                if pname in ("vertex_indices", "vertex_index"):
                    check_face(name, rec, idx)
    if off != len(data):
        raise ScanReadError(path, f"PLY header declares {off} bytes of data but "
                                  f"{len(data)} follow")

def _read_ply(path):
    hdr = _parse_ply_header(path)
    elems = {name: (count, props) for name, count, props in hdr["elements"]}
    if "vertex" not in elems:
        raise ScanReadError(path, "no points (PLY has no vertex element)")
    n_faces = elems.get("face", (0, []))[0]
    if elems["vertex"][0] < _MIN_POINTS:
        n = elems["vertex"][0]
        raise ScanReadError(path, f"{n} point{'s' if n != 1 else ''}, at least {_MIN_POINTS} are needed")
    _check_ply_size(path, hdr)
    if n_faces > 0 or hdr["format"] == "ascii":
        _check_ply_records(path, hdr, elems["vertex"][0])
    if n_faces > 0:
        from .meshes import _read_mesh_o3d  # meshes imports this module's writer

        return _read_mesh_o3d(path, merge_duplicates=False)
    if hdr["format"] != "ascii" and all(not isinstance(t, tuple) for _, _, props in hdr["elements"] for _, t in props):
        out, attrs = _read_binary_ply_vertices(path, hdr)
    else:
        o3d = _open3d()
        try:
            with _quiet_stdio():
                pc = o3d.t.io.read_point_cloud(str(path))
            if "positions" not in pc.point or pc.point.positions.shape[0] == 0:
                raise ScanReadError(path, "no points (unreadable or empty PLY)")
            out = {"points": pc.point.positions.numpy().astype(np.float64)}
            attrs = {k: pc.point[k].numpy() for k in pc.point if k != "positions"}
        except ScanReadError:
            raise
        except Exception as exc:  # open3d raises RuntimeError on some corrupt inputs
            raise ScanReadError(path, f"unreadable PLY ({exc})") from None
    if "colors" in attrs:
        c = attrs["colors"]
        out["colors"] = _unit_colors(c)
    if "normals" in attrs:
        out["normals"] = attrs["normals"]
    for k in _INTENSITY_NAMES:
        if k in attrs:
            out["intensity"] = attrs[k].reshape(-1)
            break
    if "synthetic" in attrs:
        out["synthetic"] = attrs["synthetic"].reshape(-1)
    return out

def _read_binary_ply_vertices(path, hdr):
    """The vertices of a binary PLY whose elements hold only scalar properties (the usual point cloud), read with
    one structured ``np.fromfile``: no open3d import (0.5-0.8 s) for the commonest input.  The file's size was
    checked against the header (:func:`_check_ply_size`), so the records are complete.  Returns the fields and
    attributes named as open3d's tensor reader names them (``colors``, ``normals``, the other properties by name).
    """
    order = "<" if hdr["format"] == "binary_little_endian" else ">"
    offset = hdr["header_bytes"]
    for name, count, props in hdr["elements"]:
        dtype = np.dtype([(pname, order + t) for pname, t in props])
        if name == "vertex":
            break
        offset += dtype.itemsize * count
    names = dtype.names or ()
    if not {"x", "y", "z"} <= set(names):
        raise ScanReadError(path, "no points (the PLY vertex element has no x, y, z properties)")
    rec = np.fromfile(path, dtype=dtype, count=count, offset=offset)
    out = {"points": np.column_stack([rec["x"], rec["y"], rec["z"]]).astype(np.float64)}
    native = lambda *ks: np.column_stack([rec[k].astype(rec[k].dtype.newbyteorder("=")) for k in ks])  # noqa: E731
    attrs = {}
    if {"red", "green", "blue"} <= set(names):
        attrs["colors"] = native("red", "green", "blue")
    if {"nx", "ny", "nz"} <= set(names):
        attrs["normals"] = native("nx", "ny", "nz")
    for k in names:
        if k not in ("x", "y", "z", "red", "green", "blue", "nx", "ny", "nz"):
            attrs[k] = native(k)
    return out, attrs

def _unit_colors(c):
    """Integer or float colours -> float64 in [0, 1]."""
    c = np.asarray(c)
    if c.dtype == np.uint8:
        return c.astype(np.float64) / 255.0
    if c.dtype == np.uint16:
        return c.astype(np.float64) / 65535.0
    c = c.astype(np.float64)
    mx = float(np.nanmax(c)) if c.size else 0.0
    if mx > 1.0:
        c = c / (65535.0 if mx > 255.0 else 255.0)
    return np.clip(c, 0.0, 1.0)

def _ply_bytes(fields, n, faces=None, comments=()):
    """Build a binary little-endian PLY from ``[(name, ply_type, dtype, column)]`` and optional faces (F, 3)."""
    dt = np.dtype([(name, "<" + dtype) for name, _, dtype, _ in fields])
    rec = np.empty(n, dtype=dt)
    for name, _, _, col in fields:
        rec[name] = col
    lines = ["ply", "format binary_little_endian 1.0", "comment written by scanmend"]
    lines += [f"comment {c}" for c in comments]
    lines.append(f"element vertex {n}")
    lines += [f"property {ptype} {name}" for name, ptype, _, _ in fields]
    parts = []
    if faces is not None:
        lines += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
        frec = np.empty(len(faces), dtype=np.dtype([("n", "u1"), ("v", "<i4", (3,))]))
        frec["n"] = 3
        frec["v"] = faces
        parts.append(frec.tobytes())
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii") + rec.tobytes() + b"".join(parts)

def write_points_ply(path, points, *, colors=None, normals=None, intensity=None, synthetic=None,
                     protect: Iterable = ()) -> Path:
    """Write a point cloud as binary little-endian PLY, atomically.

    Parameters
    ----------
    path : str or Path
    points : array_like, shape (N, 3), float64
        Written as ``double x, y, z``: :func:`read_scan` returns them bit for bit.
    colors : array_like, shape (N, 3), in [0, 1], optional
        Written as ``uchar red, green, blue`` (rounded to 1/255).
    normals : array_like, shape (N, 3), optional
        ``float nx, ny, nz``.
    intensity : array_like, shape (N,), optional
        ``float intensity``.
    synthetic : array_like, shape (N,), uint8, optional
        ``uchar synthetic`` (1 = added by scanmend).
    protect : iterable of paths
        Files that must not be overwritten (pass the input scan's path).

    Returns
    -------
    Path

    Raises
    ------
    ScanWriteError
    """
    path = Path(path)
    p = _as_points(path, points)
    n = len(p)
    fields = [("x", "double", "f8", p[:, 0]), ("y", "double", "f8", p[:, 1]), ("z", "double", "f8", p[:, 2])]
    if normals is not None:
        nr = _as_attr(path, "normals", normals, n, 3).astype(np.float32)
        fields += [(k, "float", "f4", nr[:, i]) for i, k in enumerate(("nx", "ny", "nz"))]
    if colors is not None:
        c = _colors_u(path, _as_attr(path, "colors", colors, n, 3), 255.0).astype(np.uint8)
        fields += [(k, "uchar", "u1", c[:, i]) for i, k in enumerate(("red", "green", "blue"))]
    if intensity is not None:
        fields.append(("intensity", "float", "f4", _as_attr(path, "intensity", intensity, n, 0).astype(np.float32)))
    if synthetic is not None:
        fields.append(("synthetic", "uchar", "u1", _as_attr(path, "synthetic", synthetic, n, 0).astype(np.uint8)))
    data = _ply_bytes(fields, n)
    return atomic_write(path, lambda tmp: tmp.write_bytes(data), protect=protect)
