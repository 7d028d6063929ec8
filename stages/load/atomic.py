"""Atomic writes: a temporary file beside the target, fsynced, then renamed over it; inputs are protected."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Callable, Iterable

from .errors import ScanWriteError


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


@contextlib.contextmanager
def atomic_path(path, *, protect: Iterable = ()):
    """Context manager yielding a temporary path next to ``path``; on success it replaces ``path`` atomically.

    The temporary name keeps ``path``'s suffix, so libraries that choose a format by extension (open3d, laspy)
    write the right one. On any exception the temporary file is removed and the exception becomes
    :class:`ScanWriteError` (a ScanWriteError raised inside passes through unchanged).

    Parameters
    ----------
    path : str or Path
        The final file.
    protect : iterable of paths
        Files that must never be overwritten (the inputs).
    """
    path = Path(path)
    for p in protect:
        if p is not None and (Path(p) == path or _same_file(Path(p), path)):
            raise ScanWriteError(path, "refusing to overwrite the input file")
    if path.is_dir():
        raise ScanWriteError(path, "is a directory")
    parent = path.parent
    if not parent.is_dir():
        raise ScanWriteError(path, f"directory {parent} does not exist")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=parent)
        os.close(fd)
    except OSError as exc:
        raise ScanWriteError(path, f"cannot create a file in {parent} ({exc.strerror or exc})") from None
    tmp = Path(tmp)
    try:
        # mkstemp makes 0600 files; give the result the mode a plain open() would (existing file's, else umask).
        try:
            mode = path.stat().st_mode & 0o777
        except OSError:
            mask = os.umask(0)
            os.umask(mask)
            mode = 0o666 & ~mask
        os.chmod(tmp, mode)
        yield tmp
        # Some writers (open3d) leave no file and only return False; catch that here too.
        if not tmp.exists() or tmp.stat().st_size == 0:
            raise ScanWriteError(path, "the writer produced no data")
        with open(tmp, "rb+") as f:
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        with contextlib.suppress(OSError):  # make the rename itself durable
            dfd = os.open(parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
    except ScanWriteError:
        _remove(tmp)
        raise
    except BaseException as exc:
        _remove(tmp)
        if isinstance(exc, (KeyboardInterrupt, SystemExit)):
            raise
        cause = exc.strerror if isinstance(exc, OSError) and exc.strerror else f"{type(exc).__name__}: {exc}"
        raise ScanWriteError(path, cause) from exc


def _remove(p: Path):
    with contextlib.suppress(OSError):
        p.unlink()


def atomic_write(path, writer_fn: Callable[[Path], object], *, protect: Iterable = ()) -> Path:
    """Write a file atomically: ``writer_fn(tmp_path)`` writes a temporary file that then replaces ``path``.

    Parameters
    ----------
    path : str or Path
        Destination.
    writer_fn : callable
        ``writer_fn(tmp: Path)`` writes the whole file to ``tmp`` (same directory and suffix as ``path``).
        Returning ``False`` counts as failure (open3d's writers report errors that way).
    protect : iterable of paths
        Files that must never be overwritten.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ScanWriteError
        Anything went wrong; no temporary file is left and ``path`` is untouched.
    """
    path = Path(path)
    with atomic_path(path, protect=protect) as tmp:
        if writer_fn(tmp) is False:
            raise ScanWriteError(path, "the writer reported failure")
    return path
