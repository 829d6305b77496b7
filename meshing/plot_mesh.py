"""Pictures of a mesh: elements coloured by composition (paper figs 12-14) and quality histograms.

matplotlib with the Agg backend (no display needed); PNG files are written atomically (temporary file in
the same directory, then ``os.replace``).
"""

from __future__ import annotations

import os
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from hetcad.errors import MeshingError
from meshing.mesh import Mesh
from meshing.png import save_png
from meshing.quality import quality_histograms

__all__ = ["plot_mesh", "plot_quality", "composition_colors"]

_DEFAULT_COLORS = np.array([[0.85, 0.1, 0.1], [0.1, 0.6, 0.1], [0.1, 0.2, 0.9], [0.9, 0.8, 0.1],
                            [0.6, 0.1, 0.7], [0.1, 0.7, 0.8]])


def composition_colors(composition: NDArray[np.float64], colors: Any = None) -> NDArray[np.float64]:
    """RGB ``(m, 3)`` in [0, 1]: each material's colour ``colors`` ``(k, 3)`` mixed by its fraction."""
    comp = np.asarray(composition, dtype=np.float64)
    k = comp.shape[1]
    if colors is None:
        if k > len(_DEFAULT_COLORS):
            raise MeshingError(f"plot_mesh: give colors for {k} materials (only {len(_DEFAULT_COLORS)} defaults)")
        colors = _DEFAULT_COLORS[:k]
    C = np.asarray(colors, dtype=np.float64)
    if C.shape != (k, 3):
        raise MeshingError(f"plot_mesh: colors must be ({k}, 3) RGB rows, got {C.shape}")
    if C.max() > 1.0:
        C = C / 255.0
    return np.clip(comp @ C, 0.0, 1.0)


def _save(fig: Any, path: str | os.PathLike[str], dpi: int) -> None:
    save_png(fig, path, dpi)


def plot_mesh(mesh: Mesh, path: str | os.PathLike[str] | None = None, colors: Sequence[Sequence[float]] | None = None,
              *, edges: bool = True, title: str | None = None, dpi: int = 150, ax: Any = None) -> Any:
    """Draw ``mesh`` with every element filled by its composition colour (``colors`` ``(k, 3)`` RGB per
    material, mixed by the element's fractions) and element edges in thin black. Writes a PNG to
    ``path`` if given; returns the matplotlib Figure. With ``ax`` it draws on those axes instead."""
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure

    rgb = composition_colors(mesh.element_composition, colors)
    polys = []
    for b in mesh.blocks:
        polys.extend(list(mesh.points[b.corners]))
    if ax is None:
        fig = Figure(figsize=(7, 7))
        ax = fig.add_subplot(1, 1, 1)
    else:
        fig = ax.figure
    pc = PolyCollection(polys, facecolors=rgb, edgecolors="k" if edges else "face",
                        linewidths=0.15 if edges else 0.0)
    ax.add_collection(pc)
    lo, hi = mesh.points.min(axis=0), mesh.points.max(axis=0)
    pad = 0.02 * float(max(hi - lo))
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_title(title or f"{mesh.n_elements} elements, {mesh.n_nodes} nodes")
    if path is not None:
        _save(fig, path, dpi)
    return fig


def plot_quality(mesh: Mesh, path: str | os.PathLike[str] | None = None, *, dpi: int = 120) -> Any:
    """Histograms of minimum angle, maximum angle and mean ratio. Writes a PNG to ``path`` if given;
    returns the Figure."""
    from matplotlib.figure import Figure

    h = quality_histograms(mesh)
    fig = Figure(figsize=(12, 3.6))
    labels = {"min_angle": "minimum angle (deg)", "max_angle": "maximum angle (deg)", "mean_ratio": "mean ratio"}
    for i, (k, (cnt, edges_)) in enumerate(h.items()):
        ax = fig.add_subplot(1, 3, i + 1)
        ax.bar(edges_[:-1], cnt, width=np.diff(edges_), align="edge", color="0.4")
        ax.set_xlabel(labels[k])
        ax.set_ylabel("elements")
    fig.tight_layout()
    if path is not None:
        _save(fig, path, dpi)
    return fig
