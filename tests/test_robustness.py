"""Issue 9: bad inputs get one clear line and leave nothing behind; hard but valid scans are repaired or their
holes skipped with a reason; failing fill methods fall back with the reason in the report; a killed run never
leaves a half-written output. The corpus is ``tests/data/make_bad_corpus.py``."""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import pipeline
from pipeline.cli import main
from pipeline.config import ConfigError
from pipeline.runner import resolve_pipeline
from stages.fill.contract import FillStage, ring_points, sane_height_range
from stages.load import ScanReadError, read_scan, write_points_ply
from tests.conftest import sha256
from tests.data.make_bad_corpus import (BAD_CONFIGS, BAD_SCANS, ONE_CELL_GRID, dome, hard_scan, make_corpus, make_runtime_only,
                                        tiny_holes)
from tests.pipeline.test_cli import one_line_error
from tests.stages.fill.test_contract import Exploding

SCANMEND = Path(sys.executable).parent / "scanmend"
TEMP = re.compile(r"^\..+\.tmp")  # the hidden temporary names of stages.load.atomic_path


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return make_corpus(tmp_path_factory.mktemp("bad"))


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def matches(message, path, cause):
    want = f"{path}: {cause}"
    return message.startswith(want[:-3]) if cause.endswith("...") else message == want


def assert_nothing_written(outdir):
    assert not outdir.exists() or not any(outdir.iterdir()), sorted(p.name for p in outdir.iterdir())


# --- bad input: one line, non-zero exit, nothing written, input untouched ------------------------------------


def test_committed_corpus_is_what_the_script_makes(corpus):
    committed = Path(__file__).resolve().parent / "data" / "bad"
    if not committed.is_dir():
        pytest.skip("tests/data/bad not generated (python tests/data/make_bad_corpus.py)")
    for name, (path, _) in corpus.items():
        assert (committed / path.name).read_bytes() == path.read_bytes(), name


@pytest.mark.parametrize("name", sorted(BAD_SCANS))
def test_bad_scan_read_error_is_exact(corpus, name):
    path, cause = corpus[name]
    before = sha256(path)
    with pytest.raises(ScanReadError) as err:
        read_scan(path)
    assert matches(str(err.value), path, cause), str(err.value)
    assert "\n" not in str(err.value)
    assert sha256(path) == before


@pytest.mark.parametrize("name", sorted(BAD_SCANS))
def test_bad_scan_cli_one_line_and_no_output(corpus, name, tmp_path):
    path, cause = corpus[name]
    before = sha256(path)
    line = one_line_error(run("inspect", path), 1)
    assert matches(line, f"scanmend: error: {path}", cause), line
    out = tmp_path / "out"
    res = run("repair", path, "-o", out, "-q")
    if name == "unsupported_ext":  # refused as a usage error before anything is read
        assert f"{path}: unsupported extension '.foo'" in one_line_error(res, 2)
    else:
        line = one_line_error(res, 1)
        assert matches(line, f"scanmend: error: {path}", cause), line
    assert_nothing_written(out)
    assert sha256(path) == before


def test_directory_and_unreadable_file(tmp_path, monkeypatch):
    made = make_runtime_only(tmp_path / "in")
    d, cause = made["directory"]
    assert one_line_error(run("inspect", d), 1) == f"scanmend: error: {d}: {cause}"
    line = one_line_error(run("repair", d, "-o", tmp_path / "out", "-q"), 1)
    assert line == f"scanmend: error: {d}: {cause}"
    assert_nothing_written(tmp_path / "out")
    u, cause = made["unreadable"]
    if os.geteuid() == 0:  # root reads a chmod 000 file: its open call is refused as a normal user's is
        from tests.stages.load.test_formats import deny_open

        deny_open(monkeypatch, u)
    assert one_line_error(run("inspect", u), 1) == f"scanmend: error: {u}: {cause}"
    assert one_line_error(run("repair", u, "-o", tmp_path / "out", "-q"), 1) == f"scanmend: error: {u}: {cause}"
    assert_nothing_written(tmp_path / "out")


