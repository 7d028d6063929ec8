"""Tests of the detect stage's kernel, :func:`stages.detect.sampling.detect_sampling_holes`, on synthetic clouds with
known holes (fixed seeds).

"True area" of a hole: the removed shape's area for Poisson-type sampling (the estimator cannot know how many
points a disc happened to hold); for regular sampling (scanlines, jittered grids) also the area the sampling
resolves, the area of the removed points' Voronoi cells (a disc of 4 spacings cut from scanlines 5 spacings
apart removes whole line segments; see the module docstring of stages/detect/sampling.py). Both are reported; the
tests use the one named.
"""

from __future__ import annotations

import numpy as np
import pytest

from stages.detect.sampling import SamplingHoles, detect_sampling_holes, lattice_gaps
from tests.stages.detect import clouds as synth
from tests.stages.detect.clouds import Shape

AREA_TOL = 0.40


def check(res, shapes, true_areas, *, max_false):
    found, ratio, false = synth.match(res, shapes)
    ratio = np.array([res.area[k - 1] / a if k else np.nan for k, a in zip(found, true_areas)])
    missed = [sh for sh, k in zip(shapes, found) if not k]
    assert not missed, f"missed holes: {missed}"
    bad = [(sh, round(float(r), 3)) for sh, r in zip(shapes, ratio) if abs(r - 1) > AREA_TOL]
    assert not bad, f"area off by more than {AREA_TOL:.0%}: {bad}"
    assert len(false) <= max_false, f"{len(false)} false holes (at most {max_false}): depths " \
                                    f"{np.round(res.depth[np.array(false) - 1], 2).tolist()}"
    return ratio, false


def structure(res, n):
    assert isinstance(res, SamplingHoles)
    ny, nx = res.shape
    assert res.labels.shape == (ny, nx) and res.labels.dtype == np.int32
    assert res.grid_origin.shape == (2,)
    assert res.labels.max() == res.n_holes
    assert res.area.shape == res.depth.shape == (res.n_holes,) and res.centroid.shape == (res.n_holes, 2)
    assert res.local_spacing.shape == res.threshold.shape == res.gap_scale.shape
    assert res.per_cell(res.local_spacing).shape == (ny, nx)
    assert res.n_points == n
    # cells connected to the grid border (outside the footprint) are never holes
    border = np.concatenate([res.labels[0], res.labels[-1], res.labels[:, 0], res.labels[:, -1]])
    assert not border.any()


# ------------------------------------------------------------------------------------------------------------
# 1. Poisson-random cloud


POISSON_N = 1_000_000  # density 1: local spacing 1


def poisson_shapes():
    return [Shape("disc", (100, 100), (3.0,)), Shape("disc", (300, 100), (4.0,)),
            Shape("disc", (500, 100), (5.0,)), Shape("disc", (700, 150), (10.0,)),
            Shape("disc", (850, 850), (20.0,)), Shape("disc", (150, 700), (3.0,)),
            Shape("ellipse", (400, 500), (12.0, 4.0), 0.5), Shape("rect", (650, 600), (16.0, 8.0), 0.3),
            Shape("rect", (300, 850), (30.0, 7.0), 1.1)]


def test_poisson_holes_found_with_areas():
    shapes = poisson_shapes()
    xy, _ = synth.poisson(POISSON_N, shapes, seed=1)
    res = detect_sampling_holes(xy)
    structure(res, len(xy))
    assert not res.gridded and not res.regular
    assert 0.95 < res.spacing < 1.05  # local spacing 1/sqrt(rho) = 1
    # 3 per million points at most (the default targets an expected 1 per million)
    check(res, shapes, [sh.area for sh in shapes], max_false=3)
    assert res.expected_false <= 3e-6 * len(xy)
    # the smallest size reliably found on Poisson sampling: radius 3 spacings (threshold ~2.2 spacings)
    assert 2.0 < res.median_threshold < 2.5


def test_poisson_without_holes_false_rate():
    xy, _ = synth.poisson(POISSON_N, [], seed=101)
    res = detect_sampling_holes(xy)
    assert res.n_holes <= 3  # <= 3 per million points


