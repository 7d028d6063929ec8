"""Cost of the RBF-under-tension kernel: assembly + solve for M = 5000, N = 25 and M = 1e6, N = 100.

Targets: < 30 ms for M = 5000, N = 25; < 2.5 s and < 500 MB for M = 1e6, N = 100.
"cold" includes the Gram matrices (computed once per centre layout and tension, then cached); "warm" reuses them.
Times are the best of several runs (the machine is shared); peak memory by tracemalloc (numpy allocations, inputs
excluded) in a separate run, plus the process's peak RSS.

Run:  .venv/bin/python benchmarks/bench_rbf.py      (appends its section to benchmarks/results/rbf.md)
"""

from __future__ import annotations

import os
import resource
import sys
import time
import tracemalloc

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import stages.fill.rbf_tension.fit as F  # noqa: E402
import stages.fill.rbf_tension.kernel as K  # noqa: E402
from stages.fill.rbf_tension import fill_hole_rbf, fit_rbf_tension  # noqa: E402
from stages.fill.regions import CellRegion, Ellipse  # noqa: E402
from results_md import write_from_marker  # noqa: E402

OUT = os.path.join(ROOT, "benchmarks", "results", "rbf.md")
START, END = "<!-- bench_rbf -->", "<!-- /bench_rbf -->"
H1 = Ellipse(center=(0.5, 0.5), semi_axes=(0.3, 0.3))
UNIT = (0.0, 1.0, 0.0, 1.0)


def f1(p):
    return np.cos((p[:, 0] - 0.5) ** 2 + (p[:, 1] - 0.5) ** 2) - np.cos(0.09)


def data(M, seed=0):
    rng = np.random.default_rng(seed)
    xy = rng.random((int(1.5 * M) + 100, 2))
    xy = np.ascontiguousarray(xy[~H1.contains(xy)][:M])
    return xy, f1(xy)


def fit(xy, z, k):
    return fit_rbf_tension(xy, z, H1, domain=UNIT, centers=k, tau=1.0, smoothing=(1e3, 1e-11, 1e-11),
                           volume=7.62789e-4)


def best_of(fn, n, cpu=None):
    ts = []
    for _ in range(n):
        t, c = time.perf_counter(), time.process_time()
        fn()
        ts.append(time.perf_counter() - t)
        if cpu is not None:
            cpu.append(time.process_time() - c)
    return min(ts), float(np.median(ts))


