"""Timing of the Powell-Sabin kernel: space build + fit s_f + C¹ fill, 10 000 scattered data points.

Targets: < 100 ms on T⁹ and < 1 s on T²⁵ (space build + fit + fill; the area quadrature is timed separately); constrained
solves (area / curvature, Secs. 4-5): < 5 s each for T⁹ at k = 7 and T²²; the pipeline stage: a few seconds per hole.
Also the constrained fill of larger holes (``fill_hole_ps`` with ``area = "auto"``, IPOPT and Newton) at knot counts
around the stage's limit ``CONSTRAINED_KNOTS`` (``stages/fill/powell_sabin/fit.py``): the figures behind it.
Run:  .venv/bin/python benchmarks/bench_ps.py [--radii 0.265,0.335,0.4,0.41]
      (rewrites its section of benchmarks/results/ps.md, from the marker on; fixed seeds)
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from stages.fill.powell_sabin import fit as ps_fit  # noqa: E402
from stages.fill.powell_sabin import fill_hole_ps, fit_powell_sabin  # noqa: E402
from stages.fill.powell_sabin.spline import PSSpace  # noqa: E402
from stages.fill.regions import Ellipse  # noqa: E402
from results_md import write_from_marker  # noqa: E402

OUT = os.path.join(ROOT, "benchmarks", "results", "ps.md")
MARK = "<!-- bench_ps -->"
DISK = Ellipse(center=(0.5, 0.5), semi_axes=(0.225, 0.225))
TARGET = {9: 0.100, 25: 1.0}


def franke(xy):
    x, y = xy[:, 1], xy[:, 0]
    return (0.75 * np.exp(-((9 * x - 2) ** 2 + (9 * y - 2) ** 2) / 4) + 0.75 * np.exp(-(9 * x + 1) ** 2 / 49
            - (9 * y + 1) / 10) + 0.5 * np.exp(-((9 * x - 7) ** 2 + (9 * y - 3) ** 2) / 4)
            - 0.2 * np.exp(-(9 * x - 4) ** 2 - (9 * y - 7) ** 2))


def best_of(fn, repeat):
    ts = []
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return min(ts), float(np.median(ts)), out


def semisphere(xy):
    return np.sqrt(np.maximum(0.25 - np.sum((xy - 0.5) ** 2, axis=1), 0.0))


def constrained_section(repeat=3):
    """Seconds per constrained solve (the checks of tests/stages/fill/powell_sabin/test_constraints.py and the paper's tables)."""
    g = (np.arange(100) + 0.5) / 100
    G = np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    cases = [("Franke T⁹ k=7 A=0.8", franke, dict(m=9, area=0.8)),
             ("Franke T⁹ k=7 A=1.8", franke, dict(m=9, area=1.8)),
             ("semisphere T⁹ k=7 A=0.7 (above)", semisphere, dict(m=9, area=0.7, branch="above")),
             ("Franke T⁹ k=7 A^opt", franke, dict(m=9, area="auto")),
             ("semisphere T⁹ k=7 A^opt (above)", semisphere, dict(m=9, area="auto", branch="above")),
             ("semisphere T²² K=(+5,+5)", semisphere, dict(m=22, curvature=[((0.36, 0.5), 5.0), ((0.64, 0.5), 5.0)])),
             ("semisphere T²² K=(−5,−5)", semisphere,
              dict(m=22, curvature=[((0.36, 0.5), -5.0), ((0.64, 0.5), -5.0)]))]
    rows = []
    load0 = os.getloadavg()
    for label, f, kw in cases:
        for solver in ("newton", "ipopt"):
            ts, cs = [], []
            for _ in range(repeat):
                t, c = time.perf_counter(), time.process_time()
                r = fit_powell_sabin(G, f(G), DISK, solver=solver, **kw)
                ts.append(time.perf_counter() - t)
                cs.append(time.process_time() - c)
            t_solve = sum(c["seconds"] for c in r.candidates)
            its = sum(max(int(c["iterations"]), 0) for c in r.candidates)
            ach = (f"A(σ) = {r.area():.4f}, net = {r.net_area():.4f}" if r.area_target is not None else
                   "K = " + ", ".join(f"{c['achieved']:+.3f}" for c in r.curvature_info))
            rows.append((label, solver, r.n_unknowns, min(ts), float(np.median(ts)), min(cs), t_solve,
                         len(r.candidates), f"{r.iterations} / {its}", r.formulation, ach, r.E_r))
            print(rows[-1])
    # pipeline stage on the dome scan of tests/stages/fill/powell_sabin/test_stage.py
    from tests.conftest import dome, make_scan  # noqa: E402
    from pipeline.runner import repair  # noqa: E402
    from stages.fill.powell_sabin import FillPowellSabin  # noqa: E402
    default = dict((o.name, o.default) for o in FillPowellSabin.options)["solver"]
    scan = make_scan(dome, [(0.8, 0.8, 0.2)])
    srows = []
    for label, kw in [("C¹ fill (no constraint)", {}),
                      ("area = auto, solver newton", dict(fill__area="auto", fill__solver="newton")),
                      ("area = auto, solver ipopt", dict(fill__area="auto", fill__solver="ipopt")),
                      ("curvature K = −4 at the peak, solver newton",
                       dict(fill__curvature=[[0.8, 0.8, -4.0]], fill__solver="newton")),
                      ("curvature K = −4 at the peak, solver ipopt",
                       dict(fill__curvature=[[0.8, 0.8, -4.0]], fill__solver="ipopt"))]:
        walls, cpus = [], []
        for _ in range(2):  # twice: the machine is shared
            t, c = time.perf_counter(), time.process_time()
            rep = repair(scan, method="fill.powell_sabin", **kw)
            walls.append(time.perf_counter() - t)
            cpus.append(time.process_time() - c)
        h = [h for h in rep.report["holes"] if h["status"] != "skipped"][0]
        p = h["params"]
        er = p.get("E_r")
        srows.append((label, h["status"], p.get("m"), p.get("n_unknowns"), min(walls), max(walls), min(cpus),
                      p.get("formulation", "C1"), p.get("iterations", "–"), "–" if er is None else f"{er:.10g}"))
        print(srows[-1])
    load1 = os.getloadavg()
    lines = ["", "## Constrained solves (`benchmarks/bench_ps.py`)", "",
             f"100² grid data, the paper's disk hole.  Load average (1/5/15 min) before: {load0[0]:.2f} / "
             f"{load0[1]:.2f} / {load0[2]:.2f}, after: {load1[0]:.2f} / {load1[1]:.2f} / {load1[2]:.2f} on "
             f"{os.cpu_count()} cores (other jobs share the machine, so wall times are inflated; CPU = process time).  "
             f"`total` = the whole `fit_powell_sabin` call (fit, C¹ fill, A^opt, μ estimate from 1600 samples, "
             f"starts, all candidates), best of {repeat} (median in brackets) for each solver; "
             "`solves` = the sum over the candidate solves; `iters` = iterations of the winner / of all candidates.  "
             "IPOPT (casadi nlpsol, MUMPS) gets the exact Hessian of the Lagrangian from numpy (`hess_lag`).", "",
             "| case | solver | n | total wall | CPU | solves | candidates | iters | winner | achieved | E_r |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for (label, solver, n, tmin, tmed, cmin, tsol, nc, its, form, ach, er) in rows:
        lines.append(f"| {label} | {solver} | {n} | {tmin:.2f} s ({tmed:.2f}) | {cmin:.2f} s | {tsol:.2f} s | {nc} | "
                     f"{its} | {form} | {ach} | {er:.10g} |")
    lines += ["", "Pipeline stage `fill.powell_sabin` on the dome scan of `tests/stages/fill/powell_sabin/test_stage.py` "
              "(hole r = 0.2 at the peak, n = 564 unknowns, L = 2.1e5 facets at k = 7, n·L = 1.2e8; `repair` end to "
              f"end, including load/project/detect/stitch; best of 2 runs, the other in brackets).  Stage default "
              f"solver: `{default}`.", "",
              "| options | status | m | n | wall | CPU | formulation | iterations (winner) | E_r |",
              "|---|---|---|---|---|---|---|---|---|"]
    for (label, st, m, n, wall, wall2, cpu, form, it, er) in srows:
        lines.append(f"| {label} | {st} | {m} | {n} | {wall:.2f} s ({wall2:.2f}) | {cpu:.2f} s | {form} | {it} | "
                     f"{er} |")
    lines += ["", BEFORE, ""]
    return lines


# measured before the numpy-oracle IPOPT route (same machine; kept for comparison, not re-run)
BEFORE = ("Before (IPOPT through casadi's own AD Hessian of MX expressions over the sparse slope map B): "
          "problems with n·L > 2e6 (`EXACT_HESSIAN_LIMIT`, every pipeline hole at k = 7) silently ran the Newton "
          "solvers under `solver = \"ipopt\"` (candidates named `-newton`; dome area = auto: 3.9 s, the same as "
          "newton); with that limit lifted, the dome area = auto with IPOPT took 308 s (9 candidates, every "
          "formulation from every start: O1 30–88 s each, sys16-O2 7–22 s, minJ2-eq 1.4–3.2 s, the other ~95 s "
          "mostly building the AD graphs; winner minJ2-eq-ipopt, E_r 1.393068198, as newton); the dome curvature "
          "K = −4 with IPOPT took 65.6 s (62 s of it building the AD graph; newton 0.64 s, same E_r 4.159e-08); "
          "earlier L-BFGS IPOPT on the dome: 368 s, no convergence.  Paper checks: T⁹ k=7 IPOPT 1.2–2.2 s per call "
          "against 0.12–0.20 s for newton; T²² curvature 3.4 s against 0.06 s.")


# dome holes (tests/conftest.py's dome scan, one disc hole over the peak at (0.8, 0.8)) whose H* has about 330, 480,
# 670 and 760 knots at the data-driven m: two well under the limit, one just under it, one past it
RADII = (0.265, 0.335, 0.40, 0.41)


def knots_section(radii=RADII):
    """Seconds of ``fill_hole_ps(..., area="auto")`` with IPOPT and with Newton at several knot counts of H* around
    ``CONSTRAINED_KNOTS`` (the limit is lifted for the run, so holes past it are timed too)."""
    from tests.conftest import dome, make_scan
    from pipeline.runner import inspect, resolve_pipeline
    from stages.fill.contract import hole_region, ring_points

    limit = ps_fit.CONSTRAINED_KNOTS
    pipe = resolve_pipeline(None)
    rows = []
    load0 = os.getloadavg()
    for r in radii:
        found = inspect(make_scan(dome, [(0.8, 0.8, r)]), pipe)
        hole = max(found.holes, key=lambda h: h.cells)
        ring = ring_points(found.scan, found.field, hole)
        region = hole_region(found.field, hole)
        _, info = fill_hole_ps(ring[:, :2], ring[:, 2], region)  # C¹ fill: m, n and the limit's knot estimate
        p = info["params"]
        knots = float(np.sum(region.quadrature()[1])) / p["h"] ** 2  # the estimate fill_hole_ps compares
        for solver in ("ipopt", "newton"):
            ps_fit.CONSTRAINED_KNOTS = 10 ** 9
            try:
                t, c = time.perf_counter(), time.process_time()
                _, ci = fill_hole_ps(ring[:, :2], ring[:, 2], region, area="auto", solver=solver)
                wall, cpu = time.perf_counter() - t, time.process_time() - c
            finally:
                ps_fit.CONSTRAINED_KNOTS = limit
            cp = ci["params"]
            rows.append((r, hole.cells, p["m"], p["n_unknowns"], knots, solver, wall, cpu, cp["formulation"],
                         cp["iterations"], cp["E_r"], ci["achieved"]["area_hstar"], ci["target"]["area_hstar"]))
            print(f"r = {r}: {hole.cells} cells, m = {p['m']}, n = {p['n_unknowns']}, ~{knots:.0f} knots, "
                  f"{solver}: {wall:.1f} s (CPU {cpu:.1f} s), {cp['formulation']}, E_r {cp['E_r']:.6g}", flush=True)
    load1 = os.getloadavg()
    lines = ["", "## Constrained fills of larger holes: the knot limit (`benchmarks/bench_ps.py`)", "",
             f"`fill_hole_ps(..., area=\"auto\")` (the `fill.powell_sabin` stage's call with `area = auto`) on dome "
             "holes of growing radius (`tests/conftest.py`'s dome scan, 160² jittered points, one disc hole over the "
             "peak), the data-driven m, once per solver (wall and process CPU).  `knots` is the estimate the stage "
             f"compares with its limit `CONSTRAINED_KNOTS = {limit}` (hole area / h², h = the macro square side); "
             "n = 3 × the interior knots of H*.  The limit is lifted for this run, so a hole past it is timed too "
             "(the stage refuses it and falls back to fill.biharmonic).  Load average (1/5/15 min) before: "
             f"{load0[0]:.2f} / {load0[1]:.2f} / {load0[2]:.2f}, after: {load1[0]:.2f} / {load1[1]:.2f} / "
             f"{load1[2]:.2f} on {os.cpu_count()} cores (other jobs share the machine: read the wall times with "
             "the load).", "",
             "| hole r | cells | m | n | knots | within the limit | solver | wall | CPU | winner | iterations | E_r | "
             "A(σ) / A target |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (r, cells, m, n, knots, solver, wall, cpu, form, its, er, ach, tgt) in rows:
        lines.append(f"| {r:g} | {cells} | {m} | {n} | {knots:.0f} | {'yes' if knots <= limit else 'no'} | {solver} | "
                     f"{wall:.1f} s | {cpu:.1f} s | {form} | {its} | {er:.6g} | {ach:.4g} / {tgt:.4g} |")
    within = [row for row in rows if row[4] <= limit]
    if within:
        big = max(within, key=lambda row: row[4])
        per = {row[5]: row[6] for row in within if row[4] == big[4]}
        lines += ["", f"The largest hole within the limit ({big[4]:.0f} knots, n = {big[3]}) took "
                  + " and ".join(f"{per[s]:.1f} s with {s}" for s in ("ipopt", "newton") if s in per)
                  + " on this run."]
    return lines


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radii", default=",".join(f"{r:g}" for r in RADII),
                    help="dome hole radii of the knot-limit section (comma-separated)")
    args = ap.parse_args()
    rng = np.random.default_rng(20240611)
    P = rng.random((10_000, 2))
    z = franke(P)
    fit_powell_sabin(P, z, DISK, m=9)  # warm-up (imports, caches)
    rows = []
    for m in (9, 25):
        t_build, _, S = best_of(lambda: PSSpace(m), 7)
        t_ff, _, res = best_of(lambda: fit_powell_sabin(P, z, DISK, space=S), 7)
        t_all, t_all_med, res = best_of(lambda: fit_powell_sabin(P, z, DISK, m=m), 7)
        t_area, _, A = best_of(lambda: res.area(), 3)
        ok = "yes" if t_all < TARGET[m] else "NO"
        rows.append((m, S.n_triangles, S.n_dofs, int(res.hstar.sum()), len(res.boundary_knots), res.n_unknowns,
                     res.n_data_used, t_build, t_ff, t_all, t_all_med, TARGET[m], ok, t_area, A))
        print(f"T{m}: build {1e3 * t_build:.1f} ms, fit+fill {1e3 * t_ff:.1f} ms, total {1e3 * t_all:.1f} ms "
              f"(median {1e3 * t_all_med:.1f}), area {1e3 * t_area:.1f} ms, target {1e3 * TARGET[m]:.0f} ms: {ok}")

    lines = [MARK, "", "## Timing (`benchmarks/bench_ps.py`)", "",
             f"10 000 uniform random points (seed 20240611), Franke data, the paper's disk hole; best of 7 runs "
             f"(median in brackets). Machine: {platform.machine()}, {os.cpu_count()} cores, Python "
             f"{platform.python_version()}, numpy {np.__version__}.", "",
             "| T | macro tri | DOFs | tri in H* | s | n | q used | build | fit + fill | total | target | met | "
             "area(σ) quadrature |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (m, nt, nd, nh, s, n, q, tb, tff, ta, tam, tg, ok, tar, A) in rows:
        lines.append(f"| T{m} | {nt} | {nd} | {nh} | {s} | {n} | {q} | {1e3 * tb:.1f} ms | {1e3 * tff:.1f} ms | "
                     f"{1e3 * ta:.1f} ms ({1e3 * tam:.1f}) | {1e3 * tg:.0f} ms | {ok} | {1e3 * tar:.1f} ms (A = {A:.4f}) |")
    lines += ["", "`build` = `PSSpace(m)` (mesh, split, 6×6×9 ordinate maps per macro triangle, barycentric maps); "
              "`fit + fill` = `fit_powell_sabin(..., space=S)`: H* by the exact intersection test, location of the "
              "data, sparse Φ, ΦᵀΦ + τ₁K₁ + τ₂K₂ on D − H*, sparse LU, K = λ₀K₁ + K₂ on H*, M_n α = b_n; "
              "`fit + fill` reuses the element matrices cached on S by earlier runs; `total` = the public call with `m=` "
              "on a fresh space each time (build + element matrices + fit + fill), the honest end-to-end figure.", ""]
    lines += constrained_section()
    lines += knots_section(tuple(float(r) for r in args.radii.split(",") if r))
    write_from_marker(OUT, lines, MARK)
    print(f"wrote its section of {OUT}")


if __name__ == "__main__":
    main()
