"""PLY through ``plyfile``: headers parsed, binary elements memory-mapped and every file written by it, with the
checks a scan reader needs around it.

plyfile parses the header, memory-maps binary elements (any property type, both byte orders, no open3d import) and
writes the header and the vertices. What it does not do is kept here, each measured (plyfile 1.1.5, 2 cores):

* it reads the first ``count`` records of a file that holds more and ignores the rest (``lying_header_fewer`` of the
  bad-input corpus: 100 of its 200 points, silently), and gives a binary file cut short one row number: the file's
  size is checked against the header first (:func:`_check_size`), in bytes;
* it reads and writes list properties record by record in Python: 200 000 triangles read in 1.07 s and written in
  0.52 s (about 107 s and 52 s for the 20 M triangles of a 10 M-vertex mesh): triangle lists are memory-mapped with
  plyfile's ``known_list_len`` and written with numpy (:func:`_write_ply`); plyfile's own loop stays for polygons;
* it reads ASCII records one by one in Python: 2.55 s for 200 000 points (about 127 s at 10 M; open3d took 0.41 s
  for them): ASCII elements are read with ``np.loadtxt`` (0.07 s), plyfile's reader serves variable-length lists and
  rows ``np.loadtxt`` refuses (:func:`_read_ascii`);
* it does not check faces against the vertices (an index past the vertices, or a face of 0 indices, which made
  open3d segfault): :func:`_faces` checks them and fans polygons into triangles.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path
from typing import Iterable

import numpy as np
from plyfile import PlyData, PlyElement, PlyElementParseError, PlyHeaderParseError, PlyListProperty

from .atomic import atomic_write
from .errors import _MIN_POINTS, ScanReadError, _as_attr, _as_points, _colors_u, _one_line
from .open3d_io import _INTENSITY_NAMES  # (open3d itself is imported only when a reader needs it)

_FACE_LISTS = ("vertex_indices", "vertex_index")


def _read_ply(path):
    """The fields of a PLY file (points, colours, normals, intensity, synthetic, faces) as :func:`read_scan` wants
    them; every failure is a one-line :class:`ScanReadError`."""
    size = path.stat().st_size
    try:
        with open(path, "rb") as raw, warnings.catch_warnings():
            warnings.simplefilter("ignore")  # np.loadtxt warns on an empty list (a face of 0 indices)
            f = _ascii_comments(raw)
            hdr = _header(path, f)
            start = f.tell()
            if "vertex" not in hdr:
                raise ScanReadError(path, "no points (PLY has no vertex element)")
            n = hdr["vertex"].count
            if n < _MIN_POINTS:
                raise ScanReadError(path, f"{n} point{'s' if n != 1 else ''}, at least {_MIN_POINTS} are needed")
            data = _read_ascii(path, f, hdr, start) if hdr.text else _read_binary(path, f, hdr, start, size)
            return _fields(path, data)
    except ScanReadError:
        raise
    except PlyElementParseError as exc:
        raise ScanReadError(path, _element_error(exc)) from None
    except Exception as exc:  # a safety net: whatever plyfile or numpy raise is one line naming the file
        raise ScanReadError(path, f"unreadable PLY ({type(exc).__name__}: {_one_line(exc)})") from None


def _header(path, f) -> PlyData:
    """plyfile's header parser (``PlyData.read`` runs it before the data; called alone so that the header is checked
    before any data is read), ``f`` left at the first data byte; its errors as one line."""
    try:
        hdr = PlyData._parse_header(f)
    except PlyHeaderParseError as exc:
        if exc.message in ("expected 'ply'", "unexpected characters after 'ply'"):
            raise ScanReadError(path, "not a PLY file (missing 'ply' magic line)") from None
        if exc.message == "early end-of-file":
            raise ScanReadError(path, "bad PLY header (no end_header line)") from None
        msg = re.sub(r"field type (\S+) not in .*", r"unknown property type \1", exc.message)
        lines = _header_lines(path)
        text = lines[exc.line - 1].decode("ascii", "replace").strip() if 0 < exc.line <= len(lines) else ""
        raise ScanReadError(path, f"bad PLY header (line {exc.line}" + (f", {text!r}" if text else "")
                            + f": {msg})") from None
    except UnicodeDecodeError:  # plyfile decodes the header as ASCII, and so would any PLY reader
        lines = _header_lines(path)
        if not lines or lines[0].rstrip() != b"ply":
            raise ScanReadError(path, "not a PLY file (missing 'ply' magic line)") from None
        bad = [raw for raw in lines if not raw.isascii()] or [b""]
        line = next((raw for raw in bad if not raw.lstrip().startswith((b"comment", b"obj_info"))), bad[0])
        raise ScanReadError(path, f"bad PLY header (non-ASCII bytes in {line.decode('ascii', 'replace').strip()!r})"
                            ) from None
    except ValueError as exc:  # plyfile refuses a name declared twice without saying which
        raise ScanReadError(path, f"bad PLY header ({_declared_twice(path) or _one_line(exc)})") from None
    for e in hdr:
        if e.count < 0:
            raise ScanReadError(path, f"bad PLY header (element {e.name!r} has a negative count)")
    return hdr


class _AsciiComments:
    """The file, the non-ASCII bytes of its header's comments read as '?': plyfile decodes the whole header as
    ASCII and refuses a comment such as ``comment TextureFile Jürgen.jpg``, which other readers (and scanmend
    before plyfile) skip. Everything but ``read`` is the file's own (``fileno`` for the memory map)."""

    def __init__(self, f, end):
        self._f, self._end = f, end

    def read(self, n=-1):
        at = self._f.tell()
        b = self._f.read(n)
        if at < self._end:
            k = min(len(b), self._end - at)
            b = bytes(c if c < 128 else 63 for c in b[:k]) + b[k:]
        return b

    def __getattr__(self, name):
        return getattr(self._f, name)


