"""The detection grid's nearest occupied cell (:func:`stages.detect.sampling._nearest_occupied`) is scipy's feature
transform exactly, ties included, on occupancies that take every path: the ring search, the margin strips, the
blocks around far cells, their retries with larger windows, and the whole-grid fallbacks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from stages.detect.sampling import _nearest_occupied


def scipy_nearest(occ):
    jy, jx = ndimage.distance_transform_edt(~occ, return_distances=False, return_indices=True)
    return (jy.astype(np.int64) * occ.shape[1] + jx).ravel()


def occupancies(seed):
    rng = np.random.default_rng(seed)
    for t in range(120):
        ny, nx = (int(v) for v in rng.integers(1, 160, size=2))
        p = float(rng.choice([0.9, 0.5, 0.2, 0.05, 0.01, 0.002]))
        occ = rng.random((ny, nx)) < p
        if t % 5 == 0:  # an empty half: the whole-grid fallback or large windows
            occ[:, :nx // 2] = False
        if t % 7 == 0:  # an empty band across: blocks and their retries
            occ[ny // 3:2 * ny // 3] = False
        if t % 3 == 0:  # wide margins: the strips
            occ[:ny // 5] = False
            occ[-(ny // 4):] = False
        if t % 11 == 0:  # a round footprint
            yy, xx = np.mgrid[:ny, :nx]
            occ &= (yy - ny / 2) ** 2 + (xx - nx / 2) ** 2 < (min(nx, ny) / 2) ** 2
        if not occ.any():
            occ[rng.integers(ny), rng.integers(nx)] = True
        yield occ


@pytest.mark.parametrize("seed", [0, 1])
def test_same_as_scipy_feature_transform(seed):
    for occ in occupancies(seed):
        got = _nearest_occupied(occ)
        assert got.shape == (occ.size,) and got.dtype == np.int32
        np.testing.assert_array_equal(got, scipy_nearest(occ))


def test_detection_grid_like_occupancy():
    # the detection grid's own case: half the cells occupied, empty margins (wider on two sides) and holes
    rng = np.random.default_rng(3)
    occ = rng.random((600, 640)) < 0.5
    occ[:4], occ[:, :4], occ[-30:], occ[:, -25:] = False, False, False, False
    yy, xx = np.mgrid[:600, :640]
    for cy, cx, r in ((100, 100, 6), (300, 400, 25), (500, 200, 60)):
        occ[(yy - cy) ** 2 + (xx - cx) ** 2 < r * r] = False
    np.testing.assert_array_equal(_nearest_occupied(occ), scipy_nearest(occ))
    # scanlines on a fine grid: lines of cells 5 rows apart, each cell of a line taken with probability 0.9 (most
    # cells are 2 rows from a line: the ring on the whole grid up to distance 3)
    lines = np.zeros((600, 640), dtype=bool)
    lines[6:560:5] = rng.random((111, 640)) < 0.9
    lines[:, :3], lines[:, -20:] = False, False
    lines[200:260, 300:340] = False
    np.testing.assert_array_equal(_nearest_occupied(lines), scipy_nearest(lines))
    # a single occupied cell
    one = np.zeros((50, 70), dtype=bool)
    one[10, 60] = True
    np.testing.assert_array_equal(_nearest_occupied(one), scipy_nearest(one))
