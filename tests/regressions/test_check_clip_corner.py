"""The polygon check of every box's cells (HetObject._checked, features/model.py) clips the region's check
polygon to the box with GEOS's rectangle clip (shapely.clip_by_rect). That clip is wrong where a vertex of
the polygon lies exactly on a corner of the rectangle (seen at hole vertices of plate_holes_build123d:
the result is the hole's part of the box instead of the rest). The check then disagreed with correct cells
and replaced them by the fine polygon's, with a warning (a false kernel fallback). Fixed: a box that fails
the clipped check is checked again against the general overlay (shapely.intersection) before falling
back."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import shapely

pytest.importorskip("build123d")
sys.path.insert(0, str(Path(__file__).parent.parent))

import exload  # noqa: E402

# boxes with a vertex of region 0's check polygon (a hole's boundary) at a corner; the exact areas of the
# region in them (the assembled cells', to 1e-5)
BOXES = [
    ((12.109764134802898, -26.813081532584942, 27.109764134802898, -11.813081532584942), 224.47337),
    ((24.575930892217055, 11.992504550419156, 26.450930892217055, 13.867504550419156), 3.511387),
    ((-26.42204071671974, -10.183548259642937, -11.422040716719739, 4.8164517403570635), 208.685418),
]


@pytest.mark.parametrize("bx, area", BOXES)
def test_no_false_fallback_at_a_corner_vertex(bx: tuple[float, ...], area: float) -> None:
    model = exload.example("plate_holes_build123d", "check_clip").model
    piece = model._check_piece(0, bx)
    clip = shapely.area(shapely.clip_by_rect(piece, *bx))
    overlay = shapely.area(shapely.intersection(piece, shapely.box(*bx)))
    assert abs(overlay - area) < 1e-3 * area  # the overlay is right
    n0 = len(model.kernel_fallbacks)
    cells = model.box_cells(np.array(bx))
    assert len(model.kernel_fallbacks) == n0, (clip, overlay)
    assert [c.region for c in cells] == [0]
    assert abs(cells[0].area - area) <= 1e-5
