"""Run every benchmark in turn (``make bench``); each prints its own table, and together they rewrite every file of
benchmarks/results/ (``tests/benchmarks/test_results_have_writers.py`` checks that each file, and each of its
sections and tables, has a writer here).

Long: about 20-30 minutes on the 2-core machine. ``--only NAME[,NAME]`` runs a subset, e.g. ``--only repair,rbf``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

BENCHMARKS = {
    "heightfield": ["bench_heightfield.py"],
    "repair": ["bench_repair.py"],
    "rbf": ["bench_rbf.py"],
    "paper_rbf": ["paper_rbf.py"],
    "ps": ["bench_ps.py"],
    "paper_ps": ["paper_ps.py"],
    "batch": ["bench_batch.py"],
    "robustness": ["bench_robustness.py"],
    "fidelity": ["fidelity.py"],
    "heldout_dem": ["heldout_dem.py"],
    "fidelity_objects": ["fidelity_objects.py"],
    "centre_heights": ["centre_heights.py"],
    "io": ["bench_io.py"],
    "fuzz": ["fuzz.py", "--seconds", "30"],  # after robustness: it writes the fuzzing section of robustness.md
    "demo": ["bench_demo.py"],
    "detect": ["bench_detect.py"],
    "boundary": ["bench_boundary.py"],
    "objects": ["bench_objects.py"],
}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="", help="comma-separated names: " + ", ".join(BENCHMARKS))
    args = ap.parse_args()
    names = [n for n in args.only.split(",") if n] or list(BENCHMARKS)
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        sys.exit(f"unknown benchmark(s): {', '.join(unknown)} (known: {', '.join(BENCHMARKS)})")
    failed = []
    for name in names:
        print(f"\n=== {name} ===", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call([sys.executable, str(HERE / BENCHMARKS[name][0]), *BENCHMARKS[name][1:]])
        print(f"=== {name}: {'ok' if rc == 0 else f'exit {rc}'} in {time.perf_counter() - t0:.0f} s ===", flush=True)
        if rc:
            failed.append(name)
    if failed:
        sys.exit(f"failed: {', '.join(failed)}")


if __name__ == "__main__":
    main()
