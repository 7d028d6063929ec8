"""Holes in point clouds without faces: boundary points of the sampled surface, grouped into holes (issue 13, item 2).

A pure numerical kernel (numpy and scipy only, no I/O, no global state):
``cloud_hole_rims(points) -> list[CloudRim]`` (``return_info=True``: ``(rims, info)``).

The rules
---------
1. Tangent planes. k nearest neighbours of every point in 3-D (``cKDTree``, in a Morton order of the points). The
   normal is the PCA normal of the neighbours where 15/16 of them lie within 0.15 r_k of its plane (r_k = distance
   to the k-th neighbour); elsewhere (a second sheet close by, e.g. the far face of a thin part, tilts plain PCA
   by > 18 degrees at 1/3 of the points of a Poisson slab 2 spacings thick) the best of the 35 planes through
   three of the 7 nearest neighbours (most neighbours within 0.15 r_k), refitted twice by PCA of its inliers.
   Or the given ``normals``. A neighbour counts for the tangent plane only inside the wedge
   ``|height| <= 0.3 r_k + 0.25 d`` (d = in-plane distance): not the far face, but curvature and noise.
2. Boundary test (PCL ``BoundaryEstimation``): the wedge neighbours projected onto the tangent plane; a boundary
   point has a largest angular gap between them above ``angle`` (default pi/2). Its gap direction d is the
   gap's bisector. Creases are not boundaries: a point with a neighbour out of the wedge, not behind it
   (offset . d > -0.25 |offset|), whose normal is turned by more than 30 degrees (the surface goes on across a
   sharp edge of a part or a folded tip; a thin part's far face is out of the wedge too, but parallel).
3. Depth: the radius t of the largest empty disc in the tangent plane that touches the point and has its centre
   on d, ``t = min_q |q - p|^2 / (2 (q - p).d)`` over the points q in the wedge with ``(q - p).d > 0`` -- exact:
   from the neighbours, then lowered by k-d tree queries at the disc centre until the disc is seen empty;
   capped at ``max_depth`` local spacings (an unbounded empty side: the outside of a scan). Local spacing
   s = 1/sqrt(density), density (m - 1) / (pi d_m^2) from the m wedge neighbours, its median over the point's
   non-boundary neighbours (whole discs), then the largest of that over its neighbours (on the sparse side of a
   density step most neighbours are on the dense side). Normalised depth v = t / s, where for v >= 0.8 s is
   also at least the largest spacing of the 8 points nearest to the disc's centre (the dense side's edge of a
   density step faces discs on the sparse side, whose chance gaps are the sparse side's).
4. Chance gaps (issue 14, the fit of :mod:`stages.detect.sampling` at its levels): on a random cloud the
   boundary test fires at chance gaps everywhere (21 % of a Poisson cloud's points), but their depth is what
   the sampling explains. The rate per point of depths above v is fitted on the cloud's own depths through
   Lambda(q1) = 1e-2 and Lambda(q2) = 1e-3 with an exponential tail ``ln Lambda = ln 1e-3 - beta (v - q2)``:
   the Gaussian/Rayleigh tail of sampling.py fits the largest empty disc at a given place, but this depth,
   taken in each point's best direction over a local spacing estimate, has a heavier tail (see ``_fit_tail``).
   Left out of the fit: points with v >= 4 (no usual sampling's chance) and their two rings of neighbours, then,
   refitting once, those above the first threshold and their rings (rims of small holes); for regular sampling
   (nearest-neighbour distance CV < 0.35) also depths at or above the floor. Threshold
   ``t* = max(q2 + ln(1e-3 / false_rate) / beta, 1.1 q2, min_spacings / 2)``: about ``false_rate`` points per
   point lie deeper by chance. Poisson: t* ~ 2.1 local spacings (holes from radius ~3 x 1/sqrt(density), 6
   spacings across, are found); jittered grids: the floor, 1.5 (radius 2: 4 spacings across).
5. Grouping. Cores: boundary points with v >= t* whose tangent plane is trustworthy (at least k/2 neighbours in
   the wedge, median |cos| to the neighbours' normals >= cos 20 degrees). Rim points: the cores and the boundary
   points within 1.25 t + 1 s of a core's disc centre, in its plane (height <= 0.5 s + 0.1 d) with normals within
   45 degrees. Links: rim points within ``link`` local spacings (either's) on one sheet, and cores whose discs
   overlap with the points within 8 spacings on one sheet. "One sheet": the chord between the two points is
   nearly perpendicular to the mean of their normals (exact on a sphere or cylinder of any radius; a parallel
   second sheet at height h gives h), within 0.5 s + 0.25 d (rim points) or 0.5 s + 0.05 d (cores). A rim is a
   connected component of at least 8 rim points holding a core (the smallest true rims measured have 12-16). A
   component whose points' wedge neighbourhoods are not flat (median surface variation lambda3 / sum lambda >
   0.017; rims of holes: ~0.003, up to 0.012 on the bunny; the folded tips of its ears before the crease test:
   0.02-0.03) is not a surface at the neighbourhood's scale: it is dropped and listed in ``info["folds"]``.
6. Border (``border="auto"``): a group is the open outer border of the scan, not a hole, when (a) it faces
   outward -- in its plane its points' gap directions point away from its centroid (mean cosine
   ``inwardness`` < 0; a hole's point into it) -- or (b) most of its cores are capped (an unbounded empty side)
   and inwardness < 0.5, or (c) its convex hull in its plane encloses more than half of the cloud's points (a
   rim around most of the surface: a bowl's rim, a cut-off end). A closed object's cloud has none.
   ``border="none"`` reports every group as a hole.

Measured (``tests/stages/detect/test_boundary.py``, ``benchmarks/bench_boundary.py`` ->
``benchmarks/results/boundary.md``): false holes, holes found and seconds at 100 k and 1 M points.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
from scipy.spatial import ConvexHull, QhullError, cKDTree

from stages.detect.sampling import _L1, _L2, _T_MIN_FACTOR

__all__ = ["CloudRim", "cloud_hole_rims"]

_SLAB0 = 0.3          # wedge: |height| <= _SLAB0 r_k + _SLOPE d (tangent plane membership)
_SLOPE = 0.25
_COS_CREASE = np.cos(np.radians(30))  # crease: a neighbour out of the wedge with a normal turned this much
_NORMAL_TOL = 0.15    # inlier distance of the robust normal's planes, in units of r_k
_COS_AGREE = np.cos(np.radians(20))  # a core point's normal agrees with its neighbours' (median) within 20 deg
_V_DISC = 0.8         # depths from which the spacing at the disc counts too
_V_SURE = 4.0         # normalised depth that no usual sampling reaches by chance (left out of the tail fit)
_TOUCH = 1.0          # rim points: boundary points within _TOUCH local spacings ...
_TOUCH_REL = 0.25     # ... plus _TOUCH_REL x its radius of a core disc
_DISC_SLOPE = 0.1     # rim points of a core disc: heights within _PAIR_TOL s + _DISC_SLOPE d of its plane
_DISC_LINK = 8.0      # linked core discs: their points within _DISC_LINK local spacings, ...
_PAIR_TOL = 0.5       # linked rim points, core discs: heights within _PAIR_TOL s + _PAIR_SLOPE d of each
_PAIR_SLOPE = 0.05    # other's tangent plane (rim points: + _SLOPE d)
_FOLD_VARIATION = 0.017  # groups whose wedge neighbourhoods are less flat than this are folds, not holes
_OPEN_INWARD = 0.5    # a group with only capped discs is the border unless its inwardness is at least this
_COS_NORMAL = np.cos(np.pi / 4)
_REGULAR_CV = 0.35    # NN-distance CV below which sampling is regular (Poisson: 0.52), as in sampling.py
_BLOCK = 65536        # points per vectorised block
_ENCLOSE_SAMPLE = 20000
_MIN_GROUP = 8         # points of a rim (the smallest true rims measured: 12-16 points, at 4 spacings across)


@dataclass(frozen=True, eq=False)
class CloudRim:
    """One group of boundary points of a point cloud: a hole's rim, or the scan's open border.

    Attributes
    ----------
    indices : ndarray of int64, shape (M,)
        Indices into ``points`` of the rim points, ordered by angle around ``centre`` in the rim's plane.
    centre : ndarray, shape (3,)
        Centroid of the rim points.
    normal : ndarray, shape (3,)
        Unit mean tangent-plane normal of the rim points (principal axis of sum n n^T); oriented like the given
        normals' sum when normals were given, else away from the cloud's centroid.
    radius : float
        Mean distance of the rim points from ``centre`` in the plane normal to ``normal``, scan units.
    border : bool
        True: the open outer border of the scan (see the module's rule 6), not a hole.
    depth : float
        Radius of the largest empty disc found at the rim (largest tangent-disc depth of its points), scan units
        (capped at ``max_depth`` spacings).
    depth_centre : ndarray, shape (3,)
        Centre of that disc (in the tangent plane of the point it touches).
    spacing : float
        Median local spacing of the rim points (rule 3: ~1.15 x 1/sqrt(density) on a uniform cloud), scan units.
    threshold : float
        Depth a hole needs at the deepest rim point, t* x its local spacing, scan units (``depth >= threshold``).
    expected_chance : float
        Expected number of points in the whole cloud at least this deep (relative to their spacing) by chance,
        from the fitted tail: the rim's significance (a real hole: << 1).
    n_core : int
        Rim points deeper than the threshold.
    inwardness : float
        Mean cosine between the points' gap directions and the directions to the rim's centroid, in the rim's
        plane: ~ +1 for a hole, < 0 for an outer border.
    enclosed : float
        Fraction of the cloud's points (a sample of up to 20 000) inside the rim's convex hull in its plane.
    reason : str
        Why the group is a hole or the border.
    """

    indices: np.ndarray
    centre: np.ndarray
    normal: np.ndarray
    radius: float
    border: bool
    depth: float
    depth_centre: np.ndarray
    spacing: float
    threshold: float
    expected_chance: float
    n_core: int
    inwardness: float
    enclosed: float
    reason: str


def cloud_hole_rims(points, *, normals=None, k=16, angle=np.pi / 2, false_rate=1e-6, min_spacings=3.0,
                    border="auto", link=2.5, max_depth=8.0, return_info=False, workers=1):
    """Find the holes of a point cloud (no faces): groups of boundary points around empty regions larger than
    the local sampling explains.

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Finite coordinates, N >= max(k + 1, 20) distinct-enough points.
    normals : array_like, shape (N, 3), optional
        Normals (any length > 0, any orientation); default: PCA of the k neighbours.
    k : int, optional
        Neighbours per point (default 16), 8 <= k <= 64.
    angle : float, optional
        Boundary test: largest angular gap between the projected neighbours, radians in (0, 2 pi); default pi/2.
    false_rate : float, optional
        Target chance (false) holes per point, in (0, 1); default 1e-6.
    min_spacings : float, optional
        A hole holds an empty disc at least this many local spacings across (default 3; binds for regular
        sampling), >= 0.
    border : {"auto", "none"}, optional
        "auto": tell the open outer border of a scan by the module's rule 6; "none": every group is a hole.
    link : float, optional
        Linking distance between rim points, in local spacings (default 2.5), > 0.
    max_depth : float, optional
        Depth cap, in local spacings (default 8), > 4.
    return_info : bool, optional
        Also return a dict of the detection parameters (spacing, tail fit, threshold, counts, the dropped folds).
    workers : int, optional
        k-d tree query workers (default 1; -1 = all cores).

    Returns
    -------
    rims : list of CloudRim
        Holes and borders, largest rim first.
    info : dict
        Only with ``return_info``.

    Raises
    ------
    ValueError
        If ``points`` is not of shape (N, 3), holds NaN or inf, has too few points or spans no volume in two
        directions; if ``normals`` does not match or has a zero or non-finite row; if an option is out of range.
    """
    P, Nrm = _check(points, normals, k=k, angle=angle, false_rate=false_rate, min_spacings=min_spacings,
                    border=border, link=link, max_depth=max_depth)
    opts = dict(k=k, angle=angle, false_rate=false_rate, min_spacings=min_spacings, border=border, link=link,
                max_depth=max_depth, workers=workers)
    return _rims(P, Nrm, return_info=return_info, **opts)


def _rims(P, Nrm, *, k, angle, false_rate, min_spacings, border, link, max_depth, return_info, workers):
    n = len(P)
    k = int(k)
    # work in a spatially coherent order (Morton code of a 1024^3 grid): the k-d tree queries and the gathers of
    # neighbour coordinates run ~2x faster than on a random order; indices are mapped back at the end
    order = _morton_order(P)
    P = P[order]
    if Nrm is not None:
        Nrm = Nrm[order]
    tree = cKDTree(P)
    dist, idx = tree.query(P, k=k + 1, workers=workers)
    if (dist[:, 1] == 0).any():  # coincident points: each position once (indices of its first occurrence)
        _, first = np.unique(P, axis=0, return_index=True)
        first = np.sort(order[first])
        if len(first) < max(k + 1, 20):
            raise ValueError(f"cloud_hole_rims: need at least {max(k + 1, 20)} distinct points for k = {k}, "
                             f"got {len(first)}")
        inv = np.argsort(order)
        res = _rims(P[inv][first], None if Nrm is None else Nrm[inv][first], return_info=return_info, k=k,
                    angle=angle, false_rate=false_rate, min_spacings=min_spacings, border=border, link=link,
                    max_depth=max_depth, workers=workers)
        rims, info = res if return_info else (res, None)
        rims = [dataclasses.replace(r, indices=first[r.indices]) for r in rims]
        if not return_info:
            return rims
        info.update(n_points=n, distinct_points=len(first))
        return rims, info
    idx = idx.astype(np.int64)
    nn = dist[:, 1]
    pos = nn[nn > 0]
    nn_cv = float(np.std(pos) / np.mean(pos)) if len(pos) else 0.0

    # --- per point: normal, wedge, boundary test, gap direction, raw spacing, depth from the neighbours
    normal = np.empty((n, 3))
    gdir = np.empty((n, 3))
    gap = np.empty(n)
    s_raw = np.empty(n)
    t0 = np.empty(n)
    ok0 = np.empty(n, dtype=bool)
    m_in = np.empty(n, dtype=np.int64)
    rk = dist[:, -1]
    for b0 in range(0, n, _BLOCK):
        sl = slice(b0, min(b0 + _BLOCK, n))
        r = _local(P, idx[sl], rk[sl], None if Nrm is None else Nrm[sl], angle)
        normal[sl], gdir[sl], gap[sl], s_raw[sl], t0[sl], ok0[sl], m_in[sl] = r
    spacing = np.empty(n)
    for b0 in range(0, n, _BLOCK):
        sl = slice(b0, min(b0 + _BLOCK, n))
        # median over the point and its neighbours that are not boundary points (their discs are whole)
        ib = idx[sl]
        bnd = gap[ib] > angle
        srt = np.sort(np.where(bnd, np.inf, s_raw[ib]), axis=1)
        cnt = (~bnd).sum(axis=1)
        rows = np.arange(len(ib))
        med = 0.5 * (srt[rows, np.maximum(cnt - 1, 0) // 2] + srt[rows, np.maximum(cnt, 1) // 2 - (cnt == 0)])
        spacing[sl] = np.where(cnt > 0, med, np.median(s_raw[ib], axis=1))
    smooth = np.empty(n)  # then the largest over the neighbours: at a density step the sparse side's points
    for b0 in range(0, n, _BLOCK):  # have mostly dense-side neighbours, whose spacing would inflate their depth
        sl = slice(b0, min(b0 + _BLOCK, n))
        smooth[sl] = np.max(spacing[idx[sl]], axis=1)
    spacing = smooth
    boundary = gap > angle
    crease = _creases(P, idx, normal, gdir, rk, np.flatnonzero(boundary))
    boundary[crease] = False

    # --- exact tangent-disc depth, capped
    cap = max_depth * spacing
    t = np.minimum(t0, cap)
    verified = ok0 & (t0 <= cap) & (2.0 * t <= rk)
    verified |= ~boundary & (t <= 0.25 * spacing)  # depth far below any threshold: no need to be exact
    todo = np.flatnonzero(~verified)
    t = _refine_depth(tree, P, normal, gdir, t, rk, todo, k=k, workers=workers)
    # normalised by the spacing where the disc is: the largest of the point's and of the 8 points nearest to the
    # disc's centre (at a density step the dense side's edge faces discs on the sparse side)
    v = t / spacing
    cand = np.flatnonzero(v >= _V_DISC)
    if len(cand):
        _, iq = tree.query(P[cand] + t[cand, None] * gdir[cand], k=min(8, n), workers=workers)
        v[cand] = t[cand] / np.maximum(spacing[cand], spacing[iq].max(axis=1))

    # --- tail of the chance depths and threshold
    regular = nn_cv < _REGULAR_CV
    floor = 0.5 * float(min_spacings)
    # the tail is fitted away from sure holes and borders (v >= 4) and their two rings of neighbours; then once
    # more away from the points above that fit's threshold (the rims of holes of 2.5-4 spacings, which would
    # inflate it; chance points above it are ~false_rate per point, too few to change the fit)
    level = _V_SURE
    for _ in range(2):
        near = v >= level
        for _ in range(2):
            near[idx[near, 1:].ravel()] = True
        st = _fit_tail(v[~near] if (~near).sum() >= 100 else v, regular=regular, floor=floor,
                       false_rate=false_rate)
        level = min(level, max(st["t_star"], floor))
    t_star = max(st["t_star"], floor)

    # --- rim points and their groups
    centre_disc = P + t[:, None] * gdir
    core = np.flatnonzero(boundary & (v >= t_star))
    # a core needs a trustworthy tangent plane: most neighbours in its wedge, normals agreeing with theirs
    agree = np.median(np.abs(np.einsum("bki,bi->bk", normal[idx[core, 1:]], normal[core])), axis=1)
    reliable = (m_in[core] >= k // 2) & (agree >= _COS_AGREE)
    core = core[reliable]
    member, extra = _attach(P, normal, spacing, rk, t, centre_disc, boundary, core, tau=_TOUCH)
    labels, ngroups = _group(P, normal, spacing, member, extra, link=link)
    is_core = np.isin(member, core)
    rims = []
    centroid_all = P.mean(axis=0)
    sample = P if n <= _ENCLOSE_SAMPLE else P[np.random.default_rng(0).choice(n, _ENCLOSE_SAMPLE, replace=False)]
    folds = []
    for g in range(ngroups):
        sel = labels == g
        if sel.sum() < _MIN_GROUP or not is_core[sel].any():  # a rim holds a core
            continue
        var = _surface_variation(P, idx, normal, rk, member[sel])
        if var > _FOLD_VARIATION:  # not a surface at the neighbourhood's scale: a fold, a sharp thin tip
            folds.append({"points": int(sel.sum()), "centre": P[member[sel]].mean(axis=0).tolist(),
                          "surface_variation": var})
            continue
        rims.append(_rim(P, Nrm, normal, gdir, spacing, t, v, centre_disc, member[sel], t_star, st, n,
                         centroid_all, sample, border, max_depth))
    rims = [dataclasses.replace(r, indices=order[r.indices]) for r in rims]
    rims.sort(key=lambda r: -len(r.indices))
    if not return_info:
        return rims
    info = {
        "n_points": n, "k": k, "angle": float(angle), "boundary_points": int(boundary.sum()),
        "rim_points": int(len(member)), "groups": int(ngroups), "holes": sum(not r.border for r in rims),
        "borders": sum(r.border for r in rims), "spacing_median": float(np.median(spacing)),
        "nn_cv": nn_cv, "regular": bool(regular), "threshold_factor": float(t_star),
        "threshold_median": float(t_star * np.median(spacing)), "false_rate": float(false_rate),
        "min_spacings": float(min_spacings), "expected_false": float(n * _tail_rate(t_star, st)),
        "tail": {key: st[key] for key in ("l1", "l2", "q1", "q2", "beta", "fit_points")},
        "folds": folds, "distinct_points": n, "crease_points": int(len(crease)), "depth_refined": int(len(todo)),
        "unreliable_cores": int((~reliable).sum()),
    }
    return rims, info


# ----------------------------------------------------------------------------------------------------------------
# input checks


def _check(points, normals, *, k, angle, false_rate, min_spacings, border, link, max_depth):
    name = "cloud_hole_rims"
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name}: points must have shape (N, 3), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise ValueError(f"{name}: points must be real numbers, got dtype {arr.dtype}")
    if not (isinstance(k, (int, np.integer)) and 8 <= k <= 64):
        raise ValueError(f"{name}: k must be an integer in [8, 64], got {k!r}")
    need = max(int(k) + 1, 20)
    if arr.shape[0] < need:
        raise ValueError(f"{name}: need at least {need} points for k = {k}, got {arr.shape[0]}")
    arr = np.asarray(arr, dtype=np.float64)
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise ValueError(f"{name}: points hold non-finite values (NaN or inf) in {len(rows)} point(s), "
                         f"first at row {rows[0]}")
    sv = np.linalg.svd(arr - arr.mean(axis=0), compute_uv=False)
    if not sv[1] > 1e-12 * max(sv[0], 1e-300):
        raise ValueError(f"{name}: the points span no surface (they lie on a line or at one place)")
    nrm = None
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float64)
        if nrm.shape != arr.shape:
            raise ValueError(f"{name}: normals must have shape {arr.shape}, got {nrm.shape}")
        ln = np.linalg.norm(nrm, axis=1)
        badn = ~(np.isfinite(ln) & (ln > 0))
        if badn.any():
            raise ValueError(f"{name}: normals hold {int(badn.sum())} zero or non-finite row(s), "
                             f"first at row {np.flatnonzero(badn)[0]}")
        nrm = nrm / ln[:, None]
    if not (0 < angle < 2 * np.pi):
        raise ValueError(f"{name}: angle must be in (0, 2 pi) radians, got {angle!r}")
    if not (0 < false_rate < 1):
        raise ValueError(f"{name}: false_rate must be in (0, 1), got {false_rate!r}")
    if not (np.isfinite(min_spacings) and min_spacings >= 0):
        raise ValueError(f"{name}: min_spacings must be >= 0, got {min_spacings!r}")
    if border not in ("auto", "none"):
        raise ValueError(f"{name}: border must be 'auto' or 'none', got {border!r}")
    if not (np.isfinite(link) and link > 0):
        raise ValueError(f"{name}: link must be a positive number of spacings, got {link!r}")
    if not (np.isfinite(max_depth) and max_depth > _V_SURE):
        raise ValueError(f"{name}: max_depth must be > {_V_SURE:g} spacings, got {max_depth!r}")
    return arr, nrm


# ----------------------------------------------------------------------------------------------------------------
# per-point geometry


def _spread_bits(v):
    """Spread the low 10 bits of v (uint64) to every third bit."""
    v = v & np.uint64(0x3FF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x30000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x300F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x30C30C3)
    v = (v | (v << np.uint64(2))) & np.uint64(0x9249249)
    return v


def _morton_order(P):
    """Permutation (N,) sorting the points along a Morton (Z-order) curve of a 1024^3 grid over their box."""
    lo = P.min(axis=0)
    ext = float((P.max(axis=0) - lo).max())
    q = np.minimum((P - lo) * (1023.0 / max(ext, 1e-300)), 1023).astype(np.uint64)
    code = _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << np.uint64(1)) | (_spread_bits(q[:, 2]) << np.uint64(2))
    return np.argsort(code, kind="stable")


def _basis(nrm):
    """Unit tangent vectors u, v (B, 3) with (u, v, n) orthonormal."""
    a = np.where((np.abs(nrm[:, 0]) < 0.9)[:, None], np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    u = np.cross(nrm, a)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(nrm, u)


def _local(P, idx, rk, nrm, angle):
    """Normal, gap direction, largest gap, raw spacing, neighbour depth and whether it is exact, for a block."""
    nb = idx[:, 1:]
    B, k = nb.shape
    me = P[idx[:, 0]]  # the point itself (or a coincident one: same position)
    off = (P[nb] - me[:, None, :]).astype(np.float32)  # offsets: float32 is exact enough and twice as fast
    rk32 = rk.astype(np.float32)
    if nrm is None:
        nrm = _robust_normal(off, _NORMAL_TOL * rk32)
    nrm = np.asarray(nrm, dtype=np.float64)
    u, vv = _basis(nrm)
    frame = np.stack([u, vv, nrm], axis=2).astype(np.float32)  # (B, 3, 3): columns u, v, n
    loc = np.matmul(off, frame)
    x, y, h = loc[..., 0], loc[..., 1], loc[..., 2]
    d = np.hypot(x, y)
    inw = (np.abs(h) <= _SLAB0 * rk32[:, None] + np.float32(_SLOPE) * d) & (d > 0)
    m = inw.sum(axis=1)
    ang = np.where(inw, np.arctan2(y, x), np.float32(np.nan)).astype(np.float64)
    ang.sort(axis=1)  # NaN last
    diffs = np.diff(ang, axis=1)  # NaN past the m-th
    first = ang[:, 0]
    last = ang[np.arange(B), np.maximum(m - 1, 0)]
    wrap = first + 2 * np.pi - last
    allg = np.concatenate([diffs, wrap[:, None]], axis=1)
    allg = np.where(np.isnan(allg), -1.0, allg)
    j = np.argmax(allg, axis=1)
    gap = allg[np.arange(B), j]
    start = np.where(j < k - 1, ang[np.arange(B), np.minimum(j, k - 1)], last)
    bis = start + 0.5 * gap
    few = m < 3
    gap = np.where(few, 2 * np.pi, gap)
    bis = np.where(few, 0.0, bis)
    gd = np.cos(bis)[:, None] * u + np.sin(bis)[:, None] * vv
    # raw spacing: density (m - 1) / area of the disc to the farthest wedge neighbour, less a boundary gap
    dmax = np.where(inw, d, 0.0).max(axis=1).astype(np.float64)
    area = np.pi * dmax ** 2
    s_raw = np.sqrt(area / np.maximum(m - 1, 1))
    s_raw = np.where(m >= 3, s_raw, rk)
    # depth from the neighbours: t = min |q - p|^2 / (2 (q - p).d) over wedge neighbours on the gap side
    along = x * np.cos(bis).astype(np.float32)[:, None] + y * np.sin(bis).astype(np.float32)[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        tq = np.where(inw & (along > 1e-6 * d), d * d / (2 * along), np.float32(np.inf))
    t0 = tq.min(axis=1).astype(np.float64)
    ok = np.isfinite(t0)
    t0 = np.where(ok, t0, np.inf)
    return nrm, gd, gap, s_raw, t0, ok, m


def _creases(P, idx, normal, gdir, rk, cand):
    """The points of ``cand`` that sit at a crease (a sharp edge of a part, a fold), not at a boundary: a neighbour
    out of the wedge, not behind the point, whose normal differs by more than 30 degrees -- the surface goes on out
    of the tangent plane. (A thin part's far face is out of the wedge too, but parallel.)"""
    out = []
    for b0 in range(0, len(cand), _BLOCK):
        c = cand[b0:b0 + _BLOCK]
        nb = idx[c, 1:]
        off = P[nb] - P[c][:, None, :]
        n = normal[c]
        h = np.einsum("bki,bi->bk", off, n)
        r3 = np.sqrt(np.einsum("bki,bki->bk", off, off))
        d = np.sqrt(np.maximum(r3 * r3 - h * h, 0.0))
        inw = np.abs(h) <= _SLAB0 * rk[c][:, None] + _SLOPE * d
        ahead = np.einsum("bki,bi->bk", off, gdir[c])
        turned = np.abs(np.einsum("bki,bi->bk", normal[nb], n)) < _COS_CREASE
        out.append(c[(~inw & turned & (ahead > -0.25 * r3)).any(axis=1)])
    return np.concatenate(out) if out else cand[:0]


def _pca_normal(off, mask):
    """Smallest principal axis (B, 3) of neighbour offsets (B, k, 3), over the ``mask``ed ones (and the point
    itself) when given."""
    if mask is None:
        c = off - off.mean(axis=1, keepdims=True)
    else:
        w = mask[..., None].astype(off.dtype)
        cnt = 1.0 + w.sum(axis=1)  # the point itself, at offset 0
        mean = (off * w).sum(axis=1) / cnt
        c = (off - mean[:, None, :]) * w
        c = np.concatenate([c, -mean[:, None, :]], axis=1)
    return _smallest_eigvec(np.matmul(c.transpose(0, 2, 1), c))


def _smallest_eigvec(A):
    """Unit eigenvectors (B, 3) of the smallest eigenvalue of symmetric 3x3 matrices A (B, 3, 3), in closed form
    (the trigonometric eigenvalue formula, then the cross product of two rows of A - lambda I): ~5x faster than
    batched ``eigh``; ``eigh`` where that is ill-conditioned (two small eigenvalues, isotropic matrices)."""
    A = A.astype(np.float64)
    a00, a11, a22 = A[:, 0, 0], A[:, 1, 1], A[:, 2, 2]
    a01, a02, a12 = A[:, 0, 1], A[:, 0, 2], A[:, 1, 2]
    q = (a00 + a11 + a22) / 3.0
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = np.sqrt(np.maximum((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) / 6.0, 0.0))
    ps = np.where(p > 0, p, 1.0)
    det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)) / ps ** 3
    phi = np.arccos(np.clip(0.5 * det, -1.0, 1.0)) / 3.0
    lam_hi = q + 2.0 * p * np.cos(phi)
    lam_lo = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    lam_mid = 3.0 * q - lam_hi - lam_lo
    M = A - lam_lo[:, None, None] * np.eye(3)
    c01 = np.cross(M[:, 0], M[:, 1])
    c02 = np.cross(M[:, 0], M[:, 2])
    c12 = np.cross(M[:, 1], M[:, 2])
    cs = np.stack([c01, c02, c12], axis=1)
    nn = np.einsum("bki,bki->bk", cs, cs)
    j = np.argmax(nn, axis=1)
    rows = np.arange(len(A))
    v = cs[rows, j]
    ln = np.sqrt(nn[rows, j])
    # well-conditioned: the two larger eigenvalues apart from the smallest, relative to the spread
    good = (p > 0) & (lam_mid - lam_lo > 1e-6 * np.maximum(lam_hi - lam_lo, 1e-300)) & (ln > 0)
    out = np.empty((len(A), 3))
    out[good] = v[good] / ln[good, None]
    bad = ~good
    if bad.any():
        out[bad] = np.linalg.eigh(A[bad])[1][:, :, 0]
    return out


