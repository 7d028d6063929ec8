"""Fairing in 3D: a patch for a hole that is a height field in no frame (a loop wrapped round a thin part).

:func:`fair_loop` is a pure kernel. The patch is a disc: the rim is laid on a circle by arc length, Triangle
fills the circle with quality triangles at the rim's edge length (the count from the rim's area), and the new
vertices' 3D positions solve a discrete polyharmonic equation with the rim and the rings of original vertices
around it fixed: the tri-Laplacian Δ³x = 0 where two rings of faces are whole (curvature-continuous to them), else
the bi-Laplacian Δ²x = 0 (tangent-continuous), first with uniform weights, then re-solved with cotangent weights
of the last positions (Liepa 2003; CGAL's ``triangulate_refine_and_fair_hole`` and MeshLib's ``fillHoleNicely``
fair alike). No volume or area target: those need a height field.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve

__all__ = ["fair_loop", "faces_near", "heights_on_triangles", "distance_to_triangles"]

# after the solve with uniform weights, REWEIGHT solves with cotangent weights at the last positions, each step
# taken half way (DAMP): undamped, the re-solves oscillate. On bone.ply's three holes: 7.1e-3 of the diagonal
# uniform, 4.5e-3 reweighted (chosen there and on the bunny: not a held-out figure)
REWEIGHT = 6
DAMP = 0.5
# the Laplacian's power where two rings of faces are whole: the tri-Laplacian (on bone.ply, uniform weights:
# 7.1e-3 of the diagonal against 9.3e-3 with the bi-Laplacian)
ORDER = 3


def _cotangent_weights(n, faces, x):
    """Symmetric (n, n) cotangent weights of a mesh at positions x, clamped positive (an obtuse pair of angles
    would give a negative weight and an indefinite system)."""
    rows, cols, vals = [], [], []
    for k in range(3):
        i, j, o = faces[:, k], faces[:, (k + 1) % 3], faces[:, (k + 2) % 3]
        u, v = x[i] - x[o], x[j] - x[o]
        cot = np.einsum("ij,ij->i", u, v) / np.maximum(np.linalg.norm(np.cross(u, v), axis=1), 1e-300)
        rows += [i, j]
        cols += [j, i]
        vals += [0.5 * cot, 0.5 * cot]
    a = sparse.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
    a.data = np.maximum(a.data, 1e-3 * np.abs(a.data).mean())
    return a


def _umbrella(n, faces, x=None, *, area=False):
    """Laplacian (n, n) of a triangle mesh, L x = weighted mean of the neighbours - x: uniform weights, or with
    positions ``x`` (n, 3) cotangent weights (the geometry's own, not the triangulation's). With ``area`` (and
    ``x``), the Laplace-Beltrami operator instead: the cotangent weights' sums divided by each vertex's barycentric
    area, not by their own total (scaled by the mean area over the mean total: the same units)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    if x is None:
        a = sparse.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                              shape=(n, n)).tocsr()
    else:
        a = _cotangent_weights(n, faces, x)
    deg = np.asarray(a.sum(axis=1)).ravel()
    if area and x is not None:
        t = x[faces]
        tri_area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
        m = np.bincount(faces.ravel(), weights=np.repeat(tri_area / 3.0, 3), minlength=n)
        m = np.maximum(m, 1e-12 * max(float(m.max(initial=0.0)), 1e-300))
        scale = float(m.mean()) / max(float(deg.mean()), 1e-300)
        return sparse.diags(scale / m) @ (a - sparse.diags(deg))
    return sparse.diags(1.0 / np.maximum(deg, 1)) @ a - sparse.identity(n)