@pytest.mark.parametrize("name", sorted(BAD_CONFIGS))
def test_bad_config_one_line_exit_2(corpus, name, tmp_path):
    path, msg = corpus[name]
    with pytest.raises(ConfigError) as err:
        resolve_pipeline(path)
    assert matches(str(err.value), path, msg), str(err.value)
    line = one_line_error(run("validate", path), 2)
    assert matches(line, f"scanmend: error: {path}", msg), line
    good = write_points_ply(tmp_path / "ok.ply", hard_scan("flat_no_holes").points)
    out = tmp_path / "out"
    line = one_line_error(run("repair", good, "-o", out, "-c", path), 2)
    assert matches(line, f"scanmend: error: {path}", msg), line
    assert_nothing_written(out)


def test_batch_repairs_the_good_scans_beside_bad_ones(corpus, tmp_path):
    if "batch" not in main.commands:
        pytest.skip("no `scanmend batch` command yet (being written in pipeline/batch.py)")
    src = tmp_path / "in"
    src.mkdir()
    scan = hard_scan("hole_near_border")
    write_points_ply(src / "good1.ply", scan.points)
    write_points_ply(src / "good2.ply", scan.points[::-1])
    bad = {}
    for name in ("truncated_ply", "random_las"):
        path, cause = corpus[name]
        dest = src / path.name
        dest.write_bytes(path.read_bytes())
        bad[dest.name] = cause
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["batch", str(src), "-o", str(out), "--workers", "1"], catch_exceptions=False)
    assert res.exit_code == 1, res.output
    assert "Traceback" not in res.output
    for stem in ("good1", "good2"):
        assert (out / f"{stem}.mesh.ply").exists() and (out / f"{stem}.report.json").exists()
        read_scan(out / f"{stem}.points.ply")
    entries = [json.loads(l) for l in (out / "manifest.jsonl").read_text().splitlines() if l.strip()]
    status = {Path(e["input"]).name: e for e in entries}
    for fname, cause in bad.items():
        assert status[fname]["status"] == "failed"
        assert status[fname]["error"].startswith(cause.rstrip(".")), status[fname]["error"]
    assert not [p for p in out.rglob("*") if TEMP.match(p.name)]


# --- hard but valid input: repaired or skipped with a reason; finite; within the sane range -------------------


def check_repair(scan, res):
    """Originals bit for bit, every new point finite and inside its hole's sane height range."""
    out = res.scan
    n = scan.n_points
    assert np.array_equal(out.points[:n], scan.points)
    assert np.isfinite(out.points).all() and out.synthetic[n:].all() and not out.synthetic[:n].any()
    by_id = {h.id: h for h in res.holes}
    for p in res.patches:
        hole = by_id[p.hole_id]
        if p.surface is not None:
            assert np.isfinite(p.heights).all()
            lo, hi = sane_height_range(ring_points(scan, res.field, hole), hole)
            assert lo <= p.heights.min() and p.heights.max() <= hi, (p.reason, lo, hi)
    for h in res.report["holes"]:
        assert h["status"] in ("filled", "fallback", "skipped", "failed")
        if h["status"] in ("skipped", "fallback", "failed"):
            assert h["reason"], h
    new = res.field.frame.to_local(out.points[n:])
    if len(new):
        lo = min(sane_height_range(ring_points(scan, res.field, h), h)[0] for h in res.holes if h.skip_reason is None)
        hi = max(sane_height_range(ring_points(scan, res.field, h), h)[1] for h in res.holes if h.skip_reason is None)
        tol = 1e-9 * (1.0 + abs(lo) + abs(hi))  # a clipped height, through to_scan and back, moves by an ulp
        assert lo - tol <= new[:, 2].min() and new[:, 2].max() <= hi + tol


def statuses(res):
    return [h["status"] for h in res.report["holes"]]


def truth_error(res, offset=(0.0, 0.0, 0.0), truth=dome):
    """RMSE of the new points against the true surface. The bounds below are ones that a flat fill at the ring's
    mean and the ring's least-squares plane fail, and a ring quadric too unless noted, each placed at the same new
    points' local xy (check_repair's height range is FillStage's own clip, which a flat fill passes)."""
    new = res.scan.points[res.scan.synthetic == 1] - np.asarray(offset)
    return float(np.sqrt(np.mean((new[:, 2] - truth(new[:, 0], new[:, 1])) ** 2)))


def test_flat_plane_without_holes():
    scan = hard_scan("flat_no_holes")
    res = pipeline.repair(scan)
    assert res.report["holes"] == [] and res.report["points_added"] == 0
    check_repair(scan, res)


