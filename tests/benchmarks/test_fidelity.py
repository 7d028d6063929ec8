"""Smoke run of the fidelity harness on one small case: every method gives finite errors, scanmend's best beats
the flat fill of the mesh tools on a dome."""

import sys

import numpy as np
import pytest

from tests.conftest import REPO

sys.path.insert(0, str(REPO / "benchmarks"))

import fidelity as fb  # noqa: E402


def dome(x, y):
    return 0.4 * np.exp(-((x - 0.5) ** 2 + (y - 0.5) ** 2) / 0.08)


@pytest.fixture(scope="module")
def result():
    case = fb.synthetic_case("dome", dome, [("dome top", ("disc", .5, .5, .15)),
                                            ("L", ("L", .1, .1, .25, .25, .06))], n=70, seed=2)
    methods = {k: v for k, v in fb.method_table().items()
               if k in ("fill.biharmonic", "fill.rbf_tension", "fill.auto", "skimage inpaint_biharmonic",
                        "gdal fillnodata", "scipy CloughTocher", "scipy RBF tps k=64")}
    ctx, ehs, rows = fb.run_case(case, methods, log=lambda *a: None)
    return case, ehs, rows


def test_shapes_and_matching():
    x, y = np.meshgrid(np.linspace(0, 1, 101), np.linspace(0, 1, 101))
    b = (0, 1, 0, 1)
    assert abs(fb.shape_mask(("disc", .5, .5, .2), x, y, b).mean() - np.pi * .04) < 0.01
    assert abs(fb.shape_mask(("ellipse", .5, .5, .3, .1, 30), x, y, b).mean() - np.pi * .03) < 0.01
    assert abs(fb.shape_mask(("L", .1, .1, .4, .3, .1), x, y, b).mean() - (.04 + .03 - .01)) < 0.01


def test_every_method_finite(result):
    case, ehs, rows = result
    assert all(eh is not None and not eh.merged for eh in ehs)
    names = {r["method"] for r in rows}
    assert {"pymeshlab close_holes", "open3d fill_holes", "fill.auto", "gdal fillnodata"} <= names
    for r in rows:
        assert r["status"] in ("filled", "fallback"), r
        for k in ("rmse", "rel", "max", "vol_rel", "area_rel", "rim", "seconds"):
            assert np.isfinite(r[k]) and r[k] >= 0, (r["method"], k, r[k])
        assert r["max"] >= r["rmse"]


def test_mesh_tools_close_the_holes_not_the_border(result):
    _, _, rows = result
    r = next(r for r in rows if r["method"] == "pymeshlab close_holes")
    assert int(r["params"].split("=")[1]) < 4 * 69  # the outer border has about 4 x 69 edges
    assert all(r.get("uncovered", 0) == 0 for r in rows if r["method"].startswith(("pymeshlab", "open3d")))


def test_scanmend_beats_flat_mesh_fill_on_dome(result):
    _, _, rows = result
    top = [r for r in rows if r["hole"] == "dome top"]
    best = min(r["rmse"] for r in top if r["method"].startswith("fill."))
    flat = next(r for r in top if r["method"] == "pymeshlab close_holes")
    clipped = next(r for r in top if r["method"] == "skimage inpaint_biharmonic")
    assert best < 0.5 * flat["rmse"]
    assert best < 0.5 * clipped["rmse"]  # skimage clips the peak


def test_summary_and_markdown(result, tmp_path):
    case, _, rows = result
    summ, ratios = fb.summary(rows)
    assert {s["method"] for s in summ} == {r["method"] for r in rows}
    assert all(1 <= s["median_rank"] <= 9 for s in summ)
    assert sum(s["wins"] for s in summ) >= 2
    assert len(ratios) == 2
    fb.write_markdown(tmp_path / "f.md", [case], rows, 1.0, (0.0, 0.0), "f.png")
    text = (tmp_path / "f.md").read_text()
    assert "| fill.auto |" in text and "## dome" in text
