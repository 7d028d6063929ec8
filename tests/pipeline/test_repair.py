"""End to end: fill, stitch, export, on synthetic scans with known surfaces and on the sample scans."""

import json

import numpy as np
import pytest

from pipeline import repair
from stages.stitch import boundary_loops, edge_manifold, triangulate_cloud
from stages.types import Scan
from tests.conftest import SAMPLES, dome, make_scan, sha256


def in_hole_error(result, truth):
    """RMSE of the new points against the true surface, and that relative to the true height range inside."""
    pts = result.scan.points[result.scan.synthetic == 1]
    z_true = truth(pts[:, 0], pts[:, 1])
    rmse = float(np.sqrt(np.mean((pts[:, 2] - z_true) ** 2)))
    return rmse, rmse / float(np.ptp(z_true))


def test_dome_holes_filled_and_originals_untouched(dome_scan):
    res = repair(dome_scan)
    out = res.scan
    n = dome_scan.n_points
    assert np.array_equal(out.points[:n], dome_scan.points)  # bit for bit, in order
    assert out.synthetic[:n].sum() == 0 and out.synthetic[n:].all()
    assert res.report["points_added"] == len(out.points) - n > 0
    assert [h["status"] for h in res.report["holes"]] == ["filled"] * 3
    rmse, rel = in_hole_error(res, dome)
    # measured 0.0072 absolute / 1.7 % of the in-hole height range on this scan (biharmonic on centre-corrected
    # cell heights; the hole over the peak dominates: alone it scores 12 %, the biharmonic sags under a dome).
    # 3 % leaves room for seeds without hiding a broken fill
    assert rel < 0.03, (rmse, rel)


def test_peak_inside_a_hole_is_not_clipped():
    """scikit-image clips its inpainting to the known range; the padding trick must lift the top of a dome."""
    scan = make_scan(dome, [(0.8, 0.8, 0.25)])
    res = repair(scan)
    new = res.scan.points[res.scan.synthetic == 1]
    ring_max = scan.points[np.hypot(scan.points[:, 0] - 0.8, scan.points[:, 1] - 0.8) < 0.3, 2].max()
    assert new[:, 2].max() > ring_max + 0.01


def test_patch_meets_rim_without_a_step():
    noise = 0.002
    scan = make_scan(dome, [(0.8, 0.8, 0.2)], noise=noise)
    res = repair(scan)
    patch = res.patches[0]
    # the patch's surface at the raw points of a thin band just outside the rim, against their heights
    pts = scan.points
    r = np.hypot(pts[:, 0] - 0.8, pts[:, 1] - 0.8)
    band = res.field.frame.to_local(pts[(r > 0.2) & (r < 0.215)])
    step = patch.surface(band[:, :2]) - band[:, 2]
    # at the noise level, not a visible ledge (measured over 3 seeds: mean -5e-4, rms 1.9e-3..2.1e-3 for
    # noise 2e-3; the rms is the noise itself)
    assert abs(np.mean(step)) < noise
    assert np.sqrt(np.mean(step**2)) < 2 * noise


def test_mesh_of_a_cloud_is_clean_and_closes_each_filled_hole(dome_scan):
    res = repair(dome_scan)
    faces = res.scan.faces
    assert edge_manifold(faces)
    local = res.field.frame.to_local(res.scan.points)
    p = local[faces][:, :, :2]
    cross = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
    assert (cross > 0).all()  # no flipped triangle in the height-field projection
    assert np.unique(faces).size == len(res.scan.points)  # every point, original and new, is a vertex
    before = triangulate_cloud(local[: dome_scan.n_points, :2], max_edge=2.0 * res.field.cell_size)
    loops_before, loops_after = len(boundary_loops(before)), len(boundary_loops(faces))
    assert loops_before == 4  # the outer border and three holes
    assert loops_after == loops_before - 3  # the outer border stays open


