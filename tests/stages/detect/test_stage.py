import numpy as np
import pytest

import pipeline
from pipeline.runner import inspect, resolve_pipeline
from stages.base import StageError
from stages.detect import Detect, find_holes
from stages.project import Project
from stages.types import Scan
from tests.conftest import SAMPLES, dome, make_scan
from tests.stages.detect.clouds import Shape, poisson, scanlines


def test_three_known_holes_with_their_areas(dome_scan):
    field = Project().run(dome_scan)
    holes = Detect().run(dome_scan, field)
    assert len(holes) == 3
    true = sorted([np.pi * r * r for r in (0.2, 0.1, 0.08)], reverse=True)
    got = sorted([h.area for h in holes], reverse=True)
    h = field.cell_size
    for t, g, r in zip(true, got, (0.2, 0.1, 0.08)):
        # cells partly covered by points count as data: the area can fall short by about a cell along the rim
        assert t - 2 * np.pi * r * h <= g <= t + 0.5 * np.pi * r * h
    for hole in holes:
        assert hole.skip_reason is None
        assert len(hole.ring_indices) > 20
        # ring points lie in ring cells, and every ring cell's points are there
        rows, cols = hole.window
        ny, nx = field.shape
        rr, cc = np.nonzero(hole.ring_mask)
        flat = set(((rr + rows.start) * nx + cc + cols.start).tolist())
        assert set(field.point_cell[hole.ring_indices].tolist()) == flat
        assert (field.point_cell[np.isin(field.point_cell, list(flat))].size == hole.ring_indices.size)


def test_border_connected_gaps_are_not_holes():
    known = np.ones((10, 12), dtype=bool)
    known[0, :] = known[-1, :] = known[:, 0] = known[:, -1] = False  # the margin
    known[1:5, 1:3] = False  # a bay open to the outside
    known[6, 6] = False  # a real one-cell hole
    labels, windows = find_holes(known, ring_width=2)
    assert labels.max() == 1 and labels[6, 6] == 1 and labels[2, 2] == 0
    assert windows == [(slice(4, 9), slice(4, 9))]


def test_diagonal_gap_joins_by_eight_connectivity():
    known = np.ones((8, 8), dtype=bool)
    known[0, :] = known[-1, :] = known[:, 0] = known[:, -1] = False
    known[3, 3] = known[4, 4] = False  # touch at a corner: one hole
    labels, _ = find_holes(known)
    assert labels.max() == 1


def test_island_inside_a_hole_keeps_one_annular_hole():
    scan = make_scan(dome, [(0.8, 0.8, 0.25)])
    # put an island of data back in the middle of the hole
    from stages.types import Scan
    from tests.conftest import jittered_grid

    xy = jittered_grid(160, 0.01, seed=5)
    island = xy[np.hypot(xy[:, 0] - 0.8, xy[:, 1] - 0.8) < 0.06]
    pts = np.concatenate([scan.points, np.c_[island, dome(island[:, 0], island[:, 1])]])
    scan = Scan(points=pts)
    field = Project().run(scan)
    holes = Detect().run(scan, field)
    assert len(holes) == 1
    hole = holes[0]
    # the annulus: its area is the disc minus the island, and its centroid is the disc's centre
    assert hole.area == pytest.approx(np.pi * (0.25**2 - 0.06**2), rel=0.12)
    centre = field.frame.to_scan(np.array([[*hole.centroid, 0.0]]))[0][:2]
    assert np.allclose(centre, [0.8, 0.8], atol=field.cell_size)
    # the island's cells are data inside the hole's window, and its points belong to the ring
    rows, cols = hole.window
    window_known = field.known[rows, cols]
    iy, ix = np.argwhere(hole.mask).mean(axis=0).round().astype(int)
    assert window_known[iy, ix] and not hole.mask[iy, ix]
    assert np.isin(np.arange(len(scan.points) - len(island), len(scan.points)), hole.ring_indices).all()


def test_min_and_max_area(dome_scan):
    field = Project().run(dome_scan)
    small = Detect(min_area=0.05).run(dome_scan, field)
    assert len(small) == 1
    capped = Detect(max_area=0.05).run(dome_scan, field)
    assert len(capped) == 3
    reasons = [h.skip_reason for h in capped if h.skip_reason]
    assert len(reasons) == 1 and reasons[0].startswith("area ") and "exceeds max_area = 0.05" in reasons[0]
    assert [h.skip_reason for h in Detect(max_cells=10).run(dome_scan, field)].count(None) == 0


