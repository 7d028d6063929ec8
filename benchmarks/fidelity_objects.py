"""Object-scan fidelity: mesh hole fillers on closed meshes with ball-shaped holes cut out, scored against the
removed vertices.

Cases (``sample_scans/objects.py``): pymeshlab's watertight laser-scan bunny (holes on every side), pymeshlab's
watertight ``bone.ply`` (a remeshed model, origin not stated) and the synthetic sphere, torus and rounded box
(exact true surface). Holes: balls of several sizes at seeded centres, every face touching a ball removed
(``cut_ball_holes``); the removed vertices are the truth.

Every method gets the cut mesh (vertices (V, 3) float64, faces (F, 3)) and returns a mesh, measured the same way:
RMS and max distance from the removed vertices to the output surface (Open3D ``RaycastingScene.compute_distance``)
and RMS distance from the output's new vertices to the true surface, as fractions of the uncut mesh's bounding-box
diagonal; the normal jump across each rim edge (angle between the normals of the original face and of the patch
face on the edge's other side, degrees); boundary loops before and after; edge-manifold or not; the fraction of
the cut mesh's vertices still in the output at their place; seconds per hole. Each method runs in a forked child
with a time limit (a crash or a hang is a failed row).

Peers (``/work/shared/design/peers.md``, "Object scans"): CGAL ``triangulate_refine_and_fair_hole`` (pip
``cgal``), MeshLib ``fillHoleNicely`` (pip ``meshlib``), MeshLab close holes and screened Poisson (pymeshlab),
pymeshfix ``clean_from_arrays``; "not filled" is the baseline; ``scanmend`` is ``pipeline.repair(scan,
settings={"project.frame": "local"})``.

Run:  .venv/bin/python benchmarks/fidelity_objects.py [--quick] [--only scanmend[,cgal...]] [--cases bunny,...]
      [--out benchmarks/results]
Writes ``fidelity_objects.md``. With ``--only`` or ``--cases``, the rows it does not rerun are kept from the file's
previous run (its last line holds every row as JSON), so scanmend's rows can be rerun alone.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "sample_scans"))
sys.path.insert(0, str(ROOT / "benchmarks"))
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import objects  # noqa: E402
from fidelity import _with_timeout  # noqa: E402
from stages.stitch import boundary_edges, boundary_loops, edge_manifold  # noqa: E402

RESULTS_NAME = "fidelity_objects.md"
ROWS_MARK = "<!-- rows (JSON, read back by --only): "
TIMEOUT = 900  # seconds per method and case


# --------------------------------------------------------------------------------------------------------------
# Cases


@dataclass
class Case:
    """One closed mesh with holes cut out."""

    name: str
    source: str
    mesh: objects.ObjectMesh
    radii: np.ndarray  # (H,) in the mesh's units
    centres: np.ndarray  # (H, 3)
    vertices: np.ndarray  # (V', 3) the cut mesh
    faces: np.ndarray  # (F', 3)
    removed: np.ndarray  # (R, 3) the truth

    @property
    def holes(self) -> int:
        return len(self.radii)


SIDES = [(0, 1, 0), (0, -1, 0), (1, 0, 0), (-1, 0, 0), (0, 0, 1), (0, 0, -1), (1, 1, 1)]


def make_case(name, source, mesh, radii_rel, *, seed, sides=True):
    """Cut balls of radii ``radii_rel`` x the bounding-box diagonal, one per side of :data:`SIDES` (in order) or
    anywhere (``sides=False``)."""
    radii = np.asarray(radii_rel, dtype=float) * mesh.diagonal
    dirs = SIDES[:len(radii)] if sides else None
    centres = objects.choose_hole_centres(mesh.vertices, mesh.faces, radii, seed=seed, directions=dirs)
    v, f, removed = objects.cut_ball_holes(mesh.vertices, mesh.faces, centres, radii)
    return Case(name, source, mesh, radii, centres, v, f, removed)


def bone():
    """pymeshlab's ``bone.ply``: watertight, 1 513 vertices in faces (359 more in none, dropped), edges 1.6-2.9 %
    of the diagonal (remeshed)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(objects.pymeshlab_sample("bone.ply")))
    m = ms.current_mesh()
    v, f = m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)
    used = np.zeros(len(v), bool)
    used[f.ravel()] = True
    v, f = v[used], (np.cumsum(used) - 1)[f]
    rep = objects.closed_manifold_report(v, f)
    if not rep["closed"]:
        raise ValueError(f"bone.ply is not closed: {rep}")
    return objects.ObjectMesh("bone", v, f, unsigned=lambda p: objects.triangle_distance(v, f, p))


