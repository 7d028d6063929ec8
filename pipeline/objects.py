"""Object scans: each hole repaired in a frame of its own.

A closed or wrap-around surface is no height field, but the neighbourhood of one hole usually is one over a plane
of its own. :func:`find_sites` (meshes: boundary loops) and :func:`find_cloud_sites` (clouds: groups of boundary
points) turn every hole into a small scan of its own (the rim's neighbourhood, grown along the surface), project it
over its frame and detect the hole there, so the same fill stages, with their volume and area targets, work
unchanged; ``stitch`` joins the patches back in 3D. A mesh hole with no height field (a loop round a thin part, a
steep one) is handed to the stitch's 3D fairing instead.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from stages.fill.fair import faces_near
from stages.project.local_frames import (edge_graph, face_normals, local_frame, mesh_hole_loops, pca_normals,
                                         sheet_graph, surface_neighbourhood)
from stages.project.stage import frame_from_normal
from stages.types import HeightField, Hole, Scan

__all__ = ["Site", "find_sites", "find_cloud_sites", "wants_local_frames", "choose_fairing", "choose_fairing_operator",
           "MIN_RADIUS_EDGES", "CLOUD_FOLDED"]

# a cloud's folded cells: a closed object's two sheets fold most of them (the sample bunny as a cloud: 67 %, a
# sphere: 88 %), a range image's depth steps some (the sample disparity map: 11 %), which one frame serves well
CLOUD_FOLDED = 0.3
MIN_RADIUS_EDGES = 12  # a neighbourhood reaches at least this many edge lengths: the fill's ring (3 cells of
#                        3 spacings) and some data beyond it


@dataclass(frozen=True, eq=False)
class Site:
    """One hole of an object scan, as a height field of its own.

    Attributes
    ----------
    id : int
        1-based hole id in the scan.
    rim : ndarray, shape (M,), int64
        The hole's boundary loop, as welded indices into the scan's points (one index per position), in the
        direction the faces around it run.
    rim_faces : ndarray, shape (M,), int64
        For each rim vertex, the index the original face across the rim uses (a mesh split at UV seams has several
        vertices at one position): the patch's faces use these, so the repaired mesh is closed as it is read.
    indices : ndarray, shape (K,), int64
        The neighbourhood's points in the scan (the points of ``scan`` below, in this order).
    scan : Scan or None
        The neighbourhood as a mesh of its own (its faces re-indexed into ``indices``).
    field : HeightField or None
        ``scan`` projected over the hole's local frame.
    hole : Hole or None
        The hole in ``field``; None when the loop is smaller than a cell of it (the stitch closes such a loop
        with its rim alone) or when the site is skipped.
    skip_reason : str or None
    fair_faces : ndarray, shape (F, 3), int64, or None
        The (welded) faces around the rim, from which the stitch can close the loop by 3D fairing: for a loop that
        is a height field in no frame, and for a mesh hole with a height field (see :func:`choose_fairing`).
    fair_reason, fair_cv, fair_laplace_beltrami : str or None, dict or None, bool
        Set by :func:`choose_fairing` when 3D fairing re-fills the known surface next to the hole better than its
        fill: why, the errors, and which of the two fairings (:func:`stages.fill.fair.fair_loop`) does.
    rim_tilt : float or None
        Mean angle (degrees) of the rim's faces to the frame, for a hole with a height field.
    """

    id: int
    rim: np.ndarray
    rim_faces: np.ndarray
    indices: np.ndarray
    scan: Scan | None
    field: HeightField | None
    hole: Hole | None
    skip_reason: str | None = None
    fair_faces: np.ndarray | None = None
    fair_reason: str | None = None
    fair_cv: dict | None = None
    fair_laplace_beltrami: bool = False
    rim_tilt: float | None = None


def wants_local_frames(project, scan: Scan, field: HeightField, folded_warn: float) -> tuple[bool, str]:
    """Whether ``project.frame`` sends this scan down the per-hole path, and why (for the report)."""
    opt = project["frame"]
    if opt == "local":
        return True, "frame = local"
    if opt != "auto":
        return False, f"frame = {opt}"
    limit = folded_warn if scan.is_mesh else CLOUD_FOLDED
    if field.folded_fraction > limit:
        return True, (f"not 2.5D over one plane ({100 * field.folded_fraction:.1f}% of cells hold several "
                      "surfaces)")
    if not scan.is_mesh:
        return False, "2.5D over one plane" + (
            f" (folded cells {100 * field.folded_fraction:.1f}%: depth steps, as in a range image, not an object; a "
            f"cloud takes a frame per hole above {100 * CLOUD_FOLDED:.0f}%)" if field.folded_fraction > folded_warn
            else "")
    # a closed object thinner than a few cells folds no cell over one plane, yet is no height field: a mesh
    # whose boundary loops are all holes (none its open border) is a closed object
    wf = scan.welded[np.asarray(scan.faces, dtype=np.int64)]
    if not any(loop.border for loop in mesh_hole_loops(scan.points, wf, until_border=True)):
        return True, "a closed surface (no boundary loop is its open border)"
    return False, "2.5D over one plane"


class _RimVertices:
    """For a welded rim vertex, the index the original face across the rim uses: every boundary edge a -> b of the
    welded faces, as it runs in its face, keyed to the original index of its start."""

    def __init__(self, faces, canon):
        n = int(canon.max(initial=0)) + 1
        wf = canon[faces]
        e = np.concatenate([wf[:, [0, 1]], wf[:, [1, 2]], wf[:, [2, 0]]])
        start = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
        undirected = np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])
        _, inv, counts = np.unique(undirected, return_inverse=True, return_counts=True)
        once = counts[inv] == 1
        key = e[once, 0] * n + e[once, 1]
        order = np.argsort(key)
        self.n, self.key, self.start = n, key[order], start[once][order]

    def __call__(self, loop):
        if not len(self.key):
            return loop.copy()
        key = loop * self.n + np.roll(loop, -1)
        pos = np.minimum(np.searchsorted(self.key, key), len(self.key) - 1)
        return np.where(self.key[pos] == key, self.start[pos], loop)  # not found (a degenerate face): welded


def find_sites(scan: Scan, project, detect) -> tuple[list[Site], int]:
    """Every hole of a mesh as a :class:`Site`: welded boundary loops that are not the scan's border, each with
    its neighbourhood (``project.local_radius`` hole diameters along the surface), its frame checked to make the
    neighbourhood a height field, and the hole detected in that height field. Also returns how many loops were
    judged the scan's open border (not holes). A hole that has a height field still goes to 3D fairing when it
    is steep in its frame (``project.max_rim_tilt``)."""
    points = scan.points
    canon = scan.welded
    faces = np.asarray(scan.faces, dtype=np.int64)
    wf = canon[faces]
    wf = wf[(wf[:, 0] != wf[:, 1]) & (wf[:, 1] != wf[:, 2]) & (wf[:, 2] != wf[:, 0])]
    all_loops = mesh_hole_loops(points, wf, borders=detect["borders"])
    loops = [loop for loop in all_loops if not loop.border]
    borders = len(all_loops) - len(loops)
    if not loops:
        return [], borders
    graph = edge_graph(points, wf)
    edge = float(np.median(graph.data))
    rim_original = _RimVertices(faces, canon)
    tree = cKDTree(points)
    # the faces at each vertex (CSR): a neighbourhood's faces without a pass over all the faces per hole
    vertex_faces = np.argsort(wf.ravel(), kind="stable") // 3
    vf_start = np.searchsorted(np.sort(wf.ravel()), np.arange(len(points) + 1))
    sites = []
    for k, loop in enumerate(loops, start=1):
        rim = loop.vertices
        empty = dict(id=k, rim=rim, rim_faces=rim, indices=rim, scan=None, field=None, hole=None)
        if not loop.closed:
            sites.append(Site(**empty, skip_reason="its boundary edges do not close into a loop (faces flipped "
                                                   "or non-manifold at the rim)"))
            continue
        if len(np.unique(rim)) != len(rim):
            sites.append(Site(**empty, skip_reason="the loop passes twice through a vertex (a pinch)"))
            continue
        rim_pts = points[rim]
        diameter = 2.0 * float(np.max(np.linalg.norm(rim_pts - rim_pts.mean(axis=0), axis=1)))
        radius = max(project["local_radius"] * diameter, MIN_RADIUS_EDGES * edge)
        near = np.sort(tree.query_ball_point(rim_pts.mean(axis=0), radius + 0.5 * diameter))
        idx, _ = surface_neighbourhood(graph, rim, radius, candidates=near)
        inside = np.zeros(len(points), dtype=bool)
        inside[idx] = True
        sub = wf[np.unique(np.concatenate([vertex_faces[a:b] for a, b in zip(vf_start[idx], vf_start[idx + 1])]))]
        sub = sub[inside[sub].all(axis=1)]
        around = sub  # the whole neighbourhood's faces (sub is trimmed to its height field below)
        frame, keep, reason = local_frame(points, sub, rim)
        if frame is None:
            sites.append(Site(**dict(empty, indices=idx, rim_faces=rim_original(rim)),
                              skip_reason=reason, fair_faces=faces_near(sub, rim, rings=2)))
            continue
        sub = sub[keep]
        idx = np.unique(sub)
        tilt = _mean_rim_tilt(points, sub, rim, frame.normal)
        if tilt > project["max_rim_tilt"]:
            # heights are poorly conditioned where the surface stands steep in the frame; on the test objects
            # 3D fairing did better on every such hole (README, Object scans)
            sites.append(Site(**dict(empty, indices=idx, rim_faces=rim_original(rim)),
                              skip_reason=f"steep in its own frame (rim faces tilted {tilt:.0f} degrees on average, "
                                          f"above max_rim_tilt = {project['max_rim_tilt']:g})",
                              fair_faces=faces_near(around, rim, rings=2)))
            continue
        lookup = np.full(len(points), -1, dtype=np.int64)
        lookup[idx] = np.arange(len(idx))
        local_scan = Scan(points=points[idx], faces=lookup[sub],
                          colors=None if scan.colors is None else scan.colors[idx],
                          normals=None if scan.normals is None else scan.normals[idx],
                          intensity=None if scan.intensity is None else scan.intensity[idx],
                          source=scan.source, format=scan.format)
        field = replace(project.run(local_scan, frame=frame), sheet=True)  # taken along the surface
        holes, _ = detect.detect(local_scan, field)
        hole = _hole_inside([h for h in holes if h.field is None], field, frame.to_local(rim_pts)[:, :2])
        rim_ids = rim_original(rim)
        if hole is not None and hole.skip_reason is not None and hole.skip_reason.startswith("not 2.5D"):
            # the ring folds at the height field's resolution (a steep, tight part): no height-field fill there
            sites.append(Site(id=k, rim=rim, rim_faces=rim_ids, indices=idx, scan=None, field=None, hole=None,
                              skip_reason=hole.skip_reason,
                              fair_faces=faces_near(around, rim, rings=2)))
            continue
        site = Site(id=k, rim=rim, rim_faces=rim_ids, indices=idx, scan=local_scan, field=field,
                    hole=None if hole is None else replace(hole, id=k),
                    skip_reason=None if hole is None else hole.skip_reason,
                    fair_faces=faces_near(around, rim, rings=2), rim_tilt=tilt)
        sites.append(site)
    return sites, borders


def find_cloud_sites(scan: Scan, project, detect) -> tuple[list[Site], int]:
    """Every hole of a point cloud of an object as a :class:`Site`.

    Holes are groups of boundary points around empty regions larger than the local sampling explains
    (:func:`stages.detect.boundary.cloud_hole_rims`); the open border of a scan is not one. Each hole's
    neighbourhood is grown along a k-NN graph that keeps to the surface (no edge through the air to the far side
    of a thin part), its frame is the rim's mean tangent-plane normal, and the hole is detected again in the
    neighbourhood's height field by the usual ``detect`` stage (its cells: ``project.spacing_factor`` spacings,
    as for any cloud). Also returns how many boundary groups were judged the scan's open border.
    """
    from stages.detect.boundary import cloud_hole_rims

    points = scan.points
    try:
        rims = cloud_hole_rims(points, normals=scan.normals, false_rate=detect["false_rate"],
                               min_spacings=detect["min_spacings"],
                               border="auto" if detect["borders"] == "auto" else "none")
    except ValueError as err:
        raise detect.error(f"{scan.label}: {err}") from None
    holes = [r for r in rims if not r.border]
    if not holes:
        return [], len(rims)
    normals = pca_normals(points)
    graph = sheet_graph(points, normals)
    cos_max = np.cos(np.deg2rad(84.0))
    sites = []
    for k, rim in enumerate(holes, start=1):
        radius = max(project["local_radius"] * 2.0 * rim.radius, MIN_RADIUS_EDGES * rim.spacing)
        idx, _ = surface_neighbourhood(graph, rim.indices, radius)
        idx = idx[np.abs(normals[idx] @ rim.normal) > cos_max]  # the part that can be a height field over it
        base = dict(id=k, rim=rim.indices, rim_faces=rim.indices, indices=idx)
        if len(idx) < 20:
            sites.append(Site(**base, scan=None, field=None, hole=None,
                              skip_reason=f"only {len(idx)} points around the hole face its frame"))
            continue
        frame = frame_from_normal(rim.normal, rim.centre)
        local_scan = Scan(points=points[idx], colors=None if scan.colors is None else scan.colors[idx],
                          normals=None if scan.normals is None else scan.normals[idx],
                          intensity=None if scan.intensity is None else scan.intensity[idx],
                          source=scan.source, format=scan.format)
        field = replace(project.run(local_scan, frame=frame), sheet=True)  # taken along the surface
        found, _ = detect.detect(local_scan, field)
        # the hole whose centroid is nearest the rim's centre, within its radius (in the site's own grid)
        near = [(float(np.hypot(*h.centroid)), h) for h in found if h.field is None]
        near = [dh for dh in near if dh[0] <= rim.radius]
        if not near:
            sites.append(Site(**base, scan=None, field=None, hole=None,
                              skip_reason="its gap is not a hole of its own height field (narrower than a cell)"))
            continue
        hole = min(near, key=lambda dh: dh[0])[1]
        sites.append(Site(**base, scan=local_scan, field=field, hole=replace(hole, id=k),
                          skip_reason=hole.skip_reason))
    return sites, len(rims) - len(holes)


def _mean_rim_tilt(points, faces, rim, normal):
    """Area-weighted mean angle (degrees) between the frame's normal and the faces on the rim."""
    fn = face_normals(points, faces[np.isin(faces, rim).any(axis=1)])
    area = np.linalg.norm(fn, axis=1)
    cos = np.clip(fn @ normal / np.maximum(area, 1e-300), -1.0, 1.0)
    return float(np.degrees(np.sum(area * np.arccos(cos)) / max(area.sum(), 1e-300)))


