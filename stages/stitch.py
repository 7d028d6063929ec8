"""``stitch``: add the patches' points to the scan and build the repaired mesh.

Every original point is kept bit for bit and in its order; new points follow, flagged ``synthetic = 1``.
"""

from __future__ import annotations

from dataclasses import dataclass, field as dc_field

import numpy as np
from scipy.spatial import cKDTree

from .base import Option, Stage
from .fill.contract import hole_region
from .types import HeightField, Hole, Patch, Scan
from .validate import boolean, integer, number

__all__ = ["Stitch", "Stitched", "boundary_edges", "boundary_loops", "chain_loops", "edge_manifold",
           "triangulate_cloud", "close_loop", "hole_samples", "patch_intersects", "poisson_mesh"]


@dataclass(frozen=True, eq=False)
class Stitched:
    """Result of ``stitch``.

    Attributes
    ----------
    scan : Scan
        Original points then new ones, with ``synthetic`` (N,) and the repaired mesh in ``faces`` (F, 3).
    points_added : int
    per_hole : dict
        hole id -> {"points_added": int, "note": str or None}.
    mesh : tuple or None
        For a point cloud of an object: the surface reconstructed from the repaired points, (vertices (V, 3),
        faces (F, 3)); ``scan.faces`` is then None.
    meshing : str or None
        How ``mesh`` was made.
    """

    scan: Scan
    points_added: int
    per_hole: dict = dc_field(default_factory=dict)
    mesh: tuple | None = None  # (vertices (V, 3), faces (F, 3)) when the mesh is a reconstruction, not on the points
    meshing: str | None = None  # how that mesh was made


def _edge_keys(faces):
    """Directed edges (3F, 2) of triangles and their undirected keys (3F,) as one int64 each."""
    faces = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    lo, hi = np.minimum(e[:, 0], e[:, 1]), np.maximum(e[:, 0], e[:, 1])
    return e, lo * (int(faces.max(initial=0)) + 1) + hi


def boundary_edges(faces):
    """Directed edges (E, 2) used by exactly one triangle, as they run in that triangle."""
    e, key = _edge_keys(faces)
    _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    return e[counts[inv] == 1]


def edge_manifold(faces):
    """True if no undirected edge is shared by more than two triangles."""
    _, key = _edge_keys(faces)
    _, counts = np.unique(key, return_counts=True)
    return bool(counts.max(initial=0) <= 2)


def chain_loops(edges, *, split_pinches=True):
    """Chain directed boundary edges (E, 2) into loops, each a vertex array in the direction the edges run.

    Where a vertex has several outgoing edges (a pinch, a figure 8) the walk goes on along the last one listed;
    with ``split_pinches`` a walk that comes back to a vertex it has passed closes the sub-loop from there and goes
    on, so that no loop holds a vertex twice.

    Returns
    -------
    list of (vertices (M,) int64, closed bool)
        ``closed`` is False for a chain of edges that does not come back to its start (faces flipped or
        non-manifold at the rim).
    """
    outgoing: dict[int, list[int]] = {}
    for a, b in edges.tolist():
        outgoing.setdefault(a, []).append(b)
    loops = []
    while outgoing:
        start = next(iter(outgoing))
        loop = [start]
        cur = start
        closed = False
        while True:
            outs = outgoing.get(cur)
            if not outs:
                break
            b = outs.pop()
            if not outs:
                del outgoing[cur]
            if b == start:
                closed = True
                break
            if split_pinches and b in loop:  # a pinch: close the sub-loop from b's first visit, go on from b
                at = loop.index(b)
                loops.append((np.array(loop[at:], dtype=np.int64), True))
                del loop[at + 1:]
                cur = b
                continue
            loop.append(b)
            cur = b
        loops.append((np.array(loop, dtype=np.int64), closed))
    return loops


def boundary_loops(faces):
    """Loops of boundary edges, each a vertex array in the direction the faces run (:func:`chain_loops`, a pinch
    left in its loop)."""
    return [loop for loop, _ in chain_loops(boundary_edges(faces), split_pinches=False)]


def _triangle_quality(xy, tri, *, chunk=1 << 19):
    """Longest edge, sine of the smallest angle and twice the signed area (counter-clockwise > 0) of each triangle.

    Computed a chunk of triangles at a time: whole-array temporaries (a dozen of F floats) would each be a fresh
    mmap whose pages fault in on first touch, which on this machine cost more than the arithmetic (1.4 s against
    0.3 s for 4 M triangles).
    """
    x, y = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
    n = len(tri)
    longest, sin_min, cross = np.empty(n), np.empty(n), np.empty(n)
    for s in range(0, n, chunk):
        t = tri[s:s + chunk]
        a, b, c = t[:, 0], t[:, 1], t[:, 2]
        e0x, e0y = x[b] - x[a], y[b] - y[a]
        e1x, e1y = x[c] - x[b], y[c] - y[b]
        l0, l1 = e0x * e0x + e0y * e0y, e1x * e1x + e1y * e1y
        l2 = (x[a] - x[c]) ** 2 + (y[a] - y[c]) ** 2
        cr = e0x * e1y - e0y * e1x
        lmin = np.minimum(np.minimum(l0, l1), l2)
        # the smallest angle faces the shortest edge: sin = 2A / (product of the two other edges)
        sin_min[s:s + chunk] = np.abs(cr) * np.sqrt(lmin / np.maximum(l0 * l1 * l2, 1e-300))
        longest[s:s + chunk] = np.sqrt(np.maximum(np.maximum(l0, l1), l2))
        cross[s:s + chunk] = cr
    return longest, sin_min, cross


