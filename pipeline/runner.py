"""Run a pipeline on one scan: load -> project -> detect -> fill each hole -> stitch -> export."""

from __future__ import annotations

import time
from dataclasses import dataclass, field as dc_field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from stages.types import HeightField, Hole, Patch, Scan

from .config import DEFAULT_CONFIG, Pipeline, build_pipeline, load_config
from .fill_pool import fill_holes
from .objects import choose_fairing, choose_fairing_operator, find_cloud_sites, find_sites, wants_local_frames

__all__ = ["RepairResult", "InspectResult", "resolve_pipeline", "inspect", "repair", "FOLDED_WARN"]

FOLDED_WARN = 0.05  # fraction of folded cells above which a scan is reported as not 2.5D


@dataclass(frozen=True, eq=False)
class InspectResult:
    scan: Scan
    field: HeightField
    holes: list[Hole]
    warnings: list[str]
    timings: dict
    detection: dict = dc_field(default_factory=dict)  # the parameters detect used (local spacing, threshold)
    sites: list | None = None  # object scans: one Site per hole, each with its own frame (None: one frame)
    frames: dict = dc_field(default_factory=dict)  # which path was taken and why

    def hole_rows(self) -> list[dict]:
        """Per hole: id, cells, area, centroid and bbox in scan coordinates (and its frame, for local frames)."""
        if self.sites is None:
            return [hole_summary(h, self.field, self.scan) for h in self.holes]
        return [site_summary(s, self.scan) for s in self.sites]


@dataclass(frozen=True, eq=False)
class RepairResult:
    """What :func:`repair` returns.

    Attributes
    ----------
    scan : Scan
        The repaired scan: original points, then new ones (``synthetic``), the repaired mesh in ``faces``.
    mesh : tuple (vertices (V, 3), faces (F, 3))
    patches : list of Patch
    holes : list of Hole
    field : HeightField
    report : dict
        As written to ``<stem>.report.json``.
    outputs : list of Path
        Files written (empty without ``outdir``).
    """

    scan: Scan
    mesh: tuple
    patches: list[Patch]
    holes: list[Hole]
    field: HeightField
    report: dict
    outputs: list = dc_field(default_factory=list)


def resolve_pipeline(config=None, *, method=None, settings=None) -> Pipeline:
    """A validated Pipeline from None (the default config), a path, a list of stage tables or a Pipeline."""
    if isinstance(config, Pipeline) and method is None and not settings:
        return config
    if isinstance(config, Pipeline):
        config = config.describe()
    if config is None:
        config = DEFAULT_CONFIG
    if isinstance(config, (str, Path)):
        return build_pipeline(load_config(config), source=str(config), method=method, settings=settings)
    return build_pipeline(list(config), source="<config>", method=method, settings=settings)


def _settings(settings, overrides):
    out = dict(settings or {})
    for key, value in overrides.items():
        stage, sep, opt = key.partition("__")
        if not sep:
            raise TypeError(f"unexpected keyword '{key}' (overrides are STAGE__KEY=value, e.g. project__cell_size)")
        out[f"{stage}.{opt}"] = value  # STAGE is a kind (fill) or a stage type without dots (project)
    return out


