"""The fill contract: a method that fails on a hole (raises, returns non-finite or absurd heights) falls back to
fill.biharmonic with status 'fallback' and the reason; biharmonic itself failing gives 'failed'."""

import numpy as np
import pytest

from stages.fill.biharmonic import FillBiharmonic, GridSurface, inpaint_biharmonic_unclipped
from stages.fill.contract import FillStage, hole_region
from stages.project import Project
from stages.detect import Detect
from tests.conftest import dome, make_scan


class Raising(FillStage):
    name = "fill.test_raising"
    help = "raises"

    def fill(self, scan, field, hole):
        raise np.linalg.LinAlgError("Matrix is singular")


class NonFinite(FillStage):
    name = "fill.test_nan"
    help = "returns NaN"

    def fill(self, scan, field, hole):
        return self.make_patch(field, hole, lambda xy: np.full(len(np.atleast_2d(xy)), np.nan))


class Exploding(FillStage):
    name = "fill.test_explode"
    help = "returns huge heights"

    def fill(self, scan, field, hole):
        s = FillBiharmonic().fill(scan, field, hole).surface
        return self.make_patch(field, hole, lambda xy: s(xy) + 1e6)


@pytest.fixture(scope="module")
def case():
    scan = make_scan(dome, [(0.8, 0.8, 0.2)], n=100, spacing=0.016)
    field = Project().run(scan)
    holes = Detect().run(scan, field)
    return scan, field, holes[0]


@pytest.mark.parametrize("cls, reason", [
    (Raising, "fill.test_raising failed: LinAlgError: Matrix is singular"),
    (NonFinite, "fill.test_nan failed: RuntimeError: "),
    (Exploding, "fill.test_explode failed: RuntimeError: heights ["),
])
def test_failures_fall_back_to_biharmonic(case, cls, reason):
    scan, field, hole = case
    patch = cls().run(scan, field, hole)
    assert patch.status == "fallback"
    assert patch.method == "fill.biharmonic"
    assert patch.reason.startswith(reason)
    assert np.isfinite(patch.heights).all() and patch.surface is not None
    reference = FillBiharmonic().run(scan, field, hole)
    assert np.allclose(patch.heights, reference.heights)


def test_non_finite_message_counts_cells(case):
    scan, field, hole = case
    patch = NonFinite().run(scan, field, hole)
    assert patch.reason == f"fill.test_nan failed: RuntimeError: {hole.cells} non-finite heights"


def test_biharmonic_failure_is_failed_not_fatal(case, monkeypatch):
    scan, field, hole = case
    import stages.fill.biharmonic as fill

    monkeypatch.setattr(fill, "inpaint_biharmonic_unclipped", lambda *a: (_ for _ in ()).throw(MemoryError()))
    patch = FillBiharmonic().run(scan, field, hole)
    assert patch.status == "failed" and patch.reason == "MemoryError" and patch.surface is None


def midpoint_measures(surface, region, plane, n=10):
    """Volume between ``surface`` and ``plane`` (a, b, c) and area of its graph over the region's cells: an n x n
    midpoint rule per cell, slopes by central differences of the values (not the contract's Gauss rule and the
    surface's own gradient)."""
    h = region.cell_size
    u = (np.arange(n) + 0.5) / n - 0.5
    pts = (region.cell_centers[:, None, :] + h * np.stack(np.meshgrid(u, u), -1).reshape(1, -1, 2)).reshape(-1, 2)
    w = h * h / n**2
    volume = np.sum(surface(pts) - (plane[0] + plane[1] * pts[:, 0] + plane[2] * pts[:, 1])) * w
    e = 1e-6 * h
    gx = (surface(pts + [e, 0]) - surface(pts - [e, 0])) / (2 * e)
    gy = (surface(pts + [0, e]) - surface(pts - [0, e])) / (2 * e)
    return float(volume), float(np.sum(np.sqrt(1 + gx**2 + gy**2)) * w)


def test_achieved_volume_and_area_are_measured(case):
    from stages.fill.contract import rim_plane, ring_points

    scan, field, hole = case
    patch = FillBiharmonic().run(scan, field, hole)
    assert set(patch.achieved) >= {"volume", "area"}
    assert patch.achieved["area"] >= hole.area  # a graph's area is at least its footprint's
    # the measures are the patch's, above the ring's least-squares plane (measured 4e-5 / 1e-5 relative)
    volume, area = midpoint_measures(patch.surface, hole_region(field, hole), rim_plane(ring_points(scan, field, hole)))
    assert patch.achieved["volume"] == pytest.approx(volume, rel=5e-4)
    assert patch.achieved["area"] == pytest.approx(area, rel=1e-4)
    assert patch.seconds > 0


