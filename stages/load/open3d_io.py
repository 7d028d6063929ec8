"""open3d, imported lazily and silenced, and the clouds it reads: PCD, XYZ and PTS.

``o3d.io.read_point_cloud`` returns an *empty* cloud instead of raising on a bad file: checked here. The legacy
reader drops PCD intensity; the tensor reader keeps it."""

from __future__ import annotations

import contextlib
import os
import sys

import numpy as np

from .errors import ScanReadError, _one_line

# PLY/PCD property names that other tools (CloudCompare, scanners) use for intensity.
_INTENSITY_NAMES = ("intensity", "scalar_intensity", "scalar_Intensity", "Intensity", "reflectance")
_o3d = None


def _open3d():
    """Import open3d lazily (0.8 s) and silence its warnings once."""
    global _o3d
    if _o3d is None:
        import open3d as o3d

        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        _o3d = o3d
    return _o3d


@contextlib.contextmanager
def _quiet_stdio():
    """Silence C-level stdout/stderr (RPly and tinyobj print errors directly, bypassing open3d's verbosity)."""
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = [os.dup(1), os.dup(2)]
    except (OSError, ValueError):  # no real file descriptors (e.g. embedded): run as is
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def _read_cloud_o3d(path):
    o3d = _open3d()
    ext = path.suffix.lower()[1:]
    try:
        with _quiet_stdio():
            pc = o3d.io.read_point_cloud(str(path))
    except Exception as exc:
        raise ScanReadError(path, f"unreadable {ext.upper()} ({exc})") from None
    pts = np.asarray(pc.points)
    if len(pts) == 0:  # open3d's way of failing
        raise ScanReadError(path, f"no points (unreadable or empty {ext.upper()})")
    out = {"points": pts.copy()}
    if pc.has_colors():
        out["colors"] = np.asarray(pc.colors).copy()
    if pc.has_normals():
        out["normals"] = np.asarray(pc.normals).copy()
    if ext == "pcd":
        # The legacy reader drops PCD intensity; the tensor reader keeps it. A file that declares intensity and
        # comes back without it gets a warning in the report, never a silent loss.
        declared = [k for k in _pcd_fields(path) if k in _INTENSITY_NAMES]
        if declared:
            cause = f"open3d's tensor reader did not return field '{declared[0]}'"
            try:
                with _quiet_stdio():
                    t = o3d.t.io.read_point_cloud(str(path))
                for k in _INTENSITY_NAMES:
                    if k in t.point and t.point[k].shape[0] == len(pts):
                        out["intensity"] = t.point[k].numpy().reshape(-1).astype(np.float64)
                        break
            except Exception as exc:
                cause = f"open3d's tensor reader failed ({_one_line(exc)})"
            if "intensity" not in out:
                out["warnings"] = [f"intensity not read: {cause}; the outputs have none"]
    return out


def _pcd_fields(path) -> list[str]:
    """The FIELDS a PCD header declares (the header is ASCII up to its DATA line)."""
    with open(path, "rb") as f:
        head = f.read(1 << 16).decode("latin-1")
    for line in head.splitlines():
        words = line.split()
        if words and words[0] == "FIELDS":
            return words[1:]
        if words and words[0] == "DATA":
            break
    return []
