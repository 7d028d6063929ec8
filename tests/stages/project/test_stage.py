import numpy as np
import pytest

from stages.project import Project, bin_heights, fit_plane_frame, median_spacing
from stages.types import Scan
from tests.conftest import jittered_grid, make_scan


def rotation(ax, ay):
    cx, sx, cy, sy = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    return ry @ rx


def test_plane_in_rotated_frame_is_recovered():
    R = rotation(0.5, -0.3)
    scan = make_scan(lambda x, y: 0 * x, [], rotation=R, offset=(10, 20, 30), noise=1e-4)
    frame = fit_plane_frame(scan.points)
    assert abs(abs(frame.normal @ R[:, 2]) - 1) < 1e-6
    local = frame.to_local(scan.points)
    assert np.std(local[:, 2]) < 2e-4


def test_plane_fit_ignores_gross_outliers():
    scan = make_scan(lambda x, y: 0.1 * x, [], noise=1e-4)
    rng = np.random.default_rng(3)
    bad = rng.uniform(0, 1.6, (300, 3)) * [1, 1, 50] + [0, 0, 5]  # 1 % of points far above the surface
    frame = fit_plane_frame(np.concatenate([scan.points, bad]))
    expected = np.array([-0.1, 0, 1]) / np.linalg.norm([-0.1, 0, 1])
    assert frame.normal @ expected > 1 - 1e-5


def test_axis_and_normal_frames():
    base = make_scan(lambda x, y: 0.2 * y, [])
    for axis, col in (("x", 0), ("y", 1), ("z", 2)):
        # the same surface with its height along the chosen axis
        pts = np.roll(base.points, col - 2, axis=1)
        f = Project(frame=axis).run(Scan(points=pts))
        assert np.allclose(f.frame.normal, np.eye(3)[col])
        assert np.allclose(np.linalg.det(f.frame.rotation), 1)
        assert np.allclose(f.frame.to_local(pts)[:, 2] + f.frame.origin[col], pts[:, col])
    f = Project(frame=[0, 0, -3]).run(base)
    assert np.allclose(f.frame.normal, [0, 0, -1])


def test_auto_cell_size_follows_spacing():
    xy = jittered_grid(120, 0.02)
    s = median_spacing(xy)
    assert 0.013 < s < 0.02  # a jittered grid's nearest neighbour is a little closer than its pitch
    scan = Scan(points=np.c_[xy, np.zeros(len(xy))])
    f = Project().run(scan)
    assert f.cell_size == pytest.approx(3.0 * f.spacing)
    assert f.spacing == pytest.approx(s)


def test_windowed_spacing_matches_exact():
    xy = jittered_grid(400, 0.01, seed=2)  # 160 000 points: the windowed estimate is used
    from scipy.spatial import cKDTree

    d, _ = cKDTree(xy).query(xy, k=2)
    assert median_spacing(xy) == pytest.approx(np.median(d[:, 1]), rel=0.02)


def test_aggregates_on_hand_made_points():
    # two cells: cell A holds z = 1, 2, 6; cell B holds z = 4
    local = np.array([[0.1, 0.1, 1.0], [0.2, 0.3, 2.0], [0.4, 0.4, 6.0], [1.2, 0.2, 4.0]])
    expect = {"mean": 3.0, "median": 2.0, "min": 1.0, "max": 6.0}
    for agg, value in expect.items():
        origin, height, count, cell = bin_heights(local, cell_size=1.0, aggregate=agg)
        assert np.allclose(origin, [-1, -1])
        assert height.shape == (3, 4)
        assert height[1, 1] == value and height[1, 2] == 4.0
        assert count.sum() == 4 and count[1, 1] == 3
        assert np.isnan(height[0]).all()
        assert list(cell) == [5, 5, 5, 6]


def test_georeferenced_offset_changes_nothing():
    base = make_scan(lambda x, y: 0.1 * np.sin(4 * x), [(0.8, 0.8, 0.2)])
    shifted = Scan(points=base.points + [6.5e5, 4.2e6, 120.0])
    a, b = Project().run(base), Project().run(shifted)
    # coordinates near 4.2e6 are themselves only resolved to ~1e-9 in float64: that is the tolerance
    assert a.shape == b.shape and a.cell_size == pytest.approx(b.cell_size, rel=1e-6)
    # a point within ~1e-9 of a cell edge may change cell: nearly all cells agree, and the holes are the same
    same = a.count == b.count
    assert same.mean() > 0.999
    assert np.allclose(a.height[same], b.height[same], equal_nan=True, atol=1e-8)
    from stages.detect import Detect

    ha, hb = Detect().run(base, a), Detect().run(shifted, b)
    assert [h.cells for h in ha] == [h.cells for h in hb] and len(ha) == 1


def test_closed_object_is_flagged_folded():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(40000, 3))
    sphere = Scan(points=v / np.linalg.norm(v, axis=1, keepdims=True))
    f = Project(frame="z").run(sphere)
    assert f.folded_fraction > 0.5
    flat = Project().run(make_scan(lambda x, y: 0 * x, []))
    assert flat.folded_fraction == 0.0


