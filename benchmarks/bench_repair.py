"""``scanmend repair`` on a 1 M-point synthetic scan with 5 holes: seconds per stage and peak memory; and
fill.auto's cost per hole against the candidate it chooses.

Target (issue 3): under 10 s end to end and under 2 GB on the 2-core machine, on a jittered grid and (issue 14) on
random and scanline clouds (``--sampling``). Runs the real command in a subprocess (so the figure includes start-up
and every output file) and reads the per-stage timings from the report; peak memory is the child's maximum
resident set size (one child per cloud).

fill.auto's cost (issue 15; target: at most 3x its chosen candidate's fill plus 0.5 s a hole): on every
cross-validated hole of the sample scans and of the fidelity suite's cases (``fidelity.py``'s holes, cut and
detected as there), in this process, ``fill.auto``'s ``run`` and then the chosen candidate's own ``run`` on the same
hole (its caches warm from fill.auto's run: the stricter comparison), after one untimed warm-up hole (imports).
Writes ``benchmarks/results/repair.md``.
Run: ``.venv/bin/python benchmarks/bench_repair.py [--points 1e6] [--skip-auto] [--skip-repair]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_heightfield import cloud  # noqa: E402
from results_md import write_before_marker, write_from_marker  # noqa: E402
from stages.load import write_points_ply  # noqa: E402


OUT = ROOT / "benchmarks" / "results" / "repair.md"
AUTO_MARKER = "## fill.auto's cost per hole"


def auto_holes():
    """(source, label, scan, field, hole) for every hole fill.auto cross-validates: the sample scans' (default
    config) and the fidelity suite's (its cases, cut and detected as fidelity.py does)."""
    import warnings

    import fidelity as F
    from pipeline.runner import inspect, resolve_pipeline

    warnings.filterwarnings("ignore")
    pipe = resolve_pipeline(None)
    tiny = pipe["fill"]["tiny_cells"] if pipe["fill"].name == "fill.auto" else 12
    for path in sorted(p for p in (ROOT / "sample_scans").iterdir() if p.suffix in (".ply", ".las", ".laz")):
        found = inspect(path, pipe)
        sites = getattr(found, "sites", None)  # object scans: each hole in a frame (scan, field) of its own
        jobs = ([(s.scan, s.field, s.hole) for s in sites if s.hole is not None and s.skip_reason is None]
                if sites is not None else [(found.scan, found.field, h) for h in found.holes if h.skip_reason is None])
        for scan, field, h in jobs:
            if h.cells > tiny:
                yield "sample", f"{path.name} #{h.id}", scan, field, h
    for case in F.build_cases():
        seen = {}
        for k, (label, spec) in enumerate(case.holes):  # as fidelity.run_case: unique labels
            seen[label] = seen.get(label, 0) + 1
            if seen[label] > 1:
                case.holes[k] = (f"{label} #{seen[label]}", spec)
        scan, _ = F.cut(case)
        found = inspect(scan, resolve_pipeline(None, settings={"project.frame": case.frame}))
        for (label, _), eh in zip(case.holes, F.match_holes(case, found.scan, found.field, found.holes)):
            if eh is not None and eh.hole.cells > tiny:
                yield "fidelity", f"{case.name} / {label}", found.scan, found.field, eh.hole


