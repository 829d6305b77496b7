"""The exceptions of hetcad: one base class, one subclass per layer.

This module imports nothing, so that the two lower layers (``features`` and ``meshing``) can share the
base class without importing the facade or each other (see ``tests/test_layers.py``).
"""

from __future__ import annotations

__all__ = [
    "HetcadError",
    "ModelError",
    "MeshingError",
    "ExportError",
    "LoadError",
]


class HetcadError(Exception):
    """Base of every error raised by hetcad. Messages say what was wrong and where."""


class ModelError(HetcadError, ValueError):
    """Bad modelling input: geometry, compositions, laws, names (layer ``features``)."""


class MeshingError(HetcadError, ValueError):
    """Bad meshing options or a failure of the mesher (layer ``meshing``)."""


class ExportError(HetcadError):
    """A mesh or model could not be written (layer ``hetcad.io``)."""


class LoadError(HetcadError):
    """A model file, STEP file or sidecar could not be read (layer ``hetcad.io``)."""
