"""fill.plateau (stages/fill/plateau.py): on piecewise-flat data (plateaus and slanted planes with straight depth
edges across the hole) the fill keeps the edges where a smooth fill (fill.biharmonic) or a flat one (the ring's
least-squares plane) blurs them; on a plane it is exact; it never overshoots the heights next to it."""

from dataclasses import replace

import numpy as np
import pytest

from pipeline.runner import inspect, resolve_pipeline
from stages.base import StageError
from stages.fill.biharmonic import FillBiharmonic
from stages.fill.contract import rim_plane, ring_points
from stages.fill.plateau import FillPlateau, plateau_fill, robust_centre_heights
from stages.types import Scan
from tests.conftest import dome, jittered_grid, make_scan


def terraces(x, y):
    """Three plateaus, 0.25 apart, on a gentle slope; two straight parallel depth edges at 28.6 degrees."""
    s = np.cos(0.5) * x + np.sin(0.5) * y
    return 0.05 * y + np.where(s < 0.62, 0.0, np.where(s < 0.80, 0.25, 0.5))


def tilted_step(x, y):
    """Two slanted planes (slope 0.45) with a 0.2 step along the diagonal x + y = 1."""
    return 0.4 * x + 0.2 * y + np.where(x + y < 1.0, 0.0, -0.2)


def block(x, y):
    """A raised block (0.3) on a gentle slope, its corner (0.5, 0.45) inside the hole."""
    return np.where((x > 0.5) & (y > 0.45), 0.3, 0.0) + 0.1 * x


def _found(surface, n, radius, centre, seed=0):
    xy = jittered_grid(n, 1.0 / (n - 1), seed=seed)
    xy = xy[np.hypot(xy[:, 0] - centre[0], xy[:, 1] - centre[1]) > radius]
    z = surface(xy[:, 0], xy[:, 1]) + np.random.default_rng(seed + 1).normal(0, 0.003, len(xy))
    return inspect(Scan(points=np.c_[xy, z]), resolve_pipeline(None, settings={"project.frame": "z"}))


@pytest.fixture(scope="module")
def terraced():
    """terraces() on a 90 x 90 jittered grid (noise 0.003), one disc hole of radius 0.16 (107 cells) that both
    edges cross."""
    return _found(terraces, 90, 0.16, (0.55, 0.5))


@pytest.fixture(scope="module")
def stepped():
    """tilted_step() on a 70 x 70 jittered grid (noise 0.003), one disc hole of radius 0.14 (51 cells) on the step."""
    return _found(tilted_step, 70, 0.14, (0.5, 0.5))


def _scores(found, surface):
    """RMSE at the hole cells' centres of fill.plateau, fill.biharmonic and the ring's least-squares plane."""
    (hole,) = found.holes
    rows, cols = hole.window
    iy, ix = np.mgrid[rows, cols]
    at = found.field.cell_centers(iy, ix)[hole.mask]
    o = found.field.frame.origin
    want = surface(at[:, 0] + o[0], at[:, 1] + o[1]) - o[2]

    def rms(z):
        return float(np.sqrt(np.mean((z - want) ** 2)))

    patch = FillPlateau().run(found.scan, found.field, hole)
    assert patch.status == "filled" and patch.method == "fill.plateau", patch.reason
    bih = FillBiharmonic().run(found.scan, found.field, hole)
    a, b, c = rim_plane(ring_points(found.scan, found.field, hole))
    return patch, rms(patch.surface(at)), rms(bih.surface(at)), rms(a + b * at[:, 0] + c * at[:, 1])


def test_three_plateaus_keep_both_edges(terraced):
    patch, err, bih, plane = _scores(terraced, terraces)
    # measured: plateau 0.0371, biharmonic 0.0863, ring plane 0.0775 (the flat ring mean 0.137; the Huber-TGV fill
    # without the split, segment = false, 0.0775); the edges are continued straight across the hole, the error is in
    # the cells the edges run through
    assert patch.extra["pieces"] == 3
    assert err < 0.5 * bih and err < 0.55 * plane, (err, bih, plane)


