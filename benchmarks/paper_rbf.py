"""Reproduce the tables of Fortes, González, Palomares & Pasadas, "Fitting and filling of 3D datasets with volume
constraints using radial basis functions under tension" (seeds/001).

Set-up of the paper: Omega = (0,1)^2, f1 = cos((x-.5)^2+(y-.5)^2) - cos .09, H1 = circle r = 0.3 at (.5,.5),
M random fitting points in Omega - H, N uniformly distributed centres (k x k grid, boundary included), tau = 1,
quadratic polynomial part. Errors on 2000 random points: E_out over Omega - H, E_in over H, E_V = |V - int_H sigma|
with the integral by the paper's Monte Carlo (2000 random points) and by the accurate rule.

Run:  .venv/bin/python benchmarks/paper_rbf.py      (writes benchmarks/results/rbf.md; fixed seeds)
"""

from __future__ import annotations

import math
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from stages.fill.rbf_tension import fit_rbf_tension  # noqa: E402
from stages.fill.regions import Ellipse  # noqa: E402
from results_md import write_before_marker  # noqa: E402

OUT = os.path.join(ROOT, "benchmarks", "results", "rbf.md")
UNIT = (0.0, 1.0, 0.0, 1.0)
VE = math.pi * (math.sin(0.09) - 0.09 * math.cos(0.09))


def f1(p):
    return np.cos((p[:, 0] - 0.5) ** 2 + (p[:, 1] - 0.5) ** 2) - np.cos(0.09)


def disc(R):
    return Ellipse(center=(0.5, 0.5), semi_axes=(R, R))


def v_exact(R):
    return math.pi * (math.sin(R * R) - R * R * math.cos(0.09))


def sample_out(rng, hole, m):
    out = np.empty((0, 2))
    while len(out) < m:
        p = rng.random((2 * m + 100, 2))
        out = np.concatenate([out, p[~hole.contains(p)]])
    return out[:m]


def sample_in(rng, hole, m):
    x0, x1, y0, y1 = hole.bounds
    out = np.empty((0, 2))
    while len(out) < m:
        p = np.stack([rng.uniform(x0, x1, 4 * m), rng.uniform(y0, y1, 4 * m)], 1)
        out = np.concatenate([out, p[hole.contains(p)]])
    return out[:m]


class Case:
    """Fixed random sets for one (f, hole, M): data, 2000 test points out, 2000 MC points in."""

    def __init__(self, f, hole, M, seed=0):
        rng = np.random.default_rng(seed)
        self.f, self.hole = f, hole
        self.xy = sample_out(rng, hole, M)
        self.z = f(self.xy)
        self.c_out = sample_out(rng, hole, 2000)
        self.d_in = sample_in(rng, hole, 2000)
        self.f_out = f(self.c_out)
        self.f_in = f(self.d_in)

    def run(self, *, centers=5, tau=1.0, lam=(1e3, 1e-11, 1e-11), V=VE, kernel="reduced"):
        t = time.perf_counter()
        s = fit_rbf_tension(self.xy, self.z, self.hole, domain=UNIT, centers=centers, tau=tau, smoothing=lam,
                            volume=V, kernel=kernel)
        dt = time.perf_counter() - t
        e_out = s(self.c_out) - self.f_out
        e_in = s(self.d_in) - self.f_in
        mc = self.hole.area * np.mean(s(self.d_in))
        Vref = V if V is not None else VE
        return {
            "Eout_abs": float(np.sqrt(np.mean(e_out**2))),
            "Eout_rel": float(np.sqrt(np.sum(e_out**2) / np.sum(self.f_out**2))),
            "Ein_rel": float(np.sqrt(np.sum(e_in**2) / np.sum(self.f_in**2))),
            "EV_mc": abs(Vref - mc), "EV_acc": abs(Vref - s.hole_volume), "vol": s.hole_volume,
            "cond": s.condition, "solver": s.solver, "t": dt,
        }


def verdict(ours, paper, tol=0.10):
    r = ours / paper
    if abs(r - 1) <= tol:
        return "yes"
    if 1 / 3 <= r <= 3:
        return "order"
    return "no"


def e(x):
    return f"{x:.3e}"


