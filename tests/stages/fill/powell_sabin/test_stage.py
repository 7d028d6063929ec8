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
    from stages.fill.contract import hole_region, ring_points
    from stages.fill.powell_sabin import fill_hole_ps
    from stages.fill.powell_sabin.spline import integrate_over_triangles
    from tests.stages.fill.powell_sabin.test_fit import fd_area_density, subdivided

    r = repair(scan, method="fill.powell_sabin", fill__area="auto")
    e, patch = _hole(r)
    assert e["status"] == "filled"
    target = e["target"]["area_hstar"]
    # the constraint is on the k = 7 elevated control nets: met exactly (measured 0 difference); the graph's area
    # converges to it as O(1/(k + 2)) (measured 5.7e-5 below). Target 0.1684 (A^opt, the ring regression of the
    # design notes, g), the C¹ fill without it 0.1496, the dome's own area over H* about 0.1516
    assert e["achieved"]["net_area"] == pytest.approx(target, rel=1e-6) and e["params"]["elevation"] == 7
    assert e["achieved"]["area_hstar"] == pytest.approx(target, rel=2e-3)
    # the reported area over H* is the patch's: quadrature over H* (from the unconstrained fill of the same hole
    # and m) cut blind to the PS split, slopes by central differences of the patch (measured 1e-7 relative)
    hole = [h for h in r.holes if h.id == patch.hole_id][0]
    ring, region = ring_points(scan, r.field, hole), hole_region(r.field, hole)
    _, info = fill_hole_ps(ring[:, :2], ring[:, 2], region, m=e["params"]["m"])
    ref = integrate_over_triangles(fd_area_density(patch.surface, e=1e-6 * r.field.cell_size),
                                   subdivided(info["hole_triangles"], 2), order=6)
    assert e["achieved"]["area_hstar"] == pytest.approx(ref, rel=1e-5)
    assert e["params"]["E_r"] is not None and np.isfinite(e["params"]["E_r"]) and e["params"]["E_r"] >= 0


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


def test_achieved_area_is_over_the_hole_cells_and_area_hstar_over_hstar(scan):
    """``achieved.area`` is the graph's area over the hole cells (as for every method); the spline's own area over
    H*, the larger set its area option targets, is ``area_hstar`` (it used to overwrite ``area``)."""
    from stages.fill.contract import hole_region

    r = repair(scan, method="fill.powell_sabin")
    e, patch = _hole(r)
    hole = [h for h in r.holes if h.id == patch.hole_id][0]
    # independent: 6 x 6 midpoints per cell, slopes by central differences of the patch surface
    c = hole_region(r.field, hole).cell_centers
    h = r.field.cell_size
    u = (np.arange(6) + 0.5) / 6 - 0.5
    pts = (c[:, None, :] + h * np.stack(np.meshgrid(u, u), -1).reshape(1, -1, 2)).reshape(-1, 2)
    d = 1e-4 * h
    gx = (patch.surface(pts + [d, 0]) - patch.surface(pts - [d, 0])) / (2 * d)
    gy = (patch.surface(pts + [0, d]) - patch.surface(pts - [0, d])) / (2 * d)
    area = float(np.sum(np.sqrt(1 + gx**2 + gy**2)) * h * h / 36)
    assert abs(e["achieved"]["area"] - area) < 1e-3 * area
    assert e["achieved"]["area"] > hole.area  # the dome's slope: a graph is larger than its footprint
    assert e["achieved"]["area_hstar"] > 1.05 * e["achieved"]["area"]  # H* holds the hole and its macro triangles
