"""Configs: TOML shaped like a PDAL pipeline, an ordered ``[[stage]]`` list with ``type`` and options.

A config is validated whole (every stage built, so every option checked) before any scan is read.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from stages.base import Stage, StageError
from stages.validate import did_you_mean

from .registry import KINDS, STAGES

__all__ = ["ConfigError", "Pipeline", "load_config", "build_pipeline", "parse_setting", "DEFAULT_CONFIG"]

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "default.toml"
_DEFAULT_STAGE = {"load": "load", "project": "project", "detect": "detect", "fill": "fill.biharmonic",
                  "stitch": "stitch", "export": "export"}


class ConfigError(Exception):
    """A bad config; the message names the file, the stage and the key."""


@dataclass(frozen=True)
class Pipeline:
    """Validated stages, one per kind, in run order."""

    stages: dict[str, Stage]
    source: str

    def __getitem__(self, kind) -> Stage:
        return self.stages[kind]

    def describe(self) -> list[dict]:
        return [{"type": s.name, **s.values} for s in self.stages.values()]


def load_config(path) -> list[dict]:
    """Read a TOML config into its list of stage tables (not yet validated)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: config is a directory") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: cannot read config ({err})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: invalid TOML: {err}") from None
    for key in data:
        if key != "stage":
            raise ConfigError(f"{path}: unknown top-level key '{key}'{did_you_mean(key, ['stage'])}"
                              " (a config is a list of [[stage]] tables)")
    stages = data.get("stage")
    if not stages:
        raise ConfigError(f"{path}: no stages (add [[stage]] tables)")
    if not isinstance(stages, list) or not all(isinstance(s, dict) for s in stages):
        raise ConfigError(f"{path}: 'stage' must be a list of [[stage]] tables")
    return stages


def build_pipeline(stage_tables: list[dict], *, source: str = "<config>", method: str | None = None,
                   settings: dict | None = None) -> Pipeline:
    """Validate stage tables and build the stages; missing kinds get their default stage.

    Parameters
    ----------
    stage_tables : list of dict
        Each with ``type`` and options.
    method : str, optional
        Replace the fill stage by this one (its options from the config are kept only if it is the same type).
    settings : dict, optional
        ``{"stage.key": value}`` overrides; ``stage`` is a stage type or a kind (``fill``).
    """
    tables: dict[str, dict] = {}
    for i, table in enumerate(stage_tables, start=1):
        where = f"{source}: [[stage]] #{i}"
        if "type" not in table:
            raise ConfigError(f"{where}: missing 'type'")
        name = table["type"]
        if not isinstance(name, str):
            raise ConfigError(f"{where}: 'type' must be a string, got {name!r}")
        if name not in STAGES:
            raise ConfigError(f"{where}: unknown stage '{name}'{did_you_mean(name, STAGES)}")
        kind = STAGES[name].kind
        if kind in tables:
            raise ConfigError(f"{where} '{name}': a second {kind} stage (one per pipeline)")
        if list(tables) and KINDS.index(kind) < KINDS.index(next(reversed(tables))):
            raise ConfigError(f"{where} '{name}': {kind} must come before {next(reversed(tables))}")
        tables[kind] = {"type": name, **{k: v for k, v in table.items() if k != "type"}, "_where": where}
    for kind in KINDS:
        tables.setdefault(kind, {"type": _DEFAULT_STAGE[kind], "_where": f"{source}: default {kind}"})
    if method is not None:
        if method not in STAGES or STAGES[method].kind != "fill":
            fills = sorted(n for n, c in STAGES.items() if c.kind == "fill")
            raise ConfigError(f"unknown fill method '{method}'{did_you_mean(method, fills)}"
                              f" (one of {', '.join(fills)})")
        if tables["fill"]["type"] != method:
            tables["fill"] = {"type": method, "_where": f"--method {method}"}
    for key, value in (settings or {}).items():
        stage, _, opt = key.partition(".")
        if not opt:
            raise ConfigError(f"setting '{key}': expected STAGE.KEY=VALUE")
        if opt == "type":  # a stage is chosen by its table in a config (or --method), not replaced by a setting
            raise ConfigError(f"setting '{key}': a stage's type cannot be set (use a config file, or --method for "
                              "the fill)")
        match = [k for k, t in tables.items() if stage in (k, t["type"])]
        if not match:
            names = [t["type"] for t in tables.values()] + list(tables)
            raise ConfigError(f"setting '{key}': no stage '{stage}' in the pipeline{did_you_mean(stage, names)}")
        tables[match[0]][opt] = value
    built = {}
    for kind in KINDS:
        table = dict(tables[kind])
        where = table.pop("_where")
        name = table.pop("type")
        try:
            built[kind] = STAGES[name](**table)
        except StageError as err:
            raise ConfigError(f"{where}: {err}") from None
    return Pipeline(stages=built, source=source)


def parse_setting(text: str):
    """``STAGE.KEY=VALUE`` -> (key, value); VALUE is read as TOML (numbers, booleans, lists), else a string."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set '{text}': expected STAGE.KEY=VALUE")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.strip(), value
