"""Tests of :func:`stages.detect.boundary.cloud_hole_rims` (holes in point clouds without faces) on closed and open
synthetic object clouds with holes cut by balls at known places (fixed seeds; generators in
``tests/stages/detect/clouds.py``; spacing 1 = one point per unit area; noise 0.1 spacing along the normal).

Matching: a true hole (ball of radius R centred on the surface) is found by the rim whose centre is nearest to the
ball's centre, within max(0.5 R, 2) spacings, with the rim's radius within +-40 % of R; every reported hole must
match a true one ("exactly the true holes"). Measured on these clouds (2026-12-16, benchmarks/results/boundary.md):
radius ratios 1.05-1.32 (the rim points lie just outside the cut ball; largest for the smallest holes), centre
errors 0.2-2.5 spacings, t* = 2.1 local spacings on Poisson clouds (holes from radius ~3 x 1/sqrt(density) found,
6 spacings across), the floor 1.5 on jittered ones (radius 2 found: 4 spacings across). False holes on hole-free
Poisson spheres: 5e-7 per point at false_rate 1e-6 (1 in 2 M points), 3.5e-6 at 1e-5, 4.4e-5 at 1e-4.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stages.detect.boundary import CloudRim, cloud_hole_rims
from tests.stages.detect import clouds as synth

RADIUS_TOL = 0.40


def pymeshlab_dir():
    """pymeshlab's sample meshes folder (found without importing pymeshlab), or None."""
    import importlib.util
    spec = importlib.util.find_spec("pymeshlab")
    if spec is None or not spec.submodule_search_locations:
        return None
    return str(Path(list(spec.submodule_search_locations)[0]) / "tests" / "sample_meshes")


def match(rims, balls):
    """Per ball the index of its rim (or -1), the radius ratios, and the unmatched holes (not borders)."""
    holes = [r for r in rims if not r.border]
    found, ratio, used = [], [], set()
    for c, R in balls:
        d = [np.linalg.norm(r.centre - c) for r in holes]
        j = int(np.argmin(d)) if d else -1
        if j >= 0 and d[j] <= max(0.5 * R, 2.0) and j not in used:
            used.add(j)
            found.append(j)
            ratio.append(holes[j].radius / R)
        else:
            found.append(-1)
            ratio.append(np.nan)
    false = [holes[j] for j in range(len(holes)) if j not in used]
    return found, np.array(ratio), false


def check_exact(rims, balls):
    found, ratio, false = match(rims, balls)
    missed = [(c.round(1).tolist(), R) for (c, R), j in zip(balls, found) if j < 0]
    assert not missed, f"missed holes: {missed}"
    bad = [(R, round(float(q), 2)) for (_, R), q in zip(balls, ratio) if abs(q - 1) > RADIUS_TOL]
    assert not bad, f"radius off by more than {RADIUS_TOL:.0%}: {bad}"
    assert not false, "false holes: " + "; ".join(r.reason for r in false)
    return ratio


def structure(rims, n):
    for r in rims:
        assert isinstance(r, CloudRim)
        assert r.indices.dtype == np.int64 and r.indices.ndim == 1 and len(r.indices) >= 3
        assert r.indices.min() >= 0 and r.indices.max() < n and len(np.unique(r.indices)) == len(r.indices)
        assert r.centre.shape == r.normal.shape == r.depth_centre.shape == (3,)
        assert abs(np.linalg.norm(r.normal) - 1) < 1e-9
        assert r.radius > 0 and r.depth >= r.threshold > 0 and r.n_core >= 1
        assert isinstance(r.border, bool) and r.reason


# ------------------------------------------------------------------------------------------------------------
# closed objects


