"""The JSON report of one meshing run (``hetcad mesh --report R.json``).

Keys other tools rely on: ``n_nodes, n_elements, n_quadrants {void, homo, het_in, het_bound},
n_cells {homo_c, het_c}, resolution, max_level, past_depth, smoothing ("full", "poorest" or null), alpha, max_element_variation, min_angle_deg,
max_aspect_ratio, area_model, area_mesh, conforming, seconds {model, quadtree, balance, triangulate,
smooth, export, total}``. Every figure is measured on the mesh just made: the variation by dense sampling
inside each element (:func:`meshing.verify.element_variation`), conformity by
:func:`meshing.verify.conformity_problems`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from meshing.protocol import MeshableModel
from meshing.quality import element_quality
from meshing.verify import conformity_problems, element_variation

__all__ = ["build_report"]

STAGES = ("model", "quadtree", "balance", "triangulate", "smooth", "export", "total")


def _past_depth(value: Any) -> int:
    """The ``past_depth`` a run used: its option, else the default (``meshing.delaunay.DELAUNAY_PAST_DEPTH``)."""
    from meshing.delaunay import DELAUNAY_PAST_DEPTH

    return int(DELAUNAY_PAST_DEPTH if value is None else value)


def build_report(result: Any, model: MeshableModel, seconds: dict[str, float]) -> dict[str, Any]:
    """The report dict of a :class:`hetcad.pipeline.MeshingResult` (JSON-serialisable)."""
    from meshing.quadtree import tree_statistics

    mesh, tree = result.mesh, result.quadtree
    stats = tree_statistics(tree)
    quality = element_quality(mesh)
    variation = element_variation(mesh, model)
    problems = conformity_problems(mesh)
    nq = stats.get("n_quadrants", {})
    nc = stats.get("n_cells", {})
    report: dict[str, Any] = {
        "n_nodes": mesh.n_nodes,
        "n_elements": mesh.n_elements,
        "element": result.options.get("element", "triangle"),
        "triangulation": result.options.get("triangulation", "templates"),
        "n_quadrants": {k: int(nq.get(k, 0)) for k in ("void", "homo", "het_in", "het_bound")},
        "n_cells": {k: int(nc.get(k, 0)) for k in ("homo_c", "het_c")},
        "resolution": int(tree.resolution),
        "max_level": int(tree.max_level),
        "past_depth": _past_depth(result.options.get("past_depth")),
        "smoothing": mesh.info.get("smooth_scope"),
        "alpha": float(tree.alpha),
        "max_element_variation": float(variation.max()) if variation.size else 0.0,
        "n_elements_above_alpha": int(np.count_nonzero(variation > tree.alpha + 1e-12)),
        "min_angle_deg": float(quality["min_angle"].min()),
        "max_angle_deg": float(quality["max_angle"].max()),
        "max_aspect_ratio": float(quality["aspect_ratio"].max()),
        "area_model": float(model.area()),
        "area_mesh": float(mesh.area()),
        "conforming": not problems,
        "conformity_problems": problems[:10],
        "seconds": {k: round(float(seconds.get(k, 0.0)), 6) for k in STAGES},
    }
    above = stats.get("above_alpha")
    if above is not None:
        report["leaves_above_alpha"] = above
    return report
