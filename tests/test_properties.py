"""Property tests (hypothesis): fills never touch known cells and stitching keeps every original point bit for
bit; no stage changes its input; PLY and LAS round-trip points bit for bit; output is finite for random smooth
surfaces with random holes. Small example counts (each repair is ~0.1 s), fixed seeds (derandomize)."""

from __future__ import annotations

import datetime

import numpy as np
import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import pipeline
from pipeline.registry import STAGES
from stages.fill.contract import rim_plane, ring_points, sane_height_range
from stages.load import read_scan, write_las, write_las_points, write_points_ply
from stages.types import Scan
from tests.conftest import jittered_grid
from tests.stages.test_side_effects import digest

FAST = settings(max_examples=12, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
ROUND = settings(max_examples=40, deadline=None, derandomize=True, database=None,
                 suppress_health_check=[HealthCheck.function_scoped_fixture])

coef = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


@st.composite
def holed_surfaces(draw):
    """A random smooth surface over [0, 1]^2 (tilt, quadric, a sine bump), 1-3 random disc holes, jitter seed:
    ``(scan, truth)`` with ``truth(x, y)`` the surface."""
    a = draw(st.lists(coef, min_size=6, max_size=6))
    k = draw(st.floats(0.5, 4.0))
    holes = draw(st.lists(st.tuples(st.floats(0.25, 0.75), st.floats(0.25, 0.75), st.floats(0.09, 0.16)),
                          min_size=1, max_size=3))
    seed = draw(st.integers(0, 2**16))
    xy = jittered_grid(45, 1.0 / 44, seed=seed)
    keep = np.ones(len(xy), dtype=bool)
    for cx, cy, r in holes:
        keep &= np.hypot(xy[:, 0] - cx, xy[:, 1] - cy) > r
    x, y = xy[keep, 0], xy[keep, 1]

    def truth(x, y):
        return a[0] + a[1] * x + a[2] * y + a[3] * x * x + a[4] * x * y + 0.2 * a[5] * np.sin(k * x) * np.cos(k * y)

    return Scan(points=np.c_[x, y, truth(x, y)]), truth


def holed_scans():
    """:func:`holed_surfaces` without the truth (the same draws)."""
    return holed_surfaces().map(lambda case: case[0])


def fill_errors(scan, res, truth):
    """RMSE against ``truth`` of the new points of ``res``, and of the same points (local xy kept, local height
    replaced) under two crude fills of each hole: ``flat`` at its ring points' mean height, ``plane`` their
    least-squares plane. Returns (rmse of the fill, {"flat": rmse, "plane": rmse})."""
    field, n = res.field, scan.n_points
    new = field.frame.to_local(res.scan.points[n:])
    owner = np.zeros(field.shape, dtype=np.int64)  # hole id of every hole cell
    for h in res.holes:
        owner[h.window][h.mask] = h.id
    ix = np.floor((new[:, 0] - field.grid_origin[0]) / field.cell_size).astype(np.int64)
    iy = np.floor((new[:, 1] - field.grid_origin[1]) / field.cell_size).astype(np.int64)
    hole_of = owner[iy, ix]
    crude = {"flat": new.copy(), "plane": new.copy()}
    for h in res.holes:
        at = hole_of == h.id
        ring = ring_points(scan, field, h)
        a, b, c = rim_plane(ring)
        crude["flat"][at, 2] = ring[:, 2].mean()
        crude["plane"][at, 2] = a + b * new[at, 0] + c * new[at, 1]
    assert (hole_of > 0).all()

    def rmse(local):
        p = field.frame.to_scan(local)
        return float(np.sqrt(np.mean((p[:, 2] - truth(p[:, 0], p[:, 1])) ** 2)))

    return rmse(new), {k: rmse(v) for k, v in crude.items()}


@FAST
@given(holed_surfaces())
def test_fill_touches_only_empty_cells_and_keeps_originals(case):
    scan, truth = case
    res = pipeline.repair(scan, method="fill.biharmonic")
    field, n = res.field, scan.n_points
    out = res.scan
    assert res.holes and len(out.points) > n  # a disc of radius >= 0.09 always empties a cell (0.068)
    # originals bit for bit, in order; new points flagged and finite
    assert out.points[:n].tobytes() == scan.points.tobytes()
    assert not out.synthetic[:n].any() and out.synthetic[n:].all()
    assert np.isfinite(out.points).all()
    by_id = {h.id: h for h in res.holes}
    known = field.known
    for p in res.patches:
        hole = by_id[p.hole_id]
        rows, cols = hole.window
        # the biharmonic patch covers exactly the hole's (empty) cells, never a known one
        assert not (p.mask & known[rows, cols]).any()
        assert np.array_equal(p.mask, hole.mask)
        if p.surface is not None:
            assert np.isfinite(p.heights).all()
            lo, hi = sane_height_range(ring_points(scan, field, hole), hole)
            assert lo <= p.heights.min() and p.heights.max() <= hi
    # and it fills: the sane range above is the stage's own clip, which a flat fill passes too. Measured over
    # 1300 random draws of this strategy: the biharmonic's error is at most 0.57 of the flat fill's at each ring's
    # mean (median 0.05). A bound against the ring's least-squares plane cannot hold on every draw (the draws vary
    # with the constants hypothesis collects from the loaded modules): the biharmonic loses to it on 2.3 % of them,
    # a defect of its rim heights (tests/stages/fill/test_biharmonic.py, xfail); a ring quadric beats it on 66 %
    err, crude = fill_errors(scan, res, truth)
    assert err < 0.8 * crude["flat"] + 1e-9 * (1.0 + np.abs(scan.points[:, 2]).max()), (err, crude)
    # every new point lies in a cell that was empty
    new = field.frame.to_local(out.points[n:])
    ix = np.floor((new[:, 0] - field.grid_origin[0]) / field.cell_size).astype(np.int64)
    iy = np.floor((new[:, 1] - field.grid_origin[1]) / field.cell_size).astype(np.int64)
    assert not known[iy, ix].any()


@FAST
@given(holed_scans(), st.booleans())
def test_every_stage_leaves_its_input_unchanged(scan, with_colors):
    if with_colors:
        scan = Scan(points=scan.points, colors=np.random.default_rng(0).uniform(0, 1, (scan.n_points, 3)),
                    intensity=np.arange(scan.n_points, dtype=float))
    before = digest(scan)
    field = STAGES["project"]().run(scan)
    f_before = digest(field)
    holes = STAGES["detect"]().run(scan, field)
    h_before = digest(holes)
    patches = [STAGES["fill.biharmonic"]().run(scan, field, h) for h in holes]
    p_before = digest(patches)
    stitched = STAGES["stitch"]().run(scan, field, holes, patches)
    assert (digest(scan), digest(field), digest(holes), digest(patches)) == (before, f_before, h_before, p_before)
    assert stitched.scan.points[:scan.n_points].tobytes() == scan.points.tobytes()


finite64 = st.floats(allow_nan=False, allow_infinity=False, width=64)


@ROUND
@given(hnp.arrays(np.float64, st.tuples(st.integers(3, 60), st.just(3)), elements=finite64),
       st.booleans())
def test_ply_round_trip_is_bit_for_bit(tmp_path_factory, points, flag):
    path = tmp_path_factory.mktemp("ply") / "p.ply"
    synthetic = (np.arange(len(points)) % 2).astype(np.uint8) if flag else None
    write_points_ply(path, points, synthetic=synthetic)
    back = read_scan(path)
    assert back.points.dtype == np.float64
    assert back.points.tobytes() == np.ascontiguousarray(points).tobytes()  # -0.0, subnormals, 1e308 too
    if flag:
        assert np.array_equal(back.synthetic, synthetic)


@ROUND
@given(hnp.arrays(np.int64, st.tuples(st.integers(3, 60), st.just(3)), elements=st.integers(-2**31, 2**31 - 1)),
       st.sampled_from([0.001, 0.01, 0.25, 1e-4]), st.sampled_from([0.0, 1e6, -123.5, 4.5e6]),
       st.integers(0, 20))
def test_las_round_trip_is_bit_for_bit(tmp_path_factory, records, scale, offset, n_new):
    d = tmp_path_factory.mktemp("las")
    points = records * scale + offset  # what a LAS file with these records encodes, as laspy computes it
    src = write_las_points(d / "in.las", points, scale=scale, offsets=[offset] * 3,
                           creation_date=datetime.date(2024, 1, 1))
    scan = read_scan(src)
    assert scan.points.tobytes() == points.tobytes()
    # write_las keeps the input's records bit for bit and appends new points
    rng = np.random.default_rng(len(records))
    new = points[rng.integers(0, len(points), n_new)]
    out = write_las(d / "out.las", scan, np.concatenate([scan.points, new]),
                    np.r_[np.zeros(len(points), np.uint8), np.ones(n_new, np.uint8)])
    again = read_scan(out)
    assert again.points[:len(points)].tobytes() == points.tobytes()
    assert np.array_equal(again.synthetic, np.r_[np.zeros(len(points)), np.ones(n_new)])
    orig = scan.las["points"]
    for name in orig.dtype.names:
        assert np.array_equal(again.las["points"][name][:len(points)], orig[name]), name


@FAST
@seed(2)  # derandomize hashes the test's source: each edit redrew these examples, which cost 8-45 s (fill.auto
# cross-validates every hole of more than 12 cells); this seed's cost 8 s
@given(holed_surfaces(), st.sampled_from(["mean", "median", "min", "max"]), st.integers(1, 6))
def test_output_is_finite_for_any_smooth_surface(case, aggregate, ring_width):
    scan, truth = case
    res = pipeline.repair(scan, project__aggregate=aggregate, detect__ring_width=ring_width)
    assert np.isfinite(res.scan.points).all()
    assert res.scan.points[:scan.n_points].tobytes() == scan.points.tobytes()
    for h in res.report["holes"]:
        assert h["status"] in ("filled", "fallback", "skipped"), h
        assert all(np.isfinite(v) for v in h["achieved"].values())
    if len(res.scan.points) > scan.n_points:  # and the default fill (fill.auto) fills: measured over 136 random
        # draws, at most 0.51 of the flat fill's error at each ring's mean (median 0.04), whatever the aggregate;
        # not always below the ring plane's: above it on 1 draw in 3 with ring_width 1 (holes of a few cells take the
        # biharmonic, which then sees a single ring of cells), never with wider rings (76 draws, at most 0.51)
        err, crude = fill_errors(scan, res, truth)
        assert err < 0.8 * crude["flat"] + 1e-9 * (1.0 + np.abs(scan.points[:, 2]).max()), (err, crude)
