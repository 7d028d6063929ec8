"""Ground truth for object scans (sample_scans/objects.py): closed meshes, exact distances, ball holes, the bunny."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pytest

from stages.load import read_scan
from stages.stitch import boundary_loops
from tests.conftest import SAMPLES

sys.path.insert(0, str(SAMPLES))
import objects  # noqa: E402


def _make_samples():
    spec = importlib.util.spec_from_file_location("make_samples", SAMPLES / "make_samples.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


GENERATORS = {
    "sphere": lambda: objects.sphere(radius=1.0, subdivisions=5),
    "torus": lambda: objects.torus(R=1.0, r=0.35),
    "rounded_box": lambda: objects.rounded_box(),
    "bunny": objects.bunny,
}


@pytest.fixture(scope="module")
def meshes():
    return {k: g() for k, g in GENERATORS.items()}


@pytest.mark.parametrize("name", GENERATORS)
def test_generated_meshes_are_closed_oriented_manifold(meshes, name):
    m = meshes[name]
    assert m.vertices.dtype == np.float64 and m.faces.dtype == np.int64 and m.faces.shape[1] == 3
    assert 2_000 <= len(m.vertices) <= 30_000
    rep = objects.closed_manifold_report(m.vertices, m.faces)
    assert rep["closed"], rep
    assert rep["volume"] > 0  # outward faces
    assert rep["euler"] == (0 if name == "torus" else 2)
    assert m.distance(m.vertices).max() < 1e-12 * m.diagonal or name == "bunny"
    # the triangles stay near the true surface (chordal error well under the edge length)
    e = np.linalg.norm(m.vertices[m.faces[:, 0]] - m.vertices[m.faces[:, 1]], axis=1)
    centroids = m.vertices[m.faces[::max(1, len(m.faces) // 2000)]].mean(axis=1)
    assert m.distance(centroids).max() < 0.25 * e.max()


def test_volumes_match_the_true_solids(meshes):
    s, t, b = meshes["sphere"], meshes["torus"], meshes["rounded_box"]
    assert objects.closed_manifold_report(s.vertices, s.faces)["volume"] == pytest.approx(4 / 3 * np.pi, rel=2e-3)
    assert objects.closed_manifold_report(t.vertices, t.faces)["volume"] == pytest.approx(
        2 * np.pi ** 2 * 0.35 ** 2, rel=5e-3)
    h, r = np.array([1.0, 0.7, 0.5]), 0.2
    bi = h - r  # inner box grown by a ball: box + face slabs + quarter cylinders + sphere
    vol = 8 * bi.prod() + 8 * r * (bi[0] * bi[1] + bi[1] * bi[2] + bi[0] * bi[2]) + 2 * np.pi * r ** 2 * bi.sum() \
        + 4 / 3 * np.pi * r ** 3
    assert objects.closed_manifold_report(b.vertices, b.faces)["volume"] == pytest.approx(vol, rel=5e-3)


def test_distances_on_known_points(meshes):
    s, t, b = meshes["sphere"], meshes["torus"], meshes["rounded_box"]
    assert s.distance([[0, 0, 0], [2, 0, 0], [0, -0.25, 0]]) == pytest.approx([1.0, 1.0, 0.75])
    assert s.signed_distance(np.array([[0.0, 0, 0]]))[0] == pytest.approx(-1.0)
    # torus R = 1, r = 0.35: on the centre line, at the axis, outside the equator, above the tube
    assert t.distance([[1, 0, 0], [0, 0, 0], [0, 1.85, 0], [np.sqrt(0.5), np.sqrt(0.5), 1.0]]) == pytest.approx(
        [0.35, 0.65, 0.5, 0.65])
    # rounded box half extents (1, 0.7, 0.5), r = 0.2: centre, beside a face, off a corner, off an edge
    corner = np.array([0.8, 0.5, 0.3]) + 1.2 * np.ones(3) / np.sqrt(3)
    edge = np.array([0.8, 0.5, 0.0]) + 0.7 * np.array([1, 1, 0]) / np.sqrt(2)
    assert b.distance([[0, 0, 0], [3, 0, 0], corner, edge]) == pytest.approx([0.5, 2.0, 1.0, 0.5])
    assert b.signed_distance(np.array([[0.0, 0, 0]]))[0] == pytest.approx(-0.5)


def test_triangle_distance_is_exact():
    s = objects.sphere(radius=1.0, subdivisions=2)
    rng = np.random.default_rng(0)
    p = rng.normal(size=(200, 3)) * 0.8
    got = objects.triangle_distance(s.vertices, s.faces, p)
    a, b, c = (s.vertices[s.faces[:, k]][None] for k in range(3))
    brute = objects._point_triangle_distance(p[:, None, :], a, b, c).min(axis=1)
    assert np.allclose(got, brute, atol=1e-12)
    # a point over a face's interior, a vertex, the middle of an edge
    f = s.faces[0]
    tri = s.vertices[f]
    n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    n /= np.linalg.norm(n)
    q = np.array([tri.mean(axis=0) + 0.01 * n, tri[0] * 1.1, 0.5 * (tri[0] + tri[1])])
    assert objects.triangle_distance(s.vertices, s.faces, q)[[0, 2]] == pytest.approx([0.01, 0.0], abs=1e-12)
    assert objects.triangle_distance(s.vertices, s.faces, q)[1] == pytest.approx(0.1)


def test_report_sees_flips_pinches_and_borders():
    s = objects.sphere(radius=1.0, subdivisions=1)
    flipped = s.faces.copy()
    flipped[0] = flipped[0, ::-1]
    assert not objects.closed_manifold_report(s.vertices, flipped)["oriented"]
    assert objects.closed_manifold_report(s.vertices, s.faces[1:])["boundary_edges"] == 3
    # two tetrahedra sharing one vertex: closed edges, but not vertex-manifold
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 0, 0], [0, -1, 0], [0, 0, -1]], float)
    tet = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    f = np.concatenate([tet, np.array([[0, 5, 4], [0, 4, 6], [0, 6, 5], [4, 5, 6]])])
    rep = objects.closed_manifold_report(v, f)
    assert rep["boundary_edges"] == 0 and rep["edge_manifold"] and not rep["vertex_manifold"] and not rep["closed"]


@pytest.mark.parametrize("name", ["sphere", "torus", "rounded_box", "bunny"])
def test_cut_ball_holes(meshes, name):
    m = meshes[name]
    radii = np.array([0.03, 0.05, 0.08]) * m.diagonal
    c1 = objects.choose_hole_centres(m.vertices, m.faces, radii, seed=4)
    c2 = objects.choose_hole_centres(m.vertices, m.faces, radii, seed=4)
    assert np.array_equal(c1, c2)  # seeded
    for i in range(3):
        for j in range(i):
            assert np.linalg.norm(c1[i] - c1[j]) >= 1.5 * (radii[i] + radii[j])
    v, f, removed = objects.cut_ball_holes(m.vertices, m.faces, c1, radii)
    assert len(v) + len(removed) == len(m.vertices)
    assert len(boundary_loops(f)) == 3
    rep = objects.closed_manifold_report(v, f)
    assert rep["edge_manifold"] and rep["oriented"] and rep["vertex_manifold"] and rep["unreferenced"] == 0
    inside = (np.linalg.norm(m.vertices[:, None, :] - c1[None], axis=2) < radii).any(axis=1)
    keep_f = ~inside[m.faces].any(axis=1)
    used = np.zeros(len(m.vertices), bool)
    used[m.faces[keep_f].ravel()] = True
    # the kept vertices in their order, the removed ones are the rest; every vertex inside a ball is removed
    assert np.array_equal(v, m.vertices[used]) and np.array_equal(removed, m.vertices[~used])
    assert not (inside & used).any()
    # a removed vertex outside every ball (all its faces touched one) lies within one edge of a ball
    e = np.linalg.norm(m.vertices[m.faces[:, 0]] - m.vertices[m.faces[:, 1]], axis=1).max()
    dr = np.linalg.norm(removed[:, None, :] - c1[None], axis=2)
    assert (dr < radii + e).any(axis=1).all()
    assert (dr < radii).any(axis=1).mean() > 0.95
    # the kept faces are the original ones, in order, on the same points
    assert np.array_equal(v[f], m.vertices[m.faces[keep_f]])


def test_hole_centres_face_their_sides():
    b = objects.bunny()
    dirs = np.array([[0, 1, 0], [0, -1, 0], [1, 0, 0]], float)
    radii = [0.04, 0.05, 0.03]
    c = objects.choose_hole_centres(b.vertices, b.faces, radii, seed=1, directions=dirs)
    n = objects.vertex_normals(b.vertices, b.faces)
    for ck, rk, d in zip(c, radii, dirs):
        near = np.linalg.norm(b.vertices - ck, axis=1) < rk
        m = n[near].sum(axis=0)
        assert m @ d / np.linalg.norm(m) >= np.cos(np.deg2rad(35)) - 1e-9


def test_bunny_holes_sample_matches_make_samples(tmp_path):
    ms = _make_samples()
    ms.write_bunny_holes(tmp_path / "bunny_holes.ply")
    assert (tmp_path / "bunny_holes.ply").read_bytes() == (SAMPLES / "bunny_holes.ply").read_bytes()
    scan = read_scan(SAMPLES / "bunny_holes.ply")
    v, f, removed, centres = ms.bunny_holes_mesh()
    assert scan.is_mesh and np.array_equal(scan.faces, f)
    assert np.allclose(scan.points, v, atol=1e-6)  # float32 in the file
    assert len(boundary_loops(scan.faces)) == len(ms.BUNNY_HOLES) == len(centres) == 5
    rep = objects.closed_manifold_report(scan.points, scan.faces)
    assert rep["edge_manifold"] and rep["oriented"] and rep["vertex_manifold"]
    assert (SAMPLES / "bunny_holes.ply").stat().st_size < 2e6
    assert len(removed) > 1000
