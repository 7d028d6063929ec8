"""Robustness at scale (issue 9): a 10 M-point scan through ``scanmend repair``, and 5 000 tiny holes in one scan.

* ``--points 1e7``: a jittered-grid terrain with 5 disc holes (``--sampling random`` or ``scanlines``: the
  clouds of ``bench_detect.py`` over the same terrain), written as binary PLY, repaired by the real command
  in a subprocess; wall seconds, per-stage seconds from the report, the child's peak resident memory, and
  Shewchuk's Triangle alone on the same points (the floor of the stitch's whole-cloud Delaunay).
* ``--tiny 5000``: ``tests/data/make_bad_corpus.tiny_holes(5000)`` repaired in process; per-stage seconds and
  per-hole cost of fill and stitch (the per-hole loops), and a cProfile of the fill on ``--profile 500`` holes.

Run: ``.venv/bin/python benchmarks/bench_robustness.py [--points 1e7] [--tiny 5000] [--profile 500] [--preview]``.
Writes ``benchmarks/results/robustness.md`` up to the fuzzing section (written by ``benchmarks/fuzz.py``, from its
marker on); ``--no-write`` only prints.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import platform
import pstats
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_heightfield import cloud  # noqa: E402
from results_md import write_before_marker  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "robustness.md"
FUZZ_MARK = "<!-- fuzz -->"  # fuzz.py writes the section from this marker on

# measured once and not re-run by this script: kept as dated notes (machine state given)
HISTORICAL = [
    "- 2026-12-15, quiet machine (load average 0.7–1.1): 10 M points before the stitch's triangle-quality pass "
    "was chunked and its border peeling restricted to slivers: command wall 38.43 s, stitch 31.88 s, CPU 38.86 s, "
    "peak RSS 4 484 MB (after those changes, the same day: 29.01 s, 22.51 s, 29.47 s, 3 256 MB). Triangle alone: "
    "5.8 s at 5 M points, 2.1 s at 2 M.",
    "- 2026-12-12, load average 6–9 (other jobs on the 2-core machine; wall times 2–4× an idle machine's): 5 000 "
    "tiny holes 18.55 s in all (CPU 9.96 s) at load 6.5, and 62.7 s at load 7.5 with the fuzzer running beside "
    "it; 10 M points 170.14 s command wall, stitch 136.47 s, peak RSS 4 685 MB at load 7.5; the stitch alone on "
    "2 M points 14.9 s wall but 6.0 s CPU (Triangle 5.1 s, `_triangle_quality` 3.9 s, the `astype` / reduce "
    "passes 2.8 s).",
]

# parts of the fill in the profile: (label, file name ending, function name)
PROFILE_PARTS = [
    ("biharmonic inpainting (`inpaint_biharmonic_unclipped`: one sparse system per hole)", "biharmonic.py",
     "inpaint_biharmonic_unclipped"),
    ("`patch_measures` (the quadrature)", "contract.py", "patch_measures"),
    ("`_centre_heights`", "biharmonic.py", "_centre_heights"),
    ("`GridSurface` (the spline fit)", "biharmonic.py", "__init__"),
    ("`_check` (with `sane_height_range`: two `lstsq` calls per hole)", "contract.py", "_check"),
]


def _loadavg():
    return os.getloadavg()[0]


def big_scan(n, preview, triangle_alone=True, sampling="grid"):
    from stages.load import write_points_ply

    scanmend = Path(sys.executable).parent / "scanmend"
    load0 = _loadavg()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        pts = cloud(n, sampling)
        src = write_points_ply(Path(tmp) / "big.ply", pts)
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
    t_tri = None
    if triangle_alone:
        import numpy as np
        import triangle

        xy = np.ascontiguousarray(pts[:, :2], dtype=np.float64)
        t0 = time.perf_counter()
        triangle.triangulate({"vertices": xy}, "Qzn")  # the stitch's call (stages/stitch.py triangulate_cloud)
        t_tri = time.perf_counter() - t0
        del xy
    del pts
    r = {"requested": n, "sampling": sampling, "report": report, "wall": wall, "cpu": cpu, "peak_mb": peak_mb,
         "size_mb": size_mb, "t_write": t_write, "preview": preview, "t_triangle": t_tri, "load": (load0, _loadavg())}
    print(f"{report['points_in']:,} points (+{report['points_added']:,}), {len(report['holes'])} holes: wall "
          f"{wall:.2f} s, CPU {cpu:.2f} s, peak {peak_mb:.0f} MB, timings {report['timings']}, Triangle alone "
          f"{t_tri} s", flush=True)
    return r


def tiny(count):
    from pipeline import repair
    from tests.data.make_bad_corpus import tiny_holes

    scan = tiny_holes(count)
    load0 = _loadavg()
    t0, c0 = time.perf_counter(), time.process_time()
    res = repair(scan, method="fill.biharmonic")  # the pipeline's throughput, not fill.auto's cross-validation
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    st = {s: sum(h["status"] == s for h in res.report["holes"]) for s in ("filled", "fallback", "failed", "skipped")}
    r = {"count": count, "points": scan.n_points, "holes": len(res.holes), "status": st,
         "added": res.report["points_added"], "timings": dict(res.report["timings"]), "wall": wall, "cpu": cpu,
         "load": (load0, _loadavg())}
    print(f"{count} tiny holes: {r['holes']} found, {st}, wall {wall:.2f} s, CPU {cpu:.2f} s, "
          f"timings {r['timings']}", flush=True)
    return r


def profile_fill(count):
    """Shares of the fill's time under cProfile, on ``tiny_holes(count)``."""
    from pipeline import repair
    from tests.data.make_bad_corpus import tiny_holes

    scan = tiny_holes(count)
    prof = cProfile.Profile()
    prof.enable()
    repair(scan, method="fill.biharmonic")
    prof.disable()
    stats = pstats.Stats(prof).stats

    def cum(fname, func):
        return sum(v[3] for (f, _, fn), v in stats.items() if f.endswith(fname) and fn == func
                   and ("stages" + os.sep + "fill") in f)

    total = cum("contract.py", "run")  # FillStage.run: every hole's fill with its checks
    parts = [(label, cum(f, fn)) for label, f, fn in PROFILE_PARTS]
    print(f"profile of {count} holes: fill {total:.2f} s, parts {parts}", flush=True)
    return {"count": count, "total": total, "parts": parts}