def test_poisson_false_rate_over_clouds():
    # chance gaps are not holes: 5 clouds of 200k points (1M in all) without holes give at most 3 false holes
    # (the old fixed-cell rule calls thousands of chance gaps holes at this size)
    total = 0
    for seed in range(7, 12):
        xy, _ = synth.poisson(200_000, [], seed=seed)
        total += detect_sampling_holes(xy).n_holes
    assert total <= 3


# ------------------------------------------------------------------------------------------------------------
# 2. density step and range fall-off


def test_density_step_4x_holes_on_both_sides():
    # [0, 400] x [0, 400] density 4 (spacing 0.5), [400, 800] x [0, 400] density 1 (spacing 1);
    # holes sized in local spacings (3 to 20), at least ~1 tile (~16-32 units) from the step
    shapes = [Shape("disc", (60, 100), (1.5,)), Shape("disc", (150, 100), (2.5,)),
              Shape("disc", (250, 100), (5.0,)), Shape("disc", (100, 300), (10.0,)),
              Shape("ellipse", (300, 250), (5.0, 2.0), 0.4), Shape("disc", (370, 200), (2.0,)),
              Shape("disc", (460, 100), (3.0,)), Shape("disc", (560, 100), (5.0,)),
              Shape("disc", (700, 300), (20.0,)), Shape("ellipse", (550, 300), (10.0, 4.0), 1.0),
              Shape("disc", (440, 260), (4.0,))]
    xy, _ = synth.density_step(160_000, shapes, seed=3, factor=4.0, width=400.0)
    res = detect_sampling_holes(xy)
    structure(res, len(xy))
    check(res, shapes, [sh.area for sh in shapes], max_false=max(3 * len(xy) // 1_000_000, 1))
    left = res.local_spacing[:, :res.tile_valid.shape[1] // 3][res.tile_valid[:, :res.tile_valid.shape[1] // 3]]
    assert 0.45 < np.median(left) < 0.56


def test_range_falloff():
    # density falling smoothly by 8x across the cloud (spacing 0.35 -> 1); holes of 3 and 8 local spacings
    n = 600_000
    L = synth.falloff_extent(n)
    shapes = []
    for t in (0.1, 0.3, 0.5, 0.7, 0.9):
        s = float(synth.falloff_spacing(t * L, n=n))
        shapes += [Shape("disc", (t * L, 0.25 * L), (3.0 * s,)), Shape("disc", (t * L, 0.7 * L), (8.0 * s,))]
    xy, _ = synth.falloff(n, shapes, seed=4)
    res = detect_sampling_holes(xy)
    structure(res, len(xy))
    check(res, shapes, [sh.area for sh in shapes], max_false=1)
    # the local spacing follows the fall-off
    cols = np.flatnonzero(res.tile_valid.sum(axis=0) >= 3)
    prof = [np.median(res.local_spacing[res.tile_valid[:, j], j]) for j in cols]
    assert prof[0] < 0.5 and prof[-1] > 0.8 and np.all(np.diff(prof) > -0.1)


# ------------------------------------------------------------------------------------------------------------
# 3. scanlines: along spacing 1, across 5, two overlapping swaths


def scan_shapes():
    return [Shape("disc", (200, 100), (4.0,)), Shape("disc", (400, 102.5), (4.0,)),
            Shape("disc", (600, 100), (6.0,)), Shape("disc", (800, 200), (10.0,)),
            Shape("disc", (1200, 300), (20.0,)), Shape("ellipse", (1500, 150), (15.0, 6.0), 0.4),
            Shape("rect", (1800, 500), (30.0, 12.0)),
            # overlap of the swaths (y in [480, 800]): twice the density
            Shape("disc", (300, 600), (4.0,)), Shape("disc", (700, 650), (6.0,)),
            Shape("disc", (1100, 700), (12.0,)),
            # second swath only
            Shape("disc", (500, 1000), (5.0,)), Shape("disc", (1500, 1100), (10.0,))]


def test_scanlines_two_swaths():
    shapes = scan_shapes()
    xy, _ = synth.scanlines(shapes, seed=5)
    res = detect_sampling_holes(xy)
    structure(res, len(xy))
    assert res.regular and res.anisotropy > 1.5
    # anisotropic regular sampling takes the coarser cell: 0.75 x the overlap's spacing 1/sqrt(0.4) (0.55 x: 0.87)
    assert 1.0 < res.cell < 1.3
    ratio, _ = check(res, shapes, [sh.area for sh in shapes], max_false=0)
    vor = synth.voronoi_areas(shapes)
    check(res, shapes, vor, max_false=0)
    # the detection threshold sits above the empty strips between lines (half the across spacing, 2.5)
    assert 2.7 < res.median_threshold < 4.0


# ------------------------------------------------------------------------------------------------------------
# 4. exactly gridded cloud (DEM nodes, 500 m pitch, coordinates ~1e6)


def test_gridded_dem():
    blocks = [(50, 50, 7, 5), (200, 100, 7, 5), (300, 300, 3, 3), (120, 320, 3, 3), (150, 200, 20, 12),
              (350, 40, 1, 1), (380, 380, 2, 2), (30, 370, 2, 6)]
    xy, shapes = synth.exact_grid(400, 400, blocks, pitch=500.0, origin=(1_234_000.0, 5_678_000.0))
    res = detect_sampling_holes(xy)
    structure(res, len(xy))
    assert res.gridded and res.pitch == 500.0 and res.cell == 500.0
    # the grid is aligned to the nodes: every node is a cell centre
    centre = res.cell_centers(*res.cell_of(xy).T[:, :1])
    assert np.array_equal(centre, xy[:1])
    big = [0, 1, 2, 3, 4]  # 7x5, 7x5, 3x3, 3x3, 20x12 nodes
    check(res, [shapes[k] for k in big], [shapes[k].area for k in big], max_false=0)
    assert res.n_holes == len(big)  # 1x1, 2x2, 2x6 missing nodes: narrower than 3 spacings
    found, _, _ = synth.match(res, shapes)
    assert res.area[found[0] - 1] == 7 * 5 * 500.0 ** 2
    assert res.depth[found[0] - 1] == 3 * 500.0  # the 7 x 5 block's middle node: 3 pitches from the nearest node
    # every missing node is a hole when asked for
    res0 = detect_sampling_holes(xy, min_spacings=0)
    assert res0.n_holes == len(blocks)


# ------------------------------------------------------------------------------------------------------------
# 5. jittered grid with 441 tiny holes 3.6 spacings across


def test_jittered_grid_441_tiny_holes():
    shapes = [Shape("disc", (25 + i * 45 + 0.3 * ((i * 7 + j * 3) % 5), 25 + j * 45 + 0.3 * ((i * 3 + j * 5) % 5)),
                    (1.8,)) for i in range(21) for j in range(21)]
    xy, _ = synth.jittered_grid(1000, 1000, shapes, seed=6, jitter=0.15)
    res = detect_sampling_holes(xy)
    structure(res, len(xy))
    assert res.regular and not res.gridded
    vor = synth.voronoi_areas(shapes)
    ratio, false = check(res, shapes, vor, max_false=0)
    assert res.n_holes == 441


# ------------------------------------------------------------------------------------------------------------
# 5b. the lattice rule of grid-like sampling (detect's gaps = auto): empty squares of two pitches


@pytest.mark.parametrize("jitter, turn", [(0.3, 0.0), (0.3, 0.3), (0.45, 0.3)])
def test_lattice_gaps_find_holes_three_pitches_across_and_no_chance_gaps(jitter, turn):
    centres = [(30 + 35 * i + 0.4 * j, 30 + 35 * j + 0.3 * i) for i in range(6) for j in range(6)]
    shapes = [Shape("disc", c, (1.5,)) for c in centres]  # 3 pitches across
    xy, _ = synth.jittered_grid(240, 240, shapes, seed=3, jitter=jitter)
    R = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    found = lattice_gaps(xy @ R.T, pitch=1.0)
    assert found.n_holes == len(centres)
    # every gap is one of the holes: its cells' centres within the hole's disc grown by a cell
    iy, ix = np.nonzero(found.labels)
    at = (found.grid_origin + (np.c_[ix, iy] + 0.5) * found.cell) @ R  # back in the grid's frame
    near = np.min(np.hypot(*(at[:, None, :] - np.array(centres)[None]).transpose(2, 0, 1)), axis=1)
    assert near.max() < 1.5 + found.cell
    hit = np.unique(np.argmin(np.hypot(*(at[:, None, :] - np.array(centres)[None]).transpose(2, 0, 1)), axis=1))
    assert len(hit) == len(centres)
    # the same lattice without holes: none
    whole, _ = synth.jittered_grid(240, 240, [], seed=4, jitter=jitter)
    assert lattice_gaps(whole @ R.T, pitch=1.0).n_holes == 0


def test_lattice_gaps_border_is_outside_and_invalid_input():
    xy, _ = synth.jittered_grid(60, 60, [], seed=5, jitter=0.3)
    notch = xy[~((xy[:, 0] < 10) & (np.abs(xy[:, 1] - 30) < 3))]  # a bay open to the border: not a gap
    assert lattice_gaps(notch, pitch=1.0).n_holes == 0
    with pytest.raises(ValueError) as err:
        lattice_gaps(np.zeros((5, 3)), pitch=1.0)
    assert str(err.value) == "lattice_gaps: xy must have shape (N, 2) with N >= 3, got (5, 3)"
    with pytest.raises(ValueError) as err:
        lattice_gaps(xy, pitch=0.0)
    assert str(err.value) == "lattice_gaps: pitch must be a positive finite number, got 0.0"


# ------------------------------------------------------------------------------------------------------------
# 6. invalid input


@pytest.mark.parametrize("xy, message", [
    (np.zeros((10, 3)), "detect_sampling_holes: xy must have shape (N, 2), got (10, 3)"),
    (np.zeros(10), "detect_sampling_holes: xy must have shape (N, 2), got (10,)"),
    (np.zeros((2, 2)), "detect_sampling_holes: need at least 3 points, got 2"),
    (np.array([[0.0, 0.0], [1.0, np.nan], [2.0, 1.0], [np.inf, 3.0]]),
     "detect_sampling_holes: xy holds non-finite values (NaN or inf) in 2 point(s), first at row 1"),
    (np.array([[0.0, 1.0], [1.0, 1.0], [2.0, 1.0]]),
     "detect_sampling_holes: the points span no area (extent 2 x 0)"),
    (np.array([["a", "b"], ["c", "d"], ["e", "f"]]),
     "detect_sampling_holes: xy must be real numbers, got dtype <U1"),
])
def test_invalid_input(xy, message):
    with pytest.raises(ValueError) as err:
        detect_sampling_holes(xy)
    assert str(err.value) == message


@pytest.mark.parametrize("kw, message", [
    ({"false_rate": 0.0}, "detect_sampling_holes: false_rate must be in (0, 1), got 0.0"),
    ({"min_spacings": -1}, "detect_sampling_holes: min_spacings must be >= 0, got -1"),
    ({"cell": 0.0}, "detect_sampling_holes: cell must be a positive finite number, got 0.0"),
    ({"tile_points": 4}, "detect_sampling_holes: tile_points must be an integer >= 16, got 4"),
])
def test_invalid_options(kw, message):
    xy = np.random.default_rng(0).random((100, 2))
    with pytest.raises(ValueError) as err:
        detect_sampling_holes(xy, **kw)
    assert str(err.value) == message


def test_small_clouds_and_determinism():
    rng = np.random.default_rng(3)
    for n in (3, 10, 1000):
        res = detect_sampling_holes(rng.random((n, 2)) * np.sqrt(n))
        assert res.n_holes == 0
    xy, _ = synth.poisson(50_000, [Shape("disc", (110, 110), (8.0,))], seed=9)
    a, b = detect_sampling_holes(xy), detect_sampling_holes(xy)
    assert a.n_holes == b.n_holes == 1 and np.array_equal(a.labels, b.labels)


def test_nonzero2d_is_numpys_nonzero():
    from stages.detect.sampling import _nonzero2d

    rng = np.random.default_rng(8)
    for shape, p in (((37, 4096), 1e-4), ((64, 129), 0.5), ((5, 7), 1.0), ((3, 4), 0.0), ((0, 6), 0.5), ((6, 0), 0.5)):
        mask = rng.random(shape) < p
        for a in (mask, mask.astype(np.int32) * 7, mask[:, ::-1]):  # bool, labels, a strided view
            rows, cols = _nonzero2d(a)
            ref = np.nonzero(a)
            assert np.array_equal(rows, ref[0]) and np.array_equal(cols, ref[1]) and rows.dtype == ref[0].dtype
