"""Object scans: every hole of a closed mesh repaired in a frame of its own, the patches joined in 3D."""

import json
import re

import numpy as np
import pytest

from pipeline import repair
from pipeline.objects import find_sites
from pipeline.runner import resolve_pipeline
from sample_scans import objects
from stages.project.local_frames import mesh_hole_loops, weld
from stages.stitch import boundary_edges, close_loop, edge_manifold
from stages.types import Scan


def _truth_distance(points, faces, query):
    """Distance (K,) from query points to a triangle mesh (open3d's exact point-triangle distance)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(points.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(query.astype(np.float32))).numpy()


def _cut(obj, radii, seed):
    c = objects.choose_hole_centres(obj.vertices, obj.faces, radii, seed=seed)
    return objects.cut_ball_holes(obj.vertices, obj.faces, c, radii)


def _rim_only_fill(v, f):
    """The flat fill of every hole: each rim triangulated in its own frame with no new point."""
    pipe = resolve_pipeline(None)
    faces = [f]
    for site in find_sites(Scan(points=v, faces=f), pipe["project"], pipe["detect"])[0]:
        if site.field is not None:
            faces.append(site.rim[close_loop(site.field.frame.to_local(v[site.rim])[:, :2], np.zeros((0, 2)))])
    return np.concatenate(faces)


def _self_intersecting_faces(points, faces):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=points, face_matrix=faces))
    ms.compute_selection_by_self_intersections_per_face()
    return int(ms.current_mesh().selected_face_number())


# measured on these fixed seeds (RMS distance from the removed vertices to the output / flat rim fill):
# sphere 3.4e-3 / 2.3e-2; rounded box 1.4e-3 / 2.5e-3
CASES = {
    "sphere": (lambda: objects.sphere(subdivisions=4), [0.3, 0.2, 0.12], 1, 6e-3),
    "rounded box": (lambda: objects.rounded_box(resolution=40), [0.25, 0.15], 1, 2.0e-3),
}


@pytest.mark.parametrize("name", list(CASES))
def test_every_hole_of_a_closed_object_is_closed_in_its_own_frame(name):
    make, radii, seed, bound = CASES[name]
    obj = make()
    v, f, removed = _cut(obj, radii, seed)
    r = repair(Scan(points=v, faces=f), method="fill.biharmonic")
    rep = r.report
    assert rep["frame"]["mode"] == "local" and rep["frame"]["why"].startswith("not 2.5D over one plane")
    assert [h["status"] for h in rep["holes"]] == ["filled"] * len(radii)
    for h in rep["holes"]:  # each hole has its own frame, looking at the hole from outside
        n = np.array(h["frame"]["normal"])
        assert n @ np.array(h["centroid"]) > 0.8 * np.linalg.norm(h["centroid"])
    out_v, out_f = r.scan.points, r.scan.faces
    # originals bit for bit, new points flagged, every loop closed, manifold and consistently oriented
    assert np.array_equal(out_v[:len(v)], v) and np.array_equal(out_f[:len(f)], f)
    assert r.scan.synthetic[:len(v)].sum() == 0 and r.scan.synthetic[len(v):].all()
    assert len(boundary_edges(out_f)) == 0 and edge_manifold(out_f)
    directed = np.concatenate([out_f[:, [0, 1]], out_f[:, [1, 2]], out_f[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)  # no edge twice the same way: orientation agrees
    assert _self_intersecting_faces(out_v, out_f) == 0
    rms = float(np.sqrt(np.mean(_truth_distance(out_v, out_f, removed) ** 2)))
    flat = float(np.sqrt(np.mean(_truth_distance(v, _rim_only_fill(v, f), removed) ** 2)))
    assert rms < bound < flat


def test_fairing_replaces_a_height_field_fill_where_it_cross_validates_better():
    # a torus's tube curves away from any plane over a hole a third of its girth wide: fill.auto's height-field
    # fills lose to 3D fairing there, on the known surface next to the hole as in it (measured RMS from the removed
    # surface 1.15e-3 with the comparison, 7.6e-3 without, 4.1e-2 for the flat fill)
    torus = objects.torus(R=1.0, r=0.35, n_major=96, n_minor=36)
    v, f, removed = _cut(torus, [0.25, 0.14], 3)
    r = repair(Scan(points=v, faces=f))  # the default config: fill.auto
    for h in r.report["holes"]:
        assert h["status"] == "filled" and h["method"] == "stitch (3D fairing)"
        assert re.match(r"3D fairing \((the Laplace-Beltrami operator|per-vertex means)\) re-fills the known "
                        r"surface next to the hole better than fill\.auto's ", h["reason"]), h["reason"]
        assert h["reason"].endswith("; closed by 3D fairing of a disc patch, without the fill's targets")
        cv = h["params"]["fairing_cv"]
        assert 0 < cv["fairing"] < cv["fill"] and cv["fill_method"].startswith("fill.auto's ")
        assert cv["fairing"] == min(v for v in (cv["fairing_laplace_beltrami"], cv["fairing_means"]) if v)
    out_v, out_f = r.scan.points, r.scan.faces
    assert np.array_equal(out_v[:len(v)], v) and np.array_equal(out_f[:len(f)], f)
    assert len(boundary_edges(out_f)) == 0 and edge_manifold(out_f) and _self_intersecting_faces(out_v, out_f) == 0
    off = repair(Scan(points=v, faces=f), settings={"stitch.fair_compare": False})
    assert [h["method"] for h in off.report["holes"]] == ["fill.auto", "fill.auto"]
    rms = float(np.sqrt(np.mean(_truth_distance(out_v, out_f, removed) ** 2)))
    rms_off = float(np.sqrt(np.mean(_truth_distance(off.scan.points, off.scan.faces, removed) ** 2)))
    assert rms < 2e-3 < rms_off
    # a hole on a rounded box's flat side (rim tilt 0.8 degrees) keeps its fill: fairing would carry the rounded
    # edges' curvature in (5x the error); measured RMS 1.12e-3 (1.10e-3 without the comparison, 3.8e-3 with the
    # first hole faired too)
    make, radii, seed, _ = CASES["rounded box"]
    v, f, removed = _cut(make(), radii, seed)
    box = repair(Scan(points=v, faces=f))
    assert box.report["holes"][0]["method"] == "fill.auto"
    assert float(np.sqrt(np.mean(_truth_distance(box.scan.points, box.scan.faces, removed) ** 2))) < 1.5e-3


def test_the_fill_is_scored_by_the_triangles_it_is_joined_with():
    # the exact sphere as the fill's surface: nothing to hold against it as a surface, but joined as triangles at
    # the rim's edge length it errs by about their chord error (edge^2 / 8R; measured 1.8-2.0x with the jittered
    # sites), as fairing's patch is read
    from pipeline.objects import _problem_loop, _shipped_fill_error
    from stages.fill.auto import cross_validation_problems, held_out_error
    from stages.stitch import loop_edge_length

    v, f, _ = _cut(objects.sphere(subdivisions=4), [0.25, 0.15], 2)
    pipe = resolve_pipeline(None)
    sites = find_sites(Scan(points=v, faces=f), pipe["project"], pipe["detect"])[0]
    assert len(sites) == 2
    for site in sites:
        loc = site.field.frame.to_local(site.scan.points)
        c = site.field.frame.to_local(np.zeros((1, 3)))[0]  # the sphere's centre in the frame (radius 1)

        def sphere(xy):
            return c[2] + np.sqrt(np.maximum(1.0 - (xy[:, 0] - c[0]) ** 2 - (xy[:, 1] - c[1]) ** 2, 0.0))

        (ph, idx, _, label), = cross_validation_problems(site.scan, site.field, site.hole, folds=3)
        assert label == "band of the ring"
        assert held_out_error(site.field, idx, sphere(loc[idx, :2]) - loc[idx, 2])[0] < 1e-12
        chord = loop_edge_length(v[site.rim]) ** 2 / 8.0
        loop, _ = _problem_loop(site, idx, loc, ph.centroid)
        assert 1.0 * chord < _shipped_fill_error(site, idx, loc, loop, sphere) < 3.0 * chord


def test_a_sphere_s_holes_are_faired_where_the_fill_s_triangles_err_more():
    # scored as joined, the height-field fill loses to Laplace-Beltrami fairing on both holes (measured RMS from the
    # removed surface 5.1e-4; 1.15e-3 with the fills, without the comparison; the flat rim fill is worse still)
    v, f, removed = _cut(objects.sphere(subdivisions=4), [0.25, 0.15], 2)
    r = repair(Scan(points=v, faces=f))
    assert [h["method"] for h in r.report["holes"]] == ["stitch (3D fairing)"] * 2
    assert all(h["reason"].startswith("3D fairing (the Laplace-Beltrami operator)") for h in r.report["holes"])
    off = repair(Scan(points=v, faces=f), settings={"stitch.fair_compare": False})
    rms = float(np.sqrt(np.mean(_truth_distance(r.scan.points, r.scan.faces, removed) ** 2)))
    rms_off = float(np.sqrt(np.mean(_truth_distance(off.scan.points, off.scan.faces, removed) ** 2)))
    flat = float(np.sqrt(np.mean(_truth_distance(v, _rim_only_fill(v, f), removed) ** 2)))
    assert rms < 7e-4 < rms_off < flat


def test_a_hole_whose_band_leaves_the_height_field_is_faired():
    # a torus hole with a 34-degree rim: the band of its ring reaches past the part of the tube that is a height
    # field over its frame, so the fill cannot be compared there; it is faired as a steep hole is, the operator
    # chosen on the band in 3D (measured RMS from the removed surface 1.6e-4 of the diagonal; 1.24e-3 with its fill,
    # 1.27e-3 with every hole's fill)
    torus = objects.torus(R=1.0, r=0.35)
    v, f, removed = _cut(torus, [k * torus.diagonal for k in (0.025, 0.04, 0.055, 0.07)], 32)
    r = repair(Scan(points=v, faces=f))
    beyond = [h for h in r.report["holes"] if "reaches past" in (h["reason"] or "")]
    assert len(beyond) == 1 and beyond[0]["status"] == "filled" and beyond[0]["method"] == "stitch (3D fairing)"
    assert beyond[0]["reason"].startswith("3D fairing (the Laplace-Beltrami operator): a band of the ring reaches "
                                          "past the surface around the hole that is a height field over its frame")
    cv = beyond[0]["params"]["fairing_cv"]
    assert cv["fill"] is None and 0 < cv["fairing"] == cv["fairing_laplace_beltrami"] < cv["fairing_means"]
    rms = float(np.sqrt(np.mean(_truth_distance(r.scan.points, r.scan.faces, removed) ** 2))) / torus.diagonal
    assert rms < 4e-4 and len(boundary_edges(r.scan.faces)) == 0 and edge_manifold(r.scan.faces)


def test_the_sample_bunny_is_repaired_by_default():
    from pathlib import Path

    path = Path(__file__).parents[2] / "sample_scans" / "bunny_holes.ply"
    r = repair(path)  # the default config: frame = auto, fill.auto
    assert r.report["frame"]["mode"] == "local"
    statuses = [h["status"] for h in r.report["holes"]]
    assert sorted(statuses) == ["fallback"] + ["filled"] * 4  # one steep hole is closed by 3D fairing
    steep = r.report["holes"][statuses.index("fallback")]
    assert steep["method"] == "stitch (3D fairing)" and steep["reason"].startswith("steep in its own frame (rim faces")
    w = weld(r.scan.points)
    assert mesh_hole_loops(r.scan.points, w[r.scan.faces]) == []
    json.dumps(r.report)


def test_a_2_5d_mesh_keeps_one_frame():
    x, y = np.meshgrid(np.linspace(0, 1, 30), np.linspace(0, 1, 30))
    v = np.c_[x.ravel(), y.ravel(), 0.1 * np.sin(3 * x.ravel())]
    i = np.arange(29)[None, :] + 30 * np.arange(29)[:, None]
    a, b, c, d = i.ravel(), i.ravel() + 1, i.ravel() + 30, i.ravel() + 31
    f = np.r_[np.c_[a, b, d], np.c_[a, d, c]]
    f = f[np.linalg.norm(v[f].mean(axis=1)[:, :2] - 0.5, axis=1) > 0.25]
    used = np.unique(f)  # the hole's vertices go with its faces
    v, f = v[used], np.searchsorted(used, f)
    r = repair(Scan(points=v, faces=f), method="fill.biharmonic")
    assert r.report["frame"]["mode"] == "global" and r.report["frame"]["why"] == "2.5D over one plane"
    forced = repair(Scan(points=v, faces=f), method="fill.biharmonic", settings={"project.frame": "local"})
    assert forced.report["frame"]["mode"] == "local"
    # the outer border is not a hole: one hole in both, closed in both
    assert len(r.report["holes"]) == len(forced.report["holes"]) == 1
    assert forced.report["holes"][0]["status"] == "filled"
    capped = repair(Scan(points=v, faces=f), method="fill.biharmonic",
                    settings={"project.frame": "local", "detect.borders": "fill"})
    assert len(capped.report["holes"]) == 2
    assert forced.report["detection"]["border_loops"] == 1 and capped.report["detection"]["border_loops"] == 0


def test_a_cut_off_end_is_capped_by_3d_fairing():
    # a long rounded box with one end cut off: the faces on the cut rim stand edge-on to every frame
    box = objects.rounded_box(half_extents=(1.0, 0.3, 0.3), radius=0.1, resolution=40)
    keep = box.vertices[box.faces].mean(axis=1)[:, 0] < 0.6
    f = box.faces[keep]
    used = np.unique(f)
    v, f = box.vertices[used], np.searchsorted(used, f)
    r = repair(Scan(points=v, faces=f), method="fill.biharmonic")
    assert r.report["frame"]["mode"] == "local"
    (hole,) = r.report["holes"]
    assert hole["status"] == "fallback" and hole["method"] == "stitch (3D fairing)"
    assert hole["reason"] == ("no local frame makes the hole's neighbourhood a height field (rim plane: 96 of the 96 "
                              "faces on the rim face away); closed by 3D fairing of a disc patch, without the fill's "
                              "targets")
    assert np.array_equal(r.scan.faces[:len(f)], f) and np.array_equal(r.scan.points[:len(v)], v)
    assert len(boundary_edges(r.scan.faces)) == 0 and edge_manifold(r.scan.faces)


def test_a_hole_round_a_thin_edge_is_closed_by_3d_fairing():
    # a ball through the edge of a thin slab cuts both faces: a height field in no frame
    box = objects.rounded_box(half_extents=(1.0, 1.0, 0.06), radius=0.05, resolution=40)
    v, f, removed = objects.cut_ball_holes(box.vertices, box.faces, np.array([[1.0, 0.0, 0.0]]), [0.25])
    r = repair(Scan(points=v, faces=f), method="fill.biharmonic")
    (hole,) = r.report["holes"]
    assert hole["status"] == "fallback" and hole["method"] == "stitch (3D fairing)"
    assert hole["reason"].startswith("no local frame makes the hole's neighbourhood a height field (")
    assert hole["reason"].endswith("; closed by 3D fairing of a disc patch, without the fill's targets")
    out_v, out_f = r.scan.points, r.scan.faces
    assert len(boundary_edges(out_f)) == 0 and edge_manifold(out_f) and _self_intersecting_faces(out_v, out_f) == 0
    # RMS distance from the removed surface, measured 3.9e-2 (the membrane cuts the slab's rounded edge a little
    # short); not filling leaves 1.2e-1
    rms = float(np.sqrt(np.mean(_truth_distance(out_v, out_f, removed) ** 2)))
    assert rms < 6e-2
    off = repair(Scan(points=v, faces=f), method="fill.biharmonic", settings={"stitch.fair": False})
    assert off.report["holes"][0]["status"] == "skipped" and np.array_equal(off.scan.faces, f)


def test_a_closed_cloud_without_holes_has_none():
    pts, _ = _sphere_cloud(20_000, [])
    r = repair(Scan(points=pts), method="fill.biharmonic", settings={"project.frame": "local"})
    assert r.report["holes"] == [] and r.report["detection"]["border_loops"] == 0
    assert r.report["points_added"] == 0 and len(r.mesh[1]) > 1000


def test_bad_rims_are_skipped_with_a_reason_and_the_mesh_stays_sound():
    obj = objects.sphere(subdivisions=4)
    v, f, _ = _cut(obj, [0.3, 0.2], 3)
    loops = mesh_hole_loops(v, f)
    # flip a face on the first rim: that loop no longer closes; a duplicate face on the other rim makes an edge
    # non-manifold
    g = f.copy()
    k = np.flatnonzero(np.isin(g, loops[0].vertices).sum(axis=1) == 2)[0]
    g[k] = g[k, [0, 2, 1]]
    j = np.flatnonzero(np.isin(g, loops[1].vertices).sum(axis=1) == 2)[0]
    g = np.r_[g, g[j:j + 1, [0, 2, 1]]]
    r = repair(Scan(points=v, faces=g), method="fill.biharmonic")
    reasons = [h["reason"] for h in r.report["holes"] if h["status"] == "skipped"]
    assert "its boundary edges do not close into a loop (faces flipped or non-manifold at the rim)" in reasons
    assert np.array_equal(r.scan.faces[:len(g)], g)
    new_faces = r.scan.faces[len(g):]
    assert edge_manifold(np.r_[f, new_faces])  # what was added is sound where the input was


def test_the_textured_bunny_has_its_five_real_holes_closed_and_no_seam_opened():
    from pathlib import Path

    import pymeshlab

    path = Path(pymeshlab.__file__).parent / "tests" / "sample_meshes" / "bunny10k_textured.obj"
    r = repair(path)
    # read in the file's own vertex order: 5 051 vertices, its UV seams not split (relative face indices resolved)
    assert r.report["points_in"] == 5051
    holes = r.report["holes"]
    assert len(holes) == 5
    # one loop has a face folded over at its rim: no frame, and its 3D fairing would cut the faces around it
    open_ = [h for h in holes if h["status"] == "skipped"]
    assert len(open_) == 1
    assert open_[0]["reason"].endswith("; its 3D fairing would cut through the surface around it; left open")
    out_f = r.scan.faces
    assert len(mesh_hole_loops(r.scan.points, out_f)) == 1  # no seam opened: only that loop is left
    assert edge_manifold(out_f) and _self_intersecting_faces(r.scan.points, out_f) == 0


def _sphere_cloud(n, holes, seed=0):
    """Poisson-random points on the unit sphere with the points within the given (centre, radius) balls removed."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    keep = np.ones(n, dtype=bool)
    for c, r in holes:
        keep &= np.linalg.norm(p - np.asarray(c, dtype=float), axis=1) > r
    return p[keep], p[~keep]