def _ascii_comments(f):
    """``f``, or :class:`_AsciiComments` over it when the only non-ASCII bytes of its header are in comments."""
    head = f.read(1 << 16)
    f.seek(0)
    end = head.find(b"end_header")
    if end < 0 or head[:end].isascii():
        return f
    if any(not line.isascii() and not line.lstrip().startswith((b"comment", b"obj_info"))
           for line in head[:end].splitlines()):
        return f
    return _AsciiComments(f, end)


def _header_lines(path) -> list[bytes]:
    with open(path, "rb") as f:
        head = f.read(1 << 20)
    end = head.find(b"end_header")
    return head[:end if end >= 0 else None].splitlines()


def _declared_twice(path):
    """Which element or property a header declares twice (for the message)."""
    elements, props = set(), None
    for raw in _header_lines(path):
        w = raw.decode("ascii", "replace").split()
        if w[:1] == ["element"] and len(w) > 1:
            if w[1] in elements:
                return f"element {w[1]!r} declared twice"
            elements.add(w[1])
            props = (w[1], set())
        elif w[:1] == ["property"] and len(w) > 2 and props:
            if w[-1] in props[1]:
                return f"property {w[-1]!r} declared twice in element {props[0]!r}"
            props[1].add(w[-1])
    return None


def _counts(hdr):
    return ", ".join(f"{e.count} {e.name}" for e in hdr)


def _check_size(path, hdr, have):
    """A binary file must hold the records its header declares (exactly, without list properties; at least
    triangles, with faces): plyfile would read a longer file's first records and stop, silently."""
    need, exact = 0, True
    for e in hdr:
        rec = 0
        for p in e.properties:
            if isinstance(p, PlyListProperty):  # a lower bound: a triangle for a face, the count for other lists
                len_t, val_t = p.list_dtype()
                rec += np.dtype(len_t).itemsize + 3 * np.dtype(val_t).itemsize * (p.name in _FACE_LISTS)
                exact = False
            else:
                rec += np.dtype(p.dtype()).itemsize
        need += rec * e.count
    if have < need:
        raise ScanReadError(path, f"truncated PLY: header declares {_counts(hdr)} ({need} bytes) but only {have} "
                                  "bytes follow")
    if exact and have > need:
        raise ScanReadError(path, f"PLY header declares {_counts(hdr)} ({need} bytes) but {have} bytes follow")


def _read_binary(path, f, hdr, start, size):
    _check_size(path, hdr, size - start)
    triangles = {e.name: {p.name: 3 for p in e.properties if p.name in _FACE_LISTS}
                 for e in hdr if e.name == "face"}
    f.seek(0)
    try:
        ply = PlyData.read(f, mmap="r", known_list_len=triangles)
    except PlyElementParseError as exc:
        if exc.message != "unexpected list length":
            raise
        f.seek(0)  # not all triangles: plyfile reads the face element record by record
        ply = PlyData.read(f, mmap="r")
    data, end = {e.name: e.data for e in ply}, f.tell()
    if end != size:
        if "face" in data:  # a face of too few indices explains the wrong length better
            _faces(path, data["face"], hdr["vertex"].count)
        raise ScanReadError(path, f"PLY header declares {end - start} bytes of data but {size - start} follow")
    return data


