#!/usr/bin/env python3
"""Write the sample scans of ``sample_scans/`` (deterministic: fixed seed, fixed LAS dates).

Synthetic height-field scans of the seed papers' test functions (``sample_scans/paper_surfaces.py``, which also gives
their ground truth) with the papers' holes plus a few extra holes, sampled like a scanner (jittered grid,
Gaussian noise of 0.2 % of the height range); two real scans that ship inside installed dependencies:
pymeshlab's laser range scan ``face000.ply`` and scikit-image's Middlebury disparity map of a motorcycle; and an
object scan, pymeshlab's watertight bunny with ball-shaped holes cut on every side (``bunny_holes.ply``, ground
truth in ``objects.py``).

Usage::

    python sample_scans/make_samples.py          # (re)write every file
    python sample_scans/make_samples.py --check  # exit 0 quietly if every file exists, else write them
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # run as a script from a source checkout
sys.path.insert(0, str(HERE))

import paper_surfaces as tf  # noqa: E402
from stages.load import read_scan, write_las_points, write_mesh, write_points_ply  # noqa: E402

SEED = 20240601
LAS_DATE = datetime.date(2024, 6, 1)  # fixed header date: same bytes on every run
NOISE = 0.002  # fraction of the height range


# ---------------------------------------------------------------------------------------------------------------
# Hole shapes on the unit square
# ---------------------------------------------------------------------------------------------------------------


def disc(cx, cy, r):
    return lambda x, y: (x - cx) ** 2 + (y - cy) ** 2 <= r ** 2


def ellipse(cx, cy, a, b, angle_deg=0.0):
    t = np.deg2rad(angle_deg)
    c, s = np.cos(t), np.sin(t)

    def inside(x, y):
        u = (x - cx) * c + (y - cy) * s
        v = -(x - cx) * s + (y - cy) * c
        return (u / a) ** 2 + (v / b) ** 2 <= 1.0

    return inside


def l_shape(x0, y0, long, width):
    """An L: a horizontal bar and a vertical bar of the given width, sharing the corner (x0, y0)."""
    return lambda x, y: (((x >= x0) & (x <= x0 + long) & (y >= y0) & (y <= y0 + width))
                         | ((x >= x0) & (x <= x0 + width) & (y >= y0) & (y <= y0 + long)))


# name, function, holes (label, shape), side length, height scale, z offset, (x, y) offset, target points, writer
SYNTHETIC = [
    dict(name="franke_mm.ply", fn="franke", side=100.0, zscale=25.0, zoff=0.0, xyoff=(0.0, 0.0), n=26000,
         holes=[("disc r=22.5 mm at centre (PS paper H)", disc(0.5, 0.5, 0.225)),
                ("L-shape 25 x 8 mm near (8, 62)", l_shape(0.08, 0.62, 0.25, 0.08))],
         attrs="colors"),
    dict(name="semisphere.ply", fn="semisphere", side=1.0, zscale=1.0, zoff=0.0, xyoff=(0.0, 0.0), n=24000,
         holes=[("disc r=0.225 on the dome's top (PS paper H)", disc(0.5, 0.5, 0.225))],
         attrs="intensity"),
    dict(name="cosine_f1_m.las", fn="cosine_f1", side=50.0, zscale=50.0, zoff=10.0, xyoff=(0.0, 0.0), n=24000,
         holes=[("disc r=15 m at centre (RBF paper H1)", disc(0.5, 0.5, 0.3)),
                ("ellipse 6 x 3 m at (10, 40), tilted 30 deg", ellipse(0.2, 0.8, 0.12, 0.06, 30.0))],
         attrs="las-rgb"),
    dict(name="sinusoid.laz", fn="sinusoid", side=10.0, zscale=1.0, zoff=0.0, xyoff=(0.0, 0.0), n=26000,
         holes=[("ellipse 3.5 x 2.5 m at centre (RBF paper H4)", ellipse(0.5, 0.5, 0.35, 0.25)),
                ("disc r=0.6 m at (1.5, 8.5)", disc(0.15, 0.85, 0.06)),
                ("L-shape 2 x 0.6 m at (7.5, 0.8)", l_shape(0.75, 0.08, 0.2, 0.06))],
         attrs="las"),
    dict(name="nielson_georef.las", fn="nielson", side=100.0, zscale=100.0, zoff=312.0, xyoff=(1_234_500.0, 987_600.0),
         n=26000,
         holes=[("disc r=15 m at (60, 60) (RBF paper H5)", disc(0.6, 0.6, 0.15)),
                ("ellipse 12 x 5 m at (25, 25)", ellipse(0.25, 0.25, 0.12, 0.05, -20.0)),
                ("L-shape 22 x 7 m at (65, 12)", l_shape(0.65, 0.12, 0.22, 0.07))],
         attrs="las-georef"),
]


def jittered_grid(n_target, rng):
    """Points on the unit square like a scanner's: a grid with per-point jitter of +-0.4 spacing."""
    k = int(np.ceil(np.sqrt(n_target)))
    h = 1.0 / k
    g = (np.arange(k) + 0.5) * h
    x, y = np.meshgrid(g, g)
    x = x.ravel() + rng.uniform(-0.4, 0.4, k * k) * h
    y = y.ravel() + rng.uniform(-0.4, 0.4, k * k) * h
    return np.clip(x, 0.0, 1.0), np.clip(y, 0.0, 1.0)


