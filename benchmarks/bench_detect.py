"""Hole detection on random and scanline clouds (issue 14): ``inspect`` against the cost of reading the file with
open3d and gridding it once with ``np.bincount``, the holes found against the true ones, and the kernel's own time.

Clouds (fixed seeds, from ``tests/stages/detect/clouds.py``): a Poisson-random cloud (density 1) with four holes of
radius 4-20 spacings, and two overlapping swaths of scanlines 5 times denser along than across with three holes.
Each is written as a binary PLY; ``inspect`` is ``pipeline.runner.inspect`` on the file with the default config
(load, project, detect), as ``scanmend inspect`` runs it.

Run:  .venv/bin/python benchmarks/bench_detect.py [--sizes 4e6,10e6] [--repeat 2]
Writes ``benchmarks/results/detect.md``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.runner import inspect, resolve_pipeline  # noqa: E402
from stages.detect.sampling import detect_sampling_holes  # noqa: E402
from stages.load import write_points_ply  # noqa: E402
from tests.stages.detect.clouds import Shape, poisson, scanlines  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "detect.md"


def random_cloud(n):
    L = np.sqrt(n)
    shapes = [Shape("disc", (L * 0.2, L * 0.2), (4.0,)), Shape("disc", (L * 0.5, L * 0.5), (10.0,)),
              Shape("disc", (L * 0.8, L * 0.3), (20.0,)), Shape("rect", (L * 0.3, L * 0.7), (30.0, 12.0), 0.2)]
    xy, _ = poisson(n, shapes, seed=11)
    return xy, shapes


def scanline_cloud(n):
    lines = max(20, int(np.sqrt(n / 2 / 5)))  # two swaths, points 1 apart along lines 5 apart
    length = n / (2 * lines)
    shapes = [Shape("disc", (length * 0.3, lines * 2.0), (8.0,)), Shape("disc", (length * 0.7, lines * 3.0), (15.0,)),
              Shape("rect", (length * 0.5, lines * 1.5), (40.0, 20.0))]
    xy, _ = scanlines(shapes, seed=3, length=length, lines=lines)
    return xy, shapes


def reference_seconds(path, spacing, repeat):
    """open3d's read of the file plus one bincount gridding at 3 x the spacing: best of ``repeat``."""
    import open3d as o3d

    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        p = np.asarray(o3d.io.read_point_cloud(str(path)).points)
        h = 3.0 * spacing
        ix = ((p[:, 0] - p[:, 0].min()) / h).astype(np.int64)
        iy = ((p[:, 1] - p[:, 1].min()) / h).astype(np.int64)
        nx = int(ix.max()) + 2
        np.bincount(iy * nx + ix, minlength=nx * (int(iy.max()) + 2))
        best = min(best, time.perf_counter() - t)
    return best


def matched(holes, origin, shapes):
    """Per true shape, the areas of the holes whose centroid lies in it; and the holes matching no shape."""
    got = {i: [] for i in range(len(shapes))}
    false = 0
    for h in holes:
        c = (h.centroid + origin)[None]
        hit = [i for i, s in enumerate(shapes) if s.contains(c)[0]]
        if hit:
            got[hit[0]].append(h.area)
        else:
            false += 1
    return got, false


def run_case(name, xy, shapes, repeat, tmp):
    z = 0.02 * xy[:, 0] + 3.0 * np.sin(xy[:, 1] / 60.0)
    path = Path(tmp) / f"{name}.ply"
    write_points_ply(path, np.c_[xy, z])
    pipe = resolve_pipeline(None)
    t_inspect, found = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        found = inspect(path, pipe)
        t_inspect = min(t_inspect, time.perf_counter() - t)
    ref = reference_seconds(path, found.field.spacing, repeat)
    local_xy = found.field.frame.to_local(found.scan.points)[:, :2]
    t_kernel = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        detect_sampling_holes(local_xy)
        t_kernel = min(t_kernel, time.perf_counter() - t)
    del local_xy
    tracemalloc.start()
    detect_sampling_holes(xy)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    got, false = matched(found.holes, found.field.frame.origin[:2], shapes)
    ratios = [round(a[0] / s.area, 2) if len(a) == 1 else f"{len(a)} holes" for s, a in zip(shapes, got.values())]
    d = found.detection
    os.remove(path)
    return (f"| {name} | {len(xy):,} | {ref:.2f} | {t_inspect:.2f} | {t_inspect / ref:.1f}x | {t_kernel:.2f} | "
            f"{peak / 2**20:.0f} | {d['gaps']} | {sum(1 for a in got.values() if len(a) == 1)}/{len(shapes)} | "
            f"{false} | {', '.join(map(str, ratios))} | {d.get('local_spacing_median', float('nan')):.3g} | "
            f"{d.get('threshold_median', float('nan')):.3g} |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="4e6", help="cloud sizes, comma-separated")
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    load = os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_detect_") as tmp:
        for n in (int(float(s)) for s in a.sizes.split(",")):
            for name, make in (("random", random_cloud), ("scanlines", scanline_cloud)):
                xy, shapes = make(n)
                rows.append(run_case(name, xy, shapes, a.repeat, tmp))
                print(rows[-1], flush=True)
    load_end = os.getloadavg()[0]
    lines = [
        "# Hole detection on random and scanline clouds",
        "",
        f"Generated by `benchmarks/bench_detect.py` (fixed seeds, best of {a.repeat}) on the shared 2-core machine "
        f"(load average {load:.1f} at the start, {load_end:.1f} at the end). Reference: open3d's `read_point_cloud` "
        "of the binary PLY plus one "
        "`np.bincount` gridding at 3 x the spacing; inspect: load, project and detect with the default config. "
        "The issue's target: inspect within 6x the reference on 4 M random points.",
        "",
        "## Inspect against the reference",
        "",
        "| cloud | points | reference s | inspect s | ratio | detection kernel s | kernel peak MiB | rule | "
        "true holes found | false holes | area / true | local spacing | threshold |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
    ]
    OUT.write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