def case(M, k, reps):
    xy, z = data(M)
    F._GRAM_CACHE.clear()
    t = time.perf_counter()
    fit(xy, z, k)
    cold = time.perf_counter() - t
    cpu = []
    warm, warm_med = best_of(lambda: fit(xy, z, k), reps, cpu)
    # breakdown (warm)
    frame = K._Frame(UNIT)
    basis = K._Basis(frame.to_n(K.uniform_centers(UNIT, k)), 1.0, "reduced", frame.extent)
    t_gram, _ = best_of(lambda: F._gram(basis, F._omega_rule(basis.c, basis.extent)), 1 if M > 1e5 else 5)
    t_asm, _ = best_of(lambda: F._assemble_data(basis, frame, xy, z), max(1, reps // 2))
    t_mom, _ = best_of(lambda: F._hole_moments(basis, frame, H1), max(1, reps // 2))
    tracemalloc.start()
    tracemalloc.reset_peak()
    fit(xy, z, k)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {"M": M, "N": k * k, "cold": cold, "warm": warm, "warm_med": warm_med, "cpu": min(cpu), "gram": t_gram,
            "assembly": t_asm, "moments": t_mom, "peak_mb": peak / 2**20,
            "input_mb": (xy.nbytes + z.nbytes) / 2**20}


def pipeline_case():
    """A typical pipeline hole: disc of 300 grid cells, 1800 ring points, everything automatic (45 CV fits)."""
    h, R = 0.05, 0.5
    n = 32
    origin = np.full(2, -n * h / 2)
    ix, iy = np.meshgrid(np.arange(n), np.arange(n))
    cc = origin + (np.stack([ix, iy], -1) + 0.5) * h
    rho = np.hypot(cc[..., 0], cc[..., 1])
    mask = rho < R
    ring = (~mask) & (rho < R + 4 * h)
    rng = np.random.default_rng(0)
    cells = np.argwhere(ring)[:, ::-1]
    xy = origin + (np.repeat(cells, 6, axis=0) + rng.random((len(cells) * 6, 2))) * h
    z = 0.3 * np.sin(2 * xy[:, 0] + 0.5) * np.cos(1.5 * xy[:, 1])
    reg = CellRegion(mask, origin=origin, cell_size=h)
    F._GRAM_CACHE.clear()
    t = time.perf_counter()
    fill_hole_rbf(xy, z, reg)
    cold = time.perf_counter() - t
    warm, _ = best_of(lambda: fill_hole_rbf(xy, z, reg), 3)
    warm_auto, _ = best_of(lambda: fill_hole_rbf(xy, z, reg, volume="auto"), 3)
    return {"M": len(xy), "cells": int(mask.sum()), "cold": cold, "warm": warm, "warm_auto": warm_auto}


def main():
    load0 = os.getloadavg()[0]
    small = case(5000, 5, 30)
    large = case(1_000_000, 10, 5)
    pipe = pipeline_case()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    ok_s = small["warm"] < 0.030
    ok_l = large["warm"] < 2.5 and large["peak_mb"] < 500
    hdr = f"{'case':<18} {'cold s':>8} {'warm s':>8} {'median':>8} {'cpu s':>8} {'gram s':>8} {'assembly':>9} " \
          f"{'moments':>8} {'peak MB':>8} {'input MB':>8}"
    print(hdr)
    rows = []
    for r in (small, large):
        name = f"M={r['M']:.0e} N={r['N']}"
        print(f"{name:<18} {r['cold']:8.4f} {r['warm']:8.4f} {r['warm_med']:8.4f} {r['cpu']:8.4f} {r['gram']:8.4f} "
              f"{r['assembly']:9.4f} {r['moments']:8.4f} {r['peak_mb']:8.1f} {r['input_mb']:8.1f}")
        rows.append(f"| M = {r['M']:,}, N = {r['N']} | {r['cold']:.4f} | {r['warm']:.4f} | {r['warm_med']:.4f} | "
                    f"{r['cpu']:.4f} | "
                    f"{r['gram']:.4f} | {r['assembly']:.4f} | {r['moments']:.4f} | {r['peak_mb']:.1f} | "
                    f"{r['input_mb']:.1f} |")
    print(f"pipeline hole: M={pipe['M']} cells={pipe['cells']} cold {pipe['cold']:.3f} s, warm {pipe['warm']:.3f} s,"
          f" warm volume='auto' {pipe['warm_auto']:.3f} s")
    print(f"peak RSS of the process {rss:.0f} MB; targets: small < 30 ms {'met' if ok_s else 'MISSED'}, "
          f"large < 2.5 s and < 500 MB {'met' if ok_l else 'MISSED'}")
    section = [START, "", "## Benchmark — `benchmarks/bench_rbf.py`", "",
               f"Machine: {os.cpu_count()} cores, shared: the 1-minute load average was {load0:.1f} at the start "
               f"and {os.getloadavg()[0]:.1f} at the end (other jobs ran concurrently), so wall times are the best of "
               "several runs (median shown too) and *warm CPU s* is the smallest process CPU time over the warm runs "
               "(two assembly threads for large M: uncontended wall time ≈ CPU time / 2 + the serial part).  "
               "f₁ data outside H₁, τ = 1, λ = (10³, 10⁻¹¹, 10⁻¹¹), "
               "V = V^e, reduced kernel.  *cold* = first call, Gram matrices included; *warm* = Gram matrices "
               "from the layout cache (uniform k×k layout and tension); *assembly* = PᵀP, Pᵀz (blocked, 2 "
               "threads for large M); *moments* = ∫_H ω_j (polar rules re-centred on the "
               f"{int(H1.contains(K.uniform_centers(UNIT, 5)).sum())} / "
               f"{int(H1.contains(K.uniform_centers(UNIT, 10)).sum())} centres inside H₁); "
               "peak MB = tracemalloc peak during one warm fit, inputs excluded.", "",
               "| case | cold s | warm s | warm median s | warm CPU s | Gram s | assembly s | moments s | peak MB | "
               "input MB |",
               "|---|---|---|---|---|---|---|---|---|---|"] + rows + [
               "",
               f"Targets: M = 5000, N = 25 warm < 30 ms — **{'met' if ok_s else 'missed'}** "
               f"({small['warm'] * 1e3:.1f} ms); M = 10⁶, N = 100 < 2.5 s and < 500 MB — "
               f"**{'met' if ok_l else 'missed'}** ({large['warm']:.2f} s warm wall, {large['cold']:.2f} s cold, "
               f"{large['peak_mb']:.0f} MB)"
               + ("" if ok_l or large["peak_mb"] >= 500 else
                  f" on this loaded machine; its CPU time of {large['cpu']:.2f} s spread over the two assembly "
                  f"threads is ≈ {large['cpu'] / 2 + 0.1:.1f} s of wall time on two idle cores (estimate, not a "
                  "measurement)")
               + f".  Peak RSS of the whole benchmark process: {rss:.0f} MB.",
               "",
               f"Pipeline-style hole (`fill_hole_rbf`, disc of {pipe['cells']} grid cells, {pipe['M']} ring points, "
               f"automatic centres, τ and smoothing by 5-fold CV over 45 candidates): {pipe['cold']:.3f} s cold, "
               f"{pipe['warm']:.3f} s warm, {pipe['warm_auto']:.3f} s with `volume=\"auto\"`.", "", END]
    write_from_marker(OUT, section, START)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
