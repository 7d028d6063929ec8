"""Every format scanmend writes, read back by other tools' readers (open3d, pymeshlab, laspy, trimesh, pyvista), and
the cases plyfile and trimesh are wrapped for (issue 16)."""

from __future__ import annotations

import datetime
import subprocess
import sys
from pathlib import Path

import laspy
import numpy as np
import pytest

from stages.load import (
    LAS_SYNTHETIC_DIM,
    ScanReadError,
    read_scan,
    write_las,
    write_las_points,
    write_mesh,
    write_points_ply,
)
from tests.conftest import REPO

RNG = np.random.default_rng(16)
GEO = np.array([512345.123456789, 4123456.987654321, 101.123456789])  # georeferenced: full float64 mantissa


def _o3d():
    import open3d as o3d

    return o3d


class _meshset:
    """pymeshlab's view of a file (the MeshSet kept alive: its meshes die with it)."""

    def __init__(self, path):
        import pymeshlab

        self.ms = pymeshlab.MeshSet()
        self.ms.load_new_mesh(str(path))

    def __getattr__(self, name):
        return getattr(self.ms.current_mesh(), name)


def _grid_mesh(k=7):
    x, y = np.meshgrid(np.arange(k, dtype=float), np.arange(k, dtype=float))
    v = np.column_stack([x.ravel(), y.ravel(), 0.1 * (x * y).ravel()]) + GEO + RNG.random((k * k, 3)) * 1e-6
    i = np.arange(k * k).reshape(k, k)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    return v, np.concatenate([np.c_[a, b, d], np.c_[a, d, c]]), RNG.integers(0, 256, (k * k, 3)) / 255.0


def _cloud(n=400):
    p = GEO + RNG.random((n, 3)) * 50.0
    return (p, RNG.integers(0, 256, (n, 3)) / 255.0, RNG.normal(size=(n, 3)),
            RNG.integers(0, 65536, n).astype(np.float64), (RNG.random(n) < 0.3).astype(np.uint8))


def test_points_ply_through_open3d_and_pymeshlab(tmp_path):
    p, colors, normals, intensity, synthetic = _cloud()
    f = write_points_ply(tmp_path / "p.ply", p, colors=colors, normals=normals, intensity=intensity,
                         synthetic=synthetic)
    t = _o3d().t.io.read_point_cloud(str(f))
    assert np.array_equal(t.point.positions.numpy(), p)  # double x, y, z: bit for bit
    assert np.array_equal(t.point.colors.numpy(), np.rint(colors * 255).astype(np.uint8))
    assert np.array_equal(t.point.normals.numpy(), normals.astype(np.float32))
    assert np.array_equal(t.point["intensity"].numpy().ravel(), intensity.astype(np.float32))
    assert np.array_equal(t.point["synthetic"].numpy().ravel(), synthetic)
    m = _meshset(f)
    assert m.vertex_number() == len(p) and np.array_equal(m.vertex_matrix(), p)
    s = read_scan(f)
    assert np.array_equal(s.points, p) and np.array_equal(s.synthetic, synthetic)
    assert np.array_equal(s.intensity, intensity)  # ushort-valued intensity: exact in the float written


def test_ply_mesh_through_open3d_and_pymeshlab(tmp_path):
    v, faces, colors = _grid_mesh()
    f = write_mesh(tmp_path / "m.ply", v, faces, colors=colors)
    o = _o3d().io.read_triangle_mesh(str(f))
    assert np.array_equal(np.asarray(o.vertices), v) and np.array_equal(np.asarray(o.triangles), faces)
    np.testing.assert_array_equal(np.asarray(o.vertex_colors), np.rint(colors * 255) / 255)
    m = _meshset(f)
    assert np.array_equal(m.vertex_matrix(), v) and np.array_equal(m.face_matrix(), faces)
    s = read_scan(f)
    assert np.array_equal(s.points, v) and np.array_equal(s.faces, faces)


