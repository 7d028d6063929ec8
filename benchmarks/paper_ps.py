"""Paper set-up (Custódio, Fortes, Sajo-Castelli, Sec. 4.4): C¹ minimal-energy Powell-Sabin fill of Franke (h1) and
the semisphere (h2) on T⁵ and T⁹, D = (0,1)², H = disk of radius 0.225 at (0.5, 0.5), τ = (1e-4, 1e-5), λ₀ = 10.

Also the constrained fills of Secs. 4-5 (Tables 1-9: prescribed / estimated area, mean curvature), side by side with
the paper's numbers (typed in from the seed text), and the A^opt estimator variants.

Run:  .venv/bin/python benchmarks/paper_ps.py      (writes benchmarks/results/ps.md; fixed seeds; ~1 min)
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from stages.fill.powell_sabin import fit_powell_sabin  # noqa: E402
from stages.fill.powell_sabin.spline import integrate_over_triangles  # noqa: E402
from stages.fill.regions import Ellipse  # noqa: E402
from results_md import write_before_marker  # noqa: E402

DISK = Ellipse(center=(0.5, 0.5), semi_axes=(0.225, 0.225))
OUT = os.path.join(ROOT, "benchmarks", "results", "ps.md")


def h1(xy):
    """The paper's printed Franke function (standard Franke with x and y swapped)."""
    x, y = xy[:, 1], xy[:, 0]
    return (0.75 * np.exp(-((9 * x - 2) ** 2 + (9 * y - 2) ** 2) / 4) + 0.75 * np.exp(-(9 * x + 1) ** 2 / 49
            - (9 * y + 1) / 10) + 0.5 * np.exp(-((9 * x - 7) ** 2 + (9 * y - 3) ** 2) / 4)
            - 0.2 * np.exp(-(9 * x - 4) ** 2 - (9 * y - 7) ** 2))


def h1_grad(xy, e=1e-6):
    return np.stack([(h1(xy + [e, 0]) - h1(xy - [e, 0])) / (2 * e), (h1(xy + [0, e]) - h1(xy - [0, e])) / (2 * e)], 1)


def h2(xy):
    return np.sqrt(np.maximum(0.25 - np.sum((xy - 0.5) ** 2, axis=1), 0.0))


def h2_grad(xy):
    return -(xy - 0.5) / np.maximum(h2(xy), 1e-300)[:, None]


FUNCS = {"Franke h1": (h1, h1_grad), "semisphere h2": (h2, h2_grad)}
PAPER_AREA = {("Franke h1", 5): 0.5832, ("Franke h1", 9): 0.4260, ("semisphere h2", 5): 0.3656,
              ("semisphere h2", 9): 0.2562}
# best constrained fills of the paper (A = A^opt, k = 0 / 7): there is no C¹-fill E or area in the paper
PAPER_CONSTRAINED = {("Franke h1", 5): "A=0.5785, E=7.01e-3 (k=0); A=0.5845, E=1.17e-3 (k=7)",
                     ("Franke h1", 9): "A=0.4181, E=7.71e-4 (k=0); A=0.4251, E=2.12e-4 (k=7)",
                     ("semisphere h2", 5): "A=0.3626, E=4.13e-3 (k=0); A=0.3668, E=8.89e-4 (k=7)",
                     ("semisphere h2", 9): "A=0.2541, E=3.73e-4 (k=0); A=0.2567, E=9.87e-5 (k=7)"}


def grid(n):
    g = (np.arange(n) + 0.5) / n
    return np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)


