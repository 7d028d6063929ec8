"""The robustness corpus: bad scan files, bad configs and hard-but-valid scans (issue 9).

Deterministic (fixed seeds, no clock): ``python tests/data/make_bad_corpus.py [OUTDIR]`` writes the small files
into OUTDIR (default ``tests/data/bad``); ``tests/test_robustness.py`` calls :func:`make_corpus` into a tmp dir.

* :data:`BAD_SCANS` -- ``name -> (file name, expected cause)``: ``read_scan`` must raise ScanReadError whose
  message is exactly ``f"{path}: {cause}"`` (a cause ending in ``...`` is a prefix: the rest quotes the library).
* :data:`BAD_CONFIGS` -- ``name -> (file name, expected message after "{path}: ")``.
* :func:`make_runtime_only` -- what git cannot hold: a directory named ``x.ply`` and a file without read
  permission.
* :data:`HARD_SCANS` / :func:`hard_scan` -- hard but valid scans, built in memory (``Scan`` objects).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from stages.types import Scan  # noqa: E402

__all__ = ["BAD_SCANS", "BAD_CONFIGS", "HARD_SCANS", "make_corpus", "make_runtime_only", "hard_scan",
           "raw_ply", "dome", "jittered_grid"]

_N = 200  # points in the small scans the bad files are cut from

BAD_SCANS = {
    "empty": ("empty.ply", "file is empty"),
    "zero_points": ("zero_points.ply", "0 points, at least 3 are needed"),
    "one_point": ("one_point.ply", "1 point, at least 3 are needed"),
    "two_points": ("two_points.ply", "2 points, at least 3 are needed"),
    "two_points_xyz": ("two_points.xyz", "2 points, at least 3 are needed"),
    "truncated_ply": ("truncated.ply",
                      "truncated PLY: header declares 200 vertex (4800 bytes) but only 2400 bytes follow"),
    "truncated_ascii_ply": ("truncated_ascii.ply",
                            "truncated PLY: header declares 200 vertex (200 lines) but only 100 follow"),
    "lying_header_more": ("lying_header_more.ply",
                          "truncated PLY: header declares 400 vertex (9600 bytes) but only 4800 bytes follow"),
    "lying_header_fewer": ("lying_header_fewer.ply",
                           "PLY header declares 100 vertex (2400 bytes) but 4800 bytes follow"),
    "truncated_las": ("truncated.las",
                      "truncated LAS: header declares 200 points (5827 bytes) but the file has 5295 bytes"),
    "truncated_las_record": ("truncated_at_record.las",
                             "truncated LAS: header declares 200 points (5827 bytes) but the file has 5547 bytes"),
    "truncated_las_header": ("truncated_header.las", "not a readable LAS/LAZ file (File is to small to be a valid LAS)"),
    "truncated_laz": ("truncated.laz", "not a readable LAS/LAZ file (IoError: failed to fill whole buffer)"),
    "random_ply": ("random.ply", "not a PLY file (missing 'ply' magic line)"),
    "random_las": ("random.las", "not a readable LAS/LAZ file (Invalid file signature ..."),
    "random_e57": ("random.e57", "not a readable E57 file (checksum mismatch, file is corrupted (ErrorBadChecksum))"),
    "random_xyz": ("random.xyz", "no points (unreadable or empty XYZ)"),
    "nan_some": ("nan_some.ply", "3 of 200 points have NaN or infinite coordinates"),
    "nan_all": ("nan_all.ply", "200 of 200 points have NaN or infinite coordinates"),
    "inf_some": ("inf_some.ply", "2 of 200 points have NaN or infinite coordinates"),
    "nan_xyz": ("nan.xyz", "1 of 4 points have NaN or infinite coordinates"),
    # found by benchmarks/fuzz.py: each crashed, hung or silently misread before its fix
    "ascii_row_short": ("ascii_row_short.ply", "corrupt PLY: vertex 1 has 2 values, the header declares 3"),
    "ascii_row_long": ("ascii_row_long.ply", "corrupt PLY: vertex 1 has 4 values, the header declares 3"),
    "mesh_empty_face": ("mesh_empty_face.ply", "corrupt PLY: face 0 has 0 vertex indices (at least 3 are needed)"),
    "mesh_face_out_of_range": ("mesh_face_out_of_range.ply",
                               "corrupt PLY: face 1 references vertex 99 but there are 5 vertices"),
    "binary_mesh_short_face": ("binary_mesh_short_face.ply",
                               "corrupt PLY: face 1 has 2 vertex indices (at least 3 are needed)"),
    "non_ascii_header": ("non_ascii_header.ply", "bad PLY header (non-ASCII bytes in 'property double x\ufffd')"),
    "las_vlr_count": ("vlr_count.las",
                      "corrupt LAS header: 4294967280 VLRs and point data at byte 227 do not fit a 5827-byte file"),
    "laz_chunk_table": ("chunk_table.laz", "corrupt LAZ: chunk table of 4026531840 chunks for 200 points"),
    "laz_record_length": ("record_length.laz", "not a readable LAZ file (decoder panic: capacity overflow)"),
    "unsupported_ext": ("scan.foo", "unsupported extension '.foo' (supported: .e57, .las, .laz, .obj, .off, .pcd, "
                                    ".ply, .pts, .stl, .xyz)"),
}

BAD_CONFIGS = {
    "unknown_stage": ("unknown_stage.toml", '[[stage]]\ntype = "fill.biharmnic"\n',
                      "[[stage]] #1: unknown stage 'fill.biharmnic' (did you mean 'fill.biharmonic'?)"),
    "misspelt_key": ("misspelt_key.toml", '[[stage]]\ntype = "detect"\nring_widht = 2\n',
                     "[[stage]] #1: detect: unknown option 'ring_widht' (did you mean 'ring_width'?)"),
    "wrong_type": ("wrong_type.toml", '[[stage]]\ntype = "detect"\nring_width = "three"\n',
                   "[[stage]] #1: detect: option 'ring_width' must be an integer, got 'three'"),
    "out_of_range": ("out_of_range.toml", '[[stage]]\ntype = "project"\nspacing_factor = 100\n',
                     "[[stage]] #1: project: option 'spacing_factor' must be <= 20, got 100"),
    "negative_area": ("negative_area.toml", '[[stage]]\ntype = "detect"\nmax_area = -1\n',
                      "[[stage]] #1: detect: option 'max_area' must be > 0, got -1 (or \"none\")"),
    "empty_stage_list": ("empty_stage_list.toml", "# nothing but a comment\n", "no stages (add [[stage]] tables)"),
    "empty_stage_array": ("empty_stage_array.toml", "stage = []\n", "no stages (add [[stage]] tables)"),
    "not_toml": ("not_toml.toml", "[[stage]\ntype = \n", "invalid TOML: ..."),
}


def jittered_grid(n, spacing, *, seed=0, jitter=0.3):
    """(n*n, 2) sites of a jittered grid (as tests/conftest.py)."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.arange(n), np.arange(n)), -1).reshape(-1, 2) * spacing
    return g + rng.uniform(-jitter, jitter, g.shape) * spacing


