"""Batch throughput: 16 synthetic scans of ~200k points, repaired with 1 and 2 workers, on two paths.

* ``pool``: the plain local-process path, a ``concurrent.futures.ProcessPoolExecutor`` (spawned processes, like
  dask's nanny) calling ``pipeline.repair`` per scan -- the baseline a batch layer should not fall behind;
* ``dask``: ``pipeline.batch.run_batch`` (what ``scanmend batch --workers N`` runs): a dask LocalCluster of N
  single-threaded worker processes, input hashing, manifest, index.html.

Every timing includes the start of the worker processes and their imports (each worker renders its first preview
cold).  The four runs go twice: as the batch runs by default, and with the preview's renderer (Mesa's llvmpipe) held
to one thread in every process (``LP_NUM_THREADS=1``), the honest one-core baseline.  Beside them: the per-scan task
seconds of the pool runs, the machine's own 1 -> 2 process scaling on pure CPU work, and the fixed costs of a Dask
batch (importing ``distributed``, starting and closing the LocalCluster).  It writes every section of
``results/batch.md``, the reading of the figures included.
Usage: ``python benchmarks/bench_batch.py [--scans 16] [--points 200000] [--variants default,one-thread]
[--out benchmarks/results/batch.md]``.  The machine's load average is recorded before and after each run: on a
shared machine, read the figures with it.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import shutil
import subprocess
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
    res = repair(src, config, outdir=outdir)
    total = time.perf_counter() - t
    return total, res.report["timings"].get("export", float("nan"))  # export: mesh, points, preview, report


def run_pool(scans, outdir: Path, workers: int, config: Path):
    """Wall seconds, and per scan (task seconds, of which export) as the workers measured them."""
    t = time.perf_counter()
    # same thread limits as dask's nanny gives its workers (one thread per process)
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        tasks = list(pool.map(_one, [(str(s), str(outdir), str(config)) for s in scans]))
    return time.perf_counter() - t, tasks


def run_dask(folder: Path, outdir: Path, workers: int, config: Path):
    from pipeline.batch import run_batch

    t = time.perf_counter()
    res = run_batch(folder, outdir, config=config, workers=workers, overwrite=True, live=False,
                    echo=lambda *a, **k: None)
    assert res.counts["repaired"] == len(res.jobs), res.counts
    return time.perf_counter() - t, None


def load() -> float:
    return os.getloadavg()[0]


def _spin(n):
    t = time.perf_counter()
    x = 0
    for i in range(n):
        x += i * i % 7
    return time.perf_counter() - t


def cpu_scaling(n=6_000_000, repeat=2):
    """Throughput of two processes of pure-Python arithmetic against one (2 = perfect scaling), per repeat."""
    out = []
    with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as pool:
        pool.submit(_spin, 1000).result()
        list(pool.map(_spin, [1000, 1000]))
        for _ in range(repeat):
            one = pool.submit(_spin, n).result()
            t = time.perf_counter()
            list(pool.map(_spin, [n, n]))
            out.append(2 * one / (time.perf_counter() - t))
    return out


DASK_OVERHEAD = """
import json, sys, time
t0 = time.perf_counter()
import distributed  # noqa: F401
t1 = time.perf_counter()
from pipeline.batch.cluster import dask_client
cm = dask_client(None, int(sys.argv[1]))
client = cm.__enter__()
t2 = time.perf_counter()
cm.__exit__(None, None, None)
t3 = time.perf_counter()
print(json.dumps({"import": t1 - t0, "start": t2 - t1, "close": t3 - t2}))
"""


def dask_overhead(workers=2, repeat=2):
    """The fixed costs of a Dask batch, each in a fresh process: import distributed, start the LocalCluster of
    ``workers`` (with its client, as ``pipeline.batch`` does), close it."""
    import json

    out = []
    for _ in range(repeat):
        proc = subprocess.run([sys.executable, "-c", DASK_OVERHEAD, str(workers)], capture_output=True, text=True,
                              cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)})
        if proc.returncode == 0:
            out.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        else:
            print(f"dask overhead run failed: {proc.stderr[-500:]}", flush=True)
    return out


# measured once and not re-run by this script: kept as dated notes (machine state given)
HISTORICAL = [
    "- Before the start-up cuts of 2026-12-15 (commit e7fd943: a binary PLY read with numpy instead of importing "
    "open3d, 0.5 s per worker process; `scipy.signal`, 0.3 s, imported only by `fill.auto`), the Dask batch with 2 "
    "workers took 15.1 s, +21 % against the pool; right after them 11.9 s, +13.9 % (2026-12-15 12:42, quiet "
    "machine: load 0.5 at the start).",
    "- Keeping one more task queued per worker (so a worker never waits for the client's round trip) changed "
    "nothing measurable (13.3 vs 13.25 s, 2026-12-15, quiet machine), so the batch submits only as many tasks as "
    "there are worker threads, which keeps the display of running scans true.",
]

VARIANTS = {"default": None, "one-thread": "1"}  # name -> LP_NUM_THREADS for every process (None: as by default)
TARGET_SPEEDUP, TARGET_DASK = 1.7, 15.0


def run_variant(name, scans, src, tmp, config, repeat):
    lp = VARIANTS[name]
    old = os.environ.get("LP_NUM_THREADS")
    if lp is not None:
        os.environ["LP_NUM_THREADS"] = lp  # inherited by the pool's and the LocalCluster's spawned processes
    rows, tasks = [], {}
    try:
        for rep in range(repeat):  # interleaved, so a change of the machine's load hits every path
            for path, workers in (("pool", 1), ("dask", 1), ("pool", 2), ("dask", 2)):
                out = tmp / f"out_{path}{workers}"
                before = os.getloadavg()
                if path == "pool":
                    secs, per = run_pool(scans, out, workers, config)
                    tasks.setdefault(workers, []).extend(per)
                else:
                    secs, _ = run_dask(src, out, workers, config)
                after = os.getloadavg()
                rows.append((path, workers, secs, before[0], after[0]))
                print(f"[{name} {rep + 1}/{repeat}] {path} x{workers}: {secs:.1f} s, "
                      f"{60 * len(scans) / secs:.1f} scans/min (load {before[0]:.2f} -> {after[0]:.2f})", flush=True)
                shutil.rmtree(out, ignore_errors=True)
    finally:
        if lp is not None:
            if old is None:
                os.environ.pop("LP_NUM_THREADS", None)
            else:
                os.environ["LP_NUM_THREADS"] = old
    best = {}
    for p, w, secs, _, _ in rows:  # best of the repeats: the run least disturbed by other work
        best[p, w] = min(secs, best.get((p, w), secs))
    return {"rows": rows, "best": best, "tasks": tasks,
            "speedup": {p: best[p, 1] / best[p, 2] for p in ("pool", "dask")},
            "dask_gap": {w: 100 * (best["dask", w] / best["pool", w] - 1) for w in (1, 2)}}


def _met(ok):
    return "**met**" if ok else "**not met**"


def _span(vals, unit=""):
    lo, hi = min(vals), max(vals)
    return f"{lo:.2f}{unit}" if f"{lo:.2f}" == f"{hi:.2f}" else f"{lo:.2f}–{hi:.2f}{unit}"


def table(res, n_scans):
    lines = ["| path | workers | wall s | scans/min | load avg before -> after |", "|---|---|---|---|---|"]
    for p, w, secs, b, a in res["rows"]:
        lines.append(f"| {p} | {w} | {secs:.1f} | {60 * n_scans / secs:.1f} | {b:.2f} -> {a:.2f} |")
    return lines + [
        "",
        f"- speed-up 1 -> 2 workers: pool {res['speedup']['pool']:.2f}x, dask {res['speedup']['dask']:.2f}x "
        f"(target >= {TARGET_SPEEDUP}x)",
        f"- dask vs pool, 2 workers: {res['dask_gap'][2]:+.1f} % wall time; 1 worker: {res['dask_gap'][1]:+.1f} % "
        f"(target within {TARGET_DASK:g} %)",
    ]


def reading(results, scaling, overhead, when, load0):
    d = results.get("default")
    o = results.get("one-thread")
    lines = [f"## Reading these figures ({when}, load average {load0:.2f} at the start)", ""]
    loads = [x for res in results.values() for r in res["rows"] for x in r[3:5]]
    text = f"- Load average during the runs: {min(loads):.2f}–{max(loads):.2f} on {os.cpu_count()} cores."
    if max(loads) > 1.0:
        text += (" Other jobs were running: the 2-worker runs compete with them for the cores, so the 2-worker "
                 "figures and the speed-ups measure that contention more than the batch's scaling; re-run on a "
                 "quiet machine (`--wait-load`) before reading the targets off them.")
    lines.append(text)
    sp = []
    for name, res in results.items():
        s = res["speedup"]
        sp.append(f"{'as the batch runs by default' if name == 'default' else 'with the renderer on one thread'}: "
                  f"{s['pool']:.2f}× (pool) and {s['dask']:.2f}× (Dask), "
                  f"{_met(min(s.values()) >= TARGET_SPEEDUP)}")
    text = f"- **2 workers against 1, target ≥ {TARGET_SPEEDUP}×** — " + "; ".join(sp) + "."
    if d and d["tasks"].get(1) and d["tasks"].get(2):
        t1 = [t for t, _ in d["tasks"][1]]
        t2 = [t for t, _ in d["tasks"][2]]
        e1 = [e for _, e in d["tasks"][1]]
        text += (f" The preview is rendered by Mesa's llvmpipe, which starts a thread per core: with one worker, "
                 f"each scan's render can borrow the idle second core, with two there is none to borrow. Per scan "
                 f"(pool, as the workers timed their tasks, mean over the runs): a lone worker {np.mean(t1):.2f} s "
                 f"(of which export with the mesh, points, report and preview {np.mean(e1):.2f} s), each of two "
                 f"workers {np.mean(t2):.2f} s.")
    if o and o["tasks"].get(1) and o["tasks"].get(2):
        text += (f" With the renderer on one thread: {np.mean([t for t, _ in o['tasks'][1]]):.2f} s and "
                 f"{np.mean([t for t, _ in o['tasks'][2]]):.2f} s.")
    if scaling:
        text += (f" The machine itself scales {_span(scaling, '×')} on pure CPU work in two processes (pure-Python "
                 "arithmetic, two processes against one, this run).")
    if d and o:
        pool2 = [r[2] for res in (d, o) for r in res["rows"] if r[1] == 2 and r[0] == "pool"]
        dask2 = [r[2] for res in (d, o) for r in res["rows"] if r[1] == 2 and r[0] == "dask"]
        text += (f" The 2-worker wall times of both tables: {min(pool2):.1f}–{max(pool2):.1f} s (pool), "
                 f"{min(dask2):.1f}–{max(dask2):.1f} s (Dask); 1 worker, pool: {d['best']['pool', 1]:.1f} s by "
                 f"default against {o['best']['pool', 1]:.1f} s on one renderer thread (best runs). The default "
                 "keeps llvmpipe's threads" + (", which help `scanmend repair` and 1-worker batches."
                                               if d["best"]["pool", 1] < o["best"]["pool", 1] else "."))
    lines += [text]
    gaps = []
    for name, res in results.items():
        g = res["dask_gap"]
        gaps.append(f"{'by default' if name == 'default' else 'renderer on one thread'}: {g[2]:+.1f} % with 2 "
                    f"workers, {g[1]:+.1f} % with 1")
    worst = max(max(res["dask_gap"].values()) for res in results.values())
    text = (f"- **Dask within {TARGET_DASK:g} % of the process pool: {_met(worst <= TARGET_DASK).strip('*')}** — "
            + "; ".join(gaps) + ".")
    if overhead:
        text += (f" What a Dask batch pays once, measured in fresh processes ({len(overhead)} runs): importing "
                 f"`distributed` {_span([r['import'] for r in overhead], ' s')}, starting the LocalCluster of 2 "
                 f"workers with its client {_span([r['start'] for r in overhead], ' s')}, closing it "
                 f"{_span([r['close'] for r in overhead], ' s')}; besides these the input hashing, the manifest "
                 "fsyncs and index.html (not timed apart).")
    lines += [text, "- Re-run: `.venv/bin/python benchmarks/bench_batch.py --wait-load 0.6 --max-wait 1800` (both "
              "tables, this reading and the notes below).", "",
              "## Historical notes (measured once, not re-run by this script)", ""] + HISTORICAL
    return lines


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scans", type=int, default=16)
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "batch.md")
    ap.add_argument("--wait-load", type=float, default=0.0,
                    help="wait for the 1-minute load average to drop below this first (see --max-wait)")
    ap.add_argument("--repeat", type=int, default=2, help="interleaved repeats of the four runs")
    ap.add_argument("--max-wait", type=float, default=600, help="seconds to wait for --wait-load at most")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated: " + ", ".join(VARIANTS))
    args = ap.parse_args()
    variants = [v for v in args.variants.split(",") if v]
    if not variants or any(v not in VARIANTS for v in variants):
        sys.exit(f"--variants: choose from {', '.join(VARIANTS)}")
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
        when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        load0 = load()
        results = {v: run_variant(v, scans, src, tmp, config, args.repeat) for v in variants}
        scaling = cpu_scaling()
        overhead = dask_overhead()
        print(f"CPU scaling {scaling}, dask overhead {overhead}", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    lines = [
        "# Batch throughput (`benchmarks/bench_batch.py`)",
        "",
        f"{len(scans)} synthetic scans of {min(n_pts)}-{max(n_pts)} points (jittered grid, 3-5 disc holes each, "
        "binary PLY), configs/default.toml with fill.biharmonic for fill.auto (PLY mesh, preview). Wall time includes "
        f"starting the worker processes and their imports. {args.repeat} interleaved repeats; the summary uses the "
        f"best of each. Run on {when}.",
        f"Machine: {os.cpu_count()} cores, Python {platform.python_version()}, {platform.platform()}.",
        "",
    ]
    for v in variants:
        if v == "one-thread":
            lines += ["## The same with the preview's renderer on one thread (`LP_NUM_THREADS=1` for every process)",
                      ""]
        elif v != "default":
            lines += [f"## Variant {v}", ""]
        lines += table(results[v], len(scans)) + [""]
    lines += [
        "`pool` is a `ProcessPoolExecutor` (spawned processes, one thread each) calling `pipeline.repair`; `dask` is "
        "`pipeline.batch.run_batch` (`scanmend batch --workers N`: LocalCluster, input sha256, manifest, "
        "index.html).",
        "",
    ]
    lines += reading(results, scaling, overhead, when, load0)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
