"""fill.auto: per-hole choice of method by cross-validation on pseudo-holes; candidates' errors in the report."""

import numpy as np
import pytest

from pipeline.registry import STAGES
from pipeline.runner import inspect, resolve_pipeline
from stages.base import StageError
from stages.fill.auto import AUTO_CANDIDATES, CANDIDATES, CV_STOP_FACTOR, BlendSurface, FillAuto, pseudo_hole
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


def spike(x, y):
    """A tilt and a narrow bump (a post, a rock) just outside the hole's rim at (0.75, 0.6)."""
    return 0.2 * x + 0.3 * np.exp(-((x - 0.75) ** 2 + (y - 0.6) ** 2) / 0.0004)


@pytest.fixture(scope="module")
def found_spike():
    scan = make_scan(spike, [(0.6, 0.6, 0.12)], n=100, spacing=0.01, noise=0.001)
    return inspect(scan, resolve_pipeline(None, settings={"project.frame": "z"}))


def _truth_rmse_of(found, surface, hole, f):
    """RMSE of ``surface`` at the hole's cell centres against ``f`` (frame z: local = scan less the origin)."""
    rows, cols = hole.window
    iy, ix = np.nonzero(hole.mask)
    xy = found.field.cell_centers(iy + rows.start, ix + cols.start)
    o = found.field.frame.origin
    return float(np.sqrt(np.mean((surface(xy) - (f(xy[:, 0] + o[0], xy[:, 1] + o[1]) - o[2])) ** 2)))


# per case: the true surface, the candidate the truth prefers and the measured CV errors (biharmonic, rbf)
PICK_CASES = {
    # smooth: true errors rbf 0.00051, biharmonic 0.00112 (ring quadric 0.00104, ring plane 0.0061, flat 0.022)
    "found": (smooth, "rbf", {"biharmonic": 0.00184, "rbf": 0.00054}),
    # a bump at the rim: the RBF rings (true error 0.250), the biharmonic does not (0.0174). Neither beats the
    # ring's plane (0.0057) or a flat fill (0.0128) here, so no accuracy bound: the test is the choice. Only the
    # band problem sees the bump (biharmonic 0.0166, rbf 0.0335; the copies 0.0014-0.0018 against 0.0005-0.0006):
    # its weight in the score (stages/fill/auto.py, BAND_WEIGHT) decides
    "found_spike": (spike, "biharmonic", {"biharmonic": 0.00756, "rbf": 0.00853}),
}