def triangulate_cloud(xy, *, max_edge, min_angle_deg=10.0, peel_rounds=20):
    """Delaunay triangulation of (N, 2) points without the convex hull's long and sliver triangles.

    Triangles with an edge longer than ``max_edge`` go (the footprint's concavities and unfilled holes stay
    open); then slivers on the border are peeled off, a layer at a time. Shewchuk's Triangle does the Delaunay
    step (about 8x faster than Qhull on a million points) and gives the neighbours the peeling walks.

    Returns
    -------
    ndarray, shape (F, 3), int64, counter-clockwise in ``xy``.
    """
    import triangle

    res = triangle.triangulate({"vertices": np.asarray(xy, dtype=np.float64)}, "Qzn")
    tri = res["triangles"].astype(np.int64)
    neighbors = res["neighbors"]  # -1 across the hull
    longest, sin_smallest, cross = _triangle_quality(xy, tri)
    alive = longest <= max_edge
    # only slivers can be peeled: walk those (few) instead of every triangle each round
    cand = np.flatnonzero(alive & (sin_smallest < np.sin(np.deg2rad(min_angle_deg))))
    padded = np.r_[alive, False]  # index -1 (no neighbour) reads as a removed triangle
    for _ in range(peel_rounds):
        on_border = ~padded[neighbors[cand]].all(axis=1)
        if not on_border.any():
            break
        drop = cand[on_border]
        alive[drop] = padded[drop] = False
        cand = cand[~on_border]
    # Triangle gives counter-clockwise triangles; make sure of it (collinear input can yield zero-area ones)
    tri, cross = tri[alive], cross[alive]
    flip = cross < 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    return tri[cross != 0]


#: a height-field patch's triangle whose longest edge in 3D exceeds this many rim edge lengths gets a vertex at its
#: centroid (its sites come at the rim's edge length over the frame's plane: where the patch stands steep in the
#: frame, they lie farther apart on the surface, and the rim's triangles reach across to them; on the object
#: benchmark's torus one met the rim at 83 degrees)
REFINE_EDGE = 1.8
REFINE_ROUNDS = 3


def _refine_steep(rim_xy, rim_z, xy, z, g, tri, surface, edge):
    """A patch's sites ``xy`` (heights ``z``, gradients ``g``) and faces ``tri`` (:func:`close_loop`: into the rim
    then the sites) with a site added at the centroid (over the frame) of every face longer in 3D than
    :data:`REFINE_EDGE` x ``edge``, re-triangulated, for up to :data:`REFINE_ROUNDS` rounds (a round whose
    triangulation fails is not taken)."""
    for _ in range(REFINE_ROUNDS):
        p = np.r_[np.c_[rim_xy, rim_z], np.c_[xy, z]]
        a, b, c = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
        longest = np.max([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                          np.linalg.norm(a - c, axis=1)], axis=0)
        long = longest > REFINE_EDGE * edge
        if not long.any():
            break
        new_xy = (a[long, :2] + b[long, :2] + c[long, :2]) / 3.0
        new_z = np.asarray(surface(new_xy), dtype=float)
        new_g = np.asarray(surface.gradient(new_xy), dtype=float).reshape(len(new_xy), 2)
        ok = np.isfinite(new_z) & np.isfinite(new_g).all(axis=1)
        if not ok.any():
            break
        more = np.r_[xy, new_xy[ok]]
        try:
            tri = close_loop(rim_xy, more)
        except ValueError:  # the sites so far stand
            break
        xy, z, g = more, np.r_[z, new_z[ok]], np.r_[g, new_g[ok]]
    return xy, z, g, tri


def _jittered_sites(lo, hi, spacing, *, seed):
    """Jittered-grid sites at ``spacing`` over the box ``lo``..``hi`` (2,) (no visible grid: each site moves up
    to 0.35 of the spacing), shape (K, 2)."""
    rng = np.random.default_rng(seed)
    xs = np.arange(lo[0] + spacing / 2, hi[0], spacing)
    ys = np.arange(lo[1] + spacing / 2, hi[1], spacing)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    return pts + rng.uniform(-0.35, 0.35, pts.shape) * spacing


def rim_sites(rim_xy, edge, *, seed):
    """A patch's new sites inside a rim polygon (M, 2): jittered-grid sites at the rim's edge length, those inside
    it and more than 0.4 edges from it, shape (K, 2) (object scans: what :func:`close_loop` joins to the rim)."""
    from matplotlib.path import Path as PolyPath

    xy = _jittered_sites(rim_xy.min(axis=0), rim_xy.max(axis=0), edge, seed=seed)
    keep = PolyPath(rim_xy).contains_points(xy)
    keep[keep] = _segment_distance(xy[keep], rim_xy, np.roll(rim_xy, -1, axis=0)) > 0.4 * edge
    return xy[keep]


def hole_samples(region, spacing, *, seed):
    """Jittered-grid sites at ``spacing`` inside a CellRegion, shape (K, 2)."""
    x0, x1, y0, y1 = region.bounds
    pts = _jittered_sites((x0, y0), (x1, y1), spacing, seed=seed)
    return pts[region.contains(pts)]


