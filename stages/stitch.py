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
from .validate import integer, number

__all__ = ["Stitch", "Stitched", "boundary_edges", "boundary_loops", "edge_manifold", "triangulate_cloud",
           "hole_samples"]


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
    """

    scan: Scan
    points_added: int
    per_hole: dict = dc_field(default_factory=dict)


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


def boundary_loops(faces):
    """Closed loops of boundary edges, each a vertex array in the direction the faces run. Where a vertex has
    several outgoing boundary edges (a pinch), loops are split there."""
    edges = boundary_edges(faces)
    nxt = {}
    for a, b in edges:
        nxt.setdefault(int(a), []).append(int(b))
    loops = []
    while nxt:
        start = next(iter(nxt))
        loop = [start]
        cur = start
        while True:
            outs = nxt.get(cur)
            if not outs:
                break
            b = outs.pop()
            if not outs:
                del nxt[cur]
            if b == start:
                break
            loop.append(b)
            cur = b
        loops.append(np.array(loop))
    return loops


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


def hole_samples(region, spacing, *, seed):
    """Jittered-grid sites at ``spacing`` inside a CellRegion (no visible grid: each site moves up to 0.35 of
    the spacing), shape (K, 2)."""
    x0, x1, y0, y1 = region.bounds
    rng = np.random.default_rng(seed)
    xs = np.arange(x0 + spacing / 2, x1, spacing)
    ys = np.arange(y0 + spacing / 2, y1, spacing)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    pts = pts + rng.uniform(-0.35, 0.35, pts.shape) * spacing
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
            region = hole_region(field, hole)  # only cells that were empty get points
            ring = field.frame.to_local(scan.points[hole.ring_indices])
            density = len(ring) / max(float(hole.ring_mask.sum()) * field.cell_size**2, 1e-300)
            spacing = 1.0 / np.sqrt(density)
            xy = hole_samples(region, spacing, seed=self["seed"] + hole.id)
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
            local_xy = np.concatenate([field.frame.to_local(scan.points)[:, :2], new_local[:, :2]])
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
            n_local = np.c_[-grads, np.ones(len(grads))]
            n_local /= np.linalg.norm(n_local, axis=1, keepdims=True)
            n_scan = n_local @ field.frame.rotation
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

    @staticmethod
    def _ring_attributes(scan, field, holes, new_local, new_hole, values):
        """Per-point attributes (N, C) of the ring carried into each hole: cell means of the ring points,
        biharmonic inpainting over the hole's window (smooth, no seam at the rim, clipped to the ring's range),
        read bilinearly at the new points. Returns (K, C) for the new points."""
        from scipy.interpolate import RegularGridInterpolator
        from skimage.restoration import inpaint_biharmonic

        out = np.zeros((len(new_local), values.shape[1]))
        h = field.cell_size
        for hole in holes:
            sel = np.flatnonzero(new_hole == hole.id)
            if not len(sel):
                continue
            ny, nx = hole.mask.shape
            origin = hole.window_origin(field)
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