@pytest.mark.parametrize("case", sorted(PICK_CASES))
def test_picks_sensible_method_and_reports_candidates(request, case):
    """Cases where the candidates' true errors differ clearly (2.2x and 14x), one each way: an auto that always
    takes the same candidate fails one of them."""
    found = request.getfixturevalue(case)
    f, best, cv = PICK_CASES[case]
    big = max(found.holes, key=lambda h: h.cells)
    stage = FillAuto(candidates=["biharmonic", "rbf"])
    patch = stage.run(found.scan, found.field, big)
    assert patch.status == "filled" and patch.method == "fill.auto"
    p = patch.params
    assert p["reason"] == "cross-validation"
    assert set(p["cv_rmse"]) == {"biharmonic", "rbf"}
    for k, v in p["cv_rmse"].items():  # the measured values, not just their order
        if v is None:  # stopped once it was too far behind the winner to catch up
            st = p["cv_stopped"][k]
            assert st["best"] == p["candidate"] and st["behind_by"] > 1.0 and st["problems"] < st["of"]
            # it ran the band first, its weightiest problem (spike: 0.0335 against biharmonic's 0.0166 there)
            assert st["problems"] == 1 and st["cv_rmse_so_far"] == patch.extra["auto_cv"][k][-1]
            assert st["cv_rmse_so_far"] > 2 * patch.extra["auto_cv"][p["candidate"]][-1], (k, st)
        else:
            assert 0.5 * cv[k] < v < 2 * cv[k], (k, v)
    scores = {k: v for k, v in p["cv_rmse"].items() if v is not None}
    assert p["candidate"] == min(scores, key=scores.get)
    assert p["method"] == CANDIDATES[p["candidate"]][0]
    assert len(p["problems"]) >= 1 and len(patch.extra["auto_cv"]["rbf"]) == len(p["problems"])
    # the choice against the truth: each candidate alone, on the hole itself (which the CV never sees)
    errs = {k: _truth_rmse_of(found, STAGES[CANDIDATES[k][0]](**CANDIDATES[k][1]).run(found.scan, found.field,
                                                                                        big).surface, big, f)
            for k in ("biharmonic", "rbf")}
    assert min(errs, key=errs.get) == best and max(errs.values()) > 2 * min(errs.values()), errs  # a clear case
    assert p["candidate"] == best
    assert _truth_rmse_of(found, patch.surface, big, f) == pytest.approx(errs[best], rel=1e-9)
    if case == "found":
        assert _truth_rmse_of(found, patch.surface, big, f) < 0.0008  # the crude fills: see PICK_CASES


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
    from stages.fill.contract import hole_region, rim_plane, ring_points
    from tests.stages.fill.test_contract import midpoint_measures

    res = pipeline.repair(found.scan, method="fill.auto", settings={"project.frame": "z"})
    holes = {h.id: h for h in res.holes}
    assert [h["status"] for h in res.report["holes"]] == ["filled"] * 2 and len(res.patches) == 2
    for h, patch in zip(res.report["holes"], res.patches):
        hole, p = holes[h["id"]], h["params"]
        assert h["method"] == "fill.auto" and h["id"] == patch.hole_id
        if hole.cells <= 12:  # the small hole: no cross-validation
            assert p["reason"] == "tiny hole" and p["candidate"] == "biharmonic" and p["cv_rmse"] == {}
        else:  # the big one: the candidate of least CV error (measured: rbf 0.00058, biharmonic 0.0018, ...)
            assert p["reason"] == "cross-validation"
            assert set(p["cv_rmse"]) == set(AUTO_CANDIDATES) == set(CANDIDATES) - {"idw"}
            scores = {k: v for k, v in p["cv_rmse"].items() if v is not None}
            assert p["candidate"] == min(scores, key=scores.get)
        name, opts = CANDIDATES[p["candidate"]]
        assert p["method"] == name
        # the fill reported is that candidate's own, its target too
        alone = STAGES[name](**opts).run(found.scan, res.field, hole)
        assert np.array_equal(patch.heights, alone.heights)
        assert h["target"] == alone.target
        if (h["target"] or {}).get("volume") is not None:
            assert h["achieved"]["volume"] == pytest.approx(h["target"]["volume"], rel=1e-3)
        # and the achieved measures are the patch's (midpoint rule: measured 2e-4 on the 1-cell hole's volume of
        # 1.6e-6, 4e-5 on the big one's, 6e-6 at most on the areas, relative)
        volume, area = midpoint_measures(patch.surface, hole_region(res.field, hole),
                                         rim_plane(ring_points(found.scan, res.field, hole)))
        assert h["achieved"]["volume"] == pytest.approx(volume, rel=5e-4)
        assert h["achieved"]["area"] == pytest.approx(area, rel=1e-4)


