"""fill.auto: per-hole choice of method by cross-validation on pseudo-holes; candidates' errors in the report."""

import numpy as np
import pytest

from pipeline.registry import STAGES
from pipeline.runner import inspect, resolve_pipeline
from stages.base import StageError
from stages.fill.auto import CANDIDATES, BlendSurface, FillAuto, pseudo_hole
from tests.conftest import make_scan


def smooth(x, y):
    return 0.3 * np.sin(3 * x + 0.5) * np.cos(2 * y) + 0.2 * x


@pytest.fixture(scope="module")
def found():
    scan = make_scan(smooth, [(0.6, 0.6, 0.12), (0.25, 0.3, 0.02)], n=100, spacing=0.01, noise=0.001)
    return inspect(scan, resolve_pipeline(None, settings={"project.frame": "z"}))


def _truth_rmse(found, patch, hole):
    rows, cols = hole.window
    iy, ix = np.nonzero(hole.mask)
    xy = found.field.cell_centers(iy + rows.start, ix + cols.start)
    o = found.field.frame.origin
    t = smooth(xy[:, 0] + o[0], xy[:, 1] + o[1]) - o[2]
    return float(np.sqrt(np.mean((patch.surface(xy) - t) ** 2)))


def test_registered():
    assert "fill.auto" in STAGES


def test_picks_sensible_method_and_reports_candidates(found):
    big = max(found.holes, key=lambda h: h.cells)
    stage = FillAuto(candidates=["biharmonic", "rbf"])
    patch = stage.run(found.scan, found.field, big)
    assert patch.status == "filled" and patch.method == "fill.auto"
    p = patch.params
    assert p["reason"] == "cross-validation"
    assert set(p["cv_rmse"]) == {"biharmonic", "rbf"}
    assert all(v is not None and 0 < v < 0.05 for v in p["cv_rmse"].values())
    assert p["candidate"] == min(p["cv_rmse"], key=p["cv_rmse"].get)
    assert p["method"] == CANDIDATES[p["candidate"]][0]
    assert len(p["problems"]) >= 1 and len(patch.extra["auto_cv"]["rbf"]) == len(p["problems"])
    # the chosen fill is near the better of the two candidates on the truth (the CV sees copies of the hole
    # elsewhere, not the hole itself: on this smooth case both are within 2.5x of each other)
    errs = {k: _truth_rmse(found, STAGES[CANDIDATES[k][0]](**CANDIDATES[k][1]).run(found.scan, found.field, big), big)
            for k in ("biharmonic", "rbf")}
    assert _truth_rmse(found, patch, big) <= 2.5 * min(errs.values())
    assert _truth_rmse(found, patch, big) < 0.01


def test_blend_surface_is_convex_combination():
    from stages.fill.biharmonic import GridSurface

    a = GridSurface((0, 0), 1.0, np.zeros((4, 4)))
    b = GridSurface((0, 0), 1.0, np.add.outer(np.arange(4.0), np.zeros(4)))  # z = y - 0.5
    s = BlendSurface([a, b], [0.25, 0.75])
    xy = np.array([[1.0, 1.5], [2.0, 2.5]])
    assert np.allclose(s(xy), 0.75 * (xy[:, 1] - 0.5))
    assert np.allclose(s.gradient(xy), [[0, 0.75], [0, 0.75]])


def test_tiny_hole_is_cheap(found):
    tiny = min(found.holes, key=lambda h: h.cells)
    patch = FillAuto(tiny_cells=tiny.cells).run(found.scan, found.field, tiny)
    assert patch.params["candidate"] == "biharmonic" and patch.params["reason"] == "tiny hole"
    assert patch.params["cv_rmse"] == {}


def test_pseudo_hole_ring_excludes_held_out(found):
    tight = np.ones((3, 4), dtype=bool)
    hole, held = pseudo_hole(found.field, tight, 5, 6, 3)
    assert hole.cells == 12 and len(held) == 12 and len(hole.ring_indices) > 0
    assert not np.isin(found.field.point_cell[hole.ring_indices], held).any()


def test_in_pipeline_report(found):
    import pipeline

    res = pipeline.repair(found.scan, method="fill.auto", settings={"project.frame": "z"})
    entries = [h for h in res.report["holes"] if h["status"] == "filled"]
    assert entries and all(h["method"] == "fill.auto" and "cv_rmse" in h["params"] for h in entries)


@pytest.mark.parametrize("value, message", [
    ("best", "fill.auto: option 'candidates' must be \"auto\" or a non-empty list of "
             "['biharmonic', 'powell_sabin', 'rbf', 'rbf_volume_auto'], got 'best'"),
    ([], "fill.auto: option 'candidates' must be \"auto\" or a non-empty list of "
         "['biharmonic', 'powell_sabin', 'rbf', 'rbf_volume_auto'], got []"),
    (["rbf", "kriging"], "fill.auto: option 'candidates': unknown candidate 'kriging' (choose from "
                         "['biharmonic', 'powell_sabin', 'rbf', 'rbf_volume_auto'])"),
])
def test_invalid_candidates(value, message):
    with pytest.raises(StageError) as err:
        FillAuto(candidates=value)
    assert str(err.value) == message


def test_invalid_folds_and_tiny():
    with pytest.raises(StageError) as err:
        FillAuto(folds=0)
    assert str(err.value) == "fill.auto: option 'folds' must be >= 1, got 0"
    with pytest.raises(StageError) as err:
        FillAuto(tiny_cells=-1)
    assert str(err.value) == "fill.auto: option 'tiny_cells' must be >= 0, got -1"
    with pytest.raises(StageError) as err:
        FillAuto(blend="yes")
    assert str(err.value) == "fill.auto: option 'blend' must be true or false, got 'yes'"
    with pytest.raises(StageError) as err:
        FillAuto(fold=2)
    assert str(err.value).startswith("fill.auto: unknown option 'fold'")
