"""Kernels of the per-hole local frames: welding, boundary loops and the border rule, neighbourhoods along the
surface, and the height-field check of a frame."""

import numpy as np
import pytest

from sample_scans import objects
from stages.project.local_frames import (edge_graph, local_frame, mesh_hole_loops, sheet_graph, simple_polygon,
                                         surface_neighbourhood, weld)
from stages.stitch import boundary_edges, chain_loops


def grid_mesh(n=20, *, z=lambda x, y: 0.0 * x):
    """A height-field sheet of (n+1)^2 vertices over [0, 1]^2, counter-clockwise seen from +z."""
    x, y = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    v = np.c_[x.ravel(), y.ravel(), z(x.ravel(), y.ravel())]
    i = np.arange(n)[None, :] + (n + 1) * np.arange(n)[:, None]
    a, b, c, d = i.ravel(), i.ravel() + 1, i.ravel() + n + 1, i.ravel() + n + 2
    return v, np.r_[np.c_[a, b, d], np.c_[a, d, c]].astype(np.int64)


def test_weld_gives_seam_duplicates_one_index():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [0, 0, 0.5]], dtype=float)
    assert weld(v).tolist() == [0, 1, 2, 1, 4]
    with pytest.raises(ValueError, match=r"^weld: points must have shape \(N, 3\), got \(5, 2\)$"):
        weld(v[:, :2])


def test_a_scan_welds_once():
    from stages.types import Scan

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [0, 0, 0.5]], dtype=float)
    scan = Scan(points=v, faces=np.array([[0, 1, 2], [3, 2, 4]]))
    assert scan.welded.tolist() == weld(v).tolist() and scan.welded is scan.welded
    assert not scan.welded.flags.writeable


def test_a_seamed_sphere_welds_to_a_closed_surface():
    s = objects.sphere(subdivisions=3)
    v, f = s.vertices, s.faces
    # split every vertex of the faces on one side into copies, as an OBJ reader splits at UV seams
    side = v[f].mean(axis=1)[:, 0] > 0
    copies = np.unique(f[side])
    remap = np.arange(len(v))
    remap[copies] = len(v) + np.arange(len(copies))
    split_v = np.r_[v, v[copies]]
    split_f = f.copy()
    split_f[side] = remap[f[side]]
    assert len(boundary_edges(split_f)) > 0  # the seam reads as a boundary before welding
    assert len(boundary_edges(weld(split_v)[split_f])) == 0


def test_the_open_border_of_a_sheet_is_not_a_hole():
    v, f = grid_mesh(20)
    hole = np.linalg.norm(v[f].mean(axis=1)[:, :2] - 0.5, axis=1) < 0.2
    loops = mesh_hole_loops(v, f[~hole])
    assert [lp.border for lp in loops] == [True, False]  # sorted by length: the outer border first
    assert loops[0].enclosed > 0.99 and loops[1].enclosed < 0.01
    assert [lp.border for lp in mesh_hole_loops(v, f[~hole], borders="fill")] == [False, False]
    with pytest.raises(ValueError, match=r"^mesh_hole_loops: borders must be 'auto' or 'fill', got 'none'$"):
        mesh_hole_loops(v, f, borders="none")


def test_holes_on_a_closed_object_are_holes():
    s = objects.sphere(subdivisions=4)
    c = objects.choose_hole_centres(s.vertices, s.faces, [0.3, 0.2], seed=3)
    v, f, _ = objects.cut_ball_holes(s.vertices, s.faces, c, [0.3, 0.2])
    loops = mesh_hole_loops(v, f)
    assert len(loops) == 2 and not any(lp.border for lp in loops) and all(lp.closed for lp in loops)
    assert max(lp.enclosed for lp in loops) < 0.1


