"""Ground truth for object scans: closed meshes with an exact distance to their true surface, ball-shaped holes cut
out of them, and pymeshlab's watertight laser-scan bunny.

Every generator returns an :class:`ObjectMesh`: a closed, edge-manifold triangle mesh whose faces run
counter-clockwise seen from outside (outward normals), with its vertices exactly on the true surface and
``distance(points)`` the exact unsigned distance from any point to that surface (the bunny has no analytic
surface: its ``distance`` is the distance to its own triangles).  Holes are cut with :func:`cut_ball_holes` (every
face touching a ball removed, the removed vertices kept as the truth) at centres from :func:`choose_hole_centres`
(seeded, well apart, each ball giving one simple boundary loop).

Pure numpy (plus scipy's k-d tree and, for :func:`sphere`, trimesh's icosphere).  ``sample_scans/make_samples.py``
writes ``bunny_holes.ply`` from these; ``benchmarks/fidelity_objects.py`` scores mesh hole fillers on them.
"""

from __future__ import annotations

import importlib.util
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a source checkout

from stages.fill.fair import _point_triangle_distance  # noqa: E402
from stages.stitch import boundary_edges, boundary_loops, edge_manifold  # noqa: E402

__all__ = ["ObjectMesh", "sphere", "torus", "rounded_box", "bunny", "cut_ball_holes", "choose_hole_centres",
           "closed_manifold_report", "vertex_normals", "triangle_distance"]


@dataclass(frozen=True, eq=False)
class ObjectMesh:
    """A closed triangle mesh and its true surface.

    Attributes
    ----------
    name : str
    vertices : ndarray, shape (V, 3), float64
        On the true surface.
    faces : ndarray, shape (F, 3), int64
        Counter-clockwise seen from outside.
    signed_distance : callable, (K, 3) -> (K,)
        Exact signed distance to the true surface (negative inside); None where only the unsigned one is known.
    unsigned : callable, (K, 3) -> (K,)
        Exact unsigned distance to the true surface.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    unsigned: Callable
    signed_distance: Callable | None = None

    def distance(self, points):
        """Unsigned distance of ``points`` (K, 3) to the true surface, shape (K,)."""
        return np.asarray(self.unsigned(np.atleast_2d(np.asarray(points, dtype=np.float64))), dtype=np.float64)

    @property
    def diagonal(self) -> float:
        """Length of the bounding box's diagonal."""
        return float(np.linalg.norm(np.ptp(self.vertices, axis=0)))


# --------------------------------------------------------------------------------------------------------------
# Mesh checks