def test_mesh_input_keeps_its_faces(tmp_path):
    """A triangulated scan with a hole cut out: the repaired mesh keeps every original face, and the new faces
    join the rim edge to edge (the hole's boundary loop disappears, the mesh stays edge-manifold)."""
    from scipy.spatial import Delaunay

    from stages.load import read_scan, write_mesh

    scan = make_scan(dome, [], n=90, spacing=0.02)
    xy = scan.points[:, :2]
    tri = Delaunay(xy).simplices
    centre = xy[tri].mean(axis=1)
    tri = tri[np.hypot(centre[:, 0] - 0.9, centre[:, 1] - 0.9) > 0.25]
    used = np.unique(tri)
    remap = np.full(len(xy), -1)
    remap[used] = np.arange(len(used))
    path = write_mesh(tmp_path / "holed.ply", scan.points[used], remap[tri])
    mesh = read_scan(path)
    assert mesh.is_mesh
    loops_before = len(boundary_loops(mesh.faces))
    res = repair(mesh)
    out = res.scan
    assert np.array_equal(out.faces[: len(mesh.faces)], mesh.faces)
    assert np.array_equal(out.points[: mesh.n_points], mesh.points)
    assert res.report["points_added"] > 0
    assert edge_manifold(out.faces)
    assert len(boundary_loops(out.faces)) == loops_before - 1
    assert np.unique(out.faces).size == len(out.points)


def test_outputs_read_back_by_open3d_and_pymeshlab(tmp_path):
    import open3d as o3d
    import pymeshlab

    src = SAMPLES / "sinusoid.laz"
    before = sha256(src)
    res = repair(src, outdir=tmp_path, settings={"export.formats": ["ply", "obj", "stl", "glb"]})
    assert sha256(src) == before
    names = {p.name for p in res.outputs}
    assert {"sinusoid.mesh.ply", "sinusoid.points.ply", "sinusoid.points.laz", "sinusoid.report.json",
            "sinusoid.preview.png"} <= names
    for fmt in ("ply", "obj", "stl", "glb"):
        m = o3d.io.read_triangle_mesh(str(tmp_path / f"sinusoid.mesh.{fmt}"))
        assert len(m.triangles) == len(res.scan.faces)
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(tmp_path / f"sinusoid.mesh.{fmt}"))
        assert ms.current_mesh().face_number() == len(res.scan.faces)
    from stages.load import read_scan

    pts = read_scan(tmp_path / "sinusoid.points.ply")
    assert np.array_equal(pts.points, res.scan.points) and np.array_equal(pts.synthetic, res.scan.synthetic)
    las = read_scan(tmp_path / "sinusoid.points.laz")
    assert len(las.points) == len(res.scan.points) and las.synthetic.sum() == res.report["points_added"]
    report = json.loads((tmp_path / "sinusoid.report.json").read_text())
    for key in ("input", "version", "config", "points_in", "points_added", "timings", "holes"):
        assert key in report
    for hole in report["holes"]:
        assert set(hole) >= {"id", "cells", "area", "centroid", "method", "status", "reason", "params", "target",
                             "achieved", "seconds"}
        assert set(hole["achieved"]) >= {"volume", "area"}
    assert {p.stat().st_mode & 0o777 for p in tmp_path.iterdir()} <= {0o644, 0o664, 0o666}


def errors_per_hole(res, truth):
    """{hole id: RMSE of the hole's new points against ``truth(x, y)`` (scan coordinates)}."""
    field, n = res.field, int((res.scan.synthetic == 0).sum())
    new = res.scan.points[n:]
    local = field.frame.to_local(new)
    owner = np.zeros(field.shape, dtype=np.int64)
    for h in res.holes:
        owner[h.window][h.mask] = h.id
    ix = np.floor((local[:, 0] - field.grid_origin[0]) / field.cell_size).astype(np.int64)
    iy = np.floor((local[:, 1] - field.grid_origin[1]) / field.cell_size).astype(np.int64)
    of = owner[iy, ix]
    e = new[:, 2] - truth(new[:, 0], new[:, 1])
    return {int(i): float(np.sqrt(np.mean(e[of == i] ** 2))) for i in np.unique(of)}