_TRIPLES = np.array([(a, b, c) for c in range(2, 7) for b in range(1, c) for a in range(b)])


def _robust_normal(off, tol):
    """Tangent-plane normals (B, 3) that a nearby second sheet does not tilt.

    The PCA normal of all the neighbours is kept where nearly all of them (15/16) lie within ``tol`` (B,) of its
    plane through the point. Elsewhere, candidates: the planes through three of the point's 7 nearest neighbours
    (35) that pass within ``tol`` of the point; each is scored by the neighbours within ``tol`` of it (ties: the
    least mean distance); the best is refitted twice by the PCA of its inliers and the point. (Plain PCA of a
    neighbourhood that straddles two sheets 2 spacings apart tilts by more than 18 degrees at ~1/3 of a Poisson
    cloud's points.)"""
    rel = off - off.mean(axis=1, keepdims=True)
    nrm = _smallest_eigvec(np.matmul(rel.transpose(0, 2, 1), rel)).astype(off.dtype)
    fit = (np.abs(np.matmul(rel, nrm[:, :, None])[..., 0]) <= tol[:, None]).sum(axis=1) >= (15 * off.shape[1]) // 16
    bad = np.flatnonzero(~fit)
    if len(bad):
        nrm[bad] = _triple_normal(off[bad], tol[bad])
    return nrm


