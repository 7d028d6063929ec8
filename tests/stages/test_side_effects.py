"""No stage mutates its input (after pyvista's test_filter_side_effects): every registered stage is run and its
inputs' arrays are compared, byte for byte, before and after."""

import hashlib

import numpy as np
import pytest

from pipeline.registry import STAGES
from tests.conftest import dome, make_scan


def digest(obj):
    """Hash of every array and scalar reachable from a stage input (dataclasses, lists, dicts)."""
    h = hashlib.sha256()

    def walk(o):
        if isinstance(o, np.ndarray):
            h.update(str(o.dtype).encode() + str(o.shape).encode() + np.ascontiguousarray(o).tobytes())
        elif hasattr(o, "__dataclass_fields__"):
            for name in o.__dataclass_fields__:
                walk(getattr(o, name))
        elif isinstance(o, (list, tuple)):
            for v in o:
                walk(v)
        elif isinstance(o, dict):
            for k in sorted(o, key=str):
                walk(k)
                walk(o[k])
        elif not callable(o):
            h.update(repr(o).encode())

    walk(obj)
    return h.hexdigest()


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    from stages.load import write_points_ply

    scan_pts = make_scan(dome, [(0.8, 0.8, 0.2), (0.35, 0.4, 0.1)], n=100, spacing=0.016)
    rng = np.random.default_rng(1)
    path = write_points_ply(tmp_path_factory.mktemp("in") / "dome.ply", scan_pts.points,
                            colors=rng.uniform(0, 1, (scan_pts.n_points, 3)))
    return path


def test_every_stage_leaves_its_input_unchanged(chain, tmp_path):
    scan = STAGES["load"]().run(chain)
    before = digest(scan)
    field = STAGES["project"]().run(scan)
    assert digest(scan) == before
    f_before = digest(field)
    holes = STAGES["detect"]().run(scan, field)
    assert digest(scan) == before and digest(field) == f_before
    h_before = digest(holes)
    fills = [name for name, cls in STAGES.items() if cls.kind == "fill"]
    assert "fill.biharmonic" in fills
    patches = None
    for name in fills:
        out = [STAGES[name]().run(scan, field, h) for h in holes]
        assert digest(scan) == before and digest(field) == f_before and digest(holes) == h_before, name
        if name == "fill.biharmonic":
            patches = out
    p_before = digest(patches)
    stitched = STAGES["stitch"]().run(scan, field, holes, patches)
    assert digest(patches) == p_before and digest(scan) == before and digest(holes) == h_before
    s_before = digest(stitched)
    STAGES["export"]().run(scan, stitched, field, holes, patches, {"holes": []}, tmp_path, "dome")
    assert digest(stitched) == s_before and digest(scan) == before and digest(field) == f_before


def test_arrays_handed_to_stages_are_read_only(chain):
    scan = STAGES["load"]().run(chain)
    with pytest.raises(ValueError):
        scan.points[0, 0] = 1.0
    field = STAGES["project"]().run(scan)
    with pytest.raises(ValueError):
        field.height[0, 0] = 1.0
