"""The committed sample scans load, and the test functions give their formula's values."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pytest

from stages.load import SUPPORTED_EXTENSIONS, read_scan
from tests.conftest import SAMPLES

sys.path.insert(0, str(SAMPLES))
import paper_surfaces as tf  # noqa: E402

SCAN_FILES = sorted(p for p in SAMPLES.iterdir() if p.suffix.lower() in SUPPORTED_EXTENSIONS)


def _make_samples():
    spec = importlib.util.spec_from_file_location("make_samples", SAMPLES / "make_samples.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_all_samples_present():
    names = {p.name for p in SCAN_FILES}
    assert set(_make_samples().all_names()) <= names
    total = sum(p.stat().st_size for p in SAMPLES.iterdir() if p.is_file())
    assert total < 8.5e6
    for p in SCAN_FILES:
        assert p.stat().st_size < 3.5e6, p


@pytest.mark.parametrize("path", SCAN_FILES, ids=lambda p: p.name)
def test_sample_loads(path):
    s = read_scan(path)
    assert s.n_points >= 3 and np.isfinite(s.points).all() and s.points.dtype == np.float64
    if s.colors is not None:
        assert s.colors.min() >= 0 and s.colors.max() <= 1


def test_sample_contents():
    f = read_scan(SAMPLES / "face000.ply")
    assert f.is_mesh and f.n_points == 85849 and len(f.faces) == 166259
    m = read_scan(SAMPLES / "motorcycle_disp.ply")
    assert m.colors is not None and m.intensity is not None
    assert read_scan(SAMPLES / "franke_mm.ply").colors is not None
    assert read_scan(SAMPLES / "semisphere.ply").intensity is not None
    assert read_scan(SAMPLES / "sinusoid.laz").las["compressed"]
    g = read_scan(SAMPLES / "nielson_georef.las")
    assert np.all(g.las["offsets"][:2] >= 9e5) and np.all(g.points[:, :2].min(axis=0) > 9e5)


@pytest.mark.parametrize("i", range(5))
def test_synthetic_samples_match_truth_and_have_holes(i):
    spec = _make_samples().SYNTHETIC[i]
    s = read_scan(SAMPLES / spec["name"])
    u = (s.points[:, 0] - spec["xyoff"][0]) / spec["side"]
    v = (s.points[:, 1] - spec["xyoff"][1]) / spec["side"]
    assert u.min() >= 0 and u.max() <= 1 and v.min() >= 0 and v.max() <= 1
    truth = spec["zscale"] * tf.FUNCTIONS[spec["fn"]](u, v) + spec["zoff"]
    gx, gy = np.meshgrid(np.linspace(0, 1, 201), np.linspace(0, 1, 201))
    sigma = 0.002 * np.ptp(tf.FUNCTIONS[spec["fn"]](gx, gy)) * spec["zscale"]
    resid = s.points[:, 2] - truth
    assert abs(resid.std() / sigma - 1) < 0.1 and abs(resid.mean()) < sigma  # noise as documented
    d = 2e-4  # LAS quantisation (1 mm) may move a rim point across the rim by 1e-4 of the side
    for _, inside in spec["holes"]:  # no point inside any hole
        deep = inside(u, v) & inside(u + d, v) & inside(u - d, v) & inside(u, v + d) & inside(u, v - d)
        assert not deep.any()
    ph = tf.PAPER_HOLES[spec["fn"]]  # each scan has its paper's hole
    assert not (((u - ph[0]) / ph[2]) ** 2 + ((v - ph[1]) / ph[3]) ** 2 < 0.998).any()


def test_franke_values():
    # Standard Franke function, evaluated term by term from the formula.
    def ref(x, y):
        return (0.75 * np.exp(-((9 * x - 2) ** 2 + (9 * y - 2) ** 2) / 4)
                + 0.75 * np.exp(-((9 * x + 1) ** 2) / 49 - (9 * y + 1) / 10)
                + 0.5 * np.exp(-((9 * x - 7) ** 2 + (9 * y - 3) ** 2) / 4)
                - 0.2 * np.exp(-((9 * x - 4) ** 2) - (9 * y - 7) ** 2))

    # At (0.5, 0.5): 0.75e^{-12.5/4} + 0.75e^{-30.25/49 - 0.55} + 0.5e^{-8.5/4} - 0.2e^{-0.25 - 6.25}
    expect = 0.75 * np.exp(-3.125) + 0.75 * np.exp(-30.25 / 49 - 0.55) + 0.5 * np.exp(-2.125) - 0.2 * np.exp(-6.5)
    assert tf.franke(0.5, 0.5) == pytest.approx(expect, rel=1e-14)
    assert tf.franke(0.5, 0.5) == pytest.approx(0.32576208928, rel=1e-9)
    for x, y in [(0, 0), (0.2, 0.3), (0.9, 0.1), (1, 1)]:
        assert tf.franke(x, y) == pytest.approx(ref(x, y), rel=1e-14)
    # Not symmetric: the papers' printed version (x, y swapped) differs.
    assert tf.franke(0.2, 0.7) != pytest.approx(tf.franke(0.7, 0.2))
    x, y = np.meshgrid(np.linspace(0, 1, 401), np.linspace(0, 1, 401))
    assert tf.franke(x, y).max() == pytest.approx(1.22, abs=2e-3)


def test_other_values():
    assert tf.semisphere(0.5, 0.5) == 0.5
    assert tf.semisphere(0.5, 0.2) == pytest.approx(0.4)  # sqrt(0.25 - 0.09)
    assert tf.semisphere(0.0, 0.0) == 0.0 and tf.semisphere(1.0, 0.5) == 0.0
    assert tf.cosine_f1(0.5, 0.5) == pytest.approx(1 - np.cos(0.09))
    assert tf.cosine_f1(0.8, 0.5) == pytest.approx(0.0, abs=1e-15)  # zero on the hole's circle
    assert tf.COSINE_F1_HOLE_VOLUME == pytest.approx(7.6279e-4, rel=1e-4)  # RBF paper's V^e
    assert tf.sinusoid(0.5, 0.9) == 0.0
    assert tf.sinusoid(0.75, 0.5 + 1 / np.pi) == pytest.approx(1.0)  # 2 pi^2 * 0.25 / pi = pi / 2
    assert tf.nielson(0.0, 1.0) == pytest.approx(0.5)
    assert tf.nielson(0.5, 0.5) == pytest.approx(0.25 * np.cos(-1.0) ** 4)
    a = np.linspace(0, 1, 7)
    assert tf.franke(a[:, None], a[None, :]).shape == (7, 7)  # broadcasting
