"""One call from a model to a mesh: quadtree -> balancing -> triangulation -> smoothing.

The options are named as the paper names them: ``resolution`` (the quadtree resolution, i.e. the level
every material boundary is refined to) and ``alpha`` (the material composition variation threshold).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from hetcad.errors import MeshingError
from meshing.mesh import Mesh
from meshing.protocol import MeshableModel
from meshing.tree import MaterialQuadtree

__all__ = ["MeshingResult", "mesh", "mesh_model", "DEFAULT_RESOLUTION", "DEFAULT_ALPHA"]

log = logging.getLogger("hetcad")

DEFAULT_RESOLUTION = 6
DEFAULT_ALPHA = 0.1

Progress = Callable[[str, int, int], None]


@dataclass
class MeshingResult:
    """Everything one meshing run produced.

    ``seconds`` has the stages ``quadtree``, ``balance``, ``triangulate`` (which includes the global
    discretisation and snapping), ``smooth`` and ``total`` (wall time, ``time.perf_counter``).
    """

    mesh: Mesh
    quadtree: MaterialQuadtree
    balanced: MaterialQuadtree
    options: dict[str, Any]
    seconds: dict[str, float] = field(default_factory=dict)


def mesh_model(
    model: MeshableModel,
    resolution: int = DEFAULT_RESOLUTION,
    alpha: float = DEFAULT_ALPHA,
    *,
    max_level: int | None = None,
    element: str = "triangle",
    smooth: bool = True,
    certified: bool = False,
    balance_corners: bool = False,
    chord_tolerance: float | None = None,
    refine_contact: bool = True,
    min_angle: float = 26.0,
    triangulation: str = "templates",
    progress: Progress | None = None,
) -> MeshingResult:
    """Mesh ``model``: build the material quadtree, balance it 2:1, triangulate and smooth.

    Parameters
    ----------
    model : a heterogeneous object (``features.HetObject`` or any :class:`MeshableModel`)
    resolution : quadtree resolution (1..16): material boundaries are refined to this level
    alpha : material composition variation threshold (> 0): no element varies by more
    max_level : depth limit for refinement by alpha past the resolution (default resolution + 4)
    element : ``"triangle"`` (3-node), ``"triangle6"`` (6-node, mid-side nodes on the true curves) or
        ``"quad"`` (quad-dominant: Homo quadrants without hanging nodes as one 4-node quad)
    smooth : relocate vertices to improve quality (refusing moves that break alpha)
    certified : bound d_max with the laws' Lipschitz constants instead of trusting the samples
    balance_corners : also balance across corners
    chord_tolerance : largest distance of a boundary chord from the true curve (default: 1e-2 of the
        side of the smallest Het-Bound leaf, at most 5e-5 of the model size)
    min_angle : quality bound (degrees) of the Triangle run over the cut leaves and two layers of template
        leaves around them (at most 26.5 there; 0 turns Triangle off and keeps the plain CDT pieces;
        Triangle's licence terms: see the README)
    refine_contact : also refine quadrants that a boundary touches without cutting (a boundary on a
        quadrant side) to the resolution (default; ``False`` is the paper's rule)
    triangulation : ``"templates"`` (default, the paper's: template triangles in the Homo quadrants and a
        quality Delaunay zone around the cut ones) or ``"delaunay"`` (beyond the paper: one quality
        Delaunay triangulation of the whole object, refined until every element meets alpha, with sizes
        that grade continuously instead of by powers of 2: fewer elements for the same guarantee, no
        structured regions; see :func:`meshing.generate.generate_mesh`)
    progress : optional callback ``progress(stage, done, total)``
    """
    from meshing.balance import balanced as balance_tree
    from meshing.generate import generate_mesh
    from meshing.quadtree import build_quadtree

    if not isinstance(model, MeshableModel):
        raise MeshingError(
            f"mesh: expected a heterogeneous object (features.HetObject), got {type(model).__name__}"
        )
    options = dict(resolution=resolution, alpha=alpha, max_level=max_level, element=element,
                   smooth=smooth, certified=certified, balance_corners=balance_corners,
                   chord_tolerance=chord_tolerance, refine_contact=refine_contact, min_angle=min_angle,
                   triangulation=triangulation)
    seconds: dict[str, float] = {}
    t_all = time.perf_counter()
    t = time.perf_counter()
    tree = build_quadtree(model, resolution, alpha, max_level=max_level, certified=certified,
                          refine_contact=refine_contact, progress=progress)
    seconds["quadtree"] = time.perf_counter() - t
    t = time.perf_counter()
    btree = balance_tree(tree, model, corners=balance_corners)
    seconds["balance"] = time.perf_counter() - t
    mesh = generate_mesh(model, btree, element=element, chord_tolerance=chord_tolerance,
                         smooth=smooth, min_angle=min_angle, triangulation=triangulation, progress=progress)
    gen_seconds = dict(mesh.info.get("seconds", {}))
    seconds["triangulate"] = float(gen_seconds.get("triangulate", 0.0))
    seconds["smooth"] = float(gen_seconds.get("smooth", 0.0))
    seconds["total"] = time.perf_counter() - t_all
    log.info("meshed %d elements, %d nodes in %.3f s", mesh.n_elements, mesh.n_nodes, seconds["total"])
    return MeshingResult(mesh=mesh, quadtree=tree, balanced=btree, options=options, seconds=seconds)


def mesh(model: MeshableModel, resolution: int = DEFAULT_RESOLUTION, alpha: float = DEFAULT_ALPHA,
         **options: Any) -> Mesh:
    """Mesh ``model`` and return only the :class:`~meshing.mesh.Mesh` (see :func:`mesh_model`)."""
    return mesh_model(model, resolution, alpha, **options).mesh