def test_slanted_planes_with_a_step(stepped):
    patch, err, bih, plane = _scores(stepped, tilted_step)
    # measured: plateau 0.0221, biharmonic 0.0608, ring plane 0.0693: each side continues its own slope
    assert patch.extra["pieces"] == 2
    assert err < 0.5 * bih and err < 0.45 * plane, (err, bih, plane)


def test_a_block_corner_inside_the_hole():
    found = _found(block, 70, 0.12, (0.52, 0.49))
    patch, err, bih, plane = _scores(found, block)
    # measured (35 cells): plateau 0.0477, biharmonic 0.1025, ring plane 0.136; both edges run on to the corner
    # (continued by moving least squares instead, the corner is cut: 0.182)
    assert patch.extra["pieces"] == 2
    assert err < 0.6 * bih and err < 0.45 * plane, (err, bih, plane)


def test_one_sheet_is_not_split(terraced):
    """An object's neighbourhood (``HeightField.sheet``) has no depth edges: with ``segment = "auto"`` (the default)
    its ring is not split; ``true`` splits it still, and a 2.5D scan's field is split by default."""
    (hole,) = terraced.holes
    sheet = replace(terraced.field, sheet=True)
    assert FillPlateau().fill(terraced.scan, sheet, hole).extra["pieces"] == 0
    assert FillPlateau(segment=True).fill(terraced.scan, sheet, hole).extra["pieces"] == 3
    assert FillPlateau().fill(terraced.scan, terraced.field, hole).extra["pieces"] == 3
    with pytest.raises(StageError) as err:
        FillPlateau(segment="yes")
    assert str(err.value) == "fill.plateau: option 'segment' must be true or false, got 'yes' (or \"auto\")"


def _centre(points, cy=1, cx=1):
    """robust_centre_heights of cell (cy, cx) of a 3 x 3 grid of unit cells from points (K, 3) in its units."""
    cell = np.floor(points[:, 1]).astype(int) * 3 + np.floor(points[:, 0]).astype(int)
    z, g = robust_centre_heights(points, cell, (3, 3), origin=(0.0, 0.0), cell_size=1.0, cells=np.array([cy * 3 + cx]))
    return float(z[0]), g[0]


def test_centre_height_of_points_near_a_line_is_their_level():
    # three rim vertices of a torus's hole (in cell units about the centre, heights in scan units): nearly on one
    # line, 0.01 cells off it; the exact plane through them is 0.15 below them at the centre (it was the fill's
    # value there: its surface left the tube by 4e-2 of the diagonal). Along the line the slope stays
    pts = np.array([[-0.2868, -1.1395, 0.0289], [-0.5908, 0.6953, 0.0297], [-0.4473, -0.2240, 0.0323]])
    z, g = _centre(pts + [1.5, 1.5, 0.0])
    assert 0.0289 <= z <= 0.0323, z
    assert abs(g[0]) < 1e-3  # no slope across the line
    # points that span the cells keep the exact plane, slopes included
    rng = np.random.default_rng(0)
    xy = rng.uniform(0.0, 3.0, (40, 2))
    z, g = _centre(np.c_[xy, 0.2 + 0.3 * (xy[:, 0] - 1.5) - 0.1 * (xy[:, 1] - 1.5)])
    assert z == pytest.approx(0.2, abs=1e-6) and g == pytest.approx([0.3, -0.1], abs=1e-5)  # (the slopes' ridge)
    # and points on a line through the centre: the level and the slope along it
    t = np.linspace(-1.4, 1.4, 9)
    z, g = _centre(np.c_[1.5 + t, 1.5 + 0.5 * t, 0.4 + 0.2 * t])
    assert z == pytest.approx(0.4, abs=1e-9) and g @ [1.0, 0.5] == pytest.approx(0.2, abs=1e-9)


def test_no_overshoot_at_the_edges(terraced):
    (hole,) = terraced.holes
    patch = FillPlateau().run(terraced.scan, terraced.field, hole)
    z = ring_points(terraced.scan, terraced.field, hole)[:, 2]
    # the fill is a convex blend of the plateaus' fills: within the ring's heights (noise 0.003 aside)
    assert z.min() - 0.01 < patch.heights.min() and patch.heights.max() < z.max() + 0.01, \
        (patch.heights.min(), patch.heights.max(), z.min(), z.max())


