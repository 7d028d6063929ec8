"""E57 through pye57."""

from __future__ import annotations

import contextlib

import numpy as np

from .errors import ScanReadError
from .ply import _unit_colors


def _e57_cause(exc) -> str:
    """libE57's message without the debug trail it appends (context, source file and line numbers)."""
    return str(exc).split("****")[0].strip() or type(exc).__name__


def _read_e57(path):
    import pye57

    try:
        e57 = pye57.E57(str(path), mode="r")
    except Exception as exc:
        raise ScanReadError(path, f"not a readable E57 file ({_e57_cause(exc)})") from None
    try:
        if e57.scan_count < 1:
            raise ScanReadError(path, "E57 file holds no scans")
        # transform=True applies the scan's pose (rotation + translation) and converts spherical to cartesian.
        data = e57.read_scan(0, intensity=True, colors=True, transform=True, ignore_missing_fields=True)
    except ScanReadError:
        raise
    except Exception as exc:
        raise ScanReadError(path, f"not a readable E57 file ({_e57_cause(exc)})") from None
    finally:
        with contextlib.suppress(Exception):
            e57.close()
    if "cartesianX" not in data:
        raise ScanReadError(path, "no points (E57 scan has no coordinates)")
    out = {"points": np.column_stack([data["cartesianX"], data["cartesianY"], data["cartesianZ"]]).astype(np.float64)}
    if all(k in data for k in ("colorRed", "colorGreen", "colorBlue")):
        out["colors"] = _unit_colors(np.column_stack([data["colorRed"], data["colorGreen"], data["colorBlue"]]))
    if "intensity" in data:
        out["intensity"] = np.asarray(data["intensity"], dtype=np.float64)
    return out