def _read_ascii(path, f, hdr, start):
    """ASCII elements read with ``np.loadtxt`` (one row a record; triangle lists as four columns); plyfile's
    record-by-record reader only where ``np.loadtxt`` cannot serve: variable-length lists, and bad rows."""
    f.seek(start)
    rows = [r for r in f.read().splitlines() if r.strip()]
    need = sum(e.count for e in hdr)
    if len(rows) < need:
        raise ScanReadError(path, f"truncated PLY: header declares {_counts(hdr)} ({need} lines) but only "
                                  f"{len(rows)} follow")
    if len(rows) > need:
        raise ScanReadError(path, f"PLY header declares {_counts(hdr)} ({need} lines) but {len(rows)} follow")
    out, at = {}, 0
    for e in hdr:
        lines, at = rows[at:at + e.count], at + e.count
        lists = [p for p in e.properties if isinstance(p, PlyListProperty)]
        cols = []
        for p in e.properties:
            if isinstance(p, PlyListProperty):
                cols += [(p.name + "\nlen", p.len_dtype), (p.name, p.val_dtype, (3,))]
            else:
                cols.append((p.name, p.val_dtype))
        try:
            rec = np.loadtxt(lines, dtype=np.dtype(cols), comments=None, ndmin=1)
        except ValueError as exc:
            if not lists:
                raise ScanReadError(path, _ascii_row_error(e, lines, exc)) from None
            rec = None
        if rec is not None and all((rec[p.name + "\nlen"] == 3).all() for p in lists):
            out[e.name] = rec[[p.name for p in e.properties]] if lists else rec
            continue
        f.seek(0)
        return {e.name: e.data for e in PlyData.read(f)}  # plyfile's reader for the lists (and their errors)
    return out


def _ascii_row_error(e, lines, exc) -> str:
    """The first row of a scalar element that ``np.loadtxt`` refused: a count of values, or a value's type."""
    for r, line in enumerate(lines):
        k = len(line.split())
        if k != len(e.properties):
            return f"corrupt PLY: {e.name} {r} has {k} values, the header declares {len(e.properties)}"
    m = re.search(r"could not convert string (.*) to (\w+) at row (\d+), column (\d+)", str(exc))
    if m and int(m.group(4)) <= len(e.properties):
        prop = e.properties[int(m.group(4)) - 1]
        return f"corrupt PLY: {e.name} {m.group(3)}: {m.group(1)} is not a {str(prop).split()[1]} ('{prop.name}')"
    return f"corrupt PLY: {e.name}: {_one_line(exc)}"


def _element_error(exc: PlyElementParseError) -> str:
    """plyfile's message on a record, as one line in the words of the other PLY errors."""
    e, row = exc.element, exc.row
    where = f"{e.name} {row}" if e is not None and row is not None else (e.name if e is not None else "data")
    prop = f" ('{exc.prop.name}')" if exc.prop is not None else ""
    if exc.message == "early end-of-file" and e is not None:
        return f"truncated PLY: {where} of {e.count} is cut off"
    if exc.message == "early end-of-line" and isinstance(exc.prop, PlyListProperty):
        return f"corrupt PLY: {where}: list '{exc.prop.name}' has fewer values than its count"
    if exc.message == "early end-of-line":
        return f"corrupt PLY: {where} has too few values{prop}"
    if exc.message == "expected end-of-line":
        return f"corrupt PLY: {where} has more values than its properties take"
    return f"corrupt PLY: {where}: {exc.message}{prop}"


def _faces(path, face, n_vertices):
    """The faces of a ``face`` element as (F, 3) int64, checked: each has at least 3 indices, each a vertex.
    Polygons become fans of triangles (open3d, which read them before, ear-clipped them: the same triangles for
    the convex polygons scanners write)."""
    key = next((k for k in _FACE_LISTS if k in (face.dtype.names or ())), None)
    if key is None or len(face) == 0:
        return None
    idx = face[key]

    def bad(msg):
        return ScanReadError(path, f"corrupt PLY: {msg}")

    if idx.dtype != object:  # triangles, memory-mapped or read by np.loadtxt
        tri = np.array(idx, dtype=np.int64)  # a plain array (no memory-map subclass) that outlives the file
        out = (tri < 0) | (tri >= n_vertices)
        if out.any():
            r = int(np.flatnonzero(out.any(axis=1))[0])
            v = tri[r, out[r]][0]
            raise bad(f"face {r} references vertex {v} but there are {n_vertices} vertices")
        return tri
    lengths = np.fromiter((len(a) for a in idx), dtype=np.int64, count=len(idx))
    if lengths.min() < 3:
        r = int(np.argmax(lengths < 3))
        raise bad(f"face {r} has {lengths[r]} vertex indices (at least 3 are needed)")
    flat = np.concatenate(idx).astype(np.int64)
    out = (flat < 0) | (flat >= n_vertices)
    if out.any():
        k = int(np.argmax(out))
        r = int(np.searchsorted(np.cumsum(lengths), k, side="right"))
        raise bad(f"face {r} references vertex {flat[k]} but there are {n_vertices} vertices")
    return _fan(flat, lengths)