class Stitch(Stage):
    name = "stitch"
    kind = "stitch"
    help = "Add patch points at the scan's native density and build the repaired mesh."
    options = (
        Option("max_edge", 2.0, "point clouds: drop triangles with an edge longer than this many cells",
               lambda v, *, name: number(v, name=name, min=0.5, max=100)),
        Option("min_angle", 10.0, "point clouds: peel border triangles with a smaller angle (degrees)",
               lambda v, *, name: number(v, name=name, min=0, max=30)),
        Option("seed", 0, "seed of the jitter of new points", lambda v, *, name: integer(v, name=name, min=0)),
        Option("fair", True, "object scans: close a hole that is a height field in no frame (a loop round a thin "
               "part) by 3D fairing of a disc patch, without the fill's targets",
               lambda v, *, name: boolean(v, name=name)),
        Option("fair_compare", True, "object scans (meshes), with fair: close a hole by 3D fairing instead of its "
               "fill.auto patch when fairing re-fills the surface held out next to it better (fill.auto's problems "
               "and score; not for a fill with a volume, area or curvature target, nor a rim tilted under 10 "
               "degrees)",
               lambda v, *, name: boolean(v, name=name)),
    )

    def run(self, scan: Scan, field: HeightField, holes: list[Hole], patches: list[Patch]) -> Stitched:
        by_id = {h.id: h for h in holes}
        new_local, new_hole, per_hole = [], [], {}
        grads = []
        for patch in patches:
            hole = by_id[patch.hole_id]
            if patch.surface is None or patch.status == "failed":
                per_hole[hole.id] = {"points_added": 0, "note": "not filled"}
                continue
            grid = hole.own_field(field)  # a hole smaller than a cell of the scan's grid has a finer one
            region = hole_region(grid, hole)  # only cells that were empty get points
            ring = field.frame.to_local(scan.points[hole.ring_indices])
            density = len(ring) / max(float(hole.ring_mask.sum()) * grid.cell_size**2, 1e-300)
            spacing = 1.0 / np.sqrt(density)
            # a raster's new points are its missing nodes; a cloud's come at its own density, jittered
            xy = region.cell_centers if grid.gridded else hole_samples(region, spacing, seed=self["seed"] + hole.id)
            if not len(xy):
                xy = region.cell_centers
            z = np.asarray(patch.surface(xy), dtype=float)
            g = np.asarray(patch.surface.gradient(xy), dtype=float)
            note = None
            ok = np.isfinite(z) & np.isfinite(g).all(axis=1)
            if not ok.all():  # the fill checked its heights at cell centres only: never let NaN reach a file
                note = f"{int((~ok).sum())} of {len(z)} new points had non-finite heights; dropped"
                xy, z, g = xy[ok], z[ok], g[ok]
            new_local.append(np.c_[xy, z])
            grads.append(g)
            new_hole.append(np.full(len(xy), hole.id))
            per_hole[hole.id] = {"points_added": int(len(xy)), "note": note}
        n_in = scan.n_points
        if new_local:
            new_local = np.concatenate(new_local)
            grads = np.concatenate(grads)
            new_hole = np.concatenate(new_hole)
        else:
            new_local, grads, new_hole = np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, dtype=int)
        if scan.is_mesh:
            faces, dropped = self._mesh_input_faces(scan, field, holes, new_local, new_hole, per_hole)
            # holes whose rim could not be found keep no points: the mesh stays consistent
            if dropped.any():
                new_local, grads, new_hole = new_local[~dropped], grads[~dropped], new_hole[~dropped]
        else:
            faces = None
        new_scan_pts = field.frame.to_scan(new_local)
        points = np.concatenate([scan.points, new_scan_pts])
        if faces is None:
            local_xy = np.concatenate([field.points_xy(scan.points), new_local[:, :2]])
            faces = triangulate_cloud(local_xy, max_edge=self["max_edge"] * field.cell_size,
                                      min_angle_deg=self["min_angle"])
        colors = intensity = normals = None
        if len(new_local) and (scan.colors is not None or scan.intensity is not None):
            attrs = [a.reshape(len(scan.points), -1) for a in (scan.colors, scan.intensity) if a is not None]
            values = self._ring_attributes(scan, field, holes, new_local, new_hole, np.hstack(attrs))
            if scan.colors is not None:
                colors = np.concatenate([scan.colors, np.clip(values[:, :3], 0.0, 1.0)])
            if scan.intensity is not None:
                intensity = np.concatenate([scan.intensity, values[:, -1]])
        else:
            colors, intensity = scan.colors, scan.intensity
        if scan.normals is not None:
            n_scan = _graph_normals(grads, field.frame)
            # keep the scan's own orientation convention (normals toward the scanner or away)
            if np.median(scan.normals @ field.frame.normal) < 0:
                n_scan = -n_scan
            normals = np.concatenate([scan.normals, n_scan])
        if colors is not None and len(colors) != len(points):
            colors = None
        for hid, info in per_hole.items():
            info["points_added"] = int((new_hole == hid).sum())
        synthetic = np.r_[np.zeros(n_in, dtype=np.uint8), np.ones(len(new_local), dtype=np.uint8)]
        out = Scan(points=points, colors=colors, normals=normals, intensity=intensity, faces=faces,
                   source=scan.source, format=scan.format, synthetic=synthetic, las=scan.las)
        return Stitched(scan=out, points_added=int(len(new_local)), per_hole=per_hole)

    def run_local(self, scan: Scan, sites, patches) -> Stitched:
        """Object scans: join each hole's patch to the mesh in 3D.

        Per site (:class:`pipeline.objects.Site`), new points at the rim's edge length in the hole's cells and
        inside the rim (as projected on the site's frame), heights from the patch; the rim and the new points are
        triangulated with the rim's edges kept, and the patch's faces run against the faces across each rim edge,
        so the loop is closed and the orientation consistent. A loop smaller than a cell is closed by its rim
        alone. Original points and faces are unchanged, bit for bit; new points follow, ``synthetic = 1``.
        """
        if not scan.is_mesh:
            return _stitch_cloud_sites(self, scan, sites, patches)
        return _stitch_sites(self, scan, sites, patches)

    @staticmethod
    def _ring_attributes(scan, field, holes, new_local, new_hole, values):
        """Per-point attributes (N, C) of the ring carried into each hole: cell means of the ring points,
        biharmonic inpainting over the hole's window (smooth, no seam at the rim, clipped to the ring's range),
        read bilinearly at the new points. Returns (K, C) for the new points."""
        from scipy.interpolate import RegularGridInterpolator
        from skimage.restoration import inpaint_biharmonic

        out = np.zeros((len(new_local), values.shape[1]))
        for hole in holes:
            sel = np.flatnonzero(new_hole == hole.id)
            if not len(sel):
                continue
            grid = hole.own_field(field)
            h = grid.cell_size
            ny, nx = hole.mask.shape
            origin = hole.window_origin(grid)
            ring_xy = field.frame.to_local(scan.points[hole.ring_indices])[:, :2]
            ix = np.clip(((ring_xy[:, 0] - origin[0]) / h).astype(np.int64), 0, nx - 1)
            iy = np.clip(((ring_xy[:, 1] - origin[1]) / h).astype(np.int64), 0, ny - 1)
            flat = iy * nx + ix
            n = np.bincount(flat, minlength=ny * nx)
            grid = np.stack([np.bincount(flat, weights=values[hole.ring_indices, c], minlength=ny * nx)
                             for c in range(values.shape[1])], axis=-1) / np.maximum(n, 1)[:, None]
            grid = inpaint_biharmonic(grid.reshape(ny, nx, -1), (n == 0).reshape(ny, nx), channel_axis=-1)
            xs = origin[0] + (np.arange(nx) + 0.5) * h
            ys = origin[1] + (np.arange(ny) + 0.5) * h
            interp = RegularGridInterpolator((ys, xs), grid, bounds_error=False, fill_value=None)
            out[sel] = interp(new_local[sel][:, [1, 0]])
        return out

    def _mesh_input_faces(self, scan, field, holes, new_local, new_hole, per_hole):
        """Original faces, plus a constrained triangulation of each mesh hole: its rim loop (and the loops of
        any islands inside it, left open), with the new points of every height-field hole inside that rim."""
        import triangle  # Shewchuk's Triangle: a constrained Delaunay triangulation that keeps the rim edges
        from matplotlib.path import Path as PolyPath

        local = field.frame.to_local(scan.points)
        loops = [l for l in boundary_loops(scan.faces) if len(l) >= 3]
        polys = [PolyPath(local[l, :2]) for l in loops]
        areas = [abs(0.5 * np.sum(local[l, 0] * np.roll(local[l, 1], -1) - np.roll(local[l, 0], -1) * local[l, 1]))
                 for l in loops]
        kept = np.zeros(len(new_local), dtype=bool)
        groups: dict[int, list[int]] = {}
        for hole in holes:
            if not (new_hole == hole.id).any():
                continue
            rim = self._rim_loop(polys, areas, hole.centroid)
            if rim is None:
                per_hole[hole.id]["note"] = "no mesh boundary loop encloses the hole; left unmeshed"
                continue
            groups.setdefault(rim, []).append(hole.id)
        plans = []
        for rim, hole_ids in groups.items():
            inner = [k for k in range(len(loops))
                     if k != rim and areas[k] < areas[rim] and polys[rim].contains_point(local[loops[k][0], :2])]
            ring_loops = [loops[rim]] + [loops[k] for k in inner]
            loop_ids = np.concatenate(ring_loops)
            loop_xy = local[loop_ids, :2]
            sel = np.flatnonzero(np.isin(new_hole, hole_ids))
            pts = new_local[sel, :2]
            edge = np.median(np.linalg.norm(local[loops[rim], :2] - np.roll(local[loops[rim], :2], 1, axis=0), axis=1))
            ok = polys[rim].contains_points(pts) & (cKDTree(loop_xy).query(pts)[0] > 0.4 * edge)
            for k in inner:
                ok &= ~polys[k].contains_points(pts)
            sel = sel[ok]
            segs, start = [], 0
            for l in ring_loops:
                m = len(l)
                segs.append(np.c_[np.arange(m), (np.arange(m) + 1) % m] + start)
                start += m
            pslg = {"vertices": np.concatenate([loop_xy, new_local[sel, :2]]), "segments": np.concatenate(segs)}
            # a seed inside each island: the centroid of an original face on the island's boundary edge
            seeds = [self._face_beside(scan.faces, local, loops[k]) for k in inner]
            if seeds:
                pslg["holes"] = np.array(seeds)
            try:
                res = triangle.triangulate(pslg, "pQY")
            except Exception as err:  # Triangle rejects self-intersecting rims (a fold in the projection)
                for hid in hole_ids:
                    per_hole[hid]["note"] = f"rim triangulation failed ({err}); left unmeshed"
                continue
            if len(res["vertices"]) != len(pslg["vertices"]) or "triangles" not in res:
                for hid in hole_ids:
                    per_hole[hid]["note"] = "rim triangulation needed extra vertices; left unmeshed"
                continue
            kept[sel] = True
            plans.append((loop_ids, sel, res["triangles"], loops[rim]))
        new_id = scan.n_points + np.cumsum(kept) - 1  # ids of the kept new points, in their order
        faces = [np.asarray(scan.faces, dtype=np.int64)]
        for loop_ids, sel, tri, rim in plans:
            f = np.r_[loop_ids, new_id[sel]].astype(np.int64)[tri]
            # match the rim's orientation: each rim edge a->b of the mesh runs b->a in the patch
            a, b = int(rim[0]), int(rim[1])
            if np.any((f == a) & (np.roll(f, -1, axis=1) == b)):
                f = f[:, [0, 2, 1]]
            faces.append(f)
        return np.concatenate(faces), ~kept

    @staticmethod
    def _face_beside(faces, local, loop):
        """Centroid (2,) of the original face that holds the loop's first edge."""
        a, b = int(loop[0]), int(loop[1])
        hit = np.flatnonzero(np.any((faces == a) & (np.roll(faces, -1, axis=1) == b), axis=1))
        return local[faces[hit[0]], :2].mean(axis=0)

    @staticmethod
    def _rim_loop(polys, areas, centroid):
        """Index of the smallest boundary loop whose polygon encloses the point, or None."""
        best = None
        for k, poly in enumerate(polys):
            if (best is None or areas[k] < areas[best]) and poly.contains_point(centroid):
                best = k
        return best


