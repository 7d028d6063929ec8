"""``fill.kriging``: universal kriging of the hole from the raw points of its ring, with a variogram fitted to the
scan around the hole.

Real terrain inside a hole is not smooth: the best linear predictor of a rough random field is kriging with that
field's own variogram. Per hole:

1. **Variogram.** The raw scan points of the known cells within ``annulus`` hole diameters of the hole (at most
   :data:`VARIOGRAM_POINTS`, a fixed-seed subsample) give the empirical semivariogram of their residual from a
   least-squares plane, in :data:`VARIOGRAM_BINS` lag bins up to one hole diameter (:func:`empirical_variogram`).
   The nugget (the scan's noise plus structure finer than its spacing) is the intercept of ``gamma = n + b h^2``
   over pairs closer than 1.5 spacings (:func:`noise_variance`), or ``noise^2`` when given. A model (``stable``:
   ``sill (1 - exp(-(h/range)^shape))``, shape in [0.2, 1.95]; ``exponential``: shape 1; ``power``:
   ``c h^shape``, shape in (0, 2)) is fitted above that nugget by weighted least squares with Cressie's weights
   ``N(h) / gamma(h)^2`` (:func:`fit_variogram`): a grid over range and shape, then a local refinement.
2. **Anisotropy** (``anisotropy = true``). Terrain has ridges and valleys: correlation runs further along them
   than across. The structure tensor of the height field's gradients over the annulus gives the steep and the
   gentle direction and the ratio of the correlation lengths (the square root of its eigenvalues' ratio, capped at
   :data:`MAX_ANISOTROPY`); variogram and kriging both work in the frame (det 1) where that ratio is 1
   (:func:`anisotropy_transform`), so the variogram's range is in that frame's units.
3. **Kriging.** The hole's cell centres are predicted by universal kriging with a linear drift (``drift =
   linear``; ``constant``: ordinary kriging; ``quadratic``: for domes and bowls) from the raw points of the known
   cells within ``ring`` cells of the hole, the nugget on the data's diagonal, so the prediction is the noise-free
   surface (:func:`krige`). Past
   ``max_points`` points, each cell's points are replaced by their mean (at their mean position, the nugget
   divided by their count), then, if still too many, a fixed-seed subsample is kept.
4. **Surface.** The predictions at the hole's cells and the known cells' heights at their centres (as
   ``fill.biharmonic`` takes them: the cell mean corrected by the local gradient times the points' offset) make a
   :class:`~stages.fill.biharmonic.GridSurface` over the window: C¹, through the scan's cells at the rim.

Roughness: kriging gives the conditional mean, which is smoother than the terrain (its roughness statistics are
not kept: the mean of many equally likely surfaces is flatter than any of them). That minimises the expected
squared error, and is the default. ``simulate = true`` draws one conditional simulation instead (the kriging mean
plus a Gaussian draw with the kriging error's covariance at the hole's cells, seeded by ``seed``): its roughness
is the fitted variogram's, in expectation, at about sqrt(2) times the mean's expected error.

Measured (``benchmarks/fidelity.py``: RMSE at the holes' cell centres). On its five real-DEM holes (Jacksboro's
four, topobathy's one): 107, 31.9, 45.6, 11.5 and 311 m, 1.05, 1.02, 1.10, 1.15 and 0.92 x the best peer of each
hole (GDAL's fill-nodata 102, scikit-image 31.3, scipy's RBF 41.3, GDAL 10.0, scikit-image 337), geometric mean
1.045 (fill.biharmonic 1.20: 176, 31.1, 45.6, 13.1, 344). On 17 further disc holes cut at random into the same two
DEMs (24-509 cells; a check, not used to set the defaults but for the anisotropy, added after it helped on both
sets): geometric mean 1.00 x each hole's best peer (GDAL, scikit-image, scipy's RBF and CloughTocher), better
than all four on 10 of 17 (fill.biharmonic 1.23, GDAL 1.42, the best single peer, scipy's RBF, 1.16), errors
pooled 0.76 x GDAL's. On Franke's smooth surface (``franke_shapes``) 0.2-0.5
x the best peer (fill.rbf_tension does better on three of its four holes). Every other variant measured
(exponential or power model, ordinary kriging, half or twice the annulus, a 6-cell ring, cell means instead of
raw points, the average of two models) was within a few per cent or worse, on one set or the other: single holes
differ far more between methods than the methods' averages do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg, ndimage
from scipy.optimize import least_squares
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist, pdist, squareform

from stages.base import Option
from stages.validate import auto_or, boolean, choice, integer, number

from .biharmonic import FillBiharmonic, GridSurface
from .contract import FillStage

__all__ = ["FillKriging", "Variogram", "empirical_variogram", "noise_variance", "fit_variogram", "krige",
           "anisotropy_transform", "MODELS", "DRIFTS"]

MODELS = ("stable", "exponential", "power")
DRIFTS = ("linear", "constant", "quadratic")
#: points of the annulus whose pairs make the empirical variogram (a fixed-seed subsample past it: ~1.1 M pairs)
VARIOGRAM_POINTS = 1500
#: lag bins of the empirical variogram, up to one hole diameter
VARIOGRAM_BINS = 15
#: a lag bin needs this many pairs to be used
MIN_PAIRS = 30
#: the nugget is estimated from the points of the known cells within this many cells of the hole
NOISE_CELLS = 8
#: cap of the anisotropy's correlation-length ratio
MAX_ANISOTROPY = 3.0
#: kriging needs at least this many data points
MIN_POINTS = 10
_SHAPE_MIN, _SHAPE_MAX = 0.2, 1.95  # stable shape; 2 (Gaussian) makes the system numerically singular
_POWER_MAX = 1.95  # power shape must stay below 2
#: added to the kriging matrix's diagonal, relative to the sill: a smooth model (shape near 2, range many spacings)
#: on dense points is numerically singular without it (a noise of 0.1 % of the sill's standard deviation)
JITTER = 1e-6


@dataclass(frozen=True)
class Variogram:
    """A fitted semivariogram ``gamma(h) = nugget + structure(h)``.

    ``model``: one of :data:`MODELS`; ``sill``: the structure's sill (for ``power``: its value at ``h = range``);
    ``range``: the scale of ``h`` (scan units); ``shape``: the exponent.
    """

    model: str
    nugget: float
    sill: float
    range: float
    shape: float

    def structure(self, h):
        """``gamma(h) - nugget`` for h > 0 (0 at h = 0), any shape."""
        h = np.asarray(h, dtype=float)
        if self.model == "power":
            return self.sill * (h / self.range) ** self.shape
        return self.sill * -np.expm1(-((h / self.range) ** self.shape))

    def __call__(self, h):
        h = np.asarray(h, dtype=float)
        return np.where(h > 0, self.nugget + self.structure(h), 0.0)

    def covariance(self, h):
        """The (generalised, for ``power``) covariance of the noise-free field at lags ``h``: ``sill - structure``
        (``-structure`` for ``power``, a conditionally positive definite kernel: valid with a drift)."""
        s = self.structure(h)
        return -s if self.model == "power" else self.sill - s


def _check_xy(name, xy):
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"{name}: xy must have shape (N, 2), got {xy.shape}")
    return xy


def empirical_variogram(xy, z, *, max_lag, bins=VARIOGRAM_BINS, max_points=VARIOGRAM_POINTS, detrend=True,
                        seed=0):
    """Binned empirical semivariogram of scattered heights.

    Parameters
    ----------
    xy : ndarray, shape (N, 2)
    z : ndarray, shape (N,)
    max_lag : float
        Largest lag (> 0); ``bins`` equal bins over ``(0, max_lag]``.
    bins : int
    max_points : int
        Past it, a subsample of that many points (``seed``) makes the pairs.
    detrend : bool
        Use the residual from the least-squares plane ``a + b x + c y``.
    seed : int

    Returns
    -------
    lags : ndarray, shape (B,)
        Mean pair distance per used bin (bins with at least :data:`MIN_PAIRS` pairs).
    gamma : ndarray, shape (B,)
        Half the mean squared difference per bin.
    counts : ndarray, shape (B,), int64
        Pairs per bin.
    """
    xy = _check_xy("empirical_variogram", xy)
    z = np.asarray(z, dtype=float)
    if z.shape != (len(xy),):
        raise ValueError(f"empirical_variogram: z must have shape ({len(xy)},), got {z.shape}")
    if not max_lag > 0:
        raise ValueError(f"empirical_variogram: max_lag must be > 0, got {max_lag}")
    if len(xy) > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(len(xy), max_points, replace=False))
        xy, z = xy[keep], z[keep]
    if detrend and len(xy) >= 3:
        A = np.c_[np.ones(len(xy)), xy - xy.mean(axis=0)]
        z = z - A @ np.linalg.lstsq(A, z, rcond=None)[0]
    d = pdist(xy)
    g = 0.5 * pdist(z[:, None], "sqeuclidean")
    b = np.floor(d / (max_lag / bins)).astype(np.int64)
    ok = (b < bins) & (d > 0)
    n = np.bincount(b[ok], minlength=bins)
    hs = np.bincount(b[ok], weights=d[ok], minlength=bins)
    gs = np.bincount(b[ok], weights=g[ok], minlength=bins)
    use = n >= MIN_PAIRS
    return hs[use] / n[use], gs[use] / n[use], n[use].astype(np.int64)


def noise_variance(xy, z, *, max_lag, max_points=20000, seed=0):
    """The nugget: intercept of ``gamma = n + b h^2`` fitted to the half squared differences of all pairs closer
    than ``max_lag`` (a smooth surface's variogram is quadratic at the origin; what does not vanish with the lag
    is noise). Returns ``n >= 0`` (0 with fewer than 10 such pairs).

    Parameters
    ----------
    xy : ndarray, shape (N, 2)
    z : ndarray, shape (N,)
    max_lag : float
        Typically 1.5 x the points' spacing.
    max_points : int
        Past it, a subsample of that many points (``seed``).
    """
    xy = _check_xy("noise_variance", xy)
    z = np.asarray(z, dtype=float)
    if len(xy) > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(len(xy), max_points, replace=False))
        xy, z = xy[keep], z[keep]
    pairs = cKDTree(xy).query_pairs(max_lag, output_type="ndarray")
    if len(pairs) < 10:
        return 0.0
    h2 = np.sum((xy[pairs[:, 0]] - xy[pairs[:, 1]]) ** 2, axis=1)
    g = 0.5 * (z[pairs[:, 0]] - z[pairs[:, 1]]) ** 2
    coef = np.linalg.lstsq(np.c_[np.ones(len(h2)), h2], g, rcond=None)[0]
    return float(max(coef[0], 0.0))


def fit_variogram(lags, gamma, counts, *, model="stable", nugget=0.0, min_range, max_range):
    """Fit a variogram model above a fixed nugget by weighted least squares (weights ``counts / gamma^2``).

    A grid over range (log-spaced in ``[min_range, max_range]``) and shape, the sill in closed form at each, then
    a bounded least-squares refinement from the best.

    Parameters
    ----------
    lags, gamma, counts : ndarray, shape (B,)
        From :func:`empirical_variogram`; B >= 2.
    model : str
        One of :data:`MODELS`.
    nugget : float
        Fixed, >= 0.
    min_range, max_range : float
        Bounds of the range (``stable``, ``exponential``; ``power`` takes ``max_range`` as its reference lag).

    Returns
    -------
    Variogram
    """
    lags, gamma, counts = (np.asarray(a, dtype=float) for a in (lags, gamma, counts))
    if model not in MODELS:
        raise ValueError(f"fit_variogram: model must be one of {', '.join(MODELS)}, got {model!r}")
    if len(lags) < 2:
        raise ValueError(f"fit_variogram: need at least 2 lag bins, got {len(lags)}")
    target = np.maximum(gamma - nugget, 1e-12 * max(gamma.max(), 1e-300))
    w = counts / target ** 2

    def sill_of(f):  # closed-form weighted LS sill for the unit-sill structure f (..., B)
        num = np.sum(w * f * target, axis=-1)
        den = np.maximum(np.sum(w * f * f, axis=-1), 1e-300)
        return np.maximum(num / den, 0.0)

    if model == "power":
        shapes = np.linspace(0.05, _POWER_MAX, 38)
        f = (lags[None, :] / max_range) ** shapes[:, None]
        s = sill_of(f)
        cost = np.sum(w * (s[:, None] * f - target) ** 2, axis=1)
        k = int(np.argmin(cost))
        x0 = [math.log(max(s[k], 1e-300)), shapes[k]]

        def res(p):
            return np.sqrt(w) * (np.exp(p[0]) * (lags / max_range) ** p[1] - target)

        r = least_squares(res, x0, bounds=([-np.inf, 0.05], [np.inf, _POWER_MAX]))
        return Variogram("power", float(nugget), float(np.exp(r.x[0])), float(max_range), float(r.x[1]))
    ranges = np.geomspace(min_range, max_range, 24)
    shapes = np.array([1.0]) if model == "exponential" else np.linspace(_SHAPE_MIN, _SHAPE_MAX, 36)
    f = -np.expm1(-((lags[None, None, :] / ranges[:, None, None]) ** shapes[None, :, None]))
    s = sill_of(f)
    cost = np.sum(w * (s[..., None] * f - target) ** 2, axis=-1)
    i, j = np.unravel_index(int(np.argmin(cost)), cost.shape)
    lo = [-np.inf, math.log(min_range), _SHAPE_MIN]
    hi = [np.inf, math.log(max_range), _SHAPE_MAX]
    x0 = [math.log(max(s[i, j], 1e-300)), math.log(ranges[i]), shapes[j]]
    if model == "exponential":
        lo, hi, x0 = lo[:2], hi[:2], x0[:2]

    def res(p):
        a = 1.0 if model == "exponential" else p[2]
        return np.sqrt(w) * (np.exp(p[0]) * -np.expm1(-((lags / np.exp(p[1])) ** a)) - target)

    x0 = np.clip(x0, np.array(lo) + 1e-9, np.array(hi) - 1e-9)
    r = least_squares(res, x0, bounds=(lo, hi))
    shape = 1.0 if model == "exponential" else float(r.x[2])
    return Variogram(model, float(nugget), float(np.exp(r.x[0])), float(np.exp(r.x[1])), shape)


def krige(xy, z, at, variogram: Variogram, *, nugget=None, drift="linear", simulate=False, seed=0):
    """Universal (linear drift) or ordinary kriging of the noise-free surface at ``at`` from noisy data.

    Parameters
    ----------
    xy : ndarray, shape (N, 2)
        Data sites.
    z : ndarray, shape (N,)
        Data heights.
    at : ndarray, shape (M, 2)
        Where to predict.
    variogram : Variogram
    nugget : None or ndarray, shape (N,)
        Per-datum noise variance on the system's diagonal (e.g. the nugget divided by a cell's point count for a
        cell mean); None: ``variogram.nugget`` for every datum.
    drift : str
        ``linear`` (``a + b x + c y``, universal kriging), ``constant`` (ordinary kriging) or ``quadratic``
        (the six monomials of degree <= 2; ``linear`` data need at least 4 points, ``quadratic`` 7).
    simulate : bool
        Return one conditional simulation (the mean plus a draw with the kriging error's covariance at ``at``,
        jointly) rather than the mean.
    seed : int
        Seed of the simulation's draw.

    Returns
    -------
    ndarray, shape (M,)
    """
    xy = _check_xy("krige", xy)
    at = _check_xy("krige", at)
    z = np.asarray(z, dtype=float)
    if z.shape != (len(xy),):
        raise ValueError(f"krige: z must have shape ({len(xy)},), got {z.shape}")
    if drift not in DRIFTS:
        raise ValueError(f"krige: drift must be one of {', '.join(DRIFTS)}, got {drift!r}")
    q = {"quadratic": 6, "linear": 3, "constant": 1}[drift]
    if len(xy) < max(MIN_POINTS, q + 1):
        raise ValueError(f"krige: need at least {max(MIN_POINTS, q + 1)} data points, got {len(xy)}")
    if not np.all(np.isfinite(z)) or not np.all(np.isfinite(xy)) or not np.all(np.isfinite(at)):
        raise ValueError("krige: xy, z and at must be finite")
    n = len(xy)
    # well-conditioned units: centred, lags in the range's units through the variogram, heights by their spread
    centre = xy.mean(axis=0)
    scale = float(np.ptp(xy, axis=0).max()) or 1.0
    zc = float(z.mean())
    zs = float(z.std()) or 1.0
    sill = variogram.sill or 1.0

    def cov(a, b):
        return variogram.covariance(cdist(a, b)) / sill

    def cov_self(a):  # cov(a, a) from each pair once: pdist's distances are cdist's, the values the same
        k = squareform(variogram.covariance(pdist(a)) / sill)
        k[np.diag_indices(len(a))] = variogram.covariance(np.zeros(1))[0] / sill
        return k

    def basis(p):
        u = (p - centre) / scale
        cols = [np.ones(len(p)), u[:, 0], u[:, 1], u[:, 0] ** 2, u[:, 0] * u[:, 1], u[:, 1] ** 2][:q]
        return np.stack(cols, axis=1)

    noise = np.full(n, variogram.nugget) if nugget is None else np.asarray(nugget, dtype=float)
    if noise.shape != (n,) or np.any(noise < 0):
        raise ValueError(f"krige: nugget must be None or {n} values >= 0")
    K = cov_self(xy)
    K[np.diag_indices(n)] += noise / sill + JITTER
    P = basis(xy)
    M = np.zeros((n + q, n + q))
    M[:n, :n] = K
    M[:n, n:] = P
    M[n:, :n] = P.T
    rhs = np.r_[(z - zc) / zs, np.zeros(q)]
    # LU (scipy's ``solve`` is ~15x slower here: it estimates the condition number)
    lu = linalg.lu_factor(M, check_finite=False)
    if not np.all(np.isfinite(lu[0])) or np.min(np.abs(np.diag(lu[0]))) == 0:
        raise ValueError("krige: singular kriging system")
    dual = linalg.lu_solve(lu, rhs, check_finite=False)
    k0 = cov(at, xy)
    P0 = basis(at)
    out = k0 @ dual[:n] + P0 @ dual[n:]
    if simulate:
        # kriging error covariance at ``at``: C00 - [k0 P0] M^-1 [k0 P0]^T (valid for generalised covariances too)
        B = np.c_[k0, P0]
        W = linalg.lu_solve(lu, B.T, check_finite=False)
        S = cov(at, at) - B @ W
        S = 0.5 * (S + S.T)
        eps = np.random.default_rng(seed).standard_normal(len(S))
        try:  # Cholesky with a hair of jitter (S is singular where ``at`` repeats); eigh if that fails
            draw = linalg.cholesky(S + JITTER * np.eye(len(S)), lower=True, check_finite=False) @ eps
        except linalg.LinAlgError:
            w, V = np.linalg.eigh(S)
            draw = V @ (np.sqrt(np.clip(w, 0.0, None)) * eps)
        out = out + draw * math.sqrt(sill) / zs  # the covariances are in units of the sill, ``out`` of zs
    return zc + zs * out


def _cells_points(field, cell_mask_flat):
    """Indices of the scan points whose cell is set in the flat (ny*nx) bool mask."""
    return np.flatnonzero(cell_mask_flat[field.point_cell])


def _near_hole(field, hole, width):
    """Flat (ny*nx) bool mask of the known cells within ``width`` cells (Euclidean, centre to centre) of the
    hole's cells, the hole excluded."""
    ny, nx = field.shape
    rows, cols = hole.window
    w = int(math.ceil(width))
    r0, r1 = max(rows.start - w, 0), min(rows.stop + w, ny)
    c0, c1 = max(cols.start - w, 0), min(cols.stop + w, nx)
    sub = np.zeros((r1 - r0, c1 - c0), dtype=bool)
    sub[rows.start - r0:rows.stop - r0, cols.start - c0:cols.stop - c0] = hole.mask
    dist = ndimage.distance_transform_edt(~sub)
    sel = (dist <= width) & np.asarray(field.known[r0:r1, c0:c1]) & ~sub
    flat = np.zeros(ny * nx, dtype=bool)
    rr, cc = np.nonzero(sel)
    flat[(rr + r0) * nx + (cc + c0)] = True
    return flat