def test_obj_keeps_georeferenced_coordinates(tmp_path):
    """open3d wrote OBJ coordinates with 6 significant digits (y = 4 123 456.99 as ``4.12346e+06``, metres off)
    and reads them as float32: trimesh writes 10 decimals and reads float64."""
    v, faces, colors = _grid_mesh()
    f = write_mesh(tmp_path / "m.obj", v, faces, colors=colors)
    s = read_scan(f)
    assert s.is_mesh and np.array_equal(s.faces, faces)
    np.testing.assert_allclose(s.points, v, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s.colors, np.rint(colors * 255) / 255, atol=1e-9)
    m = _meshset(f)  # MeshLab parses doubles too
    assert m.face_number() == len(faces)
    np.testing.assert_allclose(m.vertex_matrix(), v, rtol=0, atol=1e-9)
    o = _o3d().io.read_triangle_mesh(str(f))  # open3d: the same triangles (its vertex order, float32 coordinates)
    tri = np.asarray(o.vertices)[np.asarray(o.triangles)]
    np.testing.assert_allclose(tri, v[faces].astype(np.float32), rtol=0, atol=float(np.spacing(np.float32(GEO[1]))))


def test_obj_from_other_tools(tmp_path):
    f = tmp_path / "q.obj"
    f.write_text("# quads, normals, two objects\no a\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nvn 0 0 1\n"
                 "vn 0 0 1\nvn 0 0 1\nf 1//1 2//2 3//3 4//4\no b\nv 5 5 5\nv 6 5 5\nv 5 6 5\nvn 0 0 1\nvn 0 0 1\n"
                 "vn 0 0 1\nf 5//5 6//6 7//7\n")
    s = read_scan(f)
    assert s.n_points == 7 and len(s.faces) == 3
    assert np.array_equal(s.points[:4], [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    tri = {tuple(sorted(t)) for t in s.faces.tolist()}
    assert tri == {(0, 1, 2), (0, 2, 3), (4, 5, 6)}
    only_points = tmp_path / "p.obj"
    only_points.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 2 2\n")
    s = read_scan(only_points)
    assert s.n_points == 4 and s.faces is None
    bad = tmp_path / "b.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    with pytest.raises(ScanReadError, match=r"b.obj: unreadable OBJ \(IndexError: "):
        read_scan(bad)


def test_stl_through_open3d_and_pymeshlab(tmp_path):
    v, faces, _ = _grid_mesh()
    v = v - GEO  # STL holds float32: a local frame
    f = write_mesh(tmp_path / "m.stl", v, faces)
    o = _o3d().io.read_triangle_mesh(str(f))
    assert len(o.triangles) == len(faces)
    tri = np.asarray(o.vertices)[np.asarray(o.triangles)]
    assert np.array_equal(tri, v.astype(np.float32).astype(np.float64)[faces])
    m = _meshset(f)
    assert m.face_number() == len(faces)
    s = read_scan(f)
    assert s.n_points == len(v)
    assert np.array_equal(np.sort(s.points, axis=0), np.sort(v.astype(np.float32).astype(np.float64), axis=0))


def test_glb_through_trimesh_pyvista_open3d_pymeshlab(tmp_path):
    """The GLB (written by trimesh) opened by trimesh, pyvista (VTK), open3d (ASSIMP) and pymeshlab: centred float32
    positions plus the node's float64 translation put a georeferenced mesh back within float32's step of the
    centred coordinates."""
    import pyvista
    import trimesh

    v, faces, colors = _grid_mesh()
    f = write_mesh(tmp_path / "m.glb", v, faces, colors=colors)
    scene = trimesh.load(str(f))
    mesh = scene.to_geometry() if hasattr(scene, "to_geometry") else scene.dump(concatenate=True)
    np.testing.assert_allclose(mesh.vertices, v, rtol=0, atol=1e-5)
    assert np.array_equal(mesh.faces, faces)
    assert np.array_equal(mesh.visual.vertex_colors[:, :3], np.rint(colors * 255))
    blocks = pyvista.read(str(f))
    pv = blocks.combine() if isinstance(blocks, pyvista.MultiBlock) else blocks
    assert pv.n_points == len(v) and pv.n_cells == len(faces)
    step = float(np.spacing(np.float32(np.abs(v).max())))  # VTK keeps float32 points
    np.testing.assert_allclose(np.asarray(pv.points, dtype=np.float64), v, rtol=0, atol=step)
    o = _o3d().io.read_triangle_mesh(str(f))  # open3d's own GLB writer made files this reader rejected
    assert len(o.triangles) == len(faces)
    assert _meshset(f).face_number() == len(faces)


@pytest.mark.parametrize("ext", [".las", ".laz"])
def test_las_through_laspy(tmp_path, ext):
    p, colors, _, intensity, synthetic = _cloud()
    f = write_las_points(tmp_path / f"p{ext}", p, colors=colors, intensity=intensity, synthetic=synthetic,
                         creation_date=datetime.date(2024, 1, 1))
    las = laspy.read(str(f))
    np.testing.assert_allclose(np.column_stack([las.x, las.y, las.z]), p, rtol=0, atol=0.0005 + 1e-9)
    assert np.array_equal(np.asarray(las.intensity), intensity.astype(np.uint16))
    assert np.array_equal(np.asarray(las[LAS_SYNTHETIC_DIM]), synthetic)
    s = read_scan(f)
    extra = np.vstack([s.points, s.points[:5] + 0.25])
    out = write_las(tmp_path / f"o{ext}", s, extra, np.r_[s.synthetic, np.ones(5, np.uint8)])
    again = laspy.read(str(out))
    assert np.array_equal(np.asarray(again.X)[:len(p)], np.asarray(las.X))  # the input's records, bit for bit
    assert np.array_equal(np.asarray(again.synthetic)[len(p):], np.ones(5))


def test_binary_ply_read_does_not_import_open3d(tmp_path):
    v, faces, colors = _grid_mesh()
    pts = write_points_ply(tmp_path / "p.ply", v, colors=colors)
    mesh = write_mesh(tmp_path / "m.ply", v, faces)
    code = ("import sys; from stages.load import read_scan; "
            f"read_scan({str(pts)!r}); read_scan({str(mesh)!r}); "
            "assert 'open3d' not in sys.modules and 'trimesh' not in sys.modules, 'imported'")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_ply_bytes_as_before(tmp_path):
    """plyfile writes the header and vertices byte for byte as the hand-written writer did (one header line a
    property, ``comment written by scanmend``), and the faces packed as before: outputs stay identical."""
    v, faces, colors = _grid_mesh(k=3)
    c = np.rint(colors * 255).astype(np.uint8)
    head = ("ply\nformat binary_little_endian 1.0\ncomment written by scanmend\nelement vertex 9\n"
            "property double x\nproperty double y\nproperty double z\n"
            "property uchar red\nproperty uchar green\nproperty uchar blue\n")
    rec = np.empty(9, dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    rec["x"], rec["y"], rec["z"], rec["r"], rec["g"], rec["b"] = *v.T, *c.T
    frec = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    frec["n"], frec["v"] = 3, faces
    mesh = write_mesh(tmp_path / "m.ply", v, faces, colors=colors)
    assert mesh.read_bytes() == (head + f"element face {len(faces)}\nproperty list uchar int vertex_indices\n"
                                 "end_header\n").encode() + rec.tobytes() + frec.tobytes()
    pts = write_points_ply(tmp_path / "p.ply", v, colors=colors)
    assert pts.read_bytes() == (head + "end_header\n").encode() + rec.tobytes()


def _poly_ply(binary):
    verts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0.5, 1.5, 0], [0, 1, 0], [2, 0, 0]], dtype=np.float32)
    faces = [[0, 1, 2, 3, 4], [1, 5, 2], [0, 1, 2, 4]]
    head = (f"ply\nformat {'binary_little_endian' if binary else 'ascii'} 1.0\nelement vertex 6\n"
            "property float x\nproperty float y\nproperty float z\nelement face 3\n"
            "property list uchar int vertex_indices\nend_header\n").encode()
    if not binary:
        return head + "".join(" ".join(map(str, r)) + "\n" for r in verts.tolist()).encode() + "".join(
            f"{len(f)} {' '.join(map(str, f))}\n" for f in faces).encode()
    return head + verts.astype("<f4").tobytes() + b"".join(
        np.array([len(f)], "u1").tobytes() + np.array(f, "<i4").tobytes() for f in faces)


@pytest.mark.parametrize("binary", [True, False], ids=["binary", "ascii"])
def test_polygon_faces_become_open3d_triangles(tmp_path, binary):
    """plyfile reads polygons of any size; they are fanned into triangles, the ones open3d's reader makes of
    these convex polygons."""
    f = tmp_path / "poly.ply"
    f.write_bytes(_poly_ply(binary))
    s = read_scan(f)
    ref = np.asarray(_o3d().io.read_triangle_mesh(str(f)).triangles)
    assert np.array_equal(s.faces, ref) and len(s.faces) == 3 + 1 + 2


def test_ply_header_comments_may_be_non_ascii(tmp_path):
    """plyfile refuses any non-ASCII header byte; a comment of another tool (a file name, say) is skipped as
    before, while a property name that is not ASCII stays a header error."""
    v = _grid_mesh(k=3)[0]
    f = write_points_ply(tmp_path / "p.ply", v)
    f.write_bytes(f.read_bytes().replace(b"comment written by scanmend", "comment TextureFile Jürgen.jpg".encode()))
    assert np.array_equal(read_scan(f).points, v)
    g = tmp_path / "g.ply"
    g.write_bytes(f.read_bytes().replace(b"property double y", "property double ÿ".encode("latin-1")))
    with pytest.raises(ScanReadError, match=r"g.ply: bad PLY header \(non-ASCII bytes in 'property double \ufffd'\)$"):
        read_scan(g)


@pytest.mark.parametrize("body, cause", [
    (b"0 0 0\n1 x 0\n0 1 0\n", "corrupt PLY: vertex 1: 'x' is not a float ('y')"),
    (b"0 0 0\n1 0 0\n0 1 0\n3 0 1\n", "corrupt PLY: face 0: list 'vertex_indices' has fewer values than its count"),
    (b"0 0 0\n1 0 0\n0 1 0\n3 0 1 2 2\n", "corrupt PLY: face 0 has more values than its properties take"),
    (b"0 0 0\n1 0 0\n0 1 0\n4 0 1 2 -1\n", "corrupt PLY: face 0 references vertex -1 but there are 3 vertices"),
], ids=["value", "short_list", "long_row", "polygon_index"])
def test_ascii_ply_bad_rows(tmp_path, body, cause):
    f = tmp_path / "a.ply"
    f.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                  + (b"element face 1\nproperty list uchar int vertex_indices\n" if body.count(b"\n") > 3 else b"")
                  + b"end_header\n" + body)
    with pytest.raises(ScanReadError) as ei:
        read_scan(f)
    assert str(ei.value) == f"{f}: {cause}"


