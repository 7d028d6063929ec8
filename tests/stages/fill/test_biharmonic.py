"""fill.biharmonic (stages/fill/biharmonic.py): the inpainting solves the discrete biharmonic equation exactly; how
close the fill comes to the surface is decided by the heights it is given at the ring cells."""

import numpy as np
import pytest

from pipeline.runner import inspect, resolve_pipeline
from stages.fill.biharmonic import FillBiharmonic, inpaint_biharmonic_unclipped
from stages.fill.contract import rim_plane, ring_points
from stages.types import Scan
from tests.conftest import jittered_grid


def saddle(x, y):
    return 0.387 * x * y  # harmonic, so biharmonic: the discrete biharmonic stencil is exact on it


@pytest.fixture(scope="module")
def found():
    """The saddle on the jittered grid of tests/test_properties.py (45 x 45 over [0, 1]², ~5 points a cell), one
    disc hole of radius 0.12; frame z, so local coordinates are the scan's less the frame origin."""
    xy = jittered_grid(45, 1.0 / 44, seed=0)
    xy = xy[np.hypot(xy[:, 0] - 0.5, xy[:, 1] - 0.5) > 0.12]
    scan = Scan(points=np.c_[xy, saddle(xy[:, 0], xy[:, 1])])
    return inspect(scan, resolve_pipeline(None, settings={"project.frame": "z"}))


def _truth_at_centres(found, hole):
    rows, cols = hole.window
    iy, ix = np.mgrid[rows, cols]
    c = found.field.cell_centers(iy, ix)
    o = found.field.frame.origin
    return c, saddle(c[..., 0] + o[0], c[..., 1] + o[1]) - o[2]


def test_inpainting_reproduces_the_saddle_from_exact_centre_heights(found):
    (hole,) = found.holes
    _, truth = _truth_at_centres(found, hole)
    unknown = ~np.isfinite(np.asarray(found.field.height[hole.window]))
    out = inpaint_biharmonic_unclipped(np.where(unknown, np.nan, truth), unknown)
    assert np.abs(out - truth)[unknown].max() < 1e-12  # measured 3e-17


@pytest.mark.xfail(strict=True, reason="defect: the heights the stage gives the inpainting at the hole's rim cells "
                   "are off by up to 6.3e-3 (cells holding 1 point, corrected to their centre by a gradient of "
                   "one-sided differences of off-centre cell means; full cells are within 3e-4), and the "
                   "biharmonic carries those slopes into the hole: on this saddle the fill (rms 1.9e-3) loses to "
                   "the ring's least-squares plane (6.6e-4); from exact centre heights it is exact (3e-17)")
def test_fill_of_the_saddle_beats_the_ring_plane(found):
    (hole,) = found.holes
    patch = FillBiharmonic().run(found.scan, found.field, hole)
    c, truth = _truth_at_centres(found, hole)
    at, want = c[hole.mask], truth[hole.mask]
    err = float(np.sqrt(np.mean((patch.surface(at) - want) ** 2)))
    ring = ring_points(found.scan, found.field, hole)
    a, b, cy = rim_plane(ring)
    plane = float(np.sqrt(np.mean((a + b * at[:, 0] + cy * at[:, 1] - want) ** 2)))
    flat = float(np.sqrt(np.mean((ring[:, 2].mean() - want) ** 2)))
    # measured at the hole's cell centres: biharmonic 1.9e-3, ring plane 6.6e-4, flat 1.4e-2, ring quadric 1e-15
    # (the saddle is one); without the rim cells of 1-2 points the inpainting gets 7e-5 (a prototype, not shipped)
    assert err < 2e-4 and plane > 2e-4 and flat > 2e-4, (err, plane, flat)
