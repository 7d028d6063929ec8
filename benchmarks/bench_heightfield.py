"""Load + project + detect on 1 M and 10 M synthetic points: points/s and peak memory.

Target (issue 2): 10 M points projected and labelled in under 3 s on the 2-core machine, peak memory under 3x the
input arrays; held on random and scanline clouds too (issue 14), which take the sampling rule of ``detect``.
Run: ``.venv/bin/python benchmarks/bench_heightfield.py [--sizes 1e6,1e7] [--sampling grid,random,scanlines]``.
"""

from __future__ import annotations

import argparse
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
    Poisson-random and two-swath scanline clouds of ``bench_detect.py`` (4 and 3 holes) over the same terrain."""
    if sampling == "grid":
        return synthetic(n)
    from bench_detect import random_cloud, scanline_cloud

    xy, _ = (random_cloud if sampling == "random" else scanline_cloud)(n)
    return np.c_[xy, terrain(xy)]


def measure(n, tmp, sampling="grid"):
    pts = cloud(n, sampling)
    path = write_points_ply(Path(tmp) / f"bench_{n}.ply", pts)
    del pts
    t0 = time.perf_counter()
    scan = Load().run(path)
    t_load = time.perf_counter() - t0
    input_bytes = scan.points.nbytes
    # timed without tracemalloc (its hooks slow the allocations down), the first call on this scan as in a CLI run;
    # the peak memory is traced on a second, identical run
    t0 = time.perf_counter()
    field = Project().run(scan)
    t_project = time.perf_counter() - t0
    t0 = time.perf_counter()
    holes = Detect().run(scan, field)
    t_detect = time.perf_counter() - t0
    del field, holes
    tracemalloc.start()
    field = Project().run(scan)
    holes = Detect().run(scan, field)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    n_pts = scan.n_points
    return {"sampling": sampling, "points": n_pts, "load_s": t_load, "project_s": t_project, "detect_s": t_detect,
            "project_detect_s": t_project + t_detect, "points_per_s": n_pts / (t_project + t_detect),
            "peak_mb": peak / 2**20, "input_mb": input_bytes / 2**20, "peak_over_input": peak / input_bytes,
            "holes": len(holes), "grid": field.shape}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1e6,1e7")
    ap.add_argument("--sampling", default="grid,random,scanlines", help="comma-separated: grid, random, scanlines")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for sampling in args.sampling.split(","):
            for n in (int(float(s)) for s in args.sizes.split(",")):
                rows.append(measure(n, tmp, sampling))
    print("| sampling | points | load s | project s | detect s | project+detect s | points/s | peak MB (x input) "
          "| holes |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['sampling']} | {r['points']:,} | {r['load_s']:.2f} | {r['project_s']:.2f} | {r['detect_s']:.2f} | "
              f"{r['project_detect_s']:.2f} | {r['points_per_s']:.3g} | {r['peak_mb']:.0f} "
              f"({r['peak_over_input']:.2f}x) | {r['holes']} |")


if __name__ == "__main__":
    main()