def _triple_normal(off, tol):
    B = len(off)
    qa, qb, qc = (off[:, _TRIPLES[:, i]] for i in range(3))
    cn = np.cross(qb - qa, qc - qa)
    ln = np.linalg.norm(cn, axis=2, keepdims=True)
    cn /= np.maximum(ln, 1e-300)
    base = np.einsum("bmi,bmi->bm", qa, cn)  # plane: x.n = base; the point (offset 0) is at distance |base|
    h = np.abs(np.einsum("bki,bmi->bmk", off, cn) - base[..., None])
    inl = h <= tol[:, None, None]
    cnt = inl.sum(axis=2)
    score = cnt - np.where(inl, h, 0.0).sum(axis=2) / (tol[:, None] * (1 + cnt))
    ok = (ln[..., 0] > 1e-9 * np.max(ln)) & (np.abs(base) <= tol[:, None])
    score = np.where(ok, score, -1.0)
    nrm = cn[np.arange(B), np.argmax(score, axis=1)]
    nrm = np.where(ok.any(axis=1)[:, None], nrm, _pca_normal(off, None))
    for _ in range(2):
        hh = np.abs(np.einsum("bki,bi->bk", off, nrm))
        inl = hh <= tol[:, None]
        good = inl.sum(axis=1) >= 3
        nrm = np.where(good[:, None], _pca_normal(off, inl), nrm)
    return nrm