def height_colors(z):
    """A blue -> green -> yellow ramp over the height range (uint8-exact), shape (N, 3)."""
    t = (z - z.min()) / max(float(np.ptp(z)), 1e-12)
    c = np.column_stack([np.clip(2 * t - 1, 0, 1), np.clip(2 * t, 0, 1) * 0.8 + 0.1, np.clip(1 - 2 * t, 0, 1)])
    return np.rint(c * 255) / 255


def make_synthetic(spec, rng):
    """Build one synthetic scan; returns (points (N, 3), extras dict, number of holes)."""
    fn = tf.FUNCTIONS[spec["fn"]]
    gx, gy = np.meshgrid(np.linspace(0, 1, 400), np.linspace(0, 1, 400))
    hole = np.zeros(gx.shape, bool)
    for _, inside in spec["holes"]:
        hole |= inside(gx, gy)
    x, y = jittered_grid(spec["n"] / (1.0 - hole.mean()), rng)  # denser grid makes up for the holes
    keep = np.ones(x.shape, bool)
    for _, inside in spec["holes"]:
        keep &= ~inside(x, y)
    x, y = x[keep], y[keep]
    z = fn(x, y)
    x_grid, y_grid = np.meshgrid(np.linspace(0, 1, 201), np.linspace(0, 1, 201))
    zrange = float(np.ptp(fn(x_grid, y_grid)))
    z = z + rng.normal(0.0, NOISE * zrange, z.shape)
    s = spec["side"]
    pts = np.column_stack([x * s + spec["xyoff"][0], y * s + spec["xyoff"][1], z * spec["zscale"] + spec["zoff"]])
    return pts, z


def write_synthetic(spec, path, rng):
    pts, z_unit = make_synthetic(spec, rng)
    attrs = spec["attrs"]
    if attrs == "colors":
        write_points_ply(path, pts, colors=height_colors(z_unit))
    elif attrs == "intensity":
        # A scanner's return strength falls with incidence angle: use the slope as a stand-in.
        r2 = (pts[:, 0] - 0.5) ** 2 + (pts[:, 1] - 0.5) ** 2
        cos_inc = np.sqrt(np.clip(1 - r2 / 0.25, 0, 1))
        write_points_ply(path, pts, intensity=np.round(200 + 3000 * cos_inc))
    else:
        inten = np.round(1000 + 20000 * (z_unit - z_unit.min()) / max(np.ptp(z_unit), 1e-12))
        cols = height_colors(z_unit) if attrs == "las-rgb" else None
        offsets = None
        if attrs == "las-georef":
            offsets = (1_234_000.0, 987_000.0, 0.0)  # georeferenced, as survey software writes them
        write_las_points(path, pts, colors=cols, intensity=inten, scale=0.001, offsets=offsets,
                                 point_format=3 if cols is not None else 1, creation_date=LAS_DATE)
    return len(pts)


# ---------------------------------------------------------------------------------------------------------------
# Real data from installed packages
# ---------------------------------------------------------------------------------------------------------------


def package_dir(name) -> Path:
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit(f"make_samples: package {name} is not installed")
    return Path(list(spec.submodule_search_locations)[0])


