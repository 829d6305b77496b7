"""features.cells: the cut-box cells assembled from the region edges (``cells="assembled"``, the default)
equal the OCCT Splitter's (``cells="splitter"``, the reference): the same regions per box, the same number
of cells, the same areas (to 1e-9 of the box area), ring points on the true curves, the same crossing
points (bit for bit in the two boxes that share a side); and every degenerate configuration is either
handled (a vertex or a crossing at a box corner, an edge along a box side, a tangency) or falls back to
the Splitter, counted in ``cell_fallbacks``."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from features.functions import Uniform
from features.hft import Feature, Model, Union
from features.materials import Material
from features.model import HetObject

sys.path.insert(0, str(Path(__file__).resolve().parent))
import exload  # noqa: E402

bd = pytest.importorskip("build123d")

MATS = [Material("a", E=1.0, nu=0.3), Material("b", E=2.0, nu=0.3)]


def _example(name: str) -> HetObject:
    if name.endswith("cadquery"):
        pytest.importorskip("cadquery")
    return exload.example(name, "cells_assembled").model


def _both(model: HetObject, boxes: np.ndarray) -> tuple[list, list, dict]:
    """The assembled cells, the Splitter's, and the fallbacks of the assembled call. The (region, box)
    pairs where the Splitter's cells failed the polygon check (the blade's seam) are put in
    ``model.splitter_failed`` (their reference is the polygon then, not the Splitter); the assembled
    cells must never fail it."""
    model.cells = "splitter"
    n0 = len(model.kernel_fallbacks)
    try:
        ref = model.box_cells_many(boxes)
    finally:
        model.cells = "assembled"
    model.splitter_failed = set(model.kernel_fallbacks[n0:])
    before = dict(model.cell_fallbacks)
    n1 = len(model.kernel_fallbacks)
    got = model.box_cells_many(boxes)
    assert len(model.kernel_fallbacks) == n1, model.kernel_fallbacks[n1:]
    new = {k: v - before.get(k, 0) for k, v in model.cell_fallbacks.items() if v - before.get(k, 0)}
    return got, ref, new


def _on_box(p: np.ndarray, b: np.ndarray, tol: float) -> np.ndarray:
    return ((np.abs(p[:, 0] - b[0]) <= tol) | (np.abs(p[:, 0] - b[2]) <= tol)
            | (np.abs(p[:, 1] - b[1]) <= tol) | (np.abs(p[:, 1] - b[3]) <= tol))


def _curve_distance(model: HetObject, p: np.ndarray) -> np.ndarray:
    """Distance of each point ``(n, 2)`` to the nearest model edge (exact projection)."""
    n = len(model.edges)
    d = np.full(len(p), np.inf)
    for k in range(n):
        q = model.project(p, np.full(len(p), k))
        d = np.minimum(d, np.hypot(*(q - p).T))
    return d


def _assert_equal_cells(model: HetObject, boxes: np.ndarray, got: list, ref: list) -> None:
    assert len(got) == len(ref) == len(boxes)
    for b, cg, cr in zip(boxes, got, ref):
        side = b[2] - b[0]
        full = (b[2] - b[0]) * (b[3] - b[1])
        assert sorted({c.region for c in cg}) == sorted({c.region for c in cr}), b
        for r in {c.region for c in cr}:
            if (r, tuple(float(v) for v in b)) in getattr(model, "splitter_failed", ()):
                continue
            a = [c for c in cg if c.region == r]
            e = [c for c in cr if c.region == r]
            assert len(a) == len(e), (b, r)
            assert abs(sum(c.area for c in a) - sum(c.area for c in e)) <= 1e-9 * full, (b, r)
            for ca in a:
                assert ca.area > 0
                for ring in ca.rings:
                    assert ring.shape[1] == 2 and len(ring) >= 3
                    inb = (ring[:, 0] >= b[0]) & (ring[:, 0] <= b[2]) & (ring[:, 1] >= b[1]) & (ring[:, 1] <= b[3])
                    assert inb.all(), b  # snapped: exactly inside the closed box
                    on = _on_box(ring, b, 1e-12 * side)
                    # points off the box boundary lie on the true curves (chord points of the pieces)
                    if (~on).any():
                        assert _curve_distance(model, ring[~on]).max() <= 1e-9 * side, (b, r)
                    # crossing points (on the boundary, not corners) are on the curves and are the
                    # Splitter's (within 1e-9 of the side: 3e-12 at worst, measured)
                    corner = (np.isin(ring[:, 0], b[[0, 2]]) & np.isin(ring[:, 1], b[[1, 3]]))
                    cross = ring[on & ~corner]
                    if len(cross):
                        assert _curve_distance(model, cross).max() <= 1e-9 * side, (b, r)
                        theirs = np.vstack([g for c in e for g in c.rings])
                        dist = np.min(np.hypot(*(cross[:, None, :] - theirs[None, :, :]).transpose(2, 0, 1)), axis=1)
                        assert dist.max() <= 1e-9 * side, (b, r, dist.max())


def _assert_shared_sides_agree(cells: list, boxes: np.ndarray) -> None:
    """A crossing on a side shared by two boxes of one level is the same point, bit for bit, in both."""

    def side_points(cs, axis, v, lo, hi):
        return {p for c in cs for g in c.rings for p in map(tuple, g.tolist()) if p[axis] == v and lo < p[1 - axis] < hi}

    # the left / bottom side of every box by (axis, value, extent)
    first = {}
    for b, cs in zip(boxes, cells):
        first[(0, b[0], b[1], b[3])] = side_points(cs, 0, b[0], b[1], b[3])
        first[(1, b[1], b[0], b[2])] = side_points(cs, 1, b[1], b[0], b[2])
    n = 0
    for b, cs in zip(boxes, cells):
        for key in ((0, b[2], b[1], b[3]), (1, b[3], b[0], b[2])):
            if key in first:
                assert side_points(cs, *key) == first[key], (b, key)
                n += len(first[key])
    assert n > 0


@pytest.mark.parametrize("name,levels", [
    ("paper_h2", (3, 6)), ("turbine_blade", (4, 6)), ("fibre_cell", (3, 4)), ("plate_holes_build123d", (4, 6)),
    ("plate_holes_cadquery", (5,)), ("twin_part", (4, 6)), ("vm305_plate", (3,)),
])
def test_assembled_cells_equal_the_splitter_cells_on_the_examples(name, levels):
    model = _example(name)
    for level in levels:
        boxes = exload.cut_boxes(model, level)
        if name == "vm305_plate":  # the plate is its bounding square: no cut box at any level
            assert len(boxes) == 0
            continue
        got, ref, fb = _both(model, boxes)
        assert not fb, fb
        _assert_equal_cells(model, boxes, got, ref)
        _assert_shared_sides_agree(got, boxes)
        assert not model.splitter_failed or name == "turbine_blade"  # the Splitter's seam failures


@pytest.mark.parametrize("name", ["paper_h2", "turbine_blade", "fibre_cell", "twin_part"])
def test_random_box_sets_of_several_levels(name):
    """Random subsets of the cut boxes of three levels, and a level's boxes with some split into
    quadrants (mixed sizes, as after balancing): the same cells as the Splitter's."""
    model = _example(name)
    rng = np.random.default_rng(7)
    for level in (3, 5, 7):
        boxes = exload.cut_boxes(model, level)
        pick = boxes[np.sort(rng.choice(len(boxes), size=min(len(boxes), 24), replace=False))]
        got, ref, fb = _both(model, pick)
        assert not fb
        _assert_equal_cells(model, pick, got, ref)
    boxes = exload.cut_boxes(model, 4)
    mixed = [boxes[0::2]]
    for b in boxes[1::2]:
        h = 0.5 * (b[2] - b[0])
        mixed.append(np.array([[b[0] + dx, b[1] + dy, b[0] + dx + h, b[1] + dy + h] for dx in (0, h) for dy in (0, h)]))
    mixed = np.vstack(mixed)
    got, ref, fb = _both(model, mixed)
    assert not fb
    _assert_equal_cells(model, mixed, got, ref)