def closed_manifold_report(vertices, faces):
    """Topology of a triangle mesh.

    Parameters
    ----------
    vertices : array_like, shape (V, 3)
    faces : array_like, shape (F, 3), int

    Returns
    -------
    dict
        ``boundary_edges`` (int), ``edge_manifold`` (no edge in more than two faces), ``oriented`` (every interior
        edge is used once in each direction), ``vertex_manifold`` (every vertex's faces form one fan),
        ``unreferenced`` (vertices in no face), ``euler`` (V - E + F over the referenced vertices), ``volume``
        (signed: positive for outward faces), ``closed`` (all of: no boundary edge, edge- and vertex-manifold,
        oriented, no unreferenced vertex).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    n = len(v)
    directed, dcount = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
    und = np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])
    ukeys, ucount = np.unique(und, return_counts=True)
    oriented = bool(dcount.max(initial=1) == 1)
    nb = int(len(boundary_edges(f))) if len(f) else 0
    used = np.zeros(n, bool)
    used[f.ravel()] = True
    vm = _vertex_manifold(f, n)
    t = v[f]
    volume = float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)
    rep = dict(boundary_edges=nb, edge_manifold=edge_manifold(f), oriented=oriented, vertex_manifold=vm,
               unreferenced=int((~used).sum()), euler=int(used.sum() - len(ukeys) + len(f)), volume=volume)
    rep["closed"] = bool(nb == 0 and rep["edge_manifold"] and oriented and vm and rep["unreferenced"] == 0)
    return rep


def _vertex_manifold(faces, n):
    """True if around every vertex its faces form a single fan (one cycle, or one chain at a boundary)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, dtype=np.int64)
    # nodes: (vertex, face) corners; two corners of one vertex are joined when their faces share an edge at it
    nf = len(f)
    corner_v = f.ravel()
    # the edge (v, w) of face k, seen from corner of v: both corners of v in the two faces sharing (v, w)
    a = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    ca = np.concatenate([np.arange(nf) * 3 + 0, np.arange(nf) * 3 + 1, np.arange(nf) * 3 + 2])  # corner of a[:,0]
    cb = np.concatenate([np.arange(nf) * 3 + 1, np.arange(nf) * 3 + 2, np.arange(nf) * 3 + 0])  # corner of a[:,1]
    key = np.minimum(a[:, 0], a[:, 1]) * n + np.maximum(a[:, 0], a[:, 1])
    order = np.argsort(key, kind="stable")
    ks = key[order]
    same = np.flatnonzero(ks[1:] == ks[:-1])
    i, j = order[same], order[same + 1]
    # join the corners of the shared vertices: a[i,0] with whichever of a[j] equals it, likewise a[i,1]
    rows, cols = [], []
    for end_i, c_i in ((0, ca), (1, cb)):
        vi = a[i, end_i]
        cj = np.where(a[j, 0] == vi, ca[j], cb[j])
        rows.append(c_i[i])
        cols.append(cj)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    g = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(3 * nf, 3 * nf))
    _, lab = connected_components(g, directed=False)
    fans = np.unique(np.column_stack([corner_v, lab]), axis=0)[:, 0]
    return bool(len(fans) == len(np.unique(corner_v)))


