"""pipeline/fill_pool.py: a scan's holes filled on several processes give the patches serial filling gives."""

import os
import pickle

import numpy as np
import pytest

from pipeline.config import ConfigError, build_pipeline
from pipeline.fill_pool import fill_holes, resolve_workers, serial_in_this_context
from pipeline.registry import STAGES
from pipeline.runner import inspect, resolve_pipeline
from stages.base import StageError
from stages.fill.biharmonic import FillBiharmonic
from tests.conftest import dome, make_scan

HOLES = [(0.8, 0.8, 0.1), (0.35, 0.4, 0.06), (1.2, 0.35, 0.05), (0.4, 1.2, 0.04)]


@pytest.fixture(scope="module")
def found():
    scan = make_scan(dome, HOLES, n=160, noise=0.001)
    return inspect(scan, resolve_pipeline(None, settings={"project.frame": "z"}))


def _same(a, b, xy):
    assert a.hole_id == b.hole_id and a.method == b.method and a.status == b.status and a.reason == b.reason
    assert a.params == b.params and a.target == b.target and a.achieved == b.achieved
    assert np.array_equal(a.mask, b.mask) and np.array_equal(a.heights, b.heights)
    assert np.array_equal(a.surface(xy), b.surface(xy))  # the surface came back through the pickle intact
    assert np.array_equal(a.surface.gradient(xy), b.surface.gradient(xy))


@pytest.mark.parametrize("name", ["fill.biharmonic", "fill.rbf_tension", "fill.powell_sabin"])
def test_parallel_patches_equal_serial(found, name):
    holes = [h for h in found.holes if h.skip_reason is None]
    assert len(holes) == len(HOLES)
    fill = STAGES[name]()
    jobs = [(found.scan, found.field, h) for h in holes]
    serial = fill_holes(fill, jobs, workers=1)
    parallel = fill_holes(fill, jobs, workers=2)
    assert [p.hole_id for p in parallel] == [h.id for h in holes]  # the jobs' order, whatever order they ran in
    for h, a, b in zip(holes, serial, parallel):
        assert a.status == "filled"
        rows, cols = h.window
        iy, ix = np.nonzero(h.mask)
        _same(a, b, found.field.cell_centers(iy + rows.start, ix + cols.start))


def test_jobs_with_their_own_scans_and_fields(found):
    """Each job carries its scan and height field (object scans: a frame per hole): none is assumed shared."""
    other = inspect(make_scan(lambda x, y: 0.2 * x - 0.1 * y, [(0.5, 0.5, 0.08)], n=100, noise=0.001),
                    resolve_pipeline(None, settings={"project.frame": "z"}))
    h1 = max(found.holes, key=lambda h: h.cells)
    (h2,) = other.holes
    jobs = [(found.scan, found.field, h1), (other.scan, other.field, h2), (found.scan, found.field, h1)]
    fill = FillBiharmonic()
    got = fill_holes(fill, jobs, workers=3)
    for (scan, field, hole), p in zip(jobs, got):
        assert np.array_equal(p.heights, fill.run(scan, field, hole).heights)


def test_progress_lines(found):
    lines = []
    holes = [h for h in found.holes if h.skip_reason is None]
    fill_holes(FillBiharmonic(), [(found.scan, found.field, h) for h in holes], workers=2, progress=lines.append)
    assert lines == ["filling hole 1/4 with fill.biharmonic", "filling hole 4/4 with fill.biharmonic"]


class CrashInChild(FillBiharmonic):
    """Not registered: a fill whose worker process dies (as one killed for memory would) on one hole."""

    name = "fill.biharmonic"

    def __init__(self, parent, victim, **values):
        super().__init__(**values)
        self.parent, self.victim = parent, victim

    def fill(self, scan, field, hole):
        if os.getpid() != self.parent and hole.id == self.victim:
            os._exit(3)
        return super().fill(scan, field, hole)


def test_a_dead_worker_leaves_its_holes_to_the_parent(found):
    holes = [h for h in found.holes if h.skip_reason is None]
    jobs = [(found.scan, found.field, h) for h in holes]
    got = fill_holes(CrashInChild(os.getpid(), holes[1].id), jobs, workers=2)
    want = fill_holes(FillBiharmonic(), jobs, workers=1)
    assert [p.hole_id for p in got] == [p.hole_id for p in want]
    for a, b in zip(got, want):
        assert np.array_equal(a.heights, b.heights) and a.status == b.status == "filled"


def test_resolve_workers():
    cores = len(os.sched_getaffinity(0))
    assert resolve_workers("auto", 100) == min(cores, 100)
    assert resolve_workers("auto", 1) == 1 and resolve_workers(4, 1) == 1  # one hole: no pool
    assert resolve_workers(3, 2) == 2 and resolve_workers(1, 50) == 1
    with serial_in_this_context():  # inside a batch worker
        assert resolve_workers("auto", 100) == 1
        assert resolve_workers(2, 100) == 2  # asked for: honoured (unless the process may not fork)
    assert resolve_workers("auto", 100) == min(cores, 100)


