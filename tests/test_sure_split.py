"""The quadtree's certificate that a cut box must split, without its cells (meshing.quadtree._sure_split on
features.HetObject.cell_clearance), against the cells themselves: on random boxes over the examples (the
turbine blade, the fibre cell, the paper example, the cadquery plate), and whole trees built with and
without it."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import shapely

sys.path.insert(0, str(Path(__file__).resolve().parent))
import exload  # noqa: E402

pytest.importorskip("build123d")

from meshing.balance import balanced  # noqa: E402
from meshing.protocol import BoxState  # noqa: E402
from meshing.quadtree import (  # noqa: E402
    Options, _evaluate, _Stats, _sure_by_arcs, _sure_split, build_quadtree, tree_statistics,
)
from meshing.sampling import grid_unit  # noqa: E402
from meshing.variation import VariationMetric, with_variation  # noqa: E402

NAMES = ["turbine_blade", "fibre_cell", "paper_h2", "plate_holes_cadquery"]


def _example(name: str):
    if name.endswith("cadquery"):
        pytest.importorskip("cadquery")
    return exload.example(name, "sure_split").model


def _random_cut_boxes(model, rng, levels, k) -> np.ndarray:
    """Up to ``k`` cut boxes per level of ``levels``: grid boxes shifted by random fractions of their side
    (off the quadtree's grid, so that boundaries meet their sides anywhere), with some grid ones."""
    out = []
    for level in levels:
        boxes = exload.cut_boxes(model, level)
        pick = boxes[rng.choice(len(boxes), size=min(len(boxes), k), replace=False)]
        side = pick[:, 2] - pick[:, 0]
        shift = rng.uniform(-0.5, 0.5, size=(len(pick), 2)) * side[:, None]
        shift[: len(pick) // 4] = 0.0  # a quarter on the grid
        moved = pick + np.hstack([shift, shift])
        state, _ = model.classify_boxes(moved)
        out.append(moved[np.asarray(state) == BoxState.CUT])
    return np.vstack(out)


class _NoCertificate:
    """The model without ``cell_clearance`` (the quadtree's general path: every cut box's cells)."""

    def __init__(self, model) -> None:
        self._m = model

    def __getattr__(self, name):
        if name in ("cell_clearance", "cell_vertex_arcs"):
            raise AttributeError(name)
        return getattr(self._m, name)


def _polys(cells):
    return [shapely.Polygon(c.rings[0], list(c.rings[1:])) for c in cells]


@pytest.mark.parametrize("name", NAMES)
def test_clearance_points_are_samples_of_one_cell(name):
    """Every point with a clearance that lies in a region is in the closed polygon of exactly one cell of
    its box, of that region (so it is among that cell's grid samples); no other cell's polygon comes
    within its clearance; and points whose discs overlap are in the same cell."""
    model = _example(name)
    rng = np.random.default_rng(11)
    boxes = _random_cut_boxes(model, rng, (4, 5, 6, 7), 12)
    n = 5
    g = boxes[:, None, :2] + (boxes[:, 2] - boxes[:, 0])[:, None, None] * grid_unit(n)[None]
    clr = model.cell_clearance(boxes, g)
    assert clr.shape == (len(boxes), n * n)
    reg = np.where(clr > 0, model.regions_of(g.reshape(-1, 2)).reshape(clr.shape), -1)
    assert (clr > 0).sum() > 2 * len(boxes)  # (not vacuous: most boxes have usable points)
    used_side = 0
    for b, pts, r, c, cells in zip(boxes, g, reg, clr, model.box_cells_many(boxes)):
        polys = _polys(cells)
        which = np.full(n * n, -1)
        for j in np.flatnonzero(r >= 0):
            hit = [k for k, pg in enumerate(polys) if shapely.intersects_xy(pg, *pts[j])]
            assert len(hit) == 1, (b.tolist(), pts[j].tolist(), hit)
            k = hit[0]
            assert cells[k].region == r[j]
            which[j] = k
            pt = shapely.Point(pts[j])
            for k2, pg in enumerate(polys):
                if k2 != k:
                    assert pt.distance(pg) >= c[j] * (1 - 1e-9), (b.tolist(), pts[j].tolist())
            on_side = pts[j][0] in (b[0], b[2]) or pts[j][1] in (b[1], b[3])
            used_side += on_side
        for j in np.flatnonzero((c > 0) & (r < 0)):  # in the void: no cell within its clearance
            assert all(shapely.Point(pts[j]).distance(pg) >= c[j] * (1 - 1e-9) for pg in polys)
        ok = np.flatnonzero(r >= 0)
        for i in ok:
            for j in ok:
                if r[i] == r[j] and np.hypot(*(pts[i] - pts[j])) < c[i] + c[j]:
                    assert which[i] == which[j]
    if name in ("turbine_blade", "fibre_cell"):
        assert used_side > 0  # (points on box sides are used where the side is clear)


@pytest.mark.parametrize("name", NAMES)
def test_arc_points_are_ring_vertices_of_one_cell(name):
    """Every group of ``cell_vertex_arcs`` lies (within its ``delta``) on the ring vertices of one cell of
    its box, of its region: the crossings at the ends of a perimeter arc and the corners on it."""
    model = _example(name)
    rng = np.random.default_rng(3)
    boxes = _random_cut_boxes(model, rng, (4, 5, 6, 7), 12)
    bi, rg, pts, offs, delta = model.cell_vertex_arcs(boxes)
    assert len(bi) > 0 and delta > 0
    cells = model.box_cells_many(boxes)
    for j in range(len(bi)):
        group = pts[offs[j]:offs[j + 1]]
        assert len(group) >= 2
        ok = False
        for c in cells[bi[j]]:
            if c.region != rg[j]:
                continue
            V = np.vstack(c.rings)
            d = np.abs(group[:, None, :] - V[None, :, :]).max(axis=2).min(axis=1)
            ok |= bool((d <= delta).all())
        assert ok, (boxes[bi[j]].tolist(), group.tolist())


@pytest.mark.parametrize("name,alpha", [("turbine_blade", 0.5), ("fibre_cell", 0.1), ("paper_h2", 0.02),
                                        ("plate_holes_cadquery", 0.02)])
def test_sure_boxes_have_a_cell_above_alpha(name, alpha):
    """A box either certificate (grid groups, perimeter arcs) calls sure has a cell whose d_max (as the
    quadtree computes it from the cells) exceeds alpha; in certified mode too."""
    model = _example(name)
    rng = np.random.default_rng(5)
    boxes = _random_cut_boxes(model, rng, (5, 6, 7, 8), 16)
    n_sure = n_arcs = 0
    for certified in (False, True):
        opts = Options(resolution=1, alpha=alpha, max_level=20, samples_per_side=5, certified=certified)
        if certified and model.lipschitz(0) is None:
            continue
        sure = _sure_split(model, boxes, 5, opts, _Stats())
        by_arcs = _sure_by_arcs(model, boxes, opts, _Stats())
        known = (np.full(len(boxes), int(BoxState.CUT), dtype=np.int8), np.full(len(boxes), -1, dtype=np.int64))
        ev = _evaluate(model, boxes, 6, True, opts, _Stats(), known=known)
        for i in np.flatnonzero(sure | by_arcs).tolist():
            assert (ev.cdmax[i] > alpha).any(), (boxes[i].tolist(), ev.cdmax[i].tolist())
        n_sure += int(sure.sum())
        n_arcs += int(by_arcs.sum())
        # the general path does not use the certificate
        assert not ev.sure.any()
    assert n_sure > 0 and n_arcs > 0


def _same_tree(a, b) -> None:
    assert a.n_leaves == b.n_leaves
    for f in ("level", "anchor", "type", "region", "dmax", "above_alpha", "cell_offsets", "cell_region",
              "cell_area", "cell_dmax", "cell_type"):
        assert getattr(a, f).tobytes() == getattr(b, f).tobytes(), f
    assert len(a.cell_rings) == len(b.cell_rings)
    assert all(len(p) == len(q) and all(x.tobytes() == y.tobytes() for x, y in zip(p, q))
               for p, q in zip(a.cell_rings, b.cell_rings))


@pytest.mark.parametrize("name,res,alpha,sure", [("turbine_blade", 4, 0.5, True), ("fibre_cell", 3, 0.2, True),
                                                 ("paper_h2", 4, 0.02, False),
                                                 ("plate_holes_cadquery", 4, 0.05, False)])
def test_tree_identical_with_and_without_the_certificate(name, res, alpha, sure):
    """The quadtree (and its balanced tree) is the same, bit for bit, with the certificate and without
    it; the boxes split without cells are counted in ``sure_split`` and not in the cell counts."""
    model = _example(name)
    a = build_quadtree(model, res, alpha)
    b = build_quadtree(_NoCertificate(model), res, alpha)
    _same_tree(a, b)
    _same_tree(balanced(a, model), balanced(b, model))
    k = a.counts["sure_split"]
    assert b.counts["sure_split"] == 0
    assert (k > 0) == sure or (not sure and k >= 0)
    assert tree_statistics(a)["sure_split"] == k
    # the cells of the sure boxes are not counted (no other count changes)
    for key in ("void", "homo", "het_in", "het_bound"):
        assert a.counts[key] == b.counts[key]
    assert a.info["n_box_cells_calls"] == b.info["n_box_cells_calls"] - k
    if sure:
        assert a.counts["het_c"] < b.counts["het_c"]


def test_tree_identical_with_a_variation_metric():
    """With a variation metric (d_max measured on transformed values) the certificate measures the same
    values: the same tree as without it."""
    model = _example("turbine_blade")
    metric = VariationMetric(lambda c: np.column_stack([3.0 * c[:, 0], c[:, -1] ** 2]), name="test")
    a = build_quadtree(with_variation(model, metric), 4, 0.8)
    b = build_quadtree(with_variation(_NoCertificate(model), metric), 4, 0.8)
    _same_tree(a, b)
    assert a.counts["sure_split"] > 0


@pytest.mark.parametrize("n", [3, 8])
def test_tree_identical_with_other_sample_grids(n):
    """Other ``samples_per_side`` (8: a spacing that is not a power of two of the side; 3: too coarse a
    grid for the blade's coating, only the perimeter arcs are sure): the same tree."""
    model = _example("turbine_blade")
    a = build_quadtree(model, 4, 0.5, samples_per_side=n)
    b = build_quadtree(_NoCertificate(model), 4, 0.5, samples_per_side=n)
    _same_tree(a, b)
    assert a.counts["sure_split"] > 0


def test_tree_identical_in_certified_mode():
    """Certified mode (d_max + 2 L r): the bound still holds; the same tree."""
    model = _example("fibre_cell")
    if model.lipschitz(0) is None:
        pytest.skip("no Lipschitz constant")
    a = build_quadtree(model, 3, 0.3, certified=True, max_level=6)
    b = build_quadtree(_NoCertificate(model), 3, 0.3, certified=True, max_level=6)
    _same_tree(a, b)
    assert a.counts["sure_split"] > 0


@pytest.mark.parametrize("name", ["turbine_blade", "paper_h2"])
def test_certificates_hold_for_the_splitter_cells(name):
    """The other way of building cells (``cells="splitter"``: OCCT's Splitter, the finer polygon where it
    fails the check): the clearance points are in one cell's closed polygon, the arcs' points within
    ``delta`` of one cell's ring vertices."""
    model = _example(name)
    rng = np.random.default_rng(17)
    # (grid boxes of one level at a time: the Splitter's box_cells_many wants disjoint boxes)
    parts = []
    for level in (5, 6, 7):
        grid = exload.cut_boxes(model, level)
        parts.append(grid[np.sort(rng.choice(len(grid), size=min(len(grid), 10), replace=False))])
    boxes = np.vstack(parts)
    n = 5
    g = boxes[:, None, :2] + (boxes[:, 2] - boxes[:, 0])[:, None, None] * grid_unit(n)[None]
    clr = model.cell_clearance(boxes, g)
    reg = np.where(clr > 0, model.regions_of(g.reshape(-1, 2)).reshape(clr.shape), -1)
    bi, rg, pts, offs, delta = model.cell_vertex_arcs(boxes)
    model.cells = "splitter"
    try:
        cells = [c for part in parts for c in model.box_cells_many(part)]
    finally:
        model.cells = "assembled"
    n_pts = 0
    for i, cs in enumerate(cells):
        polys = _polys(cs)
        for j in np.flatnonzero(reg[i] >= 0):
            hit = [k for k, pg in enumerate(polys) if shapely.intersects_xy(pg, *g[i, j])]
            assert len(hit) == 1 and cs[hit[0]].region == reg[i, j], (boxes[i].tolist(), g[i, j].tolist())
            n_pts += 1
    assert n_pts > 0 and len(bi) > 0
    for j in range(len(bi)):
        group = pts[offs[j]:offs[j + 1]]
        near = [bool((np.abs(group[:, None, :] - np.vstack(c.rings)[None]).max(axis=2).min(axis=1) <= delta).all())
                for c in cells[bi[j]] if c.region == rg[j]]
        assert any(near), (boxes[bi[j]].tolist(), group.tolist())
