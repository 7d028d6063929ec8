"""``fill.plateau``: an edge-preserving fill for piecewise-flat data (disparity maps, range images: plateaus and
slanted planes separated by depth edges), issue 15.

Smooth fills (biharmonic, splines) carry the slope of a depth edge next to the hole into it and overshoot; flat
fills (a membrane, the mesh tools) cannot follow a slanted or curved surface. :func:`plateau_fill`, on the hole's
window of cells:

1. **Energy** -- a second-order total generalized variation (TGV) with Huber penalties, solved by iteratively
   reweighted least squares (IRLS), the known cells fixed:

       min over u (unknown cells) and a gradient field v (every active cell)
           sum over 8-neighbour edges  rho_edge(u_q - u_p - (v_p + v_q)/2 . (q - p))
           + bending * sum over 4-neighbour edges  rho_kink(|v_q - v_p|)

   Both penalties are quadratic below their threshold (``edge``, ``kink`` times the window's noise, estimated from
   the known cells) and linear above: noise and smooth bending are smoothed like a thin plate, a height step or a
   crease costs its length, not its square; a slanted plane costs nothing (v follows its slope).
2. **Depth edges** -- the known cells near the hole are split into pieces where the step between neighbours is
   more than ``step`` robust standard deviations from what their slopes explain; pieces on one plane are merged
   (a plateau the hole cuts in two). Pieces are never coupled in the energy, so a step next to the hole does not
   bend the fill.
3. **Edges across the hole** -- when two or more pieces reach the hole, each is continued over the whole hole by
   its own fill (1.), the edge between each pair is continued into the hole (:func:`_continue_edge`: the signed
   distance between their cells, extended by moving least squares, so a straight edge goes on straight; where
   the edge's two entries into the hole turn by more than :data:`CORNER_ANGLE`, each runs on straight to their
   corner; a band between two parts of one plane is continued from each part) and the fills are blended by a
   softmax of the distance to those edges (``softness`` cells): sharp edges, no overshoot (a convex blend of the
   pieces' fills; C⁰-like across the edge, which is where the data has one).

The known cells enter at their centre heights from the raw points (:func:`robust_centre_heights`: per cell a
robust (Tukey) local plane fit to the points of its 3 x 3 cells, Gaussian-weighted about the centre): a cell
mean is off-centre on a slope, and a gradient from neighbouring cells is no slope inside a cell at an edge
(``fill.biharmonic``'s ``centre_heights``); the robust fit drops the points across an edge.

Measured (``benchmarks/fidelity.py``, RMSE in the hole; issue 15's report has the variants dropped): the disparity
holes 0.0672 / 0.161 / 0.0699 (best peer 0.0897 / 0.365 / 0.288, fill.biharmonic 0.194 / 1.13 / 1.07), the face000
range holes 0.398 / 0.0554 / 0.0887 (best peer 0.693 / 0.107 / 0.122), 0.1-0.4 s a hole of about 100 cells.
Twelve random synthetic holes, 30-81 cells (straight steps, bands, block corners; drawn after the energy's
defaults were chosen, the band and corner handling of 3. added on seeing them): 0.037-0.051 RMSE on the 4 straight
steps (fill.biharmonic 0.068-0.099), 0.059-0.072 on 3 of 4 bands (0.093-0.106), 0.054-0.056 on the 2 of 4 corners
whose turn is detected (0.081-0.083).
Weaknesses: a corner whose two edge entries are not told apart is cut by one continued edge, and one band of four
lost its middle: there fill.biharmonic's blur has the lower RMSE (0.11-0.19 against 0.053-0.126); on very smooth,
nearly noise-free surfaces with a large hole the Huber thresholds (relative to the noise) treat smooth bending as
creases (cosine f1, 2109 cells: 1.76x fill.biharmonic).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse.csgraph import connected_components

from stages.base import Option
from stages.validate import auto_or, boolean, choice, integer, number

from .biharmonic import GridSurface
from .contract import FillStage
from .spd import SPDSolver

__all__ = ["FillPlateau", "plateau_fill", "robust_centre_heights", "noise_scale"]

# IRLS stops when no unknown cell moved by more than TOL x the noise scale (on the fidelity suite's disparity, range
# and Franke holes and two terraces: 0.2 against 0.05 halved the time, RMSE within 2 % either way)
TOL = 0.2
# Tukey biweight cut-off of the robust centre heights, in robust standard deviations of the local residuals
TUKEY_C = 3.0
# Gaussian spatial weight of a point in the centre fit, its standard deviation in cells
CENTRE_SIGMA = 0.75
# robust reweightings of a centre fit
CENTRE_ITERATIONS = 6
# a centre fit is poor when its residuals' robust scale exceeds POOR_FIT x the typical one (over the cells); it then
# restarts from the own cell's median height (on the fidelity suite's disparity holes, at TOL 0.05: RMSE 0.0672 /
# 0.160 / 0.0687 against 0.0698 / 0.193 / 0.078 without the restart and the cap on the scale)
POOR_FIT = 3.0
# a centre fit has no slope along a direction in which its weighted points spread less than FLAT_SPREAD cells
# (standard deviation), or in which the centre lies more than FLAT_REACH of those deviations from their centroid:
# there the plane's slope is set by the points' noise across a line and its value at the centre is an
# extrapolation (three rim vertices of a torus's hole nearly on a line, 0.01 cells off it, put the centre 0.15
# below them; the fill through that cell left the surface by 4e-2 of the diagonal). Every other fit is unchanged.
FLAT_SPREAD = 0.1
FLAT_REACH = 3.0
# a piece of the ring takes part in splitting the hole when it has MIN_TOUCH cells next to the hole and MIN_PIECE
# cells in all (smaller ones are cells a depth edge runs through: their heights are a mix of both sides)
MIN_TOUCH = 2
MIN_PIECE = 4
# two pieces lie on one plane when each one's robust plane predicts the other's cells to within the larger of
# `step` x the steps' scale and MERGE_FRACTION x the median height step across the depth edges
MERGE_FRACTION = 0.25
# the continuation of an edge into the hole: moving least squares with Gaussian weights of the distance to the
# cell (MLS_REACH cells) and of the ring cell's distance to the edge (MLS_BAND cells). With the true labels of the
# ring cells, the hole cells of three synthetic terraces (edges straight, 33-107 cells) were all labelled right at
# MLS_REACH 3-5 (1-11 wrong at 1.5-2; 2-16 wrong with a harmonic extension instead); a corner of a block in the
# hole is cut (10-14 of 35 cells wrong at any reach)
MLS_REACH = 5.0
MLS_BAND = 2.0
# entry groups of an edge: ring cells within ENTRY_ZONE cells of the other piece; two groups whose edges turn by
# more than CORNER_ANGLE degrees meet at a corner in the hole (synthetic block corners, 30-71 cells: 0.054-0.090
# RMSE where detected, against 0.11-0.18 continued by moving least squares and 0.062-0.085 for fill.biharmonic;
# straight edges and bands, where their groups' edges turn by < 40 degrees, unchanged)
ENTRY_ZONE = 1.5
CORNER_ANGLE = 60.0
# a label's pieces lie on both sides of another label when that one's centroid is within STRADDLE x their distance
# of the segment between two of them
STRADDLE = 0.25
# 8-neighbour offsets (dy, dx); the first two are the 4-neighbours
OFF8 = ((0, 1), (1, 0), (1, 1), (1, -1))


def _grid_edges(h, w, offsets):
    """Edges (p, q, dy, dx) of an h x w grid (flat indices, row-major) along the given (dy, dx) offsets."""
    idx = np.arange(h * w).reshape(h, w)
    P, Q, DY, DX = [], [], [], []
    for dy, dx in offsets:
        if dx >= 0:
            a, b = idx[0:h - dy, 0:w - dx], idx[dy:h, dx:w]
        else:
            a, b = idx[0:h - dy, -dx:w], idx[dy:h, 0:w + dx]
        P.append(a.ravel())
        Q.append(b.ravel())
        DY.append(np.full(a.size, float(dy)))
        DX.append(np.full(a.size, float(dx)))
    return np.concatenate(P), np.concatenate(Q), np.concatenate(DY), np.concatenate(DX)


def noise_scale(values, known):
    """Robust noise of a grid's known cells: the MAD of the 4-neighbour Laplacian where all four neighbours are
    known, scaled to a per-cell standard deviation (the Laplacian of white noise has variance 1.25 sigma²).

    Parameters
    ----------
    values : ndarray, shape (h, w)
    known : ndarray of bool, shape (h, w)

    Returns
    -------
    float (0.0 when fewer than 5 cells have four known neighbours)
    """
    fp = np.pad(np.where(known, values, np.nan), 1, constant_values=np.nan)
    lap = fp[1:-1, 1:-1] - 0.25 * (fp[:-2, 1:-1] + fp[2:, 1:-1] + fp[1:-1, :-2] + fp[1:-1, 2:])
    r = lap[np.isfinite(lap)]
    if len(r) < 5:
        return 0.0
    return float(1.4826 * np.median(np.abs(r - np.median(r))) / np.sqrt(1.25))


def _huber_weights(r, delta):
    a = np.abs(r)
    return np.where(a <= delta, 1.0, delta / np.maximum(a, 1e-300))


def _tgv(values, unknown, labels, *, bending, edge, kink, iterations, active, sig):
    """The Huber-TGV solve of :func:`plateau_fill` on the ``active`` cells; cells of different ``labels`` (flat,
    int) are not coupled, label -1 couples with every label. Returns the flat filled grid and the flat mask of the
    unknown cells coupled to no known cell (their heights are left at 0)."""
    h, w = values.shape
    n = h * w
    f = np.where(unknown, 0.0, values).ravel()
    unk = unknown.ravel()
    ui = np.flatnonzero(unk)
    m = len(ui)
    pos = np.full(n, -1)
    pos[ui] = np.arange(m)

    def coupled(a, b):
        return active[a] & active[b] & ((labels[a] == labels[b]) | (labels[a] == -1) | (labels[b] == -1))

    p, q, dy, dx = _grid_edges(h, w, OFF8)
    keep = coupled(p, q)
    p, q, dy, dx = p[keep], q[keep], dy[keep], dx[keep]
    p2, q2, _, _ = _grid_edges(h, w, OFF8[:2])
    keep2 = coupled(p2, q2)
    p2, q2 = p2[keep2], q2[keep2]
    # unknown cells in a component without a known cell have nothing to follow
    _, comp = connected_components(sparse.coo_matrix((np.ones(len(p)), (p, q)), shape=(n, n)), directed=False)
    anchored = np.zeros(n, bool)
    anchored[np.unique(comp[~unk & active])] = True
    floating = unk & ~anchored[comp]
    # the gradient field v lives on the cells of some edge: column m + k (x) and m + nv + k (y) of cell vpos = k
    used = np.zeros(n, bool)
    used[np.r_[p, q, p2, q2]] = True
    vpos = np.full(n, -1)
    nv = int(used.sum())
    vpos[used] = np.arange(nv)
    N = m + 2 * nv
    # first-order rows: r = u_q - u_p - (v_p + v_q)/2 . (q - p), diagonals at half weight (per unit length²)
    length2 = dy * dy + dx * dx
    base1 = np.where(length2 > 1, 0.5, 1.0) / length2
    ne = len(p)
    rows = np.arange(ne)
    r_idx, c_idx, vals = [], [], []
    for node, sign in ((q, 1.0), (p, -1.0)):
        isu = unk[node]
        r_idx.append(rows[isu])
        c_idx.append(pos[node[isu]])
        vals.append(np.full(int(isu.sum()), sign))
    for node in (p, q):
        r_idx += [rows, rows]
        c_idx += [m + vpos[node], m + nv + vpos[node]]
        vals += [-0.5 * dx, -0.5 * dy]
    A1 = sparse.csr_matrix((np.concatenate(vals), (np.concatenate(r_idx), np.concatenate(c_idx))), shape=(ne, N))
    b1 = -(np.where(unk[q], 0.0, f[q]) - np.where(unk[p], 0.0, f[p]))
    # second-order rows: the change of v along the 4-neighbour edges
    ne2 = len(p2)
    rows2 = np.r_[np.arange(ne2), np.arange(ne2)]
    ones = np.r_[np.ones(ne2), -np.ones(ne2)]
    Ax = sparse.csr_matrix((ones, (rows2, np.r_[m + vpos[q2], m + vpos[p2]])), shape=(ne2, N))
    Ay = sparse.csr_matrix((ones, (rows2, np.r_[m + nv + vpos[q2], m + nv + vpos[p2]])), shape=(ne2, N))
    # the normal equations of all rows at once: M = A^T diag(weights) A, the weights' row scaling done on A's data
    A = sparse.vstack([A1, Ax, Ay], format="csr")
    AT = A.T.tocsr()
    row_of = np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))
    base = np.r_[base1, np.full(2 * ne2, float(bending))]
    b = np.r_[b1, np.zeros(2 * ne2)]
    wts = base.copy()
    x = np.zeros(N)
    eye = sparse.identity(N, format="csc")
    absA = abs(A)
    solver = SPDSolver(pattern=absA.T @ absA + eye)  # every M's nonzeros: no cancellation among positive terms
    for it in range(int(iterations)):
        Aw = sparse.csr_matrix((A.data * wts[row_of], A.indices, A.indptr), shape=A.shape)
        M = (AT @ Aw).tocsc()
        # a tiny diagonal keeps the system regular (floating cells, a v on a single edge)
        M = M + eye * (1e-10 * (float(M.diagonal().mean()) or 1.0))
        x_new = solver.solve(M, AT @ (wts * b))
        moved = float(np.max(np.abs(x_new[:m] - x[:m]), initial=0.0)) if it else np.inf
        x = x_new
        if moved < TOL * sig:
            break
        r1 = A1 @ x - b1
        g = np.hypot(Ax @ x, Ay @ x)
        wts = base * np.r_[_huber_weights(r1, edge * sig), np.tile(_huber_weights(g, kink * sig), 2)]
    f = f.copy()
    f[ui] = np.where(floating[ui], 0.0, x[:m])
    return f, floating


def _robust_plane(x, y, z, iterations=5):
    """(a, b, c) of ``z = a + b x + c y``, Tukey-reweighted (cut-off 3 robust standard deviations)."""
    A = np.c_[np.ones(len(x)), x, y]
    wt = np.ones(len(x))
    for _ in range(iterations):
        coef = np.linalg.lstsq(A * wt[:, None], z * wt, rcond=None)[0]
        r = z - A @ coef
        u = r / (3.0 * (1.4826 * np.median(np.abs(r)) + 1e-300))
        wt = np.sqrt(np.where(np.abs(u) < 1, (1 - u * u) ** 2, 0.0))
    return coef


def _pieces(values, slopes, known, active, step, floor):
    """Pieces of the known active cells: 8-connected components without a depth edge, an edge whose height step
    differs from the cells' slopes by more than ``step`` x the robust scale of those differences (at least
    ``floor``: exact data would cut at rounding errors). Returns the flat piece label (-1 for unknown or inactive
    cells), the height steps across the depth edges and the scale."""
    h, w = values.shape
    n = h * w
    p, q, dy, dx = _grid_edges(h, w, OFF8)
    f = values.ravel()
    kn = known.ravel() & active
    g = np.where(np.isfinite(slopes), slopes, 0.0).reshape(-1, 2)
    both = kn[p] & kn[q]
    e = np.abs(f[q] - f[p] - 0.5 * ((g[p, 0] + g[q, 0]) * dx + (g[p, 1] + g[q, 1]) * dy))[both]
    scale = max(float(1.4826 * np.median(e)) if len(e) else 0.0, floor)
    cut = np.zeros(len(p), bool)
    cut[both] = e > step * scale
    link = both & ~cut
    _, comp = connected_components(sparse.coo_matrix((np.ones(int(link.sum())), (p[link], q[link])), shape=(n, n)),
                                   directed=False)
    steps = np.abs(f[q[cut]] - f[p[cut]])
    return np.where(kn, comp, -1), steps, scale


def _mls_extend(phi, fixed, free, h, w):
    """Moving-least-squares affine extension of ``phi`` from the ``fixed`` cells to the ``free`` ones (flat masks):
    at each free cell the plane fitted to the fixed cells weighted by a Gaussian of their distance
    (:data:`MLS_REACH` cells) and of |phi| (:data:`MLS_BAND`: the cells next to the edge count most; those beyond
    3 x MLS_BAND are left out)."""
    yy, xx = np.divmod(np.arange(h * w), w)
    R = np.flatnonzero(fixed & (np.abs(phi) <= 3.0 * MLS_BAND))
    if len(R) < 3:
        R = np.flatnonzero(fixed)
    X = np.flatnonzero(free)
    pr = phi[R]
    band = np.exp(-0.5 * (pr / MLS_BAND) ** 2)
    out = np.zeros(h * w)
    for k in range(0, len(X), 256):  # in blocks: the weights are (block, len(R))
        Xb = X[k:k + 256]
        ax = (xx[R][None, :] - xx[Xb][:, None]).astype(float)
        ay = (yy[R][None, :] - yy[Xb][:, None]).astype(float)
        W = band[None, :] * np.exp(-0.5 * (ax * ax + ay * ay) / MLS_REACH ** 2)
        s1, sx, sy = W.sum(1), (W * ax).sum(1), (W * ay).sum(1)
        sxx, sxy, syy = (W * ax * ax).sum(1), (W * ax * ay).sum(1), (W * ay * ay).sum(1)
        M = np.stack([np.stack([s1, sx, sy], -1), np.stack([sx, sxx, sxy], -1), np.stack([sy, sxy, syy], -1)], -2)
        rhs = np.stack([(W * pr).sum(1), (W * ax * pr).sum(1), (W * ay * pr).sum(1)], -1)
        # a ridge on the slopes: a cell far from every fixed one gets their weighted mean
        M = M + np.diag([1e-12, 1e-9, 1e-9]) * np.maximum(s1, 1e-300)[:, None, None]
        out[Xb] = np.linalg.solve(M, rhs[..., None])[:, 0, 0]
    return out


def _continue_edge(isA, isB, free, h, w):
    """The signed distance between the cells of two pieces (flat masks; < 0 on A's side, cells), continued over
    the ``free`` cells. The edge meets the ring in entry groups (cells within :data:`ENTRY_ZONE` of the other
    piece, 8-connected); when two groups' edges turn by more than :data:`CORNER_ANGLE` (a corner inside the hole),
    each free cell takes the straight edge of its nearest group, so both edges run on to their corner; otherwise
    the moving-least-squares extension (:func:`_mls_extend`)."""
    A2, B2 = isA.reshape(h, w), isB.reshape(h, w)
    dA = ndimage.distance_transform_edt(~A2)
    dB = ndimage.distance_transform_edt(~B2)
    phi = np.where(A2, 0.5 - dB, np.where(B2, dA - 0.5, 0.0)).ravel()
    zone = (A2 & (dB <= ENTRY_ZONE)) | (B2 & (dA <= ENTRY_ZONE))
    groups, k = ndimage.label(ndimage.binary_dilation(zone, structure=np.ones((3, 3), bool)),
                              structure=np.ones((3, 3), bool))
    groups = np.where(zone, groups, 0).ravel()
    yy, xx = np.divmod(np.arange(h * w), w)
    lines, members = [], []
    for g in range(1, k + 1):
        cells = groups == g
        if cells.sum() < 3:
            continue
        near = (isA | isB) & (ndimage.distance_transform_edt(~cells.reshape(h, w)).ravel() <= 3)
        wt = np.exp(-0.5 * (phi[near] / MLS_BAND) ** 2)
        coef = np.linalg.lstsq(np.c_[np.ones(near.sum()), xx[near], yy[near]] * wt[:, None], phi[near] * wt,
                               rcond=None)[0]
        lines.append(coef)
        members.append(cells)
    if len(lines) >= 2:
        d = np.array([c[1:] / max(np.hypot(*c[1:]), 1e-300) for c in lines])
        turn = np.degrees(np.arccos(np.clip(d @ d.T, -1.0, 1.0)))
        if turn.max() > CORNER_ANGLE:
            X = np.flatnonzero(free)
            dist = np.array([ndimage.distance_transform_edt(~m.reshape(h, w)).ravel()[X] for m in members])
            c = np.array(lines)[np.argmin(dist, axis=0)]
            out = np.zeros(h * w)
            out[X] = c[:, 0] + c[:, 1] * xx[X] + c[:, 2] * yy[X]
            return out
    return _mls_extend(phi, isA | isB, free, h, w)


def _hole_scores(piece, unknown, active, values, merge_tol, h, w):
    """The pieces that reach the hole (:data:`MIN_TOUCH` cells next to it, :data:`MIN_PIECE` cells in all), those
    lying on one plane merged, and per piece a score at each unknown cell: the largest signed distance (cells,
    < 0 on the piece's side) to its edge with another piece, each edge continued into the hole from the ring
    (:func:`_mls_extend` of the signed distance between the two pieces' cells). Returns (pieces (L,), merged
    piece labels (flat), scores (L, n)); fewer than two pieces: scores None."""
    n = h * w
    unk = unknown.ravel() & active
    p, q, _, _ = _grid_edges(h, w, OFF8)
    rim = np.zeros(n, bool)
    for a, b in ((p, q), (q, p)):
        sel = unk[a] & (piece[b] >= 0)
        rim[b[sel]] = True
    labs, touch = np.unique(piece[rim], return_counts=True)
    size = np.bincount(piece[piece >= 0], minlength=int(piece.max(initial=-1)) + 1)
    big = labs[(touch >= MIN_TOUCH) & (size[labs] >= MIN_PIECE)]
    if len(big) < 2:
        return big, piece, None
    # pieces on one plane are one (a plateau the hole cuts in two): each plane predicts the other's cells
    yy, xx = np.divmod(np.arange(n), w)
    f = values.ravel()
    planes = {L: _robust_plane(xx[piece == L], yy[piece == L], f[piece == L]) for L in big}
    root = {L: L for L in big}

    def find(a):
        while root[a] != a:
            a = root[a]
        return a

    for i, A in enumerate(big):
        for B in big[i + 1:]:
            if all(np.median(np.abs(f[piece == Y] - planes[X][0] - planes[X][1] * xx[piece == Y]
                                    - planes[X][2] * yy[piece == Y])) < merge_tol for X, Y in ((A, B), (B, A))):
                root[find(B)] = find(A)
    merged = piece.copy()
    for L in big:
        merged[piece == L] = find(L)
    labels = np.unique([find(L) for L in big])
    if len(labels) < 2:
        return labels, merged, None
    # the edge between two labels is continued into the hole from the signed distance between their cells; when
    # one label's pieces lie on both sides of the other (a band between two parts of one plane: the distance is a
    # tent, no plane) it is continued from each of those pieces against the other label instead
    centroid = {L: np.array([xx[merged == L].mean(), yy[merged == L].mean()]) for L in labels}
    pcent = {L: np.array([xx[piece == L].mean(), yy[piece == L].mean()]) for L in big}
    parts = {L: [P for P in big if find(P) == L] for L in labels}

    def straddles(L, other):
        """``L``'s pieces lie on both sides of ``other``: its centroid near the segment between two of them."""
        c = centroid[other]
        for i, P in enumerate(parts[L]):
            for Q in parts[L][i + 1:]:
                a, b = pcent[P], pcent[Q]
                t = np.clip((c - a) @ (b - a) / max((b - a) @ (b - a), 1e-300), 0.0, 1.0)
                if np.hypot(*(a + t * (b - a) - c)) < STRADDLE * np.hypot(*(b - a)):
                    return True
        return False

    def signed(isA, isB):  # < 0 on A's side, continued into the hole
        return _continue_edge(isA, isB, unk, h, w)

    score = np.full((len(labels), n), -np.inf)
    for i, A in enumerate(labels):
        for j in range(i + 1, len(labels)):
            B = labels[j]
            if straddles(A, B):
                psi = np.min([signed(piece == P, merged == B) for P in parts[A]], axis=0)
            elif straddles(B, A):
                psi = -np.min([signed(piece == P, merged == A) for P in parts[B]], axis=0)
            else:
                psi = signed(merged == A, merged == B)
            score[i] = np.maximum(score[i], psi)
            score[j] = np.maximum(score[j], -psi)
    big, piece = labels, merged
    return big, piece, score


def plateau_fill(values, unknown, *, slopes=None, bending=0.3, edge=0.5, kink=2.0, iterations=30, reach=3,
                 segment=True, step=8.0, softness=0.6):
    """Edge-preserving inpainting of a grid's unknown cells (Huber-TGV, split along the depth edges that cross
    the hole), the known cells fixed.

    With ``segment``, the known cells within ``reach`` of the hole are split into pieces at depth edges (a step
    between neighbouring cells that their slopes do not explain, ``step`` x the robust scale of such
    differences); pieces on one plane are merged. Pieces never couple in the fill: a step next to the hole does
    not bend it. When two or more pieces reach the hole, each is continued over the whole hole by its own
    Huber-TGV fill, the edges between them are continued into the hole (the signed distance between two pieces'
    cells, extended by moving least squares: a straight edge goes on straight) and the fills are blended by a
    softmax of the distance to the edges (``softness`` cells): sharp edges, no overshoot (a convex blend).
    Otherwise one Huber-TGV fill (see the module's docstring for the energy).

    Parameters
    ----------
    values : ndarray, shape (h, w)
        Heights at the cell centres; anything where ``unknown``.
    unknown : ndarray of bool, shape (h, w)
        Cells to fill; at least one cell must be known.
    slopes : ndarray, shape (h, w, 2), optional
        Height per cell along x (columns) and y (rows) at the known cells (NaN: unknown, taken as 0); used to
        tell a depth edge from a slope. None: all 0.
    bending : float, > 0
        Weight of the gradient field's variation against the first-order term (cells²): small bends like a thin
        plate, large tends to a plane plus a membrane.
    edge : float, > 0
        Huber threshold of the first-order residual ``u_q - u_p - v . (q - p)``, in noise units (the noise of the
        known cells, :func:`noise_scale`): steps above it cost their length, not their square.
    kink : float, > 0
        Huber threshold of the gradient field's change between neighbouring cells, in noise units per cell.
    iterations : int, >= 1
        Most IRLS iterations per fill (each one sparse solve); it stops earlier when no cell moves by more than
        :data:`TOL` x the noise.
    reach : int, >= 1
        Only cells within ``reach`` cells (8-connected) of an unknown cell take part.
    segment : bool
        Split at depth edges (above); False: one Huber-TGV fill of all cells.
    step : float, > 0
        Depth-edge threshold, in robust standard deviations of the slope-corrected steps between neighbours.
    softness : float, > 0
        Width (cells) of the blend across a continued edge.

    Returns
    -------
    filled : ndarray, shape (h, w)
        ``values`` with the unknown cells filled.
    info : dict
        ``pieces``: how many pieces reach the hole (2 or more: the fill was split).

    Raises
    ------
    ValueError
        Shapes that differ, non-finite known values, no known cell, or a parameter out of range.
    """
    values = np.asarray(values, dtype=float)
    unknown = np.asarray(unknown, dtype=bool)
    if values.ndim != 2 or values.shape != unknown.shape:
        raise ValueError(f"plateau_fill: values {values.shape} and unknown {unknown.shape} must be the same 2-D shape")
    if slopes is not None and np.shape(slopes) != values.shape + (2,):
        raise ValueError(f"plateau_fill: slopes {np.shape(slopes)} must have shape {values.shape + (2,)}")
    if not (bending > 0 and edge > 0 and kink > 0 and step > 0 and softness > 0):
        raise ValueError(f"plateau_fill: bending, edge, kink, step and softness must be > 0, got {bending}, {edge}, "
                         f"{kink}, {step}, {softness}")
    if int(iterations) < 1 or int(reach) < 1:
        raise ValueError(f"plateau_fill: iterations and reach must be >= 1, got {iterations}, {reach}")
    known = ~unknown
    if not known.any():
        raise ValueError("plateau_fill: no known cell")
    if not np.all(np.isfinite(values[known])):
        raise ValueError(f"plateau_fill: {int((~np.isfinite(values[known])).sum())} known values are not finite")
    out = np.where(unknown, 0.0, values)
    if not unknown.any():
        return out, {"pieces": 0}
    h, w = values.shape
    n = h * w
    active = ndimage.binary_dilation(unknown, structure=np.ones((3, 3), bool), iterations=int(reach)).ravel()
    kv = out.ravel()[active & known.ravel()]
    span = float(np.ptp(kv)) if len(kv) else 0.0
    # a floor on the noise: exact data (noise 0) would make both penalties L1 with vanishing thresholds
    sig = max(noise_scale(values, known), 1e-4 * span, 1e-12 * max(1.0, float(np.abs(kv).max(initial=0.0))))
    opts = dict(bending=bending, edge=edge, kink=kink, iterations=iterations, active=active, sig=sig)
    unk = unknown.ravel()
    if not segment:
        return _tgv(out, unknown, np.full(n, -1), **opts)[0].reshape(h, w), {"pieces": 0}
    slopes = np.zeros((h, w, 2)) if slopes is None else np.asarray(slopes, dtype=float)
    piece, steps, scale = _pieces(out, slopes, known, active, step, 1e-4 * span)
    merge_tol = max(step * scale, MERGE_FRACTION * float(np.median(steps))) if len(steps) else step * scale
    big, piece, score = _hole_scores(piece, unknown, active, out, merge_tol, h, w)
    if score is None:
        # the hole couples with every piece, the pieces not with each other
        return _tgv(out, unknown, np.where(unk, -1, piece), **opts)[0].reshape(h, w), {"pieces": len(big)}
    wts = np.exp(-(score - score.min(axis=0)) / softness)
    wts /= wts.sum(axis=0)
    alone = -2 - np.arange(n)  # a label of its own: cells of small pieces couple with nothing
    blend = np.zeros(n)
    unsplit = None
    for i, L in enumerate(big):
        filled, floating = _tgv(out, unknown, np.where(unk | (piece == L), L, alone), **opts)
        if floating.any():  # unknown cells (another hole in the window) that piece does not reach
            if unsplit is None:
                unsplit = _tgv(out, unknown, np.where(unk, -1, piece), **opts)[0]
            filled[floating] = unsplit[floating]
        blend[unk] += wts[i, unk] * filled[unk]
    out = out.ravel()
    out[unk] = blend[unk]
    return out.reshape(h, w), {"pieces": len(big)}


def robust_centre_heights(points, cell, shape, *, origin, cell_size, cells):
    """Heights at cell centres from raw points: per cell a robust local plane fit.

    For each of ``cells``, the plane ``z = a + b x + c y`` fitted to the points of its 3 x 3 cells, each point
    weighted by a Gaussian of its distance to the cell's centre (:data:`CENTRE_SIGMA` cells) times a Tukey biweight
    of its residual (cut-off :data:`TUKEY_C` robust standard deviations of the fit's residuals, at most twice the
    cells' typical one, reweighted :data:`CENTRE_ITERATIONS` times, starting from a fit weighted towards the cell's
    own points, or from the median of its own points where that fit is poor, :data:`POOR_FIT`): points across a
    depth edge get weight 0. Returns ``a``, the plane at the centre, and its slopes.

    Parameters
    ----------
    points : ndarray, shape (K, 3)
        Local coordinates of the points in the grid's cells.
    cell : ndarray, shape (K,), int
        Flat cell index (row-major in ``shape``) of each point.
    shape : (int, int)
        ``(h, w)`` of the grid.
    origin : (float, float)
        Local xy of the grid's lower-left corner.
    cell_size : float
    cells : ndarray, shape (C,), int
        Flat indices of the cells to estimate (each should hold points).

    Returns
    -------
    heights : ndarray, shape (C,)
        Centre heights; NaN where a cell's neighbourhood holds no point.
    slopes : ndarray, shape (C, 2)
        The planes' slopes along x and y, height per cell.
    """
    points = np.asarray(points, dtype=float)
    cell = np.asarray(cell, dtype=np.int64)
    cells = np.asarray(cells, dtype=np.int64)
    H, W = shape
    n = len(cells)
    if n == 0:
        return np.zeros(0), np.zeros((0, 2))
    cy, cx = np.divmod(cells, W)
    order = np.argsort(cell, kind="stable")
    starts = np.searchsorted(cell[order], np.arange(H * W))
    ends = np.searchsorted(cell[order], np.arange(H * W), side="right")
    K, J = [], []
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            ny, nx = cy + dy, cx + dx
            ok = (ny >= 0) & (ny < H) & (nx >= 0) & (nx < W)
            nb = ny[ok] * W + nx[ok]
            cnt = ends[nb] - starts[nb]
            offs = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
            K.append(np.repeat(np.flatnonzero(ok), cnt))
            J.append(order[np.repeat(starts[nb], cnt) + offs])
    K = np.concatenate(K)
    J = np.concatenate(J)
    X = (points[J, 0] - (origin[0] + (cx[K] + 0.5) * cell_size)) / cell_size
    Y = (points[J, 1] - (origin[1] + (cy[K] + 0.5) * cell_size)) / cell_size
    Z = points[J, 2]
    spatial = np.exp(-0.5 * (X * X + Y * Y) / CENTRE_SIGMA ** 2)
    own = cell[J] == cells[K]
    one = np.ones_like(X)

    def fit(wt):
        def s(v):
            return np.bincount(K, weights=wt * v, minlength=n)
        sxx, sxy, syy, sx, sy, s1 = s(X * X), s(X * Y), s(Y * Y), s(X), s(Y), s(one)
        A = np.stack([np.stack([s1, sx, sy], -1), np.stack([sx, sxx, sxy], -1), np.stack([sy, sxy, syy], -1)], -2)
        b = np.stack([s(Z), s(X * Z), s(Y * Z)], -1)
        # a ridge on the slopes: one or two points give a flat plane through their mean
        A = A + np.array([0.0, 1e-6, 1e-6])[:, None] * np.eye(3) * np.maximum(s1, 1e-300)[:, None, None]
        ok = s1 > 0
        coef = np.full((n, 3), np.nan)
        coef[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
        # the centred second moments: a direction the points barely span, or the centre lies far out along, has no
        # slope (the plane's value at the centre is then the points' level, plus the slope along the other)
        w1 = np.maximum(s1, 1e-300)
        m = np.stack([sx, sy], -1) / w1[:, None]
        C = np.stack([np.stack([sxx, sxy], -1), np.stack([sxy, syy], -1)], -2) / w1[:, None, None] \
            - m[:, :, None] * m[:, None, :]
        lam, vec = np.linalg.eigh(C)
        lam = np.maximum(lam, 0.0)
        along = np.abs(np.einsum("nij,ni->nj", vec, m))  # the centre's offset from the centroid along each direction
        keep = (lam >= FLAT_SPREAD ** 2) & (along <= FLAT_REACH * np.sqrt(lam))
        flat = ok & ~keep.all(axis=1)
        if flat.any():
            mz = b[flat, 0] / w1[flat]
            cov = b[flat, 1:] / w1[flat, None] - m[flat] * mz[:, None]  # (cov(X, Z), cov(Y, Z))
            V, L, K2 = vec[flat], lam[flat], keep[flat]
            proj = np.einsum("nij,ni->nj", V, cov) / np.where(K2, L, 1.0)
            g = np.einsum("nij,nj->ni", V, np.where(K2, proj, 0.0))
            coef[flat] = np.c_[mz - np.sum(g * m[flat], axis=1), g]
        return coef

    sk = np.sort(K)
    st = np.searchsorted(sk, np.arange(n))
    en = np.searchsorted(sk, np.arange(n), side="right")

    def group_median(v):
        """Per target cell, the median of ``v`` over its pairs (NaN for none)."""
        srt = v[np.lexsort((v, K))]
        return np.where(en > st, srt[np.clip((st + en - 1) // 2, 0, max(len(v) - 1, 0))], np.nan)

    coef = fit(spatial * np.where(own, 1.0, 0.05))
    r = Z - (coef[K, 0] + coef[K, 1] * X + coef[K, 2] * Y)
    first = 1.4826 * group_median(np.abs(r))
    typical = float(np.nanmedian(first)) if np.isfinite(first).any() else 0.0
    # a cell whose first fit is poor (an edge runs through its 3 x 3 cells) starts again from the median of its own
    # points, flat: the side of the edge its centre is on holds most of them
    zo = np.where(own, Z, np.inf)
    zs = zo[np.lexsort((zo, K))]
    n_own = np.bincount(K[own], minlength=n)
    own_median = np.where(n_own > 0, zs[np.clip(st + (n_own - 1) // 2, 0, max(len(zs) - 1, 0))], coef[:, 0])
    poor = first > POOR_FIT * typical
    coef[poor] = np.c_[own_median, np.zeros(n), np.zeros(n)][poor]
    for _ in range(CENTRE_ITERATIONS):
        r = Z - (coef[K, 0] + coef[K, 1] * X + coef[K, 2] * Y)
        scale = 1.4826 * group_median(np.abs(r))
        floor = 0.5 * float(np.nanmedian(scale)) if np.isfinite(scale).any() else 0.0
        # the scale never exceeds twice the typical one: residuals across an edge do not widen it
        scale = np.minimum(np.maximum(np.where(np.isfinite(scale), scale, floor), floor), 2.0 * typical)
        u = r / (TUKEY_C * np.maximum(scale[K], 1e-300))
        wr = np.where(np.abs(u) < 1, (1 - u * u) ** 2, 0.0)
        new = fit(spatial * wr)
        coef = np.where(np.isfinite(new), new, coef)
    return coef[:, 0], coef[:, 1:]


class FillPlateau(FillStage):
    name = "fill.plateau"
    help = ("Edge-preserving fill for piecewise-flat data (disparity maps, range images): Huber-TGV inpainting, "
            "split along the depth edges that cross the hole; keeps edges and slanted planes, no overshoot.")
    options = (
        Option("bending", 0.3, "weight of the slope's variation against the height residual (cells²): small bends "
               "like a thin plate, large tends to a plane plus a membrane",
               lambda v, *, name: number(v, name=name, min=0, min_exclusive=True)),
        Option("edge", 0.5, "Huber threshold of the height residual, in noise units (the known cells' noise): "
               "steps above it cost their length, not their square",
               lambda v, *, name: number(v, name=name, min=0, min_exclusive=True)),
        Option("kink", 2.0, "Huber threshold of the slope's change between neighbouring cells, in noise units "
               "per cell (creases above it are kept)",
               lambda v, *, name: number(v, name=name, min=0, min_exclusive=True)),
        Option("iterations", 30, "most reweighting iterations per fill (each one sparse solve)",
               lambda v, *, name: integer(v, name=name, min=1, max=1000)),
        Option("segment", "auto", "split the ring at depth edges and continue them across the hole: true, false "
               "(one fill from every known cell) or auto (true, but false on an object scan's neighbourhood of a "
               "hole, one sheet of surface without depth edges)", auto_or(boolean)),
        Option("step", 8.0, "depth-edge threshold: a step between neighbouring cells that their slopes leave "
               "unexplained by more than this many robust standard deviations",
               lambda v, *, name: number(v, name=name, min=0, min_exclusive=True)),
        Option("softness", 0.6, "width (cells) of the blend across a continued depth edge",
               lambda v, *, name: number(v, name=name, min=0, min_exclusive=True)),
        Option("centre_heights", "robust", "heights of the known cells: robust (a robust local plane fit of the "
               "raw points at each cell's centre) or means (the cell means)",
               lambda v, *, name: choice(v, ("robust", "means"), name=name)),
    )

    def _segments(self, field):
        """Whether the fill splits the ring at depth edges: ``segment``, or with "auto" unless the field is one sheet
        (an object's neighbourhood, :attr:`HeightField.sheet`), where the steps the split sees are the surface's
        curvature: a hole on a torus's tube was cut into 4 pieces, 2.8e-3 of the diagonal in the hole against
        1.45e-3 unsplit (``benchmarks/README.md``, "Object scans")."""
        return (not field.sheet) if self["segment"] == "auto" else bool(self["segment"])

    def fill(self, scan, field, hole):
        rows, cols = hole.window
        window = np.array(field.height[rows, cols], dtype=float)
        unknown = ~np.isfinite(window)
        slopes = None
        if self["centre_heights"] == "robust" and not getattr(field, "gridded", False):
            window, slopes = self._robust_window(scan, field, hole, window, unknown)
        out, info = plateau_fill(window, unknown, slopes=slopes, bending=self["bending"], edge=self["edge"],
                                 kink=self["kink"], iterations=self["iterations"], segment=self._segments(field),
                                 step=self["step"], softness=self["softness"])
        surface = GridSurface(hole.window_origin(field), field.cell_size, out)
        return self.make_patch(field, hole, surface, extra=info)

    @staticmethod
    def _robust_window(scan, field, hole, window, unknown, reach=3):
        """The window with its known cells within ``reach`` of the unknown ones at their robust centre heights,
        and their slopes (NaN elsewhere)."""
        rows, cols = hole.window
        h, w = window.shape
        nx = field.shape[1]
        iy, ix = np.divmod(field.point_cell, nx)
        sel = (iy >= rows.start) & (iy < rows.stop) & (ix >= cols.start) & (ix < cols.stop)
        pts = field.frame.to_local(scan.points[sel])
        cell = (iy[sel] - rows.start) * w + (ix[sel] - cols.start)
        near = ndimage.binary_dilation(unknown, structure=np.ones((3, 3), bool), iterations=reach) & ~unknown
        cells = np.flatnonzero(near.ravel() & (np.bincount(cell, minlength=h * w) > 0))
        z, g = robust_centre_heights(pts, cell, (h, w), origin=hole.window_origin(field),
                                     cell_size=field.cell_size, cells=cells)
        out = window.ravel().copy()
        slopes = np.full((h * w, 2), np.nan)
        ok = np.isfinite(z)
        out[cells[ok]] = z[ok]
        slopes[cells[ok]] = g[ok]
        return out.reshape(h, w), slopes.reshape(h, w, 2)