def auto_cost():
    """fill.auto's seconds per hole and its chosen candidate's, per hole; the markdown lines."""
    from pipeline.registry import STAGES
    from stages.fill.auto import CANDIDATES, FillAuto
    from stages.fill.rbf_tension.kernel import _GRAM_CACHE

    load0 = os.getloadavg()[0]
    auto = FillAuto()
    rows, warm = [], False
    for source, label, scan, field, hole in auto_holes():
        if not warm:  # imports and first-call set-up of every candidate, untimed
            for stage_name, opts in CANDIDATES.values():
                STAGES[stage_name](**opts).run(scan, field, hole)
            auto.run(scan, field, hole)
            warm = True
        # each run cold: the RBF Gram matrices cached by an earlier run of this hole (the warm-up, or fill.auto's
        # own fill of it before the chosen candidate's run alone) would time a fill no user run pays
        _GRAM_CACHE.clear()
        c0 = time.process_time()
        patch = auto.run(scan, field, hole)
        auto_cpu = time.process_time() - c0
        key = patch.params.get("candidate")
        stage_name, opts = CANDIDATES[key]
        _GRAM_CACHE.clear()
        c0 = time.process_time()
        alone = STAGES[stage_name](**opts).run(scan, field, hole)
        alone_cpu = time.process_time() - c0
        budget = 3 * alone.seconds + 0.5
        stopped = patch.params.get("cv_stopped") or {}
        rows.append({"source": source, "label": label, "cells": hole.cells, "auto": patch.seconds, "chose": key,
                     "status": patch.status, "alone": alone.seconds, "budget": budget, "auto_cpu": auto_cpu,
                     "alone_cpu": alone_cpu,
                     "stopped": ", ".join(f"{k} not run ({v['refines']} {v['behind_by']:.2f}x the best on the band)"
                                          if v.get("refines") else f"{k} after {v['problems']}/{v['of']}"
                                          for k, v in stopped.items())})
        print(f"{label}: {hole.cells} cells, fill.auto {patch.seconds:.2f} s (chose {key}, alone "
              f"{alone.seconds:.2f} s, budget {budget:.2f} s)", flush=True)
    load1 = os.getloadavg()[0]
    L = [AUTO_MARKER, "",
         f"Generated by `benchmarks/bench_repair.py` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
         f"{os.cpu_count()} cores shared with other jobs, load average {load0:.2f} at the start and {load1:.2f} at "
         "the end. Every hole fill.auto cross-validates (past `tiny_cells`) of the sample scans (default config) and "
         "of the fidelity suite's cases: `fill.auto`'s `run`, then its chosen candidate's own `run` on the same "
         "hole. Target (issue 15): fill.auto within 3 × the chosen candidate's seconds + 0.5 s. Both in wall "
         "seconds (the stage's own timing) and in the process's CPU seconds (`time.process_time`: a fill runs on "
         "one thread, and CPU time leaves out the other jobs that share the host's cores, which wall time does "
         "not; the budget's fixed 0.5 s does not grow with them).", "",
         "| source | hole | cells | fill.auto s | chose | chosen alone s | budget s | within | fill.auto CPU s | "
         "alone CPU s | within (CPU) | stopped early |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        L.append(f"| {r['source']} | {r['label']} | {r['cells']} | {r['auto']:.2f} | {r['chose']}"
                 f"{'' if r['status'] == 'filled' else ' (' + r['status'] + ')'} | {r['alone']:.2f} | "
                 f"{r['budget']:.2f} | {'yes' if r['auto'] <= r['budget'] else '**no**'} | {r['auto_cpu']:.2f} | "
                 f"{r['alone_cpu']:.2f} | {'yes' if within_cpu(r) else '**no**'} | {r['stopped']} |")
    L.append("")
    for source in ("sample", "fidelity"):
        sel = [r for r in rows if r["source"] == source]
        if not sel:
            continue
        ok = sum(r["auto"] <= r["budget"] for r in sel)
        ratio = [r["auto"] / max(r["alone"], 1e-9) for r in sel]
        over = [r["auto"] - r["budget"] for r in sel if r["auto"] > r["budget"]]
        L.append(f"- {source} holes: {len(sel)}; within the budget {ok}; fill.auto median "
                 f"{statistics.median(r['auto'] for r in sel):.2f} s a hole ({sum(r['auto'] for r in sel):.1f} s "
                 f"in all) against {sum(r['alone'] for r in sel):.1f} s for the chosen candidates alone; "
                 f"median ratio {statistics.median(ratio):.1f}×"
                 + (f"; past the budget by {min(over):.2f}–{max(over):.2f} s" if over else "")
                 + f"; in CPU seconds within the budget {sum(within_cpu(r) for r in sel)}, fill.auto "
                 f"{sum(r['auto_cpu'] for r in sel):.1f} s in all against {sum(r['alone_cpu'] for r in sel):.1f} s.")
    return L


def within_cpu(row):
    """Whether fill.auto's CPU seconds are within 3 x its chosen candidate's CPU seconds + 0.5 s."""
    return row["auto_cpu"] <= 3 * row["alone_cpu"] + 0.5


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", default="1e6")
    ap.add_argument("--method", default="fill.biharmonic")
    ap.add_argument("--sampling", default="grid,random,scanlines", help="comma-separated: grid, random, scanlines")
    ap.add_argument("--skip-repair", action="store_true", help="only fill.auto's cost")
    ap.add_argument("--skip-auto", action="store_true", help="only the 1 M-point repair")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    # each part rewrites its own section of the results file and keeps the other's
    if not args.skip_repair:
        lines = ["# `scanmend repair` (`benchmarks/bench_repair.py`)", ""]
        for sampling in args.sampling.split(","):
            lines += repair_1m(args, sampling)
        write_before_marker(str(args.out), lines, AUTO_MARKER)
        print("\n".join(lines))
    if not args.skip_auto:
        lines = auto_cost()
        write_from_marker(str(args.out), lines, AUTO_MARKER)
        print("\n".join(lines))


# the command in a child of its own, which reports its own peak resident set (RUSAGE_CHILDREN is the largest
# child's so far, not this one's)
_RUN = ("import resource, sys\n"
        "from pipeline.cli import main\n"
        "try:\n"
        "    main(sys.argv[1:], standalone_mode=False)\n"
        "finally:\n"
        "    print('PEAK_KB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)\n")


def repair_1m(args, sampling):
    n = int(float(args.points))
    with tempfile.TemporaryDirectory() as tmp:
        src = write_points_ply(Path(tmp) / "terrain.ply", cloud(n, sampling))
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", _RUN, "repair", str(src), "-o", f"{tmp}/out", "--method",
                               args.method, "-q"], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            sys.exit(proc.stderr)
        peak_mb = int(proc.stderr.rsplit("PEAK_KB", 1)[1].split()[0]) / 1024
        report = json.loads((Path(tmp) / "out" / "terrain.report.json").read_text())
    t = report["timings"]
    d = report["detection"]
    L = [f"## 1 M points, {sampling}", "",
         f"points {report['points_in']:,} (+{report['points_added']:,}), holes {len(report['holes'])}, "
         f"detection {d.get('gaps')}, method {args.method}, load average {os.getloadavg()[0]:.2f} after the run", "",
         "| stage | seconds |", "|---|---|"]
    L += [f"| {k} | {v:.2f} |" for k, v in t.items()]
    L += [f"| wall (command, with start-up and export) | {wall:.2f} |", "", f"peak RSS {peak_mb:.0f} MB", ""]
    return L


if __name__ == "__main__":
    main()