def _segment_distance(p, a, b, *, chunk=2048):
    """Distance (P,) from points (P, 2) to the nearest of the segments a[i] -> b[i] (M, 2)."""
    out = np.empty(len(p))
    d = b - a
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
    for s in range(0, len(p), chunk):
        q = p[s:s + chunk, None, :] - a[None]
        t = np.clip(np.einsum("pij,ij->pi", q, d) / dd, 0.0, 1.0)
        out[s:s + chunk] = np.sqrt(np.min(np.sum((q - t[..., None] * d) ** 2, axis=2), axis=1))
    return out


def close_loop(rim_xy, inner_xy):
    """Triangles that close a polygon with points inside it: a constrained Delaunay triangulation that keeps the
    rim's edges and adds no vertex.

    Parameters
    ----------
    rim_xy : ndarray, shape (M, 2)
        The loop, a simple polygon.
    inner_xy : ndarray, shape (P, 2)
        Points inside it.

    Returns
    -------
    ndarray, shape (F, 3), int64, into ``rim_xy`` then ``inner_xy``; counter-clockwise in xy.

    Raises
    ------
    ValueError
        When the rim crosses itself or the triangulation needs extra vertices or leaves a rim edge out.
    """
    import triangle

    m = len(rim_xy)
    pslg = {"vertices": np.r_[rim_xy, inner_xy], "segments": np.c_[np.arange(m), (np.arange(m) + 1) % m]}
    try:
        res = triangle.triangulate(pslg, "pQY")
    except Exception as err:  # Triangle rejects rims that cross themselves
        raise ValueError(f"rim triangulation failed ({err})") from None
    if "triangles" not in res or len(res["vertices"]) != len(pslg["vertices"]):
        raise ValueError("rim triangulation needed extra vertices")
    tri = res["triangles"].astype(np.int64)
    rim_edges = {(int(i), (int(i) + 1) % m) for i in range(m)}
    bnd = {tuple(e) for e in boundary_edges(tri).tolist()}
    if bnd != rim_edges and bnd != {(b, a) for a, b in rim_edges}:
        raise ValueError("rim triangulation does not follow the rim")
    return tri


