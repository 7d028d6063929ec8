"""The one registry of stages: configs, the runner and ``scanmend stages`` all read it."""

from __future__ import annotations

import importlib

from stages.base import Stage

__all__ = ["STAGES", "KINDS", "register", "get_stage", "stages_of_kind"]

# the order stages run in; every kind appears at most once in a pipeline
KINDS = ("load", "project", "detect", "fill", "stitch", "export")

STAGES: dict[str, type[Stage]] = {}

# every stage type; a stage's type is its module path under ``stages/`` (``fill.rbf_tension`` is
# ``stages.fill.rbf_tension``), so the tree is the map of the pipeline. Each is imported at start-up: one that fails
# to import is a bug, not an option.
_TYPES = ("load", "project", "detect", "fill.biharmonic", "fill.rbf_tension", "fill.powell_sabin", "fill.auto",
          "fill.plateau", "fill.kriging", "fill.idw", "stitch", "export")


def register(cls: type[Stage]) -> type[Stage]:
    if not cls.name or cls.kind not in KINDS:
        raise ValueError(f"stage {cls!r} needs a name and a kind in {KINDS}")
    STAGES[cls.name] = cls
    return cls


def _discover():
    for stage_type in _TYPES:
        mod = importlib.import_module(f"stages.{stage_type}")
        found = [obj for obj in vars(mod).values()
                 if isinstance(obj, type) and issubclass(obj, Stage) and obj.name == stage_type]
        if len(found) != 1:
            raise ImportError(f"module stages.{stage_type} defines {len(found)} stages named {stage_type!r}, not one")
        register(found[0])


def get_stage(name: str) -> type[Stage]:
    return STAGES[name]


def stages_of_kind(kind: str) -> list[str]:
    return sorted(n for n, c in STAGES.items() if c.kind == kind)


_discover()
