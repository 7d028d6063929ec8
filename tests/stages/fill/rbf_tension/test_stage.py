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
    res = repair(scan, method="fill.rbf_tension", settings={"fill.volume": "auto"})
    for h in res.report["holes"]:
        assert h["status"] == "filled"
        assert np.isfinite(h["target"]["volume"]) and np.isfinite(h["achieved"]["volume"])


def test_invalid_options():
    with pytest.raises(StageError, match=r"^fill.rbf_tension: option 'smoothing' must be \"auto\" or \[mu0, mu1, mu2\], got \[1, 2\]$"):
        FillRBFTension(smoothing=[1, 2])
    with pytest.raises(StageError, match=r"^fill.rbf_tension: option 'tau' must be > 0, got 0 \(or \"auto\"\)$"):
        FillRBFTension(tau=0)
    with pytest.raises(StageError, match=r"^fill.rbf_tension: option 'volume' must be a number, got 'big' \(or \"none\"\)$"):
        FillRBFTension(volume="big")
