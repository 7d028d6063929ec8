"""Per-hole local frames for object scans: a closed or wrap-around surface is no height field, but the
neighbourhood of one hole usually is one over a plane of its own.

Pure functions on arrays (no files, no config):

- :func:`weld` gives coincident vertices one index, so that a mesh split at UV seams keeps its topology;
- :func:`mesh_hole_loops` finds the mesh's boundary loops and tells the open border of a range scan from holes;
- :func:`surface_neighbourhood` grows a hole's neighbourhood along the surface (mesh edges or a k-NN graph),
  never across the air to the far side of a thin part;
- :func:`local_frame` fits the neighbourhood's frame and checks that it is a height field over it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from stages.stitch import _segment_distance, boundary_edges, chain_loops

from .stage import frame_from_normal

__all__ = ["MeshLoop", "weld", "mesh_hole_loops", "surface_neighbourhood", "local_frame", "edge_graph",
           "pca_normals", "sheet_graph", "face_normals", "simple_polygon"]


def weld(points):
    """One index for every group of vertices at exactly the same position.

    Parameters
    ----------
    points : ndarray, shape (N, 3)

    Returns
    -------
    ndarray, shape (N,), int64
        ``canon[i]`` is the lowest index of a vertex at ``points[i]``'s position (``canon[i] == i`` for a vertex
        that stands alone), so ``canon[faces]`` gives the topology a UV-seamed mesh has as a surface.
    """
    p = np.ascontiguousarray(np.asarray(points, dtype=np.float64))
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"weld: points must have shape (N, 3), got {p.shape}")
    order = np.lexsort((p[:, 2], p[:, 1], p[:, 0]))
    q = p[order]
    new_group = np.r_[True, np.any(q[1:] != q[:-1], axis=1)]
    group = np.cumsum(new_group) - 1
    first = np.full(int(group[-1]) + 1 if len(group) else 0, np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(first, group, order)
    canon = np.empty(len(p), dtype=np.int64)
    canon[order] = first[group]
    return canon


def face_normals(points, faces):
    """Area-weighted normals (F, 3) of triangles: the cross product of two edges (length = twice the area)."""
    t = points[faces]
    return np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])


@dataclass(frozen=True)
class MeshLoop:
    """One boundary loop of a mesh.

    Attributes
    ----------
    vertices : ndarray, shape (M,), int64
        Welded vertex ids in the direction the faces run along their boundary edges.
    border : bool
        True for the open border of the surface (not a hole): see :func:`mesh_hole_loops`.
    enclosed : float
        Fraction of the loop's connected component's area that projects inside the loop on its own best plane.
    closed : bool
        False when the boundary edges did not close into a loop (a pinch, or faces flipped near the rim).
    """

    vertices: np.ndarray
    border: bool
    enclosed: float
    closed: bool = True


_ENCLOSE_SAMPLE = 50_000


def _best_plane_normal(p):
    """Normal (3,) of the least-squares plane through points (K, 3)."""
    q = p - p.mean(axis=0)
    return np.linalg.svd(q.T @ q)[2][2]


def mesh_hole_loops(points, faces, *, borders="auto", until_border=False):
    """Boundary loops of a welded mesh, each judged a hole or the open border of the surface.

    The rule for ``borders = "auto"``: a loop is the border when, projected on the loop's own best plane, it
    encloses most (more than half) of its connected component's area. A hole on a closed or wrap-around object
    encloses little of it (the far side's cap at most); the outer border of a range scan encloses nearly all of it.
    A hole as large as the part it is cut from (a cut-off end, a bowl's rim) reads as a border too, which is what
    filling it would be: a cap. ``borders = "fill"`` treats every loop as a hole.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    faces : ndarray, shape (F, 3), int64
        Welded (see :func:`weld`); faces with a repeated vertex are ignored.
    borders : {'auto', 'fill'}
    until_border : bool
        Stop at the first border found (loops are judged longest first, and a border is usually the longest
        loop): enough to tell an open scan from a closed object without judging its every hole.

    Returns
    -------
    list of MeshLoop, sorted by decreasing length.
    """
    if borders not in ("auto", "fill"):
        raise ValueError(f"mesh_hole_loops: borders must be 'auto' or 'fill', got {borders!r}")
    faces = np.asarray(faces, dtype=np.int64)
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])]
    if not len(faces):
        return []
    chains = [(v, c) for v, c in chain_loops(boundary_edges(faces)) if len(v) >= 3 or not c]
    if not chains:
        return []
    chains.sort(key=lambda vc: -len(vc[0]))
    n = len(points)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    graph = sparse.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, component = csgraph.connected_components(graph, directed=False)
    # the enclosed share is judged on at most _ENCLOSE_SAMPLE faces (a fixed random sample): a share of 0.5 is
    # told to about 0.005, and the cost no longer grows with loops x faces
    if len(faces) > _ENCLOSE_SAMPLE:
        faces = faces[np.sort(np.random.default_rng(0).choice(len(faces), _ENCLOSE_SAMPLE, replace=False))]
    face_comp = component[faces[:, 0]]
    fn = face_normals(points, faces)
    area = 0.5 * np.linalg.norm(fn, axis=1)
    centroid = points[faces].mean(axis=1)
    out = []
    for verts, closed in chains:
        enclosed = 0.0
        if closed and len(verts) >= 3:
            from matplotlib.path import Path as PolyPath

            comp = face_comp == component[verts[0]]
            normal = _best_plane_normal(points[verts])
            frame = frame_from_normal(normal, points[verts].mean(axis=0))
            poly = PolyPath(frame.to_local(points[verts])[:, :2])
            inside = poly.contains_points(frame.to_local(centroid[comp])[:, :2])
            enclosed = float(area[comp][inside].sum() / max(area[comp].sum(), 1e-300))
        border = closed and enclosed > 0.5
        out.append(MeshLoop(vertices=verts, border=bool(border and borders == "auto"), enclosed=enclosed,
                            closed=bool(closed)))
        if until_border and border:
            break
    return out


def edge_graph(points, faces):
    """Symmetric sparse (N, N) graph of a mesh's edges, weighted by their lengths."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    n = len(points)
    # each edge once (a sparse matrix would sum repeated entries), found by one int64 key per edge
    key = np.unique(np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1]))
    e = np.c_[key // n, key % n]
    w = np.maximum(np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1), 1e-300)
    return sparse.coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)).tocsr()