def test_duplicated_points_still_get_a_cell_size():
    """Each point twice: the nearest-neighbour spacing is that of the distinct points (it was 0 -> error)."""
    scan = hard_scan("duplicated_points")
    res = pipeline.repair(scan)
    single = pipeline.repair(hard_scan("unshifted"))
    assert res.field.cell_size == pytest.approx(single.field.cell_size)
    assert statuses(res) == ["filled"]
    assert truth_error(res) < 0.004  # measured: fill.auto (rbf) 0.00022; quadric 0.0102, plane 0.0925, flat 0.0926
    check_repair(scan, res)


def test_georeferenced_scan_fills_as_accurately_as_unshifted():
    offset = (1e7, 1e7, 312.0)
    geo, base = hard_scan("georeferenced"), hard_scan("unshifted")
    r_geo, r_base = pipeline.repair(geo), pipeline.repair(base)
    assert statuses(r_geo) == statuses(r_base) == ["filled"]
    e_geo, e_base = truth_error(r_geo, offset), truth_error(r_base)
    # the same accuracy: an offset of 1e7 costs at most float64 rounding of the coordinates (~2e-9 here)
    # measured e_base: fill.auto (rbf) 0.00022; ring quadric 0.0102, ring plane 0.0923, flat 0.0924
    assert e_base < 0.004 and abs(e_geo - e_base) < 1e-6, (e_geo, e_base)
    check_repair(geo, r_geo)


def test_a_closed_object_cloud_is_repaired_hole_by_hole():
    scan = hard_scan("sphere")
    # a random cloud of a sphere with a cap cut out: frame = auto gives it a frame per hole (61 % of the cells of
    # one plane hold two sheets), and the cap is found and filled in its own frame
    res = pipeline.repair(scan)
    assert res.report["frame"]["mode"] == "local" and statuses(res) == ["filled"]
    out = res.scan
    assert np.array_equal(out.points[:scan.n_points], scan.points) and np.isfinite(out.points).all()
    assert out.synthetic[scan.n_points:].all() and not out.synthetic[:scan.n_points].any()
    # new points on the sphere: rms of |p| - 1 measured 0.0062 (one frame, the cell rule: 0.191; crude fills of
    # the cut cap 0.24)
    r = np.linalg.norm(res.scan.points[scan.n_points:], axis=1)
    assert np.sqrt(np.mean((r - 1) ** 2)) < 0.02
    # one frame (frame = plane): by its sampling it has no hole in the projection (the cut cap lies over the far
    # sheet), and nothing is added; by the cell rule its chance gaps are holes, each skipped as not 2.5D
    plain = pipeline.repair(scan, settings={"project.frame": "plane"})
    assert plain.report["detection"]["gaps"] == "sampling" and plain.report["holes"] == []
    assert any("not 2.5D" in w for w in plain.report["warnings"]) and plain.report["points_added"] == 0
    cells = pipeline.repair(scan, settings={"project.frame": "plane", "detect.gaps": "cells"})
    skipped = [h for h in cells.report["holes"] if h["status"] == "skipped"]
    assert len(skipped) > 0.5 * len(cells.report["holes"])
    assert all(h["reason"].startswith("not 2.5D: ") for h in skipped)
    check_repair(scan, cells)


def test_hole_near_the_footprint_border_is_filled():
    scan = hard_scan("hole_near_border")
    res = pipeline.repair(scan)
    assert statuses(res) == ["filled"]
    # measured: fill.auto (rbf) 0.00025, biharmonic 0.0030; ring quadric 0.0077, ring plane 0.0125, flat 0.066
    assert truth_error(res) < 0.004
    check_repair(scan, res)


def test_notch_open_to_the_outside_is_not_a_hole():
    """A disc cut through the footprint's edge is part of the outside: nothing is invented there."""
    scan = hard_scan("notch_in_border")
    res = pipeline.repair(scan)
    assert res.report["holes"] == [] and res.report["points_added"] == 0
    check_repair(scan, res)