def build_cases(quick=False):
    if quick:
        return [make_case("sphere_quick", "icosphere, 2 562 vertices", objects.sphere(radius=1.0, subdivisions=4),
                          [0.04, 0.07, 0.1], seed=1, sides=False)]
    return [
        make_case("bunny", "pymeshlab tests/sample_meshes/bunny.obj (laser scan, watertight reconstruction)",
                  objects.bunny(), [0.025, 0.035, 0.045, 0.055, 0.065, 0.075, 0.085], seed=7),
        make_case("bone", "pymeshlab tests/sample_meshes/bone.ply (watertight, remeshed, origin not stated; "
                  "359 loose vertices dropped)", bone(), [0.06, 0.09, 0.12], seed=5, sides=False),
        make_case("sphere", "icosphere r = 1, 10 242 vertices", objects.sphere(radius=1.0, subdivisions=5),
                  [0.03, 0.05, 0.07, 0.09, 0.11], seed=1),
        make_case("torus", "torus R = 1, r = 0.35, 128 x 48 vertices", objects.torus(R=1.0, r=0.35),
                  [0.02, 0.035, 0.05, 0.065], seed=2, sides=False),
        make_case("rounded_box", "box 2 x 1.4 x 1, rounded r = 0.2, 7 202 vertices", objects.rounded_box(),
                  [0.03, 0.05, 0.07, 0.09, 0.11], seed=3),
    ]


# --------------------------------------------------------------------------------------------------------------
# Methods: (V (n, 3) float64, F (m, 3) int64) -> (V', F', note)


def _write_off(path, v, f):
    with open(path, "w") as fh:
        fh.write(f"OFF\n{len(v)} {len(f)} 0\n")
        np.savetxt(fh, v, fmt="%.17g")
        np.savetxt(fh, np.column_stack([np.full(len(f), 3), f]), fmt="%d")


def mean_edge(v, f):
    """Mean edge length of the triangles (each interior edge counted twice)."""
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return float(np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1).mean())


def not_filled(v, f):
    return v, f, ""


def cgal_fair(v, f):
    from CGAL import CGAL_Polygon_mesh_processing as pmp
    from CGAL.CGAL_Polyhedron_3 import Polyhedron_3

    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "in.off"
        _write_off(src, v, f)
        poly = Polyhedron_3(str(src))
        filled = 0
        for _ in range(len(boundary_loops(f)) + 2):
            h = next((h for h in poly.halfedges() if h.is_border()), None)
            if h is None:
                break
            pmp.triangulate_refine_and_fair_hole(poly, h, [], [])
            filled += 1
    # read the result from the polyhedron itself: its write_to_file prints 6 significant digits
    pts = []
    for k, vh in enumerate(poly.vertices()):
        vh.set_id(k)
        p = vh.point()
        pts.append((p.x(), p.y(), p.z()))
    tri = []
    for fh in poly.facets():
        h = fh.halfedge()
        tri.append((h.vertex().id(), h.next().vertex().id(), h.next().next().vertex().id()))
    return np.array(pts, dtype=np.float64), np.array(tri, dtype=np.int64).reshape(-1, 3), f"{filled} calls"


def meshlib_nicely(v, f):
    import meshlib.mrmeshnumpy as mn
    import meshlib.mrmeshpy as mm

    mesh = mn.meshFromFacesVerts(np.ascontiguousarray(f, dtype=np.int32), np.ascontiguousarray(v, dtype=np.float32))
    edges = list(mesh.topology.findHoleRepresentiveEdges())
    step = mean_edge(v, f)
    for e in edges:
        s = mm.FillHoleNicelySettings()
        s.triangulateParams.metric = mm.getUniversalMetric(mesh)
        s.smoothCurvature = True
        # the default maxEdgeLen = 0 splits edges until maxEdgeSplits (1000) whatever the hole's size
        s.subdivideSettings.maxEdgeLen = step
        mm.fillHoleNicely(mesh, e, s)
    mesh.pack()
    vo = mn.getNumpyVerts(mesh).astype(np.float64)
    fo = mn.getNumpyFaces(mesh.topology).astype(np.int64)
    return vo, fo, f"{len(edges)} holes; maxEdgeLen = mean edge {step:.3g}; float32 coordinates"


