"""Meshes: OBJ read through trimesh, STL and OFF through open3d (STL's per-triangle vertices merged), and the mesh
writer: binary PLY through plyfile, GLB and OBJ through trimesh, STL through open3d.

Which library writes what, measured at 1 M vertices / 2 M triangles on the 2-core machine (see
``benchmarks/results/io.md`` for 10 M):

* OBJ: open3d writes coordinates with 6 significant digits (``%g``): a georeferenced vertex at y = 4 123 456.99 is
  written as ``4.12346e+06``, 2.76 m off. trimesh writes them with a fixed number of decimals (10 here: float64
  coordinates of a few million metres round-trip to the last bit, any coordinate to 1e-10), at about 2.3 times
  open3d's time (both format every number in Python/C++ text).
  open3d's OBJ reader parses coordinates as float32 (4 123 456.9876543209 came back as 4 123 457.0): OBJ is read by
  trimesh's loader, float64 and in the file's vertex order, in 2.2 s where open3d took 3.3 s (300 k vertices).
* STL: trimesh's writer took 4.3 s where open3d's takes under 0.5 s, and both write the float32 the format holds;
  trimesh's loader with its merge of duplicate vertices took 14.5 s: open3d stays for STL, and for OFF.
* GLB: trimesh (open3d's own GLB writer makes files its ASSIMP reader rejects: "Buffer view ... out of range").
"""

from __future__ import annotations

import io
import re
import warnings
from pathlib import Path
from typing import Iterable

import numpy as np

from .atomic import atomic_write
from .errors import ScanReadError, ScanWriteError, _as_attr, _as_points, _colors_u, _one_line
from .open3d_io import _open3d, _quiet_stdio
from .ply import _fan, _unit_colors, _write_ply

_OBJ_DIGITS = 10  # decimals of OBJ coordinates (see the module notes)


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


_RELATIVE_FACE = re.compile(rb"^f[ \t]+[^\n]*?(?:^|[ \t])-\d", re.M)


def _absolute_indices(data: bytes) -> bytes:
    """OBJ text with relative (negative) face indices made absolute: trimesh's loader keeps the file's vertex
    order only for absolute ones (pymeshlab's bunny10k_textured.obj, from 3ds Max, uses relative ones)."""
    out = []
    counts = {b"v": 0, b"vt": 0, b"vn": 0}
    for line in data.splitlines():
        head = line.split(None, 1)[0] if line.strip() else b""
        if head in counts:
            counts[head] += 1
        elif head == b"f":
            refs = []
            for ref in line.split()[1:]:
                parts = ref.split(b"/")
                for k, kind in enumerate((b"v", b"vt", b"vn")[:len(parts)]):
                    if parts[k].startswith(b"-"):
                        parts[k] = str(counts[kind] + 1 + int(parts[k])).encode()
                refs.append(b"/".join(parts))
            line = b"f " + b" ".join(refs)
        out.append(line)
    return b"\n".join(out) + b"\n"


def _read_obj(path):
    """OBJ through trimesh's loader (``load_obj``: the arrays, without building a Trimesh): float64 coordinates,
    the file's vertex order, vertex colours and normals when the file has them, polygons fanned into triangles."""
    import trimesh

    try:
        with open(path, "rb") as fh, warnings.catch_warnings():
            warnings.simplefilter("ignore")  # trimesh's texture code warns on files without texture coordinates
            data = fh.read()
            if _RELATIVE_FACE.search(data):
                data = _absolute_indices(data)
            loaded = trimesh.exchange.obj.load_obj(io.BytesIO(data), maintain_order=True, skip_materials=True)
        # a file of vertices only comes back as the arrays themselves, one with faces as {"geometry": {name: arrays}}
        parts = [loaded] if "vertices" in loaded else list((loaded.get("geometry") or {}).values())
        parts = [p for p in parts if isinstance(p, dict) and len(p.get("vertices", ()))]
        return _obj_fields(path, parts)
    except ScanReadError:
        raise
    except Exception as exc:  # IndexError for a face past the vertices, ValueError on junk numbers or faces
        raise ScanReadError(path, f"unreadable OBJ ({type(exc).__name__}: {_one_line(exc)})") from None