def test_invalid_options():
    from stages.base import StageError

    with pytest.raises(StageError, match=r"^project: option 'cell_size' must be > 0, got -1 \(or \"auto\"\)$"):
        Project(cell_size=-1)
    with pytest.raises(StageError, match=r"^project: unknown option 'cel_size' \(did you mean 'cell_size'\?\)$"):
        Project(cel_size=1)
    with pytest.raises(StageError, match=r"^project: option 'frame' must be one of 'auto', 'plane', 'local', 'x', 'y', "
                                         r"'z', got 'w'$"):
        Project(frame="w")
    with pytest.raises(StageError, match=r"^project: option 'local_radius' must be >= 0.2, got 0.1$"):
        Project(local_radius=0.1)
    with pytest.raises(StageError, match=r"^project: option 'align' must be true or false, got 'yes'$"):
        Project(align="yes")


def test_footprint_alignment_of_a_turned_strip_and_a_disc():
    from stages.project import footprint_alignment

    rng = np.random.default_rng(8)
    strip = rng.uniform([0, 0], [40, 4], (20_000, 2))
    a = 0.6
    turned = strip @ np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])  # the strip along 0.6 rad
    angle, ratio = footprint_alignment(turned)
    assert angle == pytest.approx(a, abs=2e-3)
    c, s = np.cos(angle), np.sin(angle)
    back = np.c_[turned @ [c, s], turned @ [-s, c]]  # its sides along the axes again
    assert np.ptp(back, axis=0) == pytest.approx([40, 4], abs=0.05)
    assert ratio == pytest.approx(40 * 4 / np.prod(np.ptp(turned, axis=0)), rel=0.01)
    disc = rng.normal(size=(20_000, 2))
    disc = disc[np.hypot(*disc.T) < 1.5]
    assert footprint_alignment(disc)[1] > 0.95  # a round footprint: no rectangle much tighter than the box
    assert footprint_alignment(np.zeros((5, 2))) == (0.0, 1.0)  # no area
    assert footprint_alignment(np.c_[np.arange(5.0), np.arange(5.0)]) == (0.0, 1.0)  # on a line


def test_a_swath_at_45_degrees_is_gridded_along_itself():
    from tests.stages.detect import clouds as synth

    shapes = [synth.Shape("disc", (150.0, 120.0), (10.0,)), synth.Shape("disc", (300.0, 150.0), (14.0,))]
    xy, _ = synth.scanlines(shapes, seed=4, length=500.0, lines=40)
    z = 0.01 * xy[:, 0]
    straight = Project().run(Scan(points=np.c_[xy, z]))
    a = np.pi / 4
    turn = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    scan = Scan(points=np.c_[xy @ turn.T, z])
    field = Project().run(scan)
    # the grid follows the swath: about the cells of the unturned one, not twice them (as with align = false)
    assert field.height.size < 1.1 * straight.height.size
    assert Project(align=False).run(scan).height.size > 1.8 * straight.height.size
    from stages.detect import Detect

    holes = [h for h in Detect().run(scan, field) if h.skip_reason is None]
    centres = field.frame.to_scan(np.c_[[h.centroid for h in holes], np.zeros(len(holes))])[:, :2] @ turn
    assert len(holes) == 2
    assert np.sort(np.round(centres[:, 0] / 50)).tolist() == [3.0, 6.0]  # at x = 150 and 300 along the swath


def test_one_sample_serves_every_sampled_step():
    """Project draws its random sample of the points once (frame fit, footprint alignment, raster check, folded
    fraction): the same frame and fraction, to the bit, as each function drawing its own."""
    from stages.project import aligned_to_footprint, axis_frame, folded_fraction

    rng = np.random.default_rng(5)
    uv = rng.random((260_000, 2)) * [4.0, 1.0]  # more points than the 200 k sample: the sample is a true subset
    z = 0.1 * np.sin(3 * uv[:, 0])
    z[(uv[:, 0] < 1.0) & (rng.random(len(uv)) < 0.5)] += 0.6  # a second sheet over a quarter: folded cells
    c, s = np.cos(0.7), np.sin(0.7)  # a strip turned in its plane: the alignment turns the frame
    pts = np.c_[uv[:, 0] * c - uv[:, 1] * s, uv[:, 0] * s + uv[:, 1] * c, z] + [5e5, 4e6, 100.0]
    field = Project().run(Scan(points=pts))
    frame = aligned_to_footprint(fit_plane_frame(pts), pts)
    assert not np.array_equal(frame.rotation, fit_plane_frame(pts).rotation)  # the alignment did turn it
    assert np.array_equal(field.frame.rotation, frame.rotation) and np.array_equal(field.frame.origin, frame.origin)
    assert field.folded_fraction == folded_fraction(frame.to_local(pts)) > 0.05
    assert np.array_equal(Project(frame="z").run(Scan(points=pts)).frame.origin, axis_frame(pts, "z").origin)