def _meshset(v, f):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=f.astype(np.int32)))
    return ms


def meshlab_close(v, f):
    ms = _meshset(v, f)
    ms.meshing_close_holes(maxholesize=100000, refinehole=True)
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64), "maxholesize=100000, refinehole"


def poisson(v, f):
    ms = _meshset(v, f)
    ms.compute_normal_per_vertex()
    ms.generate_surface_reconstruction_screened_poisson(depth=9)
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64), "depth 9, normals per vertex"


def pymeshfix_clean(v, f):
    import pymeshfix

    vo, fo = pymeshfix.clean_from_arrays(np.ascontiguousarray(v, dtype=np.float64),
                                         np.ascontiguousarray(f, dtype=np.int32))
    return np.asarray(vo, dtype=np.float64), np.asarray(fo, dtype=np.int64), ""


def scanmend_local(v, f):
    """scanmend as a user runs it (the default config: ``project.frame = "auto"`` gives a closed mesh a frame per
    hole, ``fill.auto`` fills)."""
    from pipeline.runner import repair
    from stages.types import Scan

    res = repair(Scan(points=v, faces=f))
    vo, fo = res.mesh
    st, why = {}, {}
    for h in res.report["holes"]:
        st[h["status"]] = st.get(h["status"], 0) + 1
        if h["status"] != "filled" and h.get("reason"):
            why[h["reason"]] = why.get(h["reason"], 0) + 1
    note = ", ".join(f"{n} {k}" for k, n in sorted(st.items())) or "no holes detected"
    if why:
        note += " (" + "; ".join(f"{n}× {r}" for r, n in why.items()) + ")"
    return np.asarray(vo, dtype=np.float64), np.asarray(fo, dtype=np.int64), note


# name -> (function, kind); kinds: "baseline", "peer", "ours"
METHODS = {
    "not filled": (not_filled, "baseline"),
    "CGAL refine+fair": (cgal_fair, "peer"),
    "MeshLib fillHoleNicely": (meshlib_nicely, "peer"),
    "MeshLab close holes": (meshlab_close, "peer"),
    "screened Poisson": (poisson, "peer"),
    "pymeshfix": (pymeshfix_clean, "peer"),
    "scanmend": (scanmend_local, "ours"),
}
ALIASES = {"baseline": "not filled", "cgal": "CGAL refine+fair", "meshlib": "MeshLib fillHoleNicely",
           "meshlab": "MeshLab close holes", "poisson": "screened Poisson", "pymeshfix": "pymeshfix",
           "scanmend": "scanmend"}
QUICK_METHODS = ["not filled", "CGAL refine+fair", "MeshLib fillHoleNicely", "pymeshfix"]
# imported once in the parent before the forked runs, so that no method's seconds include its import
IMPORTS = {"CGAL refine+fair": ["CGAL.CGAL_Polyhedron_3", "CGAL.CGAL_Polygon_mesh_processing"],
           "MeshLib fillHoleNicely": ["meshlib.mrmeshpy", "meshlib.mrmeshnumpy"],
           "MeshLab close holes": ["pymeshlab"], "screened Poisson": ["pymeshlab"], "pymeshfix": ["pymeshfix"],
           "scanmend": ["pipeline.runner"]}


def preload(names):
    """Import the selected methods' packages (a missing one makes its method's rows fail, not the run)."""
    import importlib

    for n in names:
        for mod in IMPORTS.get(n, []):
            try:
                importlib.import_module(mod)
            except ImportError:
                pass


# --------------------------------------------------------------------------------------------------------------
# Metrics