def _hole_inside(holes, field, rim_xy):
    """The detected hole with the most cells inside the rim polygon, or None (a loop smaller than a cell)."""
    from matplotlib.path import Path as PolyPath

    poly = PolyPath(rim_xy)
    best, best_n = None, 0
    for hole in holes:
        rows, cols = hole.window
        rr, cc = np.nonzero(hole.mask)
        n = int(poly.contains_points(field.cell_centers(rr + rows.start, cc + cols.start)).sum())
        if n > best_n:
            best, best_n = hole, n
    return best


def choose_fairing(site: Site, patch, fill, *, points=None, welded_faces=None) -> Site:
    """``site``, or a copy of it marked for 3D fairing (``fair_reason``, ``fair_cv``), when 3D fairing re-fills the
    known surface next to the hole better than the height-field fill that filled it.

    The problems and the score are fill.auto's (:func:`stages.fill.auto.cross_validation_problems`: copies of the
    hole moved into the known data of the site's own height field where they fit, and the band of its ring; their
    vertices held out; the weighted geometric mean of the errors in height over the frame). Both ways are scored as
    they would be joined to the mesh, piecewise linear at the rim's edge length: fairing closes each problem's loop
    in the neighbourhood's mesh (:func:`stages.fill.fair.fair_loop`, by per-vertex means and by the
    Laplace-Beltrami operator: the better of the two is compared), read as a graph over the frame; fill.auto's
    chosen candidate re-fills each problem, and its surface is triangulated as the stitch triangulates a patch
    (:func:`_shipped_fill_error`). An object's neighbourhood (one hole diameter) rarely holds a copy: the band
    decides. Scoring the fill's smooth surface instead (its cross-validation errors) left out the error of its
    triangles, which on curved surfaces is most of it: on 22 held-out holes of spheres, tori, rounded boxes and
    bunnies the geometric mean of the chosen way's error over the best way's went 1.34 -> 1.19 (benchmarks/README.md,
    "Object scans").

    Only mesh holes filled by fill.auto, without a volume, area or curvature target (fairing has none), not after
    a fallback, and whose rim faces tilt at least :data:`FAIR_MIN_TILT` in the frame. The band is held out next to
    the rim, so it cannot see what fairing does in the middle of a hole whose surroundings are flat near the rim
    and curve farther out: fairing carries the curvature of its two rings of faces in (a hole on a rounded box's
    flat side, rim tilt 0.8 degrees: fairing 0.56x the fill on the band, 5x it in the hole). fill.biharmonic alone
    is not compared: it reads the band's partly emptied cells at their off-centre means, which biases its error
    there (a rounded box's two holes: 3x fairing's on the band, a third of it in the hole), where fill.auto's
    candidates fit robust centre heights.
    """
    from stages.fill.auto import BAND_LABEL, CANDIDATES, cross_validation_problems, score, usable_problem

    if (fill.name != "fill.auto" or site.hole is None or site.skip_reason is not None or site.fair_faces is None
            or site.scan is None or not site.scan.is_mesh or patch is None or patch.surface is None
            or patch.status != "filled" or _has_target(patch.target) or (site.rim_tilt or 0.0) < FAIR_MIN_TILT):
        return site
    key = (patch.params or {}).get("candidate")
    if key not in CANDIDATES:
        return site
    what = f"fill.auto's {key}"
    problems = cross_validation_problems(site.scan, site.field, site.hole, folds=fill["folds"])
    if not problems:
        return site
    loc = site.field.frame.to_local(site.scan.points)
    fill_errors = [None] * len(problems)
    from .registry import STAGES

    name, opts = CANDIDATES[key]
    stage = STAGES[name](**opts)
    fair_errors = {False: [], True: []}  # per fairing operator (Laplace-Beltrami or not): its errors
    for j, (ph, idx, masked, label) in enumerate(problems):
        if not usable_problem(problems[j]):
            for errs in fair_errors.values():
                errs.append(None)
            continue
        loop, kept = _problem_loop(site, idx, loc, ph.centroid)
        if loop is None and label == BAND_LABEL and points is not None:
            return _faired_beyond_the_height_field(site, what, points, welded_faces)
        if loop is None:
            return site
        try:
            fill_errors[j] = _shipped_fill_error(site, idx, loc, loop, stage.fill_surface(site.scan, masked, ph))
        except Exception:  # the fill cannot re-fill this problem: nothing to compare with
            return site
        if fill_errors[j] is None:
            return site
        for lb, errs in fair_errors.items():
            errs.append(_fairing_error(site, idx, loc, loop, kept, laplace_beltrami=lb))
    fill_score = score(fill_errors, problems)
    scores = {lb: score(errs, problems) if all(e is not None for e, p in zip(errs, problems) if usable_problem(p))
              else float("inf") for lb, errs in fair_errors.items()}
    lb = min(scores, key=lambda k: (scores[k], k))
    fair_score = scores[lb]
    if not fair_score < fill_score:
        return site
    how = "the Laplace-Beltrami operator" if lb else "per-vertex means"
    reason = (f"3D fairing ({how}) re-fills the known surface next to the hole better than {what} "
              f"(cross-validation RMSE {fair_score:.3g} against {fill_score:.3g})")
    return replace(site, fair_reason=reason, fair_laplace_beltrami=lb,
                   fair_cv={"fairing": float(fair_score), "fill": float(fill_score), "fill_method": what,
                            "fairing_laplace_beltrami": None if not np.isfinite(scores[True]) else float(scores[True]),
                            "fairing_means": None if not np.isfinite(scores[False]) else float(scores[False])})