def loop_edge_length(loop):
    """Median edge length of a closed loop of points (M, 3)."""
    return float(np.median(np.linalg.norm(loop - np.roll(loop, 1, axis=0), axis=1)))


def _graph_normals(gradient, frame):
    """Unit normals (K, 3), in scan coordinates, of the graph z(x, y) of a frame with the given gradients (K, 2)."""
    n = np.c_[-gradient, np.ones(len(gradient))]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n @ frame.rotation


def _as_scan_normals(scan, rim, normals, facing):
    """New points' normals (K, 3), which face the way of ``facing`` (3,), turned to the scan's own convention at
    the rim (normals toward the scanner or away)."""
    if scan.normals is not None and np.sum(scan.normals[rim] @ facing) < 0:
        return -normals
    return normals


def _vertex_normals(points, faces):
    """Unit area-weighted vertex normals (N, 3) of a triangle mesh."""
    t = points[faces]
    fn = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    out = np.zeros_like(points)
    for k in range(3):
        np.add.at(out, faces[:, k], fn)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)


def _segments_cross_triangles(p0, p1, a, b, c, eps=1e-9):
    """Per pair k: does the segment p0[k] -> p1[k] pass through the triangle (a[k], b[k], c[k])? (Moller-Trumbore,
    strictly inside both, so touching at an edge or a vertex does not count.)"""
    e1, e2 = b - a, c - a
    d = p1 - p0
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(det) > eps * np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1) * np.linalg.norm(d, axis=1)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p0 - a
    u = inv * np.einsum("ij,ij->i", s, h)
    q = np.cross(s, e1)
    v = inv * np.einsum("ij,ij->i", d, q)
    t = inv * np.einsum("ij,ij->i", e2, q)
    return ok & (u > eps) & (v > eps) & (u + v < 1 - eps) & (t > eps) & (t < 1 - eps)


