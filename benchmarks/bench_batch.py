"""Batch throughput: 16 synthetic scans of ~200k points, repaired with 1 and 2 workers, on two paths.

* ``pool``: the plain local-process path, a ``concurrent.futures.ProcessPoolExecutor`` (spawned processes, like
  dask's nanny) calling ``pipeline.repair`` per scan -- the baseline a batch layer should not fall behind;
* ``dask``: ``pipeline.batch.run_batch`` (what ``scanmend batch --workers N`` runs): a dask LocalCluster of N
  single-threaded worker processes, input hashing, manifest, index.html.

Every timing includes the start of the worker processes and their imports (each worker renders its first preview
cold). Usage: ``python benchmarks/bench_batch.py [--scans 16] [--points 200000] [--out benchmarks/results/batch.md]``.
The machine's load average is recorded before and after each run: on a shared machine, read the figures with it.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def make_scans(folder: Path, count: int, points: int) -> list[Path]:
    """Jittered-grid height fields (tests/conftest.py style) with 3-5 disc holes each, as binary PLY."""
    from stages.load import write_points_ply
    from tests.conftest import jittered_grid

    n = int(round(np.sqrt(points)))
    spacing = 1.0 / n
    paths = []
    for k in range(count):
        rng = np.random.default_rng(100 + k)
        xy = jittered_grid(n, spacing, seed=k)
        keep = np.ones(len(xy), dtype=bool)
        slots = np.array([(x, y) for x in (0.25, 0.5, 0.75) for y in (0.25, 0.5, 0.75)])
        for c in slots[rng.choice(len(slots), rng.integers(3, 6), replace=False)]:  # disjoint discs
            c, r = c + rng.uniform(-0.05, 0.05, 2), rng.uniform(0.02, 0.05)
            keep &= np.hypot(*(xy - c).T) > r
        xy = xy[keep]
        a, b = rng.uniform(1, 3, 2)
        z = 0.1 * np.sin(a * np.pi * xy[:, 0]) * np.cos(b * np.pi * xy[:, 1]) + 0.05 * xy[:, 0]
        paths.append(write_points_ply(folder / f"scan{k:02d}.ply", np.c_[xy, z]))
    return paths


# the pipeline's throughput with the quick fill (the default config's fill.auto cross-validates each hole);
# the other stages as in configs/default.toml (preview on)
CONFIG = REPO / "configs" / "default.toml"


def batch_config(folder: Path) -> Path:
    """configs/default.toml with fill.biharmonic in place of fill.auto, written into ``folder``."""
    text = CONFIG.read_text()
    a = text.index('type = "fill.auto"')
    b = text.index("[[stage]]", a)
    path = folder / "bench_batch.toml"
    path.write_text(text[:a] + 'type = "fill.biharmonic"\n\n' + text[b:])
    return path


def _one(args):
    src, outdir, config = args
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    from pipeline.runner import repair

    t = time.perf_counter()
    repair(src, config, outdir=outdir)
    return time.perf_counter() - t


def run_pool(scans, outdir: Path, workers: int, config: Path) -> float:
    t = time.perf_counter()
    # same thread limits as dask's nanny gives its workers (one thread per process)
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        list(pool.map(_one, [(str(s), str(outdir), str(config)) for s in scans]))
    return time.perf_counter() - t


def run_dask(folder: Path, outdir: Path, workers: int, config: Path) -> float:
    from pipeline.batch import run_batch

    t = time.perf_counter()
    res = run_batch(folder, outdir, config=config, workers=workers, overwrite=True, live=False,
                    echo=lambda *a, **k: None)
    assert res.counts["repaired"] == len(res.jobs), res.counts
    return time.perf_counter() - t


def load() -> float:
    return os.getloadavg()[0]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scans", type=int, default=16)
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "batch.md")
    ap.add_argument("--wait-load", type=float, default=0.0,
                    help="wait for the 1-minute load average to drop below this first (see --max-wait)")
    ap.add_argument("--repeat", type=int, default=2, help="interleaved repeats of the four runs")
    ap.add_argument("--max-wait", type=float, default=600, help="seconds to wait for --wait-load at most")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    try:
        src = tmp / "in"
        src.mkdir()
        config = batch_config(tmp)
        t = time.perf_counter()
        scans = make_scans(src, args.scans, args.points)
        n_pts = [int(open(s, "rb").read(400).split(b"element vertex ")[1].split()[0]) for s in scans]
        print(f"{len(scans)} scans, {min(n_pts)}-{max(n_pts)} points, written in {time.perf_counter() - t:.1f} s",
              flush=True)
        if args.wait_load:
            deadline = time.time() + args.max_wait
            while load() > args.wait_load and time.time() < deadline:
                time.sleep(10)
        rows = []
        for rep in range(args.repeat):  # interleaved, so a change of the machine's load hits every path
            for path, workers in (("pool", 1), ("dask", 1), ("pool", 2), ("dask", 2)):
                out = tmp / f"out_{path}{workers}"
                before = os.getloadavg()
                secs = (run_pool if path == "pool" else lambda s, o, w, c: run_dask(src, o, w, c))(scans, out,
                                                                                                     workers, config)
                after = os.getloadavg()
                rows.append((path, workers, secs, before[0], after[0]))
                print(f"[{rep + 1}/{args.repeat}] {path} x{workers}: {secs:.1f} s, {60 * len(scans) / secs:.1f} "
                      f"scans/min (load {before[0]:.2f} -> {after[0]:.2f})", flush=True)
                shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    t = {}
    for p, w, secs, _, _ in rows:  # best of the repeats: the run least disturbed by other work
        t[p, w] = min(secs, t.get((p, w), secs))
    lines = [
        "# Batch throughput (`benchmarks/bench_batch.py`)",
        "",
        f"{len(scans)} synthetic scans of {min(n_pts)}-{max(n_pts)} points (jittered grid, 3-5 disc holes each, "
        "binary PLY), configs/default.toml with fill.biharmonic for fill.auto (PLY mesh, preview). Wall time includes starting the "
        f"worker processes and their imports. {args.repeat} interleaved repeats; the summary uses the best of each.",
        f"Machine: {os.cpu_count()} cores, Python {platform.python_version()}, {platform.platform()}.",
        "",
        "| path | workers | wall s | scans/min | load avg before -> after |",
        "|---|---|---|---|---|",
    ]
    for p, w, secs, b, a in rows:
        lines.append(f"| {p} | {w} | {secs:.1f} | {60 * len(scans) / secs:.1f} | {b:.2f} -> {a:.2f} |")
    lines += [
        "",
        f"- speed-up 1 -> 2 workers: pool {t['pool', 1] / t['pool', 2]:.2f}x, "
        f"dask {t['dask', 1] / t['dask', 2]:.2f}x (target >= 1.7x)",
        f"- dask vs pool, 2 workers: {100 * (t['dask', 2] / t['pool', 2] - 1):+.1f} % wall time; 1 worker: "
        f"{100 * (t['dask', 1] / t['pool', 1] - 1):+.1f} % (target within 15 %)",
        "",
        "`pool` is a `ProcessPoolExecutor` (spawned processes, one thread each) calling `pipeline.repair`; `dask` is "
        "`pipeline.batch.run_batch` (`scanmend batch --workers N`: LocalCluster, input sha256, manifest, "
        "index.html).",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