def test_classify_boxes_equal_the_splitter_states():
    """The doubtful boxes of classify_boxes settled by the assembled cells' areas: the same states and
    regions as by the Splitter / the Commons, on every level 2..7 of the blade and the paper example."""
    for name in ("paper_h2", "turbine_blade"):
        model = _example(name)
        x0, y0, x1, y1 = model.bounds
        size = max(x1 - x0, y1 - y0)
        for level in range(2, 8):
            n = 2 ** level
            i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
            lo = np.column_stack([x0 + i.ravel() * size / n, y0 + j.ravel() * size / n])
            b = np.hstack([lo, lo + size / n])
            model.cells = "splitter"
            s1, r1 = model.classify_boxes(b)
            model.cells = "assembled"
            s2, r2 = model.classify_boxes(b)
            assert np.array_equal(s1, s2) and np.array_equal(r1, r2), (name, level)


# ---------------------------------------------------------------------------------------------------
# degenerate configurations


def _strips(x: float) -> HetObject:
    left = bd.Pos(x / 2, 0.5) * bd.Rectangle(x, 1.0)
    right = bd.Pos((1.0 + x) / 2, 0.5) * bd.Rectangle(1.0 - x, 1.0)
    return Union(Feature(left.faces()[0], Uniform((1, 0)), "left"),
                 Feature(right.faces()[0], Uniform((0, 1)), "right")).evaluate(MATS)


