"""Holes in point clouds without faces (issue 13, item 2): :func:`stages.detect.boundary.cloud_hole_rims` on object
clouds with holes cut by balls at known places, its false-hole rate on hole-free Poisson spheres against the
nominal ``false_rate``, and its time at 100 k and 1 M points.

Clouds (fixed seeds, from ``tests/stages/detect/clouds.py``; spacing 1 = one point per unit area, noise 0.1 spacing
along the normal): Poisson and jittered spheres, a Poisson torus, an open curved jittered sheet (a range scan), the
two faces of a thin slab 2 spacings thick (jittered and Poisson), a Poisson sphere 4x denser in the north, a Poisson
cube (sharp edges), and the vertices of pymeshlab's watertight bunny (a real scan's reconstruction; its unit below
is its median nearest-neighbour distance, 0.00534). A true hole is found when a reported hole's centre lies within
max(0.5 R, 2 units) of the ball's centre (R its radius on that face); a false hole is a reported hole (not border)
that matches no ball. Dropped folds: groups that are not a surface at the neighbourhood's scale (``info["folds"]``).

Run:  .venv/bin/python benchmarks/bench_boundary.py [--false-n 1e6] [--false-seeds 2] [--sizes 1e5,1e6]
Writes ``benchmarks/results/boundary.md``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from stages.detect.boundary import cloud_hole_rims  # noqa: E402
from tests.stages.detect import clouds as synth  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "boundary.md"


def slab_expected(holes, thickness=2.0):
    out = []
    for x, y, z, R in holes:
        for face in (0.0, thickness):
            r2 = R * R - (face - z) ** 2
            if r2 >= 4.0:
                out.append((np.array([x, y, face]), float(np.sqrt(r2))))
    return out


def cases():
    yield "Poisson sphere", "radius 3, 4.5, 7, 10", synth.sphere_cloud(
        100_000, [((1, 0, 0), 3.0), ((0, 1, 0), 4.5), ((0, 0, 1), 7.0), ((-1, -1, 0), 10.0)], seed=1)
    yield "jittered sphere", "radius 2, 3, 5, 8", synth.sphere_cloud(
        100_000, [((1, 0, 0), 2.0), ((0, 1, 0), 3.0), ((0, 0, 1), 5.0), ((-1, -1, 0), 8.0)], seed=2,
        sampling="jittered")
    yield "Poisson torus", "radius 3.5, 4, 3.5, 6", synth.torus_cloud(
        100_000, [(0.0, 0.0, 3.5), (1.5, np.pi / 2, 4.0), (3.0, np.pi, 3.5), (4.5, 0.5, 6.0)], seed=4)
    yield "curved open sheet (jittered)", "radius 2, 4, 8", synth.curved_sheet_cloud(
        300, 200, [(100, 100, 2.0), (200, 60, 4.0), (220, 150, 8.0)], seed=5)
    h = [(60, 60, 1.0, 4.0), (140, 140, 0.0, 3.0), (60, 140, 2.0, 2.0), (140, 60, 1.0, 10.0)]
    pts, _ = synth.slab_cloud(200, 200, h, seed=6, thickness=2.0, sampling="jittered")
    yield "thin slab, 2 faces (jittered)", "7 cuts of radius 2-10 on the faces", (pts, slab_expected(h))
    h = [(60, 60, 1.0, 6.0), (140, 140, 1.0, 10.0)]
    pts, _ = synth.slab_cloud(200, 200, h, seed=7, thickness=2.0)
    yield "thin slab, 2 faces (Poisson)", "4 cuts of radius 5.9-10 on the faces", (pts, slab_expected(h))
    yield "Poisson sphere, 4x density step", "radius 3, 8 (north, spacing 1); 6, 12 (south, spacing 2)", \
        synth.density_step_sphere_cloud(160_000, [((0, 0, 1), 3.0), ((0, 1, 0.3), 8.0), ((0, 0, -1), 6.0),
                                                  ((0, -1, -1), 12.0)], seed=5)
    yield "Poisson sphere, 4x density step, no hole", "none", synth.density_step_sphere_cloud(400_000, [], seed=5)
    yield "Poisson cube (sharp edges)", "radius 4, 6, 3.5 on faces", synth.cube_cloud(
        100, [((50, 50, 100), 4.0), ((20, 0, 70), 6.0), ((100, 30, 30), 3.5)], seed=0)
    bunny = bunny_vertices()
    if bunny is not None:  # pymeshlab's watertight bunny reconstruction, its vertices as a bare cloud
        yield "bunny vertices (real scan), no hole", "none", (bunny, [])
        centres = bunny[np.random.default_rng(0).choice(len(bunny), 5, replace=False)]
        for R in (4, 10):
            balls = [(c, R * 0.00534) for c in centres]
            yield "bunny vertices (real scan)", f"5 of radius {R} NN distances", (synth.cut_balls(bunny, balls), balls)


def bunny_vertices():
    import importlib.util
    spec = importlib.util.find_spec("pymeshlab")
    if spec is None or not spec.submodule_search_locations:
        return None
    path = Path(list(spec.submodule_search_locations)[0]) / "tests" / "sample_meshes" / "bunny.obj"
    if not path.exists():
        return None
    return np.array([[float(x) for x in ln.split()[1:4]] for ln in path.read_text().splitlines()
                     if ln.startswith("v ")])


def score(rims, balls, unit=1.0):
    holes = [r for r in rims if not r.border]
    used, ratios = set(), []
    for c, R in balls:
        d = [np.linalg.norm(r.centre - c) for r in holes]
        j = int(np.argmin(d)) if d else -1
        if j >= 0 and d[j] <= max(0.5 * R, 2.0 * unit) and j not in used:
            used.add(j)
            ratios.append(holes[j].radius / R)
    return len(ratios), len(holes) - len(used), ratios


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--false-n", default="1e6", help="points of each hole-free sphere for the false rate")
    ap.add_argument("--false-seeds", type=int, default=2)
    ap.add_argument("--sizes", default="1e5,1e6", help="cloud sizes for the timing")
    a = ap.parse_args()
    load = os.getloadavg()[0]

    found_rows = []
    for name, what, (pts, balls) in cases():
        t0 = time.perf_counter()
        rims, info = cloud_hole_rims(pts, return_info=True)
        dt = time.perf_counter() - t0
        nf, nfalse, ratios = score(rims, balls, 0.00534 if name.startswith("bunny") else 1.0)
        cross = sum(np.ptp(pts[r.indices, 2]) > 1.0 for r in rims) if "slab" in name else 0
        found_rows.append(
            f"| {name} | {len(pts):,} | {what} | {nf}/{len(balls)} | {nfalse} | "
            f"{sum(r.border for r in rims)} | {len(info['folds'])} | {cross} | "
            f"{', '.join(f'{q:.2f}' for q in ratios)} | {info['threshold_factor']:.2f} | {dt:.2f} |")
        print(found_rows[-1], flush=True)

    false_rows = []
    nfp = int(float(a.false_n))
    clouds = [synth.sphere_cloud(nfp, [], seed=100 + s)[0] for s in range(a.false_seeds)]
    for fr in (1e-4, 1e-5, 1e-6):
        got, t_stars = 0, []
        for pts in clouds:
            rims, info = cloud_hole_rims(pts, false_rate=fr, return_info=True)
            got += sum(not r.border for r in rims)
            t_stars.append(info["threshold_factor"])
        npts = sum(len(p) for p in clouds)
        false_rows.append(f"| {fr:g} | {npts:,} | {fr * npts:.1f} | {got} | {got / npts:.1e} | "
                          f"{', '.join(f'{t:.2f}' for t in t_stars)} |")
        print(false_rows[-1], flush=True)

    time_rows = []
    for n in (int(float(s)) for s in a.sizes.split(",")):
        pts, balls = synth.sphere_cloud(n, [((1, 0, 0), 5.0), ((0, 0, 1), 10.0)], seed=21)
        for workers in (1, -1):
            t0 = time.perf_counter()
            rims = cloud_hole_rims(pts, workers=workers)
            dt = time.perf_counter() - t0
            nf, nfalse, _ = score(rims, balls)
            time_rows.append(f"| {len(pts):,} | {workers} | {dt:.2f} | {nf}/{len(balls)} | {nfalse} |")
            print(time_rows[-1], flush=True)

    lines = [
        "# Holes in point clouds without faces",
        "",
        "Generated by `benchmarks/bench_boundary.py` (fixed seeds) on the shared 2-core machine (load average "
        f"{load:.1f} at the start). Kernel: `stages.detect.boundary.cloud_hole_rims` with its defaults (k = 16, "
        "angle pi/2, false_rate 1e-6, min_spacings 3). Spacing 1 = one point per unit area; noise 0.1 spacing.",
        "",
        "## Holes found on object clouds",
        "",
        "| cloud | points | holes cut | true holes found | false holes | border groups | dropped folds | "
        "rims across faces | radius / true | t* (spacings) | seconds |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *found_rows,
        "",
        "## False holes on hole-free Poisson spheres",
        "",
        "| false_rate | points | expected (nominal) | false holes | per point | t* per cloud |",
        "|---|---|---|---|---|---|",
        *false_rows,
        "",
        "## Time (Poisson sphere, two holes)",
        "",
        "| points | k-d tree workers | seconds | true holes found | false holes |",
        "|---|---|---|---|---|",
        *time_rows,
    ]
    OUT.write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