def _faired_beyond_the_height_field(site: Site, what, points, welded_faces) -> Site:
    """``site`` marked for 3D fairing because the band of its ring reaches past the part of its neighbourhood that
    is a height field over its frame (the kept faces leave no loop round the hole): at the band's scale the hole is
    no height field, as a steep one is not, and its fill cannot be compared there; the fairing operator is chosen on
    the band in 3D (:func:`choose_fairing_operator`). A torus hole with a 34-degree rim (held-out cut): its fill
    1.8e-3 of the diagonal, Laplace-Beltrami fairing 1.6e-4 (benchmarks/README.md, "Object scans")."""
    errors = _fairing_band_errors(site.rim, points, welded_faces)
    if errors is None:
        return site
    lb = errors[True] < errors[False]
    how = "the Laplace-Beltrami operator" if lb else "per-vertex means"
    reason = (f"3D fairing ({how}): a band of the ring reaches past the surface around the hole that is a height "
              f"field over its frame, so {what} cannot be compared with fairing there (the band in 3D: RMS "
              f"{errors[True]:.3g} by Laplace-Beltrami fairing, {errors[False]:.3g} by means)")
    return replace(site, fair_reason=reason, fair_laplace_beltrami=lb,
                   fair_cv={"fairing": min(errors.values()), "fill": None, "fill_method": what,
                            "fairing_laplace_beltrami": errors[True], "fairing_means": errors[False]})