def surface_neighbourhood(graph, seeds, radius, *, candidates=None):
    """Vertices within ``radius`` of the seeds, measured along the surface.

    Parameters
    ----------
    graph : sparse matrix, shape (N, N)
        Edge lengths (:func:`edge_graph` for a mesh, :func:`sheet_graph` for a cloud), CSR.
    seeds : ndarray, shape (S,), int64
    radius : float
    candidates : ndarray, shape (C,), int64, sorted, optional
        Vertices that hold every answer (for instance those within ``radius`` of the seeds in space: a path along
        the surface is never shorter than the straight line); the search then runs on their subgraph only.

    Returns
    -------
    indices : ndarray, shape (K,), int64, sorted
    distance : ndarray, shape (K,)
        Along-surface distance of each to the nearest seed.
    """
    seeds = np.asarray(seeds)
    if candidates is not None:
        candidates = np.asarray(candidates)
        sub = graph[candidates][:, candidates]
        d = csgraph.dijkstra(sub, directed=False, indices=np.searchsorted(candidates, seeds), limit=float(radius),
                             min_only=True)
        idx = np.flatnonzero(np.isfinite(d))
        return candidates[idx], d[idx]
    d = csgraph.dijkstra(graph, directed=False, indices=seeds, limit=float(radius), min_only=True)
    idx = np.flatnonzero(np.isfinite(d))
    return idx, d[idx]


def simple_polygon(xy):
    """True when the closed polygon (M, 2) has no two non-adjacent edges that cross or touch."""
    m = len(xy)
    if m < 3:
        return False
    a, b = xy, np.roll(xy, -1, axis=0)
    if m > 4000:  # quadratic check; a rim that long is left to the triangulator to refuse
        return True

    def orient(p, q, r):
        return np.sign((q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1])
                       - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0]))

    i, j = np.triu_indices(m, k=2)
    keep = ~((i == 0) & (j == m - 1))
    i, j = i[keep], j[keep]
    o1 = orient(a[i], b[i], a[j])
    o2 = orient(a[i], b[i], b[j])
    o3 = orient(a[j], b[j], a[i])
    o4 = orient(a[j], b[j], b[i])
    return not bool(np.any((o1 * o2 <= 0) & (o3 * o4 <= 0) & ~((o1 == 0) & (o2 == 0))))


def _connected_to(faces, keep, seeds):
    """Faces (F,) bool among ``keep`` connected to a seed vertex through kept faces' edges."""
    verts, f = np.unique(faces[keep], return_inverse=True)
    f = f.reshape(-1, 3)
    n = len(verts)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    graph = sparse.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, comp = csgraph.connected_components(graph, directed=False)
    at = np.searchsorted(verts, seeds)
    on = at < n
    on[on] = verts[at[on]] == seeds[on]
    out = np.zeros(len(faces), dtype=bool)
    out[np.flatnonzero(keep)] = np.isin(comp[f[:, 0]], np.unique(comp[at[on]]))
    return out