def test_poisson_sphere_finds_exactly_the_holes():
    holes = [((1, 0, 0), 3.0), ((0, 1, 0), 4.5), ((0, 0, 1), 7.0), ((-1, -1, 0), 10.0)]  # 6-20 spacings across
    pts, balls = synth.sphere_cloud(100_000, holes, seed=1)
    rims, info = cloud_hole_rims(pts, return_info=True)
    structure(rims, len(pts))
    ratio = check_exact(rims, balls)
    assert not any(r.border for r in rims)  # a closed object has no border
    assert np.all((ratio > 1.0) & (ratio < 1.3)), ratio  # measured 1.10-1.17
    assert 1.9 < info["threshold_factor"] < 2.5  # measured 2.12 local spacings (~2.45 x 1/sqrt(density))
    assert not info["regular"]
    # a rim's points lie around its hole, just outside the cut ball
    for c, R in balls:
        r = min(rims, key=lambda r: np.linalg.norm(r.centre - c))
        d = np.linalg.norm(pts[r.indices] - c, axis=1)
        assert d.min() >= R - 1e-9 and d.max() <= 1.25 * R + 2.5, (R, d.min(), d.max())
        # the normal is the sphere's at the hole (up to sign)
        assert abs(r.normal @ (c / np.linalg.norm(c))) > 0.97


def test_jittered_sphere_finds_holes_down_to_4_spacings():
    holes = [((1, 0, 0), 2.0), ((0, 1, 0), 3.0), ((0, 0, 1), 5.0), ((-1, -1, 0), 8.0)]  # 4-16 spacings across
    pts, balls = synth.sphere_cloud(100_000, holes, seed=2, sampling="jittered")
    rims, info = cloud_hole_rims(pts, return_info=True)
    structure(rims, len(pts))
    ratio = check_exact(rims, balls)
    assert np.all((ratio > 1.0) & (ratio < 1.35)), ratio  # measured 1.06-1.31 (largest for the smallest hole)
    assert info["regular"] and info["threshold_factor"] == pytest.approx(1.5)  # the min_spacings floor binds
    # rims are ordered around the hole: consecutive points are neighbours along the rim
    r = min(rims, key=lambda r: np.linalg.norm(r.centre - balls[3][0]))
    step = np.linalg.norm(np.diff(pts[np.r_[r.indices, r.indices[:1]]], axis=0), axis=1)
    assert np.median(step) < 1.5 and step.max() < 4.0


def test_poisson_torus_finds_exactly_the_holes():
    holes = [(0.0, 0.0, 3.5), (1.5, np.pi / 2, 4.0), (3.0, np.pi, 3.5), (4.5, 0.5, 6.0)]  # outer, top, inner
    pts, balls = synth.torus_cloud(100_000, holes, seed=4)
    rims = cloud_hole_rims(pts)
    ratio = check_exact(rims, balls)
    assert np.all(ratio < 1.35), ratio  # measured 1.10-1.28
    assert not any(r.border for r in rims)


def test_cube_edges_are_creases_not_borders():
    # a closed part with sharp edges and corners: the edges are creases, not boundaries
    pts, balls = synth.cube_cloud(100, [((50, 50, 100), 4.0), ((20, 0, 70), 6.0), ((100, 30, 30), 3.5)], seed=0)
    rims, info = cloud_hole_rims(pts, return_info=True)
    check_exact(rims, balls)
    assert not any(r.border for r in rims)
    assert info["crease_points"] > 1000  # measured 1698 along the 12 edges (1200 spacings)


def test_no_false_holes_on_a_hole_free_poisson_sphere():
    pts, _ = synth.sphere_cloud(200_000, [], seed=3)
    rims, info = cloud_hole_rims(pts, return_info=True)
    assert rims == [], [r.reason for r in rims]
    # ~20 % of a Poisson cloud's points pass the angular-gap test (chance gaps); none is deep enough
    assert 0.15 < info["boundary_points"] / info["n_points"] < 0.3
    assert info["expected_false"] < 0.5


def test_density_step_no_false_holes_and_holes_on_both_sides():
    # north 4x denser than south (spacing 1 and 2): a hole is judged by the sampling where it is
    pts, _ = synth.density_step_sphere_cloud(400_000, [], seed=5)
    rims, info = cloud_hole_rims(pts, return_info=True)
    assert rims == [], [r.reason for r in rims]
    assert info["threshold_factor"] < 2.5  # measured 2.18, as on a uniform cloud (the step does not inflate it)
    holes = [((0, 0, 1), 3.0), ((0, 1, 0.3), 8.0), ((0, 0, -1), 6.0), ((0, -1, -1), 12.0)]  # 3 + 3 spacings
    pts, balls = synth.density_step_sphere_cloud(160_000, holes, seed=5)
    check_exact(cloud_hole_rims(pts), balls)


