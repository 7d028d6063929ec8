"""Headless before/after preview of a repair, rendered with pyvista (VTK falls back to EGL + Mesa)."""

from __future__ import annotations

import os

import numpy as np

from stages.types import HeightField

__all__ = ["render_preview", "render_hole_map", "render_object_preview"]


def _pyvista():
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")  # no X server here
    import pyvista as pv

    pv.OFF_SCREEN = True
    return pv


def _height_grid(pv, field: HeightField, values):
    ny, nx = values.shape
    h = field.cell_size
    grid = pv.ImageData(dimensions=(nx + 1, ny + 1, 1), spacing=(h, h, 1.0),
                        origin=(field.grid_origin[0], field.grid_origin[1], 0.0))
    grid.cell_data["height"] = values.ravel()  # x fastest, as VTK orders cells
    return grid


def _outline(pv, field: HeightField, hole_masks):
    """Polylines around the hole cells (contour of the 0/1 mask at 0.5)."""
    ny, nx = field.shape
    mask = np.zeros((ny, nx), dtype=float)
    for rows, cols, m in hole_masks:
        mask[rows, cols] = np.maximum(mask[rows, cols], m)
    h = field.cell_size
    pts = pv.ImageData(dimensions=(nx, ny, 1), spacing=(h, h, 1.0),
                       origin=(field.grid_origin[0] + h / 2, field.grid_origin[1] + h / 2, 0.0))
    pts.point_data["m"] = mask.ravel()
    return pts.contour([0.5], scalars="m")


def _markers(holes):
    """(K, 3) points at the centroids of holes cut in a finer grid of their own (below the map's resolution: a
    red dot each), or None."""
    fine = [h.centroid for h in holes if h.field is not None]
    return np.c_[np.asarray(fine, dtype=float), np.full(len(fine), 2e-3)] if fine else None


def _plot(path, panels, field, outline, title, markers=None):
    pv = _pyvista()
    plotter = pv.Plotter(off_screen=True, shape=(1, len(panels)), window_size=(700 * len(panels), 640),
                         border=False)
    finite = np.concatenate([v[np.isfinite(v)] for _, v in panels])
    clim = (float(finite.min()), float(finite.max())) if len(finite) else (0.0, 1.0)
    for k, (label, values) in enumerate(panels):
        plotter.subplot(0, k)
        grid = _height_grid(pv, field, values)
        plotter.add_mesh(grid.threshold(scalars="height", value=clim, all_scalars=False) if np.isnan(values).any()
                         else grid, scalars="height", cmap="viridis", clim=clim, show_scalar_bar=(k == len(panels) - 1),
                         scalar_bar_args={"title": "height"})
        if outline is not None and outline.n_points:
            plotter.add_mesh(outline.translate((0, 0, 1e-3), inplace=False), color="red", line_width=2)
        if markers is not None:
            plotter.add_points(markers, color="red", point_size=6, render_points_as_spheres=True)
        plotter.add_text(f"{label}{' — ' + title if k == 0 and title else ''}", font_size=10)
        plotter.view_xy()
        plotter.enable_parallel_projection()
    plotter.screenshot(str(path))
    plotter.close()


def render_hole_map(path, field: HeightField, holes, *, title=""):
    """PNG of the height field (local frame, viewed from +z) with the holes outlined in red (those smaller than
    a cell, cut in a finer grid of their own, below the map's resolution: a red dot at each)."""
    markers = _markers(holes)
    holes = [h for h in holes if h.field is None]
    outline = _outline(_pyvista(), field, [(h.window[0], h.window[1], h.mask) for h in holes]) if holes else None
    _plot(path, [("height field", np.array(field.height))], field, outline, title, markers)


def render_preview(path, scan_in, field: HeightField, holes, patches, repaired):
    """PNG: the height field before (holes empty) and after (patch heights in the hole cells), holes outlined;
    holes smaller than a cell (cut in a finer grid of their own) are below the map's resolution: a red dot each."""
    after = np.array(field.height)
    markers = _markers(holes)
    holes = [h for h in holes if h.field is None]
    by_id = {h.id: h for h in holes}
    for p in patches:
        if p.surface is None or p.hole_id not in by_id:
            continue
        hole = by_id[p.hole_id]
        rows, cols = hole.window
        sub = after[rows, cols]
        sub[p.mask] = p.heights
    outline = _outline(_pyvista(), field, [(h.window[0], h.window[1], h.mask) for h in holes]) if holes else None
    name = scan_in.source.name if scan_in.source is not None else ""
    _plot(path, [("before", np.array(field.height)), ("after", after)], field, outline, name, markers)


def render_object_preview(path, scan_in, repaired, sites, *, views=3, mesh=None):
    """PNG for an object scan: the repaired mesh shaded in 3D, its patches in orange, seen along the frames of the
    (up to ``views``) largest repaired holes, each hole's rim in red. For a point cloud (``mesh``: the surface
    reconstructed from its points) the new points are drawn in orange on that surface."""
    pv = _pyvista()
    shown = sorted([s for s in sites if s.skip_reason is None or s.fair_faces is not None],
                   key=lambda s: -len(s.rim))[:views] or [None]
    plotter = pv.Plotter(off_screen=True, shape=(1, len(shown)), window_size=(600 * len(shown), 600), border=False)

    def surface(v, f):
        return pv.PolyData(v, np.c_[np.full(len(f), 3), f].ravel())

    if mesh is None:
        n_faces = len(scan_in.faces)
        faces = np.asarray(repaired.faces, dtype=np.int64)
        old = surface(repaired.points, faces[:n_faces])
        new = surface(repaired.points, faces[n_faces:]) if len(faces) > n_faces else None
    else:
        old = surface(*mesh) if len(mesh[1]) else None
        added = repaired.points[scan_in.n_points:]
        new = pv.PolyData(added) if len(added) else None
    diag = float(np.linalg.norm(np.ptp(repaired.points, axis=0)))
    name = scan_in.source.name if scan_in.source is not None else ""
    for k, site in enumerate(shown):
        plotter.subplot(0, k)
        if old is not None:
            plotter.add_mesh(old, color="lightgrey", smooth_shading=True)
        if new is not None:
            if mesh is None:
                plotter.add_mesh(new, color="orange", smooth_shading=True)
            else:
                plotter.add_mesh(new, color="orange", point_size=4, render_points_as_spheres=True)
        if site is None:
            plotter.add_text(f"{name}: no hole repaired", font_size=10)
            continue
        rim = repaired.points[site.rim]
        if mesh is None:
            plotter.add_mesh(pv.lines_from_points(np.r_[rim, rim[:1]]), color="red", line_width=3)
        else:
            plotter.add_mesh(pv.PolyData(rim), color="red", point_size=5, render_points_as_spheres=True)
        centre = rim.mean(axis=0)
        if site.field is not None:
            normal, up = site.field.frame.normal, site.field.frame.rotation[1]
        else:  # closed by fairing: look along the rim's own plane normal, from outside
            q = rim - centre
            normal = np.linalg.svd(q.T @ q)[2][2]
            if normal @ (centre - repaired.points.mean(axis=0)) < 0:
                normal = -normal
            up = np.cross(normal, np.eye(3)[int(np.argmin(np.abs(normal)))])
        plotter.camera.focal_point = centre
        plotter.camera.position = centre + normal * 0.9 * diag
        plotter.camera.up = up
        plotter.reset_camera_clipping_range()
        plotter.add_text(f"{name + ' — ' if k == 0 and name else ''}hole {site.id}", font_size=10)
    plotter.screenshot(str(path))
    plotter.close()