# Per sample: the holes filled, in decreasing size (cells), each with a bound on its RMSE against the true surface
# (make_samples.SYNTHETIC) that a flat fill at the ring's mean, the ring's least-squares plane and a ring quadric
# fail (measured below, scan units; noise sigma 0.061 mm / 0.1 m), or for a real scan, how many holes are filled.
SAMPLE_BOUNDS = {
    # the paper's disc and the L-shape, one hole (the L's bar reaches (33, 62) mm, inside the disc of radius 22.5
    # about (50, 50)): fill.auto (biharmonic)
    # 0.49; ring quadric 1.01, ring plane 1.77, flat 2.16
    "franke_mm.ply": [(1428, 0.7)],
    # H5 disc (powell_sabin 1.61; quadric 9.53, plane 12.47, flat 12.62), L-shape (rbf 0.026; quadric 0.52, plane
    # 1.60, flat 2.96), ellipse (rbf 0.056; quadric 0.22, plane 1.29, flat 1.99), and two 1-cell gaps of the
    # sampling where the bound is the noise's 3 sigma (biharmonic 0.149 / 0.119; quadric 0.027 / 0.37, plane 0.15 /
    # 2.40, flat 0.61 / 1.85: the data's noise, not the fill, decides there)
    "nielson_georef.las": [(512, 3.0), (163, 0.2), (106, 0.15), (1, 0.3), (1, 0.3)],
    # real scans, no truth: 21 of 51 filled (30 have no mesh boundary loop around them: left unmeshed, skipped),
    # 34 of 37 (3 not 2.5D)
    "face000.ply": 21,
    "motorcycle_disp.ply": 34,
}


@pytest.mark.parametrize("name", ["franke_mm.ply", "face000.ply", "motorcycle_disp.ply", "nielson_georef.las"])
def test_sample_scans_repair(name):
    src = SAMPLES / name
    res = repair(src)
    assert res.report["holes"], name
    statuses = {h["status"] for h in res.report["holes"]}
    assert statuses <= {"filled", "skipped"}
    assert np.isfinite(res.scan.points).all()
    assert edge_manifold(res.scan.faces)
    filled = [h for h in res.report["holes"] if h["status"] == "filled"]
    want = SAMPLE_BOUNDS[name]
    if isinstance(want, int):
        assert len(filled) >= want and res.report["points_added"] > 0, len(filled)
        return
    from tests.sample_scans.test_sample_scans import _make_samples, tf

    spec = {s["name"]: s for s in _make_samples().SYNTHETIC}[name]
    fn, (x0, y0), side = tf.FUNCTIONS[spec["fn"]], spec["xyoff"], spec["side"]

    def truth(x, y):
        return spec["zscale"] * fn((x - x0) / side, (y - y0) / side) + spec["zoff"]

    assert len(filled) == len(res.report["holes"])  # every hole of a synthetic sample is filled
    errors = errors_per_hole(res, truth)
    got = sorted(((h["cells"], errors[h["id"]]) for h in filled), key=lambda c: -c[0])
    assert [c for c, _ in got] == [c for c, _ in want], got
    for (cells, err), (_, bound) in zip(got, want):
        assert err < bound, (cells, err, bound)


def test_georeferenced_scan_fills_like_the_unshifted_one():
    base = make_scan(dome, [(0.8, 0.8, 0.2)])
    from stages.types import Scan

    shifted = Scan(points=base.points + [6.5e5, 4.2e6, 300.0])
    a, b = repair(base), repair(shifted)
    za = a.scan.points[a.scan.synthetic == 1]
    zb = b.scan.points[b.scan.synthetic == 1] - [6.5e5, 4.2e6, 300.0]
    assert len(za) == len(zb)
    assert np.allclose(za, zb, atol=1e-6)