#: holes whose rim faces tilt less than this (degrees, mean, in the hole's frame) keep their height-field fill. On
#: 36 height-field holes of 12 closed objects (benchmarks/README.md, "Object scans"), the one where the
#: cross-validation chose fairing and fairing was far worse lay flat (0.8 degrees); every other hole it moved
#: tilts 10.5 degrees or more, but one of 8.4 (a 15-cell hole on a flat side: 1.9e-4 -> 4e-9 of the diagonal)
FAIR_MIN_TILT = 10.0


def _has_target(target) -> bool:
    """Whether a patch's fill had a volume, area or curvature target (given or estimated)."""
    return any(v not in (None, [], {}) for k, v in (target or {}).items() if k != "source")


# fairing's error is read where its patch covers at least this share of the held-out vertices in projection
# (a patch that folds over the frame is no graph there: no comparison)
FAIR_COVER = 0.95


def _problem_loop(site: Site, idx, loc, centroid):
    """A problem's loop in the neighbourhood's mesh without its held-out vertices ``idx`` (the smallest loop round
    the problem's hole ``centroid`` in the frame), and those faces; (None, faces) when there is none."""
    from matplotlib.path import Path as PolyPath

    from stages.stitch import boundary_loops

    faces = np.asarray(site.scan.faces, dtype=np.int64)
    kept = faces[~np.isin(faces, idx).any(axis=1)]
    best = None
    for loop in boundary_loops(kept):
        if len(loop) < 3 or len(np.unique(loop)) != len(loop):
            continue
        xy = loc[loop, :2]
        if not PolyPath(xy).contains_point(centroid):
            continue
        area = abs(0.5 * float(np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])))
        if best is None or area < best[0]:
            best = (area, loop)
    return (None if best is None else best[1]), kept


