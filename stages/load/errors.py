"""The two errors of scan I/O, each one line naming the file and the cause, and the checks writers make
of what they are handed."""

from __future__ import annotations

from pathlib import Path

import numpy as np


_MIN_POINTS = 3  # fewer points are no scan


class ScanReadError(Exception):
    """A scan file could not be read. ``str(e)`` is one line: ``"{path}: {cause}"``."""

    def __init__(self, path, cause):
        self.path = Path(path)
        self.cause = _one_line(cause)
        super().__init__(f"{path}: {self.cause}")


class ScanWriteError(Exception):
    """A file could not be written (nothing is left behind). ``str(e)`` is ``"{path}: {cause}"``."""

    def __init__(self, path, cause):
        self.path = Path(path)
        self.cause = _one_line(cause)
        super().__init__(f"{path}: {self.cause}")


def _one_line(msg) -> str:
    return " ".join(str(msg).split())


def _as_points(path, points):
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ScanWriteError(path, f"points must have shape (N, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise ScanWriteError(path, "points contain NaN or infinite values")
    return p


def _as_attr(path, name, a, n, width):
    if a is None:
        return None
    a = np.asarray(a)
    shape = (n, width) if width else (n,)
    if a.shape != shape:
        raise ScanWriteError(path, f"{name} must have shape {shape}, got {a.shape}")
    return a


def _colors_u(path, colors, scale):
    c = np.asarray(colors, dtype=np.float64)
    if not np.isfinite(c).all() or c.min(initial=0.0) < 0.0 or c.max(initial=0.0) > 1.0:
        raise ScanWriteError(path, "colors must lie in [0, 1]")
    return np.rint(c * scale)