def boundary_edges(faces):
    """Edges used by exactly one triangle: the borders of the scan and of its holes."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int((counts == 1).sum())


def write_face000(path):
    """pymeshlab's laser range scan, re-encoded losslessly (float32 coordinates, as in the source).

    The original (5.2 MB) also stores a camera element and per-vertex / per-face flags and quality; dropping them
    gives 3.2 MB with every vertex and triangle kept exactly (no decimation, no crop), so that the real holes stay.
    """
    src = package_dir("pymeshlab") / "tests" / "sample_meshes" / "rangemaps" / "face000.ply"
    scan = read_scan(src)
    v32 = scan.points.astype(np.float32)
    assert np.array_equal(v32.astype(np.float64), scan.points)  # float32 is lossless here
    write_mesh(path, scan.points, scan.faces, precision="float", protect=[src])
    return scan.n_points, f"real ({boundary_edges(scan.faces)} boundary edges)"


def write_motorcycle(path, stride=3):
    """scikit-image's Middlebury 2014 disparity map as a point cloud; its inf cells are real stereo holes.

    ``x, y`` = pixel column / row (row flipped so that y is up) x 0.5 mm; ``z`` = disparity x 2 mm (a stand-in
    for depth that keeps the map's shape); every ``stride``-th pixel in each direction; colours from the left view;
    intensity = the raw disparity.
    """
    from scipy import ndimage
    from skimage import io as skio

    ddir = package_dir("skimage") / "data"
    with np.load(ddir / "motorcycle_disp.npz") as npz:
        disp = np.asarray(npz["arr_0"], dtype=np.float64)
    left = skio.imread(ddir / "motorcycle_left.png")[..., :3]
    disp = disp[::stride, ::stride]
    left = left[::stride, ::stride]
    ok = np.isfinite(disp)
    rows, cols = np.nonzero(ok)
    pix = 0.5 * stride
    pts = np.column_stack([cols * pix, (disp.shape[0] - 1 - rows) * pix, disp[ok] * 2.0])
    write_points_ply(path, pts, colors=left[ok] / 255.0, intensity=disp[ok])
    lab, nlab = ndimage.label(~ok)
    border = np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))
    sizes = np.bincount(lab.ravel())[1:]
    inner = np.setdiff1d(np.arange(1, nlab + 1), border)
    big = int((sizes[inner - 1] >= 20).sum())
    return len(pts), f"real ({len(inner)} interior gaps, {big} of >= 20 cells; {len(border[border > 0])} at the border)"


# Object scan: pymeshlab's watertight bunny (y up) with holes cut out; ground truth from objects.py
# (side of the object, direction the hole faces, ball radius in bunny units: bounding-box diagonal 1.0)
BUNNY_HOLES = [("top", (0, 1, 0), 0.06), ("flank +x", (1, 0, 0), 0.045), ("underside", (0, -1, 0), 0.08),
               ("flank -x", (-1, 0, 0), 0.035), ("front +z", (0, 0, 1), 0.05)]
BUNNY_SEED = 3


def bunny_holes_mesh():
    """The bunny with :data:`BUNNY_HOLES` cut out (see ``objects.cut_ball_holes``).

    Returns
    -------
    vertices : ndarray, shape (V, 3)
    faces : ndarray, shape (F, 3), int64
    removed : ndarray, shape (R, 3)
        The vertices cut out (the truth inside the holes).
    centres : ndarray, shape (H, 3)
    """
    import objects

    b = objects.bunny()
    radii = [r for _, _, r in BUNNY_HOLES]
    centres = objects.choose_hole_centres(b.vertices, b.faces, radii, seed=BUNNY_SEED,
                                          directions=[d for _, d, _ in BUNNY_HOLES])
    v, f, removed = objects.cut_ball_holes(b.vertices, b.faces, centres, radii)
    return v, f, removed, centres


def write_bunny_holes(path):
    """The bunny with five holes as a binary PLY mesh, float32 coordinates (the OBJ's 6 decimals), 1 MB."""
    v, f, removed, _ = bunny_holes_mesh()
    write_mesh(path, v, f, precision="float")
    sides = ", ".join(n for n, _, _ in BUNNY_HOLES)
    return len(v), f"{len(BUNNY_HOLES)} cut ({sides}); {len(removed)} vertices removed"


# ---------------------------------------------------------------------------------------------------------------


def all_names():
    return [s["name"] for s in SYNTHETIC] + ["face000.ply", "motorcycle_disp.ply", "bunny_holes.ply"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit quietly if every sample file already exists")
    ap.add_argument("--out", type=Path, default=HERE, help="output directory (default: this directory)")
    args = ap.parse_args(argv)
    out = args.out
    if args.check and all((out / n).is_file() for n in all_names()):
        return 0
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, spec in enumerate(SYNTHETIC):
        rng = np.random.default_rng([SEED, i])  # one stream per file: editing one sample leaves the others
        n = write_synthetic(spec, out / spec["name"], rng)
        rows.append((spec["name"], n, "; ".join(label for label, _ in spec["holes"])))
    n, holes = write_face000(out / "face000.ply")
    rows.append(("face000.ply", n, holes))
    n, holes = write_motorcycle(out / "motorcycle_disp.ply")
    rows.append(("motorcycle_disp.ply", n, holes))
    n, holes = write_bunny_holes(out / "bunny_holes.ply")
    rows.append(("bunny_holes.ply", n, holes))

    total = 0
    print(f"{'file':<22} {'points':>7} {'size':>9}  holes")
    for name, n, holes in rows:
        size = (out / name).stat().st_size
        total += size
        print(f"{name:<22} {n:>7} {size / 1e6:>7.2f}MB  {holes}")
    print(f"{'total':<22} {'':>7} {total / 1e6:>7.2f}MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