@pytest.mark.parametrize("line, header, cause", [
    (b"property float z", b"property flot z", "bad PLY header (line 6, 'property flot z': unknown property type 'flot')"),
    (b"format ascii 1.0", b"format ascii 2.0", "bad PLY header (line 2, 'format ascii 2.0': expected version '1.0')"),
    (b"element vertex 3", b"element vertex -3", "bad PLY header (element 'vertex' has a negative count)"),
], ids=["type", "version", "count"])
def test_ply_header_errors(tmp_path, line, header, cause):
    good = (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
            b"end_header\n0 0 0\n1 0 0\n0 1 0\n")
    f = tmp_path / "h.ply"
    f.write_bytes(good.replace(line, header))
    with pytest.raises(ScanReadError) as ei:
        read_scan(f)
    assert str(ei.value) == f"{f}: {cause}"


def test_big_endian_ascii_and_binary_agree(tmp_path):
    """The same cloud as ASCII, little- and big-endian binary: read alike (ushort intensity, uchar colours)."""
    n = 50
    p = RNG.random((n, 3)).astype(np.float32) * 100
    rgb = RNG.integers(0, 256, (n, 3))
    inten = RNG.integers(0, 65536, n)
    props = ("property float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\n"
             "property uchar blue\nproperty ushort intensity\n")
    dt = [("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("intensity", "u2")]
    scans = []
    for fmt, order in (("ascii", None), ("binary_little_endian", "<"), ("binary_big_endian", ">")):
        head = f"ply\nformat {fmt} 1.0\nelement vertex {n}\n{props}end_header\n".encode()
        if order is None:
            body = "".join(f"{x!r} {y!r} {z!r} {r} {g} {b} {i}\n" for (x, y, z), (r, g, b), i
                           in zip(p.tolist(), rgb.tolist(), inten.tolist())).encode()
        else:
            rec = np.empty(n, dtype=[(k, order + t) for k, t in dt])
            rec["x"], rec["y"], rec["z"] = p.T
            rec["red"], rec["green"], rec["blue"] = rgb.T
            rec["intensity"] = inten
            body = rec.tobytes()
        f = tmp_path / f"{fmt}.ply"
        f.write_bytes(head + body)
        scans.append(read_scan(f))
    for s in scans:
        assert np.array_equal(s.points, p.astype(np.float64)) and np.array_equal(s.intensity, inten)
        assert np.array_equal(s.colors, rgb / 255.0)


def test_pyproject_names_the_libraries():
    text = (Path(REPO) / "pyproject.toml").read_text()
    assert '"plyfile>=' in text and '"trimesh>=' in text