def test_invalid_options():
    with pytest.raises(StageError, match=r"^detect: min_area \(2\) is larger than max_area \(1\)$"):
        Detect(min_area=2, max_area=1)
    with pytest.raises(StageError, match=r"^detect: option 'ring_width' must be >= 1, got 0$"):
        Detect(ring_width=0)


# --- holes told from sampling gaps (issue 14): random and scanline clouds with known holes ---------------------

SHAPES = {
    "poisson": [Shape("disc", (100.0, 100.0), (6.0,)), Shape("disc", (300.0, 250.0), (15.0,)),
                Shape("ellipse", (250.0, 90.0), (25.0, 10.0), 0.5)],
    "scanlines": [Shape("disc", (150.0, 100.0), (8.0,)), Shape("disc", (400.0, 200.0), (15.0,)),
                  Shape("rect", (300.0, 120.0), (40.0, 20.0))],
}


def _cloud(kind):
    shapes = SHAPES[kind]
    if kind == "poisson":  # density 1: spacing 1
        xy, _ = poisson(160_000, shapes, seed=5)
    else:  # lines 5 apart, points 1 apart along them, two overlapping swaths
        xy, _ = scanlines(shapes, seed=3, length=600.0, lines=50)
    return Scan(points=np.c_[xy, 0.02 * xy[:, 0] + 3 * np.sin(xy[:, 1] / 60)]), shapes


@pytest.mark.parametrize("kind", ["poisson", "scanlines"])
def test_random_and_scanline_clouds_give_exactly_their_true_holes(kind):
    scan, shapes = _cloud(kind)
    found = inspect(scan, resolve_pipeline(None, settings={"project.frame": "z"}))
    d = found.detection
    assert d["gaps"] == "sampling" and d["false_rate"] == 1e-6 and d["found"] == 3 and d["below_cell"] == 0
    assert len(found.holes) == len(shapes)
    origin = found.field.frame.origin[:2]
    for shape in shapes:
        [hole] = [h for h in found.holes if shape.contains((h.centroid + origin)[None])[0]]
        # measured hole / shape area: poisson 0.88 (r 6), 0.99 (r 15), 0.98 (ellipse); scanlines 0.73 (r 8: whole
        # line segments are what the sampling resolves), 0.92 (r 15), 0.88 (rect)
        assert 0.6 < hole.area / shape.area < 1.4, (shape, hole.area)
    if kind == "poisson":  # the local sampling the report gives: density 1, spacing 1, threshold 2.36 spacings
        assert abs(d["local_spacing_median"] - 1.0) < 0.05 and 2.0 < d["threshold_median"] < 2.8
        assert not d["regular"]
    else:
        assert d["regular"] and d["anisotropy"] > 2  # measured 2.9
    # every enclosed empty cell region, the rule for grid-like sampling, reads the sampling gaps as holes
    # (measured 5596 and 263)
    cells = inspect(scan, resolve_pipeline(None, settings={"project.frame": "z", "detect.gaps": "cells"}))
    assert len(cells.holes) > 200


def test_random_cloud_repair_adds_points_in_its_holes_only():
    scan, shapes = _cloud("poisson")
    res = pipeline.repair(scan, method="fill.biharmonic", settings={"project.frame": "z"})
    assert [h["status"] for h in res.report["holes"]] == ["filled"] * 3
    new = res.scan.points[res.scan.synthetic == 1]
    inside = np.any([s.contains(new[:, :2]) for s in shapes], axis=0)
    # measured 97.5 % inside; the others lie within a cell of a rim
    assert inside.mean() > 0.95
    grown = [Shape(s.kind, s.center, tuple(v + 2.0 * res.field.cell_size for v in s.size), s.angle) for s in shapes]
    assert np.any([s.contains(new[:, :2]) for s in grown], axis=0).all()
    # at the scan's own density (1 point per unit area): measured 1717 new points for 1611 units^2 of holes
    assert 0.7 < len(new) / sum(s.area for s in shapes) < 1.3
    assert res.report["detection"]["gaps"] == "sampling"


def test_grid_like_samples_keep_the_cell_rule():
    found = inspect(SAMPLES / "nielson_georef.las", resolve_pipeline(None))
    assert found.detection["gaps"] == "cells" and found.detection["rule"].endswith("(auto: grid-like sampling)")
    assert "auto" not in found.detection
    forced = inspect(SAMPLES / "nielson_georef.las", resolve_pipeline(None, settings={"detect.gaps": "sampling"}))
    # the sampling rule drops the two one-cell chance gaps of this jittered grid and keeps its three holes
    assert sorted(h.cells for h in found.holes) == [1, 1, 106, 163, 512]
    assert sorted(h.cells for h in forced.holes) == [106, 163, 512]