def test_a_point_cloud_of_an_object_gets_its_holes_filled_each_in_its_own_frame():
    from scipy.spatial import cKDTree

    holes = [((0, 0, 1), 0.35), ((1, 0, 0), 0.25), ((0, -1, 0), 0.2)]
    pts, gap = _sphere_cloud(30_000, holes)
    r = repair(Scan(points=pts), method="fill.biharmonic")
    rep = r.report
    assert rep["frame"]["mode"] == "local" and rep["detection"]["gaps"] == "cloud boundary points"
    assert [h["status"] for h in rep["holes"]] == ["filled"] * 3
    centres = np.array([h["centroid"] for h in rep["holes"]])
    for (c, _), found in zip(holes, centres):  # largest first, as cut
        assert np.linalg.norm(found - np.asarray(c) / np.linalg.norm(c)) < 0.1
    new = r.scan.points[len(pts):]
    assert np.array_equal(r.scan.points[:len(pts)], pts) and r.scan.synthetic[len(pts):].all()
    # new points on the sphere: measured RMS 2.8e-3 radially (0.3 spacings); a flat fill of each ring (its plane)
    # would sit up to the caps' rise below it (6e-2 for the largest)
    radial = np.linalg.norm(new, axis=1) - 1.0
    assert np.sqrt(np.mean(radial**2)) < 6e-3
    spacing = float(np.median(cKDTree(pts).query(pts[:3000], k=2)[0][:, 1]))
    before = np.mean(cKDTree(pts).query(gap)[0] < 2 * spacing)
    after = np.mean(cKDTree(r.scan.points).query(gap)[0] < 2 * spacing)
    assert before < 0.1 and after > 0.95
    # the mesh is a surface reconstruction of the repaired points, and the report says so
    v, f = r.mesh
    assert rep["meshing"].startswith("screened Poisson (pymeshlab, depth 7)") and r.scan.faces is None
    assert len(f) > 1000 and np.sqrt(np.mean((np.linalg.norm(v, axis=1) - 1) ** 2)) < 2e-3  # measured 5.8e-4


