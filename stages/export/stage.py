"""``export``: write the repaired mesh, the points with their ``synthetic`` flag, the report and a preview.

Every file is written to a temporary name and renamed (:func:`stages.load.atomic_write`), so a killed run leaves no
half-written output; the input is never overwritten.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from stages.base import Option, Stage
from stages.load import atomic_write, write_las, write_mesh, write_points_ply
from stages.validate import boolean, choice, list_of

__all__ = ["Export", "MESH_FORMATS"]

MESH_FORMATS = ("ply", "obj", "stl", "glb")


class Export(Stage):
    name = "export"
    kind = "export"
    help = "Write <stem>.mesh.<fmt>, <stem>.points.ply (+ .las/.laz for LAS input), <stem>.report.json, preview."
    options = (
        Option("formats", ["ply"], "mesh formats: any of ply (binary), obj, stl, glb",
               list_of(lambda v, *, name: choice(v, MESH_FORMATS, name=name), min_len=1)),
        Option("preview", True, "write <stem>.preview.png (before/after, holes outlined)",
               lambda v, *, name: boolean(v, name=name)),
    )

    def outputs(self, outdir, stem, scan_format):
        """Every path this stage will write, for the overwrite check made before any work."""
        outdir = Path(outdir)
        paths = [outdir / f"{stem}.mesh.{fmt}" for fmt in self["formats"]]
        paths.append(outdir / f"{stem}.points.ply")
        if scan_format in ("las", "laz"):
            paths.append(outdir / f"{stem}.points.{scan_format}")
        paths.append(outdir / f"{stem}.report.json")
        if self["preview"]:
            paths.append(outdir / f"{stem}.preview.png")
        return paths

    def run(self, scan_in, stitched, field, holes, patches, report, outdir, stem, *, sites=None) -> list[Path]:
        """Write the outputs; ``sites`` (object scans, one frame per hole) switch the preview to a 3D render."""
        outdir = Path(outdir)
        outdir.mkdir(parents=True, exist_ok=True)
        out = stitched.scan
        protect = [scan_in.source] if scan_in.source is not None else []
        written = []
        for fmt in self["formats"]:
            if stitched.mesh is not None:  # a surface reconstructed from the points: its own vertices
                written.append(write_mesh(outdir / f"{stem}.mesh.{fmt}", *stitched.mesh, protect=protect))
            else:
                written.append(write_mesh(outdir / f"{stem}.mesh.{fmt}", out.points, out.faces, colors=out.colors,
                                          protect=protect))
        written.append(write_points_ply(outdir / f"{stem}.points.ply", out.points, colors=out.colors,
                                        normals=out.normals, intensity=out.intensity, synthetic=out.synthetic,
                                        protect=protect))
        if scan_in.format in ("las", "laz") and scan_in.las is not None:
            written.append(write_las(outdir / f"{stem}.points.{scan_in.format}", scan_in, out.points,
                                     out.synthetic, colors=out.colors, intensity=out.intensity, protect=protect))
        if self["preview"]:
            from .preview import render_object_preview, render_preview

            if sites is None:
                def draw(tmp):
                    render_preview(tmp, scan_in, field, holes, patches, out)
            else:
                def draw(tmp):
                    render_object_preview(tmp, scan_in, out, sites, mesh=stitched.mesh)
            written.append(atomic_write(outdir / f"{stem}.preview.png", draw, protect=protect))
        report = dict(report, outputs=[p.name for p in written] + [f"{stem}.report.json"])
        text = json.dumps(report, indent=2, default=_json_default) + "\n"
        written.append(atomic_write(outdir / f"{stem}.report.json",
                                    lambda tmp: Path(tmp).write_text(text), protect=protect))
        return written


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, os.PathLike):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
