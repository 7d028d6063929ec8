"""Every file of benchmarks/results/ is written by a script of benchmarks/ that ``run_all.py`` (``make bench``) runs,
and so is every section of it: each heading, table header and marker line of a results file must be text that one
of its writers writes (a string or f-string template of the script, its ``{...}`` parts matching anything).  A
section added by hand to a results file has no writer and fails here; so does a results file no script writes."""

from __future__ import annotations

import ast
import importlib.util
import re
from functools import lru_cache
from pathlib import Path

import pytest

from tests.conftest import REPO

BENCH = REPO / "benchmarks"
RESULTS = BENCH / "results"
HELPERS = {"run_all.py", "results_md.py"}  # not writers themselves
WILD = object()
TABLE_RULE = re.compile(r"^\|(\s*:?-+:?\s*\|)+\s*$")


def _pieces(node):
    """The text a string expression writes, as literal parts and WILD (a formatted or non-literal part); None if
    ``node`` is not a string expression."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return [node.value]
    if isinstance(node, ast.JoinedStr):
        return [v.value if isinstance(v, ast.Constant) else WILD for v in node.values]
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
        left, right = _pieces(node.left), _pieces(node.right)
        if left is None and right is None:
            return None
        return (left or [WILD]) + (right or [WILD])
    return None


def _lines(pieces):
    """Split a template into line templates (lists of literal parts and WILD)."""
    out, cur = [], []
    for p in pieces:
        if p is WILD:
            cur.append(WILD)
            continue
        parts = p.split("\n")
        cur.append(parts[0])
        for part in parts[1:]:
            out.append(cur)
            cur = [part]
    out.append(cur)
    return [[p for p in line if p != ""] for line in out]


class Script:
    def __init__(self, path: Path):
        self.path = path
        tree = ast.parse(path.read_text(), filename=str(path))
        self.constants = set()
        self.templates = []  # (compiled regex, literal text of the line, number of wildcards)
        seen = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                self.constants.add(node.value)
            pieces = _pieces(node)
            if pieces is None:
                continue
            for line in _lines(pieces):
                if not line or line[0] is WILD:
                    continue
                key = tuple("\0" if p is WILD else p for p in line)
                if key in seen:
                    continue
                seen.add(key)
                rx = "".join("(.*?)" if p is WILD else re.escape(p) for p in line)
                literal = "".join(p for p in line if p is not WILD)
                self.templates.append((re.compile(rx + r"\s*"), literal, sum(p is WILD for p in line)))

    def writes_file(self, name: str) -> bool:
        return any(c == name or c.endswith("/" + name) for c in self.constants)

    def writes_line(self, line: str) -> bool:
        """``line`` is written by one of this script's templates.  A template whose only literal text is the
        markup (``## {name}``, ``| {a} | {b} |``) counts only if what it fills in is a string of the script."""
        for rx, literal, n_wild in self.templates:
            m = rx.fullmatch(line)
            if not m:
                continue
            if n_wild == 0 or re.sub(r"[#|\s]", "", literal):
                return True
            if all(g.strip() in self.constants for g in m.groups()):
                return True
        return False


@lru_cache(maxsize=None)
def scripts():
    return {p.name: Script(p) for p in sorted(BENCH.glob("*.py")) if p.name not in HELPERS}


def run_all_scripts():
    spec = importlib.util.spec_from_file_location("run_all", BENCH / "run_all.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return {args[0] for args in mod.BENCHMARKS.values()}


def writers(name: str):
    return [s for s in scripts().values() if s.writes_file(name)]


def sections(text: str):
    """The lines of a results file that a writer must account for: headings, table headers, marker comments."""
    lines = text.splitlines()
    out = []
    for k, line in enumerate(lines):
        if line.startswith("#") or line.startswith("<!--"):
            out.append(line)
        elif line.startswith("|") and k + 1 < len(lines) and TABLE_RULE.match(lines[k + 1]):
            out.append(line)
    return out


def unwritten(text: str, ws) -> list[str]:
    return [line for line in sections(text) if not any(w.writes_line(line) for w in ws)]


RESULT_FILES = sorted(p for p in RESULTS.iterdir() if p.is_file())


def test_there_are_results():
    assert any(p.suffix == ".md" for p in RESULT_FILES)


@pytest.mark.parametrize("path", RESULT_FILES, ids=lambda p: p.name)
def test_results_file_has_a_writer_run_by_make_bench(path):
    ws = writers(path.name)
    assert ws, f"no script in benchmarks/ writes results/{path.name}"
    run = run_all_scripts()
    missing = [w.path.name for w in ws if w.path.name not in run]
    assert not missing, f"results/{path.name} is written by {missing}, which benchmarks/run_all.py does not run"


@pytest.mark.parametrize("path", [p for p in RESULT_FILES if p.suffix == ".md"], ids=lambda p: p.name)
def test_every_section_of_a_results_file_has_a_writer(path):
    ws = writers(path.name)
    assert ws, f"no script in benchmarks/ writes results/{path.name}"
    bad = unwritten(path.read_text(), ws)
    assert not bad, (f"results/{path.name}: no writer ({', '.join(w.path.name for w in ws)}) writes these lines "
                     "(hand-added sections? make the script write them, or move them to a historical note the "
                     "script writes):\n" + "\n".join(bad))


def test_run_all_runs_only_existing_scripts():
    for name in run_all_scripts():
        assert (BENCH / name).is_file(), name


def test_a_hand_added_section_or_table_fails():
    path = RESULTS / "batch.md"
    ws = writers(path.name)
    text = path.read_text()
    assert not unwritten(text, ws)
    added = text + "\n## Notes from a later run\n\nfaster now.\n"
    assert unwritten(added, ws) == ["## Notes from a later run"]
    table = text + "\n| scans | seconds |\n|---|---|\n| 16 | 9.0 |\n"
    assert unwritten(table, ws) == ["| scans | seconds |"]
    # a heading only the markup of a template matches (fidelity.py's "## {case.name}") needs a case the script has
    fid = RESULTS / "fidelity.md"
    fws = writers(fid.name)
    assert not unwritten("## franke_ps\n", fws)
    assert unwritten("## my own case\n", fws) == ["## my own case"]
