"""Held-out DEM holes: is "no worse than the best peer on every hole" a bound any method can meet? (issue 15)

The fidelity suite's DEM holes are few (8) and were seen while fill.kriging and fill.auto were designed. This
benchmark cuts fresh holes at random spots of the same two real DEMs, drawn from a seeded generator (discs and
ellipses of several sizes, on valid data, apart from each other), in three forms: matplotlib's Jacksboro DEM as
jittered points with noise ("jd", as the fidelity case ``jacksboro_dem``), the same DEM as exact points on its nodes
("jg", as ``jacksboro_grid``) and the topobathy DEM ("tb"). Every hole is filled by scanmend's fills and by the
peers exactly as ``fidelity.py`` runs them (its cases, cuts, detection, methods and metric: the in-hole RMSE at
the centres of the cut cells).

Two tables answer the question. Per method, its RMSE over the best peer's, hole by hole (geometric mean, median,
share of holes at most 1.0 and 1.1, worst); and each peer scored the same way against the best of the *other*
peers: the share of holes on which even the peer that wins most often is no worse than every other peer. On rough
terrain the methods' errors scatter about their expectations, so the best of several peers on one hole is a
minimum over draws; no method meets a per-hole bound against it on every hole.

Run:  .venv/bin/python benchmarks/heldout_dem.py [--rounds 4] [--seed 7] [--out benchmarks/results]
Writes ``heldout_dem.md`` into ``--out``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

import fidelity as F  # noqa: E402

#: blends scored after the runs: fill.kriging's heights weighed with another method's, (partner, kriging's weight)
BLENDS = [(m, w) for m in ("fill.biharmonic", "fill.plateau", "fill.idw", "scipy RBF tps k=64", "gdal fillnodata")
          for w in (0.5, 0.7)]

#: scanmend's fills and the peers compared (fidelity.py's names); the oracles and the constrained Powell-Sabin
#: variants are left out (the question is about what a user runs)
METHODS = ("fill.auto", "fill.kriging", "fill.biharmonic", "fill.plateau", "fill.idw", "fill.rbf_tension",
           "fill.powell_sabin", "gdal fillnodata", "skimage inpaint_biharmonic", "scipy CloughTocher",
           "scipy RBF tps k=64")
HOLES_PER_CASE = {"jd": 4, "jg": 4, "tb": 2}


def sources():
    """(tag, raster, dx, dy, raster_case options, hole size ranges as fractions of the shorter side)."""
    import matplotlib.cbook as cbook

    dem = cbook.get_sample_data("jacksboro_fault_dem.npz")["elevation"]
    tb = cbook.get_sample_data("topobathy.npz")["topo"]
    small = {"disc": (0.012, 0.07), "ellipse": (0.03, 0.12)}
    return [("jd", dem, 90.0, 90.0, {"noise": 0.5}, small),
            ("jg", dem, 90.0, 90.0, {"noise": 0.0, "exact": True}, small),
            ("tb", tb, 2400.0, 3700.0, {"noise": 2.0}, {"disc": (0.05, 0.2), "ellipse": (0.1, 0.25)})]


def random_holes(rng, valid, xy_of, bounds, sizes, count, tries=30):
    """Up to ``count`` hole specs at random spots (60 % discs, 40 % ellipses of axis ratio 0.3-0.7 at any angle),
    each grown by 0.03 of the footprint on valid data and apart from the others (``fidelity._valid_spots``)."""
    specs = []
    for _ in range(tries):
        fx, fy = rng.uniform(0.1, 0.9, 2)
        if rng.random() < 0.6:
            r = rng.uniform(*sizes["disc"])
            specs.append((f"disc r {r:.3f} at ({fx:.2f}, {fy:.2f})", ("disc", fx, fy, r)))
        else:
            a = rng.uniform(*sizes["ellipse"])
            b = a * rng.uniform(0.3, 0.7)
            ang = rng.uniform(-90, 90)
            specs.append((f"ellipse {a:.2f}×{b:.2f} @{ang:.0f}° at ({fx:.2f}, {fy:.2f})",
                          ("ellipse", fx, fy, a, b, ang)))
    return F._valid_spots(valid, specs, bounds, xy_of, 0.03)[:count]


def run(rounds, seed, log=print):
    """Every round cuts fresh holes in each source; returns fidelity.py's result rows."""
    table = F.method_table()
    methods = {k: table[k] for k in METHODS if k in table}
    rng = np.random.default_rng(seed)
    rows = []
    for rnd in range(rounds):
        for tag, raster, dx, dy, opts, sizes in sources():
            ny, nx = raster.shape
            gx, gy = np.meshgrid(np.arange(nx) * dx, np.arange(ny) * dy)
            bounds = (0.0, (nx - 1) * dx, 0.0, (ny - 1) * dy)
            holes = random_holes(rng, np.isfinite(raster).ravel(), (gx.ravel(), gy.ravel()), bounds, sizes,
                                 HOLES_PER_CASE[tag])
            case = F.raster_case(f"{tag}{rnd}", "dem", raster, dx, dy, holes, seed=rnd, **opts)
            _, ehs, r = F.run_case(case, methods, log=lambda *a: None)
            truth = {eh.label: eh.truth for eh in ehs if eh is not None}
            for row in r:
                row["_truth"] = truth.get(row["hole"])
            rows += r
            log(f"{case.name}: {len(holes)} holes", flush=True)
    return rows


