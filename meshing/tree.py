"""The material quadtree as arrays (DESIGN.md: "Store the tree as arrays").

Only the *leaves that are kept* are stored: Homo quadrants and Het-Bound quadrants (whose Homo-C cells
are kept; Void-C cells are dropped). Void quadrants are omitted (paper rule 1) and inner nodes (Het-In, and
Het-Bound quadrants that were subdivided) are not stored; they are only counted in ``counts``.

Geometry: the root square has lower-left corner ``origin`` and side ``size``. ``max_level`` is the depth
limit (the finest level that may occur). A leaf of level ``l`` has side ``size / 2**l`` and its
lower-left corner at ``origin + anchor * size / 2**max_level``, i.e. ``anchor`` is an integer position
on the finest grid (so every leaf's anchor is a multiple of ``2**(max_level - l)``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["QuadrantType", "CellType", "MaterialQuadtree"]


class QuadrantType(IntEnum):
    """Quadrant types of the paper, section 3.1.3."""

    VOID = 0
    HOMO = 1
    HET_IN = 2
    HET_BOUND = 3


class CellType(IntEnum):
    """Het-Bound cell types of the paper, section 3.1.3 (4 a-c)."""

    VOID_C = 0
    HOMO_C = 1
    HET_C = 2


@dataclass
class MaterialQuadtree:
    """The kept leaves of a material quadtree, as arrays.

    Leaf arrays (``n`` leaves):
      level : (n,) int8          -- 0 is the root
      anchor : (n, 2) int64      -- lower-left corner on the finest grid (units of size / 2**max_level)
      type : (n,) int8           -- QuadrantType.HOMO or QuadrantType.HET_BOUND
      region : (n,) int64        -- region of a HOMO leaf; -1 for HET_BOUND leaves
      dmax : (n,) float64        -- d_max of the leaf (HOMO) or the largest d_max of its cells (HET_BOUND)
      above_alpha : (n,) bool    -- kept only because the depth limit stopped it (d_max > alpha)

    Cells of HET_BOUND leaves (``c`` cells, grouped by leaf, ``cell_offsets`` (n + 1,) int64 so that the
    cells of leaf i are ``cell_offsets[i]:cell_offsets[i + 1]``; HOMO leaves own no cells):
      cell_region : (c,) int64, cell_area : (c,) float64 (OCCT area), cell_type : (c,) int8 (CellType;
      Void-C cells are never stored), cell_dmax : (c,) float64, cell_rings : list of c tuples of rings
      (exterior CCW first, (p, 2) each) as returned by the model.

    counts : dict of how many quadrants/cells of each type the build classified (including the ones not
      stored: "void", "het_in", inner "het_bound"), for the statistics and the report.
    """

    origin: NDArray[np.float64]
    size: float
    resolution: int
    max_level: int
    alpha: float
    level: NDArray[np.int8]
    anchor: NDArray[np.int64]
    type: NDArray[np.int8]
    region: NDArray[np.int64]
    dmax: NDArray[np.float64]
    above_alpha: NDArray[np.bool_]
    cell_offsets: NDArray[np.int64]
    cell_region: NDArray[np.int64]
    cell_area: NDArray[np.float64]
    cell_type: NDArray[np.int8]
    cell_dmax: NDArray[np.float64]
    cell_rings: list[tuple[NDArray[np.float64], ...]]
    counts: dict[str, int] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def n_leaves(self) -> int:
        return int(self.level.shape[0])

    @property
    def finest_size(self) -> float:
        """Side of a quadrant at ``max_level``."""
        return self.size / 2**self.max_level

    def sides(self) -> NDArray[np.float64]:
        """``(n,)`` side length of each leaf."""
        return self.size / 2.0 ** self.level.astype(np.float64)

    def boxes(self) -> NDArray[np.float64]:
        """``(n, 4)`` leaf boxes ``[x0, y0, x1, y1]``."""
        lo = self.origin + self.anchor * self.finest_size
        side = self.sides()[:, None]
        return np.hstack([lo, lo + side])