@pytest.mark.parametrize("value, message", [
    ("best", "fill.auto: option 'candidates' must be \"auto\" or a non-empty list of "
             "['biharmonic', 'idw', 'kriging', 'plateau', 'powell_sabin', 'rbf', 'rbf_volume_auto'], got 'best'"),
    ([], "fill.auto: option 'candidates' must be \"auto\" or a non-empty list of "
         "['biharmonic', 'idw', 'kriging', 'plateau', 'powell_sabin', 'rbf', 'rbf_volume_auto'], got []"),
    (["rbf", "spline"], "fill.auto: option 'candidates': unknown candidate 'spline' (choose from "
                        "['biharmonic', 'idw', 'kriging', 'plateau', 'powell_sabin', 'rbf', 'rbf_volume_auto'])"),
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


@pytest.mark.parametrize("blend", [False, True])
def test_best_candidate_failing_on_the_real_hole_is_a_fallback_with_its_error(found, monkeypatch, blend):
    """rbf cross-validates 3x better than biharmonic here (0.00058 against 0.0018), then raises on the real hole:
    biharmonic fills it and the report says so, as the fill contract does for any method that fails."""
    big = max(found.holes, key=lambda h: h.cells)
    rbf = STAGES["fill.rbf_tension"]
    real_fill = rbf.fill

    def fails_on_the_real_hole(self, scan, field, hole):
        if hole is big:
            raise np.linalg.LinAlgError("Matrix is singular")
        return real_fill(self, scan, field, hole)

    monkeypatch.setattr(rbf, "fill", fails_on_the_real_hole)
    patch = FillAuto(candidates=["biharmonic", "rbf"], blend=blend).run(found.scan, found.field, big)
    p = patch.params
    assert p["cv_rmse"]["rbf"] < p["cv_rmse"]["biharmonic"] / 2  # rbf was the choice
    assert patch.status == "fallback" and p["candidate"] == "biharmonic" and p["method"] == "fill.biharmonic"
    failure = "fill.rbf_tension (candidate rbf) failed: LinAlgError: Matrix is singular"
    assert patch.reason.endswith(f"{failure}; filled by candidate biharmonic, the next best")
    if patch.reason != f"{failure}; filled by candidate biharmonic, the next best":  # a blend was tried first
        assert blend and patch.reason.startswith("blend of ") and "failed: LinAlgError: Matrix is singular" in \
            patch.reason.split(";")[0]
    assert _truth_rmse(found, patch, big) < 0.003  # measured: biharmonic 0.0011; ring plane 0.0061, flat 0.022


def ridge(x, y):
    """A step smoothed over 0.1 across the hole: the Powell-Sabin fill cross-validates best of biharmonic and
    Powell-Sabin (measured 0.0047 against 0.0070), the RBF better still."""
    return 0.2 * np.tanh((x - 0.5) / 0.05)


def semisphere(x, y):
    return np.sqrt(np.clip(0.25 - (x - 0.5) ** 2 - (y - 0.5) ** 2, 0, None))


@pytest.fixture(scope="module")
def found_ridge():
    return inspect(make_scan(ridge, [(0.5, 0.5, 0.08)], n=100, noise=0.001),
                   resolve_pipeline(None, settings={"project.frame": "z"}))


@pytest.fixture(scope="module")
def found_semisphere():
    return inspect(make_scan(semisphere, [(0.5, 0.5, 0.1)], n=100, noise=0.001),
                   resolve_pipeline(None, settings={"project.frame": "z"}))


# (fixture, candidates, the choice, how powell_sabin (the expensive candidate) is left out: None, "stopped" or
# "not run"): measured cross-validation scores: ridge biharmonic 0.0074, rbf 0.0024, powell_sabin 0.0038; on the band,
# which every candidate runs first, biharmonic 0.0081 against rbf's 0.0019 (4.4x), so powell_sabin, biharmonic's
# refinement, does not run; semisphere biharmonic 0.0023, powell_sabin 0.0058 (2.2x on the band): stopped there
SCREEN_CASES = [
    ("found_ridge", ["biharmonic", "powell_sabin"], "powell_sabin", None),
    ("found_ridge", ["biharmonic", "rbf", "powell_sabin"], "rbf", "not run"),
    ("found_semisphere", ["biharmonic", "powell_sabin"], "biharmonic", "stopped"),
]


@pytest.mark.parametrize("case, candidates, choice, left_out", SCREEN_CASES)
def test_screening_keeps_the_choice_and_skips_what_cannot_win(request, case, candidates, choice, left_out):
    """The cross-validation stops a candidate once it is too far behind a finished one to catch up, and does not
    run a refinement of a method that is too far behind on the band: the choice is the exhaustive one (every
    candidate on every problem), the expensive candidate runs all its problems where it wins and fewer where it
    cannot."""
    from stages.fill.auto import _problems

    found = request.getfixturevalue(case)
    (hole,) = [h for h in found.holes if h.skip_reason is None]
    stage = FillAuto(candidates=candidates)
    patch = stage.run(found.scan, found.field, hole)
    p = patch.params
    # exhaustive: every candidate on every problem
    problems = _problems(found.scan, found.field, hole, stage["folds"])
    _, _, full, none_stopped = stage._cross_validate(found.scan, found.field, stage._stages(), problems, stop=False)
    assert none_stopped == {} and all(np.isfinite(v) for v in full.values())
    assert p["candidate"] == choice == min(full, key=full.get)
    assert p["cv_rmse"][choice] == full[choice]  # the winner's score is its whole score
    ran = [e for e in patch.extra["auto_cv"]["powell_sabin"] if e is not None]  # problems it was filled on
    if left_out:
        st = p["cv_stopped"]["powell_sabin"]
        assert p["cv_rmse"]["powell_sabin"] is None and st["problems"] == len(ran) < st["of"] == len(problems)
        # too far behind the winner (itself, or biharmonic on the band) to catch up, and indeed behind it in the end
        assert st["best"] == choice and st["behind_by"] > CV_STOP_FACTOR ** 0.5
        assert full[choice] < full["powell_sabin"]
        if left_out == "not run":
            assert ran == [] and st["refines"] == "biharmonic" and st["cv_rmse_so_far"] is None
            band = patch.extra["auto_cv"]
            assert st["behind_by"] == pytest.approx(band["biharmonic"][-1] / band["rbf"][-1], rel=1e-12)
            assert st["behind_by"] > CV_STOP_FACTOR
        else:
            assert len(ran) == 1 and "refines" not in st
    else:
        assert "powell_sabin" not in p.get("cv_stopped", {}) and len(ran) == len(problems)
        assert p["cv_rmse"]["powell_sabin"] == full["powell_sabin"]
