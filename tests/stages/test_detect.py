import numpy as np
import pytest

from stages.base import StageError
from stages.detect import Detect, find_holes
from stages.project import Project
from tests.conftest import dome, make_scan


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