# ------------------------------------------------------------------------------------------- paper values
T1 = [  # V, l0, l1, l2, Eout, EV
    ("V^e", 0, 1e-11, 1e-11, 1.5697e-4, 1.2239e-3), ("V^e", 1e3, 1e-11, 1e-11, 2.4315e-4, 6.2725e-5),
    (1e-2, 1e3, 1e-11, 1e-11, 1.1757e-3, 3.6638e-4), (-5e-3, 1e3, 1e-11, 1e-11, 1.0406e-3, 3.3040e-4),
    ("V^e", 1e3, 1e3, 1e3, 1.9989e-2, 7.0278e-3), ("V^e", 1e3, 1e3, 1e-3, 1.8353e-2, 6.5112e-3),
    ("V^e", 1e3, 1e3, 1e-11, 1.8353e-2, 6.5112e-3), ("V^e", 1e3, 1e-3, 1e3, 1.9971e-2, 7.0199e-3),
    ("V^e", 1e3, 1e-3, 1e-3, 2.4036e-4, 1.4467e-4), ("V^e", 1e3, 1e-3, 1e-11, 2.3462e-4, 1.4233e-4),
    ("V^e", 1e3, 1e-11, 1e3, 1.9970e-2, 7.0199e-3), ("V^e", 1e3, 1e-11, 1e-3, 2.4022e-4, 1.4496e-4),
    ("V^e", 1e3, 1e-11, 1e-11, 2.3464e-4, 1.4576e-4), ("V^e", 1e-3, 1e-11, 1e-11, 1.5179e-4, 1.2565e-3),
    ("V^e", 1, 1e-11, 1e-11, 1.5176e-4, 1.2472e-3), ("V^e", 1e3, 1e-11, 1e-11, 2.3464e-4, 1.4576e-4),
    ("V^e", 1e6, 1e-11, 1e-11, 2.5229e-4, 7.2390e-7), ("V^e", 1e9, 1e-11, 1e-11, 2.5234e-4, 8.9753e-6),
]
T2_M = [(500, 2.9856e-4, 2.9601e-5), (1500, 2.5657e-4, 5.6449e-5), (2500, 2.4738e-4, 8.7719e-5),
        (5000, 2.3464e-4, 1.4576e-4), (10000, 2.2211e-4, 2.5092e-4)]
T2_N = [(16, 4.9390e-4, 6.1590e-4), (25, 2.3464e-4, 1.4576e-4), (36, 1.6842e-4, 9.5893e-5),
        (49, 9.1406e-5, 2.2702e-5)]
T2_R = [(0.4, -1.0754e-4, 4.6544e-4, 6.1590e-4), (0.3, 7.6279e-4, 2.3464e-4, 1.4576e-4),
        (0.2, 4.7509e-4, 2.2362e-4, 9.7961e-5), (0.1, 1.2663e-4, 2.7119e-4, 5.5636e-5),
        (0.05, 3.1779e-5, 2.8677e-4, 2.9529e-6)]
T3 = {  # tau: [(M, Eout, EV)]
    0.01: [(500, 5.4992e-3, 2.6721e-3), (5000, 4.2032e-3, 4.3198e-3), (10000, 4.3596e-3, 4.2582e-3)],
    0.1: [(500, 4.23562e-4, 3.3476e-5), (5000, 5.8219e-4, 2.0711e-4), (10000, 5.4637e-4, 2.2105e-4)],
    1: [(500, 1.2667e-4, 1.1275e-6), (5000, 9.4148e-5, 8.1315e-6), (10000, 1.2860e-4, 1.5188e-5)],
    10: [(500, 7.6448e-4, 1.6968e-6), (5000, 2.2409e-4, 2.2457e-5), (10000, 2.0132e-4, 1.0202e-5)],
    100: [(500, 6.2868e-4, 2.7189e-6), (5000, 3.6728e-4, 2.3190e-5), (10000, 3.5515e-4, 6.5796e-5)],
}


# ----------------------------------------------------------------------------------------- Table 4 set-up
def f2(p):  # Franke as printed (x, y swapped w.r.t. the standard one), last exponent corrected
    x, y = p[:, 0], p[:, 1]
    return (0.75 * np.exp(-((9 * y - 2) ** 2 + (9 * x - 2) ** 2) / 4)
            + 0.75 * np.exp(-(9 * y + 1) ** 2 / 49 - (9 * x + 1) / 10)
            + 0.5 * np.exp(-((9 * y - 7) ** 2 + (9 * x - 3) ** 2) / 4)
            - 0.2 * np.exp(-(9 * y - 4) ** 2 - (9 * x - 7) ** 2))


