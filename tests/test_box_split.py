"""features.model: ``box_cells_many`` by one OCCT Splitter of the regions by the box sides (the default)
gives the cells of the per-region Commons (the reference path, ``split_boxes = False``): the same cells
per box and region, the same areas, the same shapes; and a failed Splitter falls back to the Commons."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import shapely

import hetcad as hc
from features.model import HetObject

sys.path.insert(0, str(Path(__file__).resolve().parent))
import exload  # noqa: E402


def _example(name: str):
    model = exload.example(name, "box_split").model
    model.cells = "splitter"  # this file tests the Splitter path (tests/test_cells_assembled.py the default)
    return exload.example(name, "box_split")


def _compare(model, boxes: np.ndarray) -> int:
    """Assert the two paths agree; return the number of kernel fallbacks of the Splitter path."""
    model.cells = "splitter"
    model.split_boxes = True
    n0 = len(model.kernel_fallbacks)
    split = model.box_cells_many(boxes)
    n_split = len(model.kernel_fallbacks) - n0
    model.split_boxes = False
    try:
        ref = model.box_cells_many(boxes)
    finally:
        model.split_boxes = True
    assert len(split) == len(ref) == len(boxes)
    tiny = model.tolerances.area
    for b, cs, cr in zip(boxes, split, ref):
        for r in range(model.n_regions):
            a = [c for c in cs if c.region == r]
            e = [c for c in cr if c.region == r]
            assert len(a) == len(e), (b, r)
            assert abs(sum(c.area for c in a) - sum(c.area for c in e)) <= max(tiny, 1e-11 * sum(c.area for c in e))
            if not a:
                continue
            pa = shapely.union_all([shapely.Polygon(c.rings[0], c.rings[1:]) for c in a])
            pe = shapely.union_all([shapely.Polygon(c.rings[0], c.rings[1:]) for c in e])
            side = b[2] - b[0]
            # the rings discretise the same curves within 1e-3 of the side (a Common the polygon check
            # replaced by polygon cells is much finer)
            assert shapely.symmetric_difference(pa, pe).area <= 1e-3 * side * (pa.length + pe.length), (b, r)
    return n_split


@pytest.mark.parametrize("name,levels", [("turbine_blade", (6,)), ("paper_h2", (5,)), ("twin_part", (5,)),
                                         ("plate_holes_build123d", (5,))])
def test_split_cells_equal_common_cells(name, levels):
    model = _example(name).model
    for level in levels:
        boxes = exload.cut_boxes(model, level)
        assert len(boxes) > 4
        # the Splitter's cells pass the polygon check everywhere, also at the seam of the blade's periodic
        # B-spline faces where two Commons of level 6 fail it
        assert _compare(model, boxes) == 0


def test_split_boxes_of_mixed_sizes():
    """Boxes of two levels in one call (disjoint interiors, sides partly shared): same cells."""
    model = _example("paper_h2").model
    coarse = exload.cut_boxes(model, 4)
    fine = []
    for b in coarse[1::2]:
        h = 0.5 * (b[2] - b[0])
        for dx in (0.0, h):
            for dy in (0.0, h):
                fine.append([b[0] + dx, b[1] + dy, b[0] + dx + h, b[1] + dy + h])
    boxes = np.vstack([coarse[0::2], np.array(fine)])
    _compare(model, boxes)


def test_failed_split_falls_back_to_commons():
    """When the Splitter fails, box_cells_many uses the per-region Commons: the same mesh, byte for byte."""
    calls: list[int] = []

    class SplitFails(HetObject):
        def _split_many(self, B, cands):
            calls.append(len(B))
            return None

    ex = _example("paper_h2")
    ref = hc.mesh(ex.model, 5, 0.1)
    model = _example("paper_h2").model
    cls = model.__class__
    try:
        model.__class__ = SplitFails
        m1 = hc.mesh(model, 5, 0.1)
    finally:
        model.__class__ = cls
    assert calls and max(calls) > 1
    assert np.array_equal(m1.points, ref.points)
    assert np.array_equal(m1.blocks[0].nodes, ref.blocks[0].nodes)


def test_exact_box_states_by_one_split_equal_the_commons():
    """The OCCT-decided states of classify_boxes from one Splitter equal the per-box Commons' states
    (inside, outside and cut boxes of a level); overlapping boxes are refused (the caller uses Commons)."""
    model = _example("paper_h2").model
    x0, y0, x1, y1 = model.bounds
    n = 16
    side = max(x1 - x0, y1 - y0) / n
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    lo = np.column_stack([x0 + i.ravel() * side, y0 + j.ravel() * side])
    boxes = np.hstack([lo, lo + side])
    got = model._exact_box_states_split(boxes)
    want = [model._exact_box_state(tuple(float(v) for v in b)) for b in boxes]
    assert got == want
    assert {s for s, _ in want} == {0, 1, 2}
    grown = boxes[:8] + np.array([-0.1, -0.1, 0.1, 0.1]) * side
    assert model._exact_box_states_split(grown) is None
    assert model._split_many([tuple(b) for b in grown], [model._candidates(tuple(b)) for b in grown]) is None


def _two_strips(x: float):
    bd = pytest.importorskip("build123d")
    from features.functions import Uniform
    from features.hft import Feature, Union
    from features.materials import Material

    left = bd.Pos(x / 2, 0.5) * bd.Rectangle(x, 1.0)
    right = bd.Pos((1.0 + x) / 2, 0.5) * bd.Rectangle(1.0 - x, 1.0)
    return Union(Feature(left.faces()[0], Uniform((1, 0)), "left"),
                 Feature(right.faces()[0], Uniform((0, 1)), "right")).evaluate(
        [Material("a", E=1.0, nu=0.3), Material("b", E=2.0, nu=0.3)])


QUAD = np.array([[0.25, 0.25, 0.5, 0.5], [0.5, 0.25, 0.75, 0.5], [0.25, 0.5, 0.5, 0.75], [0.5, 0.5, 0.75, 0.75]])


@pytest.mark.parametrize("eps", [2e-6, -2e-6, 0.0])
def test_split_sliver_along_a_shared_box_side(eps):
    """An interface a hair (or exactly) off a side shared by two boxes: the sliver cell goes to its own
    box, as with the Commons."""
    model = _two_strips(0.5 + eps)
    _compare(model, QUAD)
    cells = model.box_cells_many(QUAD)
    for cs in cells:
        assert abs(sum(c.area for c in cs) - 0.0625) < 1e-12
    assert sum(c.area for cs in cells for c in cs if c.region == 0) == pytest.approx(0.5 * (0.25 + eps), abs=1e-12)


@pytest.mark.parametrize("eps", [3e-7, -3e-7])
def test_split_interface_within_occt_tolerance_of_a_box_side(eps):
    """An interface closer to a box side than OCCT's tolerance: the Splitter keeps the interface where it
    is (the cells of one box stick out by eps) and loses no material; the Commons clip at the box side
    and lose the sliver (0.5 x |eps| here, above the area tolerance). Documented, not a bug of either."""
    model = _two_strips(0.5 + eps)
    model.split_boxes = True
    cells = model.box_cells_many(QUAD)
    a0 = sum(c.area for cs in cells for c in cs if c.region == 0)
    a1 = sum(c.area for cs in cells for c in cs if c.region == 1)
    assert a0 == pytest.approx(0.5 * (0.25 + eps), abs=1e-12)
    assert a1 == pytest.approx(0.5 * (0.25 - eps), abs=1e-12)
    assert not model.kernel_fallbacks