def vertex_normals(vertices, faces):
    """Area-weighted unit vertex normals, shape (V, 3) (zero for vertices in no face)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.divide(vn, norm, out=np.zeros_like(vn), where=norm > 0)


# --------------------------------------------------------------------------------------------------------------
# Synthetic closed meshes


def sphere(*, radius=1.0, subdivisions=5, centre=(0.0, 0.0, 0.0)):
    """An icosphere: ``10 * 4**subdivisions + 2`` vertices on the sphere (10 242 at 5).

    Parameters
    ----------
    radius : float
    subdivisions : int
    centre : array_like, shape (3,)

    Returns
    -------
    ObjectMesh
        ``distance(p) = | |p - centre| - radius |``.
    """
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=int(subdivisions), radius=1.0)
    c = np.asarray(centre, dtype=np.float64)
    u = np.asarray(ico.vertices, dtype=np.float64)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = c + float(radius) * u
    f = np.asarray(ico.faces, dtype=np.int64)

    def sd(p):
        return np.linalg.norm(p - c, axis=1) - float(radius)

    return ObjectMesh(f"sphere r={radius:g}", v, f, unsigned=lambda p: np.abs(sd(p)), signed_distance=sd)


def torus(*, R=1.0, r=0.35, n_major=128, n_minor=48):
    """A torus about the z axis, a parametric grid of ``n_major * n_minor`` vertices.

    Parameters
    ----------
    R : float
        Distance from the axis to the tube's centre line.
    r : float
        Tube radius (< R).
    n_major, n_minor : int
        Vertices around the axis and around the tube.

    Returns
    -------
    ObjectMesh
        ``distance(p) = | sqrt((sqrt(x² + y²) - R)² + z²) - r |``.
    """
    if not 0 < r < R:
        raise ValueError(f"torus needs 0 < r < R, got R={R}, r={r}")
    u = 2 * np.pi * np.arange(n_major) / n_major
    w = 2 * np.pi * np.arange(n_minor) / n_minor
    U, W = np.meshgrid(u, w, indexing="ij")
    rho = R + r * np.cos(W)
    v = np.column_stack([(rho * np.cos(U)).ravel(), (rho * np.sin(U)).ravel(), (r * np.sin(W)).ravel()])
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    i, j = i.ravel(), j.ravel()
    a = i * n_minor + j
    b = ((i + 1) % n_major) * n_minor + j
    c = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor
    d = i * n_minor + (j + 1) % n_minor
    # d/du x d/dv points away from the tube's centre line: (a, b, c) runs counter-clockwise seen from outside
    f = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]).astype(np.int64)

    def sd(p):
        q = np.hypot(p[:, 0], p[:, 1]) - R
        return np.hypot(q, p[:, 2]) - r

    return ObjectMesh(f"torus R={R:g} r={r:g}", v, f, unsigned=lambda p: np.abs(sd(p)), signed_distance=sd)


def rounded_box(*, half_extents=(1.0, 0.7, 0.5), radius=0.2, resolution=48):
    """A box with edges and corners rounded by ``radius`` (the inner box grown by a ball).

    Built from a grid on the box's surface, each grid point moved to the rounded surface: ``q`` = the point clamped
    to the inner box (half extents ``half_extents - radius``), surface point ``q + radius * (p - q) / |p - q|``;
    flat faces stay flat, the strips within ``radius`` of an edge or corner wrap onto the cylinders and spheres.

    Parameters
    ----------
    half_extents : array_like, shape (3,)
    radius : float
        Rounding radius, ``0 < radius <= min(half_extents)``.
    resolution : int
        Grid cells along the longest side; the others in proportion.

    Returns
    -------
    ObjectMesh
        ``distance(p) = | |max(|p| - b, 0)| + min(max(|p| - b), 0) - radius |`` with ``b = half_extents - radius``.
    """
    h = np.asarray(half_extents, dtype=np.float64)
    if not 0 < radius <= h.min():
        raise ValueError(f"rounded_box needs 0 < radius <= min(half_extents), got {radius}")
    counts = np.maximum(2, np.round(resolution * h / h.max()).astype(int))
    faces_v, faces_f = [], []
    offset = 0
    for axis in range(3):
        a1, a2 = (axis + 1) % 3, (axis + 2) % 3
        for side in (0, counts[axis]):
            g1, g2 = np.meshgrid(np.arange(counts[a1] + 1), np.arange(counts[a2] + 1), indexing="ij")
            p = np.zeros((g1.size, 3), dtype=np.int64)
            p[:, axis] = side
            p[:, a1] = g1.ravel()
            p[:, a2] = g2.ravel()
            n2 = counts[a2] + 1
            i, j = np.meshgrid(np.arange(counts[a1]), np.arange(counts[a2]), indexing="ij")
            k = (i * n2 + j).ravel()
            q00, q10, q11, q01 = k, k + n2, k + n2 + 1, k + 1
            # (a1, a2, axis) is right-handed: counter-clockwise in (a1, a2) faces +axis
            t = [np.column_stack([q00, q10, q11]), np.column_stack([q00, q11, q01])]
            tri = np.concatenate(t)
            if side == 0:
                tri = tri[:, ::-1]
            faces_v.append(p)
            faces_f.append(tri + offset)
            offset += len(p)
    grid = np.concatenate(faces_v)
    f = np.concatenate(faces_f)
    uniq, inv = np.unique(grid, axis=0, return_inverse=True)  # weld the six faces along the box's edges
    f = inv.reshape(-1)[f]
    p = (uniq / counts * 2.0 - 1.0) * h  # grid -> box surface
    b = h - radius
    q = np.clip(p, -b, b)
    d = p - q
    v = q + radius * d / np.linalg.norm(d, axis=1, keepdims=True)

    def sd(x):
        qq = np.abs(x) - b
        return np.linalg.norm(np.maximum(qq, 0.0), axis=1) + np.minimum(qq.max(axis=1), 0.0) - radius

    name = f"rounded box {2 * h[0]:g}x{2 * h[1]:g}x{2 * h[2]:g} r={radius:g}"
    return ObjectMesh(name, v, f.astype(np.int64), unsigned=lambda x: np.abs(sd(x)), signed_distance=sd)


# --------------------------------------------------------------------------------------------------------------
# The real scan


def pymeshlab_sample(name) -> Path:
    """Path of ``tests/sample_meshes/<name>`` inside the installed pymeshlab package (found without importing it)."""
    spec = importlib.util.find_spec("pymeshlab")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("pymeshlab is not installed")
    path = Path(list(spec.submodule_search_locations)[0]) / "tests" / "sample_meshes" / name
    if not path.is_file():
        raise FileNotFoundError(path)
    return path


def read_obj(path):
    """Vertices (V, 3) and triangles (F, 3) int64 of a Wavefront OBJ (``v`` and ``f`` lines; texture and normal
    indices dropped, polygons fanned), welded by exact position so UV or normal seams do not split it."""
    verts, faces = [], []
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append([float(t) for t in line.split()[1:4]])
            elif line.startswith("f "):
                idx = [int(t.split("/")[0]) for t in line.split()[1:]]
                faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    f = np.where(f < 0, f + len(v), f - 1)
    uniq, first, inv = np.unique(v, axis=0, return_index=True, return_inverse=True)
    if len(uniq) < len(v):  # weld, keeping the first occurrence's order
        order = np.argsort(first)
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        v = uniq[order]
        f = rank[inv.reshape(-1)][f]
    return v, f


def triangle_distance(vertices, faces, points, *, chunk=4096):
    """Exact unsigned distance from ``points`` (K, 3) to the triangles ``faces`` (F, 3) of ``vertices`` (V, 3),
    shape (K,): the closest of the 64 triangles around each point's nearest face centroids (exact wherever the
    mesh's triangles are small next to the distance, as on a scan's own surface)."""
    from scipy.spatial import cKDTree

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    tree = cKDTree(v[f].mean(axis=1))
    k = min(64, len(f))
    out = np.empty(len(p))
    for s in range(0, len(p), chunk):
        q = p[s:s + chunk]
        _, nb = tree.query(q, k=k)
        nb = nb.reshape(len(q), k)
        a, b, c = v[f[nb, 0]], v[f[nb, 1]], v[f[nb, 2]]
        d = _point_triangle_distance(q[:, None, :], a, b, c)
        out[s:s + chunk] = d.min(axis=1)
    return out


def bunny():
    """pymeshlab's watertight Stanford bunny (``tests/sample_meshes/bunny.obj``, 28 088 vertices, 56 172
    triangles, bounding-box diagonal about 1), welded by position and checked closed.

    Returns
    -------
    ObjectMesh
        ``distance`` is the distance to the bunny's own triangles (no analytic surface).

    Raises
    ------
    FileNotFoundError
        pymeshlab is not installed.
    ValueError
        The mesh read is not closed and manifold.
    """
    v, f = read_obj(pymeshlab_sample("bunny.obj"))
    rep = closed_manifold_report(v, f)
    if not rep["closed"]:
        raise ValueError(f"bunny.obj is not a closed manifold mesh: {rep}")
    if rep["volume"] < 0:
        f = f[:, ::-1].copy()
    return ObjectMesh("bunny", v, f, unsigned=lambda p: triangle_distance(v, f, p))


# --------------------------------------------------------------------------------------------------------------
# Holes


def cut_ball_holes(vertices, faces, centres, radii):
    """Cut ball-shaped holes: remove every face with a vertex inside a ball, drop the vertices no face uses any
    more, reindex.

    Parameters
    ----------
    vertices : array_like, shape (V, 3)
    faces : array_like, shape (F, 3), int
    centres : array_like, shape (H, 3)
    radii : array_like, shape (H,)

    Returns
    -------
    vertices : ndarray, shape (V - R, 3)
        The kept vertices, in their original order.
    faces : ndarray, shape (F', 3), int64
        The kept faces, in their order, indexing the kept vertices.
    removed : ndarray, shape (R, 3)
        The dropped vertices (the truth inside the holes): every vertex inside a ball, and any vertex just outside
        whose faces all touched a ball.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    c = np.atleast_2d(np.asarray(centres, dtype=np.float64))
    r = np.atleast_1d(np.asarray(radii, dtype=np.float64))
    if len(c) != len(r):
        raise ValueError(f"{len(c)} centres but {len(r)} radii")
    inside = np.zeros(len(v), bool)
    for ci, ri in zip(c, r):
        inside |= np.einsum("ij,ij->i", v - ci, v - ci) < ri * ri
    keep_f = ~inside[f].any(axis=1)
    f = f[keep_f]
    used = np.zeros(len(v), bool)
    used[f.ravel()] = True
    new_index = np.cumsum(used) - 1
    return v[used], new_index[f].astype(np.int64), v[~used]


def _simple_loops(faces, n_holes):
    """True if the mesh has exactly ``n_holes`` boundary loops and no boundary vertex is on two of them."""
    loops = boundary_loops(faces)
    if len(loops) != n_holes:
        return False
    allv = np.concatenate(loops) if loops else np.array([], int)
    return len(np.unique(allv)) == len(allv)


def choose_hole_centres(vertices, faces, radii, *, seed=0, directions=None, max_cone_deg=35.0, gap=1.5,
                        tries=400):
    """Hole centres on the mesh's vertices, seeded, well apart, each cut (by :func:`cut_ball_holes`) leaving one
    simple boundary loop.

    Parameters
    ----------
    vertices : array_like, shape (V, 3)
    faces : array_like, shape (F, 3), int
        A closed mesh.
    radii : array_like, shape (H,)
        One ball radius per hole, in this order.
    seed : int
    directions : array_like, shape (H, 3), optional
        Per hole, the side of the object it goes on: the centre is drawn among vertices whose mean normal over
        the ball is within ``max_cone_deg`` of the direction (the top, a flank, the underside...). Default:
        anywhere.
    max_cone_deg : float
    gap : float
        Two balls' centres are at least ``gap * (r1 + r2)`` apart.
    tries : int
        Draws per hole before giving up.

    Returns
    -------
    ndarray, shape (H, 3)

    Raises
    ------
    ValueError
        No centre was found for a hole in ``tries`` draws.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    r = np.atleast_1d(np.asarray(radii, dtype=np.float64))
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    normals = vertex_normals(v, f)
    tree = cKDTree(v)
    chosen = []
    for k, rk in enumerate(r):
        pool = np.arange(len(v))
        cos_max = np.cos(np.deg2rad(max_cone_deg))
        if directions is not None:
            d = np.asarray(directions[k], dtype=np.float64)
            d = d / np.linalg.norm(d)
            pool = np.flatnonzero(normals @ d >= cos_max)
            if len(pool) == 0:
                raise ValueError(f"hole {k}: no vertex faces direction {d}")
        for _ in range(tries):
            cand = v[pool[rng.integers(len(pool))]]
            if any(np.linalg.norm(cand - c) < gap * (rk + r[j]) for j, c in enumerate(chosen)):
                continue
            if directions is not None:  # the ball's mean normal, not one vertex's (a scan is rough)
                m = normals[tree.query_ball_point(cand, rk)].sum(axis=0)
                if m @ d < cos_max * np.linalg.norm(m):
                    continue
            _, fk, _ = cut_ball_holes(v, f, np.array(chosen + [cand]), r[:k + 1])
            if _simple_loops(fk, k + 1):
                chosen.append(cand)
                break
        else:
            raise ValueError(f"hole {k} (radius {rk:g}): no centre found in {tries} draws")
    return np.array(chosen).reshape(-1, 3)