def _two_lattices(sparse_pitch, shapes):
    from tests.stages.detect.clouds import cut

    rng = np.random.default_rng(2)
    dense = np.stack(np.meshgrid(np.arange(0, 300, 1.0), np.arange(0, 400, 1.0)), -1).reshape(-1, 2)
    sparse = np.stack(np.meshgrid(np.arange(300, 600, sparse_pitch), np.arange(0, 400, sparse_pitch)),
                      -1).reshape(-1, 2)
    xy = np.r_[dense + rng.uniform(-0.3, 0.3, dense.shape),
               sparse + rng.uniform(-0.3 * sparse_pitch, 0.3 * sparse_pitch, sparse.shape)]
    xy = cut(xy, shapes)
    return Scan(points=np.c_[xy, 0.01 * np.sin(xy[:, 0] / 20)])


@pytest.mark.parametrize("sparse_pitch, cell_rule_holes", [(2.0, 997), (3.0, 18)])
def test_grid_like_cloud_with_a_density_step_takes_the_sampling_rule(sparse_pitch, cell_rule_holes):
    # two jittered lattices side by side, pitches 1 and 2 or 3: the cells of the denser part are chance gaps of the
    # sparser one
    shapes = [Shape("disc", (150, 200), (12,)), Shape("disc", (450, 200), (15,)), Shape("disc", (80, 80), (3,))]
    scan = _two_lattices(sparse_pitch, shapes)
    field = Project().run(scan)
    holes, det = Detect().detect(scan, field)
    assert det["gaps"] == "sampling"
    step = {2.0: "0.28", 3.0: "0.21"}[sparse_pitch]
    assert det["auto"] == (f"grid-like sampling with a density step (tiles of 8 x 8 cells down to {step} x the "
                           "median's points a known cell, below 0.4): the sampling rule")
    assert det["pitch"] is None and "below_cell_rule" not in det  # (no lattice rule: no pitch of one)
    assert len(holes) == 3
    centres = field.frame.to_scan(np.c_[[h.centroid for h in holes], np.zeros(3)])[:, :2]
    for sh in shapes:
        assert sh.contains(centres).sum() == 1, sh
    assert len(Detect(gaps="cells").detect(scan, field)[0]) == cell_rule_holes


def test_lattice_rule_of_grid_like_clouds_needs_an_even_density():
    # pitches 1 and 1.5 side by side: the cell rule holds (the sparser lattice still fills its cells), but the
    # squares of one global pitch would be chance gaps of the sparser one, so the rule of holes smaller than a cell
    # is not applied (and the report says why)
    shapes = [Shape("disc", (150, 200), (12,)), Shape("disc", (450, 200), (15,)), Shape("disc", (80, 80), (3,))]
    scan = _two_lattices(1.5, shapes)
    holes, det = Detect().detect(scan, Project().run(scan))
    assert det["gaps"] == "cells" and "pitch" not in det and "auto" not in det
    assert det["below_cell_rule"] == ("not applied: the density is uneven (tiles of 8 x 8 cells from 0.47 to 1.18 x "
                                      "the median's points a cell)")
    assert len(holes) == 3


def test_lattice_rule_of_grid_like_clouds_of_even_density():
    rng = np.random.default_rng(2)
    dense = np.stack(np.meshgrid(np.arange(0, 300, 1.0), np.arange(0, 400, 1.0)), -1).reshape(-1, 2)
    xy = dense + rng.uniform(-0.3, 0.3, dense.shape)
    one = Scan(points=np.c_[xy, 0.0 * xy[:, 0]])
    holes, det = Detect().detect(one, Project().run(one))
    assert holes == [] and det["below_cell"] == 0 and det["pitch"] == pytest.approx(1.0, rel=0.02)


def test_lattice_rule_needs_enough_tiles_to_judge_the_density():
    rng = np.random.default_rng(0)
    xy = np.stack(np.meshgrid(np.arange(20.0), np.arange(20.0)), -1).reshape(-1, 2) + rng.uniform(-0.3, 0.3, (400, 2))
    scan = Scan(points=np.c_[xy, 0.0 * xy[:, 0]])
    holes, det = Detect().detect(scan, Project().run(scan))
    assert det["gaps"] == "cells" and holes == []
    assert det["below_cell_rule"] == "not applied: fewer than 4 tiles of 8 x 8 known cells to judge the density by"