def _refine_depth(tree, P, normal, gdir, t, rk, todo, *, k, workers):
    """Lower the neighbour-based tangent-disc depth ``t`` of points ``todo`` until the disc is seen empty: query the
    k nearest points to the disc centre; the disc is empty when none of them (in the point's wedge, on the gap
    side) is inside, and the farthest of them is beyond the disc's radius."""
    t = t.copy()
    kq = min(k, len(P))
    active = todo
    for _ in range(40):
        if len(active) == 0:
            break
        nxt = []
        for b0 in range(0, len(active), _BLOCK):
            a = active[b0:b0 + _BLOCK]
            ta = t[a]
            c = P[a] + ta[:, None] * gdir[a]
            dq, iq = tree.query(c, k=kq, workers=workers)
            off = P[iq] - P[a][:, None, :]
            nv = normal[a]
            h = np.einsum("bki,bi->bk", off, nv)
            pl = off - h[..., None] * nv[:, None, :]
            d2 = np.einsum("bki,bki->bk", pl, pl)
            d = np.sqrt(d2)
            along = np.einsum("bki,bi->bk", pl, gdir[a])
            inw = np.abs(h) <= _SLAB0 * rk[a][:, None] + _SLOPE * d
            with np.errstate(divide="ignore", invalid="ignore"):
                tq = np.where(inw & (along > 1e-12 * d), d2 / (2 * along), np.inf)
            tnew = np.minimum(tq.min(axis=1), ta)
            lowered = tnew < ta * (1 - 1e-9)
            far = dq[:, -1]
            blind = ~lowered & (far < ta)  # every one of the k nearest is out of the wedge: cannot see farther
            tnew = np.where(blind, np.maximum(far, 0.0), tnew)
            t[a] = tnew
            nxt.append(a[lowered])
        active = np.concatenate(nxt) if nxt else active[:0]
    return t