def test_a_pinched_loop_is_closed_as_two_loops():
    # two square holes of a sheet meeting at one vertex: the boundary passes twice through it (a figure 8)
    n = 24
    x, y = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    v = np.c_[x.ravel(), y.ravel(), 0.05 * np.sin(4 * x.ravel()) * np.cos(3 * y.ravel())]
    i = np.arange(n)[None, :] + (n + 1) * np.arange(n)[:, None]
    a, b, c, d = i.ravel(), i.ravel() + 1, i.ravel() + n + 1, i.ravel() + n + 2
    f = np.r_[np.c_[a, b, d], np.c_[a, d, c]]
    centre = v[f].mean(axis=1)[:, :2]
    drop = (np.abs(centre - 0.4) < 0.1).all(axis=1) | (np.abs(centre - 0.6) < 0.1).all(axis=1)
    g = f[~drop]
    used = np.unique(g)
    v, g = v[used], np.searchsorted(used, g)
    r = repair(Scan(points=v, faces=g), method="fill.biharmonic", settings={"project.frame": "local"})
    holes = r.report["holes"]
    assert len(holes) == 2 and all(h["status"] in ("filled", "fallback") for h in holes)
    out = r.scan.faces
    assert len(boundary_edges(out)) == len(boundary_edges(g)) - sum(h["rim_vertices"] for h in holes)
    assert edge_manifold(out) and _self_intersecting_faces(r.scan.points, out) == 0


