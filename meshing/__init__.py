"""The material quadtree and mesh generation (numpy / scipy / shapely only).

This layer sees a model only through :class:`meshing.protocol.MeshableModel`; it never imports OCP,
``features`` or the ``hetcad`` facade (other than the dependency-free ``hetcad.errors`` and
``hetcad.tolerances`` modules).
"""

from meshing.protocol import BoxState, Cell, Discretisation, MeshableModel

__all__ = ["BoxState", "Cell", "Discretisation", "MeshableModel"]
