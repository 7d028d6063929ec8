"""stages.blocks: block-wise passes on threads give what a serial loop gives."""

import numpy as np
import pytest

from stages.blocks import column_bounds, for_blocks
from stages.types import Frame


def test_every_row_once_in_its_block():
    n, block = 10_003, 1000
    hits = np.zeros(n, dtype=np.int64)
    spans = []

    def fn(s, e):
        hits[s:e] += 1
        spans.append((s, e))

    for_blocks(n, block, fn, threads=2)
    assert (hits == 1).all()
    assert sorted(spans) == [(s, min(s + block, n)) for s in range(0, n, block)]


def test_threaded_rotation_is_the_serial_one_to_the_bit():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(5 * Frame._CHUNK + 17, 3)) * 1e3 + 4e6  # georeferenced offsets
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    rot[2] *= np.sign(np.linalg.det(rot))
    frame = Frame(rotation=rot, origin=p[0])
    local = frame.to_local(p)
    # each row alone, whatever block it falls in: a sample of rows transformed gives those rows of the whole
    # (Project transforms its random sample of the points instead of gathering it from the local coordinates)
    rows = np.sort(rng.choice(len(p), 1001, replace=False))
    assert np.array_equal(frame.to_local(p[rows]), local[rows])
    assert np.array_equal(frame.to_local(np.asfortranarray(p)), local)
    serial = np.concatenate([frame.to_local(p[s:s + 1000]) for s in range(0, len(p), 1000)])
    assert np.array_equal(local, serial)
    # the rigid motion itself, to rounding (coordinates ~4e6: an ulp is 5e-10)
    assert np.allclose(local, (p - frame.origin) @ rot.T, rtol=0, atol=1e-9)
    back = frame.to_scan(local)
    assert np.array_equal(back[rows], frame.to_scan(local[rows]))
    assert np.allclose(back, p, rtol=0, atol=4e-9)


def test_error_in_a_block_reaches_the_caller():
    def fn(s, e):
        if s == 3000:
            raise RuntimeError("block 3000 failed")

    with pytest.raises(RuntimeError, match="block 3000 failed"):
        for_blocks(10_000, 1000, fn, threads=2)


def test_invalid_block():
    with pytest.raises(ValueError, match=r"^for_blocks: block must be > 0, got 0$"):
        for_blocks(10, 0, lambda s, e: None)


def test_column_bounds_are_min_and_max():
    a = np.random.default_rng(4).normal(size=(50_001, 3))
    lo, hi = column_bounds(a, block=4096)
    assert np.array_equal(lo, a.min(axis=0)) and np.array_equal(hi, a.max(axis=0))
    a[40_000, 1] = np.nan
    lo, hi = column_bounds(a, block=4096)
    assert np.isnan(lo[1]) and np.isnan(hi[1]) and np.array_equal(lo[[0, 2]], a[:, [0, 2]].min(axis=0))


def test_results_come_back_in_block_order():
    assert for_blocks(10_000, 1000, lambda s, e: (s, e), threads=2) == [(s, s + 1000) for s in range(0, 10_000, 1000)]
    assert for_blocks(10, 4, lambda s, e: e - s) == [4, 4, 2]  # serial: as few blocks