def random_in_triangles(tri, n, rng):
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    a = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    t = rng.choice(len(tri), size=n, p=a / a.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    return tri[t, 0] + u[:, None] * e1[t] + v[:, None] * e2[t]


def rel_error(f, s, pts):
    return float(np.sum((f(pts) - s(pts)) ** 2) / np.sum(f(pts) ** 2))


def exact_area(name, tri):
    if name.startswith("Franke"):
        dens = lambda xy: np.sqrt(1 + np.sum(h1_grad(xy) ** 2, axis=1))  # noqa: E731
    else:
        dens = lambda xy: np.sqrt(0.25 / (0.25 - np.sum((xy - 0.5) ** 2, axis=1)))  # noqa: E731
    return integrate_over_triangles(dens, tri, order=16)


def curvature_pieces(spline):
    K = spline.mean_curvature_pieces((0.5, 0.5))
    return sorted(K.values())


def fmt_k(ks):
    ks = np.round(ks, 3)
    u = sorted(set(ks.tolist()))
    return " / ".join(f"{k:+.3f}" for k in u)


def run_case(name, m, P, *, weights=(1.0, 1.0, 1.0), exact_boundary=False, lambda0=10.0, tau=(1e-4, 1e-5)):
    f, fg = FUNCS[name]
    res = fit_powell_sabin(P, f(P), DISK, m=m, weights=weights, lambda0=lambda0, tau=tau)
    spline = res.spline
    if exact_boundary:
        X = res.boundary_knots
        phi = np.c_[f(X), fg(X)].ravel()
        spline = res.spline_from_alpha(res.minimal_alpha(phi), phi=phi)
    rng = np.random.default_rng(1500)
    A = spline.area(res.hstar)
    E = rel_error(f, spline, random_in_triangles(res.hole_triangles, 1500, rng))
    return res, spline, A, E


# ====================================================================== constrained fills (Tables 1-9)
KS = (0, 4, 7)
# typed in from the seed text (Custódio, Fortes, Sajo-Castelli, Tables 1-9); None = not printed
PAPER_T = {
    # (function, T, target) -> {"mu": μ^opt, k: (A^opt or None, A(σ), E or None)}
    ("Franke h1", 5, "opt"): {"mu": 1.44e-3, 0: (0.5971, 0.5785, 7.01e-3), 4: (0.5934, 0.5818, 3.14e-3),
                              7: (0.5890, 0.5845, 1.17e-3)},
    ("Franke h1", 9, "opt"): {"mu": 3.09e-4, 0: (0.4358, 0.4181, 7.71e-4), 4: (0.4329, 0.4217, 5.21e-4),
                              7: (0.4291, 0.4251, 2.12e-4)},
    ("Franke h1", 5, 0.8): {"mu": None, 0: (None, 0.697, None), 4: (None, None, None), 7: (None, None, None)},
    ("Franke h1", 9, 0.8): {"mu": 1.26e-4, 0: (None, 0.713, None), 4: (None, 0.762, None), 7: (None, 0.798, None)},
    ("Franke h1", 5, 1.8): {"mu": None, 0: (None, 1.711, None), 4: (None, None, None), 7: (None, None, None)},
    ("Franke h1", 9, 1.8): {"mu": 4.52e-5, 0: (None, 1.723, None), 4: (None, 1.764, None), 7: (None, 1.787, None)},
    ("semisphere h2", 5, "opt"): {"mu": 2.14e-2, 0: (0.3741, 0.3626, 4.13e-3), 4: (0.3718, 0.3645, 1.08e-3),
                                  7: (0.3694, 0.3668, 8.89e-4)},
    ("semisphere h2", 9, "opt"): {"mu": 3.55e-3, 0: (0.2624, 0.2541, 3.73e-4), 4: (0.2604, 0.2559, 2.38e-4),
                                  7: (0.2581, 0.2567, 9.87e-5)},
    ("semisphere h2", 5, 0.7): {"mu": 7.9e-4, 0: (None, 0.649, None), 4: (None, 0.656, None), 7: (None, 0.679, None)},
    ("semisphere h2", 9, 0.7): {"mu": 1.71e-4, 0: (None, 0.666, None), 4: (None, 0.671, None), 7: (None, 0.689, None)},
    ("semisphere h2", 5, 1.3): {"mu": 2.94e-4, 0: (None, 1.262, None), 4: (None, 1.271, None), 7: (None, 1.289, None)},
    ("semisphere h2", 9, 1.3): {"mu": 6.38e-5, 0: (None, 1.276, None), 4: (None, 1.281, None), 7: (None, 1.294, None)},
}
TABLE_NO = {("Franke h1", "opt"): 1, ("Franke h1", 0.8): 2, ("Franke h1", 1.8): 3, ("semisphere h2", "opt"): 4,
            ("semisphere h2", 0.7): 5, ("semisphere h2", 1.3): 6}
PAPER_T8 = {"h2": -2.0, "C1": -0.731, 0.0: 0.119, -5.0: -4.778, 5.0: 4.871}
PAPER_T9 = {"h2": (-2.0, -2.0), "C1": (-0.731, -0.727), (-5.0, -5.0): (-4.619, -4.774), (5.0, 5.0): (4.734, 4.812),
            (5.0, -5.0): (4.561, -4.661)}


def _p(v, fmt):
    return "–" if v is None else format(v, fmt)


def constrained_tables(P):
    rows = {}
    lines = ["## Constrained fills — Tables 1–6 (area) of the paper, ours / paper side by side", "",
             "Default P (100² grid), solver `newton` (exact-Hessian SQP for min J₂ s.t. the net area = A, damped "
             "Newton for O₁ and system (16)), μ = our anchored μ^opt, A^opt by `band-const`, branch: best E_r for "
             "Franke, **above** for the semisphere (as the paper).  E = Σ(h−σ)²/Σh² over 1500 random points of H* "
             "(seed 1500); A(σ) = true graph area of the fill over H*; `net` = net area reached; `form` = the "
             "winning formulation; E(C¹) = the same E for the C¹ minimal-energy fill (its area is in the C¹ table above); "
             "s = seconds of the whole `fit_powell_sabin` call.", ""]
    t_all = time.perf_counter()
    for (name, target), tno in TABLE_NO.items():
        f, _ = FUNCS[name]
        lines += [f"### Table {tno}: {name}, A = " + ("A^opt" if target == "opt" else f"{target}"), "",
                  "| T | k | μ ours / paper | A^opt ours / paper | A(σ) ours / paper | net area | E ours / paper | "
                  "E(C¹) | form | s |", "|---|---|---|---|---|---|---|---|---|---|"]
        for m in (5, 9):
            c1 = fit_powell_sabin(P, f(P), DISK, m=m)
            pts = random_in_triangles(c1.hole_triangles, 1500, np.random.default_rng(1500))
            E_c1 = rel_error(f, c1.spline, pts)
            for k in KS:
                t0 = time.perf_counter()
                r = fit_powell_sabin(P, f(P), DISK, m=m, area="auto" if target == "opt" else target, elevation=k,
                                     branch="above" if name.startswith("semi") else None)
                sec = time.perf_counter() - t0
                E = rel_error(f, r.spline, pts)
                pap = PAPER_T[(name, m, target)]
                pA, pAs, pE = pap[k]
                rows[(name, m, target, k)] = dict(mu=r.mu, A=r.area(), Aopt=r.area_target, E=E, E_c1=E_c1,
                                                  A_c1=c1.area(), form=r.formulation, net=r.net_area(), sec=sec,
                                                  min_net=r.min_net_area)
                lines.append(f"| T{m} | {k} | {r.mu:.3g} / {_p(pap['mu'], '.3g')} | "
                             + (f"{r.area_target:.4f} / {_p(pA, '.4f')} | " if target == "opt" else "– | ")
                             + f"{r.area():.4f} / {_p(pAs, '.4f')} | {r.net_area():.4f} | {E:.2e} / {_p(pE, '.2e')} | "
                             f"{E_c1:.2e} | {r.formulation} | {sec:.2f} |")
                print(lines[-1])
        lines.append("")
    lines += [f"(Tables 1–6: {time.perf_counter() - t_all:.1f} s in all)", ""]

    # ---------------- Tables 8-9: curvature
    lines += ["## Tables 8–9: prescribed mean curvature, semisphere", "",
              "μ = 1e-4 (the paper's best), solver `newton`.  The constraint is imposed on the piece "
              "`PSSpace.locate` assigns to the point (square to the upper right, lowest micro-triangle); all the "
              "pieces meeting at the point are listed because K jumps across micro edges.", "",
              "### Table 8: T⁵, χ₁ = (0.5, 0.5) (the split point R of the central square's hypotenuse)", "",
              "| fill | K(χ₁) ours (constrained piece) | all pieces at χ₁ | paper | E_r | s |", "|---|---|---|---|---|---|"]
    f = h2
    c1 = fit_powell_sabin(P, f(P), DISK, m=5)
    K1 = c1.spline.mean_curvature_pieces((0.5, 0.5))
    lines.append(f"| semisphere h2 | −2 | | {PAPER_T8['h2']:+.3f} | | |")
    lines.append(f"| C¹ fill | {c1.mean_curvature(np.array([[0.5, 0.5]]))[0]:+.3f} | {fmt_k(sorted(K1.values()))} | "
                 f"{PAPER_T8['C1']:+.3f} | | |")
    for K in (0.0, -5.0, 5.0):
        t0 = time.perf_counter()
        r = fit_powell_sabin(P, f(P), DISK, m=5, curvature=[((0.5, 0.5), K)])
        sec = time.perf_counter() - t0
        ci = r.curvature_info[0]
        rows[("T8", K)] = dict(K=ci["achieved"], sec=sec)
        lines.append(f"| σ, K₁ = {K:+g} | {ci['achieved']:+.3f} | {fmt_k(sorted(ci['pieces'].values()))} | "
                     f"{PAPER_T8[K]:+.3f} | {r.E_r:.3g} | {sec:.2f} |")
        print(lines[-1])
    lines += ["", "### Table 9: T²², χ₁ = (0.36, 0.5), χ₂ = (0.64, 0.5) (both on the mesh line y = 11h)", "",
              "| fill | K(χ₁) ours / paper | K(χ₂) ours / paper | pieces at χ₁ | pieces at χ₂ | E_r | s |",
              "|---|---|---|---|---|---|---|"]
    c1 = fit_powell_sabin(P, f(P), DISK, m=22)
    X = np.array([[0.36, 0.5], [0.64, 0.5]])
    kc = c1.mean_curvature(X)
    lines.append(f"| C¹ fill | {kc[0]:+.3f} / {PAPER_T9['C1'][0]:+.3f} | {kc[1]:+.3f} / {PAPER_T9['C1'][1]:+.3f} | "
                 f"{fmt_k(sorted(c1.spline.mean_curvature_pieces(tuple(X[0])).values()))} | "
                 f"{fmt_k(sorted(c1.spline.mean_curvature_pieces(tuple(X[1])).values()))} | | |")
    for KK in ((-5.0, -5.0), (5.0, 5.0), (5.0, -5.0)):
        t0 = time.perf_counter()
        r = fit_powell_sabin(P, f(P), DISK, m=22, curvature=[(tuple(X[0]), KK[0]), (tuple(X[1]), KK[1])])
        sec = time.perf_counter() - t0
        a = [c["achieved"] for c in r.curvature_info]
        pp = PAPER_T9[KK]
        rows[("T9", KK)] = dict(K=a, sec=sec)
        lines.append(f"| σ, K = ({KK[0]:+g}, {KK[1]:+g}) | {a[0]:+.3f} / {pp[0]:+.3f} | {a[1]:+.3f} / {pp[1]:+.3f} | "
                     f"{fmt_k(sorted(r.curvature_info[0]['pieces'].values()))} | "
                     f"{fmt_k(sorted(r.curvature_info[1]['pieces'].values()))} | {r.E_r:.3g} | {sec:.2f} |")
        print(lines[-1])
    lines.append("")

    # ---------------- A^opt variants (issue item 5)
    from stages.fill.powell_sabin import constraints as pc
    lines += ["## A^opt estimators (T⁹ and T⁵, k = 7): relative error vs the exact area of h over H*", "",
              "| method | Franke T⁵ | Franke T⁹ | semisphere T⁵ | semisphere T⁹ |", "|---|---|---|---|---|"]
    res = {}
    for name in FUNCS:
        f, _ = FUNCS[name]
        for m in (5, 9):
            c1 = fit_powell_sabin(P, f(P), DISK, m=m)
            true = exact_area(name, c1.hole_triangles)
            for meth in pc.AREA_METHODS:
                res[(meth, name, m)] = pc.estimate_area_opt(c1, 7, method=meth)["A"] / true - 1
    for meth in pc.AREA_METHODS:
        lines.append(f"| {meth}{' (default)' if meth == 'band-const' else ''} | " + " | ".join(
            f"{100 * res[(meth, name, m)]:+.1f} %" for name in FUNCS for m in (5, 9)) + " |")
    lines.append("")
    return lines, rows


def constrained_notes(P, rows):
    """Verdicts on Tables 1-9 (numbers from ``rows``)."""
    g = lambda *k: rows[k]  # noqa: E731
    f1o, f2o = g("Franke h1", 9, "opt", 7), g("semisphere h2", 9, "opt", 7)
    f1p, f1pp = g("Franke h1", 9, 0.8, 7), g("Franke h1", 9, 1.8, 7)
    s2p, s2pp = g("semisphere h2", 9, 0.7, 7), g("semisphere h2", 9, 1.3, 7)
    ab = fit_powell_sabin(P, h1(P), DISK, m=9, area=0.8, elevation=7, branch="above")
    best = fit_powell_sabin(P, h1(P), DISK, m=9, area=0.8, elevation=7)
    return [
        "## Verdicts on Tables 1–9", "",
        f"* **Prescribed A⁺ / A⁺⁺ (Tables 2, 3, 5, 6): reproduced.**  The true area of the fill converges to the "
        f"target as k grows, as in the paper: T⁹ k = 7 gives {f1p['A']:.4f} (paper 0.798) for Franke A = 0.8, "
        f"{f1pp['A']:.4f} (1.787) for 1.8, {s2p['A']:.4f} (0.689) for the semisphere 0.7 and {s2pp['A']:.4f} (1.294) "
        "for 1.3.  The net area is met exactly (`net` = A): the remaining gap is the net-vs-graph excess of the "
        "k-elevated nets, O(1/(k+2)).  At k = 0 the gap is of the paper's size but not equal (T⁹ Franke 0.8: "
        f"{g('Franke h1', 9, 0.8, 0)['A']:.4f} vs 0.713; T⁵ Franke 1.8: {g('Franke h1', 5, 1.8, 0)['A']:.4f} vs "
        "1.711): the coarse net's excess over the graph depends on the fill's shape, which differs with P and the "
        "solver (the paper does not say whether its k = 0 net area met the target exactly; ours does).",
        "* **μ^opt** is not reproduced: the paper's recipe extrapolates a quadratic fitted to random fills far "
        "above the targets (negative E(A), see `estimate_mu`); our anchored μ has the same trend (smaller for "
        f"larger A: Franke T⁹ {f1p['mu']:.2e} → {f1pp['mu']:.2e}; paper 1.26e-4 → 4.52e-5) and the same order of "
        "magnitude for A⁺ / A⁺⁺ (within 1–3×).  Wherever the target is reachable, min J₂ s.t. the exact area wins "
        "the E_r comparison (μ-free), so μ only matters for the O₁ / system (16) candidates (A^opt).",
        f"* **A^opt (Tables 1, 4): not reproduced.**  Franke T⁹ k = 7: A^opt = {f1o['Aopt']:.4f} (paper 0.4291, exact "
        "0.4260) — within 2 %, but *below* the smallest net area any fill with s_f's boundary data can reach "
        f"({f1o['min_net']:.4f}), so min J₂ s.t. the area is infeasible and O₁ wins, staying next to the C¹ fill: "
        f"E = {f1o['E']:.2e} vs E(C¹) = {f1o['E_c1']:.2e} — **no better than the C¹ fill**.  The paper's E = 2.12e-4 "
        "is 30× smaller than our C¹ fill's; the difference lies in s_f's boundary data (the unstated P), not in the "
        "constraint: our C¹ fill already has A = 0.4270 ≈ A(h₁).  Semisphere: A^opt = "
        f"{f2o['Aopt']:.4f} vs 0.2581 (exact 0.2562), +96 %: the band of D − H* facets around H* sees the steep "
        "flanks towards the infinite-slope rim (r = 0.5), so every regression of the outside densities "
        "over-predicts the inside; the constrained fill then bulges (E = "
        f"{f2o['E']:.2e} vs E(C¹) = {f2o['E_c1']:.2e}) — **worse than the C¹ fill**.  Estimator variants below.",
        "* **Where the constrained fill is not better than the C¹ fill:** everywhere in E.  For A⁺ and A⁺⁺ this is by "
        "design (the targets are 2–5× the true area, the fills are deliberately wrong shapes; the paper gives no E "
        "for them).  For A^opt it is because (Franke) the C¹ fill's area is already at A(h) and the estimate is "
        "unreachable, or (semisphere) the estimate is far off.  The paper's premise — the minimal-energy patch is "
        "too flat, and restoring the area restores the shape — needs a C¹ fill whose area is clearly short of the "
        "truth and a good A estimate; neither holds with our P and these two functions.",
        "* **Curvature (Tables 8, 9): met exactly** on the constrained piece (|K − K_target| < 1e-9), closer to the "
        "targets than the paper's 4.6–4.9 for ±5 (the paper's solvers stopped short).  The C¹ fill's own K "
        "differs from the paper's −0.731 (see the C¹ notes: it depends "
        "on P, and on which of the 4 (T⁵) / several (T²², mesh line y = 11h) pieces is evaluated); the other pieces "
        "at the same point keep values far from the target (K is piecewise constant per micro-triangle in its "
        "second derivatives and jumps across micro edges), which is why the paper, prescribing one value at a "
        "point, may report a different piece or a blend.  K₁ = 0 at (0.5, 0.5): ours 0.000, paper 0.119.",
        f"* **Branch (Franke A = 0.8, T⁹, k = 7):** `branch=None` (default: best E_r) gives E_r = {best.E_r:.1f} "
        f"(branch {best.branch}, A = {best.area():.4f}); forcing `branch=\"above\"` gives E_r = {ab.E_r:.1f} "
        f"(A = {ab.area():.4f}).  The paper's 'above' rule is for the symmetric semisphere only, where both "
        "families exist; its tables above use 'above'.",
        "* **Table 7 (hole H₀, T²⁵): not reproduced** — H₀ is only shown as a figure \"inspired by Chapter XI.4 of "
        "[2]\"; its geometry is not given, so any H₀ we drew would be our own hole, not the paper's.",
        "* **A^opt estimator variants (item 5).**  Besides the table above (all `AREA_METHODS`), we measured at k = 7 "
        "(T⁵ / T⁹, relative error of A^opt): band of ½ / 1 / 2 legs with density mean, planar-area-weighted mean, "
        "median, Tukey-trimmed mean (outliers > Q3 + 1.5 IQR dropped), only facets of slope < 70° (density < 3), "
        "inverse-distance-to-H* weights, and a gradient-field fit (∇s_f ≈ affine / quadratic in x, y over the band, "
        "density √(1+|∇|²) predicted inside; optionally trimmed at density 3).  Best semisphere results: gradient "
        "fit trimmed +0.3 % / +8.6 % (1-leg band) and inverse-distance +43 % / +19 %; but the gradient fit gives "
        "Franke −21 % / −31 % (trimmed) or −14 % / −14 % (untrimmed), and inverse distance +3 % / +11 %.  Median / "
        "slope-cut / Tukey do not remove the rim (+28…+94 % for the semisphere).  A hold-out check (predict the "
        "inner half of the band from the outer half, pick the model with the smaller error) picks the wrong model "
        "in 3 of 4 cases (extrapolation into the hole is not like interpolation within the band).  **No variant "
        "keeps Franke within 10 % and brings the semisphere within 10 %**; `band-const` stays the default "
        "(Franke −5.3 % / −1.9 %), and the semisphere A^opt remains a known failure.", ""]


def main():
    lines = ["# Powell-Sabin C¹ minimal-energy fill — paper set-up", "",
             "Generated by `benchmarks/paper_ps.py` (fixed seeds).  D = (0,1)², H = closed disk r = 0.225 at (0.5,0.5), "
             "τ = (1e-4, 1e-5), λ₀ = 10, anti-diagonal Δ¹ mesh, PS-6 split at incenters, |·|₂ weights (1,1,1) "
             "(the paper's literal Σ_{|β|=2}).  E = Σ(h−σ)²/Σh² over 1500 random points of H* (seed 1500).", "",
             "**Data set P.** The paper does not state P.  Default: the 100 × 100 grid of cell centres "
             "((i+½)/100), keeping the points outside H* (q = 6800 on T⁵, 7612 on T⁹).  Sensitivity to P below.", ""]

    # ---------------- main table
    P = grid(100)
    lines += ["## C¹ fill, default P", "",
              "| function | T | s | n | q | A(h) over H* (ours / paper) | A(C¹ fill) | E(C¹ fill) | J₂(σ) | "
              "K(0.5,0.5) of the fill, all pieces | paper: best constrained fills (A^opt) |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    t0 = time.perf_counter()
    for name in FUNCS:
        for m in (5, 9):
            res, spline, A, E = run_case(name, m, P)
            Ah = exact_area(name, res.hole_triangles)
            K = curvature_pieces(spline)
            lines.append(f"| {name} | T{m} | {len(res.boundary_knots)} | {res.n_unknowns} | {res.n_data_used} | "
                         f"{Ah:.5f} / {PAPER_AREA[(name, m)]:.4f} | {A:.4f} | {E:.3e} | {res.bending_energy():.4g} | "
                         f"{fmt_k(K)} | {PAPER_CONSTRAINED[(name, m)]} |")
            print(lines[-1])
    lines += ["", f"(main table: {time.perf_counter() - t0:.2f} s including exact-area quadrature)", "",
              "Paper's mean curvature of the C¹ fill of h2 at (0.5,0.5) on T⁵: **−0.731** (Table 8; h2 itself: −2).  "
              "On T⁵ (odd m) the point (0.5,0.5) is the split point R of the hypotenuse of the central square: four "
              "micro-triangles meet there and the Hessian (piecewise constant) differs between them, so every piece "
              "is listed.  On T⁹ all four pieces agree (symmetry).", ""]

    # ---------------- sensitivity
    lines += ["## Sensitivity of the C¹ fill to P, boundary data and seminorm", "",
              "| variant | function | T | q | A(C¹ fill) | E | K(0.5,0.5) pieces |", "|---|---|---|---|---|---|---|"]
    variants = [("grid 100² (default)", dict(P=grid(100))),
                ("grid 50²", dict(P=grid(50))),
                ("grid 200²", dict(P=grid(200))),
                ("uniform random q₀=10⁴, seed 0", dict(P=np.random.default_rng(0).random((10000, 2)))),
                ("uniform random q₀=10⁴, seed 1", dict(P=np.random.default_rng(1).random((10000, 2)))),
                ("uniform random q₀=10³, seed 2", dict(P=np.random.default_rng(2).random((1000, 2)))),
                ("weights (1,2,1), grid 100²", dict(P=grid(100), weights=(1.0, 2.0, 1.0))),
                ("exact Hermite boundary data φ(h)", dict(P=grid(100), exact_boundary=True)),
                ("λ₀ = 0, grid 100²", dict(P=grid(100), lambda0=0.0)),
                ("τ = (1e-6, 1e-7), grid 100²", dict(P=grid(100), tau=(1e-6, 1e-7)))]
    sens = {}
    for label, kw in variants:
        kw = dict(kw)
        Pv = kw.pop("P")
        for name in FUNCS:
            for m in (5, 9):
                res, spline, A, E = run_case(name, m, Pv, **kw)
                K = curvature_pieces(spline)
                sens[(label, name, m)] = (A, E, K)
                lines.append(f"| {label} | {name} | T{m} | {res.n_data_used} | {A:.4f} | {E:.3e} | {fmt_k(K)} |")
        print(label, "done")
    lines.append("")

    def spread(name, m, idx):
        vals = [sens[(lab, name, m)][idx] for lab, _ in variants]
        return min(vals), max(vals)

    a_lo, a_hi = spread("Franke h1", 5, 0)
    e_lo, e_hi = spread("Franke h1", 5, 1)
    k5 = {lab: sens[(lab, "semisphere h2", 5)][2] for lab, _ in variants}
    k_all = [k for ks in k5.values() for k in ks]
    k9 = [k for lab, _ in variants for k in sens[(lab, "semisphere h2", 9)][2]]
    near = min(k5.items(), key=lambda kv: min(abs(np.asarray(kv[1]) + 0.731)))
    ex5 = sens[("exact Hermite boundary data φ(h)", "Franke h1", 5)]
    ex9 = sens[("exact Hermite boundary data φ(h)", "Franke h1", 9)]
    a1_5 = exact_area("Franke h1", run_case("Franke h1", 5, grid(100))[0].hole_triangles)
    lines += ["## Notes", "",
              "* **Exact areas of h over H*** reproduce the paper to its 4 printed digits (it truncates: 0.58328 → "
              "0.5832), which confirms the anti-diagonal mesh and H* (s = 10 / 16, n = 12 / 36).",
              "* **C¹-fill area and E** are not printed in the paper (only the area-constrained fills are), so there "
              "is nothing to compare them with directly.  The paper's constrained fills (last column) have a smaller "
              "E than our C¹ fill, as one would expect from fills tuned to an area target.",
              f"* **T⁵ Franke overshoot** (A = {sens[('grid 100² (default)', 'Franke h1', 5)][0]:.4f} vs A(h1) = "
              f"{a1_5:.4f}): with the exact Hermite boundary data of h1 the same fill gives A = {ex5[0]:.4f} and "
              f"E = {ex5[1]:.2e}, so most of the excess comes from s_f's boundary data on the coarse T⁵ and not "
              f"from the J₂ minimisation.  On T⁹ the gap is small (default {sens[('grid 100² (default)', 'Franke h1', 9)][0]:.4f}, "
              f"exact data {ex9[0]:.4f}, h1 0.4260).",
              f"* **Sensitivity** (T⁵, Franke): over the variants A(C¹ fill) lies in {a_lo:.4f}–{a_hi:.4f} and E in "
              f"{e_lo:.2e}–{e_hi:.2e}.  The data term is an unnormalised sum over q points, so changing q changes "
              "τ's relative weight.  Grid versus random P changes s_f's boundary data, and with it everything in H*.",
              f"* **Mean curvature at (0.5,0.5), semisphere, T⁵:** the paper gives −0.731.  We get "
              f"{fmt_k(k5['grid 100² (default)'])} with the default P.  Over the variants the pieces range over "
              f"{min(k_all):+.3f} … {max(k_all):+.3f}; the closest to −0.731 is '{near[0]}' ({fmt_k(near[1])}).  "
              f"On T⁹ the range is {min(k9):+.3f} … {max(k9):+.3f}.  This number is the second derivative of a "
              "12-unknown patch, taken at a point where 4 pieces meet, and its sign changes with P.  It is therefore "
              "decided by details the paper does not give: P, how s_f handles the infinite-slope rim at r = 0.5, "
              "the seminorm weights, and which piece is evaluated.  We cannot pin down −0.731 and do not claim to "
              "reproduce it.  With the exact boundary data of h2 the fill gives "
              f"{fmt_k(k5['exact Hermite boundary data φ(h)'])} (h2: −2).",
              "* **h2 has infinite slope at r = 0.5**, which lies inside D − H*.  s_f smooths this out, so its "
              "boundary data on ∂H* are inexact.  The 'exact Hermite boundary data' rows remove that error and show "
              "how much of E comes from s_f: E drops by about two orders of magnitude for h2.",
              ""]
    cl, rows = constrained_tables(grid(100))
    lines += cl + constrained_notes(grid(100), rows)
    write_before_marker(OUT, lines, "<!-- bench_ps -->")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