def _fan(flat, lengths):
    """Polygons (their indices one after the other, ``lengths`` each) as fans of triangles (v0, v[j+1], v[j+2])."""
    first = np.cumsum(lengths) - lengths
    fan = lengths - 2
    poly = np.repeat(np.arange(len(lengths)), fan)
    j = np.arange(int(fan.sum())) - np.repeat(np.cumsum(fan) - fan, fan)
    return np.column_stack([flat[first[poly]], flat[first[poly] + j + 1], flat[first[poly] + j + 2]])


def _fields(path, data):
    vert = data["vertex"]
    names = vert.dtype.names or ()
    if not {"x", "y", "z"} <= set(names):
        raise ScanReadError(path, "no points (the PLY vertex element has no x, y, z properties)")
    out = {"points": _columns(vert, ("x", "y", "z"), np.float64)}
    if {"red", "green", "blue"} <= set(names):
        out["colors"] = _unit_colors(_columns(vert, ("red", "green", "blue")))
    if {"nx", "ny", "nz"} <= set(names):
        out["normals"] = _columns(vert, ("nx", "ny", "nz"))
    for k in _INTENSITY_NAMES:
        if k in names and vert.dtype[k].shape == () and vert.dtype[k] != object:
            out["intensity"] = _columns(vert, (k,))[:, 0]
            break
    if "synthetic" in names and vert.dtype["synthetic"].shape == ():
        out["synthetic"] = _columns(vert, ("synthetic",))[:, 0]
    if "face" in data:
        out["faces"] = _faces(path, data["face"], len(vert))
    return out


def _columns(rec, keys, dtype=None):
    """Fields of a (possibly memory-mapped, possibly big-endian) record array as one native (N, k) array."""
    dt = np.result_type(*(rec.dtype[k] for k in keys)) if dtype is None else np.dtype(dtype)
    out = np.empty((len(rec), len(keys)), dtype=dt.newbyteorder("="))
    for i, k in enumerate(keys):
        out[:, i] = rec[k]
    return out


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


def _write_ply(tmp, fields, n, faces=None):
    """A binary little-endian PLY of ``[(name, dtype, column)]`` vertex properties and optional (F, 3) faces,
    through plyfile; the faces' bytes packed here (plyfile writes lists record by record: see the module notes)."""
    rec = np.empty(n, dtype=[(name, "<" + dtype) for name, dtype, _ in fields])
    for name, _, col in fields:
        rec[name] = col
    elements = [PlyElement.describe(rec, "vertex")]
    if faces is None:
        PlyData(elements, byte_order="<", comments=["written by scanmend"]).write(str(tmp))
        return
    tri = np.empty(len(faces), dtype=[("vertex_indices", "<i4", (3,))])
    elements.append(PlyElement.describe(tri, "face", len_types={"vertex_indices": "u1"}))
    header = PlyData(elements, byte_order="<", comments=["written by scanmend"]).header
    packed = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    packed["n"] = 3
    packed["v"] = faces
    with open(tmp, "wb") as fh:
        fh.write(header.encode("ascii") + b"\n")
        fh.write(rec.data)
        fh.write(packed.data)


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
    fields = [("x", "f8", p[:, 0]), ("y", "f8", p[:, 1]), ("z", "f8", p[:, 2])]
    if normals is not None:
        nr = _as_attr(path, "normals", normals, n, 3).astype(np.float32)
        fields += [(k, "f4", nr[:, i]) for i, k in enumerate(("nx", "ny", "nz"))]
    if colors is not None:
        c = _colors_u(path, _as_attr(path, "colors", colors, n, 3), 255.0).astype(np.uint8)
        fields += [(k, "u1", c[:, i]) for i, k in enumerate(("red", "green", "blue"))]
    if intensity is not None:
        fields.append(("intensity", "f4", _as_attr(path, "intensity", intensity, n, 0).astype(np.float32)))
    if synthetic is not None:
        fields.append(("synthetic", "u1", _as_attr(path, "synthetic", synthetic, n, 0).astype(np.uint8)))
    return atomic_write(path, lambda tmp: _write_ply(tmp, fields, n), protect=protect)