def test_smooth_dome_no_false_edges_and_no_worse_than_biharmonic():
    """Smooth data: no depth edge is found, and the fill is no worse than fill.biharmonic (here much better: the
    robust centre heights)."""
    scan = make_scan(dome, [(0.8, 0.8, 0.2), (0.35, 0.4, 0.1), (1.2, 0.35, 0.08)], noise=0.001)
    found = inspect(scan, resolve_pipeline(None, settings={"project.frame": "z"}))
    assert len(found.holes) == 3
    for hole in found.holes:
        rows, cols = hole.window
        iy, ix = np.mgrid[rows, cols]
        at = found.field.cell_centers(iy, ix)[hole.mask]
        o = found.field.frame.origin
        want = dome(at[:, 0] + o[0], at[:, 1] + o[1]) - o[2]
        patch = FillPlateau().run(found.scan, found.field, hole)
        bih = FillBiharmonic().run(found.scan, found.field, hole)
        err = float(np.sqrt(np.mean((patch.surface(at) - want) ** 2)))
        ref = float(np.sqrt(np.mean((bih.surface(at) - want) ** 2)))
        # measured (30 / 50 / 220 cells): plateau 5.8e-4 / 2.7e-4 / 2.6e-3, biharmonic 1.8e-3 / 1.8e-3 / 8.3e-3
        assert patch.extra["pieces"] == 1
        assert err < 0.5 * ref, (hole.cells, err, ref)


def test_kernel_reproduces_a_plane_exactly():
    iy, ix = np.mgrid[0:14, 0:17]
    plane = 0.3 + 0.17 * ix - 0.06 * iy
    unknown = np.hypot(ix - 8.2, iy - 6.7) < 4.5
    exact = np.broadcast_to([0.17, -0.06], plane.shape + (2,))
    for segment, slopes in ((True, None), (True, exact), (False, None)):
        out, info = plateau_fill(np.where(unknown, np.nan, plane), unknown, segment=segment, slopes=slopes)
        # zero energy only for an affine fill; measured 9.7e-9 (the solves' 1e-10 regularisation)
        assert np.abs(out - plane).max() < 1e-7, (segment, slopes is None)
        # no depth edge in a plane, even with exact slopes (steps 0 to rounding)
        assert info["pieces"] == (1 if segment else 0)


def test_kernel_is_deterministic():
    rng = np.random.default_rng(7)
    iy, ix = np.mgrid[0:16, 0:16]
    z = np.where(ix + 0.4 * iy < 10, 0.0, 1.0) + rng.normal(0, 0.01, ix.shape)
    unknown = np.hypot(ix - 7.5, iy - 7.5) < 4
    a, _ = plateau_fill(np.where(unknown, np.nan, z), unknown)
    b, _ = plateau_fill(np.where(unknown, np.nan, z), unknown)
    assert np.array_equal(a, b)


def test_invalid_options_and_inputs():
    with pytest.raises(StageError) as err:
        FillPlateau(bending=0)
    assert str(err.value) == "fill.plateau: option 'bending' must be > 0, got 0"
    with pytest.raises(StageError) as err:
        FillPlateau(centre_heights="median")
    assert str(err.value) == ("fill.plateau: option 'centre_heights' must be one of 'robust', 'means', got 'median' "
                              "(did you mean 'means'?)")
    with pytest.raises(StageError) as err:
        FillPlateau(softnes=1)
    assert str(err.value) == "fill.plateau: unknown option 'softnes' (did you mean 'softness'?)"
    with pytest.raises(ValueError) as err:
        plateau_fill(np.zeros((4, 5)), np.zeros((5, 4), bool))
    assert str(err.value) == "plateau_fill: values (4, 5) and unknown (5, 4) must be the same 2-D shape"
    with pytest.raises(ValueError) as err:
        plateau_fill(np.zeros((3, 3)), np.ones((3, 3), bool))
    assert str(err.value) == "plateau_fill: no known cell"