def surface_distance(v, f, points):
    """Unsigned distance (K,) from ``points`` (K, 3) to the triangle mesh (v, f), Open3D's raycasting scene."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(v, dtype=np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(f, dtype=np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32))).numpy()


def face_normals(v, f):
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def _edge_faces(f):
    """Undirected edges of the triangles: (sorted keys (3m,), the face of each, key base n)."""
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    n = int(f.max(initial=0)) + 1
    key = np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])
    order = np.argsort(key, kind="stable")
    return key[order], np.tile(np.arange(len(f)), 3)[order], n


def rim_angles(v_cut, f_cut, v_out, f_out):
    """Angles (degrees) between the original face and the patch across each rim edge of the cut mesh.

    A rim edge (a, b) of face (a, b, c) may be split in the output (MeshLib subdivides the rim): the output's
    vertices on the segment ab cut it into sub-edges, and the faces on those sub-edges on the side away from c are
    the patch; the edge's angle is the mean over them. Returns (angles (k,), rim edges with a patch face found,
    rim edges in all)."""
    from scipy.spatial import cKDTree

    rim = boundary_edges(f_cut)  # directed as in their (original) face
    if len(rim) == 0 or len(f_out) == 0:
        return np.array([]), 0, len(rim)
    key_cut, face_cut, n_cut = _edge_faces(f_cut)
    nc = face_normals(v_cut, f_cut)
    key_out, face_out, n_out = _edge_faces(f_out)
    no = face_normals(v_out, f_out)
    tree = cKDTree(v_out)
    tol = 1e-6 * float(np.linalg.norm(np.ptp(v_cut, axis=0)))
    angles = []
    for a, b in rim:
        old = face_cut[np.searchsorted(key_cut, min(a, b) * n_cut + max(a, b))]
        c = [w for w in f_cut[old] if w != a and w != b][0]
        pa, pb = v_cut[a], v_cut[b]
        ab = pb - pa
        L = float(np.linalg.norm(ab))
        near = np.array(tree.query_ball_point(0.5 * (pa + pb), 0.5 * L + tol), dtype=np.int64)
        t = (v_out[near] - pa) @ ab / L ** 2
        off = np.linalg.norm(v_out[near] - pa - t[:, None] * ab, axis=1)
        on = near[off < tol]
        on = on[np.argsort(t[off < tol])]
        side = v_cut[c] - pa
        side = side - (side @ ab) / L ** 2 * ab  # from the edge toward c, in the old face's plane
        got = []
        for u, w in zip(on[:-1], on[1:]):
            k = min(u, w) * n_out + max(u, w)
            lo, hi = np.searchsorted(key_out, k, side="left"), np.searchsorted(key_out, k, side="right")
            for g in face_out[lo:hi]:
                third = [x for x in f_out[g] if x != u and x != w]
                if third and (v_out[third[0]] - pa) @ side < 0:  # across the rim from the old face
                    got.append(float(np.degrees(np.arccos(np.clip(nc[old] @ no[g], -1.0, 1.0)))))
        if got:
            angles.append(float(np.mean(got)))
    return np.array(angles), len(angles), len(rim)


def uncut_rim_angles(case):
    """The same angles in the uncut mesh (the faces the holes removed): what a perfect patch would give."""
    ang, _, _ = rim_angles(case.vertices, case.faces, case.mesh.vertices, case.mesh.faces)
    return ang


def _match(v_from, v_to, tol=None):
    """Index in ``v_to`` of each of ``v_from`` at the same place (within ``tol``, default 1e-6 x the diagonal:
    float32 outputs), -1 where none is."""
    from scipy.spatial import cKDTree

    if len(v_to) == 0:
        return np.full(len(v_from), -1)
    tol = tol if tol is not None else 1e-6 * float(np.linalg.norm(np.ptp(v_from, axis=0)))
    d, i = cKDTree(v_to).query(v_from, distance_upper_bound=tol)
    return np.where(np.isfinite(d), i, -1)


def measure(case, v_out, f_out):
    """Every metric of one output mesh (see the module docstring); lengths as fractions of the diagonal."""
    diag = case.mesh.diagonal
    out = {"loops_before": len(boundary_loops(case.faces))}
    if v_out is None or len(f_out) == 0:
        return {**out, "rms": None}
    f_out = np.asarray(f_out, dtype=np.int64)
    d = surface_distance(v_out, f_out, case.removed)
    hole_of = np.linalg.norm(case.removed[:, None, :] - case.centres[None], axis=2).argmin(axis=1)
    per_hole = [float(np.sqrt(np.mean(d[hole_of == k] ** 2)) / diag) if (hole_of == k).any() else None
                for k in range(case.holes)]
    match = _match(case.vertices, v_out)
    kept = match >= 0
    new = np.ones(len(v_out), bool)
    new[match[kept]] = False
    used = np.zeros(len(v_out), bool)
    used[f_out.ravel()] = True
    new &= used
    patch_err = case.mesh.distance(v_out[new]) if new.any() else np.array([])
    ang, n_ang, n_rim = rim_angles(case.vertices, case.faces, v_out, f_out)
    back = np.full(len(v_out), -1)
    back[match[kept]] = np.flatnonzero(kept)  # output vertex -> cut-mesh vertex
    n = len(case.vertices)

    def tri_keys(t):
        t = np.sort(t, axis=1)
        return (t[:, 0] * n + t[:, 1]) * n + t[:, 2]

    fo = back[f_out]
    faces_kept = float(np.isin(tri_keys(case.faces), tri_keys(fo[(fo >= 0).all(axis=1)])).mean())
    out.update(
        rms=float(np.sqrt(np.mean(d ** 2)) / diag), max=float(d.max() / diag), per_hole_rms=per_hole,
        patch_rms=float(np.sqrt(np.mean(patch_err ** 2)) / diag) if len(patch_err) else None,
        new_vertices=int(new.sum()), kept=float(kept.mean()), faces_kept=faces_kept,
        rim_mean=float(ang.mean()) if len(ang) else None, rim_max=float(ang.max()) if len(ang) else None,
        rim_found=n_ang, rim_edges=n_rim, loops_after=len(boundary_loops(f_out)),
        manifold=bool(edge_manifold(f_out)), faces=int(len(f_out)))
    return out


# --------------------------------------------------------------------------------------------------------------
# Running


def run_method(case, name, *, timeout=TIMEOUT):
    fn, kind = METHODS[name]

    def go():
        warnings.filterwarnings("ignore")
        t = time.perf_counter()
        vo, fo, note = fn(case.vertices.copy(), case.faces.copy())
        return vo, fo, note, time.perf_counter() - t

    row = {"case": case.name, "method": name, "kind": kind, "holes": case.holes,
           "date": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}
    t = time.perf_counter()
    try:
        vo, fo, note, secs = _with_timeout(go, timeout)
    except Exception as err:  # a failed, crashed or timed-out method is a row, not the end of the run
        msg = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
        if isinstance(err, EOFError):
            msg = "crashed (the child process died)"
        row.update(status="failed", note=msg.splitlines()[0][:300], seconds=time.perf_counter() - t)
        row.update(measure(case, None, None))
        return row
    row.update(status="ok", note=note, seconds=secs)
    row.update(measure(case, vo, fo))
    return row


def best_peer(rows, case):
    peers = [r for r in rows if r["case"] == case and r["kind"] == "peer" and r.get("rms") is not None]
    return min(peers, key=lambda r: r["rms"]) if peers else None


def summary(rows):
    """Per method: median and worst RMS / best peer's over the cases, holes left open, non-manifold outputs,
    median seconds per hole."""
    out = []
    for name in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == name]
        ratios = []
        for r in mine:
            b = best_peer(rows, r["case"])
            if b is not None and r.get("rms") is not None:
                ratios.append(r["rms"] / b["rms"])
        ok = [r for r in mine if r.get("rms") is not None]
        out.append({"method": name, "kind": mine[0]["kind"], "cases": len(mine), "failed": len(mine) - len(ok),
                    "median_ratio": float(np.median(ratios)) if ratios else None,
                    "worst_ratio": float(np.max(ratios)) if ratios else None,
                    "open": sum(r["loops_after"] for r in ok), "before": sum(r["loops_before"] for r in ok),
                    "nonmanifold": sum(not r["manifold"] for r in ok),
                    "s_per_hole": float(np.median([r["seconds"] / r["holes"] for r in ok])) if ok else None})
    return out


def fmt(v, p=2):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    if isinstance(v, float):
        return f"{v:.{p}e}" if abs(v) < 1e-2 or abs(v) >= 1e4 else f"{v:.{p + 1}g}"
    return str(v)


def _read_saved(path):
    """What an earlier run saved in the file's last line: {"rows": [...], "full_run": {...} or None}."""
    if Path(path).is_file():
        for line in Path(path).read_text().splitlines():
            if line.startswith(ROWS_MARK):
                return json.loads(line[len(ROWS_MARK):].rsplit(" -->", 1)[0])
    return {"rows": [], "full_run": None}


