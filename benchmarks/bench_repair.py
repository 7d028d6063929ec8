"""``scanmend repair`` on a 1 M-point synthetic scan with 5 holes: seconds per stage and peak memory.

Target (issue 3): under 10 s end to end and under 2 GB on the 2-core machine. Runs the real command in a
subprocess (so the figure includes start-up and every output file) and reads the per-stage timings from the
report; peak memory is the child's maximum resident set size.
Run: ``.venv/bin/python benchmarks/bench_repair.py [--points 1e6]``.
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
from stages.load import write_points_ply  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", default="1e6")
    ap.add_argument("--method", default="fill.biharmonic")
    args = ap.parse_args()
    n = int(float(args.points))
    scanmend = Path(sys.executable).parent / "scanmend"
    with tempfile.TemporaryDirectory() as tmp:
        src = write_points_ply(Path(tmp) / "terrain.ply", synthetic(n, holes=5))
        t0 = time.perf_counter()
        proc = subprocess.run([str(scanmend), "repair", str(src), "-o", f"{tmp}/out", "--method", args.method,
                               "-q"], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            sys.exit(proc.stderr)
        peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        report = json.loads((Path(tmp) / "out" / "terrain.report.json").read_text())
    t = report["timings"]
    print(f"points {report['points_in']:,} (+{report['points_added']:,}), holes {len(report['holes'])}, "
          f"method {args.method}")
    print("| stage | seconds |\n|---|---|")
    for k, v in t.items():
        print(f"| {k} | {v:.2f} |")
    print(f"| wall (command, with start-up and export) | {wall:.2f} |")
    print(f"peak RSS {peak_mb:.0f} MB")


if __name__ == "__main__":
    main()