BUNNY = Path(pymeshlab_dir()) / "bunny.obj" if pymeshlab_dir() else None


@pytest.mark.skipif(BUNNY is None or not BUNNY.exists(), reason="pymeshlab's sample bunny.obj is not installed")
def test_real_scan_bunny_vertices():
    # the watertight bunny reconstruction (28 k vertices) as a bare cloud: no hole, then 5 balls cut
    V = np.array([[float(x) for x in ln.split()[1:4]] for ln in BUNNY.read_text().splitlines()
                  if ln.startswith("v ")])
    rims, info = cloud_hole_rims(V, return_info=True)
    assert rims == [], [r.reason for r in rims]
    assert info["crease_points"] > 0  # the folded ear tips: creases, not boundaries (before the crease test they
    assert len(info["folds"]) == 0    # made 3 groups, caught by the fold rule: surface variation 0.02-0.03)
    s = 0.00534  # median nearest-neighbour distance
    centres = V[np.random.default_rng(0).choice(len(V), 5, replace=False)]
    for R in (4, 10):
        balls = [(c, R * s) for c in centres]
        ratio = check_exact(cloud_hole_rims(synth.cut_balls(V, balls)), balls)
        assert np.all(np.abs(ratio - 1) < 0.15), ratio  # measured 0.95-1.13


# ------------------------------------------------------------------------------------------------------------
# open scans and thin parts


def test_open_patch_reports_its_border_and_its_holes():
    holes = [(100, 100, 2.0), (200, 60, 4.0), (220, 150, 8.0)]
    pts, balls = synth.curved_sheet_cloud(300, 200, holes, seed=5)
    rims = cloud_hole_rims(pts)
    structure(rims, len(pts))
    check_exact(rims, balls)
    borders = [r for r in rims if r.border]
    assert len(borders) == 1
    b = borders[0]
    assert b.inwardness < -0.5 and b.enclosed > 0.95  # measured -0.85 and 1.0
    # the border runs along the patch's outline: its points are on the outer rows and columns of the grid
    assert len(b.indices) > 0.9 * 2 * (300 + 200 - 2)
    # override: every group is a hole
    every = cloud_hole_rims(pts, border="none")
    assert len(every) == len(rims) and not any(r.border for r in every)


def test_scanline_patch_border_and_holes():
    # a range scan's scanlines, 3 times sparser across than along: the empty strips between lines are no holes
    pts, balls = synth.scanline_sheet_cloud([(100, 100, 12.0), (300, 300, 24.0)], seed=0, across=3.0)
    rims = cloud_hole_rims(pts)
    check_exact(rims, balls)
    assert [r.border for r in rims].count(True) == 1


def test_thin_slab_rims_stay_on_their_side():
    # faces 2 spacings apart: balls centred at mid-thickness cut through both faces (two rims), the others only
    # one face (the ball at z = 0 of radius 3 also cuts a disc of radius sqrt(5) from the top face)
    holes = [(60, 60, 1.0, 4.0), (140, 140, 0.0, 3.0), (60, 140, 2.0, 2.0), (140, 60, 1.0, 10.0)]
    pts, _ = synth.slab_cloud(200, 200, holes, seed=6, thickness=2.0, sampling="jittered")
    rims = cloud_hole_rims(pts)
    expected = []  # (centre on the face, face z, radius of the cut on that face)
    for x, y, z, R in holes:
        for face in (0.0, 2.0):
            r = R * R - (face - z) ** 2
            if r >= 4.0:  # a cut of radius >= 2 spacings
                expected.append((np.array([x, y, face]), float(np.sqrt(r))))
    check_exact(rims, expected)
    for r in rims:  # no rim takes points of both faces
        z = pts[r.indices, 2]
        assert np.ptp(z) < 1.0, (r.reason, np.ptp(z))
    borders = [r for r in rims if r.border]
    assert len(borders) == 2 and {round(float(b.centre[2])) for b in borders} == {0, 2}


