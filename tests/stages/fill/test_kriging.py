"""fill.kriging (stages/fill/kriging.py): the kernel's reference values, and on rough random terrain (fractional
Brownian surfaces, fixed seeds) a fill better than biharmonic inpainting and than the ring's plane or mean."""

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from pipeline.registry import STAGES
from pipeline.runner import inspect, resolve_pipeline
from stages.base import StageError
from stages.fill.biharmonic import FillBiharmonic
from stages.fill.contract import rim_plane, ring_points
from stages.fill.kriging import (FillKriging, Variogram, anisotropy_transform, empirical_variogram,
                                 fit_variogram, krige, noise_variance)
from stages.types import Scan
from tests.conftest import jittered_grid


def fbm(n=128, hurst=0.5, seed=0):
    """A periodic fractional Brownian surface on an n x n grid (spectral synthesis: amplitude |k|^-(H+1)), unit
    standard deviation. Its variogram grows as h^(2H): H = 0.5 is as rough as an exponential covariance."""
    rng = np.random.default_rng(seed)
    k = np.fft.fftfreq(n)
    kk = np.hypot(*np.meshgrid(k, k))
    kk[0, 0] = 1.0
    amp = kk ** (-(hurst + 1.0))
    amp[0, 0] = 0.0
    f = np.fft.ifft2(amp * np.exp(2j * np.pi * rng.random((n, n)))).real
    return f / f.std()


def rough_case(seed):
    """An fBm surface (H = 0.5) over [0, 1]² sampled on a 60 x 60 jittered grid with noise 0.01 and a disc hole of
    radius 0.15 at the centre; returns (inspected, hole, cell centres of the hole (local), truth there)."""
    ax = np.linspace(0, 1, 128)
    interp = RegularGridInterpolator((ax, ax), fbm(seed=seed))
    xy = np.clip(jittered_grid(60, 1 / 59, seed=0), 0, 1)
    xy = xy[np.hypot(xy[:, 0] - 0.5, xy[:, 1] - 0.5) > 0.15]
    z = interp(xy[:, ::-1]) + np.random.default_rng(1).normal(0, 0.01, len(xy))
    found = inspect(Scan(points=np.c_[xy, z]), resolve_pipeline(None, settings={"project.frame": "z"}))
    hole = max(found.holes, key=lambda h: h.cells)
    rows, cols = hole.window
    iy, ix = np.nonzero(hole.mask)
    c = found.field.cell_centers(iy + rows.start, ix + cols.start)
    o = found.field.frame.origin
    return found, hole, c, interp((c + o[:2])[:, ::-1]) - o[2]


def ring_plane_and_mean_errors(found, hole, c, want):
    """Errors at ``c`` of the two flat fills a rough-terrain fill must beat: the ring's least-squares plane and its
    mean height."""
    ring = ring_points(found.scan, found.field, hole)
    a, b, cy = rim_plane(ring)
    return a + b * c[:, 0] + cy * c[:, 1] - want, ring[:, 2].mean() - want


SEEDS = range(6)


@pytest.fixture(scope="module")
def rough():
    return [rough_case(s) for s in SEEDS]


def test_registered():
    assert STAGES["fill.kriging"] is FillKriging


# ------------------------------------------------------------------------------------------------ kernel values
def test_universal_kriging_reproduces_its_drift_exactly():
    rng = np.random.default_rng(0)
    xy, at = rng.random((40, 2)), rng.random((15, 2))
    plane = lambda p: 1.5 + 2.0 * p[:, 0] - 3.0 * p[:, 1]  # noqa: E731
    quadric = lambda p: plane(p) + 0.7 * p[:, 0] ** 2 - 0.4 * p[:, 0] * p[:, 1] + 0.2 * p[:, 1] ** 2  # noqa: E731
    for vg in (Variogram("stable", 0.0, 1.0, 0.2, 1.5), Variogram("power", 0.0, 1.0, 1.0, 1.0)):
        out = krige(xy, plane(xy), at, vg, drift="linear")
        assert np.abs(out - plane(at)).max() < 1e-8, vg  # measured 2e-13
        out = krige(xy, quadric(xy), at, vg, drift="quadratic")
        assert np.abs(out - quadric(at)).max() < 1e-8, vg