def per_hole(rows):
    """{(case, hole): {method: RMSE}} of the methods that filled it."""
    by = defaultdict(dict)
    for r in rows:
        if "rmse" in r:
            by[(r["case"], r["hole"])][r["method"]] = r["rmse"]
    return by


def peer_rmse(got):
    """The peers' RMSEs among a hole's ``{method: RMSE}``."""
    return {m: v for m, v in got.items() if F.is_peer(m)}


def ratios(by):
    """From :func:`per_hole`: {method: [its RMSE / the best peer's, per hole]} and {peer: [its RMSE / the best other
    peer's]}, over the holes with at least two peers."""
    ours, peers = defaultdict(list), defaultdict(list)
    for got in by.values():
        peer = peer_rmse(got)
        if len(peer) < 2:
            continue
        best = min(peer.values())
        for m, v in got.items():
            if not F.is_peer(m):
                ours[m].append(v / best)
        for m, v in peer.items():
            peers[m].append(v / min(w for n, w in peer.items() if n != m))
    return ours, peers


def blend_ratios(rows, by):
    """{(partner, weight): [RMSE of weight x fill.kriging + (1 - weight) x partner / the best peer's, per hole]}
    (``by``: :func:`per_hole` of ``rows``)."""
    z = defaultdict(dict)
    for r in rows:
        if "rmse" in r and "_z" in r:
            z[(r["case"], r["hole"])][r["method"]] = (r["_z"], r["_truth"])
    best = {k: min(peer_rmse(got).values()) for k, got in by.items() if peer_rmse(got)}
    out = defaultdict(list)
    for k, got in z.items():
        if k not in best or "fill.kriging" not in got:
            continue
        zk, truth = got["fill.kriging"]
        for partner, w in BLENDS:
            if partner in got:
                mix = w * zk + (1 - w) * got[partner][0]
                out[(partner, w)].append(float(np.sqrt(np.mean((mix - truth) ** 2))) / best[k])
    return out


def stats_row(name, r):
    a = np.asarray(r, dtype=float)
    return (f"| {name} | {len(a)} | {np.exp(np.mean(np.log(a))):.3f} | {np.median(a):.3f} | "
            f"{np.mean(a <= 1.0) * 100:.0f} % | {np.mean(a <= 1.1) * 100:.0f} % | {a.max():.2f} |")


