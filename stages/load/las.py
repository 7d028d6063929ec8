"""LAS / LAZ through laspy: headers checked before laspy trusts them, georeferenced records kept exact, and the
writers that append new points to the input's own records."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Iterable

import numpy as np

from stages.types import Scan

from .atomic import atomic_write
from .errors import _MIN_POINTS, ScanReadError, ScanWriteError, _as_attr, _as_points, _colors_u, _one_line
from .open3d_io import _quiet_stdio


# LAS already has a one-bit classification flag named "synthetic" (formats 0-10), so laspy cannot tell an extra
# dimension of that name apart from it: scanmend's own per-point mark is an extra dimension with this name.
LAS_SYNTHETIC_DIM = "scanmend_synthetic"


def _check_las_header(path):
    """Counts laspy trusts before it reads: it loops over the declared (E)VLRs even past the end of the file, so
    a corrupt count of 4 billion is a hang. Each VLR header takes 54 bytes (EVLR 60): the counts must fit."""
    import struct

    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(255)
    if len(head) < 227 or head[:4] != b"LASF":
        return  # laspy's own message names the problem
    n_vlr = struct.unpack_from("<I", head, 100)[0]
    header_size, offset = struct.unpack_from("<HI", head, 94)
    if n_vlr * 54 > max(offset - header_size, 0) or offset > size:
        raise ScanReadError(path, f"corrupt LAS header: {n_vlr} VLRs and point data at byte {offset} do not fit "
                                  f"a {size}-byte file")
    n_points = struct.unpack_from("<I", head, 107)[0]
    if head[24:26] >= b"\x01\x04" and len(head) >= 255:
        n_points = max(n_points, struct.unpack_from("<Q", head, 247)[0])
    if head[104] & 0x80 and offset + 8 <= size:  # LAZ: lazrs allocates the chunk table it is told of, unchecked
        with open(path, "rb") as f:
            f.seek(offset)
            table = struct.unpack("<q", f.read(8))[0]
            if table == -1 and size >= 8:  # written at the end by streaming writers
                f.seek(size - 8)
                table = struct.unpack("<q", f.read(8))[0]
            n_chunks = None
            if 0 < table <= size - 8:
                f.seek(table + 4)
                n_chunks = struct.unpack("<I", f.read(4))[0]
        if n_chunks is not None and n_chunks > max(n_points, 1):
            raise ScanReadError(path, f"corrupt LAZ: chunk table of {n_chunks} chunks for {n_points} points")
    if head[24:26] >= b"\x01\x04" and len(head) >= 247:  # LAS 1.4: extended VLRs after the points
        start, n_evlr = struct.unpack_from("<QI", head, 235)
        if n_evlr and (start > size or n_evlr * 60 > size - start):
            raise ScanReadError(path, f"corrupt LAS header: {n_evlr} extended VLRs from byte {start} do not fit "
                                      f"a {size}-byte file")


def _read_las(path):
    import laspy

    _check_las_header(path)
    try:
        with _quiet_stdio(), laspy.open(str(path)) as reader:  # quiet: a lazrs panic prints a Rust backtrace
            declared = int(reader.header.point_count)
            if not reader.header.are_points_compressed:
                # laspy reads a file cut at a record boundary without complaint (fewer points, no error), and
                # a header that declares too many points would make it allocate for them: check the size first.
                need = int(reader.header.offset_to_point_data) + declared * int(reader.header.point_format.size)
                have = path.stat().st_size
                if have < need:
                    raise ScanReadError(path, f"truncated LAS: header declares {declared} points ({need} bytes) "
                                              f"but the file has {have} bytes")
            las = reader.read()
    except ScanReadError:
        raise
    except Exception as exc:  # laspy raises LaspyException, lazrs raises its own, struct.error on garbage
        raise ScanReadError(path, f"not a readable LAS/LAZ file ({exc or type(exc).__name__})") from None
    except BaseException as exc:  # a panic of lazrs (Rust) arrives as pyo3's PanicException, a BaseException
        if type(exc).__name__ != "PanicException":
            raise
        raise ScanReadError(path, f"not a readable LAZ file (decoder panic: {_one_line(exc)})") from None
    n = len(las.points)
    if n != declared:
        raise ScanReadError(path, f"truncated LAS/LAZ: header declares {declared} points but only {n} can be read")
    if n < _MIN_POINTS:
        raise ScanReadError(path, f"{n} point{'s' if n != 1 else ''}, at least {_MIN_POINTS} are needed")
    # x = X * scale + offset in float64, exactly what the file encodes.
    pts = np.column_stack([np.asarray(las.x, dtype=np.float64), np.asarray(las.y, dtype=np.float64),
                           np.asarray(las.z, dtype=np.float64)])
    dims = set(las.point_format.dimension_names)
    out = {"points": pts, "intensity": np.asarray(las.intensity, dtype=np.float64)}
    color_scale = None
    if {"red", "green", "blue"} <= dims:
        rgb = np.column_stack([np.asarray(las.red), np.asarray(las.green), np.asarray(las.blue)]).astype(np.float64)
        # Many writers store 8-bit colours in the 16-bit fields.
        color_scale = 255.0 if rgb.size and rgb.max() <= 255 else 65535.0
        out["colors"] = rgb / color_scale
    if LAS_SYNTHETIC_DIM in dims:
        out["synthetic"] = np.asarray(las[LAS_SYNTHETIC_DIM]).astype(np.uint8)
    out["las"] = {
        "header": copy.deepcopy(las.header),
        "points": las.points.array.copy(),  # the original records, for a bit-exact rewrite
        "point_format": int(las.header.point_format.id),
        "version": str(las.header.version),
        "scales": np.array(las.header.scales, dtype=np.float64),
        "offsets": np.array(las.header.offsets, dtype=np.float64),
        "compressed": path.suffix.lower() == ".laz",
        "color_scale": color_scale,
    }
    return out


def write_las(path, scan_in: Scan, points, synthetic, *, colors=None, intensity=None,
              protect: Iterable = ()) -> Path:
    """Write a LAS/LAZ file that keeps the input's records bit for bit and appends new points.

    Parameters
    ----------
    path : str or Path
        ``.las`` or ``.laz``; LAZ is compressed.
    scan_in : Scan
        The scan as read from a LAS/LAZ file (its ``las`` dict supplies header, scales, offsets, point format
        and the original integer records). Its source file is never overwritten.
    points : array_like, shape (N, 3), float64
        The first ``n_in = scan_in.n_points`` rows must be the input points (checked to half a scale step);
        their original records are written unchanged. Rows ``n_in:`` are new points, quantised with the input's
        scales and offsets.
    synthetic : array_like, shape (N,), uint8
        Written to the uint8 extra dimension :data:`LAS_SYNTHETIC_DIM` (``scanmend_synthetic``; added when the
        input lacks it). The name ``synthetic`` is taken by LAS's standard classification flag, which is set
        to 1 for the new rows as well.
    colors : array_like, shape (N, 3) in [0, 1], optional
        Only rows ``n_in:`` are used (when the point format has RGB), at the input's colour scale (255 or 65535).
    intensity : array_like, shape (N,), optional
        Only rows ``n_in:`` are used, rounded and clipped to uint16.
    protect : iterable of paths
        More files that must not be overwritten.

    Returns
    -------
    Path

    Raises
    ------
    ScanWriteError
        No ``las`` data in ``scan_in``, shape mismatches, original rows moved, coordinates out of the int32
        range of the header's scale/offset, or any I/O failure.
    """
    import laspy

    path = Path(path)
    if scan_in.las is None:
        raise ScanWriteError(path, "the input scan was not read from a LAS/LAZ file (no las data)")
    info = scan_in.las
    p = _as_points(path, points)
    n, n_in = len(p), scan_in.n_points
    if n < n_in:
        raise ScanWriteError(path, f"{n} points given but the input has {n_in}")
    syn = _as_attr(path, "synthetic", synthetic, n, 0)
    if colors is not None:
        colors = _as_attr(path, "colors", colors, n, 3)
    if intensity is not None:
        intensity = _as_attr(path, "intensity", intensity, n, 0)
    scales, offsets = info["scales"], info["offsets"]
    moved = np.abs(p[:n_in] - scan_in.points) > 0.5 * scales
    if moved.any():
        raise ScanWriteError(path, f"{int(moved.any(axis=1).sum())} of the first {n_in} rows differ from the input "
                                   "points (write_las keeps original records unchanged)")
    new = p[n_in:]
    q = np.rint((new - offsets) / scales)
    lim = np.iinfo(np.int32)
    if q.size and (q.min() < lim.min or q.max() > lim.max):
        raise ScanWriteError(path, "coordinates out of range for the LAS scale/offset (int32 overflow)")

    header = copy.deepcopy(info["header"])
    orig = info["points"]
    if LAS_SYNTHETIC_DIM not in header.point_format.dimension_names:
        header.add_extra_dims([laspy.ExtraBytesParams(name=LAS_SYNTHETIC_DIM, type=np.uint8,
                                                      description="1 = added by scanmend")])
    rec = np.zeros(n, dtype=header.point_format.dtype())
    for name in orig.dtype.names:  # original records, field by field: bit for bit
        rec[name][:n_in] = orig[name]
    rec["X"][n_in:] = q[:, 0]
    rec["Y"][n_in:] = q[:, 1]
    rec["Z"][n_in:] = q[:, 2]
    if colors is not None and "red" in rec.dtype.names and n > n_in:
        cs = info.get("color_scale") or 65535.0
        cu = _colors_u(path, colors[n_in:], cs).astype(np.uint16)
        rec["red"][n_in:], rec["green"][n_in:], rec["blue"][n_in:] = cu[:, 0], cu[:, 1], cu[:, 2]
    if intensity is not None and n > n_in:
        rec["intensity"][n_in:] = np.clip(np.rint(np.nan_to_num(intensity[n_in:])), 0, 65535).astype(np.uint16)
    rec[LAS_SYNTHETIC_DIM] = syn.astype(np.uint8)
    record = laspy.ScaleAwarePointRecord(rec, header.point_format, header.scales, header.offsets)
    if n > n_in:
        # Also raise the standard LAS "synthetic" classification flag of the new points, so that other tools
        # see them as not measured; the original records keep their own flag bits.
        flag = np.asarray(record["synthetic"]).astype(np.uint8)
        flag[n_in:] = 1
        record["synthetic"] = flag
    compress = path.suffix.lower() == ".laz"

    def _write(tmp):
        las = laspy.LasData(header, points=record)
        with open(tmp, "wb") as f:
            las.write(f, do_compress=compress)

    return atomic_write(path, _write, protect=[scan_in.source, *protect])


def write_las_points(path, points, *, colors=None, intensity=None, synthetic=None, scale=0.001, offsets=None,
                     point_format=None, creation_date=None, protect: Iterable = ()) -> Path:
    """Write points to a new LAS/LAZ file (no input records to keep; see :func:`write_las` for that).

    Parameters
    ----------
    path : str or Path
        ``.las`` or ``.laz`` (compressed).
    points : array_like, shape (N, 3), float64
        Quantised as ``X = round((x - offset) / scale)``; a round trip is exact to ``scale / 2``.
    colors : array_like, shape (N, 3) in [0, 1], optional
        16-bit RGB (scaled by 65535).
    intensity : array_like, shape (N,), optional
        Rounded and clipped to uint16.
    synthetic : array_like, shape (N,), uint8, optional
        Written to the extra dimension :data:`LAS_SYNTHETIC_DIM`.
    scale : float or sequence of 3 floats
    offsets : sequence of 3 floats, optional
        Default: the minimum corner floored to a multiple of 1000 scale steps (keeps integers small).
    point_format : int, optional
        Default 2 with colours, else 1 (LAS 1.2, readable by every tool).
    creation_date : datetime.date, optional
        Header date; pass a fixed one for reproducible files (default: today, as laspy does).
    protect : iterable of paths

    Returns
    -------
    Path

    Raises
    ------
    ScanWriteError
    """
    import laspy

    path = Path(path)
    p = _as_points(path, points)
    n = len(p)
    scales = np.broadcast_to(np.asarray(scale, dtype=np.float64), (3,)).copy()
    if offsets is None:
        step = scales * 1000
        offsets = np.floor(p.min(axis=0) / step) * step if n else np.zeros(3)
    offsets = np.asarray(offsets, dtype=np.float64)
    if point_format is None:
        point_format = 2 if colors is not None else 1
    q = np.rint((p - offsets) / scales)
    lim = np.iinfo(np.int32)
    if q.size and (q.min() < lim.min or q.max() > lim.max):
        raise ScanWriteError(path, "coordinates out of range for the LAS scale/offset (int32 overflow)")
    header = laspy.LasHeader(point_format=int(point_format), version="1.2" if point_format <= 5 else "1.4")
    header.scales = scales
    header.offsets = offsets
    if creation_date is not None:
        header.creation_date = creation_date
    if synthetic is not None:
        header.add_extra_dims([laspy.ExtraBytesParams(name=LAS_SYNTHETIC_DIM, type=np.uint8,
                                                      description="1 = added by scanmend")])
    rec = np.zeros(n, dtype=header.point_format.dtype())
    rec["X"], rec["Y"], rec["Z"] = q[:, 0], q[:, 1], q[:, 2]
    if colors is not None:
        if "red" not in rec.dtype.names:
            raise ScanWriteError(path, f"LAS point format {point_format} has no RGB")
        cu = _colors_u(path, _as_attr(path, "colors", colors, n, 3), 65535.0).astype(np.uint16)
        rec["red"], rec["green"], rec["blue"] = cu[:, 0], cu[:, 1], cu[:, 2]
    if intensity is not None:
        it = _as_attr(path, "intensity", intensity, n, 0)
        rec["intensity"] = np.clip(np.rint(np.nan_to_num(it)), 0, 65535).astype(np.uint16)
    if synthetic is not None:
        rec[LAS_SYNTHETIC_DIM] = _as_attr(path, "synthetic", synthetic, n, 0).astype(np.uint8)
    record = laspy.ScaleAwarePointRecord(rec, header.point_format, header.scales, header.offsets)
    compress = path.suffix.lower() == ".laz"

    def _write(tmp):
        with open(tmp, "wb") as f:
            laspy.LasData(header, points=record).write(f, do_compress=compress)

    return atomic_write(path, _write, protect=protect)
