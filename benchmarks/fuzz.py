"""Fuzz the scan loaders and the config parser with hypothesis, for a bounded time per target (issue 9).

Each target mutates a valid seed (byte flips, cuts, insertions, deletions, numbers spliced into the header) or,
for configs, TOML text; the code under test must raise only ``ScanReadError`` (loaders) / ``ConfigError``
(configs) or succeed -- any other exception is a finding, and so is an example that takes longer than
``--hang`` seconds (a watchdog dumps every thread's stack and exits 3 if one never returns).

Run: ``.venv/bin/python benchmarks/fuzz.py [--seconds 60] [--targets ply,ply_ascii,las,laz,xyz,toml]``.
Exit code 0 when nothing was found, 1 otherwise (findings printed, each with a reproducer).  Writes the fuzzing
section of ``benchmarks/results/robustness.md`` (from its marker on; ``bench_robustness.py`` writes what stands
before it); ``--no-write`` only prints.
"""

from __future__ import annotations

import argparse
import datetime
import faulthandler
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import numpy as np  # noqa: E402
from hypothesis import HealthCheck, given, seed, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from pipeline.config import ConfigError, build_pipeline, load_config, parse_setting  # noqa: E402
from stages.load import ScanReadError, read_scan, write_las_points, write_points_ply  # noqa: E402
from results_md import write_from_marker  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "robustness.md"
MARK = "<!-- fuzz -->"  # the fuzzing section of robustness.md starts here (bench_robustness.py writes the rest)

# the bugs the fuzzer found while the loaders were written (2026-12-12), each fixed and now a file of the corpus
# (tests/data/bad/, tests/data/make_bad_corpus.py): a record, not re-measured by a run
FIXED = [
    ("ASCII PLY mesh with a face list of 0 indices (or a row with a token missing, which shifts every later value)",
     "**segfault** in open3d (RPly): the process died",
     "`corrupt PLY: face 0 has 0 vertex indices (at least 3 are needed)`"),
    ("ASCII PLY cloud with a row of 2 or 4 values",
     "silently read shifted: garbage points, one of them uninitialised memory",
     "`corrupt PLY: vertex 1 has 2 values, the header declares 3`"),
    ("PLY header with non-ASCII bytes in a property name",
     "`UnicodeDecodeError` from open3d's tensor reader (internal error)",
     "`bad PLY header (non-ASCII bytes in '...')`"),
    ("LAS header declaring 4 billion VLRs", "**hang**: laspy loops over them past the end of the file",
     "`corrupt LAS header: 4294967280 VLRs and point data at byte 227 do not fit a 5827-byte file`"),
    ("LAZ chunk table declaring 4 billion chunks", "**process abort**: Rust out-of-memory in lazrs",
     "`corrupt LAZ: chunk table of 4026531840 chunks for 200 points`"),
    ("LAZ with a wrong record length",
     "Rust panic (`PanicException`, a BaseException) with a backtrace on stderr",
     "`not a readable LAZ file (decoder panic: capacity overflow)`, stderr silenced"),
    ("config with `type = [1]` or `type = {a = 1}`", "`internal error: TypeError: unhashable type` (exit 1)",
     "`'type' must be a string, got [1]` (exit 2)"),
]


def markdown(rows, findings, args, when, load):
    L = [MARK, "", f"## Fuzzing: `benchmarks/fuzz.py --seconds {args.seconds:g}`", "",
         "The fuzzer is hypothesis-driven. It mutates valid PLY (binary, and ASCII with faces), LAS, LAZ and XYZ seeds "
         "with byte flips, cuts, inserts, deletes and numbers or PLY keywords spliced into the header. For configs it "
         "mutates TOML text and also generates well-formed `[[stage]]` tables whose values are anything TOML can "
         "express (grammar-based), plus `--set` strings. A run may raise only `ScanReadError` or `ConfigError`, and "
         f"an example is a finding if it takes more than {args.hang:g} s. A watchdog dumps the stacks and exits if a C "
         "reader never returns.", "",
         f"Run on {when}, {args.seconds:g} s per target (`toml` is three: mutated TOML, generated tables and `--set` "
         f"strings), load average {load[0]:.2f} before, {load[1]:.2f} after:", "",
         "| target | examples | seconds |", "|---|---|---|"]
    for name, n, secs in rows:
        L.append(f"| {name} | {n:,} | {secs:.0f} |")
    L += ["", f"**{len(findings)} finding{'s' * (len(findings) != 1)}.**"]
    for name, example, text in findings:
        L.append(f"- {name}: `{text.strip().splitlines()[-1][:200]}` (example {example!r:.120})")
    L += ["", "### Findings fixed along the way (historical: the fuzz runs of 2026-12-12, not re-run)", "",
          "Each is now a file in the corpus, `tests/data/bad/`, read by the tests:", "",
          "| input | before | now |", "|---|---|---|"]
    L += [f"| {a} | {b} | {c} |" for a, b, c in FIXED]
    return L