def inspect(scan_or_path, pipeline: Pipeline, *, progress: Callable[[str], None] | None = None) -> InspectResult:
    """Load, project and detect."""
    say = progress or (lambda msg: None)
    timings = {}
    t = time.perf_counter()
    scan = scan_or_path if isinstance(scan_or_path, Scan) else pipeline["load"].run(scan_or_path)
    timings["load"] = time.perf_counter() - t
    say(f"projecting {scan.n_points} points")
    t = time.perf_counter()
    field = pipeline["project"].run(scan)
    timings["project"] = time.perf_counter() - t
    local, why = wants_local_frames(pipeline["project"], scan, field, FOLDED_WARN)
    frames = {"mode": "local" if local else "global", "why": why}
    warnings = [f"{scan.label}: {w}" for w in scan.warnings]
    if local:
        t = time.perf_counter()
        if scan.is_mesh:
            sites, borders = find_sites(scan, pipeline["project"], pipeline["detect"])
            detection = {"gaps": "mesh boundary loops", "found": len(sites), "border_loops": borders,
                         "borders": pipeline["detect"]["borders"],
                         "rule": "a welded boundary loop, unless it encloses most of its part's area in its own "
                                 "plane (the open border)" if pipeline["detect"]["borders"] == "auto" else
                                 "every welded boundary loop"}
        else:
            sites, borders = find_cloud_sites(scan, pipeline["project"], pipeline["detect"])
            detection = {"gaps": "cloud boundary points", "found": len(sites), "border_loops": borders,
                         "borders": pipeline["detect"]["borders"], "false_rate": pipeline["detect"]["false_rate"],
                         "rule": "a group of boundary points (a wide angular gap among the neighbours in the "
                                 "tangent plane) around an empty disc deeper than the local sampling explains"}
        timings["detect"] = time.perf_counter() - t
        holes = [s.hole for s in sites if s.hole is not None]
        return InspectResult(scan=scan, field=field, holes=holes, warnings=warnings, timings=timings,
                             detection=detection, sites=sites, frames=frames)
    t = time.perf_counter()
    holes, detection = pipeline["detect"].detect(scan, field)
    timings["detect"] = time.perf_counter() - t
    if field.folded_fraction > FOLDED_WARN:
        warnings.append(f"{scan.label}: not 2.5D over the chosen frame: {100 * field.folded_fraction:.1f}% of "
                        "cells hold several surfaces (a closed or overhanging object); fills may be wrong there")
    return InspectResult(scan=scan, field=field, holes=holes, warnings=warnings, timings=timings,
                         detection=_plain(detection), frames=frames)


def hole_summary(hole: Hole, field: HeightField, scan: Scan) -> dict:
    """Hole id, cells, area and the centroid/bbox in scan coordinates (on the ring's mean height)."""
    ring_z = field.frame.to_local(scan.points[hole.ring_indices])[:, 2] if len(hole.ring_indices) else [0.0]
    z = float(np.mean(ring_z))
    c = field.frame.to_scan(np.array([[hole.centroid[0], hole.centroid[1], z]]))[0]
    x0, x1, y0, y1 = hole.bbox
    corners = field.frame.to_scan(np.array([[x0, y0, z], [x1, y0, z], [x0, y1, z], [x1, y1, z]]))
    return {"id": hole.id, "cells": hole.cells, "area": hole.area, "centroid": c.tolist(),
            "bbox": [corners.min(axis=0).tolist(), corners.max(axis=0).tolist()]}


def site_summary(site, scan: Scan) -> dict:
    """As :func:`hole_summary`, for a hole in a frame of its own, with that frame (normal, origin)."""
    if site.hole is not None:
        entry = hole_summary(site.hole, site.field, site.scan)
    else:
        rim = scan.points[site.rim]
        c = rim.mean(axis=0)
        fan = 0.5 * float(np.linalg.norm(np.cross(rim - c, np.roll(rim, -1, axis=0) - c), axis=1).sum())
        # no cells: the area spanned by the rim (a fan from its centroid)
        entry = {"id": site.id, "cells": 0, "area": fan, "centroid": c.tolist(),
                 "bbox": [rim.min(axis=0).tolist(), rim.max(axis=0).tolist()]}
    entry["rim_vertices"] = int(len(site.rim))
    if site.field is not None:
        entry["frame"] = {"normal": site.field.frame.normal.tolist(), "origin": site.field.frame.origin.tolist(),
                          "cell_size": site.field.cell_size, "neighbourhood_points": int(len(site.indices))}
    return entry