def _thin(field, pts, cells, nugget, max_points, seed):
    """At most ``max_points`` data: each cell's points by their mean (nugget / count) if there are more, then a
    fixed-seed subsample. Returns (xy, z, per-datum nugget, how)."""
    if len(pts) <= max_points:
        return pts[:, :2], pts[:, 2], np.full(len(pts), nugget), "points"
    u, inv, cnt = np.unique(cells, return_inverse=True, return_counts=True)
    means = np.stack([np.bincount(inv, weights=pts[:, k]) / cnt for k in range(3)], axis=1)
    noise = nugget / cnt
    how = "cell means"
    if len(means) > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(len(means), max_points, replace=False))
        means, noise, how = means[keep], noise[keep], "subsampled cell means"
    return means[:, :2], means[:, 2], noise, how


def anisotropy_transform(gx, gy, *, max_ratio=MAX_ANISOTROPY):
    """Geometric anisotropy from height gradients: the linear map (det 1) that makes their covariance isotropic.

    A field ``f(A x)`` with ``f`` isotropic has gradients of covariance ``A^T C A``; its structure tensor's
    eigenvectors are the steep and the gentle directions, and the square root of their ratio is the ratio of the
    correlation lengths. The map stretches the steep direction and shrinks the gentle one by that root (capped at
    ``max_ratio``), so that distances in its image are isotropic lags.

    Parameters
    ----------
    gx, gy : ndarray, shape (K,)
        Gradient components at K sites (finite).
    max_ratio : float
        Cap of the correlation-length ratio (>= 1).

    Returns
    -------
    ndarray, shape (2, 2)
        ``A``; map points by ``xy @ A.T``. The identity with fewer than 20 sites.
    """
    g = np.c_[np.asarray(gx, dtype=float), np.asarray(gy, dtype=float)]
    if len(g) < 20:
        return np.eye(2)
    g = g - g.mean(axis=0)
    w, V = np.linalg.eigh(g.T @ g / len(g))
    w = np.maximum(w, 1e-12 * max(float(w.max()), 1e-300))
    ratio = min(math.sqrt(w[1] / w[0]), max_ratio)
    return V @ np.diag([ratio ** -0.5, ratio ** 0.5]) @ V.T


