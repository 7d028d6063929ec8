"""Load + project + detect on 1 M and 10 M synthetic points: points/s and peak memory.

Target (issue 2): 10 M points projected and labelled in under 3 s on the 2-core machine, peak memory under 3x the
input arrays; held on random and scanline clouds too (issue 14), which take the sampling rule of ``detect``.
Each run is a fresh process timing its first call on the loaded scan, as a CLI run does (``--runs`` of them, the
range and median given, with the CPU seconds: user + system, the system share being the kernel's page faults);
the peak memory is traced on one more run in this process.

Samplings: ``grid`` (a jittered grid, in row order), ``random`` (Poisson, in random order: the worst order for
every per-cell pass, as after a shuffle or a random merge) and ``random-sweep`` (the same points in the order a
sweeping scanner writes them: strips 32 mean spacings high, each along x), ``scanlines`` (two swaths, in line
order).
Run: ``.venv/bin/python benchmarks/bench_heightfield.py [--sizes 1e6,1e7] [--sampling grid,random,scanlines]
[--runs 3] [--turn 45]`` (``--turn``: every cloud turned in its plane, as a swath at an angle to the scan's axes).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from stages.detect import Detect  # noqa: E402
from stages.load import Load  # noqa: E402
from stages.project import Project  # noqa: E402
from stages.load import write_points_ply  # noqa: E402


def synthetic(n, *, holes=5, seed=0):
    """A jittered-grid terrain of about n points with disc holes."""
    side = int(np.sqrt(n))
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.arange(side, dtype=float), np.arange(side, dtype=float)), -1).reshape(-1, 2)
    g += rng.uniform(-0.3, 0.3, g.shape)
    keep = np.ones(len(g), dtype=bool)
    for cx, cy in rng.uniform(0.15, 0.85, (holes, 2)) * side:
        keep &= np.hypot(g[:, 0] - cx, g[:, 1] - cy) > 0.03 * side
    g = g[keep]
    z = 0.05 * side * np.sin(g[:, 0] / side * 6) * np.cos(g[:, 1] / side * 4)
    return np.c_[g, z]


def terrain(xy):
    """The synthetic terrain's heights over points ``xy`` (N, 2): two gentle waves across the footprint."""
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    w = np.maximum(hi - lo, 1e-9)
    side = float(np.sqrt(w[0] * w[1]))
    return 0.05 * side * np.sin((xy[:, 0] - lo[0]) / w[0] * 6) * np.cos((xy[:, 1] - lo[1]) / w[1] * 4)


def cloud(n, sampling):
    """About n points sampled as ``sampling``: a jittered grid with 5 disc holes (:func:`synthetic`), or the
    Poisson-random and two-swath scanline clouds of ``bench_detect.py`` (4 and 3 holes) over the same terrain;
    ``random-sweep``: the random cloud in strips 32 mean spacings high, each strip's points along x."""
    if sampling == "grid":
        return synthetic(n)
    from bench_detect import random_cloud, scanline_cloud

    xy, _ = (scanline_cloud if sampling == "scanlines" else random_cloud)(n)
    if sampling == "random-sweep":
        strip = np.floor((xy[:, 1] - xy[:, 1].min()) / 32.0).astype(np.int64)  # density 1: spacing 1
        xy = xy[np.lexsort((xy[:, 0], strip))]
    return np.c_[xy, terrain(xy)]


def first_call(path):
    """Load ``path``, then time one project + detect, wall and CPU seconds (this process's first call)."""
    t0 = time.perf_counter()
    scan = Load().run(path)
    t_load = time.perf_counter() - t0
    r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    field = Project().run(scan)
    t1 = time.perf_counter()
    holes = Detect().run(scan, field)
    t2, r1 = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF)
    return {"load_s": t_load, "project_s": t1 - t0, "detect_s": t2 - t1, "project_detect_s": t2 - t0,
            "user_s": r1.ru_utime - r0.ru_utime, "sys_s": r1.ru_stime - r0.ru_stime, "holes": len(holes),
            "points": scan.n_points, "input_mb": scan.points.nbytes / 2**20}


def turned(pts, degrees):
    """``pts`` turned by ``degrees`` about the z axis through their centre (a swath at an angle to the frame)."""
    if not degrees:
        return pts
    a = np.radians(degrees)
    c = pts[:, :2].mean(axis=0)
    xy = (pts[:, :2] - c) @ np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]]) + c
    return np.c_[xy, pts[:, 2]]


def measure(n, tmp, sampling="grid", runs=1, turn=0.0):
    path = write_points_ply(Path(tmp) / f"bench_{sampling}_{n}.ply", turned(cloud(n, sampling), turn))
    # each run in a fresh process: timed without tracemalloc (its hooks slow the allocations down)
    timed = [json.loads(subprocess.run([sys.executable, __file__, "--first-call", str(path)], check=True,
                                       capture_output=True, text=True).stdout) for _ in range(runs)]
    scan = Load().run(path)
    tracemalloc.start()
    field = Project().run(scan)
    Detect().run(scan, field)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    input_bytes = scan.points.nbytes
    return {"sampling": sampling, "points": scan.n_points, "runs": timed, "peak_mb": peak / 2**20,
            "peak_over_input": peak / input_bytes, "holes": sorted({t["holes"] for t in timed}), "grid": field.shape}


def _span(values, fmt="{:.2f}"):
    """``lo–hi (median m)`` of several runs, the value alone for one."""
    if len(values) == 1:
        return fmt.format(values[0])
    return f"{fmt.format(min(values))}–{fmt.format(max(values))} ({fmt.format(float(np.median(values)))})"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1e6,1e7")
    ap.add_argument("--sampling", default="grid,random,random-sweep,scanlines",
                    help="comma-separated: grid, random, random-sweep, scanlines")
    ap.add_argument("--runs", type=int, default=3, help="fresh processes timed per cloud (range and median)")
    ap.add_argument("--turn", type=float, default=0.0, help="turn every cloud by this many degrees in its plane")
    ap.add_argument("--first-call", metavar="PATH", help=argparse.SUPPRESS)  # one timed run, JSON to stdout
    args = ap.parse_args()
    if args.first_call:
        print(json.dumps(first_call(args.first_call)))
        return
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for sampling in args.sampling.split(","):
            for n in (int(float(s)) for s in args.sizes.split(",")):
                rows.append(measure(n, tmp, sampling, args.runs, args.turn))
    turn = f"; clouds turned by {args.turn:g} degrees" if args.turn else ""
    print(f"Each row: {args.runs} fresh processes, range (median){turn}.\n")
    print("| sampling | points | load s | project s | detect s | project+detect s | CPU s (user + sys) | sys s | "
          "points/s (median) | peak MB (x input) | holes |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        col = {k: [t[k] for t in r["runs"]] for k in r["runs"][0]}
        cpu = [u + y for u, y in zip(col["user_s"], col["sys_s"])]
        print(f"| {r['sampling']} | {r['points']:,} | {_span(col['load_s'])} | {_span(col['project_s'])} | "
              f"{_span(col['detect_s'])} | {_span(col['project_detect_s'])} | {_span(cpu)} | {_span(col['sys_s'])} | "
              f"{r['points'] / np.median(col['project_detect_s']):.3g} | {r['peak_mb']:.0f} "
              f"({r['peak_over_input']:.2f}x) | {', '.join(map(str, r['holes']))} |")


if __name__ == "__main__":
    main()