def _shipped_fill_error(site: Site, idx, loc, loop, surface):
    """A fill's error on a problem (held-out vertices ``idx``, its ``loop`` from :func:`_problem_loop`) as the stitch
    would join it, the error fairing's patch is read with: the stitch's sites inside the loop
    (:func:`stages.stitch.rim_sites`), heights from ``surface``, triangulated with the loop's own vertices and edges
    kept, read at the held-out vertices; None where it cannot be."""
    from stages.fill.auto import held_out_error
    from stages.fill.fair import heights_on_triangles
    from stages.stitch import close_loop, loop_edge_length, rim_sites

    rim_xy = loc[loop, :2]
    xy = rim_sites(rim_xy, loop_edge_length(site.scan.points[loop]), seed=0)
    try:
        tri = close_loop(rim_xy, xy)
    except ValueError:
        return None
    z = heights_on_triangles(np.c_[np.r_[rim_xy, xy], np.r_[loc[loop, 2], surface(xy)]], tri, loc[idx, :2])
    ok = np.isfinite(z)
    if ok.mean() < FAIR_COVER:
        return None
    return held_out_error(site.field, idx[ok], z[ok] - loc[idx[ok], 2])[0]


def _fairing_error(site: Site, idx, loc, loop, kept, *, laplace_beltrami):
    """3D fairing's error on a problem of :func:`choose_fairing` (held-out vertices ``idx`` of the site's mesh,
    ``loc`` its vertices in the frame, the problem's ``loop`` and ``kept`` faces from :func:`_problem_loop`), or None
    where it cannot be measured."""
    from stages.fill.auto import held_out_error
    from stages.fill.fair import fair_loop, heights_on_triangles
    from stages.stitch import loop_edge_length

    pts = site.scan.points
    try:
        inner, tri = fair_loop(pts, faces_near(kept, loop, rings=2), loop, edge=loop_edge_length(pts[loop]),
                               laplace_beltrami=laplace_beltrami)
    except (ValueError, RuntimeError):
        return None
    z = heights_on_triangles(site.field.frame.to_local(np.r_[pts[loop], inner]), tri, loc[idx, :2])
    ok = np.isfinite(z)
    if ok.mean() < FAIR_COVER:
        return None
    return held_out_error(site.field, idx[ok], z[ok] - loc[idx[ok], 2])[0]


