"""Atomic file writes: write a temporary file in the target directory, then ``os.replace`` it.

On any error the temporary file is removed, so no half-written file is left behind and an existing file
at the target path is untouched.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator

from hetcad.errors import ExportError

__all__ = ["atomic_path", "atomic_open", "check_target"]


def check_target(path: str | os.PathLike[str]) -> Path:
    """``path`` as a :class:`Path`, after checking that its directory exists and is writable."""
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.exists() and p.is_dir():
        raise ExportError(f"cannot write {str(p)!r}: it is a directory")
    if not parent.exists():
        raise ExportError(f"cannot write {str(p)!r}: directory {str(parent)!r} does not exist")
    if not parent.is_dir():
        raise ExportError(f"cannot write {str(p)!r}: {str(parent)!r} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ExportError(f"cannot write {str(p)!r}: directory {str(parent)!r} is not writable")
    return p


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same suffix); on success it replaces ``path``.

    For writers that want a file name (meshio, gmsh). The temporary file exists (empty) when yielded.
    """
    p = check_target(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=f".tmp{p.suffix}", dir=p.parent or ".")
    except OSError as exc:
        raise ExportError(f"cannot write {str(p)!r}: {exc.strerror or exc}") from exc
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp creates the file 0600: give it the permissions of an ordinary new file
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        os.replace(tmp_path, p)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        if isinstance(exc, OSError):
            raise ExportError(f"cannot write {str(p)!r}: {exc.strerror or exc}") from exc
        raise


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO[str]]:
    """Open a temporary text (``"w"``) or binary (``"wb"``) file that replaces ``path`` on success.

    Text files are written with ``"\\n"`` line ends and UTF-8, whatever the platform.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(path) as tmp:
        if mode == "w":
            with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
                yield fh
        else:
            with open(tmp, "wb") as fh:
                yield fh
