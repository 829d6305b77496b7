"""Writing matplotlib figures as PNG, atomically (temporary file in the same directory, then rename)."""

from __future__ import annotations

import os
import tempfile
from typing import Any

__all__ = ["save_png"]


def save_png(fig: Any, path: str | os.PathLike[str], dpi: int = 130) -> None:
    """Write ``fig`` to ``path`` as PNG; on any error nothing is left at ``path`` (or it is unchanged).
    The PNG carries no software/version metadata, so the same figure gives the same bytes."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(suffix=".png", prefix=".tmp_", dir=directory)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=dpi, format="png", metadata={"Software": None})
        # mkstemp creates the file 0600: give it the permissions of an ordinary new file (as
        # hetcad.io's atomic writes do), so the picture is as readable as the deck next to it
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
