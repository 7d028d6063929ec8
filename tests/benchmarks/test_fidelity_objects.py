"""benchmarks/fidelity_objects.py in --quick mode (one small sphere, three holes, the cheapest peers)."""

from __future__ import annotations

import importlib.util
import math
import sys

import pytest

from tests.conftest import REPO

pytest.importorskip("CGAL")
pytest.importorskip("meshlib")
pytest.importorskip("pymeshfix")


def _bench():
    spec = importlib.util.spec_from_file_location("fidelity_objects", REPO / "benchmarks" / "fidelity_objects.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclass looks itself up there
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    mod = _bench()
    out = tmp_path_factory.mktemp("fidelity_objects")
    rows = mod.main(["--quick", "--out", str(out)])
    return mod, out, {r["method"]: r for r in rows}


def test_quick_rows_are_finite_and_fillers_beat_not_filling(quick):
    mod, out, rows = quick
    assert set(rows) == set(mod.QUICK_METHODS)
    base = rows["not filled"]
    assert base["loops_before"] == base["loops_after"] == 3 and base["kept"] == 1.0
    for name in ("CGAL refine+fair", "MeshLib fillHoleNicely"):
        r = rows[name]
        assert r["status"] == "ok" and r["loops_after"] == 0 and r["manifold"], r
        for k in ("rms", "max", "patch_rms", "rim_mean", "rim_max", "seconds"):
            assert math.isfinite(r[k]), (name, k)
        assert r["rms"] < base["rms"] / 10 and r["max"] < base["max"] / 5
        assert r["kept"] == 1.0 and r["new_vertices"] > 0
        assert 0 < r["rim_mean"] <= r["rim_max"] < 30
    # every removed vertex of a hole lies on the sphere: the true-surface error of a good patch is small
    assert rows["CGAL refine+fair"]["patch_rms"] < 5e-3
    assert rows["pymeshfix"]["loops_after"] == 0


def test_quick_results_file_and_only_rerun(quick):
    mod, out, rows = quick
    text = (out / "fidelity_objects.md").read_text()
    assert "## Summary" in text and "## sphere_quick" in text
    kept = mod._read_rows(out / "fidelity_objects.md")
    assert {r["method"] for r in kept} == set(rows)
    again = mod.main(["--quick", "--only", "baseline", "--out", str(out)])  # one method rerun, the others kept
    assert sorted(r["method"] for r in again) == sorted(rows)
    assert next(r for r in again if r["method"] == "CGAL refine+fair")["rms"] == rows["CGAL refine+fair"]["rms"]


def test_measure_on_the_uncut_mesh_is_exact():
    mod = _bench()
    case = mod.build_cases(quick=True)[0]
    m = mod.measure(case, case.mesh.vertices, case.mesh.faces)
    assert m["rms"] < 1e-7 and m["loops_after"] == 0 and m["kept"] == 1.0 and m["faces_kept"] == 1.0
    assert m["patch_rms"] < 1e-12 and m["rim_found"] == m["rim_edges"]