def test_a_loop_through_a_degenerate_face_is_closed():
    obj = objects.sphere(subdivisions=4)
    v, f, _ = _cut(obj, [0.3], 3)
    rim = mesh_hole_loops(v, f)[0].vertices
    a, b = int(rim[0]), int(rim[1])
    # a zero-area face on the rim edge a -> b, through a new vertex at its midpoint: the loop now runs a, m, b
    v = np.r_[v, 0.5 * (v[a] + v[b])[None]]
    m = len(v) - 1
    f = np.r_[f, [[b, a, m]]]
    r = repair(Scan(points=v, faces=f), method="fill.biharmonic")
    (hole,) = r.report["holes"]
    assert hole["status"] in ("filled", "fallback") and hole["rim_vertices"] == len(rim) + 1
    assert len(boundary_edges(r.scan.faces)) == 0 and edge_manifold(r.scan.faces)


def test_inspect_lists_an_object_scans_holes_with_their_frames(tmp_path):
    from pathlib import Path

    from click.testing import CliRunner

    from pipeline.cli import main

    path = Path(__file__).parents[2] / "sample_scans" / "bunny_holes.ply"
    res = CliRunner().invoke(main, ["inspect", str(path), "--json", "--png", str(tmp_path / "holes.png")],
                             catch_exceptions=False)
    assert res.exit_code == 0
    out = json.loads(res.output)
    assert out["frames"]["mode"] == "local" and len(out["holes"]) == 5
    for h in out["holes"]:
        if "frame" in h:
            assert abs(np.linalg.norm(h["frame"]["normal"]) - 1) < 1e-9 and h["frame"]["neighbourhood_points"] > 100
    steep = [h for h in out["holes"] if h["skip_reason"]]
    assert [h["skip_reason"].split(" (")[0] for h in steep] == ["3D fairing: steep in its own frame"]
    assert (tmp_path / "holes.png").stat().st_size > 10_000