def choose_fairing_operator(site: Site, points, welded_faces) -> Site:
    """For a mesh hole closed by 3D fairing because it has no height field (``site.skip_reason`` and
    ``site.fair_faces`` set): ``site`` marked to fair with the Laplace-Beltrami operator
    (``fair_laplace_beltrami``, ``fair_cv``) when that re-fills a band of its ring better than per-vertex means.

    The band problem in 3D (no frame needed): the vertices within ``b`` rings of the rim held out (``b`` a quarter
    of the hole's radius in edge lengths, 1 to 6, as fill.auto's band), the grown loop faired by each operator, the
    RMS distance of the held-out vertices to each patch compared. On the object benchmark's 4 such holes it chose
    as the truth would: Laplace-Beltrami for the bunny's folded one (in the hole 6.5e-4 against 1.84e-3 of the
    diagonal), means round the bone's thin parts (4.3e-3 against 1.2e-2 overall).
    """
    if site.skip_reason is None or site.fair_faces is None or len(site.rim) < 3:
        return site
    errors = _fairing_band_errors(site.rim, points, welded_faces)
    if errors is None or not errors[True] < errors[False]:
        return site
    return replace(site, fair_laplace_beltrami=True,
                   fair_cv={"band_rmse_laplace_beltrami": errors[True], "band_rmse_means": errors[False]})


