"""fill.rbf_tension in the pipeline: accuracy against a known surface, volume targets, options."""

import numpy as np
import pytest

from pipeline import repair
from stages.base import StageError
from stages.fill.rbf_tension import FillRBFTension
from tests.conftest import dome, make_scan


@pytest.fixture(scope="module")
def scan():
    return make_scan(dome, [(0.8, 0.8, 0.2), (0.35, 0.4, 0.1)], n=120, spacing=0.0135)


def rmse_new(res):
    pts = res.scan.points[res.scan.synthetic == 1]
    e = pts[:, 2] - dome(pts[:, 0], pts[:, 1])
    return float(np.sqrt(np.mean(e**2))), float(np.ptp(dome(pts[:, 0], pts[:, 1])))


def test_beats_biharmonic_on_a_smooth_dome(scan):
    rbf, bih = repair(scan, method="fill.rbf_tension"), repair(scan, method="fill.biharmonic")
    assert [h["status"] for h in rbf.report["holes"]] == ["filled", "filled"]
    e_rbf, span = rmse_new(rbf)
    e_bih, _ = rmse_new(bih)
    # measured on this scan: 2.5e-4 (0.06 % of the in-hole range) against biharmonic's 8.5e-3 (2 %); a smooth
    # Gaussian dome is what the RBF space represents well, so 1 % is the bar and a 5x margin over biharmonic
    assert e_rbf / span < 0.01
    assert e_rbf < e_bih / 5
    params = rbf.report["holes"][0]["params"]
    assert params["tau"] != "auto" and params["centers"] != "auto"  # the chosen values are reported


def test_prescribed_volume_is_met(scan):
    free = repair(scan, method="fill.rbf_tension")
    v_free = free.report["holes"][0]["achieved"]["volume"]
    target = 1.2 * v_free
    res = repair(scan, method="fill.rbf_tension", settings={"fill.volume": float(target)})
    big = max(res.report["holes"], key=lambda h: h["cells"])
    assert big["target"]["volume"] == pytest.approx(target)
    # the volume term is a penalty (weight mu0 = 100 against the mean squared residual): close, not exact
    # (measured: within 1e-6 relative here)
    assert big["achieved"]["volume"] == pytest.approx(target, rel=0.05)


def test_auto_volume_is_reported(scan):
    from stages.fill.contract import hole_region, rim_plane, ring_points
    from stages.fill.rbf_tension import ring_volume_estimate
    from tests.stages.fill.test_contract import midpoint_measures

    res = repair(scan, method="fill.rbf_tension", settings={"fill.volume": "auto"})
    holes = {h.id: h for h in res.holes}
    assert len(res.report["holes"]) == len(res.patches) == 2
    for h, patch in zip(res.report["holes"], res.patches):
        assert h["status"] == "filled" and h["id"] == patch.hole_id
        hole = holes[h["id"]]
        ring, region = ring_points(scan, res.field, hole), hole_region(res.field, hole)
        plane = rim_plane(ring)
        # the target: the ring regression's volume, reported above the ring's plane (as every volume is)
        qp, qw = region.quadrature()
        under = float(qw @ (plane[0] + plane[1] * qp[:, 0] + plane[2] * qp[:, 1]))
        assert h["target"]["volume"] == pytest.approx(ring_volume_estimate(ring[:, :2], ring[:, 2], region) - under,
                                                      rel=1e-9)
        # met: measured 2e-6 / 1.6e-5 relative (targets -1.03e-4 on the small hole, 8.37e-3 over the peak, whose
        # true volume is 9.24e-3: the ring sees the dome's tails only)
        assert h["achieved"]["volume"] == pytest.approx(h["target"]["volume"], rel=1e-3)
        # and the achieved measures are the patch's (measured 8e-5 / 4e-5 relative on the volumes, 8e-6 at most on
        # the areas)
        volume, area = midpoint_measures(patch.surface, region, plane)
        assert h["achieved"]["volume"] == pytest.approx(volume, rel=5e-4)
        assert h["achieved"]["area"] == pytest.approx(area, rel=1e-4)


def test_invalid_options():
    with pytest.raises(StageError, match=r"^fill.rbf_tension: option 'smoothing' must be \"auto\" or \[mu0, mu1, mu2\], got \[1, 2\]$"):
        FillRBFTension(smoothing=[1, 2])
    with pytest.raises(StageError, match=r"^fill.rbf_tension: option 'tau' must be > 0, got 0 \(or \"auto\"\)$"):
        FillRBFTension(tau=0)
    with pytest.raises(StageError, match=r"^fill.rbf_tension: option 'volume' must be a number, got 'big' \(or \"none\"\)$"):
        FillRBFTension(volume="big")


def test_skipped_cross_validation_is_in_the_report():
    """A ring too small to hold points out (34 points, fewer than 60) takes the default tension and smoothing;
    the report says so (it used to stay in Patch.extra, which the report does not export)."""
    small = make_scan(dome, [(0.5, 0.5, 0.022)], n=100, spacing=0.01)
    r = repair(small, method="fill.rbf_tension",
               settings={"project.spacing_factor": 2.0, "detect.ring_width": 1, "project.frame": "z"})
    [h] = r.report["holes"]
    assert h["status"] == "filled"
    assert h["reason"] == "cross-validation skipped (M=34 < 60 ring points): default tension and smoothing"
    assert h["params"]["cv"] == "skipped: M=34 < 60 ring points"
    assert h["params"]["tau_normalised"] == 0.3  # the kernel's default, as the report says


def test_holes_of_one_shape_share_their_gram_matrices():
    """Omega is the hole's cells' rectangle grown by its ring's width: two copies of one shape (fill.auto's
    problems, and the hole itself) get the same Omega's shape and so the same cached Gram matrices, where the
    box of their ring points (the raw points' spread) gives each its own."""
    import stages.fill.rbf_tension.kernel as K
    from pipeline.runner import inspect, resolve_pipeline
    from stages.fill.auto import _without, pseudo_hole
    from stages.fill.contract import hole_region, ring_points
    from stages.fill.rbf_tension import fill_hole_rbf

    found = inspect(make_scan(dome, [], n=100, spacing=0.0135), resolve_pipeline(None, settings={"project.frame": "z"}))
    tight = np.ones((4, 5), dtype=bool)
    tight[0, 0] = tight[-1, -1] = False
    copies = []
    for corner in ((8, 9), (20, 14)):
        hole, held = pseudo_hole(found.field, tight, *corner, 3)
        copies.append((hole, _without(found.field, held)))
    stage = FillRBFTension()
    K._GRAM_CACHE.clear()
    for hole, field in copies:
        surface = stage.fill_surface(found.scan, field, hole)
        rows, cols = hole.window
        rr, cc = np.nonzero(hole.mask)
        xy = field.cell_centers(rr + rows.start, cc + cols.start)
        truth = dome(xy[:, 0] + field.frame.origin[0], xy[:, 1] + field.frame.origin[1]) - field.frame.origin[2]
        assert np.sqrt(np.mean((surface(xy) - truth) ** 2)) < 1e-3 * np.ptp(truth) + 1e-4
    assert len(K._GRAM_CACHE) == 3  # one per tension of the search, for both copies
    K._GRAM_CACHE.clear()
    for hole, field in copies:  # the ring points' own boxes: six
        ring = ring_points(found.scan, field, hole)
        fill_hole_rbf(ring[:, :2], ring[:, 2], hole_region(field, hole), measure_volume=False)
    assert len(K._GRAM_CACHE) == 6