def dome(x, y):
    return 0.5 * np.exp(-((x - 0.8) ** 2 + (y - 0.8) ** 2) / 0.25)


def raw_ply(points, *, declared=None, ascii=False) -> bytes:
    """PLY bytes written by hand (the writers refuse NaN, and a lying header needs a free count)."""
    p = np.asarray(points, dtype="<f8").reshape(-1, 3)
    n = len(p) if declared is None else declared
    fmt = "ascii" if ascii else "binary_little_endian"
    head = (f"ply\nformat {fmt} 1.0\nelement vertex {n}\nproperty double x\nproperty double y\n"
            "property double z\nend_header\n").encode()
    if ascii:
        return head + "".join(f"{a!r} {b!r} {c!r}\n" for a, b, c in p.tolist()).encode()
    return head + p.tobytes()


def head_len(ply: bytes) -> int:
    return ply.index(b"end_header\n") + len(b"end_header\n")


def _points(n=_N, seed=0):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 1, (n, 2))
    return np.c_[xy, 0.1 * np.sin(3 * xy[:, 0]) + 0.05 * xy[:, 1]]


def make_corpus(outdir) -> dict:
    """Write every bad scan and config into ``outdir``; returns ``{name: (path, expected cause)}`` for scans and
    ``{name: (path, expected message)}`` for configs, merged (config names are those of BAD_CONFIGS)."""
    from stages.load import write_las_points

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(9)
    pts = _points()
    files = {}

    def put(name, data):
        path = out / BAD_SCANS[name][0]
        path.write_bytes(data)
        files[name] = (path, BAD_SCANS[name][1])

    put("empty", b"")
    put("zero_points", raw_ply(pts[:0]))
    put("one_point", raw_ply(pts[:1]))
    put("two_points", raw_ply(pts[:2]))
    put("two_points_xyz", b"0 0 0\n1 0 0\n")
    full = raw_ply(pts)
    head = len(full) - pts.nbytes
    put("truncated_ply", full[:head + pts.nbytes // 2])
    full_ascii = raw_ply(pts, ascii=True)
    lines = full_ascii.split(b"\n")
    put("truncated_ascii_ply", b"\n".join(lines[:7 + 100]) + b"\n")  # 7 header lines, 100 of 200 rows
    put("lying_header_more", raw_ply(pts, declared=2 * _N))
    put("lying_header_fewer", raw_ply(pts, declared=_N // 2))
    las_path = write_las_points(out / ".full.las", pts, creation_date=__import__("datetime").date(2024, 1, 1))
    las = las_path.read_bytes()
    las_path.unlink()
    put("truncated_las", las[:-532])  # cut inside a record
    put("truncated_las_record", las[:-10 * 28])  # cut at a record boundary: laspy alone reads 190 points
    put("truncated_las_header", las[:200])
    laz_path = write_las_points(out / ".full.laz", pts, creation_date=__import__("datetime").date(2024, 1, 1))
    laz = laz_path.read_bytes()
    laz_path.unlink()
    put("truncated_laz", laz[:len(laz) // 2])
    put("random_ply", rng.bytes(3000))
    put("random_las", rng.bytes(3000))
    put("random_e57", rng.bytes(3000))
    put("random_xyz", rng.bytes(3000))
    p = pts.copy()
    p[[3, 50, 199], [2, 0, 1]] = np.nan
    put("nan_some", raw_ply(p))
    put("nan_all", raw_ply(np.full_like(pts, np.nan)))
    p = pts.copy()
    p[7, 0], p[8, 2] = np.inf, -np.inf
    put("inf_some", raw_ply(p))
    put("nan_xyz", b"0 0 0\n1 0 0\n0 1 nan\n1 1 1\n")
    put("unsupported_ext", b"1 2 3\n")
    head = b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    put("ascii_row_short", head + b"0 0 0\n1 000\n0 1 0\n1 1 0.5\n")  # open3d read it shifted: garbage points
    put("ascii_row_long", head + b"0 0 0\n1 0 0 7\n0 1 0\n1 1 0.5\n")
    mesh = (b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
            b"element face 2\nproperty list uchar int vertex_indices\nend_header\n"
            b"0 0 0\n1 0 0\n0 1 0\n1 1 0.5\n0.5 0.5 1\n")
    put("mesh_empty_face", mesh + b"0\n3 0 1 2\n")  # open3d segfaulted
    put("mesh_face_out_of_range", mesh + b"3 0 1 2\n3 1 3 99\n")
    bhead = (b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
             b"property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n")
    tri = np.array([3], "u1").tobytes() + np.array([0, 1, 2], "<i4").tobytes()
    short = np.array([2], "u1").tobytes() + np.array([0, 1], "<i4").tobytes()
    put("binary_mesh_short_face", bhead + np.eye(3, dtype="<f4").tobytes() + tri + short + tri)
    put("non_ascii_header", full[:head_len(full)].replace(b"property double x\n", b"property double x\x92\n")
        + full[head_len(full):])  # open3d raised UnicodeDecodeError from its property names
    b = bytearray(las)
    b[100:104] = (0xFFFFFFF0).to_bytes(4, "little")  # laspy looped over 4 billion VLRs: a hang
    put("las_vlr_count", bytes(b))
    b = bytearray(laz)
    offset = int.from_bytes(laz[96:100], "little")
    table = int.from_bytes(laz[offset:offset + 8], "little", signed=True)
    b[table + 4:table + 8] = (0xF0000000).to_bytes(4, "little")  # lazrs aborted the process (out of memory)
    put("laz_chunk_table", bytes(b))
    # benchmarks/fuzz.py's LAZ seed (40 points), its record length byte changed and 4 bytes inserted before the
    # end: lazrs panicked (Rust "capacity overflow", a BaseException in Python, with a backtrace on stderr)
    r0 = np.random.default_rng(0)
    seed_pts = np.c_[r0.uniform(0, 1, (40, 2)), r0.uniform(0, 0.1, 40)]
    seed_path = write_las_points(out / ".seed.laz", seed_pts, creation_date=__import__("datetime").date(2024, 1, 1))
    b = bytearray(seed_path.read_bytes())
    seed_path.unlink()
    b[105] = 0xBA
    b[-4:-4] = b"\xe7\xae\x83p"
    put("laz_record_length", bytes(b))
    for name, (fname, text, msg) in BAD_CONFIGS.items():
        path = out / fname
        path.write_text(text)
        files[name] = (path, msg)
    return files


def make_runtime_only(outdir) -> dict:
    """A directory named ``x.ply`` and (unless root, who reads anything) a file without read permission."""
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    d = out / "x.ply"
    d.mkdir(exist_ok=True)
    files = {"directory": (d, "is a directory")}
    u = out / "unreadable.ply"
    u.write_bytes(raw_ply(_points()))
    u.chmod(0)
    files["unreadable"] = (u, "permission denied")
    return files


# --- hard but valid scans ------------------------------------------------------------------------------------


def _scan_from(xy, surface, keep=None, offset=(0.0, 0.0, 0.0)):
    if keep is not None:
        xy = xy[keep]
    return Scan(points=np.c_[xy, surface(xy[:, 0], xy[:, 1])] + np.asarray(offset, dtype=float))


ONE_CELL_GRID = {"frame": "z", "cell_size": 0.048}  # project options under which one_cell_holes has 1-cell holes


def hard_scan(name) -> Scan:
    """One of :data:`HARD_SCANS`, built in memory."""
    xy = jittered_grid(100, 0.016)  # 1.6 x 1.6, cell ~0.048
    r = lambda cx, cy: np.hypot(xy[:, 0] - cx, xy[:, 1] - cy)  # noqa: E731
    if name == "flat_no_holes":
        return _scan_from(xy, lambda x, y: 0 * x + 2.0)
    if name == "duplicated_points":
        s = _scan_from(xy, dome, r(0.8, 0.8) > 0.2)
        return Scan(points=np.concatenate([s.points, s.points]))
    if name == "georeferenced":
        return _scan_from(xy, dome, r(0.8, 0.8) > 0.2, offset=(1e7, 1e7, 312.0))
    if name == "unshifted":
        return _scan_from(xy, dome, r(0.8, 0.8) > 0.2)
    if name == "sphere":
        v = np.random.default_rng(0).normal(size=(20000, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        return Scan(points=v[v[:, 0] < 0.8])  # a closed object with a cap cut off
    if name == "hole_near_border":  # a disc whose edge is one cell from the footprint's edge
        return _scan_from(xy, dome, r(0.3, 0.8) > 0.2)
    if name == "notch_in_border":  # a disc cut through the edge: a bay of the outside, not a hole
        return _scan_from(xy, dome, r(0.0, 0.8) > 0.3)
    if name == "hole_90_percent":  # a square hole over 90 % of the footprint, a thin frame of data around it
        inner = np.max(np.abs(xy - 0.792), axis=1) < 0.76
        return _scan_from(xy, dome, ~inner)
    if name == "one_cell_holes":  # ~49 holes of exactly one cell of the grid of ONE_CELL_GRID: its points removed
        from stages.project import Project

        full = _scan_from(xy, dome)
        keep = np.ones(len(xy), dtype=bool)
        for _ in range(10):  # the grid follows the scan's median: remove, re-grid, until the grid stays put
            field = Project(**ONE_CELL_GRID).run(_scan_from(xy, dome, keep))
            h, (x0, y0) = field.cell_size, field.grid_origin
            local = field.frame.to_local(full.points)
            ix = ((local[:, 0] - x0) / h).astype(np.int64)  # as bin_heights does
            iy = ((local[:, 1] - y0) / h).astype(np.int64)
            pick = np.isin(ix, np.linspace(4, field.shape[1] - 5, 7).astype(int)) & \
                np.isin(iy, np.linspace(4, field.shape[0] - 5, 7).astype(int))
            if np.array_equal(~pick, keep):
                break
            keep = ~pick
        return _scan_from(xy, dome, keep)
    if name == "elongated_hole":  # 1.2 long, 0.06 wide
        keep = ~((np.abs(xy[:, 1] - 0.8) < 0.03) & (np.abs(xy[:, 0] - 0.8) < 0.6))
        return _scan_from(xy, dome, keep)
    if name == "tiny_holes_5000":
        return tiny_holes(5000)
    raise KeyError(name)


def tiny_holes(count, *, seed=0) -> Scan:
    """A plane-ish scan with ``count`` holes of a few cells each: one hole per block of a regular lattice."""
    side = int(np.ceil(np.sqrt(count)))
    spacing = 0.01
    per = 10  # points per block side; a hole removes a disc of radius 2.6 spacings in each block (always an empty cell)
    xy = jittered_grid(side * per, spacing, seed=seed)
    block = np.floor((xy + 0.5 * spacing) / (per * spacing)).astype(np.int64)
    centre = (block + 0.5) * per * spacing - 0.5 * spacing
    bid = block[:, 1] * side + block[:, 0]
    cut = (np.hypot(*(xy - centre).T) < 2.6 * spacing) & (bid < count) & (block.max(axis=1) < side)
    keep = ~cut
    return _scan_from(xy, lambda x, y: 0.05 * np.sin(2 * x) * np.cos(3 * y), keep)


HARD_SCANS = ("flat_no_holes", "duplicated_points", "georeferenced", "sphere", "hole_near_border",
              "notch_in_border", "hole_90_percent", "one_cell_holes", "elongated_hole", "tiny_holes_5000")


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "bad"
    made = make_corpus(target)
    print(f"{len(made)} files in {target}")
