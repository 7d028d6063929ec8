"""The command line, through click's CliRunner: tables, JSON, PNG, and one clear line for every bad input."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from pipeline.cli import main
from tests.conftest import SAMPLES, sha256


@pytest.fixture
def runner():
    return CliRunner()


def run(runner, *args):
    return runner.invoke(main, [str(a) for a in args], catch_exceptions=False)


def one_line_error(result, code):
    """The one line that says what is wrong. Usage errors keep click's form (usage, hint, then the Error: line
    with its param_hint), everything else is exactly one line."""
    assert result.exit_code == code, result.output
    assert "Traceback" not in result.output
    lines = [l for l in result.stderr.splitlines() if l.strip()]
    if lines and lines[0].startswith("Usage:"):
        errors = [l for l in lines if l.startswith("Error: ")]
        assert len(errors) == 1, result.stderr
        return errors[0]
    assert len(lines) == 1, result.stderr
    return lines[0]


def test_inspect_table_json_and_png(runner, dome_ply, tmp_path):
    res = run(runner, "inspect", dome_ply)
    assert res.exit_code == 0
    assert f"{dome_ply}: " in res.stdout and "3 hole(s)" in res.stdout
    data = json.loads(run(runner, "inspect", dome_ply, "--json").stdout)
    assert len(data["holes"]) == 3 and data["points"] > 20000
    # the holes are conftest.dome_scan's discs (centre, radius): each found at its centre (measured within 0.16
    # of a cell, 0.0036), its area that of the disc's fully emptied cells (measured 0.75-0.93 of the disc's)
    discs = [(0.35, 0.4, 0.1), (0.8, 0.8, 0.2), (1.2, 0.35, 0.08)]
    found = sorted(data["holes"], key=lambda h: h["centroid"][0])
    for (cx, cy, r), h in zip(discs, found):
        assert np.hypot(h["centroid"][0] - cx, h["centroid"][1] - cy) < 0.3 * data["cell_size"], (cx, cy, h)
        assert 0.6 * np.pi * r**2 < h["area"] < np.pi * r**2, (r, h["area"])
    png = tmp_path / "map.png"
    assert run(runner, "inspect", dome_ply, "--png", png).exit_code == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_stages_lists_registry(runner):
    from pipeline.registry import STAGES

    out = run(runner, "stages").stdout
    for name, cls in STAGES.items():
        assert f"{name}  [{cls.kind}]" in out
        for opt in cls.options:
            assert f"    {opt.name} = " in out


def test_validate(runner, tmp_path):
    ok = run(runner, "validate", SAMPLES.parent / "configs" / "default.toml")
    assert ok.exit_code == 0 and ok.stdout.strip().endswith("-> export)")
    bad = tmp_path / "bad.toml"
    bad.write_text('[[stage]]\ntype = "detect"\nring_widht = 2\n')
    line = one_line_error(run(runner, "validate", bad), 2)
    assert line == (f"scanmend: error: {bad}: [[stage]] #1: detect: unknown option 'ring_widht' "
                    "(did you mean 'ring_width'?)")


def make_bad(tmp_path):
    rng = np.random.default_rng(0)
    files = {}
    files["missing"] = (tmp_path / "nope.ply", "file not found")
    p = tmp_path / "empty.ply"
    p.write_bytes(b"")
    files["empty"] = (p, "file is empty")
    p = tmp_path / "noise.ply"
    p.write_bytes(rng.bytes(3000))
    files["random"] = (p, "not a PLY file (missing 'ply' magic line)")
    p = tmp_path / "noise.las"
    p.write_bytes(rng.bytes(3000))
    files["random_las"] = (p, "not a readable LAS/LAZ file")
    p = tmp_path / "scan.foo"
    p.write_text("1 2 3\n")
    files["ext"] = (p, "unsupported extension '.foo'")
    p = tmp_path / "two.xyz"
    p.write_text("0 0 0\n1 0 0\n")
    files["two"] = (p, "2 points, at least 3 are needed")
    p = tmp_path / "nan.xyz"
    p.write_text("0 0 0\n1 0 0\n0 1 nan\n1 1 1\n")
    files["nan"] = (p, "1 of 4 points have NaN or infinite coordinates")
    return files


@pytest.mark.parametrize("key", ["missing", "empty", "random", "random_las", "ext", "two", "nan"])
def test_bad_scans_give_one_line(runner, tmp_path, key):
    path, cause = make_bad(tmp_path)[key]
    before = sha256(path) if path.exists() else None
    line = one_line_error(run(runner, "inspect", path), 1 if key != "missing" else 1)
    assert line.startswith(f"scanmend: error: {path}: {cause}") or (key == "missing" and "file not found" in line)
    out = tmp_path / "out"
    res = run(runner, "repair", path, "-o", out)
    assert res.exit_code in (1, 2)
    assert "Traceback" not in res.output
    assert not out.exists() or not any(out.iterdir())  # nothing half-written
    if before is not None:
        assert sha256(path) == before


def test_line_of_points_is_a_clear_error(runner, tmp_path):
    p = tmp_path / "line.xyz"
    p.write_text("".join(f"{i} {2 * i} {3 * i}\n" for i in range(50)))
    line = one_line_error(run(runner, "inspect", p), 1)
    assert line == f"scanmend: error: project: {p}: all points are on a line: no plane to project onto"


def test_repair_writes_outputs_and_refuses_overwrite(runner, dome_ply, tmp_path):
    out = tmp_path / "out"
    res = run(runner, "repair", dome_ply, "-o", out, "--format", "ply,obj,stl,glb", "-q")
    assert res.exit_code == 0, res.output
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(["dome.mesh.ply", "dome.mesh.obj", "dome.mesh.stl", "dome.mesh.glb",
                            "dome.points.ply", "dome.report.json", "dome.preview.png"])
    assert "3 hole(s): 3 filled" in res.stdout
    again = run(runner, "repair", dome_ply, "-o", out)
    line = one_line_error(again, 2)
    assert "dome.mesh.ply exists (use --overwrite to replace it)" in line
    assert run(runner, "repair", dome_ply, "-o", out, "--overwrite", "-q").exit_code == 0


def test_repair_into_the_input_folder_leaves_the_input_alone(runner, tmp_path):
    """Outputs are <stem>.mesh.*, <stem>.points.* ...: even a repaired file repaired again in place gets new
    names (x.points.ply -> x.points.points.ply), and the writers refuse the input path whatever happens."""
    from stages.load import ScanWriteError, write_points_ply
    from tests.conftest import dome, make_scan

    scan = make_scan(dome, [(0.8, 0.8, 0.2)], n=60, spacing=0.03)
    src = write_points_ply(tmp_path / "x.points.ply", scan.points)
    before = sha256(src)
    assert run(runner, "repair", src, "-o", tmp_path, "--overwrite", "-q").exit_code == 0
    assert sha256(src) == before and (tmp_path / "x.points.points.ply").exists()
    with pytest.raises(ScanWriteError, match="refusing to overwrite the input file"):
        write_points_ply(src, scan.points, protect=[src])


def test_repair_set_and_method_errors(runner, dome_ply, tmp_path):
    line = one_line_error(run(runner, "repair", dome_ply, "-o", tmp_path / "o", "--set", "detect.ring_width=0"), 2)
    assert line.endswith("detect: option 'ring_width' must be >= 1, got 0")
    line = one_line_error(run(runner, "repair", dome_ply, "-o", tmp_path / "o", "--method", "fill.nope"), 2)
    assert "unknown fill method 'fill.nope'" in line
    line = one_line_error(run(runner, "repair", dome_ply, "-o", tmp_path / "o", "--format", "fbx"), 2)
    assert "option 'formats[0]' must be one of 'ply', 'obj', 'stl', 'glb', got 'fbx'" in line