def _read_rows(path):
    return _read_saved(path)["rows"]


def _run_text(run):
    return (f"{run['date']}, methods {', '.join(run['methods'])} on {', '.join(run['cases'])}: "
            f"{run['seconds']:.0f} s wall-clock on the shared {run['cpus']}-core machine (load average at start "
            f"{run['load'][0]:.2f}, at end {run['load'][1]:.2f})")


def write_markdown(path, cases, rows, run, full_run=None):
    """The results file; ``run`` is this run, ``full_run`` the last run of every method on every case."""
    L = ["# Object-scan fidelity — mesh hole fillers on closed meshes",
         "",
         f"Generated by `benchmarks/fidelity_objects.py` (fixed seeds). Last full run: "
         f"{_run_text(full_run) if full_run else 'none yet'}."
         + ("" if run is full_run else f" This run: {_run_text(run)}; rows of the methods and cases it did not run "
            "are kept from earlier runs (their `date`, UTC)."),
         "",
         "Holes: balls cut from closed meshes (every face touching a ball removed; the removed vertices are the "
         "truth). `RMS`, `max`: distance from the removed vertices to the output surface; `worst hole`: the hole "
         "(numbered as in Cases) with the largest RMS, and that RMS; `patch→truth`: RMS "
         "distance from the output's new vertices to the true surface (the analytic one for the synthetic "
         "objects, the uncut mesh for the scans); all as fractions of the bounding-box diagonal. `rim °`: angle "
         "between the original face and the patch face across each rim edge, mean / max, over the rim edges "
         "where the output still has the edge (or its pieces: a rim edge split in two counts once) with the "
         "original face on one side (`rim found`); the uncut mesh's own angles there are given per case. "
         "`loops`: boundary loops before → after. `kept`: share of the cut mesh's vertices still in the output "
         "at their place (Poisson resurfaces: 0); `faces kept`: share of its faces still in the output (a filler "
         "that flips or splits edges next to the hole changes original faces). `s/hole`: the method's wall-clock "
         "time on the case / holes. "
         f"Every method runs in a forked child, {TIMEOUT} s limit.",
         "",
         "## Summary",
         "",
         "`RMS / best peer`: per case, the method's RMS over the best peer's (CGAL, MeshLib, MeshLab, Poisson, "
         "pymeshfix), median and worst over the cases.",
         "",
         "| method | kind | median RMS / best peer | worst | failed | loops left (of) | non-manifold | median s/hole |",
         "|---|---|---|---|---|---|---|---|"]
    for s in sorted(summary(rows), key=lambda s: (s["median_ratio"] is None, s["median_ratio"] or 0)):
        L.append(f"| {s['method']} | {s['kind']} | {fmt(s['median_ratio'])} | {fmt(s['worst_ratio'])} | "
                 f"{s['failed']}/{s['cases']} | {s['open']} ({s['before']}) | {s['nonmanifold']} | "
                 f"{fmt(s['s_per_hole'])} |")
    L += ["", "Best peer per case: " + "; ".join(
        f"{c.name} {b['method']} ({fmt(b['rms'])})" for c in cases if (b := best_peer(rows, c.name))) + ".", "",
          "## Cases", "",
          "| case | source | vertices | holes (number: ball radius / diagonal) | removed vertices "
          "| uncut rim ° mean / max |",
          "|---|---|---|---|---|---|"]
    for c in cases:
        ang = uncut_rim_angles(c)
        radii = ", ".join(f"{k}: {r / c.mesh.diagonal:.3g}" for k, r in enumerate(c.radii, start=1))
        L.append(f"| {c.name} | {c.source} | {len(c.mesh.vertices)} | {c.holes} ({radii}) | {len(c.removed)} | "
                 f"{ang.mean():.1f} / {ang.max():.1f} |")
    for c in cases:
        mine = [r for r in rows if r["case"] == c.name]
        if not mine:
            continue
        L += ["", f"## {c.name}", "",
              "| method | RMS | max | worst hole (RMS) | patch→truth | rim ° mean / max | rim found | loops | "
              "edge-manifold | kept | faces kept | new vertices | s/hole | date | note |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in sorted(mine, key=lambda r: (r.get("rms") is None, r.get("rms") or 0)):
            if r.get("rms") is None:
                L.append(f"| {r['method']} | {r['status']} | | | | | | | | | | | {r['seconds'] / r['holes']:.2f} | "
                         f"{r['date']} | {r['note'].replace('|', '/')} |")
                continue
            ph = [(x, k) for k, x in enumerate(r["per_hole_rms"], start=1) if x is not None]
            worst = f"{max(ph)[1]} ({fmt(max(ph)[0])})" if ph else "–"
            L.append(f"| {r['method']} | {fmt(r['rms'])} | {fmt(r['max'])} | {worst} | {fmt(r['patch_rms'])} | "
                     f"{fmt(r['rim_mean'])} / {fmt(r['rim_max'])} | {r['rim_found']}/{r['rim_edges']} | "
                     f"{r['loops_before']} → {r['loops_after']} | {'yes' if r['manifold'] else 'no'} | "
                     f"{r['kept']:.3f} | {r['faces_kept']:.3f} | {r['new_vertices']} | "
                     f"{r['seconds'] / r['holes']:.2f} | {r['date']} | "
                     f"{r['note'].replace('|', '/')} |")
    saved = json.dumps({"rows": rows, "full_run": full_run})
    L += ["", f"<!-- rows (JSON, read back by --only): {saved} -->"]
    assert L[-1].startswith(ROWS_MARK)
    Path(path).write_text("\n".join(L) + "\n")


def _names(spec, default):
    if not spec:
        return list(default)
    out = []
    for s in spec.split(","):
        s = s.strip()
        name = ALIASES.get(s.lower(), s)
        if name not in METHODS:
            raise SystemExit(f"unknown method {s!r} (known: {', '.join(ALIASES)})")
        out.append(name)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one small sphere case, the cheapest peers")
    ap.add_argument("--only", default="", help="comma-separated methods: " + ", ".join(ALIASES))
    ap.add_argument("--cases", default="", help="comma-separated case names (default: all)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore")
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    all_cases = build_cases(quick=args.quick)
    cases = all_cases
    if args.cases:
        want = set(args.cases.split(","))
        cases = [c for c in all_cases if c.name in want]
    names = _names(args.only, QUICK_METHODS if args.quick else METHODS)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / RESULTS_NAME
    preload(names)
    ran = {(c.name, n) for c in cases for n in names}
    # a partial run (--only, --cases) keeps the previous rows of what it does not rerun
    partial = bool(args.only or args.cases)
    saved = _read_saved(path)
    rows = [r for r in saved["rows"] if (r["case"], r["method"]) not in ran
            and r["case"] in {c.name for c in all_cases}] if partial else []
    for case in cases:
        print(f"{case.name}: {len(case.vertices)} vertices, {case.holes} holes, {len(case.removed)} removed",
              flush=True)
        for name in names:
            r = run_method(case, name)
            rows.append(r)
            print(f"  {name:<24} rms {fmt(r.get('rms'))}  max {fmt(r.get('max'))}  loops "
                  f"{r['loops_before']}->{r.get('loops_after', '-')}  {r['seconds']:.1f} s  {r['note'][:80]}",
                  flush=True)
    order = {n: k for k, n in enumerate(METHODS)}
    rows.sort(key=lambda r: ([c.name for c in all_cases].index(r["case"]), order.get(r["method"], 99)))
    run = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "methods": names,
           "cases": [c.name for c in cases], "seconds": time.perf_counter() - t0,
           "load": (load0, os.getloadavg()[0]), "cpus": os.cpu_count()}
    write_markdown(path, all_cases, rows, run, full_run=saved["full_run"] if partial else run)
    for s in summary(rows):
        print(f"{s['method']:<24} median RMS/best peer {fmt(s['median_ratio'])}  loops left {s['open']}"
              f"/{s['before']}  s/hole {fmt(s['s_per_hole'])}")
    print(f"wrote {path} in {time.perf_counter() - t0:.0f} s")
    return rows


if __name__ == "__main__":
    main()