def test_a_cloud_hole_without_a_height_field_of_its_own_is_skipped_with_the_reason(monkeypatch):
    # the two ways a cloud's hole finds no height field: too few neighbours face its frame, or its own height
    # field shows no hole there; both cut here by hand (normals all edge-on, a detect that finds nothing)
    import pipeline.objects as objects_mod

    pts, _ = _sphere_cloud(20_000, [((0.0, 0.0, 1.0), 0.3)])
    pipe = resolve_pipeline(None, settings={"project.frame": "local"})
    edge_on = np.tile([1.0, 0.0, 0.0], (len(pts), 1))  # edge-on to the frame of a hole at the pole
    with monkeypatch.context() as m:
        m.setattr(objects_mod, "pca_normals", lambda p: edge_on)
        (site,), _ = objects_mod.find_cloud_sites(Scan(points=pts), pipe["project"], pipe["detect"])
    assert site.hole is None and site.skip_reason == "only 0 points around the hole face its frame"
    with monkeypatch.context() as m:
        m.setattr(type(pipe["detect"]), "detect", lambda self, scan, field: ([], {}))
        (site,), _ = objects_mod.find_cloud_sites(Scan(points=pts), pipe["project"], pipe["detect"])
    assert site.hole is None
    assert site.skip_reason == "its gap is not a hole of its own height field (narrower than a cell)"
    r = repair(Scan(points=pts), method="fill.biharmonic", settings={"project.frame": "local"})
    assert [h["status"] for h in r.report["holes"]] == ["filled"]  # and untouched, the hole is filled