NUMBERS = [b"0", b"1", b"2", b"-1", b"3", b"255", b"65535", b"4294967295", b"18446744073709551616",
           b"99999999999", b"nan", b"inf", b"1e308", b"-0", b"0x10", b" "]
PLY_WORDS = [b"ply", b"format", b"ascii", b"binary_big_endian", b"binary_little_endian", b"element", b"vertex",
             b"face", b"property", b"list", b"uchar", b"int", b"float", b"double", b"end_header", b"\n", b"\r\n",
             b"comment", b"x", b"y", b"z", b"vertex_indices", b"red", b"intensity", b"synthetic"]
TOML_TOKENS = ["[[stage]]", "[stage]", "type", "=", '"', "'", "[", "]", "{", "}", ",", ".", "#", "\n", " ",
               "project", "detect", "fill.biharmonic", "fill", "stitch", "export", "load", "frame", "cell_size",
               "auto", "none", "ring_width", "max_area", "min_area", "min_cells", "max_cells", "formats",
               "spacing_factor", "aggregate", "preview", "true", "false", "nan", "inf", "-inf", "1e999", "-1",
               "0", "3", "0.5", "[0, 0, 1]", "[0, 0, 0]", "[1, 2]", "{a = 1}", "[[1]]", '"x"', "1979-05-27",
               "stage = 1", "stage = []", "stage = [1]", "type = 1", "type = [1]", "type = {a = 1}", "\x00",
               "\ud7ff", "é"]


def _seeds():
    """Valid files to start from: small, with colours/intensity/faces so every reader path is reached."""
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(0, 1, (40, 2)), rng.uniform(0, 0.1, 40)]
    tmp = Path(tempfile.mkdtemp(prefix="scanmend-fuzz-seed-"))
    out = {}
    out["ply"] = write_points_ply(tmp / "a.ply", pts, colors=rng.uniform(0, 1, (40, 3)),
                                  intensity=rng.uniform(0, 100, 40), synthetic=np.zeros(40, np.uint8)).read_bytes()
    head = (b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
            b"element face 2\nproperty list uchar int vertex_indices\nend_header\n")
    out["ply_ascii"] = head + b"0 0 0\n1 0 0\n0 1 0\n1 1 0.5\n0.5 0.5 1\n3 0 1 2\n3 1 3 2\n"
    date = datetime.date(2024, 1, 1)
    out["las"] = write_las_points(tmp / "a.las", pts, colors=rng.uniform(0, 1, (40, 3)), creation_date=date,
                                  synthetic=np.zeros(40, np.uint8)).read_bytes()
    out["laz"] = write_las_points(tmp / "a.laz", pts, creation_date=date).read_bytes()
    out["xyz"] = "".join(f"{a:.6f} {b:.6f} {c:.6f}\n" for a, b, c in pts).encode()
    out["toml"] = (ROOT / "configs" / "default.toml").read_text()
    for p in tmp.iterdir():
        p.unlink()
    tmp.rmdir()
    return out


