"""``fill.biharmonic``'s ``centre_heights`` against plain cell means, on the holes of the fidelity benchmark; and
which of the two ``fill.auto``'s cross-validation picks when it is given both as candidates.

With ``centre_heights = true`` (the default) a known cell enters the inpainting at its centre height: the cell mean
corrected by the local gradient times the offset of its points' mean from the cell centre; ``false`` inpaints the
plain cell means.  Both run through the stage's own ``run`` on the holes ``fidelity.py`` cuts and detects (same
cases, seeds and error measure: the in-hole RMSE at the centres of the cells that held cut-out points).  For the
``fill.auto`` column a second biharmonic candidate with ``centre_heights = false`` is registered in
``stages.fill.auto.CANDIDATES`` for this run only (it is not one of the stage's candidates).

Run:  .venv/bin/python benchmarks/centre_heights.py [--quick] [--cases a,b] [--out benchmarks/results]
Writes ``centre_heights.md`` into ``--out``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import fidelity as fb  # noqa: E402

CELLS_KEY = "biharmonic_cells"  # the extra fill.auto candidate: fill.biharmonic with plain cell means
METHODS = ("centre heights", "cell means", "fill.auto (both candidates)")
KIND_NAMES = {"synthetic": "synthetic surfaces", "dem": "DEMs", "disparity": "the disparity map",
              "range": "the range scan"}


def method_table():
    from stages.fill import auto

    auto.CANDIDATES.setdefault(CELLS_KEY, ("fill.biharmonic", {"centre_heights": False}))
    return {
        METHODS[0]: fb.scanmend_method("fill.biharmonic", {"centre_heights": True}),
        METHODS[1]: fb.scanmend_method("fill.biharmonic", {"centre_heights": False}),
        METHODS[2]: fb.scanmend_method("fill.auto", {"candidates": ["biharmonic", CELLS_KEY]}),
    }


def compare(cases, log=print):
    """One row per detected hole: both errors, their ratio and fill.auto's choice."""
    methods = method_table()
    out = []
    for case in cases:
        log(f"{case.name}: {len(case.holes)} holes", flush=True)
        _, _, rows = fb.run_case(case, methods, log=lambda *a, **k: None, meshes=False)
        for hole in dict.fromkeys(r["hole"] for r in rows):
            g = {r["method"]: r for r in rows if r["hole"] == hole}
            c, m, a = (g.get(k, {}) for k in METHODS)
            if "rmse" not in c or "rmse" not in m:
                log(f"  {hole}: a fill failed ({c.get('reason') or m.get('reason')})")
                continue
            params = a.get("params") or {}
            choice = params.get("candidate")
            out.append({"case": case.name, "kind": case.kind, "hole": hole, "cells": c["cells"],
                        "centre": c["rmse"], "cells_rmse": m["rmse"], "rel_centre": c["rel"], "rel_cells": m["rel"],
                        "auto": {"biharmonic": "centre heights", CELLS_KEY: "cell means"}.get(choice, choice or "–"),
                        "cv": params.get("cv_rmse") or {}, "auto_status": a.get("status")})
            r = out[-1]
            log(f"  {hole}: centre {r['centre']:.4g}, cells {r['cells_rmse']:.4g}, fill.auto chose {r['auto']}",
                flush=True)
    return out


def _range(vals):
    lo, hi = min(vals), max(vals)
    return f"{lo:.2f}×" if f"{lo:.2f}" == f"{hi:.2f}" else f"{lo:.2f}–{hi:.2f}×"


def _by_kind(rows, ratio):
    parts = []
    for kind in dict.fromkeys(r["kind"] for r in rows):
        mine = [r for r in rows if r["kind"] == kind]
        parts.append(f"{KIND_NAMES.get(kind, kind)}: {len(mine)} hole{'s' * (len(mine) != 1)}, "
                     f"{_range([ratio(r) for r in mine])}")
    return "; ".join(parts)


