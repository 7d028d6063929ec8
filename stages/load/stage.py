"""``load``: read a scan file (point cloud or mesh) into a :class:`~stages.types.Scan`."""

from __future__ import annotations

from pathlib import Path

from stages.base import Stage
from stages.types import Scan

from .errors import ScanReadError
from .read import SUPPORTED_EXTENSIONS, read_scan

__all__ = ["Load", "ScanReadError"]


class Load(Stage):
    name = "load"
    kind = "load"
    help = "Read a scan: " + ", ".join(e.lstrip(".").upper() for e in SUPPORTED_EXTENSIONS) + "."
    options = ()

    def run(self, path) -> Scan:
        # ScanReadError already reads "<path>: <cause>", the one line a user needs
        return read_scan(Path(path))