def test_ordinary_kriging_at_the_centre_of_a_symmetric_ring_is_the_mean():
    """12 points evenly on a circle: by symmetry every weight is 1/12 whatever the variogram."""
    t = 2 * np.pi * np.arange(12) / 12
    xy = np.c_[np.cos(t), np.sin(t)]
    z = np.arange(12.0) ** 2
    for vg in (Variogram("stable", 0.1, 2.0, 0.7, 1.2), Variogram("exponential", 0.0, 1.0, 3.0, 1.0)):
        out = krige(xy, z, np.zeros((1, 2)), vg, drift="constant")
        assert out[0] == pytest.approx(z.mean(), abs=1e-9)  # 42.1666...


def test_fit_recovers_the_model_that_made_the_variogram():
    true = Variogram("stable", 0.05, 2.0, 0.3, 1.2)
    lags = np.linspace(0.02, 1.0, 15)
    got = fit_variogram(lags, true(lags), np.full(15, 100), model="stable", nugget=0.05, min_range=0.01,
                        max_range=10.0)
    assert (got.sill, got.range, got.shape) == pytest.approx((2.0, 0.3, 1.2), rel=1e-6)
    p = Variogram("power", 0.0, 0.7, 1.0, 0.8)
    got = fit_variogram(lags, p(lags), np.full(15, 100), model="power", min_range=0.01, max_range=1.0)
    assert (got.sill, got.shape) == pytest.approx((0.7, 0.8), rel=1e-6)


def test_anisotropy_of_gradients_three_times_steeper_along_x():
    t = 2 * np.pi * np.arange(64) / 64  # unit variance in every direction, no correlation
    A = anisotropy_transform(3.0 * np.cos(t), np.sin(t))
    assert A == pytest.approx(np.diag([np.sqrt(3.0), 1 / np.sqrt(3.0)]), abs=1e-12)  # x stretched, det 1
    A = anisotropy_transform(3.0 * np.cos(t), np.sin(t), max_ratio=2.0)
    assert A == pytest.approx(np.diag([np.sqrt(2.0), 1 / np.sqrt(2.0)]), abs=1e-12)


def test_noise_and_variogram_of_a_noisy_plane():
    xy = jittered_grid(50, 0.02, seed=3)
    z = 0.3 + 0.5 * xy[:, 0] + np.random.default_rng(4).normal(0, 0.05, len(xy))
    assert np.sqrt(noise_variance(xy, z, max_lag=0.03)) == pytest.approx(0.05, rel=0.1)  # measured 0.0497
    lags, gamma, counts = empirical_variogram(xy, z, max_lag=0.5, bins=10)
    assert len(lags) == 10 and np.all(counts >= 30)
    assert gamma == pytest.approx(np.full(10, 0.05 ** 2), rel=0.1)  # the plane detrended: pure nugget


# ------------------------------------------------------------------------------------------------ rough terrain
def _rms(pooled):
    return float(np.sqrt(np.mean(np.concatenate(pooled) ** 2)))


def test_kriging_beats_biharmonic_and_the_ring_plane_on_rough_terrain(rough):
    """Six fBm realisations, one disc hole of 37 cells each, errors pooled over the holes' cell centres: kriging
    gives the conditional mean, the others extrapolate slopes (biharmonic) or ignore the field's correlation."""
    err = {"kriging": [], "biharmonic": [], "plane": [], "flat": []}
    for found, hole, c, want in rough:
        err["kriging"].append(FillKriging().run(found.scan, found.field, hole).surface(c) - want)
        err["biharmonic"].append(FillBiharmonic().run(found.scan, found.field, hole).surface(c) - want)
        plane, flat = ring_plane_and_mean_errors(found, hole, c, want)
        err["plane"].append(plane)
        err["flat"].append(flat)
    rms = {k: _rms(v) for k, v in err.items()}
    # measured: kriging 0.447 (0.446 without anisotropy: the surface is isotropic), biharmonic 0.493, plane 0.550,
    # flat 0.590 (the surface: unit standard deviation); one conditional simulation (simulate = true) 0.564, about
    # sqrt(2) x the mean's, as it should
    assert rms["kriging"] < 0.47, rms
    assert min(rms["biharmonic"], rms["plane"], rms["flat"]) > 0.47, rms


