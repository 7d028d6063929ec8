"""Shared fixtures: synthetic scanner-like height-field scans with known holes and known surfaces."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

from stages.types import Scan  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
SAMPLES = REPO / "sample_scans"


def jittered_grid(n, spacing, *, seed=0, jitter=0.3):
    """(n*n, 2) sites of a jittered grid: the irregular but even pattern of a scanner."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.arange(n), np.arange(n)), -1).reshape(-1, 2) * spacing
    return g + rng.uniform(-jitter, jitter, g.shape) * spacing


def make_scan(surface, holes, *, n=160, spacing=0.01, noise=0.0, seed=0, rotation=None, offset=(0, 0, 0)):
    """A scan of ``z = surface(x, y)`` on a jittered grid, with disc holes ``[(cx, cy, r), ...]`` cut out.

    Returns (Scan, truth) where truth is the surface function in the scan's xy (before rotation/offset)."""
    xy = jittered_grid(n, spacing, seed=seed)
    keep = np.ones(len(xy), dtype=bool)
    for cx, cy, r in holes:
        keep &= np.hypot(xy[:, 0] - cx, xy[:, 1] - cy) > r
    xy = xy[keep]
    z = surface(xy[:, 0], xy[:, 1]) + np.random.default_rng(seed + 1).normal(0, noise, len(xy))
    pts = np.c_[xy, z]
    if rotation is not None:
        pts = pts @ np.asarray(rotation).T
    pts = pts + np.asarray(offset, dtype=float)
    return Scan(points=pts)


def dome(x, y):
    return 0.5 * np.exp(-((x - 0.8) ** 2 + (y - 0.8) ** 2) / 0.25)


def sha256(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.fixture
def dome_scan():
    """A dome scan with three disc holes (one over the peak)."""
    return make_scan(dome, [(0.8, 0.8, 0.2), (0.35, 0.4, 0.1), (1.2, 0.35, 0.08)])


@pytest.fixture
def dome_ply(tmp_path, dome_scan):
    from stages.load import write_points_ply

    return write_points_ply(tmp_path / "dome.ply", dome_scan.points)