def _fans_closed(faces, vertices):
    """True when every edge at each of ``vertices`` is shared by two of ``faces`` (their fans are whole)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = e[np.isin(e, vertices).any(axis=1)]
    _, counts = np.unique(np.sort(e, axis=1), axis=0, return_counts=True)
    return bool(np.all(counts == 2))


def fair_loop(points, faces, rim, *, edge, laplace_beltrami=False):
    """A faired disc patch closing a boundary loop.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    faces : ndarray, shape (F, 3), int64
        Original faces around the rim, indexing ``points``; they run ``rim[i] -> rim[i + 1]`` along the rim. With
        the faces of two rings the patch is curvature-continuous (tri-Laplacian), with one ring tangent-continuous
        (bi-Laplacian).
    rim : ndarray, shape (M,), int64
        The loop, ``M >= 3``.
    edge : float
        Target edge length of the patch (the rim's own, typically).
    laplace_beltrami : bool
        After the uniform solve, the bi-Laplacian of the Laplace-Beltrami operator (cotangent weights over vertex
        areas) instead of the tri-Laplacian of per-vertex weighted means. On holes with a height field of 12
        closed objects it was the better of the two on the spheres and tori (the object benchmark's torus:
        2.6e-4 against 9.8e-4 of the diagonal), the worse on half of the rounded boxes' holes, and far worse round
        the bone's thin parts (1.2e-2 against 4.3e-3); ``pipeline.objects.choose_fairing`` cross-validates both.

    Returns
    -------
    new_points : ndarray, shape (K, 3)
        The patch's inner vertices.
    patch_faces : ndarray, shape (T, 3), int64
        Indices into ``rim`` (0..M-1) then ``new_points`` (M..M+K-1); they run against the faces across the rim.

    Raises
    ------
    ValueError
        Bad shapes, a loop of fewer than 3 vertices, or a triangulation that does not follow the rim.
    """
    import triangle

    points = np.asarray(points, dtype=np.float64)
    rim = np.asarray(rim, dtype=np.int64)
    faces = np.asarray(faces, dtype=np.int64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"fair_loop: points must have shape (N, 3), got {points.shape}")
    m = len(rim)
    if m < 3 or len(np.unique(rim)) != m:
        raise ValueError(f"fair_loop: the rim must be a loop of at least 3 distinct vertices, got {m}")
    if not edge > 0:
        raise ValueError(f"fair_loop: edge must be > 0, got {edge}")
    p = points[rim]
    c = p.mean(axis=0)
    fan_area = 0.5 * float(np.linalg.norm(np.cross(p - c, np.roll(p, -1, axis=0) - c), axis=1).sum())
    seg = np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)
    theta = 2 * np.pi * np.r_[0.0, np.cumsum(seg)[:-1]] / seg.sum()
    circle = np.c_[np.cos(theta), np.sin(theta)]
    # triangles of an equilateral mesh at the edge length, in the circle's (scaled) area
    n_tri = max(fan_area / (0.433 * edge * edge), 1.0)
    max_area = 0.5 * m * np.sin(2 * np.pi / m) / n_tri
    res = triangle.triangulate({"vertices": circle, "segments": np.c_[np.arange(m), (np.arange(m) + 1) % m]},
                               f"pq25YQa{max_area:.12f}")
    if "triangles" not in res or not np.allclose(res["vertices"][:m], circle):
        raise ValueError("fair_loop: the disc triangulation moved the rim")
    tri = res["triangles"].astype(np.int64)
    k = len(res["vertices"]) - m
    # the mesh to fair over: the patch (rim = 0..m-1, inner = m..m+k-1) and the original faces around the rim
    ring_ids = np.setdiff1d(np.unique(faces), rim)
    local = np.full(len(points), -1, dtype=np.int64)
    local[rim] = np.arange(m)
    local[ring_ids] = m + k + np.arange(len(ring_ids))
    ring_faces = local[faces]
    ring_faces = ring_faces[(ring_faces >= 0).all(axis=1)]
    n = m + k + len(ring_ids)
    all_faces = np.r_[tri, ring_faces]
    # the tri-Laplacian reads the Laplacian at the first ring of vertices around the rim: only where their fans of
    # faces are whole (the faces of two rings were given); otherwise the bi-Laplacian
    ring1 = np.setdiff1d(np.unique(ring_faces[np.isin(ring_faces, np.arange(m)).any(axis=1)]), np.arange(m))
    order = ORDER if _fans_closed(all_faces, ring1) and not laplace_beltrami else 2
    unknown = np.arange(m, m + k)
    known = np.r_[np.arange(m), np.arange(m + k, n)]
    x_known = np.r_[p, points[ring_ids]]
    inner = np.zeros((0, 3))
    x = None
    for _ in range(REWEIGHT + 1 if k else 0):
        lap = _umbrella(n, all_faces, x, area=laplace_beltrami)
        bi = lap
        for _ in range(order - 1):
            bi = bi @ lap
        bi = bi.tocsr()
        a_uu = bi[unknown][:, unknown].tocsc()
        rhs = -(bi[unknown][:, known] @ x_known)
        solved = spsolve(a_uu, np.asarray(rhs))  # the three coordinates on one factorisation (the same bits)
        inner = solved if x is None else DAMP * solved + (1 - DAMP) * inner
        x = np.r_[p, inner, points[ring_ids]]
    # the disc runs rim[i] -> rim[i+1] counter-clockwise; the original faces do too, so the patch turns round
    tri = tri[:, [0, 2, 1]]
    return inner, tri


def faces_near(faces, rim, *, rings):
    """The faces within ``rings`` rings of the rim's vertices.

    Parameters
    ----------
    faces : ndarray, shape (F, 3), int64
    rim : ndarray, shape (M,), int64
    rings : int, >= 1

    Returns
    -------
    ndarray, shape (G, 3), int64
        The faces with a vertex within ``rings - 1`` rings of the rim, in their order in ``faces``.
    """
    faces = np.asarray(faces, dtype=np.int64)
    if int(rings) < 1:
        raise ValueError(f"faces_near: rings must be >= 1, got {rings}")
    near = np.unique(np.asarray(rim, dtype=np.int64))
    for _ in range(int(rings)):
        sel = np.isin(faces, near).any(axis=1)
        near = np.unique(faces[sel])
    return faces[sel]


def heights_on_triangles(vertices, faces, xy, *, chunk=1 << 20):
    """Heights of a triangle mesh, read as a graph over its xy plane: linear in each face, at the points ``xy``.

    Parameters
    ----------
    vertices : ndarray, shape (N, 3)
        Vertices in a frame whose z is the height.
    faces : ndarray, shape (F, 3), int64
    xy : ndarray, shape (K, 2)
    chunk : int
        Point-face pairs tested at once (memory).

    Returns
    -------
    ndarray, shape (K,)
        The height of the first face (in ``faces``' order) whose projection holds the point, NaN where none does
        or the faces there are degenerate in projection.
    """
    v = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    xy = np.asarray(xy, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"heights_on_triangles: vertices (N, 3) and xy (K, 2) expected, got {v.shape}, {xy.shape}")
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    e1, e2 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2]
    det = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]
    ok = np.abs(det) > 1e-14 * np.maximum(np.einsum("ij,ij->i", e1, e1) + np.einsum("ij,ij->i", e2, e2), 1e-300)
    a, e1, e2, det = a[ok], e1[ok], e2[ok], det[ok]
    dz1, dz2 = (b[ok] - a)[:, 2], (c[ok] - a)[:, 2]
    out = np.full(len(xy), np.nan)
    step = max(1, int(chunk) // max(len(a), 1))
    for s in range(0, len(xy), step):
        d = xy[s:s + step, None, :] - a[None, :, :2]  # (k, F, 2)
        u = (d[..., 0] * e2[:, 1] - e2[:, 0] * d[..., 1]) / det
        w = (e1[:, 0] * d[..., 1] - d[..., 0] * e1[:, 1]) / det
        inside = (u >= -1e-9) & (w >= -1e-9) & (u + w <= 1 + 1e-9)
        hit = inside.any(axis=1)
        j = inside.argmax(axis=1)
        k = np.flatnonzero(hit)
        jj = j[k]
        out[s + k] = a[jj, 2] + u[k, jj] * dz1[jj] + w[k, jj] * dz2[jj]
    return out


def distance_to_triangles(points, vertices, faces, *, chunk=1 << 20):
    """Exact unsigned distance from each of ``points`` (K, 3) to the nearest of the triangles ``faces`` (F, 3) of
    ``vertices`` (V, 3), every triangle tried (for a patch's few hundred faces), shape (K,)."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if not len(f):
        return np.full(len(p), np.inf)
    if len(p) * len(f) > 1 << 15:
        return _distance_near_triangles(p, v, f)
    a, b, c = v[f[:, 0]][None], v[f[:, 1]][None], v[f[:, 2]][None]
    out = np.empty(len(p))
    step = max(1, int(chunk) // len(f))
    for s in range(0, len(p), step):
        out[s:s + step] = _point_triangle_distance(p[s:s + step, None, :], a, b, c).min(axis=1)
    return out


def _distance_near_triangles(p, v, f):
    """:func:`distance_to_triangles`, each point tried only against the triangles that can be nearest: those whose
    centroid lies within the nearest centroid's distance plus the largest centroid-to-corner distance (a triangle
    farther than that is farther than the nearest centroid's own triangle)."""
    from scipy.spatial import cKDTree

    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    centroid = (a + b + c) / 3.0
    reach = float(np.linalg.norm(np.stack([a, b, c]) - centroid, axis=-1).max())
    tree = cKDTree(centroid)
    nearest, _ = tree.query(p)
    near = tree.query_ball_point(p, nearest + reach)
    owner = np.repeat(np.arange(len(p)), [len(n) for n in near])
    tri = np.concatenate([np.asarray(n, dtype=np.int64) for n in near])
    out = np.full(len(p), np.inf)
    np.minimum.at(out, owner, _point_triangle_distance(p[owner], a[tri], b[tri], c[tri]))
    return out


def _point_triangle_distance(p, a, b, c):
    """Distance from p to triangle abc, broadcasting over leading axes (Ericson, Real-Time Collision Detection)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        closest = a + ab * v[..., None] + ac * w[..., None]  # inside the face
        # edges
        t_ab = np.clip(np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0), 0, 1)
        t_ac = np.clip(np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0), 0, 1)
        t_bc = np.clip(np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0), 0, 1)
    on_ab = a + ab * t_ab[..., None]
    on_ac = a + ac * t_ac[..., None]
    on_bc = b + (c - b) * t_bc[..., None]
    cands = [closest, on_ab, on_ac, on_bc]
    inside = (va >= 0) & (vb >= 0) & (vc >= 0)
    dist = [np.linalg.norm(p - x, axis=-1) for x in cands]
    dist[0] = np.where(inside, dist[0], np.inf)
    return np.minimum.reduce(dist)