def summary_lines(rows):
    centre = [r for r in rows if r["centre"] <= r["cells_rmse"]]
    cells = [r for r in rows if r["centre"] > r["cells_rmse"]]
    n = len(rows)
    by_c = _by_kind(centre, lambda r: r["cells_rmse"] / r["centre"]) if centre else ""
    by_m = _by_kind(cells, lambda r: r["centre"] / r["cells_rmse"]) if cells else ""
    lines = [f"- **Centre heights have the lower error on {len(centre)} of {n} holes**"
             + (f" (error of cell means / of centre heights, by kind — {by_c})" if centre else "") + ".",
             f"- **Cell means have the lower error on {len(cells)} of {n} holes**"
             + (f" (error of centre heights / of cell means, by kind — {by_m})" if cells else "") + "."]
    disp = [r for r in rows if r["kind"] == "disparity"]
    if disp:
        win = [r for r in disp if r["centre"] > r["cells_rmse"]]
        ratios = [r["centre"] / r["cells_rmse"] for r in win]
        lines.append(f"- On the disparity holes cell means win on {len(win)} of {len(disp)}"
                     + (f", with {_range(ratios)} lower error." if win else "."))
    chose_c = sum(r["auto"] == "centre heights" for r in rows)
    chose_m = sum(r["auto"] == "cell means" for r in rows)
    right = sum((r["auto"] == "cell means") == (r["centre"] > r["cells_rmse"]) for r in rows)
    lines.append(f"- `fill.auto` given both as candidates chose centre heights on {chose_c} and cell means on "
                 f"{chose_m} of {n} holes; its choice had the lower true error on {right} of {n}"
                 + (f"; it chose cell means on {sum(r['auto'] == 'cell means' for r in cells)} of the {len(cells)} "
                    "holes where they have the lower error" if cells else "") + ".")
    return lines


def write_markdown(path, rows, seconds, load):
    L = ["# `fill.biharmonic`: centre heights against plain cell means (`benchmarks/centre_heights.py`)", "",
         f"Generated by `benchmarks/centre_heights.py` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} in "
         f"{seconds:.0f} s on the shared {os.cpu_count()}-core machine (load average at start {load[0]:.1f}, at end "
         f"{load[1]:.1f}). The holes, seeds and error measure of `benchmarks/fidelity.py`: the in-hole RMSE at the "
         "centres of the cells that held cut-out points. `centre heights` is `fill.biharmonic` with "
         "`centre_heights = true` (the default: a known cell at its centre height, the cell mean corrected by the "
         "local gradient times the offset of its points' mean from the centre), `cell means` with `false`; "
         "`ratio` = the error of cell means / that of centre heights (> 1: centre heights better). `fill.auto` ran "
         f"with the candidates `biharmonic` and `{CELLS_KEY}` (fill.biharmonic with `centre_heights = false`, "
         "registered for this run only); `CV` = its cross-validation errors of the two.", "",
         "## Summary", ""]
    L += summary_lines(rows)
    L += ["", "## Per hole", "",
          "| case | hole | cells | RMSE centre heights | RMSE cell means | ratio | lower error | fill.auto chose | "
          "CV centre / cells |",
          "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        cv = r["cv"]
        cvs = (f"{fb.fmt(cv.get('biharmonic'))} / {fb.fmt(cv.get(CELLS_KEY))}" if cv else
               f"– ({r['auto_status']}, no cross-validation)")
        L.append(f"| {r['case']} | {r['hole']} | {r['cells']} | {fb.fmt(r['centre'])} | {fb.fmt(r['cells_rmse'])} | "
                 f"{r['cells_rmse'] / r['centre']:.3f} | "
                 f"{'centre heights' if r['centre'] <= r['cells_rmse'] else 'cell means'} | {r['auto']} | {cvs} |")
    Path(path).write_text("\n".join(L) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the two small synthetic cases of fidelity.py --quick")
    ap.add_argument("--cases", default="", help="comma-separated case names (default: all)")
    ap.add_argument("--out", default=str(HERE / "results"))
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore")
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    cases = fb.build_cases(quick=args.quick)
    if args.cases:
        want = set(args.cases.split(","))
        cases = [c for c in cases if c.name in want]
    rows = compare(cases)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_markdown(out / "centre_heights.md", rows, time.perf_counter() - t0, (load0, os.getloadavg()[0]))
    print("\n".join(summary_lines(rows)))
    print(f"wrote {out / 'centre_heights.md'} in {time.perf_counter() - t0:.0f} s")
    return rows


if __name__ == "__main__":
    main()