def mutated_bytes(seed_bytes: bytes, *, words=()):
    n = len(seed_bytes)
    head = seed_bytes.find(b"end_header")
    head = n if head < 0 else head + 11
    pos = st.one_of(st.integers(0, max(head - 1, 0)), st.integers(0, n))  # biased to the header
    splice = st.sampled_from(NUMBERS + list(words))
    op = st.one_of(
        st.tuples(st.just("flip"), pos, st.integers(0, 255)),
        st.tuples(st.just("cut"), st.integers(0, n)),
        st.tuples(st.just("ins"), pos, st.binary(min_size=1, max_size=16)),
        st.tuples(st.just("del"), pos, st.integers(1, 64)),
        st.tuples(st.just("splice"), pos, st.integers(0, 12), splice),
    )

    def apply(ops):
        b = bytearray(seed_bytes)
        for o in ops:
            if o[0] == "flip" and b:
                b[min(o[1], len(b) - 1)] = o[2]
            elif o[0] == "cut":
                del b[o[1]:]
            elif o[0] == "ins":
                b[o[1]:o[1]] = o[2]
            elif o[0] == "del":
                del b[o[1]:o[1] + o[2]]
            elif o[0] == "splice":
                b[o[1]:o[1] + o[2]] = o[3]
        return bytes(b)

    return st.lists(op, min_size=1, max_size=6).map(apply)


def mutated_toml(text: str):
    lines = text.splitlines(keepends=True)
    op = st.one_of(
        st.tuples(st.just("drop"), st.integers(0, len(lines))),
        st.tuples(st.just("ins"), st.integers(0, len(text)), st.sampled_from(TOML_TOKENS)),
        st.tuples(st.just("line"), st.integers(0, len(lines)),
                  st.lists(st.sampled_from(TOML_TOKENS), min_size=1, max_size=5).map(" ".join)),
        st.tuples(st.just("del"), st.integers(0, len(text)), st.integers(1, 20)),
    )

    def apply(ops):
        t = text
        for o in ops:
            if o[0] == "drop":
                ls = t.splitlines(keepends=True)
                if ls:
                    del ls[min(o[1], len(ls) - 1)]
                t = "".join(ls)
            elif o[0] == "ins":
                t = t[:o[1]] + o[2] + t[o[1]:]
            elif o[0] == "line":
                ls = t.splitlines(keepends=True)
                ls.insert(min(o[1], len(ls)), o[2] + "\n")
                t = "".join(ls)
            elif o[0] == "del":
                t = t[:o[1]] + t[o[1] + o[2]:]
        return t

    return st.one_of(st.lists(op, min_size=1, max_size=6).map(apply), st.text(max_size=200))


def _toml_value(v) -> str:
    """A TOML literal for a Python value (strings as JSON strings: TOML basic strings accept their escapes)."""
    import json
    import math

    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")) if not math.isfinite(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):  # raw non-ASCII (JSON's surrogate pairs are no TOML escape), control chars escaped
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (datetime.date, datetime.datetime)):
        return v.isoformat()
    raise TypeError(type(v))


def _toml_key(k: str) -> str:
    import json
    import re

    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k, ensure_ascii=False).replace("\x7f", "\\u007f")


def toml_tables():
    """Well-formed TOML: [[stage]] tables whose types and values are anything TOML can say (grammar-based)."""
    from pipeline.registry import STAGES

    option_names = sorted({o.name for c in STAGES.values() for o in c.options})
    scalar = st.one_of(st.integers(-2**70, 2**70), st.floats(), st.booleans(), st.text(max_size=8),
                       st.sampled_from(["auto", "none", "x", "z", "ply", "mean", "fill"] + sorted(STAGES)),
                       st.dates())
    value = st.recursive(scalar, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                          st.dictionaries(st.text(max_size=5), inner, max_size=3)),
                         max_leaves=8)
    table = st.fixed_dictionaries(
        {"type": st.one_of(st.sampled_from(sorted(STAGES)), value)},
        optional={k: value for k in option_names[:12]}) | st.dictionaries(
        st.one_of(st.sampled_from(option_names + ["type"]), st.text(max_size=6)), value, max_size=4)

    def render(tables):
        return "".join("[[stage]]\n" + "".join(f"{_toml_key(k)} = {_toml_value(v)}\n" for k, v in t.items())
                       for t in tables)

    return st.lists(table, max_size=7).map(render)


class Finding(Exception):
    pass