_SAMPLING = {"grid": "A jittered-grid terrain with 5 disc holes",
             "random": "A Poisson-random cloud over a terrain, 4 holes (bench_detect.py's)",
             "scanlines": "Two swaths of scanlines over a terrain, 3 holes (bench_detect.py's)"}


def _npoints(n):
    return f"{n / 1e6:g} M" if n >= 1e6 else f"{n:,}"


def markdown(t, p, b):
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    L = ["# Robustness at scale (issue 9)", "",
         f"Generated by `benchmarks/bench_robustness.py` on {when}; machine: {os.cpu_count()} cores, Python "
         f"{platform.python_version()}, {platform.platform()}, shared with other jobs (the load average is given "
         "with each part; CPU seconds are the steadier figure).", ""]
    if t:
        tm = t["timings"]
        n = max(t["holes"], 1)
        L += [f"## {t['count']} tiny holes in one scan: `benchmarks/bench_robustness.py --points 0 "
              f"--tiny {t['count']}`",
              "",
              f"`tests/data/make_bad_corpus.tiny_holes({t['count']})`: {t['points']:,} points, one disc hole (radius "
              "2.6 point spacings, 1 to 4 cells) per 10 × 10-spacing block; "
              f"{t['holes']:,} holes found, statuses {t['status']}, +{t['added']:,} points; `fill.biharmonic`, in "
              f"process. Load average {t['load'][0]:.2f} before, {t['load'][1]:.2f} after.", "",
              "| stage | seconds | per hole (ms) |", "|---|---|---|"]
        for k, v in tm.items():
            L.append(f"| {k} | {v:.2f} | {1000 * v / n:.2f} |")
        L += [f"| wall (in process) | {t['wall']:.2f} | |",
              f"| CPU of the process | {t['cpu']:.2f} | |", ""]
        fill_share = tm.get("fill", 0) / tm["total"] if tm.get("total") else float("nan")
        L += [f"The per-hole loop of the fill is {100 * fill_share:.0f} % of the run "
              f"({1000 * tm.get('fill', 0) / n:.2f} "
              f"ms a hole); detect is vectorised (one label, one grouping of points by cell and one sort for the "
              f"2.5D test, plus a light per-hole loop): {1000 * tm.get('detect', 0) / n:.2f} ms a hole; the stitch's "
              f"`hole_samples` / `surface` loop {1000 * tm.get('stitch', 0) / n:.2f} ms a hole. Batching many tiny "
              "holes into one solve would be the next step; it is not done here.", ""]
    if p:
        L += [f"### Where the fill's time goes: cProfile of a {p['count']}-hole scan", "",
              f"Cumulative seconds under the profiler, as a share of the fill stage's `run` over every hole "
              f"({p['total']:.2f} s profiled):", "",
              "| part | share of the fill |", "|---|---|"]
        for label, secs in p["parts"]:
            L.append(f"| {label} | {100 * secs / p['total']:.0f} % |" if p["total"] else f"| {label} | – |")
        L.append("")
    if b:
        rep = b["report"]
        tm = rep["timings"]
        arg = f"{b['requested']:.0e}".replace("e+0", "e")
        opt = "" if b["sampling"] == "grid" else f" --sampling {b['sampling']}"
        L += [f"## {_npoints(b['requested'])} points: `benchmarks/bench_robustness.py --points {arg} --tiny 0{opt}`",
              "",
              f"{_SAMPLING[b['sampling']]}: {rep['points_in']:,} points, written as binary PLY "
              f"({b['size_mb']:.0f} MB, in {b['t_write']:.1f} s), repaired by `scanmend repair --method fill.biharmonic"
              + ("" if b["preview"] else " --set export.preview=false") + "` in a subprocess: "
              f"{len(rep['holes'])} holes, statuses {sorted({h['status'] for h in rep['holes']})}, "
              f"+{rep['points_added']:,} points. Load average {b['load'][0]:.2f} before, {b['load'][1]:.2f} after.",
              "",
              "| stage | seconds |", "|---|---|"]
        for k, v in tm.items():
            L.append(f"| {k} | {v:.2f} |")
        L += [f"| wall (command: start-up, every stage, export) | {b['wall']:.2f} |",
              f"| CPU of the command (user + sys) | {b['cpu']:.2f} |", "",
              f"Peak RSS of the command: {b['peak_mb']:,.0f} MB."]
        if b["t_triangle"] is not None and tm.get("stitch"):
            L += ["", f"The stitch is {100 * tm['stitch'] / tm['total']:.0f} % of the pipeline: it triangulates the "
                  f"whole cloud. Shewchuk's Triangle alone on the same {rep['points_in']:,} points (in this "
                  f"process, after the command) took {b['t_triangle']:.1f} s of its {tm['stitch']:.1f} s: the floor "
                  "of a whole-cloud Delaunay; the rest is vectorised and linear in the number of points (edge "
                  "lengths, angles, the peeling of border slivers), not a per-hole loop."]
        L.append("")
    L += ["## Historical notes (measured once, not re-run by this script)", ""] + HISTORICAL + [""]
    return L


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", default="1e7", help="0 to skip the big scan")
    ap.add_argument("--tiny", type=int, default=5000, help="0 to skip the tiny holes")
    ap.add_argument("--profile", type=int, default=500, help="holes of the profiled fill (0: skip)")
    ap.add_argument("--preview", action="store_true", help="also render the preview of the big scan")
    ap.add_argument("--sampling", default="grid", choices=("grid", "random", "scanlines"),
                    help="how the big scan is sampled")
    ap.add_argument("--no-triangle", action="store_true", help="skip timing Triangle alone on the big scan")
    ap.add_argument("--no-write", action="store_true", help=f"print only, leave {OUT.name} alone")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    t = tiny(args.tiny) if args.tiny else None
    p = profile_fill(args.profile) if args.profile else None
    n = int(float(args.points))
    b = big_scan(n, args.preview, triangle_alone=not args.no_triangle, sampling=args.sampling) if n else None
    lines = markdown(t, p, b)
    print("\n".join(lines))
    if not args.no_write:
        write_before_marker(str(args.out), lines, FUZZ_MARK)
        print(f"wrote {args.out} (up to {FUZZ_MARK})")


if __name__ == "__main__":
    main()