def repair(scan_or_path, config=None, *, method=None, settings=None, outdir=None, stem=None,
           progress: Callable[[str], None] | None = None, **overrides) -> RepairResult:
    """Repair one scan.

    Parameters
    ----------
    scan_or_path : Scan or path
    config : None, path, list of stage tables, or Pipeline
        None: ``configs/default.toml``.
    method : str, optional
        Fill stage to use instead of the config's (e.g. ``"fill.rbf_tension"``).
    settings : dict, optional
        ``{"stage.key": value}`` overrides, as ``--set`` on the command line.
    outdir : path, optional
        Write the outputs there (``export`` stage); without it nothing is written.
    stem : str, optional
        Output file stem; default the input's stem.
    **overrides
        ``STAGE__KEY=value`` (e.g. ``project__cell_size=0.5``, ``detect__ring_width=4``).
    """
    pipe = resolve_pipeline(config, method=method, settings=_settings(settings, overrides))
    say = progress or (lambda msg: None)
    t_all = time.perf_counter()
    found = inspect(scan_or_path, pipe, progress=say)
    scan, field, holes, timings = found.scan, found.field, found.holes, dict(found.timings)
    fill = pipe["fill"]
    if found.sites is not None:
        return _repair_local(found, pipe, say, timings, t_all, outdir, stem)
    to_fill = [h for h in holes if h.skip_reason is None]
    t = time.perf_counter()
    patches = fill_holes(fill, [(scan, hole.own_field(field), hole) for hole in to_fill], workers=fill["workers"],
                         progress=say)
    timings["fill"] = time.perf_counter() - t
    say("stitching")
    t = time.perf_counter()
    stitched = pipe["stitch"].run(scan, field, to_fill, patches)
    timings["stitch"] = time.perf_counter() - t
    by_id = {p.hole_id: p for p in patches}
    hole_reports = []
    for hole in holes:
        entry = hole_summary(hole, hole.own_field(field), scan)
        p = by_id.get(hole.id)
        if p is None:
            entry.update(method=None, status="skipped", reason=hole.skip_reason, params={}, target={}, achieved={},
                         seconds=0.0, points_added=0)
        else:
            entry.update(_patch_entry(p, stitched.per_hole.get(hole.id, {})))
        hole_reports.append(entry)
    report = _report(found, pipe, stitched, timings, hole_reports)
    return _finish(found, pipe, stitched, patches, report, timings, t_all, outdir, stem, say)


def _patch_entry(patch, note) -> dict:
    """A filled hole's report fields: the patch's, with the stitch's note (``note``: its ``per_hole`` entry)."""
    reason, status = patch.reason, patch.status
    if note.get("note") and status != "failed":
        reason = f"{reason}; {note['note']}" if reason else note["note"]
        if not note.get("points_added") and "faces_added" not in note:
            status = "skipped"  # filled, but nothing of it could join the output (e.g. no mesh rim)
    return dict(method=patch.method, status=status, reason=reason, params=_plain(patch.params),
                target=_plain(patch.target), achieved=_plain(patch.achieved), seconds=patch.seconds,
                points_added=note.get("points_added", 0))


def _report(found, pipe, stitched, timings, hole_reports) -> dict:
    """The report written to ``<stem>.report.json``; ``timings`` is filled in to the end."""
    from pipeline import __version__

    scan, field = found.scan, found.field
    return {
        "input": str(scan.source) if scan.source is not None else None,
        "version": __version__,
        "config": pipe.describe(),
        "points_in": scan.n_points,
        "points_added": stitched.points_added,
        "faces": int(len(stitched.mesh[1]) if stitched.mesh is not None else len(stitched.scan.faces)),
        "frame": {"mode": found.frames["mode"], "why": found.frames["why"],
                  "normal": field.frame.normal.tolist(), "origin": field.frame.origin.tolist(),
                  "cell_size": field.cell_size, "grid": list(field.shape), "spacing": field.spacing,
                  "folded_fraction": field.folded_fraction},
        "detection": found.detection,
        "meshing": stitched.meshing,
        "timings": timings,
        "holes": hole_reports,
        "warnings": found.warnings,
    }