def test_a_pinched_loop_splits_into_two_closed_loops():
    n = 6
    v, f = grid_mesh(n)
    # the two triangles of quads (2, 2) and (3, 3) removed: they meet at one vertex, through which the boundary
    # passes twice (a figure 8)
    drop = np.zeros(len(f), dtype=bool)
    for i, j in ((2, 2), (3, 3)):
        drop[i * n + j] = drop[n * n + i * n + j] = True
    loops = chain_loops(boundary_edges(f[~drop]))
    inner = [(verts, closed) for verts, closed in loops if len(verts) < 4 * n]
    assert len(inner) == 2 and all(closed for _, closed in inner)
    assert sorted(len(verts) for verts, _ in inner) == [4, 4]
    assert len(np.intersect1d(inner[0][0], inner[1][0])) == 1  # they share the pinch vertex


def test_flipped_faces_at_a_rim_leave_the_loop_open():
    v, f = grid_mesh(10)
    hole = np.linalg.norm(v[f].mean(axis=1)[:, :2] - 0.5, axis=1) < 0.2
    g = f[~hole].copy()
    rim = [lp for lp in mesh_hole_loops(v, g) if not lp.border][0].vertices
    rim_face = np.flatnonzero(np.isin(g, rim).sum(axis=1) == 2)[0]  # a face with an edge on the rim
    g[rim_face] = g[rim_face, [0, 2, 1]]
    loops = mesh_hole_loops(v, g)
    assert any(not lp.closed for lp in loops)


def test_the_neighbourhood_grows_along_the_surface_not_across_a_thin_part():
    # two parallel sheets 0.05 apart, joined nowhere: a Euclidean ball would take the other sheet, the surface
    # does not
    v, f = grid_mesh(20)
    v2 = v + [0, 0, 0.05]
    pts, faces = np.r_[v, v2], np.r_[f, f[:, [0, 2, 1]] + len(v)]
    idx, d = surface_neighbourhood(edge_graph(pts, faces), np.array([210]), 0.3)
    assert idx.max() < len(v) and len(idx) > 40
    assert np.all(d <= 0.3 + 1e-12)
    # a cloud's graph keeps to its sheet too: its edges leave out chords along the normals; a plain k-NN graph (no
    # such limit) joins the sheets
    normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    idx_sheet, _ = surface_neighbourhood(sheet_graph(pts, normals), np.array([210]), 0.3)
    assert idx_sheet.max() < len(v) and len(idx_sheet) > 40
    idx_knn, _ = surface_neighbourhood(sheet_graph(pts, normals, max_slope=np.inf), np.array([210]), 0.3)
    assert idx_knn.max() >= len(v)


def test_simple_polygon():
    assert simple_polygon(np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float))
    assert not simple_polygon(np.array([[0, 0], [1, 1], [1, 0], [0, 1]], dtype=float))  # a bow tie


def test_local_frame_of_a_tilted_cap_and_a_hole_that_wraps_a_thin_edge():
    s = objects.sphere(subdivisions=4)
    c = objects.choose_hole_centres(s.vertices, s.faces, [0.3], seed=3)
    v, f, _ = objects.cut_ball_holes(s.vertices, s.faces, c, [0.3])
    loop = mesh_hole_loops(v, f)[0]
    frame, keep, reason = local_frame(v, f, loop.vertices)
    assert reason is None and keep.any()
    # the frame looks along the sphere's radius at the hole (within 3 degrees)
    assert np.degrees(np.arccos(frame.normal @ c[0] / np.linalg.norm(c[0]))) < 3.0
    # every kept face faces up in it
    t = v[f[keep]]
    assert np.all(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]) @ frame.normal > 0)

    # a ball through the edge of a thin slab cuts both faces: one loop round the edge, a height field in no frame
    box = objects.rounded_box(half_extents=(1.0, 1.0, 0.06), radius=0.05, resolution=40)
    vb, fb, _ = objects.cut_ball_holes(box.vertices, box.faces, np.array([[1.0, 0.0, 0.0]]), [0.25])
    rim = [lp for lp in mesh_hole_loops(vb, fb) if not lp.border]
    assert len(rim) == 1
    frame, keep, reason = local_frame(vb, fb, rim[0].vertices)
    assert frame is None and not keep.any()
    assert reason.startswith("no local frame makes the hole's neighbourhood a height field (")