class _FaceIndex:
    """Faces (F, 3) of a mesh with a tree of their centroids, for :func:`patch_intersects`."""

    def __init__(self, points, faces):
        t = points[faces]
        centre = t.mean(axis=1)
        self.faces, self.tree = faces, cKDTree(centre)
        self.reach = float(np.linalg.norm(t - centre[:, None], axis=2).max(initial=0.0))


def patch_intersects(points, new_faces, old: _FaceIndex):
    """True when a face of the patch crosses one of the old faces that shares no vertex with it.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        The old faces' vertices, then the patch's new ones.
    new_faces : ndarray, shape (F, 3), int64
    old : _FaceIndex
    """
    if not len(new_faces) or not len(old.faces):
        return False
    tn = points[new_faces]
    cn = tn.mean(axis=1)
    reach = float(np.linalg.norm(tn - cn[:, None], axis=2).max()) + old.reach
    pairs = cKDTree(cn).query_ball_tree(old.tree, reach)
    i = np.repeat(np.arange(len(new_faces)), [len(p) for p in pairs])
    j = np.fromiter((k for p in pairs for k in p), dtype=np.int64, count=len(i))
    shared = (new_faces[i][:, :, None] == old.faces[j][:, None, :]).any(axis=(1, 2))
    i, j = i[~shared], j[~shared]
    if not len(i):
        return False
    tn, to = tn[i], points[old.faces[j]]
    for x, y in ((tn, to), (to, tn)):  # an edge of either through the other
        for k in range(3):
            if _segments_cross_triangles(x[:, k], x[:, (k + 1) % 3], y[:, 0], y[:, 1], y[:, 2]).any():
                return True
    return False


def _meets_other_parts(tree, new_points, neighbourhood, edge):
    """True when a new point comes within half an edge of a vertex outside the hole's neighbourhood (a patch
    through another part of the object, such as the far side of a thin part)."""
    if not len(new_points):
        return False
    d, j = tree.query(new_points)
    return bool(np.any((d < 0.5 * edge) & ~np.isin(j, neighbourhood)))


def _clashes(tree, original, points, new_points, tri, site, edge):
    """Why a patch (new points (K, 3), faces ``tri`` into the rim then the new points) may not join the mesh, or
    None: it comes near another part of the object, or one of its faces cuts an original face."""
    if _meets_other_parts(tree, new_points, site.indices, edge):
        return "pass through another part of the surface"
    ids = np.r_[site.rim, len(points) + np.arange(len(new_points))]
    if patch_intersects(np.r_[points, new_points], ids[tri], original):
        return "cut through the surface around it"
    return None