def _finish(found, pipe, stitched, patches, report, timings, t_all, outdir, stem, say) -> RepairResult:
    """Export (with ``outdir``) and the result."""
    scan, field, holes = found.scan, found.field, found.holes
    outputs = []
    if outdir is not None:
        say("exporting")
        t = time.perf_counter()
        stem = stem or (scan.source.stem if scan.source is not None else "scan")
        timings["total"] = time.perf_counter() - t_all  # the report is written by export: its time is not in it
        outputs = pipe["export"].run(scan, stitched, field, holes, patches, report, outdir, stem,
                                     sites=found.sites)
        timings["export"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_all
    mesh = stitched.mesh if stitched.mesh is not None else (stitched.scan.points, stitched.scan.faces)
    return RepairResult(scan=stitched.scan, mesh=mesh, patches=patches, holes=holes, field=field, report=report,
                        outputs=outputs)


def _repair_local(found, pipe, say, timings, t_all, outdir, stem) -> RepairResult:
    """:func:`repair` for object scans: each hole filled in its own frame, the patches joined in 3D."""
    scan, fill = found.scan, pipe["fill"]
    todo = [s for s in found.sites if s.hole is not None and s.skip_reason is None]
    t = time.perf_counter()
    patches = fill_holes(fill, [(site.scan, site.field, site.hole) for site in todo], workers=fill["workers"],
                         progress=say)
    timings["fill"] = time.perf_counter() - t
    by_id = {p.hole_id: p for p in patches}
    stitch = pipe["stitch"]
    if scan.is_mesh and stitch["fair"] and stitch["fair_compare"]:
        # per hole, 3D fairing where it re-fills the surface held out next to the hole better than its fill
        from stages.fill.contract import one_blas_thread

        t = time.perf_counter()
        welded = scan.welded[np.asarray(scan.faces, dtype=np.int64)]
        with one_blas_thread():  # it re-runs fills: on one thread, as they ran
            found = replace(found, sites=[
                choose_fairing_operator(s, scan.points, welded) if s.skip_reason is not None
                else choose_fairing(s, by_id.get(s.id), fill, points=scan.points, welded_faces=welded)
                for s in found.sites])
        timings["fill"] += time.perf_counter() - t
    say("stitching")
    t = time.perf_counter()
    stitched = stitch.run_local(scan, found.sites, patches)
    timings["stitch"] = time.perf_counter() - t
    hole_reports = []
    for site in found.sites:
        entry = site_summary(site, scan)
        p = by_id.get(site.id)
        note = stitched.per_hole.get(site.id, {})
        added = note.get("points_added", 0)
        if site.skip_reason is None and note.get("fair"):  # fairing cross-validated better and was joined
            entry.update(method="stitch (3D fairing)", status="filled", reason=f"{site.fair_reason}; {note['note']}",
                         params={"fairing_cv": site.fair_cv}, target={}, achieved={},
                         seconds=0.0 if p is None else p.seconds, points_added=added)
        elif site.skip_reason is not None and note.get("fair"):
            how = ""
            if site.fair_laplace_beltrami:  # choose_fairing_operator: it re-filled a band of the ring better
                cv = site.fair_cv
                how = (f" (by the Laplace-Beltrami operator, which re-fills a band of the ring better: RMS "
                       f"{cv['band_rmse_laplace_beltrami']:.3g} against {cv['band_rmse_means']:.3g})")
            entry.update(method="stitch (3D fairing)", status="fallback",
                         reason=f"{site.skip_reason}; {note['note']}{how}",
                         params={"fairing_cv": site.fair_cv} if site.fair_cv else {}, target={}, achieved={},
                         seconds=0.0, points_added=added)
        elif site.skip_reason is not None:
            reason = f"{site.skip_reason}; {note['note']}" if note.get("note") else site.skip_reason
            entry.update(method=None, status="skipped", reason=reason, params={}, target={}, achieved={},
                         seconds=0.0, points_added=0)
        elif p is None:  # a loop smaller than a cell: closed by its rim alone, or left open with the reason
            closed = "faces_added" in note
            entry.update(method="stitch (rim only)" if closed else None, status="filled" if closed else "skipped",
                         reason=note.get("note"), params={}, target={}, achieved={}, seconds=0.0, points_added=0)
        else:
            entry.update(_patch_entry(p, note))
        hole_reports.append(entry)
    report = _report(found, pipe, stitched, timings, hole_reports)
    return _finish(found, pipe, stitched, patches, report, timings, t_all, outdir, stem, say)


def _plain(d):
    """JSON-ready copy: numpy scalars and arrays to Python."""
    if isinstance(d, dict):
        return {str(k): _plain(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_plain(v) for v in d]
    if isinstance(d, np.ndarray):
        return d.tolist()
    if isinstance(d, np.generic):
        return d.item()
    return d