def f3(p):
    return np.sqrt(np.maximum(0.25 - (p[:, 0] - 0.5) ** 2 - (p[:, 1] - 0.5) ** 2, 0.0))


def f4(p):
    return np.sin(2 * np.pi**2 * (p[:, 0] - 0.5) * (p[:, 1] - 0.5))


def f5(p):
    return p[:, 1] / 2 * np.cos(4 * (p[:, 0] ** 2 + p[:, 1] - 1)) ** 4


T4 = [  # name, f, hole, lambda, paper order of E_in
    ("cosine f1", f1, disc(0.3), (1e3, 1e-9, 1e-10), None),
    ("Franke f2", f2, Ellipse(center=(0.4, 0.6), semi_axes=(0.25 / math.sqrt(0.5), 0.25 / math.sqrt(0.7))),
     (1e3, 1e-7, 1e-8), 1e-3),
    ("semisphere f3 (H3 assumed r=0.2)", f3, disc(0.2), (1e3, 1e-9, 1e-10), 1e-3),
    ("sinusoid f4", f4, Ellipse(center=(0.5, 0.5), semi_axes=(0.35, 0.25)), (1e2, 1e-7, 1e-7), 1e-5),
    ("Nielson f5", f5, Ellipse(center=(0.6, 0.6), semi_axes=(0.15, 0.15)), (1e3, 1e-9, 1e-10), 1e-3),
]


def random_centers(n, seed):
    return np.random.default_rng(1000 + seed).random((n, 2))


