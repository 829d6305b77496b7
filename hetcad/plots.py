"""One picture of a meshing run: the quadtree by quadrant type (paper fig. 11), the mesh coloured by
composition (paper figs. 12-14) and the quality histogram, side by side in one PNG."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

__all__ = ["plot_result"]


def plot_result(result: Any, model: Any, path: str | os.PathLike[str] | None = None, *,
                dpi: int = 130) -> Any:
    """Draw a :class:`hetcad.pipeline.MeshingResult` of ``model``; write a PNG atomically to ``path``
    when given. Returns the matplotlib Figure (rendered with Agg, no GUI needed)."""
    from matplotlib.figure import Figure

    from meshing.plot_mesh import plot_mesh, quality_histograms
    from meshing.plot_tree import plot_quadtree

    mesh, tree = result.mesh, result.balanced
    fig = Figure(figsize=(16, 5.6))
    ax_tree = fig.add_subplot(1, 3, 1)
    ax_mesh = fig.add_subplot(1, 3, 2)
    ax_hist = fig.add_subplot(1, 3, 3)
    disc = None
    try:
        disc = model.discretise(tree.finest_size * 1e-2, tree.finest_size)
    except Exception:  # the picture is still useful without the boundary curves
        disc = None
    plot_quadtree(tree, ax=ax_tree, discretisation=disc,
                  title=f"balanced material quadtree: resolution {tree.resolution}, alpha {tree.alpha:g}")
    colors = None
    materials = getattr(model, "materials", None)
    if materials:
        colors = [m.color for m in materials]
    plot_mesh(mesh, ax=ax_mesh, colors=colors)
    hist = quality_histograms(mesh)
    counts, edges = hist["min_angle"]
    ax_hist.bar(edges[:-1], counts, width=np.diff(edges), align="edge", color="0.4")
    ax_hist.set_xlabel("minimum angle of the element (deg)")
    ax_hist.set_ylabel("elements")
    from meshing.quality import element_quality

    worst = float(element_quality(mesh)["min_angle"].min())
    ax_hist.set_title(f"{mesh.n_elements} elements, smallest angle {worst:.1f} deg")
    fig.tight_layout()
    if path is not None:
        from meshing.png import save_png

        save_png(fig, path, dpi)
    return fig