# ----------------------------------------------------------------------------------------------------------------
# chance-gap tail


def _fit_tail(v, *, regular, floor, false_rate):
    """Exponential tail of the normalised depths, ``ln Lambda(v) = ln lambda2 - beta (v - q2)``, through the 1e-2
    and 1e-3 per-point quantiles q1, q2 (at least 200 and 20 points above them), and its threshold t* with
    Lambda(t*) = false_rate (t* >= 1.1 q2). Returns the parameters and t*.

    Why not the Gaussian/Rayleigh tail of :mod:`stages.detect.sampling`: that one describes the largest empty
    disc at a *given* place; the depth here is taken in each point's best direction (its largest angular gap)
    and normalised by a local spacing estimate, and its tail is heavier: on 2 M Poisson points (q1 = 1.27,
    q2 = 1.49) the Gaussian fit through the same quantiles predicts 1.1e-6 points per point above v = 2.0 and
    2.2e-7 above 2.1 where 2.0e-6 and 5e-7 are measured; the exponential fit predicts 4.5e-6 and 1.5e-6 (it
    errs on the safe side)."""
    vv = v[v < _V_SURE]
    if regular:
        vv = vv[vv < floor]
    ns = len(vv)
    l1 = max(_L1, 200.0 / max(ns, 1))
    l2 = max(_L2, 20.0 / max(ns, 1))
    k1, k2 = min(int(l1 * ns), ns - 1), min(int(l2 * ns), ns - 1)
    part = np.partition(vv, [ns - 1 - k1, ns - 1 - k2])  # the (k1+1)-th and (k2+1)-th largest
    q1, q2 = float(part[ns - 1 - k1]), float(part[ns - 1 - k2])
    beta = float(np.log(l1 / l2) / (q2 - q1)) if q2 > q1 * (1 + 1e-6) else np.inf
    if false_rate >= l2 or not np.isfinite(beta):
        t_star = q2
    else:
        t_star = q2 + float(np.log(l2 / false_rate)) / beta
    t_star = max(t_star, _T_MIN_FACTOR * q2)
    return {"l1": l1, "l2": l2, "q1": q1, "q2": q2, "beta": beta, "t_star": t_star, "fit_points": ns}


