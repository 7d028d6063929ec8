"""Scan I/O speed (issue 16): every format scanmend writes or reads, at 10 M points, read back and written.

Each format is written by the public writers (``write_points_ply``, ``write_mesh``, ``write_las_points``) and read
by ``read_scan``, in fresh worker processes: one writes the file ``--repeat`` times (best kept), another reads it
``--repeat`` times. The first read of that process includes the lazy imports it triggers (open3d, plyfile, trimesh):
what ``scanmend repair`` pays for its one read; the column "open3d imported" tells whether that read loaded open3d.

* points: a georeferenced cloud (coordinates near (5e5, 4e6, 100), float64), with normals, colours, ushort-valued
  intensity and the ``synthetic`` mark: ``points.ply`` (binary), ``points.las``, ``points.laz``; and
  ``points_ascii.ply``, an ASCII PLY as other tools write it (``%.6f`` coordinates; written by this script, read only).
* meshes: a grid of about ``--points`` vertices (two triangles per cell) with vertex colours: ``mesh.ply``,
  ``mesh.glb`` (written only: scanmend writes GLB, it does not read it), ``mesh.obj``, ``mesh.stl``.

Run: ``.venv/bin/python benchmarks/bench_io.py [--points 1e7] [--repeat 3] [--only ply,glb]``. Writes
``benchmarks/results/io.md`` up to its baseline section. ``--baseline LABEL`` measures the code on ``PYTHONPATH``
(e.g. a ``git worktree`` of an older commit: ``PYTHONPATH=/tmp/io_before .venv/bin/python benchmarks/bench_io.py
--baseline "before issue 16"``) and writes the baseline section instead, which later runs keep and compare with.
``--no-write`` only prints. The machine is shared: say its load, compare runs made in the same conditions.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if not os.environ.get("PYTHONPATH"):  # a PYTHONPATH names the code to measure (e.g. an older worktree)
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from results_md import write_before_marker, write_from_marker  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "io.md"
BASELINE_MARK = "<!-- baseline -->"  # ``--baseline`` writes the section from this marker on
BUDGET = 150.0  # seconds: a write or read that has taken this long in all is not repeated further

# (case, file name, what the writer is, read too)
CASES = [
    ("ply", "points.ply", "write_points_ply (double xyz, normals, rgb, intensity, synthetic)", True),
    ("ply_ascii", "points_ascii.ply", "ASCII PLY of another tool (float xyz, rgb, ushort intensity)", True),
    ("las", "points.las", "write_las_points (format 2, synthetic extra dimension)", True),
    ("laz", "points.laz", "write_las_points, compressed", True),
    ("mesh_ply", "mesh.ply", "write_mesh, double vertices, rgb", True),
    ("glb", "mesh.glb", "write_mesh, glTF 2.0 binary with COLOR_0", False),
    ("obj", "mesh.obj", "write_mesh", True),
    ("stl", "mesh.stl", "write_mesh (binary)", True),
]
HEADER = ("| case | file | points | faces | MB | write s | read s (first, with imports) | read s (best) "
          "| open3d imported | points sha1 | runs (write / read) |")
RULE = "|---|---|---|---|---|---|---|---|---|---|---|"


# --- data ------------------------------------------------------------------------------------------------------

def cloud(n):
    import numpy as np

    rng = np.random.default_rng(16)
    p = np.empty((n, 3))
    p[:, 0] = 5e5 + rng.uniform(0, 300, n)
    p[:, 1] = 4e6 + rng.uniform(0, 300, n)
    p[:, 2] = 100 + 2 * np.sin(p[:, 0] / 30) + rng.normal(0, 0.01, n)
    p = np.round(p / 0.001) * 0.001  # on the LAS grid: every format holds the same points
    nr = rng.normal(size=(n, 3))
    nr /= np.linalg.norm(nr, axis=1, keepdims=True)
    colors = rng.integers(0, 256, (n, 3)) / 255.0
    intensity = rng.integers(0, 65536, n).astype(np.float64)
    synthetic = (rng.uniform(size=n) < 0.05).astype(np.uint8)
    return p, nr, colors, intensity, synthetic


def grid_mesh(n):
    import numpy as np

    k = max(int(round(n ** 0.5)), 2)
    x, y = np.meshgrid(np.linspace(0, 300, k), np.linspace(0, 300, k))
    v = np.c_[5e5 + x.ravel(), 4e6 + y.ravel(), 100 + 2 * np.sin(x.ravel() / 30)]
    i = np.arange(k * k).reshape(k, k)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    f = np.concatenate([np.c_[a, b, d], np.c_[a, d, c]])
    colors = np.random.default_rng(16).integers(0, 256, (len(v), 3)) / 255.0
    return v, f, colors


def write_ascii_ply(path, n):
    """An ASCII PLY as other tools write one: float coordinates, uchar colours, ushort intensity."""
    import numpy as np

    p, _, colors, intensity, _ = cloud(n)
    c = np.rint(colors * 255).astype(int)
    head = (f"ply\nformat ascii 1.0\ncomment bench_io\nelement vertex {n}\nproperty float x\nproperty float y\n"
            "property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
            "property ushort intensity\nend_header\n")
    with open(path, "w") as fh:
        fh.write(head)
        step = 1_000_000
        for s in range(0, n, step):
            rows = zip(p[s:s + step].tolist(), c[s:s + step].tolist(), intensity[s:s + step].astype(int).tolist())
            fh.write("".join(f"{x:.6f} {y:.6f} {z:.6f} {r} {g} {b} {i}\n" for (x, y, z), (r, g, b), i in rows))


# --- the worker: one process per (case, op) ------------------------------------------------------------------

def _write(case, path, n):
    from stages.load import write_las_points, write_mesh, write_points_ply

    if case in ("ply", "las", "laz"):
        p, nr, colors, intensity, synthetic = cloud(n)
        if case == "ply":
            return (lambda: write_points_ply(path, p, normals=nr, colors=colors, intensity=intensity,
                                             synthetic=synthetic)), n, 0
        import datetime as dt
        return (lambda: write_las_points(path, p, colors=colors, intensity=intensity, synthetic=synthetic,
                                         creation_date=dt.date(2024, 1, 1))), n, 0
    v, f, colors = grid_mesh(n)
    return (lambda: write_mesh(path, v, f, colors=None if case == "stl" else colors)), len(v), len(f)


def worker(case, op, path, n, repeat):
    path = Path(path)
    times = []
    out = {}
    if op == "write":
        if case == "ply_ascii":
            t0 = time.perf_counter()
            write_ascii_ply(path, n)
            return {"times": [time.perf_counter() - t0], "bytes": path.stat().st_size, "prepared": True}
        fn, n_written, faces = _write(case, path, n)
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
            if sum(times) > BUDGET:
                break
        return {"times": times, "bytes": path.stat().st_size, "n": n_written, "faces": faces}
    from stages.load import read_scan

    for k in range(repeat):
        t0 = time.perf_counter()
        s = read_scan(path)
        times.append(time.perf_counter() - t0)
        if k == 0:
            out["open3d"] = "open3d" in sys.modules
            out["n"] = int(s.n_points)
            out["faces"] = 0 if s.faces is None else int(len(s.faces))
            out["sha1"] = hashlib.sha1(s.points.tobytes()).hexdigest()[:10]
            out["attrs"] = [a for a in ("colors", "normals", "intensity", "synthetic") if getattr(s, a) is not None]
        del s
        if sum(times) > BUDGET:
            break
    out["times"] = times
    return out


def run_worker(code, case, op, path, n, repeat):
    env = dict(os.environ, PYTHONPATH=str(code))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps([case, op, str(path), n, repeat])]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"{case} {op} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


# --- the table ---------------------------------------------------------------------------------------------------

def _load():
    return " / ".join(f"{x:.2f}" for x in os.getloadavg())


def _commit(code):
    try:
        sha = subprocess.run(["git", "-C", str(code), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(code), "status", "--porcelain", "--", "stages/load"],
                               capture_output=True, text=True).stdout.strip()
        return sha + (" with the working tree's stages/load/ changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def measure(code, names, n, repeat):
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_io_") as tmp:
        for case, fname, what, readable in CASES:
            if case not in names:
                continue
            path = Path(tmp) / fname
            load0 = _load()
            w = run_worker(code, case, "write", path, n, repeat)
            r = run_worker(code, case, "read", path, n, repeat) if readable else None
            row = {"case": case, "file": fname, "what": what, "mb": w["bytes"] / 1e6,
                   "write": None if w.get("prepared") else min(w["times"]), "write_all": w["times"],
                   "n": w.get("n", n), "faces": w.get("faces", 0), "load": f"{load0} -> {_load()}"}
            if r:
                row.update(read_first=r["times"][0], read=min(r["times"]), read_all=r["times"], n=r["n"],
                           faces=r["faces"], open3d=r["open3d"], sha1=r["sha1"], attrs=r["attrs"])
            rows.append(row)
            print(json.dumps(row), flush=True)
            path.unlink(missing_ok=True)
    return rows


def _f(x, fmt="{:.2f}"):
    return "–" if x is None else fmt.format(x)


def table(rows, n):
    lines = [HEADER, RULE]
    for r in rows:
        lines.append(f"| {r['case']} | `{r['file']}` | {r['n']} | {r['faces']} | {r['mb']:.0f} "
                     f"| {_f(r['write'])} | {_f(r.get('read_first'))} | {_f(r.get('read'))} "
                     f"| {'–' if 'open3d' not in r else ('yes' if r['open3d'] else 'no')} | {r.get('sha1', '–')} "
                     f"| {'–' if r['write'] is None else len(r['write_all'])} / {len(r.get('read_all', ()))} |")
    return lines


def parse_table(text):
    """The rows of the first table of ``text``: case -> {write, read} seconds (None where '–')."""
    out = {}
    for line in text.splitlines():
        m = re.match(r"^\| (\w+) \| `[^`]+` \| \d+ \| [^|]+ \| [\d.]+ \| ([\d.–]+) \| [\d.–]+ \| ([\d.–]+) \|",
                     line)
        if m:
            val = lambda s: None if s == "–" else float(s)  # noqa: E731
            out[m.group(1)] = {"write": val(m.group(2)), "read": val(m.group(3))}
    return out


def comparison(rows, base):
    lines = ["| case | write s before | write s now | write now/before | read s before | read s now "
             "| read now/before |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        b = base.get(r["case"])
        if not b:
            continue
        ratio = lambda now, was: "–" if now is None or not was else f"{now / was:.2f}"  # noqa: E731
        lines.append(f"| {r['case']} | {_f(b['write'])} | {_f(r['write'])} | {ratio(r['write'], b['write'])} "
                     f"| {_f(b['read'])} | {_f(r.get('read'))} | {ratio(r.get('read'), b['read'])} |")
    return lines


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=float, default=1e7)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--only", default="", help="comma-separated cases: " + ", ".join(c[0] for c in CASES))
    ap.add_argument("--baseline", default="", metavar="LABEL", help="write the baseline section, labelled so")
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(*json.loads(args.worker))))
        return
    n = int(args.points)
    names = [c for c in args.only.split(",") if c] or [c[0] for c in CASES]
    code = Path(os.environ.get("PYTHONPATH", "").split(os.pathsep)[0] or ROOT).resolve()
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    load_before = _load()
    rows = measure(code, names, n, args.repeat)
    note = (f"Code: {_commit(code)}. Run on {when}; load average (1 / 5 / 15 min) {load_before} before, {_load()} "
            f"after (2 cores shared with other jobs: compare runs made in the same conditions). "
            f"Machine: {os.cpu_count()} cores, Python {platform.python_version()}, {platform.platform()}. "
            f"Seconds are the best of {args.repeat} runs (fewer once a case has taken {BUDGET:.0f} s), in a fresh "
            "worker process per write and per read.")
    body = table(rows, n)
    for line in body:
        print(line)
    if args.no_write:
        return
    if args.baseline:
        write_from_marker(str(OUT), [BASELINE_MARK, "", f"## Baseline: {args.baseline}", "", note, "", *body],
                          BASELINE_MARK)
        return
    old = OUT.read_text() if OUT.exists() else ""
    base = parse_table(old[old.index(BASELINE_MARK):]) if BASELINE_MARK in old else {}
    lines = ["# Scan I/O speed (`benchmarks/bench_io.py`)", "",
             f"{n} points per case (meshes: a grid of about as many vertices, two triangles per cell). " + note, "",
             *body, "",
             "Cases: " + "; ".join(f"{c} = {w}" for c, _, w, _ in CASES if c in names) + ".", ""]
    if base:
        lines += ["## Now against the baseline", "", *comparison(rows, base), ""]
    write_before_marker(str(OUT), lines, BASELINE_MARK)


if __name__ == "__main__":
    main()