def _stitch_sites(stitch, scan: Scan, sites, patches) -> Stitched:
    """See :meth:`Stitch.run_local`."""
    by_id = {p.hole_id: p for p in patches}
    n_in = scan.n_points
    faces = [np.asarray(scan.faces, dtype=np.int64)]
    new_pts, new_normals, new_values, per_hole = [], [], [], {}
    values = [a.reshape(n_in, -1) for a in (scan.colors, scan.intensity) if a is not None]
    tree = original = None

    def join(site, pts, tri, normals, new_vals):
        """Add a patch that passed its checks: new points ``pts`` (K, 3) after every point so far, faces ``tri``
        indexing the rim's vertices then the new points, their normals and (with attributes) values."""
        ids = np.r_[site.rim_faces, n_in + sum(len(p) for p in new_pts) + np.arange(len(pts))]
        faces.append(ids[tri])
        new_pts.append(pts)
        new_normals.append(normals)
        if values:
            new_values.append(new_vals)

    if sites:
        tree = cKDTree(scan.points)
        # welded, so that the faces across a UV seam count as sharing the rim's vertices
        original = _FaceIndex(scan.points, scan.welded[faces[0]])

    def fair(site):
        """Close the site's loop by 3D fairing; None, or why it was not joined."""
        from .fill.fair import fair_loop

        rim_scan = scan.points[site.rim]
        edge = loop_edge_length(rim_scan)
        try:
            inner, tri = fair_loop(scan.points, site.fair_faces, site.rim, edge=edge,
                                   laplace_beltrami=site.fair_laplace_beltrami)
        except (ValueError, RuntimeError) as err:
            return f"3D fairing failed ({err})"
        why = _clashes(tree, original, scan.points, inner, tri, site, edge)
        if why:
            return f"its 3D fairing would {why}"
        n_fair = _vertex_normals(np.r_[rim_scan, inner], tri)[len(rim_scan):]
        facing = n_fair.mean(axis=0) if len(n_fair) else np.zeros(3)
        near_vals = None
        if values:
            near = site.rim[cKDTree(rim_scan).query(inner)[1]] if len(inner) else np.zeros(0, dtype=np.int64)
            near_vals = np.hstack([v[near] for v in values])
        join(site, inner, tri, _as_scan_normals(scan, site.rim, n_fair, facing), near_vals)
        per_hole[site.id] = {"points_added": int(len(inner)), "faces_added": int(len(tri)),
                             "rim_vertices": int(len(site.rim)), "fair": True,
                             "note": "closed by 3D fairing of a disc patch, without the fill's targets"}
        return None

    for site in sites:
        chosen = site.skip_reason is None and site.fair_reason is not None  # fairing cross-validated better
        fair_failed = None
        if (site.skip_reason is not None or chosen) and site.fair_faces is not None and stitch["fair"]:
            fair_failed = fair(site)
            if fair_failed is None:
                continue
            if not chosen:
                per_hole[site.id] = {"points_added": 0, "note": f"{fair_failed}; left open"}
                continue
        if site.skip_reason is not None or site.field is None:
            continue
        patch = by_id.get(site.id)
        if site.hole is not None and (patch is None or patch.surface is None or patch.status == "failed"):
            per_hole[site.id] = {"points_added": 0, "note": "not filled"}
            continue
        frame = site.field.frame
        rim_scan = scan.points[site.rim]
        rim_xy = frame.to_local(rim_scan)[:, :2]
        edge = loop_edge_length(rim_scan)
        xy = np.zeros((0, 2))
        z = np.zeros(0)
        g = np.zeros((0, 2))
        note = None
        if site.hole is not None:
            # the whole inside of the rim, not only the empty cells: triangles from the rim to the first new
            # points then span one edge, not up to a cell and a half, and follow the patch
            xy = rim_sites(rim_xy, edge, seed=stitch["seed"] + site.id)
            z = np.asarray(patch.surface(xy), dtype=float)
            g = np.asarray(patch.surface.gradient(xy), dtype=float).reshape(len(xy), 2)
            ok = np.isfinite(z) & np.isfinite(g).all(axis=1)
            if not ok.all():
                note = f"{int((~ok).sum())} of {len(z)} new points had non-finite heights; dropped"
                xy, z, g = xy[ok], z[ok], g[ok]
        else:
            note = "smaller than a cell of its height field: closed by triangulating its rim"
        try:
            tri = close_loop(rim_xy, xy)
            if site.hole is not None:
                xy, z, g, tri = _refine_steep(rim_xy, frame.to_local(rim_scan)[:, 2], xy, z, g, tri, patch.surface,
                                              edge)
        except ValueError as err:
            per_hole[site.id] = {"points_added": 0, "note": f"{err}; left open"}
            continue
        m = len(site.rim)
        # the mesh's faces run along the rim rim[i] -> rim[i+1]; the patch across it must run the other way
        if np.any((tri == 0) & (np.roll(tri, -1, axis=1) == 1)):
            tri = tri[:, [0, 2, 1]]
        local = np.c_[xy, z]
        patch_pts = frame.to_scan(local)
        why = _clashes(tree, original, scan.points, patch_pts, tri, site, edge)
        if why:
            per_hole[site.id] = {"points_added": 0, "note": f"the patch would {why}; left open"}
            continue
        patch_vals = None
        if values and len(xy):
            sub_values = np.hstack([v[site.indices] for v in values])
            patch_vals = Stitch._ring_attributes(site.scan, site.field, [site.hole], local,
                                                 np.full(len(xy), site.hole.id), sub_values)
        elif values:
            patch_vals = np.zeros((0, sum(v.shape[1] for v in values)))
        join(site, patch_pts, tri, _as_scan_normals(scan, site.rim, _graph_normals(g, frame), frame.normal),
             patch_vals)
        if fair_failed:  # fairing cross-validated better but could not join: the height-field patch
            note = "; ".join(n for n in (f"{fair_failed}: the height-field patch instead", note) if n)
        per_hole[site.id] = {"points_added": int(len(xy)), "note": note, "faces_added": int(len(tri)),
                             "rim_vertices": int(m)}
    added = np.concatenate(new_pts) if new_pts else np.zeros((0, 3))
    points = np.concatenate([scan.points, added])
    normals = colors = intensity = None
    if scan.normals is not None:
        n_new = np.concatenate(new_normals) if new_normals else np.zeros((0, 3))
        normals = np.concatenate([scan.normals, n_new])
    if values:
        v_new = np.concatenate(new_values) if new_values else np.zeros((0, sum(v.shape[1] for v in values)))
        if scan.colors is not None:
            colors = np.concatenate([scan.colors, np.clip(v_new[:, :3], 0.0, 1.0)])
        if scan.intensity is not None:
            intensity = np.concatenate([scan.intensity, v_new[:, -1]])
    synthetic = np.r_[np.zeros(n_in, dtype=np.uint8), np.ones(len(added), dtype=np.uint8)]
    out = Scan(points=points, colors=colors, normals=normals, intensity=intensity, faces=np.concatenate(faces),
               source=scan.source, format=scan.format, synthetic=synthetic, las=scan.las)
    return Stitched(scan=out, points_added=int(len(added)), per_hole=per_hole)