def test_poisson_slab_holes_do_not_merge_across_faces():
    holes = [(60, 60, 1.0, 6.0), (140, 140, 1.0, 10.0)]
    pts, _ = synth.slab_cloud(200, 200, holes, seed=7, thickness=2.0)
    rims = cloud_hole_rims(pts)
    for r in rims:
        assert np.ptp(pts[r.indices, 2]) < 1.0, r.reason
    holes_found = [r for r in rims if not r.border]
    for x, y, _, R in holes:  # each through-hole: one rim on each face
        for face in (0.0, 2.0):
            c = np.array([x, y, face])
            assert any(np.linalg.norm(r.centre - c) < 0.5 * R for r in holes_found), (x, y, face)


# ------------------------------------------------------------------------------------------------------------
# invalid input


@pytest.mark.parametrize("points, kwargs, message", [
    (np.zeros((100, 2)), {}, "cloud_hole_rims: points must have shape (N, 3), got (100, 2)"),
    (np.zeros(30), {}, "cloud_hole_rims: points must have shape (N, 3), got (30,)"),
    (np.zeros((10, 3)), {}, "cloud_hole_rims: need at least 20 points for k = 16, got 10"),
    (np.zeros((25, 3)), {"k": 32}, "cloud_hole_rims: need at least 33 points for k = 32, got 25"),
    (np.array([[0.0, 0.0, 0.0]] * 10 + [[np.nan, 1.0, 2.0]] + [[1.0, 2.0, 3.0]] * 19), {},
     "cloud_hole_rims: points hold non-finite values (NaN or inf) in 1 point(s), first at row 10"),
    (np.c_[np.arange(30.0), np.zeros(30), np.zeros(30)], {},
     "cloud_hole_rims: the points span no surface (they lie on a line or at one place)"),
    (None, {"k": 4}, "cloud_hole_rims: k must be an integer in [8, 64], got 4"),
    (None, {"angle": 0.0}, "cloud_hole_rims: angle must be in (0, 2 pi) radians, got 0.0"),
    (None, {"false_rate": 1.0}, "cloud_hole_rims: false_rate must be in (0, 1), got 1.0"),
    (None, {"border": "largest"}, "cloud_hole_rims: border must be 'auto' or 'none', got 'largest'"),
    (None, {"normals": np.zeros((50, 3))},
     "cloud_hole_rims: normals hold 50 zero or non-finite row(s), first at row 0"),
    (None, {"normals": np.ones((49, 3))}, "cloud_hole_rims: normals must have shape (50, 3), got (49, 3)"),
    (np.array([["a", "b", "c"]] * 30), {}, "cloud_hole_rims: points must be real numbers, got dtype <U1"),
])
def test_invalid_input(points, kwargs, message):
    if points is None:
        points = np.random.default_rng(0).random((50, 3))
    with pytest.raises(ValueError) as err:
        cloud_hole_rims(points, **kwargs)
    assert str(err.value) == message


def test_given_normals_are_used():
    holes = [((1, 0, 0), 3.0), ((0, 0, 1), 6.0)]
    pts, balls = synth.sphere_cloud(40_000, holes, seed=8, sampling="jittered")
    nrm = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    rims = cloud_hole_rims(pts, normals=nrm * 3.0)
    check_exact(rims, balls)
    for c, _ in balls:  # oriented like the given normals (outward)
        r = min(rims, key=lambda r: np.linalg.norm(r.centre - c))
        assert r.normal @ (c / np.linalg.norm(c)) > 0.97


def test_coincident_points_are_counted_once():
    holes = [((1, 0, 0), 3.0), ((0, 0, 1), 6.0)]
    pts, balls = synth.sphere_cloud(20_000, holes, seed=9, sampling="jittered")
    twice = np.concatenate([pts, pts[::-1]])  # every point twice (merged scans)
    rims, info = cloud_hole_rims(twice, return_info=True)
    assert info["n_points"] == 2 * len(pts) and info["distinct_points"] == len(pts)
    check_exact(rims, balls)
    once = cloud_hole_rims(pts)
    assert sorted(len(r.indices) for r in rims) == sorted(len(r.indices) for r in once)
    for r in rims:  # indices of the first occurrence
        assert r.indices.max() < len(pts)