QUAD = np.array([[0.25, 0.25, 0.5, 0.5], [0.5, 0.25, 0.75, 0.5], [0.25, 0.5, 0.5, 0.75], [0.5, 0.5, 0.75, 0.75]])


@pytest.mark.parametrize("eps", [0.0, 2e-6, -2e-6, 3e-7, -3e-7])
def test_interface_on_or_near_a_shared_box_side(eps):
    """A straight interface exactly on a side shared by two boxes belongs to the box on its left (each
    box gets one cell of one region); a hair off it, the sliver is its own cell, exactly (the assembled
    cells keep a sliver closer than OCCT's tolerance too: 0.5 x |eps|)."""
    model = _strips(0.5 + eps)
    got, ref, fb = _both(model, QUAD)
    assert not fb
    for cs in got:
        assert abs(sum(c.area for c in cs) - 0.0625) < 1e-15
    a0 = sum(c.area for cs in got for c in cs if c.region == 0)
    assert a0 == pytest.approx(0.5 * (0.25 + eps), abs=1e-15)
    if eps == 0.0:
        assert [len(cs) for cs in got] == [1, 1, 1, 1]
        assert [cs[0].region for cs in got] == [0, 1, 0, 1]
    if abs(eps) > 1e-6:  # beyond OCCT's tolerance the Splitter agrees cell for cell
        _assert_equal_cells(model, QUAD, got, ref)


def _single(face) -> HetObject:
    return Model(Feature(face, Uniform((1, 0)), "part"), MATS)


def _grid(model: HetObject, level: int) -> np.ndarray:
    return exload.cut_boxes(model, level)


def test_edges_through_box_corners_and_vertices_on_grid_lines():
    """A triangle whose hypotenuse runs through grid corners and whose vertices are grid points, and the
    same triangle with its top vertex 1e-12 off the corner (within the merge tolerance): handled without a
    fallback, the Splitter's cells."""
    for top in (1.0, 1.0 + 1e-12):
        tri = bd.Polygon((0.0, 0.0), (1.0, 0.0), (1.0, top), align=None)
        model = _single(tri.faces()[0] if hasattr(tri, "faces") else tri)
        for level in (2, 4):
            boxes = _grid(model, level)
            got, ref, fb = _both(model, boxes)
            assert not fb
            _assert_equal_cells(model, boxes, got, ref)
            total = sum(c.area for cs in got for c in cs)
            assert total == pytest.approx(sum(c.area for cs in ref for c in cs), abs=1e-12)


def test_tangent_circles_are_split_at_the_tangency():
    """Circles tangent to grid lines (the hole of twin_part touches x = 40 and y = 15, 35; a disc inside a
    box touching its sides): handled at the tangency point, no fallback, the Splitter's cells."""
    model = _example("twin_part")
    asm = model._assembler_for()
    n0 = asm.tangencies
    boxes = exload.cut_boxes(model, 5)
    got, ref, fb = _both(model, boxes)
    assert not fb and asm.tangencies > n0
    _assert_equal_cells(model, boxes, got, ref)
    # a disc inscribed in a box (touching its four sides from inside, its neighbour's from outside), and
    # a square with that disc as a hole: there the box holds four corner cells that meet at the tangencies
    disc = bd.Pos(0.5, 0.5) * bd.Circle(0.25)
    holed = bd.Pos(0.5, 0.5) * bd.Rectangle(1.0, 1.0) - disc
    boxes = np.array([[0.25, 0.25, 0.75, 0.75], [0.75, 0.25, 1.25, 0.75]])
    for face, want, n_cells in ((disc.faces()[0], (np.pi / 16, 0.0), (1, 0)),
                                (holed.faces()[0], (0.25 - np.pi / 16, 0.125), (4, 1))):
        model = _single(face)
        got, ref, fb = _both(model, boxes)
        assert not fb
        for k in range(2):
            assert sum(c.area for c in got[k]) == pytest.approx(want[k], rel=1e-12, abs=1e-15)
            assert len(got[k]) == n_cells[k]
        _assert_equal_cells(model, boxes, got, ref)