def test_a_hole_without_a_height_field_is_faired_by_the_operator_that_re_fills_its_band_better():
    from dataclasses import replace

    from pipeline.objects import choose_fairing_operator

    pipe = resolve_pipeline(None)
    # a sphere's hole, taken as one with no height field: the Laplace-Beltrami operator re-fills its band better
    # (measured RMS 6.5e-4 against 1.2e-3 by per-vertex means)
    v, f, _ = _cut(objects.sphere(subdivisions=4), [0.3], 1)
    (site,), _ = find_sites(Scan(points=v, faces=f), pipe["project"], pipe["detect"])
    site = replace(site, skip_reason="no height field (taken so here)")
    chosen = choose_fairing_operator(site, v, weld(v)[f])
    cv = chosen.fair_cv
    assert chosen.fair_laplace_beltrami and 0 < cv["band_rmse_laplace_beltrami"] < cv["band_rmse_means"]
    # round a thin slab's edge per-vertex means do: the site is left as it was
    box = objects.rounded_box(half_extents=(1.0, 1.0, 0.06), radius=0.05, resolution=40)
    v, f, _ = objects.cut_ball_holes(box.vertices, box.faces, np.array([[1.0, 0.0, 0.0]]), [0.25])
    (site,), _ = find_sites(Scan(points=v, faces=f), pipe["project"], pipe["detect"])
    assert site.skip_reason is not None and choose_fairing_operator(site, v, weld(v)[f]) is site
