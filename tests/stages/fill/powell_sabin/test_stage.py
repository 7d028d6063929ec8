"""End-to-end tests of the fill.powell_sabin pipeline stage (stages/fill/powell_sabin/stage.py)."""

import numpy as np
import pytest

from tests.conftest import dome, make_scan
from pipeline.runner import repair
from stages.base import StageError
from stages.fill.powell_sabin import FillPowellSabin


@pytest.fixture(scope="module")
def scan():
    return make_scan(dome, [(0.8, 0.8, 0.2)])


def _hole(r):
    holes = [h for h in r.report["holes"] if h["status"] != "skipped"]
    assert len(holes) == 1
    return holes[0], r.patches[0]


def _rel_rmse(r, patch):
    """RMSE of the patch at the hole's cell centres vs the true dome (in the local frame, which may be tilted:
    the truth is sampled densely, mapped to local and interpolated linearly), relative to the truth's range."""
    from scipy.interpolate import griddata

    from stages.fill.contract import hole_region
    field = r.field
    hole = [h for h in r.holes if h.id == patch.hole_id][0]
    c = hole_region(field, hole).cell_centers
    g = np.linspace(0.5, 1.1, 121)
    X, Y = np.meshgrid(g, g)
    loc = field.frame.to_local(np.c_[X.ravel(), Y.ravel(), dome(X.ravel(), Y.ravel())])
    truth = griddata(loc[:, :2], loc[:, 2], c, method="linear")
    z = patch.surface(c)
    return float(np.sqrt(np.mean((z - truth) ** 2)) / np.ptp(truth))


def test_stage_default_end_to_end(scan):
    r = repair(scan, method="fill.powell_sabin")
    e, patch = _hole(r)
    assert e["status"] == "filled" and e["method"] == "fill.powell_sabin" and e["target"] == {}
    assert patch.mask.sum() >= int(r.holes[0].mask.sum())
    assert _rel_rmse(r, patch) < 0.07  # measured 0.057: the minimal-energy C1 fill flattens the peak


def test_stage_area_auto_reports(scan):
    r = repair(scan, method="fill.powell_sabin", fill__area="auto")
    e, _ = _hole(r)
    assert e["status"] == "filled"
    assert e["target"]["area_hstar"] > 0 and e["achieved"]["area_hstar"] > 0 and e["achieved"]["net_area"] > 0
    assert e["params"]["E_r"] is not None and e["params"]["elevation"] == 7


def test_stage_curvature_reports(scan):
    # the dome's mean curvature at its peak is -4; prescribe -3 there (was 117 s with IPOPT O1, now < 1 s)
    r = repair(scan, method="fill.powell_sabin", fill__curvature=[[0.8, 0.8, -3.0], [5.0, 5.0, 1.0]])
    e, patch = _hole(r)
    assert e["status"] == "filled" and e["params"]["curvature_used"] == 1  # (5, 5) lies in no hole: ignored
    (c,) = e["achieved"]["curvature"]
    assert abs(c["K"] + 3.0) < 1e-6 and e["params"]["formulation"] == "minJ2-eq-ipopt"


def test_stage_forced_non_convergence_falls_back(scan):
    r = repair(scan, method="fill.powell_sabin", fill__area=1.0, fill__mu=1e-3, fill__max_iter=1)
    e, patch = _hole(r)
    assert patch.status == "fallback" and e["status"] == "fallback"
    assert "fill.powell_sabin" in patch.reason and "did not converge" in patch.reason


def test_stage_invalid_options():
    with pytest.raises(StageError, match=r"^fill.powell_sabin: option 'solver' needs a constraint "
                                         r"\(set 'area' or 'curvature'\)$"):
        FillPowellSabin(solver="least_squares")
    with pytest.raises(StageError, match=r"^fill.powell_sabin: option 'area' must be > 0, got -1 "
                                         r"\(or \"none\" or \"auto\"\)$"):
        FillPowellSabin(area=-1)
    with pytest.raises(StageError, match=r"^fill.powell_sabin: option 'curvature\[0\]' must be \[x, y, K\], "
                                         r"got \[1, 2\] \(or \"none\"\)$"):
        FillPowellSabin(curvature=[[1, 2]])


def test_constrained_fill_of_a_huge_hole_falls_back_with_the_reason():
    """The constrained solves are dense in the interior unknowns: a hole with more than CONSTRAINED_KNOTS knots
    of H* is refused (the pipeline falls back, the report says why) instead of running for minutes."""
    from stages.fill.powell_sabin import CONSTRAINED_KNOTS

    big = make_scan(dome, [(0.8, 0.8, 0.55)])
    r = repair(big, method="fill.powell_sabin", fill__area="auto")
    (e,) = r.report["holes"]
    assert e["status"] == "fallback" and e["method"] == "fill.biharmonic"
    assert e["reason"].startswith("fill.powell_sabin failed: ValueError: hole too large for a constrained "
                                  "Powell-Sabin fill: about ")
    assert f"(limit {CONSTRAINED_KNOTS})" in e["reason"]


def test_stage_target_on_a_hole_without_interior_knot():
    """A one-cell hole inside two macro triangles (m = 5 puts it on the diagonal of the centre square): no unknown
    is left for the area target, so the stage fills C¹ from the ring and says the target was not applied, where it
    fell back to fill.biharmonic before (6 of face000's 21 holes with configs/parts.toml)."""
    r = repair(make_scan(dome, [(0.515, 0.515, 0.022)]), method="fill.powell_sabin", fill__area="auto", fill__m=5)
    e, patch = _hole(r)
    assert e["cells"] == 1 and e["status"] == "filled" and e["method"] == "fill.powell_sabin"
    assert e["reason"] == ("area/curvature target not applied: H* has no interior knot (the hole is smaller than a "
                           "macro triangle), C¹ fill from the ring alone")
    assert e["target"] == {} and e["params"]["n_unknowns"] == 0 and np.isfinite(patch.heights).all()
