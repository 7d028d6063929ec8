"""3D fairing of a loop (the patch of a hole that is a height field in no frame)."""

import numpy as np
import pytest

from sample_scans import objects
from stages.fill.fair import faces_near, fair_loop, heights_on_triangles
from stages.project.local_frames import mesh_hole_loops
from stages.stitch import boundary_edges


def _disc_mesh(n=24, rings=3):
    """A flat annulus (radius 1..1+rings*0.25) around a hole of radius 1, counter-clockwise from +z."""
    pts, faces = [], []
    for r in range(rings + 1):
        t = 2 * np.pi * (np.arange(n) + 0.5 * r) / n
        pts.append(np.c_[(1 + 0.25 * r) * np.cos(t), (1 + 0.25 * r) * np.sin(t), np.zeros(n)])
    for r in range(rings):
        a, b = r * n + np.arange(n), (r + 1) * n + np.arange(n)
        faces += [np.c_[a, b, np.roll(a, -1)], np.c_[np.roll(a, -1), b, np.roll(b, -1)]]
    return np.concatenate(pts), np.concatenate(faces)


def test_a_flat_loop_gets_a_flat_patch_that_closes_it():
    v, f = _disc_mesh()
    loop = mesh_hole_loops(v, f, borders="fill")
    rim = [lp for lp in loop if np.allclose(np.linalg.norm(v[lp.vertices, :2], axis=1), 1.0)][0].vertices
    inner, tri = fair_loop(v, f, rim, edge=2 * np.pi / 24)
    assert len(inner) > 20 and np.abs(inner[:, 2]).max() < 1e-9  # a plane reproduces itself
    assert np.all(np.linalg.norm(inner[:, :2], axis=1) < 1.0)
    # the patch closes the loop: its boundary is the rim, run against the faces around it
    ids = np.r_[rim, len(v) + np.arange(len(inner))]
    out = np.r_[f, ids[tri]]
    assert len(boundary_edges(out)) == len(boundary_edges(f)) - len(rim)
    directed = np.concatenate([out[:, [0, 1]], out[:, [1, 2]], out[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)


def test_a_cap_of_a_sphere_is_faired_closer_than_flat():
    s = objects.sphere(subdivisions=4)
    c = np.array([[0.0, 0.0, 1.0]])
    v, f, removed = objects.cut_ball_holes(s.vertices, s.faces, c, [0.5])
    rim = mesh_hole_loops(v, f)[0].vertices
    edge = float(np.median(np.linalg.norm(v[rim] - np.roll(v[rim], 1, axis=0), axis=1)))
    one_ring = np.isin(f, rim).any(axis=1)
    two_rings = np.isin(f, np.unique(f[one_ring])).any(axis=1)
    flat_z = v[rim, 2].mean()
    # RMS distance of the new vertices to the sphere, measured: 4.9e-3 with two rings of faces (tri-Laplacian),
    # 2.4e-3 with one (bi-Laplacian); the flat fill at the rim's height: 8.7e-2 (the cap rises 0.13)
    for faces, bound in ((f[two_rings], 6e-3), (f[one_ring], 3e-3)):
        inner, _ = fair_loop(v, faces, rim, edge=edge)
        rms = np.sqrt(np.mean((np.linalg.norm(inner, axis=1) - 1.0) ** 2))
        flat = np.sqrt(np.mean((np.linalg.norm(np.c_[inner[:, :2], np.full(len(inner), flat_z)], axis=1) - 1) ** 2))
        assert rms < bound < flat, (len(faces), rms, flat)
    # the Laplace-Beltrami bi-Laplacian (cotangent weights over vertex areas): 2.6e-3 with either
    inner, _ = fair_loop(v, f[two_rings], rim, edge=edge, laplace_beltrami=True)
    assert np.sqrt(np.mean((np.linalg.norm(inner, axis=1) - 1.0) ** 2)) < 3e-3


def test_laplace_beltrami_fairing_keeps_a_plane():
    v, f = _disc_mesh()
    loop = mesh_hole_loops(v, f, borders="fill")
    rim = [lp for lp in loop if np.allclose(np.linalg.norm(v[lp.vertices, :2], axis=1), 1.0)][0].vertices
    inner, _ = fair_loop(v, f, rim, edge=2 * np.pi / 24, laplace_beltrami=True)
    assert len(inner) > 20 and np.abs(inner[:, 2]).max() < 1e-9


def test_invalid_input():
    v, f = _disc_mesh()
    with pytest.raises(ValueError, match=r"^fair_loop: points must have shape \(N, 3\), got \(96, 2\)$"):
        fair_loop(v[:, :2], f, np.arange(3), edge=0.1)
    with pytest.raises(ValueError, match=r"^fair_loop: the rim must be a loop of at least 3 distinct vertices, got 2$"):
        fair_loop(v, f, np.arange(2), edge=0.1)
    with pytest.raises(ValueError, match=r"^fair_loop: edge must be > 0, got 0.0$"):
        fair_loop(v, f, np.arange(3), edge=0.0)


def test_heights_on_triangles_reads_a_mesh_as_a_graph():
    # two triangles of the plane z = 1 + 2x - y over the unit square, and a third one standing edge-on
    v = np.array([[0, 0, 1], [1, 0, 3], [1, 1, 2], [0, 1, 0], [2, 0, 0], [2, 0, 1]], dtype=float)
    f = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 5]])
    q = np.array([[0.25, 0.5], [0.9, 0.1], [0.5, 0.5], [1.5, 0.5], [-0.1, 0.5]])
    z = heights_on_triangles(v, f, q, chunk=4)  # a small chunk: several passes
    assert np.allclose(z[:3], 1 + 2 * q[:3, 0] - q[:3, 1], atol=1e-12)
    assert np.isnan(z[3:]).all()  # outside every face; the edge-on face holds no point
    with pytest.raises(ValueError, match=r"heights_on_triangles: vertices \(N, 3\) and xy \(K, 2\) expected"):
        heights_on_triangles(v[:, :2], f, q)


