"""``OUTDIR/manifest.jsonl``: one line per scan and run, appended with fsync after the scan's outputs are written,
and read back by ``--resume``."""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

from .jobs import Job, glob_escape

MANIFEST = "manifest.jsonl"

DONE = ("repaired", "skipped")  # manifest states whose outputs are complete


def read_manifest(path) -> list[dict]:
    """Every well-formed line of a manifest; a torn or garbled line (a run killed mid-write) is ignored."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return []
    out = []
    for line in data.split(b"\n"):
        if not line.strip():
            continue
        try:
            entry = json.loads(line)
        except (ValueError, UnicodeDecodeError):
            continue
        if isinstance(entry, dict) and "input" in entry:
            out.append(entry)
    return out


def latest_entries(path) -> dict[str, dict]:
    """The last manifest line of each input (the manifest is append-only; later runs win)."""
    return {e["input"]: e for e in read_manifest(path)}


class ManifestWriter:
    """Appends one JSON line per scan, flushed and fsynced; a torn last line left by a kill is cut off first."""

    def __init__(self, path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        new = not self.path.exists()
        self._f = open(self.path, "ab")
        size = self._f.seek(0, os.SEEK_END)
        if size:
            with open(self.path, "rb") as r:
                r.seek(max(0, size - 1))
                if r.read(1) != b"\n":  # torn tail: drop it
                    r.seek(0)
                    data = r.read()
                    self._f.truncate(data.rfind(b"\n") + 1)
                    os.fsync(self._f.fileno())
        if new:
            _fsync_dir(self.path.parent)

    def append(self, entry: dict):
        self._f.write((json.dumps(entry, sort_keys=True) + "\n").encode())
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self):
        self._f.close()


def _fsync_dir(path):
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _outputs_intact(entry, root) -> bool:
    outs, sizes = entry.get("outputs") or [], entry.get("output_sizes") or []
    if not outs or len(outs) != len(sizes):
        return False
    for rel, size in zip(outs, sizes):
        try:
            if (Path(root) / rel).stat().st_size != size:
                return False
        except OSError:
            return False
    return True


def _remove_stale_temps(job: Job):
    """Hidden temporary files of an interrupted atomic write of this scan's outputs (``.<name>.*.tmp<suffix>``)."""
    for rel in job.targets:
        target = Path(job.root) / rel
        if target.parent.is_dir():
            for tmp in target.parent.glob(f".{glob_escape(target.name)}.*.tmp{target.suffix}"):
                with contextlib.suppress(OSError):
                    tmp.unlink()