def local_frame(points, faces, rim, *, max_tilt_deg=84.0):
    """The frame over which a hole's neighbourhood is a height field, the part of it that is one, or why there
    is none.

    The height is the area-weighted mean normal of the faces on the rim (steadier than the rim's own plane on a
    loop that wraps around a curved part), then of the whole neighbourhood's faces, then the rim's best plane.
    The height field is
    the faces that face up in it (tilted less than ``max_tilt_deg``) and reach the rim through faces that do:
    where the surface turns away (an ear, an edge of the object) the neighbourhood stops, rather than fold. The
    frame is refitted to that part twice. A frame passes when every face on the rim faces up, the rim projects
    to a simple polygon and no other vertex of the part projects into it (the surface does not fold over the
    hole, so a patch inside the rim cannot cut through it).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    faces : ndarray, shape (F, 3), int64
        The neighbourhood's faces.
    rim : ndarray, shape (M,), int64
        The hole's loop.

    Returns
    -------
    frame : Frame or None
    keep : ndarray, shape (F,), bool
        The faces of the height field (all False without a frame).
    reason : str or None
        Why no frame passed.
    """
    fn = face_normals(points, faces)
    area = np.linalg.norm(fn, axis=1)
    # faces on the rim must all face up; a zero-area face (collinear vertices) faces no way and is not judged
    near = np.isin(faces, rim).any(axis=1) & (area > 1e-9 * max(float(np.median(area)), 1e-300))
    cos_min = np.cos(np.deg2rad(max_tilt_deg))
    tries = []
    for label, normal in (("rim faces' normal", fn[near].sum(axis=0)), ("mean normal", fn.sum(axis=0))):
        if np.linalg.norm(normal) > 1e-12 * max(area.sum(), 1e-300):
            tries.append((label, normal / np.linalg.norm(normal)))
    rim_normal = _best_plane_normal(points[rim])
    if tries and rim_normal @ tries[0][1] < 0:
        rim_normal = -rim_normal
    tries.append(("rim plane", rim_normal))
    origin = points[rim].mean(axis=0)
    reasons = []
    for label, n in tries:
        keep = np.zeros(len(faces), dtype=bool)
        for _ in range(3):
            up = fn @ n > cos_min * area
            if not up[near].all():
                break
            keep = _connected_to(faces, up, rim)
            n = fn[keep].sum(axis=0)
            n /= np.linalg.norm(n)
        if not keep.any() or not (fn[near] @ n > 0).all():
            away = int((~(fn[near] @ n > cos_min * area[near])).sum())
            reasons.append(f"{label}: {away} of the {int(near.sum())} faces on the rim face away")
            continue
        frame = frame_from_normal(n, origin)
        rim_xy = frame.to_local(points[rim])[:, :2]
        if not simple_polygon(rim_xy):
            reasons.append(f"{label}: the rim folds over itself")
            continue
        from matplotlib.path import Path as PolyPath

        others = np.setdiff1d(np.unique(faces[keep]), rim)
        xy = frame.to_local(points[others])[:, :2]
        inside = PolyPath(rim_xy).contains_points(xy)
        # a vertex next to the rim may cross it in projection where the rim is tilted: only deeper ones fold over
        edge = float(np.median(np.linalg.norm(rim_xy - np.roll(rim_xy, 1, axis=0), axis=1)))
        inside[inside] = _segment_distance(xy[inside], rim_xy, np.roll(rim_xy, -1, axis=0)) > edge
        over = int(inside.sum())
        if over:
            reasons.append(f"{label}: {over} vertices of the surface around project into the hole")
            continue
        return frame, keep, None
    return None, np.zeros(len(faces), dtype=bool), (
        "no local frame makes the hole's neighbourhood a height field (" + "; ".join(reasons) + ")")


def pca_normals(points, *, k=12, chunk=1 << 16):
    """Unoriented unit normals (N, 3) of a point cloud: the smallest principal axis of each point's k nearest
    neighbours (itself included)."""
    tree = cKDTree(points)
    out = np.empty_like(points, dtype=np.float64)
    for s in range(0, len(points), chunk):
        _, j = tree.query(points[s:s + chunk], k=min(k, len(points)))
        q = points[j] - points[j].mean(axis=1, keepdims=True)
        _, vec = np.linalg.eigh(np.einsum("nki,nkj->nij", q, q))
        out[s:s + chunk] = vec[:, :, 0]
    return out


def sheet_graph(points, normals, *, k=12, max_slope=0.5):
    """Symmetric sparse (N, N) k-NN graph of a cloud without the edges that leave its surface: an edge is kept
    when the chord is nearly in both ends' tangent planes (``|chord . n| <= max_slope |chord|`` at each end),
    so the two faces of a thin part, a few spacings apart, are not joined through the air.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    normals : ndarray, shape (N, 3)
        Unit normals, any orientation (:func:`pca_normals`).
    """
    d, j = cKDTree(points).query(points, k=min(k + 1, len(points)))
    i = np.repeat(np.arange(len(points)), j.shape[1] - 1)
    d, j = d[:, 1:].ravel(), j[:, 1:].ravel()
    chord = points[j] - points[i]
    tol = max_slope * np.maximum(d, 1e-300)
    ok = np.isfinite(d) & (np.abs(np.einsum("ij,ij->i", chord, normals[i])) <= tol) & \
        (np.abs(np.einsum("ij,ij->i", chord, normals[j])) <= tol)
    i, j, d = i[ok], j[ok], np.maximum(d[ok], 1e-300)
    return _min_duplicates(len(points), np.r_[i, j], np.r_[j, i], np.r_[d, d])


def _min_duplicates(n, i, j, w):
    """Sparse (n, n) matrix with entry min(w) for each (i, j) given (a coo matrix would sum repeats)."""
    key = i * n + j
    order = np.lexsort((w, key))
    first = np.r_[True, key[order][1:] != key[order][:-1]]
    sel = order[first]
    return sparse.coo_matrix((w[sel], (i[sel], j[sel])), shape=(n, n)).tocsr()
