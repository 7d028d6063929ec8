"""fill.idw (stages/fill/idw.py): the kernel against a direct loop over cells and rays, its exact values on hand
cases, and on rough random terrain (the fractional Brownian surfaces of test_kriging.py) a fill better than the
ring's plane or mean."""

import numpy as np
import pytest

from pipeline.registry import STAGES
from stages.base import StageError
from stages.fill.auto import CANDIDATES
from stages.fill.biharmonic import FillBiharmonic
from stages.fill.idw import FillIDW, idw_fill
from tests.stages.fill.test_kriging import _rms, ring_plane_and_mean_errors, rough_case


def _idw_loop(window, unknown, directions, power):
    """The rule written out cell by cell, ray by ray."""
    h, w = window.shape
    out = window.copy()
    for y0, x0 in zip(*np.nonzero(unknown)):
        num = den = 0.0
        for a in np.arange(directions) * (2 * np.pi / directions):
            for step in range(1, h + w + 2):
                y, x = int(np.rint(y0 + step * np.sin(a))), int(np.rint(x0 + step * np.cos(a)))
                if not (0 <= y < h and 0 <= x < w):
                    break
                if not unknown[y, x]:
                    wt = np.hypot(y - y0, x - x0) ** -power
                    num, den = num + wt * window[y, x], den + wt
                    break
        out[y0, x0] = num / den
    return out


def test_registered_and_a_candidate_of_fill_auto():
    assert STAGES["fill.idw"] is FillIDW
    assert CANDIDATES["idw"] == ("fill.idw", {})


@pytest.mark.parametrize("directions, power", [(16, 2.0), (8, 1.0), (5, 3.0)])
def test_kernel_is_the_rule_cell_by_cell(directions, power):
    rng = np.random.default_rng(3)
    window = rng.normal(size=(13, 17))
    unknown = np.zeros(window.shape, bool)
    unknown[3:9, 4:12] = True
    unknown[9, 6:9] = True  # a lobe
    unknown[0:2, 0:3] = True  # at the window's corner: rays leave it
    got = idw_fill(window, unknown, directions=directions, power=power)
    assert np.allclose(got, _idw_loop(window, unknown, directions, power), rtol=0, atol=1e-13)
    assert np.array_equal(got[~unknown], window[~unknown])


def test_hand_cases():
    # one unknown cell, every neighbour at 2: the weighted mean of equal heights
    w = np.full((3, 3), 2.0)
    u = np.zeros((3, 3), bool)
    u[1, 1] = True
    assert idw_fill(w, u)[1, 1] == pytest.approx(2.0, abs=1e-15)
    # a row of two unknown cells between heights 0 and 3, 4 rays: only those along the row meet a known cell, at
    # distances 1 (the near side) and 2: (0 * 1 + 3 / 4) / (1 + 1 / 4) = 0.6 and, mirrored, 3 - 0.6
    w = np.array([[0.0, 0.0, 0.0, 3.0]])
    u = np.array([[False, True, True, False]])
    assert np.allclose(idw_fill(w, u, directions=4)[0, 1:3], [0.6, 2.4], rtol=0, atol=1e-15)


def test_idw_on_rough_terrain_beats_the_ring_plane_and_mean():
    """Six fBm realisations (unit standard deviation), one 37-cell disc hole each, errors pooled over the holes'
    cell centres. Measured: idw 0.502, the ring's least-squares plane 0.550, its mean 0.590 (kriging 0.447 and
    biharmonic 0.493, the conditional mean and a smooth fill, do better here: the rays' rule is for terrain rough at
    every scale, where a smooth fill overshoots the ring's slopes)."""
    err = {"idw": [], "plane": [], "flat": []}
    for seed in range(6):
        found, hole, c, want = rough_case(seed)
        patch = FillIDW().run(found.scan, found.field, hole)
        assert patch.status == "filled" and patch.method == "fill.idw"
        err["idw"].append(patch.surface(c) - want)
        plane, flat = ring_plane_and_mean_errors(found, hole, c, want)
        err["plane"].append(plane)
        err["flat"].append(flat)
    rms = {k: _rms(v) for k, v in err.items()}
    assert rms["idw"] < 0.52, rms
    assert min(rms["plane"], rms["flat"]) > 0.54, rms


def test_stays_within_the_ring_heights():
    """A weighted mean of ring heights: no overshoot, on any hole."""
    found, hole, c, want = rough_case(1)
    patch = FillIDW().run(found.scan, found.field, hole)
    rows, cols = hole.window
    window = FillBiharmonic._centre_heights(found.scan, found.field, hole,
                                            np.array(found.field.height[rows, cols], dtype=float))
    known = np.isfinite(np.asarray(found.field.height[rows, cols]))
    z = patch.surface(c)
    assert window[known].min() - 1e-9 <= z.min() and z.max() <= window[known].max() + 1e-9


def test_invalid_inputs():
    w, u = np.zeros((4, 4)), np.zeros((4, 4), bool)
    u[1:3, 1:3] = True
    with pytest.raises(ValueError, match=r"^idw_fill: window \(H, W\) and unknown of the same shape expected, got "
                                         r"\(4, 4\) and \(3, 4\)$"):
        idw_fill(w, u[:3])
    with pytest.raises(ValueError, match=r"^idw_fill: directions must be an integer >= 4, got 3$"):
        idw_fill(w, u, directions=3)
    with pytest.raises(ValueError, match=r"^idw_fill: power must be > 0, got 0.0$"):
        idw_fill(w, u, power=0.0)
    bad = w.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match=r"^idw_fill: the known heights must be finite$"):
        idw_fill(bad, u)
    with pytest.raises(ValueError, match=r"^idw_fill: 16 unknown cells see no known cell on any ray$"):
        idw_fill(w, np.ones((4, 4), bool))
    with pytest.raises(StageError, match=r"^fill.idw: option 'directions' must be >= 4, got 2$"):
        FillIDW(directions=2)
    with pytest.raises(StageError, match=r"^fill.idw: option 'power' must be > 0, got -1$"):
        FillIDW(power=-1)


def test_fill_auto_takes_idw_where_a_list_names_it():
    """Not among ``candidates = "auto"``; a list that names it cross-validates it with the others."""
    found, hole, c, want = rough_case(2)
    p = STAGES["fill.auto"](candidates=["biharmonic", "idw"]).run(found.scan, found.field, hole).params
    assert set(p["cv_rmse"]) == {"biharmonic", "idw"} and p["candidate"] in {"biharmonic", "idw"}
    assert "idw" not in STAGES["fill.auto"]()._stages()