def markdown(rows, seconds, load, rounds, seed):
    by = per_hole(rows)
    ours, peers = ratios(by)
    head = ["| method | holes | geometric mean | median | ≤ 1.0 | ≤ 1.1 | worst |", "|---|---|---|---|---|---|---|"]
    L = ["# Held-out DEM holes — the per-hole bound against the best peer", "",
         f"Generated by `benchmarks/heldout_dem.py --rounds {rounds} --seed {seed}` on "
         f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} in {seconds:.0f} s (load average {load[0]:.1f} at "
         f"the start, {load[1]:.1f} at the end). {len(by)} holes cut at random spots of matplotlib's Jacksboro DEM "
         "(jd: jittered points, σ = 0.5 m; jg: exact points on its nodes) and the topobathy DEM (tb), filled as "
         "`fidelity.py` fills its cases; the error is the in-hole RMSE at the cut cells' centres.", "",
         "## scanmend's fills: RMSE / the best peer's, per hole", ""] + head
    for m in sorted(ours, key=lambda m: np.mean(np.log(ours[m]))):
        L.append(stats_row(m, ours[m]))
    L += ["", "## Each peer: RMSE / the best of the other peers, per hole", "",
          "The share of holes on which a peer is no worse than every other peer: what a per-hole bound against the "
          "best peer asks of a method.", ""] + head
    for m in sorted(peers, key=lambda m: np.mean(np.log(peers[m]))):
        L.append(stats_row(m, peers[m]))
    L += ["", "## Blends of fill.kriging with another method", "",
          "Scored after the runs on the same holes: the heights w × fill.kriging's + (1 − w) × the other's.",
          ""] + head
    for (partner, w), r in blend_ratios(rows, by).items():
        L.append(stats_row(f"{w:g} fill.kriging + {1 - w:g} {partner}", r))
    L += ["", "## Per source", "", "| source | holes | fill.auto geometric mean | ≤ 1.0 | fill.kriging geometric "
          "mean | ≤ 1.0 |", "|---|---|---|---|---|---|"]
    for tag in HOLES_PER_CASE:
        sel = [k for k in by if k[0].startswith(tag)]
        row = [f"| {tag} | {len(sel)}"]
        for m in ("fill.auto", "fill.kriging"):
            got = [by[k][m] / min(peer_rmse(by[k]).values()) for k in sel if m in by[k]]
            a = np.asarray(got)
            row.append(f"{np.exp(np.mean(np.log(a))):.3f} | {np.mean(a <= 1.0) * 100:.0f} %" if len(a) else "– | –")
        L.append(" | ".join(row) + " |")
    L += ["", "## Per hole", "", "| case | hole | cells | fill.auto chose | fill.auto | fill.kriging | best peer | "
          "best peer's RMSE |", "|---|---|---|---|---|---|---|---|"]
    chose = {(r["case"], r["hole"]): (r.get("params") or {}).get("candidate") for r in rows
             if r["method"] == "fill.auto" and "rmse" in r}
    cells = {(r["case"], r["hole"]): r["cells"] for r in rows}
    for k, got in by.items():
        peer = peer_rmse(got)
        if not peer:
            continue
        bp = min(peer, key=peer.get)
        L.append(f"| {k[0]} | {k[1]} | {cells[k]} | {chose.get(k)} | {got.get('fill.auto', np.nan) / peer[bp]:.3f} | "
                 f"{got.get('fill.kriging', np.nan) / peer[bp]:.3f} | {bp} | {peer[bp]:.4g} |")
    return L


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=4, help="rounds of fresh holes (10 holes a round)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error("--rounds must be >= 1")
    warnings.filterwarnings("ignore")
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    rows = run(args.rounds, args.seed)
    lines = markdown(rows, time.perf_counter() - t0, (load0, os.getloadavg()[0]), args.rounds, args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "heldout_dem.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:40]))
    print(f"wrote {out / 'heldout_dem.md'}")


if __name__ == "__main__":
    main()