def _tail_rate(v, st):
    """Fitted rate per point of normalised depths above ``v`` (at most 1)."""
    v = np.asarray(v, dtype=float)
    if not np.isfinite(st["beta"]):
        return np.where(v > st["q2"], 0.0, st["l2"])
    with np.errstate(over="ignore"):
        return np.minimum(st["l2"] * np.exp(-st["beta"] * (v - st["q2"])), 1.0)


# ----------------------------------------------------------------------------------------------------------------
# grouping and rims


def _attach(P, normal, spacing, rk, t, cdisc, boundary, core, *, tau):
    """Rim points: the boundary points within ``tau`` local spacings of a core disc (centre ``cdisc``, radius
    ``t``), in the core point's wedge and with normals within 45 degrees of its normal; the cores included."""
    none = np.zeros((0, 2), dtype=np.int64)
    bidx = np.flatnonzero(boundary)
    if len(core) == 0 or len(bidx) == 0:
        return core, none
    btree = cKDTree(P[bidx])
    lists = btree.query_ball_point(cdisc[core], r=(1 + _TOUCH_REL) * t[core] + tau * spacing[core])
    lens = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
    if lens.sum() == 0:
        return core, none
    cand = bidx[np.concatenate([np.asarray(x, dtype=np.int64) for x in lists])]
    owner = np.repeat(core, lens)
    off = P[cand] - P[owner]
    nv = normal[owner]
    h = np.abs(np.einsum("bi,bi->b", off, nv))
    pl = np.sqrt(np.maximum(np.einsum("bi,bi->b", off, off) - h * h, 0.0))
    ok = h <= _PAIR_TOL * spacing[owner] + _DISC_SLOPE * pl
    ok &= np.abs(np.einsum("bi,bi->b", normal[cand], nv)) >= _COS_NORMAL
    edges = []
    # core discs of one empty region: overlapping, their points near each other on one sheet
    if len(core) > 1:
        C = cdisc[core]
        pairs = cKDTree(C).query_pairs(float(2 * t[core].max()), output_type="ndarray")
        if len(pairs):
            a, b = core[pairs[:, 0]], core[pairs[:, 1]]
            dc = cdisc[b] - cdisc[a]
            dd = np.linalg.norm(dc, axis=1)
            keep = dd < t[a] + t[b]
            keep &= np.abs(np.einsum("bi,bi->b", normal[a], normal[b])) >= _COS_NORMAL
            dp = P[b] - P[a]
            dpl = np.linalg.norm(dp, axis=1)
            keep &= dpl <= _DISC_LINK * np.maximum(spacing[a], spacing[b])  # a tilt errs less over less
            keep &= _same_sheet(dp, dpl, normal[a], normal[b], np.minimum(spacing[a], spacing[b]), _PAIR_SLOPE)
            edges.append(np.c_[a[keep], b[keep]])
    return np.union1d(core, cand[ok]), (np.concatenate(edges) if edges else none)