@pytest.mark.parametrize("gaps", ["sampling", "auto"])
def test_holes_smaller_than_a_cell_are_filled_on_finer_cells(gaps):
    # 64 holes 3.6 spacings across in a jittered grid, found by the sampling rule, or by default (gaps = auto: the
    # cell rule on grid-like sampling, plus its empty squares of two pitches): 45 hold no empty cell of the
    # 3-spacing grid (issue 14 measured 37 of 441 such holes getting points); each is cut in cells of 1.3 spacings
    # and filled there, its new points at the ring's density
    from scipy.spatial import cKDTree

    from tests.stages.detect import clouds as synth

    centres = [(20 + i * 30 + 0.3 * ((i * 7 + j * 3) % 5), 20 + j * 30 + 0.3 * ((i * 3 + j * 5) % 5))
               for i in range(8) for j in range(8)]
    shapes = [synth.Shape("disc", c, (1.8,)) for c in centres]
    xy, _ = synth.jittered_grid(250, 250, shapes, seed=6, jitter=0.15)

    def f(x, y):
        return np.sin(x / 2.0) * np.cos(y / 2.5)

    res = repair(Scan(points=np.c_[xy, f(*xy.T)]), method="fill.biharmonic", settings={"detect.gaps": gaps})
    d = res.report["detection"]
    assert (d["found"], d["below_cell"], d["below_cell_cut"]) == (64, 45, 45)
    if gaps == "auto":  # before the lattice rule: 19 holes, the others bridged by long triangles
        assert d["gaps"] == "cells" and d["pitch"] == pytest.approx(1.0, rel=0.02)
    assert d["fine_cell"] == pytest.approx(res.report["frame"]["cell_size"] / 2)
    # the preview marks each hole below its resolution by a dot at its centroid
    from stages.export.preview import _markers

    dots = _markers(res.holes)
    assert dots.shape == (45, 3)
    assert np.sort(dots[:, 0]).tolist() == np.sort([h.centroid[0] for h in res.holes if h.field is not None]).tolist()
    holes = res.report["holes"]
    assert len(holes) == 64 and all(h["status"] == "filled" and h["points_added"] >= 2 for h in holes)
    new = res.scan.points[len(xy):]
    centres = np.array([sh.center for sh in shapes])
    dist, near = cKDTree(centres).query(new[:, :2])
    assert dist.max() < 1.8 + 1.0  # no new point beyond a spacing from a true hole's rim
    rmse = float(np.sqrt(np.mean((new[:, 2] - f(*new[:, :2].T)) ** 2)))
    # the ring's plane (points within 2 spacings of the rim) at the same new points
    tree, plane_err = cKDTree(xy), []
    for k, c in enumerate(centres):
        ring = tree.query_ball_point(c, 1.8 + 2.0)
        coef, *_ = np.linalg.lstsq(np.c_[np.ones(len(ring)), xy[ring]], f(*xy[ring].T), rcond=None)
        q = new[near == k, :2]
        plane_err.append(coef[0] + q @ coef[1:] - f(*q.T))
    plane = float(np.sqrt(np.mean(np.concatenate(plane_err) ** 2)))
    # measured 0.081 against 0.265 for the plane
    assert rmse < 0.12 < plane


def test_a_raster_given_as_points_is_filled_on_its_own_grid():
    # matplotlib's Jacksboro DEM (real, 344 x 403 nodes) handed over as georeferenced points on its nodes, 500 m
    # apart, with a hole of 7 x 5 nodes: frame z, cells of one node, new points on the missing nodes
    import matplotlib.cbook as cbook
    from scipy.interpolate import RegularGridInterpolator

    z = cbook.get_sample_data("jacksboro_fault_dem.npz")["elevation"].astype(float)
    ny, nx = z.shape
    x, y = np.meshgrid(np.arange(nx) * 500.0 + 4.1e5, np.arange(ny) * 500.0 + 3.9e6)
    hole = (np.abs(np.arange(nx)[None, :] - 150) <= 3) & (np.abs(np.arange(ny)[:, None] - 170) <= 2)
    pts = np.c_[x[~hole], y[~hole], z[~hole]]
    res = repair(Scan(points=pts), method="fill.biharmonic")
    assert res.report["frame"]["normal"] == [0.0, 0.0, 1.0] and res.report["frame"]["cell_size"] == 500.0
    assert [(h["status"], h["cells"]) for h in res.report["holes"]] == [("filled", 35)]
    new = res.scan.points[len(pts):]
    missing = np.c_[x[hole], y[hole]]
    assert len(new) == 35 and np.array_equal(np.sort(new[:, :2], axis=0), np.sort(missing, axis=0))
    truth = RegularGridInterpolator((y[:, 0], x[0]), z)(new[:, [1, 0]])
    rmse = float(np.sqrt(np.mean((new[:, 2] - truth) ** 2)))
    # measured 6.7 m; the same hole at three nodes a cell (the old cell rule) 19.5 m, GDAL fill-nodata 13.5 m,
    # the ring's plane 32.5 m (the hole spans 215 m)
    assert rmse < 10.0
    # a cloud only quantised on a lattice (LAS integers) is no raster: its cells stay spacing_factor spacings
    q = np.random.default_rng(0).uniform(0, 50, size=(20_000, 2)).round(3)
    cloud = repair(Scan(points=np.c_[q, np.sin(q[:, 0] / 9)]), method="fill.biharmonic")
    assert cloud.report["frame"]["cell_size"] > 3 * 0.001
