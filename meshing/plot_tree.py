"""A picture of a material quadtree, like the paper's figure 11 (matplotlib, Agg backend).

Homo quadrants blue-ish, Homo-C cells of Het-Bound quadrants orange (with their quadrant's outline),
leaves and cells kept above alpha (depth limit) red, material boundary curves black.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from meshing.protocol import Discretisation
from meshing.png import save_png
from meshing.tree import CellType, MaterialQuadtree, QuadrantType

__all__ = ["plot_quadtree"]

HOMO_COLOUR = "#9ecae1"
CELL_COLOUR = "#fdae6b"
ABOVE_COLOUR = "#de2d26"


def plot_quadtree(
    tree: MaterialQuadtree,
    path: str | os.PathLike[str] | None = None,
    ax: Any = None,
    discretisation: Discretisation | None = None,
    *,
    title: str | None = None,
    dpi: int = 150,
) -> Any:
    """Draw ``tree`` on ``ax`` (a new figure when None) and return the axes.

    ``discretisation`` (from ``model.discretise``) adds the boundary curves. With ``path`` the figure is
    written as PNG atomically (temporary file in the same directory, then ``os.replace``).
    """
    if ax is None:
        from matplotlib.figure import Figure  # no pyplot: the figure renders with Agg, no GUI

        fig = Figure(figsize=(7, 7))
        ax = fig.add_subplot(1, 1, 1)
    else:
        fig = ax.figure
    from matplotlib.collections import LineCollection, PolyCollection

    boxes = tree.boxes()
    homo = tree.type == QuadrantType.HOMO
    hb = tree.type == QuadrantType.HET_BOUND

    def squares(sel: np.ndarray) -> list[np.ndarray]:
        b = boxes[sel]
        return [np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]) for x0, y0, x1, y1 in b]

    ax.add_collection(PolyCollection(squares(homo & ~tree.above_alpha), facecolors=HOMO_COLOUR,
                                     edgecolors="#3182bd", linewidths=0.3))
    ax.add_collection(PolyCollection(squares(homo & tree.above_alpha), facecolors=ABOVE_COLOUR,
                                     edgecolors="#3182bd", linewidths=0.3))
    hc = tree.cell_type == CellType.HOMO_C
    ext = [r[0] for r in tree.cell_rings]
    if ext:
        ax.add_collection(PolyCollection([e for e, k in zip(ext, hc) if k], facecolors=CELL_COLOUR,
                                         edgecolors="none"))
        ax.add_collection(PolyCollection([e for e, k in zip(ext, hc) if not k], facecolors=ABOVE_COLOUR,
                                         edgecolors="none"))
    ax.add_collection(PolyCollection(squares(hb), facecolors="none", edgecolors="#e6550d", linewidths=0.3))
    if discretisation is not None:
        ax.add_collection(LineCollection([c.points for c in discretisation.curves], colors="black", linewidths=0.8))
    x0, y0 = tree.origin
    ax.set_xlim(x0, x0 + tree.size)
    ax.set_ylim(y0, y0 + tree.size)
    ax.set_aspect("equal")
    ax.set_title(title or f"material quadtree: {int(homo.sum())} Homo, {int(hb.sum())} Het-Bound "
                 f"(resolution {tree.resolution}, alpha {tree.alpha:g})", fontsize=9)
    if path is not None:
        save_png(fig, path, dpi)
    return ax