def test_patch_surfaces_pickle(found):
    big = max(found.holes, key=lambda h: h.cells)
    rows, cols = big.window
    iy, ix = np.nonzero(big.mask)
    xy = found.field.cell_centers(iy + rows.start, ix + cols.start)
    for name in ("fill.biharmonic", "fill.rbf_tension", "fill.powell_sabin", "fill.auto"):
        p = STAGES[name]().run(found.scan, found.field, big)
        q = pickle.loads(pickle.dumps(p))
        _same(p, q, xy)


@pytest.mark.parametrize("value, message", [
    (0, "fill.biharmonic: option 'workers' must be >= 1, got 0 (or \"auto\")"),
    ("two", "fill.biharmonic: option 'workers' must be an integer, got 'two' (or \"auto\")"),
    (1.5, "fill.biharmonic: option 'workers' must be an integer, got 1.5 (or \"auto\")"),
])
def test_workers_option_is_validated(value, message):
    with pytest.raises(StageError) as err:
        FillBiharmonic(workers=value)
    assert str(err.value) == message
    with pytest.raises(ConfigError) as err:  # from a config, before any scan is read
        build_pipeline([{"type": "fill.biharmonic", "workers": value}], source="c.toml")
    assert str(err.value) == f"c.toml: [[stage]] #1: {message}"


def test_every_fill_stage_declares_workers():
    for name, cls in STAGES.items():
        if cls.kind == "fill":
            (opt,) = [o for o in cls.options if o.name == "workers"]
            assert opt.default == "auto" and opt.help
    assert STAGES["fill.auto"](workers=2)["workers"] == 2


def test_repair_with_workers_matches_serial(found):
    """The whole repair (stitched points, faces, per-hole report) is the same with 1 and 2 fill workers; the
    patches' parameters do not carry the option (the report's config does)."""
    import pipeline

    runs = [pipeline.repair(found.scan, method="fill.biharmonic", settings={"project.frame": "z",
                                                                           "fill.workers": w}) for w in (1, 2)]
    a, b = runs
    assert np.array_equal(a.scan.points, b.scan.points) and np.array_equal(a.scan.faces, b.scan.faces)
    assert [{k: v for k, v in h.items() if k != "seconds"} for h in a.report["holes"]] == \
           [{k: v for k, v in h.items() if k != "seconds"} for h in b.report["holes"]]
    assert all("workers" not in h["params"] for h in a.report["holes"])
    assert a.report["config"][3]["workers"] == 1 and b.report["config"][3]["workers"] == 2


def _workers_in_child(conn):
    conn.send((resolve_workers(2, 10), resolve_workers("auto", 10)))


def test_a_daemonic_process_fills_serially():
    """A Dask worker (``scanmend batch``) is a daemonic process, which may not fork children: 1 there."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_workers_in_child, args=(send,), daemon=True)
    child.start()
    got = recv.recv()
    child.join()
    assert got == (1, 1)


SLOW_FILL = """
import os, sys, time
sys.path.insert(0, {repo!r})
from pipeline.fill_pool import fill_holes
from pipeline.runner import inspect, resolve_pipeline
from stages.fill.biharmonic import FillBiharmonic
from tests.conftest import dome, make_scan


class Slow(FillBiharmonic):
    def fill(self, scan, field, hole):
        open(os.path.join({out!r}, str(os.getpid())), "w").close()
        time.sleep(600)


found = inspect(make_scan(dome, [(0.8, 0.8, 0.1), (0.35, 0.4, 0.06)], n=120),
                resolve_pipeline(None, settings={{"project.frame": "z"}}))
fill_holes(Slow(), [(found.scan, found.field, h) for h in found.holes], workers=2)
"""


def _alive(pid):
    try:
        with open(f"/proc/{pid}/status") as fh:
            return "\\nState:\\tZ" not in fh.read()  # a zombie has ended
    except FileNotFoundError:
        return False


def test_workers_end_when_the_repair_is_killed(tmp_path):
    """A repair killed mid-fill (SIGKILL: no clean-up runs) leaves no worker process behind."""
    import signal
    import subprocess
    import sys
    import time

    from tests.conftest import REPO

    out = tmp_path / "pids"
    out.mkdir()
    script = tmp_path / "slow.py"
    script.write_text(SLOW_FILL.format(repo=str(REPO), out=str(out)))
    proc = subprocess.Popen([sys.executable, str(script)], cwd=REPO)
    try:
        for _ in range(1200):  # both workers filling (their fills never end)
            if len(list(out.iterdir())) == 2 or proc.poll() is not None:
                break
            time.sleep(0.1)
        workers = [int(p.name) for p in out.iterdir()]
        assert len(workers) == 2 and proc.poll() is None
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    for _ in range(300):  # the kernel ends them with their parent; wait for it rather than time it
        if not any(_alive(pid) for pid in workers):
            break
        time.sleep(0.1)
    assert not any(_alive(pid) for pid in workers)