def _same_sheet(dp, dpl, na, nb, s, slope):
    """Whether point pairs (offsets ``dp`` (M, 3), lengths ``dpl``) lie on one sheet: the chord is nearly
    perpendicular to the mean of the two normals (exact on a sphere or a cylinder, whatever the curvature; a
    second sheet at height h gives h), within ``_PAIR_TOL s + slope d``."""
    sign = np.where(np.einsum("bi,bi->b", na, nb) < 0, -1.0, 1.0)
    mid = na + sign[:, None] * nb
    mid /= np.maximum(np.linalg.norm(mid, axis=1, keepdims=True), 1e-300)
    h = np.abs(np.einsum("bi,bi->b", dp, mid))
    return h <= _PAIR_TOL * s + slope * np.sqrt(np.maximum(dpl * dpl - h * h, 0.0))


def _group(P, normal, spacing, member, extra, *, link):
    """Connected components of the rim points ``member``: linked within ``link`` local spacings (either's), in
    each other's wedge, with normals within 45 degrees, and by the ``extra`` edges (pairs of point indices).
    Returns labels per member and the count."""
    m = len(member)
    if m == 0:
        return np.zeros(0, dtype=np.int64), 0
    Q = P[member]
    sub = cKDTree(Q)
    rr = link * spacing[member]
    pairs = sub.query_pairs(float(rr.max()), output_type="ndarray")
    if len(pairs) == 0:
        pairs = np.zeros((0, 2), dtype=np.int64)
    i, j = pairs[:, 0], pairs[:, 1]
    gi, gj = member[i], member[j]
    off = P[gj] - P[gi]
    dd = np.linalg.norm(off, axis=1)
    ok = dd <= np.maximum(rr[i], rr[j])
    ni, nj = normal[gi], normal[gj]
    ok &= np.abs(np.einsum("bi,bi->b", ni, nj)) >= _COS_NORMAL
    ok &= _same_sheet(off, dd, ni, nj, np.minimum(spacing[gi], spacing[gj]), _SLOPE)
    ei = np.searchsorted(member, extra[:, 0])
    ej = np.searchsorted(member, extra[:, 1])
    i = np.concatenate([i[ok], ei])
    j = np.concatenate([j[ok], ej])
    g = sparse.coo_matrix((np.ones(len(i)), (i, j)), shape=(m, m))
    ngroups, labels = csgraph.connected_components(g, directed=False)
    return labels, ngroups