def _stitch_cloud_sites(stitch, scan: Scan, sites, patches) -> Stitched:
    """Object scans given as point clouds: each hole's new points at the ring's spacing in its own frame, and a
    screened Poisson surface of all the points as the mesh (:func:`poisson_mesh`)."""
    by_id = {p.hole_id: p for p in patches}
    n_in = scan.n_points
    values = [a.reshape(n_in, -1) for a in (scan.colors, scan.intensity) if a is not None]
    new_pts, new_normals, new_values, per_hole = [], [], [], {}
    for site in sites:
        patch = by_id.get(site.id)
        if site.hole is None or site.skip_reason is not None or patch is None or patch.surface is None \
                or patch.status == "failed":
            if site.hole is not None:
                per_hole[site.id] = {"points_added": 0, "note": "not filled"}
            continue
        field, hole = site.field, site.hole
        ring = field.frame.to_local(site.scan.points[hole.ring_indices])
        density = len(ring) / max(float(hole.ring_mask.sum()) * field.cell_size**2, 1e-300)
        xy = hole_samples(hole_region(field, hole), 1.0 / np.sqrt(density), seed=stitch["seed"] + site.id)
        z = np.asarray(patch.surface(xy), dtype=float)
        g = np.asarray(patch.surface.gradient(xy), dtype=float).reshape(len(xy), 2)
        ok = np.isfinite(z) & np.isfinite(g).all(axis=1)
        note = None if ok.all() else f"{int((~ok).sum())} of {len(z)} new points had non-finite heights; dropped"
        xy, z, g = xy[ok], z[ok], g[ok]
        local = np.c_[xy, z]
        new_pts.append(field.frame.to_scan(local))
        new_normals.append(_as_scan_normals(scan, site.rim, _graph_normals(g, field.frame), field.frame.normal))
        if values:
            sub_values = np.hstack([v[site.indices] for v in values])
            new_values.append(Stitch._ring_attributes(site.scan, field, [hole], local, np.full(len(xy), hole.id),
                                                      sub_values) if len(xy) else np.zeros((0, sub_values.shape[1])))
        per_hole[site.id] = {"points_added": int(len(xy)), "note": note}
    added = np.concatenate(new_pts) if new_pts else np.zeros((0, 3))
    points = np.concatenate([scan.points, added])
    normals = colors = intensity = None
    if scan.normals is not None:
        normals = np.concatenate([scan.normals] + new_normals)
    if values:
        width = sum(v.shape[1] for v in values)
        v_new = np.concatenate(new_values) if new_values else np.zeros((0, width))
        if scan.colors is not None:
            colors = np.concatenate([scan.colors, np.clip(v_new[:, :3], 0.0, 1.0)])
        if scan.intensity is not None:
            intensity = np.concatenate([scan.intensity, v_new[:, -1]])
    synthetic = np.r_[np.zeros(n_in, dtype=np.uint8), np.ones(len(added), dtype=np.uint8)]
    out = Scan(points=points, colors=colors, normals=normals, intensity=intensity, faces=None, source=scan.source,
               format=scan.format, synthetic=synthetic, las=scan.las)
    mesh, how = poisson_mesh(points, normals)
    return Stitched(scan=out, points_added=int(len(added)), per_hole=per_hole, mesh=mesh, meshing=how)


def poisson_mesh(points, normals=None, *, depth=7):
    """Screened Poisson surface (pymeshlab) of a point cloud of a whole object, trimmed of the faces far from
    every point (Poisson closes over thin data with a surface the points do not support).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    normals : ndarray, shape (N, 3), optional
        Oriented normals; without them MeshLab estimates and orients them (``compute_normal_for_point_clouds``).

    Returns
    -------
    (vertices (V, 3), faces (F, 3)), and a line saying how it was made.
    """
    import pymeshlab

    ms = pymeshlab.MeshSet()
    if normals is not None:
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=points, v_normals_matrix=normals))
        how = f"screened Poisson (pymeshlab, depth {depth}) from the scan's normals"
    else:
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=points))
        ms.compute_normal_for_point_clouds(k=12, smoothiter=2)
        how = f"screened Poisson (pymeshlab, depth {depth}) from normals estimated by MeshLab (12 neighbours)"
    # one thread: the same surface on every run (and OpenMP's spinning threads ran 6x slower on a loaded machine)
    ms.generate_surface_reconstruction_screened_poisson(depth=depth, preclean=False, threads=1)
    m = ms.current_mesh()
    v, f = m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)
    # trim: faces whose centroid is farther from the points than 4 spacings
    tree = cKDTree(points)
    spacing = float(np.median(tree.query(points[:: max(1, len(points) // 20000)], k=2)[0][:, 1]))
    d, _ = tree.query(v[f].mean(axis=1))
    keep = d <= 4 * spacing
    used = np.unique(f[keep])
    lookup = np.full(len(v), -1, dtype=np.int64)
    lookup[used] = np.arange(len(used))
    v, f = v[used], lookup[f[keep]]
    # normals estimated without a viewpoint may all point inward: then the surface comes out inside-out
    t = v[f]
    if np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() < 0:
        f = f[:, [0, 2, 1]]
    return (v, f), f"{how}, trimmed to 4 spacings of the points"