def run_target(name, strategy, check, seconds, hang, findings, tmpdir):
    """Run ``check(example)`` on examples of ``strategy`` for ``seconds``, in chunks of fresh seeds."""
    end = time.monotonic() + seconds
    count = [0]
    seen = set()

    def one(example):
        count[0] += 1
        # the example being run, kept where a crash (segfault in a C reader) leaves it for a reproducer
        crash = Path(tempfile.gettempdir()) / f"scanmend-fuzz-last-{name}"
        crash.write_bytes(example if isinstance(example, bytes) else example.encode("utf-8", "surrogatepass"))
        t = time.monotonic()
        faulthandler.dump_traceback_later(max(10 * hang, 30), exit=True)  # a C-level hang: stacks, exit
        try:
            check(example)
        except (ScanReadError, ConfigError):
            pass
        except (KeyboardInterrupt, SystemExit):
            raise
        except BaseException as exc:  # anything else is a finding (a Rust panic is a BaseException)
            key = (type(exc).__name__, traceback.extract_tb(exc.__traceback__)[-1][:3])
            if key not in seen:
                seen.add(key)
                findings.append((name, example, "".join(traceback.format_exception(exc))))
                print(f"--- finding in {name}: {type(exc).__name__}: {str(exc)[:200]} (example {example!r:.200})",
                      flush=True)
        finally:
            faulthandler.cancel_dump_traceback_later()
        took = time.monotonic() - t
        if took > hang:
            findings.append((name, example, f"took {took:.1f} s (hang threshold {hang} s)"))

    chunk = 0
    while time.monotonic() < end:
        test = settings(max_examples=100, deadline=None, database=None, derandomize=False,
                        suppress_health_check=list(HealthCheck))(given(strategy)(one))
        seed(chunk)(test)()
        chunk += 1
    return count[0]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="per target")
    ap.add_argument("--hang", type=float, default=5.0, help="an example slower than this is a finding")
    ap.add_argument("--targets", default="ply,ply_ascii,las,laz,xyz,toml")
    ap.add_argument("--no-write", action="store_true", help=f"print only, leave {OUT.name} alone")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    load0 = os.getloadavg()[0]
    faulthandler.enable()
    seeds = _seeds()
    tmpdir = Path(tempfile.mkdtemp(prefix="scanmend-fuzz-"))
    findings = []
    words = {"ply": PLY_WORDS, "ply_ascii": PLY_WORDS}

    def loader(ext):
        path = tmpdir / f"f.{ext}"

        def check(data):
            path.write_bytes(data)
            scan = read_scan(path)
            assert np.isfinite(scan.points).all() and scan.n_points >= 3
        return check

    def config_check(text):
        path = tmpdir / "c.toml"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        build_pipeline(load_config(path), source=str(path))

    def setting_check(text):
        key, value = parse_setting(text)
        build_pipeline([], settings={key: value})

    rows = []
    for name in args.targets.split(","):
        t0 = time.monotonic()
        if name == "toml":
            n = run_target(name, mutated_toml(seeds["toml"]), config_check, args.seconds, args.hang, findings,
                           tmpdir)
            n += run_target("toml_tables", toml_tables(), config_check, args.seconds, args.hang, findings, tmpdir)
            n += run_target("set", st.text(max_size=40).map(lambda s: "detect." + s), setting_check,
                            min(10.0, args.seconds), args.hang, findings, tmpdir)
        else:
            ext = "ply" if name.startswith("ply") else name
            n = run_target(name, mutated_bytes(seeds[name], words=words.get(name, ())), loader(ext),
                           args.seconds, args.hang, findings, tmpdir)
        rows.append((name, n, time.monotonic() - t0))
        print(f"{name}: {n} examples in {rows[-1][2]:.0f} s, findings so far {len(findings)}", flush=True)
    for p in tmpdir.iterdir():
        p.unlink()
    tmpdir.rmdir()
    for name, example, text in findings:
        print(f"\n=== finding in {name}: example {example!r:.400}\n{text}")
    print(f"\n{len(findings)} finding(s)")
    if not args.no_write:
        write_from_marker(str(args.out), markdown(rows, findings, args, when, (load0, os.getloadavg()[0])), MARK)
        print(f"wrote the fuzzing section of {args.out}")
    return 1 if findings else 0


if __name__ == "__main__":
    sys.exit(main())