def test_unclipped_inpainting_rises_above_the_known_range():
    y, x = np.mgrid[0:40, 0:40]
    img = -((x - 20.0) ** 2 + (y - 20.0) ** 2) / 100.0  # a paraboloid cap, peak 0 at the centre
    hole = (x - 20) ** 2 + (y - 20) ** 2 < 64
    from skimage.restoration import inpaint_biharmonic

    clipped = inpaint_biharmonic(np.where(hole, 0, img), hole)
    ours = inpaint_biharmonic_unclipped(np.where(hole, 0, img), hole)
    known_max = img[~hole].max()
    assert clipped[hole].max() <= known_max + 1e-12  # scikit-image's clip
    assert ours[hole].max() > known_max + 0.3
    assert np.abs(ours[hole] - img[hole]).max() < 0.05  # a quadratic is biharmonic: recovered


def test_grid_surface_interpolates_and_differentiates():
    y, x = np.mgrid[0:8, 0:9]
    h = 0.5
    vals = 2.0 * (x + 0.5) * h + 3.0 * (y + 0.5) * h  # a plane at the cell centres
    s = GridSurface((0.0, 0.0), h, vals)
    xy = np.array([[1.3, 2.1], [3.0, 0.7]])
    assert np.allclose(s(xy), 2 * xy[:, 0] + 3 * xy[:, 1])
    assert np.allclose(s.gradient(xy), [[2, 3], [2, 3]])


def test_colors_and_intensity_of_new_points_come_from_the_ring():
    from pipeline import repair
    from stages.types import Scan

    base = make_scan(dome, [(0.8, 0.8, 0.2)], n=100, spacing=0.016)
    red = np.clip(base.points[:, 0] / 1.6, 0, 1)
    colors = np.c_[red, np.full(len(red), 0.5), 1 - red]
    scan = Scan(points=base.points, colors=colors, intensity=100 * base.points[:, 1])
    res = repair(scan)
    new = res.scan.synthetic == 1
    pts = res.scan.points[new]
    # a colour ramp is carried through the hole (biharmonic inpainting of the ring's cell means reproduces it;
    # measured max error 0.013, from the cell means)
    assert np.allclose(res.scan.colors[new][:, 0], pts[:, 0] / 1.6, atol=0.03)
    assert np.allclose(res.scan.colors[new][:, 1], 0.5)
    assert np.allclose(res.scan.intensity[new], 100 * pts[:, 1], atol=5)  # measured max 2.4 of a range of 160
    assert np.array_equal(res.scan.colors[~new], colors)


def test_centre_heights_option(case):
    """On a smooth jittered scan the known cells at their centre heights give the lower in-hole error (why it is
    the default); ``centre_heights = false`` inpaints the plain cell means; the option is validated."""
    from stages.base import StageError

    scan, _, _ = case
    field = Project(frame="z").run(scan)
    hole = Detect().run(scan, field)[0]
    errors = {}
    for flag in (True, False):
        patch = FillBiharmonic(centre_heights=flag).run(scan, field, hole)
        assert patch.status == "filled" and patch.params == {"centre_heights": flag}
        centres = hole_region(field, hole, patch.mask).cell_centers  # where the patch's heights are
        p = field.frame.to_scan(np.c_[centres, patch.heights])
        errors[flag] = float(np.sqrt(np.mean((p[:, 2] - dome(p[:, 0], p[:, 1])) ** 2)))
    assert errors[True] < 0.7 * errors[False]  # measured 0.0112 vs 0.0239
    with pytest.raises(StageError, match=r"^fill.biharmonic: option 'centre_heights' must be true or false, "
                                         r"got 'yes'$"):
        FillBiharmonic(centre_heights="yes")


@pytest.mark.parametrize("stage_name", sorted(n for n in __import__("pipeline.registry", fromlist=["STAGES"]).STAGES
                                              if n.startswith("fill.") and n != "fill.auto"))
def test_fill_surface_is_the_fills_surface(case, stage_name):
    """fill.auto's held-out problems read ``fill_surface``: the very surface ``fill`` gives, bit for bit (a stage
    may leave report figures out there, never change the fill)."""
    from pipeline.registry import STAGES

    scan, field, hole = case
    stage = STAGES[stage_name]()
    xy = hole_region(field, hole).cell_centers
    assert np.array_equal(stage.fill_surface(scan, field, hole)(xy), stage.fill(scan, field, hole).surface(xy))