def main():
    t_start = time.perf_counter()
    lines = ["# RBF under tension with a volume constraint (seeds/001) — reproduction", "",
             "Generated by `benchmarks/paper_rbf.py` (fixed seeds; data seed 0).  Set-up: Ω = (0,1)², f₁, H₁ "
             "(circle r = 0.3 at (.5,.5)), M random points in Ω − H, N = k×k uniform centres including the "
             "boundary, τ = 1, quadratic polynomial part, reduced kernel unless stated.  "
             "`E_out abs` = RMSE over 2000 random points of Ω − H, `E_out rel` = the same divided by the rms of f₁ "
             "there (the paper's printed formula), `E_V mc` = |V − μ(H)·mean σ(ξᵢ)| over 2000 random ξᵢ ∈ H "
             "(the paper's estimator), `E_V acc` = |V − ∫_H σ| by the accurate rule.  Verdict compares our "
             "absolute E_out with the paper's E_out: *yes* within 10 %, *order* within a factor 3, *no* otherwise.",
             ""]
    print(f"V^e = {VE:.6e}")
    base = Case(f1, disc(0.3), 5000, seed=0)
    rms_out = float(np.sqrt(np.mean(base.f_out**2)))

    # ---------------------------------------------------------------- Table 1
    lines += ["## Table 1 — f₁, H₁, M = 5000, N = 25, τ = 1", "",
              f"rms of f₁ over Ω − H₁ = {rms_out:.4f}; the paper's E_out values match our *absolute* RMSE, so "
              "the paper reports absolute, not relative, errors.  `rand. ctr` = E_out abs with 25 random centres "
              "(median of 3 layouts), to test the design note's claim that the paper's layout was not a "
              "boundary-including grid.", "",
              "| # | V | λ₀ | λ₁ | λ₂ | E_out paper | E_out abs | E_out rel | E_V paper | E_V mc | E_V acc | "
              "rand. ctr E_out | verdict E_out | verdict E_V |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    hdr = f"{'#':>2} {'V':>7} {'l0':>6} {'l1':>6} {'l2':>6} | {'Eout pap':>9} {'Eout abs':>9} {'Eout rel':>9} | " \
          f"{'EV pap':>9} {'EV mc':>9} {'EV acc':>9} | {'rand ctr':>9}"
    print("\nTable 1\n" + hdr)
    t1_verdicts = []
    for i, (V, l0, l1, l2, pe, pv) in enumerate(T1, 1):
        Vv = VE if V == "V^e" else V
        vol = None if l0 == 0 else Vv
        r = base.run(lam=(l0, l1, l2), V=vol)
        # E_V is w.r.t. the row's V (for l0 = 0, V^e is only the reference: the fit has no volume term)
        rc = float(np.median([base.run(centers=random_centers(25, s), lam=(l0, l1, l2), V=vol)["Eout_abs"]
                              for s in range(3)]))
        v1, v2 = verdict(r["Eout_abs"], pe), verdict(r["EV_mc"], pv)
        t1_verdicts.append((i, l0, l1, l2, v1, v2, r, rc, pe, pv))
        Vs = "V^e" if V == "V^e" else f"{V:g}"
        print(f"{i:>2} {Vs:>7} {l0:>6g} {l1:>6g} {l2:>6g} | {e(pe)} {e(r['Eout_abs'])} {e(r['Eout_rel'])} | "
              f"{e(pv)} {e(r['EV_mc'])} {e(r['EV_acc'])} | {e(rc)}  {v1}/{v2}")
        lines.append(f"| {i} | {Vs} | {l0:g} | {l1:g} | {l2:g} | {e(pe)} | {e(r['Eout_abs'])} | "
                     f"{e(r['Eout_rel'])} | {e(pv)} | {e(r['EV_mc'])} | {e(r['EV_acc'])} | {e(rc)} | {v1} | {v2} |")

    # ---------------------------------------------------------------- Table 2
    lines += ["", "## Table 2 — λ = (10³, 10⁻¹¹, 10⁻¹¹), V = ∫_H f₁", "",
              "| sweep | M | N | R | V | E_out paper | E_out abs | E_out rel | E_V paper | E_V mc | E_V acc | "
              "rand. ctr E_out |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    print("\nTable 2")
    t2 = []
    for M, pe, pv in T2_M:
        c = base if M == 5000 else Case(f1, disc(0.3), M, seed=0)
        r = c.run()
        rc = float(np.median([c.run(centers=random_centers(25, s))["Eout_abs"] for s in range(3)]))
        t2.append(("M", M, 25, 0.3, VE, pe, pv, r, rc))
    for N, pe, pv in T2_N:
        k = int(round(math.sqrt(N)))
        r = base.run(centers=k)
        rc = float(np.median([base.run(centers=random_centers(N, s))["Eout_abs"] for s in range(3)]))
        t2.append(("N", 5000, N, 0.3, VE, pe, pv, r, rc))
    for R, Vp, pe, pv in T2_R:
        c = base if R == 0.3 else Case(f1, disc(R), 5000, seed=0)
        r = c.run(V=v_exact(R))
        rc = float(np.median([c.run(centers=random_centers(25, s), V=v_exact(R))["Eout_abs"] for s in range(3)]))
        t2.append(("R", 5000, 25, R, v_exact(R), pe, pv, r, rc))
        print(f"  R={R}: V exact {v_exact(R):.4e} (paper {Vp:.4e})")
    for sw, M, N, R, V, pe, pv, r, rc in t2:
        print(f"  {sw} M={M:>5} N={N:>2} R={R:<4} | {e(pe)} {e(r['Eout_abs'])} {e(r['Eout_rel'])} | {e(pv)} "
              f"{e(r['EV_mc'])} {e(r['EV_acc'])} | {e(rc)}")
        lines.append(f"| {sw} | {M} | {N} | {R} | {V:.4e} | {e(pe)} | {e(r['Eout_abs'])} | {e(r['Eout_rel'])} | "
                     f"{e(pv)} | {e(r['EV_mc'])} | {e(r['EV_acc'])} | {e(rc)} |")

    # ---------------------------------------------------------------- Table 3
    lines += ["", "## Table 3 — N = 49, λ = (10³, 10⁻¹¹, 10⁻¹¹), V = V^e, raw (paper's Φ) and reduced kernel", "",
              "`cond` = 2-norm condition number of the Jacobi-scaled system; `eigh-pinv` marks the fallback "
              "solver (Cholesky refused a numerically singular matrix).", "",
              "| τ | M | E_out paper | raw E_out abs | reduced E_out abs | E_V paper | raw E_V mc | reduced E_V mc | "
              "reduced E_V acc | raw cond | reduced cond | verdict raw |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    print("\nTable 3")
    cases3 = {M: (base if M == 5000 else Case(f1, disc(0.3), M, seed=0)) for M in (500, 5000, 10000)}
    t3 = []
    for tau, rows in T3.items():
        for M, pe, pv in rows:
            rr = cases3[M].run(centers=7, tau=tau, kernel="raw")
            rd = cases3[M].run(centers=7, tau=tau, kernel="reduced")
            v = verdict(rr["Eout_abs"], pe)
            t3.append((tau, M, pe, pv, rr, rd, v))
            solver = "" if rr["solver"] == "cholesky" else f" ({rr['solver']})"
            print(f"  tau={tau:<5} M={M:>5} | {e(pe)} raw {e(rr['Eout_abs'])} red {e(rd['Eout_abs'])} | {e(pv)} "
                  f"raw {e(rr['EV_mc'])} red {e(rd['EV_mc'])} {e(rd['EV_acc'])} | cond {rr['cond']:.1e}{solver} "
                  f"{rd['cond']:.1e}  {v}")
            lines.append(f"| {tau:g} | {M} | {e(pe)} | {e(rr['Eout_abs'])} | {e(rd['Eout_abs'])} | {e(pv)} | "
                         f"{e(rr['EV_mc'])} | {e(rd['EV_mc'])} | {e(rd['EV_acc'])} | {rr['cond']:.1e}{solver} | "
                         f"{rd['cond']:.1e} | {v} |")

    # ---------------------------------------------------------------- Table 4
    lines += ["", "## Table 4 — relative E_in of the experiments (M = 1500, N = 25, τ = 1, V = V^e)", "",
              "Experiments 1–5 with their λ.  f₂ is the printed Franke function with the last exponent corrected "
              "(−(9y−4)² − (9x−7)²); H₃ is not given in the paper, we assume a circle r = 0.2 at (.5,.5); f₄'s "
              "exact volume is 0 by symmetry (the paper replaces it by a close value).  The last two columns try "
              "N = 49 and N = 100 to see whether a larger space closes the gap.", "",
              "| experiment | λ | paper E_in order | E_in N=25 | E_out rel N=25 | E_in N=49 | E_in N=100 |",
              "|---|---|---|---|---|---|---|"]
    print("\nTable 4")
    t4 = []
    for name, f, hole, lam, porder in T4:
        c = Case(f, hole, 1500, seed=0)
        p, w = hole.quadrature()
        V = float(w @ f(p))
        r25 = c.run(centers=5, lam=lam, V=V)
        r49 = c.run(centers=7, lam=lam, V=V)
        r100 = c.run(centers=10, lam=lam, V=V)
        t4.append((name, porder, r25, r49, r100))
        ps = "—" if porder is None else f"1e{int(round(math.log10(porder)))}"
        print(f"  {name:<34} paper {ps:>5} | E_in {e(r25['Ein_rel'])} (N=49 {e(r49['Ein_rel'])}, "
              f"N=100 {e(r100['Ein_rel'])}) E_out rel {e(r25['Eout_rel'])}")
        lines.append(f"| {name} | {lam} | {ps} | {e(r25['Ein_rel'])} | {e(r25['Eout_rel'])} | "
                     f"{e(r49['Ein_rel'])} | {e(r100['Ein_rel'])} |")

    # ---------------------------------------------------------------- findings
    strong = [v for v in t1_verdicts if v[2] >= 1e3 or v[3] >= 1e3]
    weak = [v for v in t1_verdicts if not (v[2] >= 1e3 or v[3] >= 1e3)]
    weak = [v for v in weak if v[0] not in (3, 4)]  # rows 3-4 (V far from V^e) are discussed separately
    ratio_weak = [v[8] / v[6]["Eout_abs"] for v in weak]
    ratio_rand = [v[8] / v[7] for v in weak]
    t3_low = [x for x in t3 if x[0] == 0.01]
    qp, qw = disc(0.3).quadrature()
    qerr = abs(qw @ f1(qp) - VE) / VE
    mc_se = float(base.hole.area * np.std(base.f_in) / np.sqrt(len(base.f_in)))
    lines += ["", "## What reproduces and what does not", "",
              f"* **V^e** = {VE:.6e} (paper 7.6279e-4); the Ellipse rule reaches it to {qerr:.1e} relative "
              "(tests assert ≤ 1e-10).",
              "* **E_out is absolute.** Every reproducing row matches our absolute RMSE; the relative one is "
              f"{1 / rms_out:.0f}× larger (rms f₁ on Ω − H₁ = {rms_out:.4f}).",
              "* **Table 1, strongly smoothed rows (λ₁ or λ₂ = 10³), rows "
              + ", ".join(str(v[0]) for v in strong) + ": reproduce** — E_out verdicts "
              + ", ".join(v[4] for v in strong) + "; E_V verdicts " + ", ".join(v[5] for v in strong)
              + ".  Here the smoothing dominates and the fit no longer depends on the centre layout.",
              "* **Table 1, weakly smoothed rows (λ₁, λ₂ ≤ 10⁻³), rows "
              + ", ".join(str(v[0]) for v in weak) + ": do not reproduce** — the paper's E_out is "
              f"{min(ratio_weak):.1f}–{max(ratio_weak):.1f}× *larger* than ours with the boundary-including "
              f"5×5 grid; with 25 random centres the ratio paper/ours drops to {min(ratio_rand):.1f}–"
              f"{max(ratio_rand):.1f}.  The paper's \"uniformly distributed centers\" is ambiguous and the accuracy "
              "of these rows is set by the layout, not by the method.  The paper's E_V of these rows (up to 1.2e-3, "
              "more than V^e itself at λ₀ = 0) is far above ours (≤ 1.2e-5) for the same reason.  The qualitative "
              "statements hold: E_V falls as λ₀ grows (rows 14–17: E_V acc "
              + " → ".join(e(v[6]["EV_acc"]) for v in t1_verdicts[13:17]) + "), and a V far from V^e raises "
              "E_out (rows 3–4; these two rows match the paper within a factor 3).",
              f"* **E_V by Monte Carlo has a floor**: the standard error of the paper's 2000-point estimator is "
              f"{mc_se:.1e} here, so `E_V mc` cannot resolve rows 2, 13, 16–18 (E_V acc 3e-7 … 3e-13).  "
              "The paper's row 17 (7.2e-7) is below that floor, and its rise at λ₀ = 10⁹ (8.98e-6) is not seen "
              "with the accurate rule (ours " + e(t1_verdicts[16][6]["EV_acc"]) + " → "
              + e(t1_verdicts[17][6]["EV_acc"]) + "): with the reduced kernel the system stays solvable.",
              "* **Table 2**: E_out falls with N as in the paper (" + " → ".join(
                  e(x[7]["Eout_abs"]) for x in t2 if x[0] == "N") + "), and E_V rises with M as in the paper "
              "(λ₀ fixed while the data term grows ∝ M; E_V acc " + " → ".join(
                  e(x[7]["EV_acc"]) for x in t2 if x[0] == "M") + ").  Our E_out does not fall with M (it is "
              "the space's approximation error, ~1.5e-5, not a data error) and E_V shows no trend with R at our "
              "levels; the paper's values are 1–2 orders above ours throughout (layout, as in Table 1).",
              "* **Table 3**: with the raw kernel at τ = 0.01 our E_out is "
              + ", ".join(e(x[4]["Eout_abs"]) for x in t3_low) + " vs the paper's "
              + ", ".join(e(x[2]) for x in t3_low) + " (M = 500/5000/10000): those rows **reproduce, as "
              "rounding noise** — the raw system is numerically singular (its smallest eigenvalue is ≤ 0 in "
              "double precision, Cholesky refuses it; τ = 0.1 is the same, within a factor 3).  The reduced "
              "kernel spans the same space and gives " + ", ".join(e(x[5]["Eout_abs"]) for x in t3_low)
              + ".  The paper's conclusion that τ = 1 is best is a conditioning artefact: with the reduced "
              "kernel E_out (M = 5000) is " + ", ".join(
                  f"{x[0]:g}: {e(x[5]['Eout_abs'])}" for x in t3 if x[1] == 5000) + " — smallest for small τ, "
              "growing for τ ≥ 10 (the kernel tends to the cone −r/(2τ²)).  Raw and reduced agree to all printed "
              "digits for τ ≥ 1.  The τ ≥ 1 rows do not reproduce (layout, as in Table 1).",
              "* **Table 4 does not reproduce**: with N = 25 centres on the whole unit square E_in is "
              + ", ".join(f"{x[0].split()[0]} {e(x[2]['Ein_rel'])}" for x in t4)
              + " against the paper's orders 1e-3…1e-5.  N = 49 or 100 does not fix it (E_in changes "
              "non-monotonically): the coefficients of centres inside the hole are constrained by smoothing "
              "alone.  The paper's Table 4 orders are not supported by its own set-up.", "",
              f"Total run time {time.perf_counter() - t_start:.0f} s.", ""]
    write_before_marker(OUT, lines, "<!-- bench_rbf -->")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