def _plane_frame(nrm):
    u, v = _basis(nrm[None, :])
    return u[0], v[0]


def _surface_variation(P, idx, normal, rk, ids):
    """Median over points ``ids`` of the surface variation lambda3 / (lambda1 + lambda2 + lambda3) of the point and
    its wedge neighbours (rule 1): ~0.003 at holes' rims (also on a thin slab, curved parts, Poisson sampling),
    0.02-0.03 at the folded tips of the bunny's ears."""
    off = P[idx[ids, 1:]] - P[ids][:, None, :]
    h = np.einsum("bki,bi->bk", off, normal[ids])
    d = np.sqrt(np.maximum(np.einsum("bki,bki->bk", off, off) - h * h, 0.0))
    w = (np.abs(h) <= _SLAB0 * rk[ids][:, None] + _SLOPE * d)[..., None].astype(np.float64)
    mean = (off * w).sum(axis=1) / (1.0 + w.sum(axis=1))
    c = np.concatenate([(off - mean[:, None, :]) * w, -mean[:, None, :]], axis=1)
    ev = np.linalg.eigvalsh(np.matmul(c.transpose(0, 2, 1), c))
    return float(np.median(ev[:, 0] / np.maximum(ev.sum(axis=1), 1e-300)))


def _rim(P, Nrm, normal, gdir, spacing, t, v, cdisc, ids, t_star, st, n, centroid_all, sample, border, max_depth):
    X = P[ids]
    centre = X.mean(axis=0)
    nn = normal[ids]
    w, vec = np.linalg.eigh(nn.T @ nn)
    nrm = vec[:, -1]
    if Nrm is not None:
        ref = Nrm[ids].sum(axis=0)
    else:
        ref = centre - centroid_all
    if float(nrm @ ref) < 0:
        nrm = -nrm
    u, vv = _plane_frame(nrm)
    rel = X - centre
    xy = np.c_[rel @ u, rel @ vv]
    rad = np.hypot(xy[:, 0], xy[:, 1])
    order = np.argsort(np.arctan2(xy[:, 1], xy[:, 0]), kind="stable")
    gd = np.c_[gdir[ids] @ u, gdir[ids] @ vv]
    gdn = gd / np.maximum(np.hypot(gd[:, 0], gd[:, 1]), 1e-300)[:, None]
    inward = -(xy * gdn).sum(axis=1) / np.maximum(rad, 1e-300)
    inwardness = float(np.mean(inward))
    # fraction of the cloud inside the rim's convex hull in its plane
    enclosed = 0.0
    if len(ids) >= 3:
        try:
            hull = ConvexHull(xy)
            srel = sample - centre
            sxy = np.c_[srel @ u, srel @ vv]
            eq = hull.equations
            inside = np.all(sxy @ eq[:, :2].T + eq[:, 2] <= -1e-12 * max(float(rad.max()), 1e-300), axis=1)
            enclosed = float(inside.mean())
        except QhullError:  # collinear rim points: the hull has no area
            enclosed = 0.0
    best = int(np.argmax(v[ids]))
    core_ids = ids[v[ids] >= t_star]
    capped = bool(np.mean(v[core_ids] >= 0.999 * max_depth) >= 0.5)
    sp = float(np.median(spacing[ids]))
    if border == "none":
        is_border, reason = False, "hole (border='none': every group is a hole)"
    elif inwardness < 0:
        is_border, reason = True, f"border: faces outward (inwardness {inwardness:.2f} < 0)"
    elif capped and inwardness < _OPEN_INWARD:
        is_border, reason = True, (f"border: an unbounded empty side (most discs {max_depth:g} spacings deep) "
                                   f"that does not face inward (inwardness {inwardness:.2f} < {_OPEN_INWARD:g})")
    elif enclosed > 0.5:
        is_border, reason = True, f"border: encloses {enclosed:.0%} of the cloud in its plane (> 50 %)"
    else:
        is_border, reason = False, (f"hole: empty disc {v[ids[best]]:.2f} local spacings deep >= threshold "
                                    f"{t_star:.2f}, faces inward ({inwardness:.2f}), encloses {enclosed:.1%}")
    return CloudRim(
        indices=ids[order].astype(np.int64), centre=centre, normal=nrm, radius=float(rad.mean()),
        border=bool(is_border), depth=float(t[ids[best]]), depth_centre=cdisc[ids[best]].copy(), spacing=sp,
        threshold=float(t_star * spacing[ids[best]]), expected_chance=float(min(n * _tail_rate(v[ids].max(), st), n)),
        n_core=int((v[ids] >= t_star).sum()), inwardness=inwardness, enclosed=enclosed, reason=reason)