def test_hole_over_90_percent_of_the_footprint():
    scan = hard_scan("hole_90_percent")
    res = pipeline.repair(scan)
    (hole,) = res.report["holes"]
    lo, hi = scan.points[:, :2].min(axis=0), scan.points[:, :2].max(axis=0)
    assert hole["area"] > 0.85 * np.prod(hi - lo)
    assert hole["status"] == "filled"
    # the dome's peak lies deep in the hole, far from any data: no fill finds it, but the fill must beat the crude
    # ones (measured: fill.auto (biharmonic) 0.1456; ring quadric 0.1581, ring plane = flat 0.1913)
    assert truth_error(res) < 0.152
    check_repair(scan, res)
    capped = pipeline.repair(scan, detect__max_area=1.0)
    (hole,) = capped.report["holes"]
    assert hole["status"] == "skipped" and re.fullmatch(r"area [\d.]+ exceeds max_area = 1", hole["reason"])
    assert capped.report["points_added"] == 0


def test_one_cell_holes():
    scan = hard_scan("one_cell_holes")
    res = pipeline.repair(scan, settings={f"project.{k}": v for k, v in ONE_CELL_GRID.items()})
    # the grid follows the median: 48 of the 49 cut are one empty cell; the 49th, whose cell keeps a point, is the
    # grid-like cloud's empty square of two pitches (the lattice rule), cut in finer cells
    on_grid = [h for h in res.holes if h.field is None]
    assert len(on_grid) == 48 and {h.cells for h in on_grid} == {1}
    assert len(res.holes) == 49 and res.report["detection"]["below_cell_cut"] == 1
    assert set(statuses(res)) == {"filled"}
    # measured: biharmonic (tiny holes) 0.00032; ring quadric 0.00057, ring plane 0.0104, flat 0.0136
    assert truth_error(res) < 0.0005
    check_repair(scan, res)


def test_very_elongated_hole():
    scan = hard_scan("elongated_hole")
    res = pipeline.repair(scan)
    (h,) = res.holes
    assert (h.bbox[1] - h.bbox[0]) > 10 * (h.bbox[3] - h.bbox[2])
    # measured: fill.auto (powell_sabin) 0.00077; ring quadric 0.033, ring plane 0.127, flat 0.127
    assert statuses(res) == ["filled"] and truth_error(res) < 0.01
    check_repair(scan, res)


def test_thousands_of_tiny_holes():
    """5 000 holes are found in one vectorised detect (timed); a 200-hole scan is repaired whole here (the full
    5 000-hole repair is in benchmarks/bench_robustness.py: the per-hole fill is the cost)."""
    from pipeline.runner import inspect

    big = tiny_holes(5000)
    t = time.perf_counter()
    found = inspect(big, resolve_pipeline(None))
    took = time.perf_counter() - t
    # every one: 4 996 hold an empty cell (a few jittered discs each), the other 4 an empty square of two pitches (the
    # lattice rule of grid-like clouds; before it, they were not found), cut in finer cells
    assert len(found.holes) == 5000 and max(h.cells for h in found.holes if h.field is None) <= 8
    assert found.detection["below_cell_cut"] == sum(h.field is not None for h in found.holes) == 4
    assert took < 20, took  # measured 2-4 s on the 2 shared cores
    scan = tiny_holes(200)
    res = pipeline.repair(scan)
    assert len(res.holes) >= 0.99 * 200 and set(statuses(res)) == {"filled"}
    # measured: biharmonic (tiny holes) 0.00009; ring plane 0.00042, flat 0.00097 (a ring quadric, 0.00001, beats
    # it: over holes 5 cells wide it is the surface's Taylor polynomial, and the biharmonic's rim heights are off,
    # tests/stages/fill/test_biharmonic.py)
    assert truth_error(res, truth=lambda x, y: 0.05 * np.sin(2 * x) * np.cos(3 * y)) < 0.0002
    check_repair(scan, res)


# --- failing fill methods: fallback with the reason; biharmonic clipped to the sane range ---------------------


class NotConverging(FillStage):
    name = "fill.test_not_converging"
    help = "an iterative method that gives up"

    def fill(self, scan, field, hole):
        raise RuntimeError("did not converge after 50 iterations (residual 3.2e-02 > tol 1e-08)")


class ExplodingFill(Exploding):
    """tests/stages/fill/test_contract.py's exploding method, under a name of its own for the registry."""

    name = "fill.test_exploding"


@pytest.fixture
def registered():
    from pipeline.registry import STAGES, register

    added = []

    def add(cls):
        register(cls)
        added.append(cls.name)
        return cls

    yield add
    for name in added:
        STAGES.pop(name, None)


