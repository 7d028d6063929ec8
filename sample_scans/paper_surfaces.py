"""The seed papers' test surfaces and holes, as ground truth for tests, benchmarks and ``sample_scans/``.

All functions are pure numpy, ``f(x, y) -> z`` on the unit square, broadcasting like ``x + y``.

Sources
-------
* [PS] Fortes, González, Palomares, Pasadas, "Filling holes under non-linear constraints" (Powell-Sabin splines
  with area / curvature constraints), ``/work/shared/seeds/000_66ce658e42591651.txt``: Franke ``h1`` and
  semisphere ``h2``, hole ``H`` = disc of radius 0.225 at (0.5, 0.5) (eq. 17).
* [RBF] "Fitting and filling of 3D datasets with volume constraints using radial basis functions under tension",
  ``/work/shared/seeds/001_ab4b51bf15dfd777.txt``: cosine ``f1`` (hole ``H1`` disc r = 0.3 at (0.5, 0.5)),
  Franke ``f2``, semisphere ``f3``, sinusoid ``f4`` (``H4`` ellipse semi-axes 0.35 x 0.25 at (0.5, 0.5)),
  Nielson ``f5`` (``H5`` disc r = 0.15 at (0.6, 0.6)).

Both papers print Franke's function with x and y swapped in some terms (and [RBF] with a sign typo in the last
exponent, see ``/work/shared/design/rbf-tension.md``); :func:`franke` is the standard definition (Franke 1979),
which equals [PS]'s ``h1`` with x and y exchanged.
"""

from __future__ import annotations

import numpy as np

__all__ = ["franke", "semisphere", "cosine_f1", "sinusoid", "nielson", "FUNCTIONS", "PAPER_HOLES",
           "COSINE_F1_HOLE_VOLUME"]


def franke(x, y):
    """Franke's function (standard form).

    ``0.75 exp(-((9x-2)^2 + (9y-2)^2)/4) + 0.75 exp(-(9x+1)^2/49 - (9y+1)/10)
    + 0.5 exp(-((9x-7)^2 + (9y-3)^2)/4) - 0.2 exp(-(9x-4)^2 - (9y-7)^2)``.

    Parameters
    ----------
    x, y : array_like
        Broadcastable coordinates in the unit square.

    Returns
    -------
    ndarray
        Heights in about [0.0011, 1.2200] on [0, 1]^2.

    Notes
    -----
    [PS] ``h1`` / [RBF] ``f2`` (both printed with x and y swapped).
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    return (0.75 * np.exp(-((9 * x - 2) ** 2 + (9 * y - 2) ** 2) / 4)
            + 0.75 * np.exp(-((9 * x + 1) ** 2) / 49 - (9 * y + 1) / 10)
            + 0.5 * np.exp(-((9 * x - 7) ** 2 + (9 * y - 3) ** 2) / 4)
            - 0.2 * np.exp(-((9 * x - 4) ** 2) - (9 * y - 7) ** 2))


def semisphere(x, y):
    """Upper half of the sphere of radius 1/2 centred at (0.5, 0.5, 0); 0 outside its disc.

    ``sqrt(0.25 - (x-0.5)^2 - (y-0.5)^2)`` where the radicand is >= 0, else 0.

    Parameters
    ----------
    x, y : array_like

    Returns
    -------
    ndarray
        Heights in [0, 0.5]. Continuous, but the slope is infinite at the rim ``r = 0.5``.

    Notes
    -----
    [PS] ``h2`` / [RBF] ``f3`` ([RBF] prints the condition with a ``-`` where ``+`` is meant).
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    return np.sqrt(np.maximum(0.25 - (x - 0.5) ** 2 - (y - 0.5) ** 2, 0.0))


def cosine_f1(x, y):
    """``cos((x-0.5)^2 + (y-0.5)^2) - cos(0.09)``: zero on the circle r = 0.3 about (0.5, 0.5).

    Parameters
    ----------
    x, y : array_like

    Returns
    -------
    ndarray
        Heights in about [-0.118, 0.00405] on the unit square (max at the centre: ``1 - cos 0.09``).

    Notes
    -----
    [RBF] ``f1`` with hole ``H1`` (disc r = 0.3 at (0.5, 0.5)); the exact volume over ``H1`` is
    :data:`COSINE_F1_HOLE_VOLUME` ``= pi (sin 0.09 - 0.09 cos 0.09)``.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    return np.cos((x - 0.5) ** 2 + (y - 0.5) ** 2) - np.cos(0.09)


def sinusoid(x, y):
    """``sin(2 pi^2 (x-0.5)(y-0.5))``, a saddle-like wave.

    Parameters
    ----------
    x, y : array_like

    Returns
    -------
    ndarray
        Heights in [-1, 1] on the unit square; 0 along x = 0.5 and y = 0.5.

    Notes
    -----
    [RBF] ``f4``, hole ``H4`` = ellipse semi-axes 0.35 (x) and 0.25 (y) at (0.5, 0.5); its volume is 0 by symmetry.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    return np.sin(2 * np.pi ** 2 * (x - 0.5) * (y - 0.5))


def nielson(x, y):
    """Nielson's function ``(y/2) cos^4(4 (x^2 + y - 1))``: ridges along parabolas.

    Parameters
    ----------
    x, y : array_like

    Returns
    -------
    ndarray
        Heights in [0, 0.5] on the unit square.

    Notes
    -----
    [RBF] ``f5``, hole ``H5`` = disc r = 0.15 at (0.6, 0.6).
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    return 0.5 * y * np.cos(4 * (x ** 2 + y - 1)) ** 4


FUNCTIONS = {"franke": franke, "semisphere": semisphere, "cosine_f1": cosine_f1, "sinusoid": sinusoid,
             "nielson": nielson}

#: The papers' holes on the unit square: ``(centre_x, centre_y, semi_axis_x, semi_axis_y)`` ellipses.
PAPER_HOLES = {
    "franke": (0.5, 0.5, 0.225, 0.225),  # [PS] eq. 17
    "semisphere": (0.5, 0.5, 0.225, 0.225),  # [PS] eq. 17
    "cosine_f1": (0.5, 0.5, 0.3, 0.3),  # [RBF] H1
    "sinusoid": (0.5, 0.5, 0.35, 0.25),  # [RBF] H4
    "nielson": (0.6, 0.6, 0.15, 0.15),  # [RBF] H5
}

#: Exact integral of :func:`cosine_f1` over the disc r = 0.3 at (0.5, 0.5) ([RBF]: 7.6279e-4).
COSINE_F1_HOLE_VOLUME = float(np.pi * (np.sin(0.09) - 0.09 * np.cos(0.09)))