def test_tangency_beyond_a_box_corner_falls_back():
    """A circle cutting a box side by less than the merge tolerance next to (not at) the box's corner: the
    near-tangent crossings cannot be certified; the box goes to the Splitter, counted."""
    model = _single((bd.Circle(1.0)).faces()[0])
    eps = 0.25 * model.tolerances.merge
    X = 1.0 - eps  # the line x = X cuts the circle at y = +-sqrt(2 eps): inside the side's extent
    box = np.array([[X - 0.5, -0.5, X, -1e-7], [X - 0.5, 0.3, X, 0.8]])
    got, ref, fb = _both(model, box)
    assert fb == {"tangency beyond a corner": 1}
    assert sum(c.area for c in got[0]) == pytest.approx(sum(c.area for c in ref[0]), rel=1e-12)


def test_unsupported_curves_fall_back():
    """An ellipse (no closed form here) makes every box it enters a Splitter box, counted."""
    model = _single(bd.Ellipse(2.0, 1.0).faces()[0])
    boxes = _grid(model, 3)
    got, ref, fb = _both(model, boxes)
    assert fb.get("curve type", 0) == len(boxes)
    for cg, cr in zip(got, ref):
        assert [c.area for c in cg] == [c.area for c in cr]


def test_inconsistent_boxes_fall_back():
    """Whatever the construction refuses (here: every box, by a construction that raises) goes to the
    Splitter: the same cells as cells='splitter', the reason counted."""
    from features.cells import CellAssembler, Degenerate

    model = _example("paper_h2")
    boxes = exload.cut_boxes(model, 4)

    class Refuses(CellAssembler):
        def _box_pieces_cells(self, *a, **k):
            raise Degenerate("walk")

    real = model._assembler_for()
    model._assembler = Refuses.__new__(Refuses)
    model._assembler.__dict__.update(real.__dict__)
    try:
        got, ref, fb = _both(model, boxes)
    finally:
        model._assembler = real
    assert fb == {"walk": len(boxes)}
    for cg, cr in zip(got, ref):
        assert [c.area for c in cg] == [c.area for c in cr]


def test_cells_option():
    model = _example("paper_h2")
    assert model.cells == "assembled"
    with pytest.raises(Exception, match="cells must be one of"):
        HetObject(model.regions, model.region_functions, model.region_names, model.materials, cells="boolean")


def test_green_many_equals_green():
    """SplineImage.green_many (the batched Green integrals of the assembled cells) equals green() range
    by range on the blade's periodic B-splines, for ranges within a span, across spans and the seam."""
    from features.geometry import curve_image

    model = _example("turbine_blade")
    rng = np.random.default_rng(3)
    for k, e in enumerate(model.edges):
        img = curve_image(e, None)
        if img is None:
            continue
        a, b = img.first, img.last
        u0 = rng.uniform(a, b, 40)
        u1 = np.minimum(u0 + rng.uniform(0, 0.3, 40) * (b - a), b)
        u0[:3], u1[:3] = a, (b, a + 1e-3, img.breaks[2])  # whole, tiny, exactly to a knot
        ox, oy = rng.uniform(-1, 1, 40), rng.uniform(-1, 1, 40)
        got = img.green_many(u0, u1, ox, oy)
        want = np.array([img.green(*t) for t in zip(u0, u1, ox, oy)])
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13 * np.abs(want).max())


def test_bezier_boundary():
    """A face bounded by a cubic Bezier curve and a line (x-monotone pieces from the derivative's roots,
    crossings by bisection, Green by the spline quadrature): the Splitter's cells, no fallback."""
    pts = [(0.0, 0.0), (-0.5, 0.8), (1.5, 1.0), (1.0, 0.0)]  # x not monotone: two extrema
    with bd.BuildSketch() as sk:
        with bd.BuildLine():
            bd.Bezier(*pts)
            bd.Line(pts[-1], pts[0])
        bd.make_face()
    model = _single(sk.sketch.faces()[0])
    assert any(a.GetType().name == "GeomAbs_BezierCurve" for a in model._adaptors)
    for level in (2, 3, 5):
        # a grid whose lines keep clear of the base line y = 0 (the model's bounds start 1e-7 below it,
        # within OCCT's tolerance: the Splitter would add a sliver there, see the strips above)
        n = 2 ** level
        i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        lo = np.column_stack([-0.55 + i.ravel() * 2.2 / n, -0.37 + j.ravel() * 2.2 / n])
        boxes = np.hstack([lo, lo + 2.2 / n])
        boxes = boxes[model.classify_boxes(boxes)[0] == 2]
        got, ref, fb = _both(model, boxes)
        assert not fb
        _assert_equal_cells(model, boxes, got, ref)
