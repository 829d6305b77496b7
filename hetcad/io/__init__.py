"""The exporter registry: ``write(mesh, path, ...)`` picks a writer by the file extension.

A format module registers itself with :func:`register` (``hetcad.io.step`` does so for ``.step``).
Every writer receives ``(mesh, path, materials=..., analysis=..., **options)`` and must write ``path``
atomically (see :mod:`hetcad.io._atomic`); :func:`write` checks the target directory first, so a bad
path fails with an :class:`~hetcad.errors.ExportError` naming it before any work is done.
"""

from __future__ import annotations

import importlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol

from hetcad.errors import ExportError
from hetcad.io._atomic import atomic_open, atomic_path, check_target

__all__ = ["Writer", "FormatInfo", "register", "write", "write_all", "formats", "writer_for", "atomic_open", "atomic_path"]


class Writer(Protocol):
    def __call__(self, mesh: Any, path: Path, *, materials: Any = None, analysis: Any = None,
                 **options: Any) -> None: ...


@dataclass(frozen=True)
class FormatInfo:
    """One registered format."""

    extension: str
    """Lower-case, with the leading dot: ``".inp"``."""
    description: str
    module: str
    """Module that registered it (or that registers it on first use)."""


_WRITERS: dict[str, Callable[..., None]] = {}
_INFO: dict[str, FormatInfo] = {}

# built-in formats, imported on first use so that ``import hetcad.io`` stays cheap
_BUILTIN: dict[str, tuple[str, str]] = {
    ".inp": ("hetcad.io.inp", "CalculiX / Abaqus input deck (materials, sets, optional analysis step)"),
    ".msh": ("hetcad.io.msh", "Gmsh mesh 4.1 (physical groups, compositions as $NodeData)"),
    ".vtu": ("hetcad.io.vtu", "VTK unstructured grid (compositions, region, material id, quality)"),
    ".step": ("hetcad.io.step", "STEP with per-face names and colours plus a JSON sidecar"),
    ".stp": ("hetcad.io.step", "STEP with per-face names and colours plus a JSON sidecar"),
}


def _norm_ext(ext: str) -> str:
    ext = ext.strip().lower()
    if not ext:
        raise ExportError("register: empty file extension")
    return ext if ext.startswith(".") else "." + ext


def register(ext: str, writer: Callable[..., None], description: str) -> None:
    """Register ``writer`` for files ending in ``ext`` (case-insensitive, with or without the dot).

    A later registration of the same extension replaces the earlier one.
    """
    key = _norm_ext(ext)
    if not callable(writer):
        raise ExportError(f"register({key!r}): writer must be callable, got {type(writer).__name__}")
    _WRITERS[key] = writer
    _INFO[key] = FormatInfo(key, str(description), getattr(writer, "__module__", "?"))


def _load_builtin(key: str) -> None:
    mod = _BUILTIN.get(key)
    if mod is not None and key not in _WRITERS:
        try:
            importlib.import_module(mod[0])
        except ImportError:
            return


def _known() -> list[str]:
    return sorted(set(_WRITERS) | set(_BUILTIN))


def writer_for(path: str | os.PathLike[str]) -> Callable[..., None]:
    """The writer registered for the extension of ``path``; :class:`ExportError` if there is none."""
    p = Path(path)
    name = p.name.lower()
    # longest matching extension first (".tar.gz"-style extensions are allowed)
    for key in sorted(_known(), key=len, reverse=True):
        if name.endswith(key) and len(name) > len(key):
            _load_builtin(key)
            if key in _WRITERS:
                return _WRITERS[key]
    raise ExportError(
        f"cannot write {str(p)!r}: unknown file extension {p.suffix or '(none)'!r}; "
        f"known: {', '.join(k for k in _known() if k in _WRITERS or _available(k))}"
    )


def _available(key: str) -> bool:
    _load_builtin(key)
    return key in _WRITERS


def write(mesh: Any, path: str | os.PathLike[str], *, materials: Any = None, analysis: Any = None,
          **options: Any) -> Path:
    """Write ``mesh`` to ``path``, the format chosen by the extension. Returns the path.

    ``materials``: the base materials (a sequence of :class:`features.materials.Material` in the order
    of ``mesh.material_names``, or a mapping name -> Material), needed by solver decks.
    ``analysis``: a :class:`hetcad.analysis.Analysis` (decks only). Other options go to the writer.
    """
    writer = writer_for(path)
    p = check_target(path)
    writer(mesh, p, materials=materials, analysis=analysis, **options)
    return p


def write_all(mesh: Any, directory: str | os.PathLike[str], stem: str,
              extensions: tuple[str, ...] = (".vtu", ".msh", ".inp"), *, materials: Any = None,
              analysis: Any = None) -> list[Path]:
    """Write ``mesh`` as ``directory/stem + ext`` for every extension (the directory is created).
    Returns the paths written, in order. Each file is written atomically, as by :func:`write`."""
    out = Path(directory)
    for ext in extensions:
        writer_for(out / f"{stem}{ext}")  # every extension known before anything is written
    out.mkdir(parents=True, exist_ok=True)
    return [write(mesh, out / f"{stem}{ext}", materials=materials, analysis=analysis) for ext in extensions]


def formats() -> list[FormatInfo]:
    """Every available format, sorted by extension (for the README and ``hetcad formats``)."""
    for key in _BUILTIN:
        _load_builtin(key)
    return [_INFO[k] for k in sorted(_INFO)]
