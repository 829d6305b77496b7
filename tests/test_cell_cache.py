"""features.model.HetObject.cell_cache: inside it, the quadrants of a box split before are split from the
parent's faces by its two mid-lines; they get the same cells as the Splitter of the whole region faces
(same count per region, same areas, same rings), and outside it nothing is remembered."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import hetcad as hc

sys.path.insert(0, str(Path(__file__).resolve().parent))
import exload  # noqa: E402


def _example(name: str):
    model = exload.example(name, "cell_cache").model
    model.cells = "splitter"  # the cache serves the Splitter path
    return exload.example(name, "cell_cache")


def _quadrants(boxes: np.ndarray) -> np.ndarray:
    mx, my = 0.5 * (boxes[:, 0] + boxes[:, 2]), 0.5 * (boxes[:, 1] + boxes[:, 3])
    q = [np.column_stack([boxes[:, 0], boxes[:, 1], mx, my]), np.column_stack([mx, boxes[:, 1], boxes[:, 2], my]),
         np.column_stack([boxes[:, 0], my, mx, boxes[:, 3]]), np.column_stack([mx, my, boxes[:, 2], boxes[:, 3]])]
    return np.vstack(q)


@pytest.mark.parametrize("name,level", [("turbine_blade", 4), ("paper_h2", 4)])
def test_quadrant_cells_from_parent_faces(name: str, level: int) -> None:
    model = _example(name).model
    parents = exload.cut_boxes(model, level)
    kids = _quadrants(parents)
    ref = model.box_cells_many(kids)  # outside the context: the whole region faces split by all box sides
    assert model._cell_cache is None
    with model.cell_cache():
        model.box_cells_many(parents)
        assert len(model._cell_cache) == len(parents)
        assert model._cached_parents(kids) is not None
        calls = []
        split = model._split_faces

        def spy(bx, cands, args, *a):
            calls.append([f for _, f in args])
            return split(bx, cands, args, *a)

        model._split_faces = spy
        try:
            got = model.box_cells_many(kids)
        finally:
            del model._split_faces
    assert model._cell_cache is None
    # one Splitter, of the parents' faces (not of the region faces)
    assert len(calls) == 1
    assert not any(f.IsSame(g) for f in calls[0] for g in model.regions)
    n_cells, worst = 0, 0.0
    for b, cg, cr in zip(kids, got, ref):
        side = b[2] - b[0]
        for r in range(model.n_regions):
            a = sorted((c for c in cg if c.region == r), key=lambda c: c.area)
            e = sorted((c for c in cr if c.region == r), key=lambda c: c.area)
            assert len(a) == len(e), (b, r)
            for ca, ce in zip(a, e):
                n_cells += 1
                assert ca.area == pytest.approx(ce.area, rel=1e-11, abs=model.tolerances.area)
                assert len(ca.rings) == len(ce.rings)
                for ra, re_ in zip(ca.rings, ce.rings):
                    assert ra.shape == re_.shape
                    # the same points up to a cyclic shift (the ring may start at another vertex), within
                    # OCCT's intersection accuracy: a boundary's crossing with a box side comes from another
                    # intersection (a curve piece with a mid-line instead of the whole curve with a run of
                    # sides), seen up to 1.5e-7 apart on the blade (tolerances.geometry is 5.2e-6 there)
                    k = int(np.argmin(np.abs(re_ - ra[0]).sum(axis=1)))
                    dev = float(np.abs(np.roll(re_, -k, axis=0) - ra).max())
                    assert dev <= model.tolerances.geometry, (b, r, dev)
                    worst = max(worst, dev / side)
    assert n_cells > len(parents)
    assert worst <= 1e-6


def test_only_quadrants_use_parents() -> None:
    """Boxes that are not quadrants of a cached box (shifted by a third of their side, or of another
    size) are split from the region faces."""
    model = _example("paper_h2").model
    parents = exload.cut_boxes(model, 4)
    with model.cell_cache():
        model.box_cells_many(parents)
        kids = _quadrants(parents)
        side = kids[0, 2] - kids[0, 0]
        assert model._cached_parents(kids) is not None
        assert model._cached_parents(kids + np.array([side / 3, 0, side / 3, 0])) is None
        assert model._cached_parents(parents) is None
        with model.cell_cache():  # nested: the outer context keeps its cache
            assert len(model._cell_cache) == len(parents)
        assert model._cell_cache is not None
    assert model._cell_cache is None


def test_pipeline_forgets_the_cache_and_is_deterministic() -> None:
    model = _example("paper_h2").model
    a = hc.mesh_model(model, 4, 0.5)
    assert model._cell_cache is None
    b = hc.mesh_model(model, 4, 0.5)
    assert np.array_equal(a.mesh.points, b.mesh.points)
    assert np.array_equal(a.mesh.blocks[0].nodes, b.mesh.blocks[0].nodes)


def test_check_piece_clips_like_the_whole_polygon() -> None:
    """The polygon check clips each box from the piece of the region's check polygon in its tile: the
    same area and length as clipping the whole polygon; a box across tiles gets the whole polygon."""
    import shapely

    model = _example("turbine_blade").model
    boxes = np.vstack([exload.cut_boxes(model, 5), _quadrants(exload.cut_boxes(model, 5))])
    n_tiled = 0
    for b in boxes:
        bx = tuple(float(v) for v in b)
        for r in range(model.n_regions):
            whole = shapely.clip_by_rect(model._check_polygon(r), *bx)
            piece = model._check_piece(r, bx)
            n_tiled += piece is not model._check_polygon(r)
            got = shapely.clip_by_rect(piece, *bx)
            assert got.area == pytest.approx(whole.area, rel=1e-10, abs=1e-15)
            assert got.length == pytest.approx(whole.length, rel=1e-10, abs=1e-15)
    assert n_tiled == len(boxes) * model.n_regions
    x0, y0, x1, y1 = model.bounds
    tile = max(x1 - x0, y1 - y0) / 16
    across = (x0 + 0.5 * tile, y0, x0 + 1.5 * tile, y0 + tile)
    assert model._check_piece(0, across) is model._check_polygon(0)
