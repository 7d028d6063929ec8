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
