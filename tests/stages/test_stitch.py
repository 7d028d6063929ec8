"""The 3D stitch's checks before a patch joins an object's mesh (``stages/stitch.py``): the reasons a patch is left
out, on a two-sheet mesh where they can be built by hand."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from scipy.spatial import cKDTree

from stages.stitch import _clashes, _FaceIndex, patch_intersects


def two_sheets(gap=0.5):
    """Two parallel 5 x 5-vertex unit-spaced sheets, z = 0 and z = ``gap``: (points (50, 3), faces (64, 3))."""
    x, y = np.meshgrid(np.arange(5.0), np.arange(5.0))
    sheet = np.c_[x.ravel(), y.ravel(), np.zeros(25)]
    points = np.r_[sheet, sheet + [0.0, 0.0, gap]]
    quads = [(r * 5 + c, r * 5 + c + 1, (r + 1) * 5 + c + 1, (r + 1) * 5 + c) for r in range(4) for c in range(4)]
    faces = [f for a, b, c, d in quads for f in ((a, b, c), (a, c, d))]
    faces = np.array(faces + [tuple(v + 25 for v in f) for f in faces], dtype=np.int64)
    return points, faces


def test_a_patch_is_left_out_when_it_reaches_another_part_or_cuts_the_surface():
    points, faces = two_sheets()
    tree, original = cKDTree(points), _FaceIndex(points, faces)
    # a "hole" on the lower sheet: rim the 4 vertices round (2, 2), its neighbourhood the lower sheet alone
    rim = np.array([7, 8, 13, 12])
    site = SimpleNamespace(indices=np.arange(25), rim=rim)
    # a patch of one new point in the lower sheet's plane, fanned to the rim: it joins
    tri = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    flat = np.array([[1.5, 1.5, 0.0]])
    assert _clashes(tree, original, points, flat, tri, site, 1.0) is None
    # a new point within half an edge of the upper sheet's vertex, which is outside the neighbourhood
    near_upper = np.array([[2.0, 2.0, 0.3]])
    assert _clashes(tree, original, points, near_upper, tri, site, 1.0) == "pass through another part of the surface"
    # a face from a rim vertex to one new point above the sheet and one below: clear of other parts (the whole
    # mesh is its neighbourhood) but through the lower sheet's faces next to the rim
    site_all = SimpleNamespace(indices=np.arange(50), rim=rim)
    through = np.array([[2.3, 1.9, 0.2], [2.3, 2.3, -0.2]])
    rim_far = np.array([6, 8, 18, 16])
    site_far = SimpleNamespace(indices=np.arange(50), rim=rim_far)
    assert _clashes(tree, original, points, through, np.array([[0, 4, 5]]), site_far, 1.0) == \
        "cut through the surface around it"
    assert _clashes(tree, original, points, flat, tri, site_all, 1.0) is None


def test_patch_intersects_ignores_faces_sharing_a_vertex():
    points, faces = two_sheets()
    old = _FaceIndex(points, faces[:32])  # the lower sheet
    # a face from a lower-sheet vertex up through the air: touches the sheet only at its own vertex
    pts = np.r_[points, [[2.5, 2.5, 1.0], [3.0, 1.0, 1.0]]]
    assert not patch_intersects(pts, np.array([[12, 50, 51]]), old)
    # a face that dips through the sheet between vertices it does not share
    pts = np.r_[points, [[1.5, 1.5, 1.0], [2.5, 1.5, -1.0], [2.0, 2.7, -1.0]]]
    assert patch_intersects(pts, np.array([[50, 51, 52]]), old)


class _Plane:
    """z = a x over the frame, with its gradient (the patch surface of :func:`stages.stitch._refine_steep`)."""

    def __init__(self, a):
        self.a = a

    def __call__(self, xy):
        return self.a * xy[:, 0]

    def gradient(self, xy):
        return np.c_[np.full(len(xy), self.a), np.zeros(len(xy))]


def _patch_on(a, edge=1.0):
    from stages.stitch import close_loop

    t = np.linspace(0, 2 * np.pi, 41)[:-1]
    rim_xy = 4.0 * np.c_[np.cos(t), np.sin(t)]
    x, y = np.meshgrid(np.arange(-3.5, 4.0, edge), np.arange(-3.5, 4.0, edge))
    xy = np.c_[x.ravel(), y.ravel()]
    xy = xy[np.hypot(xy[:, 0], xy[:, 1]) < 3.6]
    surface = _Plane(a)
    return rim_xy, surface(rim_xy), xy, surface(xy), surface.gradient(xy), close_loop(rim_xy, xy), surface


def _longest_3d(rim_xy, rim_z, xy, z, tri):
    p = np.r_[np.c_[rim_xy, rim_z], np.c_[xy, z]]
    e = [np.linalg.norm(p[tri[:, i]] - p[tri[:, (i + 1) % 3]], axis=1) for i in range(3)]
    return np.max(e, axis=0)


def test_a_steep_patch_is_refined_where_its_faces_are_long_on_the_surface():
    from stages.stitch import REFINE_EDGE, _refine_steep

    # flat: every face is short already, nothing changes
    rim_xy, rim_z, xy, z, g, tri, surface = _patch_on(0.0)
    out = _refine_steep(rim_xy, rim_z, xy, z, g, tri, surface, 1.0)
    assert np.array_equal(out[0], xy) and np.array_equal(out[3], tri)
    # z = 2.5 x (68 degrees): sites a unit apart over the plane lie 2.7 apart along x on the surface
    rim_xy, rim_z, xy, z, g, tri, surface = _patch_on(2.5)
    before = _longest_3d(rim_xy, rim_z, xy, z, tri)
    nxy, nz, ng, ntri = _refine_steep(rim_xy, rim_z, xy, z, g, tri, surface, 1.0)
    after = _longest_3d(rim_xy, rim_z, nxy, nz, ntri)
    assert (before > REFINE_EDGE).mean() > 0.5 and len(nxy) > len(xy)
    assert np.array_equal(nxy[:len(xy)], xy) and np.allclose(nz, 2.5 * nxy[:, 0]) and np.allclose(ng[:, 0], 2.5)
    # measured: 83 % of the faces longer than 1.8 rim edges before, none after (44 sites -> 366)
    assert (after > REFINE_EDGE).mean() < 0.1 and after.max() < before.max()