def test_deterministic_and_the_simulation_is_rough(rough):
    found, hole, c, want = rough[0]
    mean1 = FillKriging().run(found.scan, found.field, hole)
    mean2 = FillKriging().run(found.scan, found.field, hole)
    assert mean1.status == "filled" and np.array_equal(mean1.heights, mean2.heights)
    sims = [FillKriging(simulate=True, seed=s).run(found.scan, found.field, hole) for s in (7, 7, 8, 9, 10)]
    assert np.array_equal(sims[0].heights, sims[1].heights)
    assert not np.array_equal(sims[0].heights, sims[2].heights)

    def roughness(z):  # mean squared step between 4-neighbour hole cells
        g = np.full(hole.mask.shape, np.nan)
        g[hole.mask] = z
        steps = np.r_[np.diff(g, axis=0).ravel(), np.diff(g, axis=1).ravel()]
        return float(np.nanmean(steps ** 2))

    truth = roughness(want)
    # measured: truth 0.326; the mean 0.036 (the conditional mean is smooth); simulations (seeds 7-10) 0.17, 0.38,
    # 0.28, 0.19: mean 0.26 (37 cells: one draw's roughness varies; the fitted variogram's shape, 1.5, is a little
    # smoother at the origin than the surface's, 1)
    assert roughness(mean1.heights) < 0.2 * truth
    assert 0.5 * truth < np.mean([roughness(s.heights) for s in sims[1:]]) < 1.5 * truth


def test_patch_meets_the_scan():
    """The patch is the bicubic spline through the window: at the known cells' centres it is their heights."""
    found, hole, c, want = rough_case(0)
    patch = FillKriging().run(found.scan, found.field, hole)
    rows, cols = hole.window
    known = np.isfinite(np.asarray(found.field.height[rows, cols]))
    iy, ix = np.nonzero(known & hole.ring_mask)
    at = found.field.cell_centers(iy + rows.start, ix + cols.start)
    window = FillBiharmonic._centre_heights(found.scan, found.field, hole,
                                            np.array(found.field.height[rows, cols], dtype=float))
    assert np.abs(patch.surface(at) - window[iy, ix]).max() < 1e-9
    assert np.all(np.isfinite(patch.surface.gradient(c)))


def test_past_max_points_cell_means_then_a_subsample():
    found, hole, c, want = rough_case(0)
    full = FillKriging().run(found.scan, found.field, hole)
    means = FillKriging(max_points=150).run(found.scan, found.field, hole)
    few = FillKriging(max_points=40).run(found.scan, found.field, hole)
    assert full.extra["data"] == {"points": 387, "as": "points", "variogram_points": 3034}
    assert means.extra["data"]["as"] == "cell means" and means.extra["data"]["points"] <= 150
    assert few.extra["data"] == {"points": 40, "as": "subsampled cell means", "variogram_points": 3034}
    rms = [float(np.sqrt(np.mean((p.surface(c) - want) ** 2))) for p in (full, means, few)]
    # measured 0.488, 0.460 (85 cell means), 0.456 on this one hole; over the DEMs' 17 held-out holes the raw points
    # do better (geometric mean of the ratios to the best peer 1.07 raw, 1.12 at max_points = 400)
    assert rms[1] < 1.1 * rms[0] and all(p.status == "filled" for p in (full, means, few)), rms


# ------------------------------------------------------------------------------------------------ invalid input
def test_invalid_input():
    with pytest.raises(StageError, match=r"^fill\.kriging: option 'model' must be one of 'stable', 'exponential', "
                       r"'power', got 'gauss'$"):
        FillKriging(model="gauss")
    with pytest.raises(StageError, match=r"^fill\.kriging: option 'annulus' must be >= 0\.1, got 0$"):
        FillKriging(annulus=0)
    with pytest.raises(StageError, match=r"^fill\.kriging: option 'noise' must be >= 0, got -1 \(or \"auto\"\)$"):
        FillKriging(noise=-1)
    vg = Variogram("stable", 0.0, 1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match=r"^krige: xy must have shape \(N, 2\), got \(12, 3\)$"):
        krige(np.zeros((12, 3)), np.zeros(12), np.zeros((1, 2)), vg)
    with pytest.raises(ValueError, match=r"^krige: need at least 10 data points, got 4$"):
        krige(np.eye(4, 2), np.zeros(4), np.zeros((1, 2)), vg)
