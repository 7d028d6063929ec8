"""Which scans a batch repairs and where each one's outputs go: discovery, the job list, the hashes that tell
whether a scan or its config changed."""

from __future__ import annotations

import fnmatch
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

from stages.load import SUPPORTED_EXTENSIONS

from pipeline import __version__


def find_scans(input_dir, pattern: str | None = None, *, recursive: bool = False, exclude=()) -> list[Path]:
    """Scans under ``input_dir``, sorted by relative path.

    ``pattern`` (case-insensitive ``fnmatch``) is matched against the file name, or against the path relative to
    ``input_dir`` when it contains ``/``; without it every extension ``load`` supports is taken. Hidden files and
    folders (names starting with ``.``, e.g. the temporary files of an interrupted write) and the folders in
    ``exclude`` (the output folder, when it lies inside ``input_dir``) are left out.
    """
    root = Path(input_dir)
    excluded = [Path(e).resolve() for e in exclude]
    pat = pattern.lower() if pattern else None
    found = []
    walker = os.walk(root) if recursive else [(str(root), [], [p.name for p in root.iterdir()])]
    for dirpath, dirnames, filenames in walker:
        dirnames[:] = sorted(d for d in dirnames if not d.startswith(".")
                             and (Path(dirpath) / d).resolve() not in excluded)
        for name in filenames:
            path = Path(dirpath) / name
            if name.startswith(".") or not path.is_file():
                continue
            rel = path.relative_to(root).as_posix().lower()
            if pat is None:
                ok = path.suffix.lower() in SUPPORTED_EXTENSIONS
            else:
                ok = fnmatch.fnmatchcase(rel if "/" in pat else name.lower(), pat)
            if ok:
                found.append(path)
    return sorted(found, key=lambda p: p.relative_to(root).as_posix())


@dataclass
class Job:
    """One scan of the batch (plain data: it is shipped to a worker)."""

    rel: str          # input path relative to INPUT_DIR (posix): the manifest key
    src: str          # absolute input path
    root: str         # absolute OUTDIR
    outdir: str       # absolute output folder of this scan (OUTDIR mirrored)
    stem: str
    targets: list     # predicted outputs, relative to OUTDIR (posix)
    prior: dict | None = None  # last manifest entry of this scan, for --resume


def plan_jobs(scans, input_dir, outdir, pipe) -> list[Job]:
    """Mirror the folder structure; scans that share a stem in one folder get ``<stem>_<ext>`` stems."""
    input_dir, outdir = Path(input_dir).resolve(), Path(outdir).resolve()
    by_folder: dict = {}
    for s in scans:
        rel = Path(s).resolve().relative_to(input_dir)
        by_folder.setdefault((rel.parent, rel.stem.lower()), []).append(rel)
    jobs = []
    for s in scans:
        rel = Path(s).resolve().relative_to(input_dir)
        clash = len(by_folder[(rel.parent, rel.stem.lower())]) > 1
        stem = f"{rel.stem}_{rel.suffix.lstrip('.').lower()}" if clash else rel.stem
        out = outdir / rel.parent
        fmt = rel.suffix.lower().lstrip(".")
        targets = [p.relative_to(outdir).as_posix() for p in pipe["export"].outputs(out, stem, fmt)]
        jobs.append(Job(rel=rel.as_posix(), src=str(input_dir / rel), root=str(outdir), outdir=str(out),
                        stem=stem, targets=targets))
    return jobs


def config_hash(pipe) -> str:
    """sha256 of the validated pipeline (every option, defaults included) and the scanmend version."""
    text = json.dumps({"version": __version__, "stages": pipe.describe()}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def file_digest(path) -> tuple[int, str]:
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
            size += len(chunk)
    return size, h.hexdigest()


def glob_escape(text):
    import glob

    return glob.escape(text)