def test_faces_near_grows_by_rings():
    v, f = _disc_mesh(n=24, rings=3)
    inner = np.arange(24)  # the hole's rim: the annulus's inner circle
    one, two = faces_near(f, inner, rings=1), faces_near(f, inner, rings=2)
    # ring 1: the 48 faces of the first annulus (each touches the rim); ring 2 adds the second annulus's 48
    assert np.array_equal(one, f[:48]) and np.array_equal(two, f[:96])
    assert np.array_equal(faces_near(f, inner, rings=6), f)
    with pytest.raises(ValueError, match="faces_near: rings must be >= 1, got 0"):
        faces_near(f, inner, rings=0)


def test_distance_to_triangles_is_exact_with_its_near_triangle_search():
    # a patch of a few hundred faces and points around it (the near-triangle search: more than 2**15 pairs) against
    # every pair tried; and the closest point of a known triangle
    from scipy.spatial import Delaunay

    from stages.fill.fair import _point_triangle_distance, distance_to_triangles

    rng = np.random.default_rng(0)
    xx, yy = np.meshgrid(np.linspace(0, 1, 25), np.linspace(0, 1, 25))
    v = np.c_[xx.ravel(), yy.ravel(), 0.1 * np.sin(3 * xx.ravel())]
    f = Delaunay(v[:, :2]).simplices
    p = np.c_[rng.uniform(-0.2, 1.2, (400, 2)), rng.normal(0, 0.1, 400)]
    assert len(p) * len(f) > 1 << 15
    every = _point_triangle_distance(p[:, None], v[f[:, 0]][None], v[f[:, 1]][None], v[f[:, 2]][None]).min(axis=1)
    np.testing.assert_array_equal(distance_to_triangles(p, v, f), every)
    tri = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    d = distance_to_triangles(np.array([[0.2, 0.2, 0.5], [2.0, 0.0, 0.0], [-1.0, -1.0, 0.0]]), tri, [[0, 1, 2]])
    np.testing.assert_allclose(d, [0.5, 1.0, np.sqrt(2.0)])
