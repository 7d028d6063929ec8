import pytest

from pipeline.config import ConfigError, build_pipeline, load_config, parse_setting
from pipeline.runner import resolve_pipeline
from tests.conftest import REPO


def write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def error_of(path):
    with pytest.raises(ConfigError) as info:
        resolve_pipeline(path)
    return str(info.value)


def test_default_config_is_valid():
    pipe = resolve_pipeline(None)
    assert [s.kind for s in pipe.stages.values()] == ["load", "project", "detect", "fill", "stitch", "export"]


def test_unknown_stage_gets_did_you_mean(tmp_path):
    p = write(tmp_path, '[[stage]]\ntype = "projct"\n')
    assert error_of(p) == f"{p}: [[stage]] #1: unknown stage 'projct' (did you mean 'project'?)"


def test_misspelt_key_names_file_stage_and_key(tmp_path):
    p = write(tmp_path, '[[stage]]\ntype = "load"\n[[stage]]\ntype = "project"\ncel_size = 0.5\n')
    assert error_of(p) == (f"{p}: [[stage]] #2: project: unknown option 'cel_size' (did you mean 'cell_size'?)")


def test_wrong_type_and_out_of_range(tmp_path):
    p = write(tmp_path, '[[stage]]\ntype = "detect"\nring_width = "wide"\n')
    assert error_of(p) == f"{p}: [[stage]] #1: detect: option 'ring_width' must be an integer, got 'wide'"
    p = write(tmp_path, '[[stage]]\ntype = "project"\nspacing_factor = 100\n')
    assert error_of(p) == f"{p}: [[stage]] #1: project: option 'spacing_factor' must be <= 20, got 100"


def test_empty_and_malformed(tmp_path):
    p = write(tmp_path, "")
    assert error_of(p) == f"{p}: no stages (add [[stage]] tables)"
    p = write(tmp_path, "[[stage]\n")
    assert error_of(p).startswith(f"{p}: invalid TOML: ")
    p = write(tmp_path, '[[stages]]\ntype = "load"\n')
    assert error_of(p) == (f"{p}: unknown top-level key 'stages' (did you mean 'stage'?) "
                           "(a config is a list of [[stage]] tables)")
    p = write(tmp_path, '[[stage]]\ncell_size = 1\n')
    assert error_of(p) == f"{p}: [[stage]] #1: missing 'type'"
    assert error_of(tmp_path / "nope.toml") == f"{tmp_path / 'nope.toml'}: config file not found"


def test_order_and_duplicates(tmp_path):
    p = write(tmp_path, '[[stage]]\ntype = "detect"\n[[stage]]\ntype = "project"\n')
    assert error_of(p) == f"{p}: [[stage]] #2 'project': project must come before detect"
    p = write(tmp_path, '[[stage]]\ntype = "project"\n[[stage]]\ntype = "project"\n')
    assert error_of(p) == f"{p}: [[stage]] #2 'project': a second project stage (one per pipeline)"


def test_missing_kinds_get_defaults_and_settings_apply(tmp_path):
    p = write(tmp_path, '[[stage]]\ntype = "project"\ncell_size = 0.5\n')
    pipe = build_pipeline(load_config(p), source=str(p), settings={"detect.ring_width": 5})
    assert pipe["project"]["cell_size"] == 0.5
    assert pipe["detect"]["ring_width"] == 5
    assert pipe["fill"].name == "fill.biharmonic"
    with pytest.raises(ConfigError, match=r"^setting 'detetc.x': no stage 'detetc' in the pipeline \(did you mean 'detect'\?\)$"):
        build_pipeline([], settings={"detetc.x": 1})
    # found by the fuzzer: a table as a stage's type raised an internal TypeError
    for value in ({"a": 1}, "fill.auto"):
        with pytest.raises(ConfigError, match=r"^setting 'detect.type': a stage's type cannot be set \(use a config "
                                              r"file, or --method for the fill\)$"):
            build_pipeline([], settings={"detect.type": value})


def test_method_override():
    with pytest.raises(ConfigError, match=r"^unknown fill method 'fill.biharmonc' \(did you mean 'fill.biharmonic'\?\)"):
        resolve_pipeline(None, method="fill.biharmonc")
    assert resolve_pipeline(None, method="fill.biharmonic")["fill"].name == "fill.biharmonic"


def test_parse_setting():
    assert parse_setting("project.cell_size=0.5") == ("project.cell_size", 0.5)
    assert parse_setting("export.formats=['ply', 'obj']") == ("export.formats", ["ply", "obj"])
    assert parse_setting("project.frame=z") == ("project.frame", "z")
    with pytest.raises(ConfigError, match=r"^--set 'nokey': expected STAGE.KEY=VALUE$"):
        parse_setting("nokey")


def test_every_shipped_config_is_valid():
    for path in sorted((REPO / "configs").glob("*.toml")):
        resolve_pipeline(path)
