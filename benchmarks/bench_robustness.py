"""Robustness at scale (issue 9): a 10 M-point scan through ``scanmend repair``, and 5 000 tiny holes in one scan.

* ``--points 1e7``: a jittered-grid terrain with 5 disc holes, written as binary PLY, repaired by the real command
  in a subprocess; wall seconds, per-stage seconds from the report, and the child's peak resident memory.
* ``--tiny 5000``: ``tests/data/make_bad_corpus.tiny_holes(5000)`` repaired in process; per-stage seconds and
  per-hole cost of fill and stitch (the per-hole loops).

Run: ``.venv/bin/python benchmarks/bench_robustness.py [--points 1e7] [--tiny 5000] [--preview]``.
Results: ``benchmarks/results/robustness.md``.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_heightfield import synthetic  # noqa: E402


def big_scan(n, preview):
    from stages.load import write_points_ply

    scanmend = Path(sys.executable).parent / "scanmend"
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        src = write_points_ply(Path(tmp) / "big.ply", synthetic(n, holes=5))
        t_write = time.perf_counter() - t0
        cmd = [str(scanmend), "repair", str(src), "-o", f"{tmp}/out", "-q", "--method", "fill.biharmonic"]
        if not preview:
            cmd += ["--set", "export.preview=false"]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            sys.exit(proc.stderr)
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        peak_mb, cpu = ru.ru_maxrss / 1024, ru.ru_utime + ru.ru_stime
        report = json.loads((Path(tmp) / "out" / "big.report.json").read_text())
        size_mb = src.stat().st_size / 2**20
    print(f"## {report['points_in']:,} points (+{report['points_added']:,}), {len(report['holes'])} holes, "
          f"input {size_mb:.0f} MB (written in {t_write:.1f} s), preview {'on' if preview else 'off'}")
    print("| stage | seconds |\n|---|---|")
    for k, v in report["timings"].items():
        print(f"| {k} | {v:.2f} |")
    print(f"| wall (command: start-up, every stage, export) | {wall:.2f} |")
    print(f"| CPU of the command (user + sys) | {cpu:.2f} |")
    print(f"\npeak RSS of the command {peak_mb:.0f} MB; statuses "
          f"{sorted({h['status'] for h in report['holes']})}\n")


def tiny(count):
    from pipeline import repair
    from tests.data.make_bad_corpus import tiny_holes

    scan = tiny_holes(count)
    t0, c0 = time.perf_counter(), time.process_time()
    res = repair(scan, method="fill.biharmonic")  # the pipeline's throughput, not fill.auto's cross-validation
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    t = res.report["timings"]
    n = len(res.holes)
    st = {s: sum(h["status"] == s for h in res.report["holes"]) for s in ("filled", "fallback", "failed", "skipped")}
    print(f"## {count} tiny holes: {scan.n_points:,} points, {n} holes found, {st}, "
          f"+{res.report['points_added']:,} points")
    print("| stage | seconds | per hole (ms) |\n|---|---|---|")
    for k, v in t.items():
        print(f"| {k} | {v:.2f} | {1000 * v / max(n, 1):.2f} |")
    print(f"| wall (in process) | {wall:.2f} | |")
    print(f"| CPU of the process (less sensitive to other jobs on the machine) | {cpu:.2f} | |\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", default="1e7", help="0 to skip the big scan")
    ap.add_argument("--tiny", type=int, default=5000, help="0 to skip the tiny holes")
    ap.add_argument("--preview", action="store_true", help="also render the preview of the big scan")
    args = ap.parse_args()
    if args.tiny:
        tiny(args.tiny)
    n = int(float(args.points))
    if n:
        big_scan(n, args.preview)


if __name__ == "__main__":
    main()