def test_non_converging_method_falls_back_in_the_report(registered):
    registered(NotConverging)
    scan = hard_scan("unshifted")
    res = pipeline.repair(scan, method=NotConverging.name)
    (h,) = res.report["holes"]
    assert h["status"] == "fallback" and h["method"] == "fill.biharmonic"
    assert h["reason"] == ("fill.test_not_converging failed: RuntimeError: did not converge after 50 iterations "
                           "(residual 3.2e-02 > tol 1e-08)")
    assert h["points_added"] > 0
    # the fallback fills: measured biharmonic 0.0140; ring plane 0.0923, flat 0.0924 (a ring quadric, 0.0102, does
    # better: the biharmonic sags under the dome's peak, see tests/pipeline/test_repair.py)
    assert truth_error(res) < 0.02
    check_repair(scan, res)


def test_biharmonic_leaving_the_sane_range_is_clipped_and_reported(registered, monkeypatch):
    import stages.fill.biharmonic as fill

    real = fill.inpaint_biharmonic_unclipped
    monkeypatch.setattr(fill, "inpaint_biharmonic_unclipped", lambda img, unknown: real(img, unknown) + 1e3 * unknown)
    scan = hard_scan("unshifted")
    res = pipeline.repair(scan, method="fill.biharmonic")
    (h,) = res.report["holes"]
    assert h["status"] == "filled"
    assert re.match(r"heights \[\S+, \S+\] clipped to the sane range \[\S+, \S+\] \(\d+ of \d+ cells\)$", h["reason"])
    check_repair(scan, res)
    registered(ExplodingFill)  # a method that explodes falls back to the (here also exploding) biharmonic: clipped
    res = pipeline.repair(scan, method=ExplodingFill.name)
    (h,) = res.report["holes"]
    assert h["status"] == "fallback"
    assert h["reason"].startswith("fill.test_exploding failed: RuntimeError: heights [")
    assert "; heights [" in h["reason"] and "clipped to the sane range" in h["reason"]
    check_repair(scan, res)


# --- killed runs: no output, or complete ones; temporaries only under the hidden temp name -------------------


def check_outdir(outdir, stem):
    """Every file is either complete under its final name or a hidden temporary (``.NAME.*.tmp*``)."""
    finals = {f"{stem}.mesh.ply", f"{stem}.points.ply", f"{stem}.report.json", f"{stem}.preview.png"}
    complete = []
    for p in outdir.iterdir() if outdir.exists() else []:
        if TEMP.match(p.name):
            assert any(p.name.startswith(f".{f}.") for f in finals), p.name
            continue
        assert p.name in finals, p.name
        if p.suffix == ".ply":
            read_scan(p)
        elif p.suffix == ".json":
            json.loads(p.read_text())
        else:
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        complete.append(p.name)
    return complete


@pytest.mark.skipif(not SCANMEND.exists(), reason="the scanmend console script is not installed in this venv")
def test_sigkill_at_random_moments_leaves_no_half_written_file(tmp_path):
    scan = hard_scan("one_cell_holes")
    src = write_points_ply(tmp_path / "k.ply", scan.points)
    before = sha256(src)
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    # no preview: its rendering takes 3 s of the 4.5 s run, and it is written by the same atomic_write
    cmd = [str(SCANMEND), "repair", str(src), "-q", "--set", "export.preview=false", "-o"]
    t = time.perf_counter()
    full = subprocess.run(cmd + [str(tmp_path / "full")], env=env, capture_output=True, text=True, timeout=120)
    total = time.perf_counter() - t
    assert full.returncode == 0, full.stderr
    assert len(check_outdir(tmp_path / "full", "k")) == 3
    rng = random.Random(9)
    seen = set()
    for k in range(2):
        out = tmp_path / f"o{k}"
        proc = subprocess.Popen(cmd + [str(out)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.7, 1.05) * total)  # the outputs are written in the last ~10 % of a run
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        seen.add(len(check_outdir(out, "k")))
    assert sha256(src) == before
    assert seen  # which states were hit depends on the machine's speed; each one was checked above


def test_tests_readme_lists_the_whole_corpus():
    from tests.data.make_bad_corpus import HARD_SCANS

    readme = (Path(__file__).resolve().parent / "README.md").read_text()
    for name in list(BAD_SCANS) + list(BAD_CONFIGS) + list(HARD_SCANS):
        assert f"| {name} |" in readme, name