def _anisotropy(field, band_flat):
    """:func:`anisotropy_transform` of the height field's central-difference gradients over the band's cells
    (those whose four neighbours are known)."""
    ny, nx = field.shape
    Z = np.asarray(field.height, dtype=float)
    h = field.cell_size
    gx = np.full((ny, nx), np.nan)
    gy = np.full((ny, nx), np.nan)
    gx[:, 1:-1] = (Z[:, 2:] - Z[:, :-2]) / (2 * h)
    gy[1:-1, :] = (Z[2:, :] - Z[:-2, :]) / (2 * h)
    m = band_flat.reshape(ny, nx) & np.isfinite(gx) & np.isfinite(gy)
    return anisotropy_transform(gx[m], gy[m])


def _positive_or_auto(v, *, name):
    return auto_or(lambda x, *, name: number(x, name=name, min=0))(v, name=name)


class FillKriging(FillStage):
    name = "fill.kriging"
    help = ("Universal kriging of the hole from its ring's raw points, with a variogram (stable, exponential or "
            "power model) fitted to the scan around the hole: for rough terrain.")
    options = (
        Option("model", "stable", "variogram model fitted around the hole: stable (sill (1 - exp(-(h/range)^a)), "
               "a in [0.2, 1.95]), exponential (a = 1) or power (c h^a, no sill)",
               lambda v, *, name: choice(v, MODELS, name=name)),
        Option("drift", "linear", "the kriging's trend: linear (universal kriging, a + bx + cy), constant "
               "(ordinary kriging) or quadratic (for a dome or a bowl: on the semisphere's top 0.0079 against "
               "0.018 linear, but 165 m against 107 on Jacksboro's disc)",
               lambda v, *, name: choice(v, DRIFTS, name=name)),
        Option("annulus", 1.0, "width of the known band around the hole whose points give the variogram, in hole "
               "diameters", lambda v, *, name: number(v, name=name, min=0.1, max=5.0)),
        Option("ring", 3, "known cells within this many cells of the hole whose raw points condition the kriging",
               lambda v, *, name: integer(v, name=name, min=1, max=50)),
        Option("max_points", 2000, "most data points in the kriging system (past it: cell means, then a "
               "fixed-seed subsample); the solve grows as its cube",
               lambda v, *, name: integer(v, name=name, min=MIN_POINTS, max=20000)),
        Option("noise", "auto", "standard deviation of the heights' noise (the nugget's square root), scan units; "
               "auto: estimated from pairs of points closer than 1.5 spacings", _positive_or_auto),
        Option("anisotropy", True, "geometric anisotropy: krige in the frame where the height field's gradients "
               "around the hole are isotropic (correlation lengths' ratio from their structure tensor, at most "
               f"{MAX_ANISOTROPY:g})", boolean),
        Option("simulate", False, "a conditional simulation (rough like the scan, in expectation) instead of the "
               "kriging mean (the least expected squared error); costs a Cholesky factorisation of the hole's "
               "cells (about 1 s at 3000 cells)", boolean),
        Option("seed", 0, "seed of the variogram's subsample and of the simulation",
               lambda v, *, name: integer(v, name=name, min=0)),
    )

    def fill(self, scan, field, hole):
        h = field.cell_size
        diameter = float(np.hypot(hole.bbox[1] - hole.bbox[0], hole.bbox[3] - hole.bbox[2])) + h
        seed = self["seed"]
        # variogram from the annulus's raw points
        band = _near_hole(field, hole, max(self["annulus"] * diameter / h, self["ring"]))
        vidx = _cells_points(field, band)
        vpts = field.frame.to_local(scan.points[vidx])
        if len(vpts) < MIN_POINTS:
            raise self.error(f"{len(vpts)} points around the hole, need {MIN_POINTS}")
        # kriging data: raw points of the known cells within ``ring`` cells
        near = _near_hole(field, hole, self["ring"])
        kidx = _cells_points(field, near)
        kpts = field.frame.to_local(scan.points[kidx])
        if self["noise"] == "auto":  # from all points within NOISE_CELLS cells: dense and local
            spacing = field.spacing if field.spacing > 0 else h / 3
            nidx = _cells_points(field, _near_hole(field, hole, max(self["ring"], NOISE_CELLS)))
            npts = field.frame.to_local(scan.points[nidx])
            nug = noise_variance(npts[:, :2], npts[:, 2], max_lag=1.5 * spacing, seed=seed)
        else:
            nug = float(self["noise"]) ** 2
        A = _anisotropy(field, band) if self["anisotropy"] else None
        if A is not None:  # kriging in the frame where the terrain is isotropic
            vpts[:, :2] = vpts[:, :2] @ A.T
            kpts[:, :2] = kpts[:, :2] @ A.T
        lags, gamma, counts = empirical_variogram(vpts[:, :2], vpts[:, 2], max_lag=diameter, seed=seed)
        if len(lags) < 2:
            raise self.error("too few point pairs around the hole for a variogram")
        vg = fit_variogram(lags, gamma, counts, model=self["model"], nugget=nug, min_range=0.5 * h,
                           max_range=20.0 * diameter)
        xy, z, noise, how = _thin(field, kpts, field.point_cell[kidx], nug, self["max_points"], seed)
        # the window: hole cells predicted, known cells at their centre heights (as fill.biharmonic)
        rows, cols = hole.window
        window = np.array(field.height[rows, cols], dtype=float)
        unknown = ~np.isfinite(window)
        window = FillBiharmonic._centre_heights(scan, field, hole, window)
        iy, ix = np.nonzero(unknown)
        centres = field.cell_centers(iy + rows.start, ix + cols.start)
        if A is not None:
            centres = centres @ A.T
        window[iy, ix] = krige(xy, z, centres, vg, nugget=noise, drift=self["drift"], simulate=self["simulate"],
                               seed=seed)
        surface = GridSurface(hole.window_origin(field), h, window)
        extra = {"variogram": {"model": vg.model, "nugget": vg.nugget, "sill": vg.sill, "range": vg.range,
                               "shape": vg.shape},
                 "anisotropy": None if A is None else np.round(A, 6).tolist(),
                 "data": {"points": int(len(xy)), "as": how, "variogram_points": int(len(vpts))}}
        return self.make_patch(field, hole, surface, extra=extra)
