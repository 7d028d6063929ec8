"""Meshes: OBJ, STL and OFF read through open3d (STL's per-triangle vertices merged), and the mesh writer
(binary PLY and GLB written here, OBJ and STL by open3d)."""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np

from .atomic import atomic_write
from .errors import ScanReadError, ScanWriteError, _as_attr, _as_points, _colors_u
from .open3d_io import _open3d, _quiet_stdio
from .ply import _ply_bytes


MESH_WRITE_EXTENSIONS = (".glb", ".obj", ".ply", ".stl")


def _read_mesh_o3d(path, merge_duplicates):
    o3d = _open3d()
    ext = path.suffix.lower()[1:]
    try:
        with _quiet_stdio():
            mesh = o3d.io.read_triangle_mesh(str(path))
    except Exception as exc:
        raise ScanReadError(path, f"unreadable {ext.upper()} mesh ({exc})") from None
    if len(mesh.vertices) == 0:
        raise ScanReadError(path, f"no points (unreadable or empty {ext.upper()})")
    if merge_duplicates:
        mesh.remove_duplicated_vertices()
    out = {"points": np.asarray(mesh.vertices).copy(), "faces": np.asarray(mesh.triangles).astype(np.int64)}
    if mesh.has_vertex_colors():
        out["colors"] = np.asarray(mesh.vertex_colors).copy()
    if mesh.has_vertex_normals():
        out["normals"] = np.asarray(mesh.vertex_normals).copy()
    return out


def write_mesh(path, vertices, faces, *, colors=None, precision: str = "double", protect: Iterable = ()) -> Path:
    """Write a triangle mesh, atomically.

    Parameters
    ----------
    path : str or Path
        Extension ``.ply`` (binary) or ``.glb`` (glTF 2.0 binary), both written here, or ``.obj`` / ``.stl``
        (written by open3d). open3d's own GLB writer makes files its ASSIMP reader rejects ("Buffer view ... out
        of range"), hence the GLB writer here.
    vertices : array_like, shape (V, 3), float64
    faces : array_like, shape (F, 3), int
        Indices into ``vertices``.
    colors : array_like, shape (V, 3) in [0, 1], optional
        Per-vertex colours (STL has none: ignored there).
    precision : {'double', 'float'}
        PLY vertex coordinate type. ``'float'`` halves the size and is lossless for float32 sources. STL is
        float32; GLB stores float32 positions relative to the bounding-box centre, which goes into the node's
        (double) translation, so georeferenced meshes keep sub-millimetre detail.
    protect : iterable of paths
        Files that must not be overwritten.

    Returns
    -------
    Path

    Raises
    ------
    ScanWriteError
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in MESH_WRITE_EXTENSIONS:
        raise ScanWriteError(path, f"unsupported mesh extension '{path.suffix}' "
                                   f"(supported: {', '.join(MESH_WRITE_EXTENSIONS)})")
    v = _as_points(path, vertices)
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ScanWriteError(path, f"faces must have shape (F, 3), got {f.shape}")
    f = f.astype(np.int64)
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ScanWriteError(path, f"faces reference vertex {int(f.max())} but there are only {len(v)} vertices")
    if colors is not None:
        colors = _as_attr(path, "colors", colors, len(v), 3)
        _colors_u(path, colors, 1.0)  # range check
    if ext == ".ply":
        if precision not in ("double", "float"):
            raise ScanWriteError(path, f"precision must be 'double' or 'float', got {precision!r}")
        pt, dt = ("double", "f8") if precision == "double" else ("float", "f4")
        fields = [(k, pt, dt, v[:, i]) for i, k in enumerate("xyz")]
        if colors is not None:
            c = _colors_u(path, colors, 255.0).astype(np.uint8)
            fields += [(k, "uchar", "u1", c[:, i]) for i, k in enumerate(("red", "green", "blue"))]
        data = _ply_bytes(fields, len(v), faces=f.astype(np.int32))
        return atomic_write(path, lambda tmp: tmp.write_bytes(data), protect=protect)

    if ext == ".glb":
        data = _glb_bytes(v, f, colors)
        return atomic_write(path, lambda tmp: tmp.write_bytes(data), protect=protect)

    o3d = _open3d()
    # open3d's vector wrappers refuse read-only arrays (a Scan's are): hand them writable copies
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(v, dtype=np.float64)),
                                     o3d.utility.Vector3iVector(np.array(f, dtype=np.int32)))
    if colors is not None and ext != ".stl":
        mesh.vertex_colors = o3d.utility.Vector3dVector(np.array(colors, dtype=np.float64))
    if ext == ".stl":
        mesh.compute_triangle_normals()  # open3d refuses to write STL without them
    else:
        mesh.compute_vertex_normals()

    def _write(tmp):
        with _quiet_stdio():
            ok = o3d.io.write_triangle_mesh(str(tmp), mesh, write_ascii=False, write_vertex_normals=(ext != ".stl"),
                                            write_vertex_colors=colors is not None, write_triangle_uvs=False)
        if not ok:
            raise ScanWriteError(path, f"open3d could not write the {ext[1:].upper()} mesh")

    return atomic_write(path, _write, protect=protect)


def _glb_bytes(v, f, colors=None):
    """A minimal glTF 2.0 binary: one mesh, float32 positions (centred), optional COLOR_0, uint32 indices."""
    import json
    import struct

    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    pos = (v - centre).astype("<f4")
    blobs = [pos.tobytes(), f.astype("<u4").tobytes()]
    if colors is not None:
        blobs.append(np.asarray(colors, dtype="<f4").tobytes())
    views, offset = [], 0
    for i, b in enumerate(blobs):
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(b), "target": 34963 if i == 1 else 34962})
        offset += len(b) + (-len(b)) % 4
    accessors = [
        {"bufferView": 0, "componentType": 5126, "count": len(v), "type": "VEC3",
         "min": pos.min(axis=0).tolist(), "max": pos.max(axis=0).tolist()},
        {"bufferView": 1, "componentType": 5125, "count": int(f.size), "type": "SCALAR"},
    ]
    attributes = {"POSITION": 0}
    if colors is not None:
        accessors.append({"bufferView": 2, "componentType": 5126, "count": len(v), "type": "VEC3"})
        attributes["COLOR_0"] = 2
    gltf = {
        "asset": {"version": "2.0", "generator": "scanmend"},
        "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "translation": centre.tolist()}],
        "meshes": [{"primitives": [{"attributes": attributes, "indices": 1, "mode": 4}]}],
        "buffers": [{"byteLength": offset}], "bufferViews": views, "accessors": accessors,
    }
    js = json.dumps(gltf, separators=(",", ":")).encode()
    js += b" " * ((-len(js)) % 4)
    binary = b"".join(b + b"\0" * ((-len(b)) % 4) for b in blobs)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(js), b"JSON") + js
            + struct.pack("<I4s", len(binary), b"BIN\0") + binary)
