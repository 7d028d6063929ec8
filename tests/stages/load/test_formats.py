"""Tests for stages/load/ (scan I/O): round trips of every format, exact error messages, atomic writes."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import laspy
import numpy as np
import pytest

import stages.load.read
from stages.load import LAS_SYNTHETIC_DIM, atomic_path, open3d_io, ply
from stages.load import (
    SUPPORTED_EXTENSIONS,
    ScanReadError,
    ScanWriteError,
    atomic_write,
    read_scan,
    write_las,
    write_las_points,
    write_mesh,
    write_points_ply,
)

RNG = np.random.default_rng(1234)


def _cloud(n=500, offset=(0.0, 0.0, 0.0)):
    xy = RNG.random((n, 2)) * 10.0
    z = np.sin(xy[:, 0]) * np.cos(xy[:, 1])
    return np.column_stack([xy, z]) + np.asarray(offset)


def _sha(p):
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


def _msg(path, cause):
    return f"{path}: {cause}"


def _read_error(path) -> str:
    with pytest.raises(ScanReadError) as ei:
        read_scan(path)
    msg = str(ei.value)
    assert "\n" not in msg
    return msg


def _o3d():
    import open3d as o3d

    return o3d


# ---------------------------------------------------------------------------------------------------------------
# PLY points
# ---------------------------------------------------------------------------------------------------------------


def test_ply_round_trip_bit_exact_with_attributes(tmp_path):
    p = _cloud(800, offset=(5e5, 4e6, 100.0)) + RNG.random((800, 3)) * 1e-7  # full float64 mantissa
    colors = RNG.integers(0, 256, (800, 3)) / 255.0
    normals = RNG.normal(size=(800, 3))
    intensity = RNG.random(800) * 4000
    synthetic = (RNG.random(800) > 0.7).astype(np.uint8)
    f = tmp_path / "a.ply"
    write_points_ply(f, p, colors=colors, normals=normals, intensity=intensity, synthetic=synthetic)
    before = _sha(f)
    s = read_scan(f)
    assert _sha(f) == before  # reading never touches the file
    assert s.points.dtype == np.float64 and np.array_equal(s.points, p)
    np.testing.assert_allclose(s.colors, colors, atol=1e-12)
    np.testing.assert_allclose(s.normals, normals.astype(np.float32))
    np.testing.assert_allclose(s.intensity, intensity.astype(np.float32))
    assert s.synthetic.dtype == np.uint8 and np.array_equal(s.synthetic, synthetic)
    assert s.faces is None and not s.is_mesh and s.format == "ply" and s.source == f and s.las is None


def test_ply_points_only(tmp_path):
    p = _cloud(10)
    f = tmp_path / "p.ply"
    write_points_ply(f, p)
    s = read_scan(f)
    assert np.array_equal(s.points, p)
    assert s.colors is None and s.normals is None and s.intensity is None and s.synthetic is None


def _other_tool_ply(path, order, coords, n=300):
    """A binary point PLY as other tools write them: an element before the vertices, colours, normals and an
    intensity under another name; ``coords`` the PLY types of x, y, z."""
    types = {"float": "f4", "double": "f8"}
    fields = [("x", coords[0]), ("y", coords[1]), ("z", coords[2]), ("red", "uchar"), ("green", "uchar"),
              ("blue", "uchar"), ("nx", "float"), ("ny", "float"), ("nz", "float"), ("scalar_intensity", "ushort")]
    rec = np.zeros(n, dtype=[(k, order + types.get(t, {"uchar": "u1", "ushort": "u2"}.get(t, ""))) for k, t in fields])
    for k in ("x", "y", "z", "nx", "ny", "nz"):
        rec[k] = RNG.normal(size=n) * 50
    for k in ("red", "green", "blue"):
        rec[k] = RNG.integers(0, 256, n)
    rec["scalar_intensity"] = RNG.integers(0, 65535, n)
    fmt = "binary_little_endian" if order == "<" else "binary_big_endian"
    props = "".join(f"property {t} {k}\n" for k, t in fields)
    path.write_bytes(f"ply\nformat {fmt} 1.0\ncomment from another tool\nelement camera 1\nproperty double cx\n"
                     f"property double cy\nelement vertex {n}\n{props}end_header\n".encode()
                     + np.arange(2, dtype=order + "f8").tobytes() + rec.tobytes())
    return rec


@pytest.mark.parametrize("order", ["<", ">"])
@pytest.mark.parametrize("coord", ["float", "double"])
def test_binary_ply_numpy_reader_matches_open3d(tmp_path, order, coord):
    """Binary point PLYs are read with numpy (no open3d import); on files another tool could write, points,
    colours and normals are open3d's own reader's, and the ushort intensity (which open3d 0.20 drops) is kept."""
    f = tmp_path / "other.ply"
    rec = _other_tool_ply(f, order, (coord,) * 3)
    ours = ply._read_ply(f)
    ref = open3d_io._open3d().t.io.read_point_cloud(str(f))
    np.testing.assert_array_equal(ours["points"], ref.point.positions.numpy().astype(np.float64))
    np.testing.assert_array_equal(ours["colors"], ply._unit_colors(ref.point.colors.numpy()))
    np.testing.assert_array_equal(ours["normals"], ref.point.normals.numpy())
    assert "scalar_intensity" not in ref.point
    np.testing.assert_array_equal(ours["intensity"], rec["scalar_intensity"])
    s = read_scan(f)
    assert s.n_points == 300 and s.points.dtype == np.float64 and s.normals.dtype.isnative


def test_binary_ply_mixed_coordinate_types(tmp_path):
    """float x, y with double z (a legal PLY): read exactly.  (open3d 0.20's tensor reader returns z wrong here:
    0.0 or the bytes read as float — one more reason not to hand it these files.)"""
    f = tmp_path / "mixed.ply"
    rec = _other_tool_ply(f, "<", ("float", "float", "double"))
    s = read_scan(f)
    np.testing.assert_array_equal(s.points, np.column_stack([rec["x"], rec["y"], rec["z"]]).astype(np.float64))


def test_binary_ply_without_coordinates(tmp_path):
    f = tmp_path / "noxyz.ply"
    f.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float a\nproperty float b\n"
                  b"end_header\n" + np.zeros(8, "<f4").tobytes())
    with pytest.raises(ScanReadError, match=r"noxyz.ply: no points \(the PLY vertex element has no x, y, z "
                                            r"properties\)$"):
        read_scan(f)


def test_ply_property_declared_twice(tmp_path):
    f = tmp_path / "dup.ply"
    f.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float x\n"
                  b"property float z\nend_header\n" + np.zeros(9, "<f4").tobytes())
    with pytest.raises(ScanReadError, match=r"dup.ply: bad PLY header \(property 'x' declared twice in element "
                                            r"'vertex'\)$"):
        read_scan(f)


def test_ascii_ply_from_other_tool(tmp_path):
    f = tmp_path / "ascii.ply"
    rows = "\n".join(f"{i} {i * 2} {i * 3} {i * 10}" for i in range(5))
    f.write_text("ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
                 f"property float scalar_intensity\nend_header\n{rows}\n")
    s = read_scan(f)
    assert s.n_points == 5 and np.array_equal(s.points[:, 1], np.arange(5) * 2.0)
    assert np.array_equal(s.intensity, np.arange(5) * 10.0)


# ---------------------------------------------------------------------------------------------------------------
# open3d cloud formats
# ---------------------------------------------------------------------------------------------------------------


def test_xyz_round_trip(tmp_path):
    p = _cloud(200)
    f = tmp_path / "a.xyz"
    np.savetxt(f, p, fmt="%.17g")
    s = read_scan(f)
    assert np.array_equal(s.points, p) and s.format == "xyz"


def test_pts_with_intensity_and_colors(tmp_path):
    p = _cloud(100)
    rgb = RNG.integers(0, 256, (100, 3))
    f = tmp_path / "a.pts"
    with open(f, "w") as fh:
        fh.write("100\n")
        for q, c in zip(p, rgb):
            fh.write(f"{q[0]:.17g} {q[1]:.17g} {q[2]:.17g} 5 {c[0]} {c[1]} {c[2]}\n")
    s = read_scan(f)
    np.testing.assert_allclose(s.points, p, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.colors, rgb / 255.0, atol=1e-9)


def test_pcd_round_trip_colors_normals(tmp_path):
    o3d = _o3d()
    p = _cloud(300)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    pc.colors = o3d.utility.Vector3dVector(RNG.random((300, 3)))
    pc.normals = o3d.utility.Vector3dVector(RNG.normal(size=(300, 3)))
    f = tmp_path / "a.pcd"
    assert o3d.io.write_point_cloud(str(f), pc, write_ascii=False)
    s = read_scan(f)
    np.testing.assert_allclose(s.points, p, atol=1e-5)  # PCD stores float32
    np.testing.assert_allclose(s.colors, np.asarray(pc.colors), atol=1 / 255)
    assert s.normals is not None and s.format == "pcd"


# ---------------------------------------------------------------------------------------------------------------
# LAS / LAZ
# ---------------------------------------------------------------------------------------------------------------


def _make_las(path, n=1000, point_format=3, offsets=(5e5, 4e6, 100.0), scale=0.001, colors8=False):
    hdr = laspy.LasHeader(point_format=point_format, version="1.2" if point_format <= 3 else "1.4")
    hdr.offsets = list(offsets)
    hdr.scales = [scale] * 3
    las = laspy.LasData(hdr)
    X = RNG.integers(-2_000_000, 2_000_000, (n, 3))
    las.X, las.Y, las.Z = X[:, 0], X[:, 1], X[:, 2]
    las.intensity = RNG.integers(0, 65535, n)
    las.classification = RNG.integers(0, 10, n)
    las.synthetic = (np.arange(n) % 5 == 0).astype(np.uint8)  # LAS's own flag: must survive untouched
    if point_format in (1, 3, 6, 7, 8):
        las.gps_time = RNG.random(n) * 1e5
    if point_format in (2, 3, 7, 8):
        top = 255 if colors8 else 65535
        las.red, las.green, las.blue = (RNG.integers(0, top + 1, n) for _ in range(3))
    las.write(str(path))
    return X


@pytest.mark.parametrize("ext", [".las", ".laz"])
def test_las_georeferenced_exact(tmp_path, ext):
    f = tmp_path / f"geo{ext}"
    X = _make_las(f)
    before = _sha(f)
    s = read_scan(f)
    assert _sha(f) == before
    ref = X * 0.001 + np.array([5e5, 4e6, 100.0])
    assert np.array_equal(s.points, ref)  # exactly the file's X*scale+offset, in float64
    assert s.format == ext[1:] and s.intensity is not None and s.colors is not None
    assert s.synthetic is None  # LAS's classification flag is not scanmend's mark
    assert s.las["point_format"] == 3 and s.las["version"] == "1.2"
    assert np.array_equal(s.las["scales"], [0.001] * 3) and np.array_equal(s.las["offsets"], [5e5, 4e6, 100.0])
    assert s.las["compressed"] == (ext == ".laz") and s.las["color_scale"] == 65535.0


@pytest.mark.parametrize("ext", [".las", ".laz"])
def test_write_las_keeps_records_and_appends(tmp_path, ext):
    f = tmp_path / f"in{ext}"
    _make_las(f, n=700)
    s = read_scan(f)
    m = 40
    new = s.points[:m] + 0.25
    pts = np.vstack([s.points, new])
    syn = np.r_[np.zeros(s.n_points, np.uint8), np.ones(m, np.uint8)]
    cols = np.vstack([s.colors, np.full((m, 3), 0.5)])
    inten = np.r_[s.intensity, np.full(m, 123.0)]
    out = tmp_path / f"out{ext}"
    write_las(out, s, pts, syn, colors=cols, intensity=inten)
    r = laspy.read(str(out))
    o = laspy.read(str(f))
    assert r.header.are_points_compressed == (ext == ".laz")
    assert r.header.point_format.id == o.header.point_format.id
    assert np.array_equal(r.header.scales, o.header.scales) and np.array_equal(r.header.offsets, o.header.offsets)
    for name in o.points.array.dtype.names:  # original records bit for bit
        assert np.array_equal(r.points.array[name][: s.n_points], o.points.array[name]), name
    assert LAS_SYNTHETIC_DIM in r.point_format.extra_dimension_names
    assert np.array_equal(np.asarray(r[LAS_SYNTHETIC_DIM]), syn)
    assert np.asarray(r.synthetic)[s.n_points:].all()  # standard flag raised on new points
    assert np.all(np.asarray(r.intensity)[s.n_points:] == 123)
    assert np.all(np.asarray(r.red)[s.n_points:] == 32768)
    back = read_scan(out)
    np.testing.assert_allclose(back.points[s.n_points:], new, rtol=0, atol=0.0005 + 1e-9)
    assert np.array_equal(back.points[: s.n_points], s.points)
    assert np.array_equal(back.synthetic, syn)
    # A repaired file can be repaired again (the extra dimension is not added twice).
    out2 = tmp_path / f"out2{ext}"
    write_las(out2, back, back.points, back.synthetic)
    assert list(laspy.read(str(out2)).point_format.extra_dimension_names) == [LAS_SYNTHETIC_DIM]


def test_las_8bit_colors(tmp_path):
    f = tmp_path / "c8.las"
    _make_las(f, n=100, colors8=True)
    s = read_scan(f)
    assert s.las["color_scale"] == 255.0 and s.colors.max() <= 1.0
    o = laspy.read(str(f))
    np.testing.assert_allclose(s.colors[:, 0], np.asarray(o.red) / 255.0)


def test_las_point_format_6(tmp_path):
    f = tmp_path / "pf6.las"
    _make_las(f, n=100, point_format=6, offsets=(1e6, 1e6, 0.0), scale=0.01)
    s = read_scan(f)
    assert s.colors is None and s.las["point_format"] == 6
    out = tmp_path / "pf6_out.las"
    write_las(out, s, np.vstack([s.points, s.points[:3] + 1]), np.r_[np.zeros(100, np.uint8), np.ones(3, np.uint8)])
    assert read_scan(out).n_points == 103


def test_write_las_refuses_moved_rows_and_input(tmp_path):
    f = tmp_path / "in.las"
    _make_las(f, n=50)
    s = read_scan(f)
    moved = s.points.copy()
    moved[3] += 1.0
    out = tmp_path / "o.las"
    with pytest.raises(ScanWriteError) as ei:
        write_las(out, s, moved, np.zeros(50, np.uint8))
    assert str(ei.value) == _msg(out, "1 of the first 50 rows differ from the input points "
                                      "(write_las keeps original records unchanged)")
    with pytest.raises(ScanWriteError) as ei:
        write_las(f, s, s.points, np.zeros(50, np.uint8))
    assert str(ei.value) == _msg(f, "refusing to overwrite the input file")
    far = np.vstack([s.points, [[1e12, 0, 0]]])
    with pytest.raises(ScanWriteError) as ei:
        write_las(out, s, far, np.zeros(51, np.uint8))
    assert str(ei.value) == _msg(out, "coordinates out of range for the LAS scale/offset (int32 overflow)")
    ply = tmp_path / "p.ply"
    write_points_ply(ply, s.points)
    with pytest.raises(ScanWriteError) as ei:
        write_las(out, read_scan(ply), s.points, np.zeros(50, np.uint8))
    assert str(ei.value) == _msg(out, "the input scan was not read from a LAS/LAZ file (no las data)")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.las", "p.ply"]


# ---------------------------------------------------------------------------------------------------------------
# E57
# ---------------------------------------------------------------------------------------------------------------


def test_e57_round_trip_with_pose(tmp_path):
    import pye57

    p = _cloud(400)
    f = tmp_path / "a.e57"
    e = pye57.E57(str(f), mode="w")
    data = {"cartesianX": p[:, 0], "cartesianY": p[:, 1], "cartesianZ": p[:, 2],
            "intensity": RNG.random(400), "colorRed": RNG.integers(0, 256, 400).astype(np.uint8),
            "colorGreen": np.full(400, 10, np.uint8), "colorBlue": np.full(400, 255, np.uint8)}
    # A pose: 90 degrees about z (quaternion w, x, y, z), then a translation.
    q = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    e.write_scan_raw(data, rotation=q, translation=np.array([100.0, 200.0, 3.0]))
    e.close()
    s = read_scan(f)
    expect = np.column_stack([-p[:, 1], p[:, 0], p[:, 2]]) + [100.0, 200.0, 3.0]
    np.testing.assert_allclose(s.points, expect, atol=1e-9)
    np.testing.assert_allclose(s.intensity, data["intensity"], atol=1e-6)
    np.testing.assert_allclose(s.colors[:, 0], data["colorRed"] / 255.0)
    assert s.format == "e57"


# ---------------------------------------------------------------------------------------------------------------
# Meshes
# ---------------------------------------------------------------------------------------------------------------


def _grid_mesh(k=6, offset=(0.0, 0.0, 0.0)):
    x, y = np.meshgrid(np.arange(k, dtype=float), np.arange(k, dtype=float))
    v = np.column_stack([x.ravel(), y.ravel(), (x * y).ravel() * 0.1]) + np.asarray(offset)
    f = []
    for i in range(k - 1):
        for j in range(k - 1):
            a = i * k + j
            f += [[a, a + 1, a + k + 1], [a, a + k + 1, a + k]]
    return v, np.array(f)


@pytest.mark.parametrize("ext", [".ply", ".obj", ".stl", ".glb"])
def test_mesh_write_and_read_back(tmp_path, ext):
    import pymeshlab

    v, f = _grid_mesh(offset=(1000.0, 2000.0, 10.0))
    colors = RNG.random((len(v), 3))
    out = tmp_path / f"m{ext}"
    write_mesh(out, v, f, colors=colors)
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(out))
    assert ms.current_mesh().vertex_number() == len(v) and ms.current_mesh().face_number() == len(f)
    m = _o3d().io.read_triangle_mesh(str(out))
    assert len(m.triangles) == len(f)
    if ext == ".glb":  # not a read format of scanmend; check open3d's view of the geometry
        m.remove_duplicated_vertices()
        got = np.asarray(m.vertices)
        assert len(got) == len(v)
        np.testing.assert_allclose(np.sort(got, axis=0), np.sort(v, axis=0), atol=1e-3)
        return
    s = read_scan(out)
    assert s.is_mesh and s.n_points == len(v) and s.faces.shape == f.shape and s.faces.dtype == np.int64
    # Same triangles, as vertex positions (STL reorders vertices when merging duplicates).
    tri_in = np.sort(np.round(v[f], 3).reshape(len(f), -1), axis=0)
    tri_out = np.sort(np.round(s.points[s.faces], 3).reshape(len(f), -1), axis=0)
    assert np.array_equal(tri_in, tri_out)
    if ext == ".ply":
        assert np.array_equal(s.points, v) and np.array_equal(s.faces, f)
        np.testing.assert_allclose(s.colors, np.rint(colors * 255) / 255)
    if ext == ".obj":
        assert s.colors is not None


def test_ply_mesh_float_precision(tmp_path):
    v, f = _grid_mesh()
    out = tmp_path / "f.ply"
    write_mesh(out, v.astype(np.float32), f, precision="float")
    write_mesh(tmp_path / "d.ply", v, f)
    assert out.stat().st_size < (tmp_path / "d.ply").stat().st_size - 12 * len(v) + 100
    assert np.array_equal(read_scan(out).points, v.astype(np.float32).astype(np.float64))


def test_off_mesh(tmp_path):
    f = tmp_path / "a.off"
    f.write_text("OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 1\n3 0 1 2\n3 0 2 3\n")
    s = read_scan(f)
    assert s.is_mesh and s.n_points == 4 and np.array_equal(s.faces, [[0, 1, 2], [0, 2, 3]])


def test_stl_merges_duplicate_vertices(tmp_path):
    v, f = _grid_mesh(k=4)
    out = tmp_path / "a.stl"
    write_mesh(out, v, f)
    assert len(_o3d().io.read_triangle_mesh(str(out)).vertices) > len(v)  # as stored: duplicated
    assert read_scan(out).n_points == len(v)  # merged


def test_write_mesh_errors(tmp_path):
    v, f = _grid_mesh(k=3)
    out = tmp_path / "m.fbx"
    with pytest.raises(ScanWriteError) as ei:
        write_mesh(out, v, f)
    assert str(ei.value) == _msg(out, "unsupported mesh extension '.fbx' (supported: .glb, .obj, .ply, .stl)")
    out = tmp_path / "m.ply"
    with pytest.raises(ScanWriteError) as ei:
        write_mesh(out, v, f + 100)
    assert str(ei.value) == _msg(out, f"faces reference vertex {int(f.max()) + 100} but there are only 9 vertices")
    with pytest.raises(ScanWriteError) as ei:
        write_mesh(out, v, f, colors=np.full((9, 3), 2.0))
    assert str(ei.value) == _msg(out, "colors must lie in [0, 1]")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------------------------
# Bad inputs: exact messages
# ---------------------------------------------------------------------------------------------------------------


def test_supported_extensions():
    assert SUPPORTED_EXTENSIONS == (".e57", ".las", ".laz", ".obj", ".off", ".pcd", ".ply", ".pts", ".stl", ".xyz")


def test_missing_directory_unsupported_empty(tmp_path):
    f = tmp_path / "nope.ply"
    assert _read_error(f) == _msg(f, "file not found")
    d = tmp_path / "x.ply"
    d.mkdir()
    assert _read_error(d) == _msg(d, "is a directory")
    u = tmp_path / "a.foo"
    u.write_text("1 2 3\n")
    assert _read_error(u) == _msg(u, "unsupported extension '.foo' (supported: .e57, .las, .laz, .obj, .off, "
                                     ".pcd, .ply, .pts, .stl, .xyz)")
    n = tmp_path / "noext"
    n.write_text("1 2 3\n")
    assert _read_error(n).startswith(_msg(n, "unsupported extension none (supported: "))
    for ext in SUPPORTED_EXTENSIONS:
        e = tmp_path / f"empty{ext}"
        e.write_bytes(b"")
        assert _read_error(e) == _msg(e, "file is empty")


def test_extension_case_insensitive(tmp_path):
    f = tmp_path / "UP.PLY"
    write_points_ply(f, _cloud(5))
    assert read_scan(f).format == "ply"


def deny_open(monkeypatch, path):
    """Make every open() of ``path`` raise PermissionError (EACCES), as it does for a chmod 000 file unless one is
    root (or for root on a root-squashed mount): the unreadable case, testable whoever runs the tests. Other paths
    and file descriptors open as usual."""
    import builtins
    import errno
    import io

    real_open, locked = builtins.open, Path(path).resolve()

    def guarded(file, *args, **kwargs):
        if isinstance(file, (str, bytes, os.PathLike)) and Path(os.fsdecode(file)).resolve() == locked:
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), os.fsdecode(file))
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", guarded)
    monkeypatch.setattr(io, "open", guarded)


def test_permission_denied(tmp_path, monkeypatch):
    f = tmp_path / "locked.ply"
    write_points_ply(f, _cloud(5))
    if not (hasattr(os, "geteuid") and os.geteuid() == 0):  # root reads a chmod 000 file
        f.chmod(0)
        try:
            assert _read_error(f) == _msg(f, "permission denied")
        finally:
            f.chmod(0o644)
    # whoever runs this: os.access says yes (as for root), the open call is refused
    assert os.access(f, os.R_OK)
    deny_open(monkeypatch, f)
    with pytest.raises(PermissionError):
        open(f, "rb")
    assert _read_error(f) == _msg(f, "permission denied")


def test_random_bytes(tmp_path):
    junk = RNG.integers(0, 256, 4096, dtype=np.uint8).tobytes()
    f = tmp_path / "junk.ply"
    f.write_bytes(junk)
    assert _read_error(f) == _msg(f, "not a PLY file (missing 'ply' magic line)")
    f = tmp_path / "junk.las"
    f.write_bytes(junk)
    assert _read_error(f).startswith(_msg(f, "not a readable LAS/LAZ file ("))
    f = tmp_path / "junk.laz"
    f.write_bytes(junk)
    assert _read_error(f).startswith(_msg(f, "not a readable LAS/LAZ file ("))
    f = tmp_path / "junk.e57"
    f.write_bytes(junk)
    assert _read_error(f).startswith(_msg(f, "not a readable E57 file ("))
    for ext, name in ((".pcd", "PCD"), (".obj", "OBJ"), (".stl", "STL"), (".off", "OFF")):
        f = tmp_path / f"junk{ext}"
        f.write_bytes(junk)
        msg = _read_error(f)
        assert msg in (_msg(f, f"no points (unreadable or empty {name})"),
                       _msg(f, "0 points, at least 3 are needed")), msg


def test_text_junk_xyz(tmp_path):
    f = tmp_path / "words.xyz"
    f.write_text("hello world\nthis is not a point cloud\n")
    assert _read_error(f) == _msg(f, "no points (unreadable or empty XYZ)")


def test_truncated_and_lying_ply(tmp_path):
    f = tmp_path / "full.ply"
    write_points_ply(f, _cloud(100))  # 100 vertices x 24 bytes
    data = f.read_bytes()
    t = tmp_path / "trunc.ply"
    t.write_bytes(data[:-1000])
    assert _read_error(t) == _msg(t, "truncated PLY: header declares 100 vertex (2400 bytes) but only 1400 bytes "
                                     "follow")
    more = tmp_path / "more.ply"  # header claims more points than the data holds
    more.write_bytes(data.replace(b"element vertex 100", b"element vertex 200"))
    assert _read_error(more) == _msg(more, "truncated PLY: header declares 200 vertex (4800 bytes) but only 2400 "
                                           "bytes follow")
    fewer = tmp_path / "fewer.ply"  # header claims fewer: the rest would be silently dropped
    fewer.write_bytes(data.replace(b"element vertex 100", b"element vertex 50 "))
    msg = _read_error(fewer)
    assert msg.startswith(_msg(fewer, "PLY header declares 50 vertex (1200 bytes) but ")), msg
    hdr_only = tmp_path / "hdr.ply"
    hdr_only.write_bytes(data[: data.index(b"end_header")])
    assert _read_error(hdr_only) == _msg(hdr_only, "bad PLY header (no end_header line)")


def test_truncated_mesh_ply(tmp_path):
    v, f = _grid_mesh(k=10)
    out = tmp_path / "m.ply"
    write_mesh(out, v, f)
    t = tmp_path / "t.ply"
    t.write_bytes(out.read_bytes()[:-500])
    assert _read_error(t).startswith(_msg(t, "truncated PLY: header declares 100 vertex, 162 face ("))


def test_too_few_and_non_finite(tmp_path):
    f = tmp_path / "two.ply"
    write_points_ply(f, _cloud(2))
    assert _read_error(f) == _msg(f, "2 points, at least 3 are needed")
    z = tmp_path / "zero.ply"
    write_points_ply(z, np.zeros((0, 3)))
    assert _read_error(z) == _msg(z, "0 points, at least 3 are needed")
    x = tmp_path / "two.xyz"
    x.write_text("1 2 3\n4 5 6\n")
    assert _read_error(x) == _msg(x, "2 points, at least 3 are needed")
    p = _cloud(100)
    p[[3, 10, 20, 30], 2] = np.nan
    p[50, 0] = np.inf
    nf = tmp_path / "nan.ply"
    write_points_ply_unchecked(nf, p)
    assert _read_error(nf) == _msg(nf, "5 of 100 points have NaN or infinite coordinates")
    nx = tmp_path / "nan.xyz"
    np.savetxt(nx, p)
    assert _read_error(nx) == _msg(nx, "5 of 100 points have NaN or infinite coordinates")


def write_points_ply_unchecked(path, p):
    """A PLY with non-finite values (the scanmend writer refuses to make one)."""
    hdr = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(p)}\n"
           "property double x\nproperty double y\nproperty double z\nend_header\n").encode()
    Path(path).write_bytes(hdr + np.ascontiguousarray(p, "<f8").tobytes())


def test_las_too_few_points(tmp_path):
    f = tmp_path / "one.las"
    _make_las(f, n=1)
    assert _read_error(f) == _msg(f, "1 point, at least 3 are needed")


# ---------------------------------------------------------------------------------------------------------------
# Writers: validation and atomicity
# ---------------------------------------------------------------------------------------------------------------


def test_write_points_ply_validation(tmp_path):
    out = tmp_path / "o.ply"
    with pytest.raises(ScanWriteError) as ei:
        write_points_ply(out, np.zeros((5, 2)))
    assert str(ei.value) == _msg(out, "points must have shape (N, 3), got (5, 2)")
    with pytest.raises(ScanWriteError) as ei:
        write_points_ply(out, np.full((5, 3), np.nan))
    assert str(ei.value) == _msg(out, "points contain NaN or infinite values")
    with pytest.raises(ScanWriteError) as ei:
        write_points_ply(out, np.zeros((5, 3)), colors=np.zeros((4, 3)))
    assert str(ei.value) == _msg(out, "colors must have shape (5, 3), got (4, 3)")
    missing = tmp_path / "no" / "dir.ply"
    with pytest.raises(ScanWriteError) as ei:
        write_points_ply(missing, np.zeros((5, 3)))
    assert str(ei.value) == _msg(missing, f"directory {missing.parent} does not exist")
    assert list(tmp_path.iterdir()) == []


def test_writers_protect_input(tmp_path):
    f = tmp_path / "in.ply"
    write_points_ply(f, _cloud(10))
    before = _sha(f)
    with pytest.raises(ScanWriteError) as ei:
        write_points_ply(f, _cloud(10), protect=[f])
    assert str(ei.value) == _msg(f, "refusing to overwrite the input file")
    v, fc = _grid_mesh(3)
    with pytest.raises(ScanWriteError):
        write_mesh(f, v, fc, protect=[str(f)])
    assert _sha(f) == before


def test_atomic_write_cleans_up_on_failure(tmp_path):
    out = tmp_path / "report.json"
    out.write_text("old")

    def boom(tmp):
        tmp.write_text("partial")
        raise ValueError("disk on fire")

    with pytest.raises(ScanWriteError) as ei:
        atomic_write(out, boom)
    assert str(ei.value) == _msg(out, "ValueError: disk on fire")
    assert out.read_text() == "old"  # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]  # no temp file left

    with pytest.raises(ScanWriteError) as ei:
        atomic_write(out, lambda tmp: False)
    assert str(ei.value) == _msg(out, "the writer reported failure")
    with pytest.raises(ScanWriteError) as ei:
        atomic_write(out, lambda tmp: None)  # wrote nothing
    assert str(ei.value) == _msg(out, "the writer produced no data")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]


def test_atomic_write_replaces_and_keeps_suffix(tmp_path):
    out = tmp_path / "a.png"
    seen = []

    def w(tmp):
        seen.append(tmp)
        tmp.write_bytes(b"\x89PNG")

    assert atomic_write(out, w) == out
    assert out.read_bytes() == b"\x89PNG"
    assert seen[0].parent == tmp_path and seen[0].suffix == ".png" and not seen[0].exists()
    with atomic_path(tmp_path / "b.txt") as tmp:
        tmp.write_text("hi")
    assert (tmp_path / "b.txt").read_text() == "hi"


def test_read_does_not_modify_any_format(tmp_path):
    files = []
    f = tmp_path / "a.ply"
    write_points_ply(f, _cloud(20), intensity=np.arange(20.0))
    files.append(f)
    f = tmp_path / "a.laz"
    _make_las(f, n=20)
    files.append(f)
    v, fc = _grid_mesh(4)
    for ext in (".obj", ".stl"):
        f = tmp_path / f"m{ext}"
        write_mesh(f, v, fc)
        files.append(f)
    for f in files:
        h, mt = _sha(f), f.stat().st_mtime_ns
        read_scan(f)
        assert _sha(f) == h and f.stat().st_mtime_ns == mt


def test_scan_arrays_read_only(tmp_path):
    f = tmp_path / "a.ply"
    write_points_ply(f, _cloud(20))
    s = read_scan(f)
    with pytest.raises(ValueError):
        s.points[0, 0] = 1.0


@pytest.mark.parametrize("ext", [".las", ".laz"])
def test_write_las_points_new_file(tmp_path, ext):
    import datetime

    p = _cloud(300, offset=(1.2e6, 1.5e6, 250.0))
    cols = RNG.random((300, 3))
    out = tmp_path / f"new{ext}"
    write_las_points(out, p, colors=cols, intensity=np.arange(300.0), scale=0.001,
                     creation_date=datetime.date(2024, 1, 1))
    s = read_scan(out)
    np.testing.assert_allclose(s.points, p, rtol=0, atol=0.0005 + 1e-9)
    np.testing.assert_allclose(s.colors, np.rint(cols * 65535) / 65535, atol=1e-12)
    assert np.array_equal(s.intensity, np.arange(300.0)) and s.las["compressed"] == (ext == ".laz")
    assert np.all(s.las["offsets"][:2] > 1e6) and s.las["offsets"][2] == 249.0  # offsets near the data
    first = out.read_bytes()
    write_las_points(tmp_path / f"again{ext}", p, colors=cols, intensity=np.arange(300.0), scale=0.001,
                     creation_date=datetime.date(2024, 1, 1))
    assert (tmp_path / f"again{ext}").read_bytes() == first  # reproducible


def test_written_file_mode_follows_umask(tmp_path):
    out = tmp_path / "m.ply"
    write_points_ply(out, _cloud(5))
    mask = os.umask(0)
    os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~mask


def test_permission_denied_via_access(tmp_path, monkeypatch):
    # Runs as root too: the check is os.access, which a chmod 000 file fails for normal users.
    f = tmp_path / "locked.ply"
    write_points_ply(f, _cloud(5))
    monkeypatch.setattr(stages.load.read.os, "access", lambda p, mode: False)
    assert _read_error(f) == _msg(f, "permission denied")


def test_bad_files_print_nothing(tmp_path, capfd):
    junk = RNG.integers(0, 256, 2048, dtype=np.uint8).tobytes()
    for ext in (".obj", ".stl", ".pcd", ".off", ".ply"):
        f = tmp_path / f"j{ext}"
        f.write_bytes(junk)
        with pytest.raises(ScanReadError):
            read_scan(f)
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def _pcd_with_intensity(path, n=50):
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 1, (n, 3)).astype(np.float32)
    inten = np.arange(n, dtype=np.float32)
    lines = ["# .PCD v0.7", "VERSION 0.7", "FIELDS x y z intensity", "SIZE 4 4 4 4", "TYPE F F F F",
             "COUNT 1 1 1 1", f"WIDTH {n}", "HEIGHT 1", "VIEWPOINT 0 0 0 1 0 0 0", f"POINTS {n}", "DATA ascii"]
    lines += [" ".join(f"{v:.6f}" for v in row) + f" {i:.1f}" for row, i in zip(p, inten)]
    path.write_text("\n".join(lines) + "\n")
    return p, inten


def test_pcd_intensity_is_kept_or_its_loss_reported(tmp_path, monkeypatch):
    """The tensor reader keeps PCD intensity; when it fails the scan carries a warning that reaches the report,
    where the loss used to be silent."""
    from pipeline.runner import inspect, resolve_pipeline

    f = tmp_path / "i.pcd"
    p, inten = _pcd_with_intensity(f)
    s = read_scan(f)
    np.testing.assert_array_equal(s.intensity, inten)
    assert s.warnings == ()
    o3d = open3d_io._open3d()

    def broken(path):
        raise RuntimeError("[Open3D Error] cannot parse\nmore lines")

    monkeypatch.setattr(o3d.t.io, "read_point_cloud", broken)
    s = read_scan(f)
    assert s.intensity is None and s.n_points == len(p)
    assert s.warnings == ("intensity not read: open3d's tensor reader failed ([Open3D Error] cannot parse more "
                          "lines); the outputs have none",)
    found = inspect(f, resolve_pipeline(None))
    assert found.warnings[0] == f"{f}: {s.warnings[0]}"