def _fairing_band_errors(rim, points, welded_faces):
    """:func:`choose_fairing_operator`'s band problem in 3D: {laplace_beltrami (bool): RMS distance of the held-out
    band to that fairing's patch}, or None where it cannot be set up or a fairing fails."""
    from stages.fill.auto import band_width
    from stages.fill.fair import distance_to_triangles, fair_loop
    from stages.stitch import boundary_loops, loop_edge_length

    b = band_width(len(rim) / (2 * np.pi))  # fill.auto's rule, the radius in edge lengths
    near = faces_near(welded_faces, rim, rings=b + 3)
    held = np.setdiff1d(np.unique(faces_near(near, rim, rings=b)), rim)
    annulus = near[~np.isin(near, held).any(axis=1)]
    rim_next = np.unique(faces_near(near, rim, rings=b + 1))
    loops = [lp for lp in boundary_loops(annulus)
             if len(lp) >= 3 and len(np.unique(lp)) == len(lp) and np.isin(lp, rim_next).all()]
    if not loops or not len(held):
        return None
    loop = max(loops, key=len)  # the grown hole's loop (the band's outer side)
    edge = loop_edge_length(points[rim])
    errors = {}
    for lb in (False, True):
        try:
            inner, tri = fair_loop(points, faces_near(annulus, loop, rings=2), loop, edge=edge, laplace_beltrami=lb)
        except (ValueError, RuntimeError):
            return None
        d = distance_to_triangles(points[held], np.r_[points[loop], inner], tri)
        errors[lb] = float(np.sqrt(np.mean(d * d)))
    return errors