def _obj_fields(path, parts):
    if not parts:
        raise ScanReadError(path, "no points (unreadable or empty OBJ)")
    points, faces, at = [], [], 0
    for p in parts:
        v = np.asarray(p["vertices"], dtype=np.float64).reshape(-1, 3)
        f = np.asarray(p.get("faces", np.zeros((0, 3))), dtype=np.int64)
        if f.ndim == 2 and f.shape[1] > 3:  # quads (or larger): fans
            f = _fan(f.ravel(), np.full(len(f), f.shape[1]))
        if f.size and (f.ndim != 2 or f.shape[1] != 3):
            raise ScanReadError(path, f"corrupt OBJ: faces of {f.shape[-1]} vertices (at least 3 are needed)")
        points.append(v)
        faces.append(f.reshape(-1, 3) + at)
        at += len(v)
    out = {"points": np.concatenate(points), "faces": np.concatenate(faces)}
    for key, name in (("vertex_colors", "colors"), ("vertex_normals", "normals")):
        arrays = [p.get(key) for p in parts]
        if all(a is not None and len(a) == len(p["vertices"]) for a, p in zip(arrays, parts)):
            a = np.concatenate([np.asarray(a)[:, :3] for a in arrays])
            out[name] = _unit_colors(a) if name == "colors" else a.astype(np.float64)
    return out


def write_mesh(path, vertices, faces, *, colors=None, precision: str = "double", protect: Iterable = ()) -> Path:
    """Write a triangle mesh, atomically.

    Parameters
    ----------
    path : str or Path
        Extension ``.ply`` (binary, plyfile), ``.glb`` (glTF 2.0 binary, trimesh), ``.obj`` (trimesh: coordinates
        with 10 decimals) or ``.stl`` (binary, open3d).
    vertices : array_like, shape (V, 3), float64
    faces : array_like, shape (F, 3), int
        Indices into ``vertices``.
    colors : array_like, shape (V, 3) in [0, 1], optional
        Per-vertex colours (STL has none: ignored there).
    precision : {'double', 'float'}
        PLY vertex coordinate type. ``'float'`` halves the size and is lossless for float32 sources. STL is
        float32; GLB stores float32 positions relative to the bounding-box centre, which goes into the node's
        (double) transform, so georeferenced meshes keep sub-millimetre detail; its colours are 8-bit RGBA.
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
        dt = "f8" if precision == "double" else "f4"
        fields = [(k, dt, v[:, i]) for i, k in enumerate("xyz")]
        if colors is not None:
            c = _colors_u(path, colors, 255.0).astype(np.uint8)
            fields += [(k, "u1", c[:, i]) for i, k in enumerate(("red", "green", "blue"))]
        return atomic_write(path, lambda tmp: _write_ply(tmp, fields, len(v), faces=f), protect=protect)

    if ext in (".glb", ".obj"):
        rgba = None if colors is None else np.column_stack([_colors_u(path, colors, 255.0).astype(np.uint8),
                                                            np.full(len(v), 255, np.uint8)])
        return atomic_write(path, lambda tmp: _write_trimesh(tmp, ext, v, f, rgba), protect=protect)

    o3d = _open3d()
    # open3d's vector wrappers refuse read-only arrays (a Scan's are): hand them writable copies
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(v, dtype=np.float64)),
                                     o3d.utility.Vector3iVector(np.array(f, dtype=np.int32)))
    mesh.compute_triangle_normals()  # open3d refuses to write STL without them (STL has no colours)

    def _write(tmp):
        with _quiet_stdio():
            ok = o3d.io.write_triangle_mesh(str(tmp), mesh, write_ascii=False, write_vertex_normals=False,
                                            write_vertex_colors=False, write_triangle_uvs=False)
        if not ok:
            raise ScanWriteError(path, "open3d could not write the STL mesh")

    return atomic_write(path, _write, protect=protect)


def _write_trimesh(tmp, ext, v, f, rgba):
    """GLB or OBJ through trimesh (imported here: 0.4-0.5 s that only these formats pay)."""
    import trimesh

    if ext == ".obj":
        mesh = trimesh.Trimesh(vertices=v, faces=f, vertex_colors=rgba, process=False, validate=False)
        text = trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_texture=False,
                                               digits=_OBJ_DIGITS, header="written by scanmend")
        Path(tmp).write_text(text)
        return
    # glTF positions are float32: they are stored relative to the bounding-box centre, which goes into the node's
    # transform (float64 in the JSON), so a georeferenced mesh keeps its detail
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0)) if len(v) else np.zeros(3)
    mesh = trimesh.Trimesh(vertices=(v - centre).astype(np.float32), faces=f, vertex_colors=rgba, process=False,
                           validate=False)
    node = np.eye(4)
    node[:3, 3] = centre
    scene = trimesh.Scene()
    scene.add_geometry(mesh, transform=node)
    Path(tmp).write_bytes(trimesh.exchange.gltf.export_glb(scene, include_normals=False))
