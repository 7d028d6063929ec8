"""``fill.rbf_tension``: radial basis functions under tension with an optional volume constraint (seed paper 001),
fitted locally to the raw ring points of each hole (kernel beside it: :mod:`.kernel`, :mod:`.fit`)."""

from __future__ import annotations

import numpy as np

from stages.base import Option
from stages.fill.contract import FillStage, hole_region, rim_plane, ring_points, ring_width
from stages.validate import OptionError, auto_or, integer, list_of, none_or, number

from .fit import fill_hole_rbf

__all__ = ["FillRBFTension"]


def _volume(value, *, name):
    if value == "auto":
        return "auto"
    return none_or(lambda v, *, name: number(v, name=name))(value, name=name)


def _smoothing(value, *, name):
    if value == "auto":
        return "auto"
    items = list_of(lambda v, *, name: number(v, name=name, min=0))(value, name=name)
    if len(items) != 3:
        raise OptionError(f"option '{name}' must be \"auto\" or [mu0, mu1, mu2], got {value!r}")
    return items


def _domain(field, hole, ring):
    """Omega: the hole's cells' rectangle grown by its ring's width in cells (and by any ring point beyond it).
    Cell-aligned, it has the same shape for every hole of the same shape and ring width, so fill.auto's copies of
    a hole and the hole itself share their Gram matrices (cached by Omega's shape), where the bounding box of the
    ring points (which the raw points' spread sets) gave each its own."""
    if not len(ring):
        return None  # the kernel says what is missing
    grow = ring_width(hole) * field.cell_size
    x0, x1, y0, y1 = (float(v) for v in hole.bbox)
    return (min(x0 - grow, float(np.min(ring[:, 0]))), max(x1 + grow, float(np.max(ring[:, 0]))),
            min(y0 - grow, float(np.min(ring[:, 1]))), max(y1 + grow, float(np.max(ring[:, 1]))))


class FillRBFTension(FillStage):
    name = "fill.rbf_tension"
    help = "RBF under tension fitted to the ring's raw points; optional volume: none, auto (from the ring) or given."
    options = (
        Option("volume", None, "target volume between the patch and the ring's plane over the hole (scan units^3), "
               "auto (estimated from the ring), or none",
               _volume),
        Option("centers", "auto", "RBF centres: auto (spacing from hole size and data density) or k for a k x k grid",
               auto_or(lambda v, *, name: integer(v, name=name, min=2, max=40))),
        Option("tau", "auto", "tension, normalised by the local domain's size; auto: cross-validated on the ring",
               auto_or(lambda v, *, name: number(v, name=name, min=0, min_exclusive=True))),
        Option("smoothing", "auto", "normalised weights [mu0, mu1, mu2] (volume, |.|1, |.|2); auto: "
               "cross-validated on held-out ring points", _smoothing),
        Option("seed", 0, "seed of the cross-validation folds", lambda v, *, name: integer(v, name=name, min=0)),
    )

    def fill_surface(self, scan, field, hole):
        # without the achieved volume over the hole, a report figure when there is no volume target
        return self._fit(scan, field, hole, measure_volume=False)[0]

    def _fit(self, scan, field, hole, *, measure_volume=True):
        ring = ring_points(scan, field, hole)
        region = hole_region(field, hole)
        plane = rim_plane(ring)
        qp, qw = region.quadrature()
        under_plane = float(qw @ (plane[0] + plane[1] * qp[:, 0] + plane[2] * qp[:, 1]))
        volume = self["volume"]
        # the user's volume is measured from the ring's plane (frame independent); the kernel's from z = 0
        target = None if volume in (None, "auto") else volume + under_plane
        surface, info = fill_hole_rbf(ring[:, :2], ring[:, 2], region, centers=self["centers"], tau=self["tau"],
                                      smoothing=self["smoothing"], volume="auto" if volume == "auto" else target,
                                      seed=self["seed"], measure_volume=measure_volume,
                                      domain=_domain(field, hole, ring))
        return surface, info, under_plane

    def fill(self, scan, field, hole):
        surface, info, under_plane = self._fit(scan, field, hole)
        v_target = info["target"].get("volume")
        params = {**{k: v for k, v in self.values.items()}, **info["params"]}
        skipped = (info.get("cv") or {}).get("skipped")
        if skipped:  # too few ring points to hold any out: the kernel took its default tension and smoothing
            params["cv"] = f"skipped: {skipped}"
        return self.make_patch(field, hole, surface, params=params,
                               target={"volume": None if v_target is None else v_target - under_plane},
                               extra={"cv": info.get("cv")},
                               reason=f"cross-validation skipped ({skipped}): default tension and smoothing"
                               if skipped else None)
