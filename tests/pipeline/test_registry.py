"""The registry and the layout rule: a stage's type is its module path under ``stages/``."""

import importlib

import numpy as np

from pipeline.registry import KINDS, STAGES, stages_of_kind
from tests.conftest import REPO


def test_a_stage_type_is_its_module_path():
    assert set(STAGES) == {"load", "project", "detect", "fill.biharmonic", "fill.rbf_tension", "fill.powell_sabin",
                           "fill.auto", "fill.plateau", "fill.kriging", "fill.idw", "stitch", "export"}
    for name, cls in STAGES.items():
        module = f"stages.{name}"
        assert cls.__module__ == module or cls.__module__.startswith(module + "."), (name, cls.__module__)
        assert getattr(importlib.import_module(module), cls.__name__) is cls
        assert cls.kind == name.split(".")[0] and cls.kind in KINDS
    assert stages_of_kind("fill") == ["fill.auto", "fill.biharmonic", "fill.idw", "fill.kriging", "fill.plateau",
                                      "fill.powell_sabin", "fill.rbf_tension"]


def test_public_kernel_paths():
    from stages.fill.powell_sabin import fill_hole_ps, fit_powell_sabin
    from stages.fill.rbf_tension import fill_hole_rbf, fit_rbf_tension
    from stages.fill.regions import CellRegion, Ellipse

    for f in (fit_rbf_tension, fill_hole_rbf, fit_powell_sabin, fill_hole_ps):
        assert callable(f) and f.__doc__
    assert Ellipse(center=(0.5, 0.5), semi_axes=(0.2, 0.1)).contains(np.array([[0.5, 0.5], [0.5, 0.65]])).tolist() == [True, False]
    assert CellRegion.__module__ == "stages.fill.regions"


def test_flat_stage_modules_are_gone():
    # the shared rooms and the single-module stages; everything else is a package named for its stage type
    top = sorted(p.name for p in (REPO / "stages").iterdir() if p.suffix == ".py")
    assert top == ["__init__.py", "base.py", "blocks.py", "stitch.py", "types.py", "validate.py"]
    assert sorted(p.name for p in (REPO / "stages").iterdir() if p.is_dir() and p.name != "__pycache__") == \
        ["detect", "export", "fill", "load", "project"]
