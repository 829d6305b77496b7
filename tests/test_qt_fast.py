"""The quadtree stage's array fast paths against their general (box by box) versions: the perimeter arcs of
the split certificate (``CellAssembler.perimeter_arc_arrays`` against ``perimeter_arcs``) and the B-spline
crossing prefetch (the same cache as asking box by box), on random boxes over the examples (the turbine
blade, the fibre cell, the paper example, the cadquery plate, the twin part's tangent hole) and on
degenerate models (an edge along a box side, an unsupported curve)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import exload  # noqa: E402

bd = pytest.importorskip("build123d")

import features.model as fmodel  # noqa: E402
from features.cells import _BSPLINE, _LINE, CellAssembler  # noqa: E402
from features.functions import Uniform  # noqa: E402
from features.hft import Feature, Model, Union  # noqa: E402
from features.materials import Material  # noqa: E402

NAMES = ["turbine_blade", "fibre_cell", "paper_h2", "plate_holes_cadquery", "twin_part", "blob"]
MATS = [Material("a", E=1.0, nu=0.3), Material("b", E=2.0, nu=0.3)]


def _example(name: str):
    if name == "blob":
        return _blob()
    if name.endswith("cadquery"):
        pytest.importorskip("cadquery")
    return exload.example(name, "qt_fast").model


def _fresh(model) -> CellAssembler:
    """A new assembler of ``model`` (empty caches), as ``HetObject._assembler_for`` builds it."""
    return CellAssembler(model._edges, model._adaptors, model._ends, model._edge_regions, model._curve_images,
                         model._tol.merge, model._tol.size, fmodel._curve_param_list,
                         model._point_in, model._points_in)


def _boxes(model, rng, levels, k, mixed: bool = False) -> np.ndarray:
    """Up to ``k`` boxes per level: cut grid boxes, three quarters shifted by random fractions of their
    side (boundaries meet their sides anywhere); with ``mixed`` the levels come in one array."""
    out = []
    for level in levels:
        boxes = exload.cut_boxes(model, level)
        if len(boxes) == 0:
            continue
        pick = boxes[rng.choice(len(boxes), size=min(len(boxes), k), replace=False)]
        side = pick[:, 2] - pick[:, 0]
        shift = rng.uniform(-0.5, 0.5, size=(len(pick), 2)) * side[:, None]
        shift[: len(pick) // 4] = 0.0
        out.append(pick + np.hstack([shift, shift]))
    return [np.vstack(out)] if mixed else out


def _flat(arcs):
    return [(i, r, np.array(p, dtype=float).reshape(-1, 2)) for i, a in enumerate(arcs) for r, p in a]


def _assert_same_arcs(asm: CellAssembler, boxes: np.ndarray, gap: float) -> int:
    B = [tuple(x) for x in boxes.tolist()]
    asm.prefetch(B)
    ref = _flat(asm.perimeter_arcs(B, gap))
    bi, rg, pts, sizes = asm.perimeter_arc_arrays(B, gap)
    assert len(bi) == len(rg) == len(sizes) == len(ref)
    assert pts.shape == (int(sizes.sum()), 2)
    offs = np.r_[0, np.cumsum(sizes)]
    for j, (i, r, p) in enumerate(ref):
        assert (int(bi[j]), int(rg[j])) == (i, r), j
        assert np.array_equal(pts[offs[j]:offs[j + 1]], p), j  # bit for bit
    return len(ref)


@pytest.mark.parametrize("name", NAMES)
def test_perimeter_arc_arrays_equal_perimeter_arcs(name):
    """The same arcs (box, region, points bit for bit, order) as the box-by-box walk, for boxes of one
    level, on and off the grid, with the certificate's gap and with larger gaps (more boxes refused), and
    for boxes of several sizes in one call."""
    model = _example(name)
    rng = np.random.default_rng(7)
    asm = _fresh(model)
    n = 0
    for boxes in _boxes(model, rng, (3, 4, 5, 6, 7), 40) + _boxes(model, rng, (4, 6, 8), 30, mixed=True):
        side = float(np.min(boxes[:, 2] - boxes[:, 0]))
        for gap in (1e-3 * side, 2e-2 * side, 0.2 * side):
            n += _assert_same_arcs(asm, boxes, gap)
    assert n > 0
    # and through the model's own assembler (its caches already warm from other calls)
    b = _boxes(model, rng, (6,), 50)[0]
    _assert_same_arcs(model._assembler_for(), b, 1e-3 * float(np.min(b[:, 2] - b[:, 0])))


def test_perimeter_arc_arrays_on_degenerate_models():
    """A straight interface on a box side (refused by both), an ellipse (an unsupported curve: refused),
    boxes whose sides pass through a model vertex, and no boxes at all."""
    left = bd.Pos(0.25, 0.5) * bd.Rectangle(0.5, 1.0)
    right = bd.Pos(0.75, 0.5) * bd.Rectangle(0.5, 1.0)
    strips = Union(Feature(left.faces()[0], Uniform((1, 0)), "left"),
                   Feature(right.faces()[0], Uniform((0, 1)), "right")).evaluate(MATS)
    ellipse = Model(Feature(bd.Ellipse(2.0, 1.0).faces()[0], Uniform((1, 0)), "part"), MATS)
    tri = Model(Feature(bd.Polygon((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), align=None).faces()[0],
                        Uniform((1, 0)), "part"), MATS)
    rng = np.random.default_rng(3)
    for model in (strips, ellipse, tri):
        asm = _fresh(model)
        for level in (2, 3, 4):
            grid = exload.cut_boxes(model, level)
            if len(grid) == 0:
                continue
            shift = rng.uniform(-0.3, 0.3, size=(len(grid), 2)) * (grid[:, 2:3] - grid[:, 0:1])
            for boxes in (grid, grid + np.hstack([shift, shift])):
                _assert_same_arcs(asm, boxes, 1e-3 * float(grid[0, 2] - grid[0, 0]))
        bi, rg, pts, sizes = asm.perimeter_arc_arrays([], 1e-3)
        assert len(bi) == len(rg) == len(sizes) == 0 and pts.shape == (0, 2)
    # the strips' boxes on the interface x = 0.5 are refused, the ellipse's are all refused
    asm = _fresh(strips)
    boxes = np.array([[0.25, 0.25, 0.5, 0.5], [0.5, 0.25, 0.75, 0.5]])
    assert len(asm.perimeter_arc_arrays([tuple(b) for b in boxes.tolist()], 1e-4)[0]) == 0
    e_boxes = exload.cut_boxes(ellipse, 3)
    assert len(_fresh(ellipse).perimeter_arc_arrays([tuple(b) for b in e_boxes.tolist()], 1e-4)[0]) == 0


def _prefetch_box_by_box(asm: CellAssembler, boxes) -> None:
    """The prefetch as it was written box by box (the reference)."""
    splines = [E for E in asm._E if E.kind == _BSPLINE and E.ok]
    bx = np.asarray(boxes, dtype=float).reshape(-1, 4)
    tol_all = np.maximum(1e-9 * np.maximum(bx[:, 2] - bx[:, 0], bx[:, 3] - bx[:, 1]), asm._merge)
    for E in splines:
        b = E.bounds
        for axis in (0, 1):
            want: dict[float, list[float]] = {}
            for col in (axis, axis + 2):
                v = bx[:, col]
                m = (v >= b[axis]) & (v <= b[axis + 2]) & (bx[:, 1 - axis] <= b[3 - axis]) \
                    & (bx[:, 3 - axis] >= b[1 - axis])
                for c, t in zip(v[m].tolist(), tol_all[m].tolist()):
                    if (E.k, axis, c, t) not in asm._roots:
                        want.setdefault(t, []).append(c)
            for t, cs in want.items():
                asm._spline_batch(E, axis, sorted(set(cs)), t)


def _blob():
    """A closed periodic B-spline face (a wobbly disc) with a straight-sided hole."""
    pts = [(np.cos(t) * (1.0 + 0.2 * np.sin(3 * t)), np.sin(t) * (1.0 + 0.2 * np.sin(3 * t)))
           for t in np.linspace(0.0, 2 * np.pi, 9)[:-1]]
    outer = bd.make_face(bd.Spline(*pts, periodic=True))
    face = outer - bd.Rectangle(0.4, 0.3)
    return Model(Feature(face.faces()[0], Uniform((1, 0)), "blob"), MATS)


@pytest.mark.parametrize("name", ["turbine_blade", "blob"])
def test_prefetch_fills_the_same_cache(name):
    """The prefetch by distinct lines computes the same (edge, line) crossings, the same floats, as the
    box-by-box prefetch, over a sequence of calls (levels and sizes mixed, some lines already cached)."""
    model = _example(name)
    rng = np.random.default_rng(5)
    a, b = _fresh(model), _fresh(model)
    calls = _boxes(model, rng, (4, 5, 6), 60) + _boxes(model, rng, (5, 7), 40, mixed=True)
    calls += [calls[0], calls[-1][::2]]  # (lines prefetched before: skipped by CellAssembler._fetched)
    for boxes in calls:
        B = [tuple(x) for x in boxes.tolist()]
        a.prefetch(B)
        _prefetch_box_by_box(b, B)
        assert a._roots.keys() == b._roots.keys()
        for key, got in a._roots.items():
            assert repr(got) == repr(b._roots[key]), key
    assert len(a._roots) > 0


@pytest.mark.parametrize("name", ["turbine_blade", "fibre_cell", "paper_h2", "plate_holes_cadquery"])
def test_cells_samples_flat_on_model_cells(name):
    """The samples of the models' own cells (grid points on the box sides, on straight interfaces, at the
    corners; cells with holes) from the prepared polygons are the per-cell samples (one unprepared
    polygon each), bit for bit."""
    from meshing.sampling import cell_samples, cells_samples_flat

    model = _example(name)
    rng = np.random.default_rng(9)
    for boxes in _boxes(model, rng, (4, 6, 8), 40):
        cells = model.box_cells_many(boxes)
        rings = [c.rings for cs in cells for c in cs]
        bx = np.array([b for b, cs in zip(boxes, cells) for _c in cs]).reshape(-1, 4)
        pts, sizes = cells_samples_flat(rings, bx, 5)
        want = [cell_samples(r, b, 5) for r, b in zip(rings, bx)]
        assert sizes.tolist() == [len(w) for w in want]
        assert pts.tobytes() == (np.vstack(want) if want else np.zeros((0, 2))).tobytes()


def _cells_key(cells):
    return [(c.region, c.area, [r.tobytes() for r in c.rings]) for c in cells]


@pytest.mark.parametrize("name,res,alpha,certified", [
    ("turbine_blade", 4, 0.5, False), ("turbine_blade", 3, 0.5, True), ("fibre_cell", 4, 0.1, False),
    ("fibre_cell", 4, 0.1, True), ("paper_h2", 6, 0.1, False),
])
def test_balance_round_in_one_evaluation_equals_one_per_level(name, res, alpha, certified, monkeypatch):
    """The balancing evaluates every level of a round in one call (each level's quadrants sampled with
    its first box's side): the same states, quadrant and cell d_max (bit for bit) and cells as one call
    per level (the way it was done), certified mode included."""
    import meshing.balance as mb
    from meshing.balance import balanced
    from meshing.quadtree import _evaluate, build_quadtree

    model = _example(name)
    seen = []

    def spy(model_, boxes, level, need, opts, st, known=None, may_split=False, sides=None):
        ev = _evaluate(model_, boxes, level, need, opts, st, known=known, may_split=may_split, sides=sides)
        seen.append((boxes, known, sides, opts, st, ev))
        return ev

    monkeypatch.setattr(mb, "_evaluate", spy)
    with model.cell_cache():
        tree = build_quadtree(model, res, alpha, certified=certified)
        balanced(tree, model)
    multi = 0
    for boxes, (state, region), sides, opts, st, ev in seen:
        assert sides is not None and sides.shape == (len(boxes),)
        runs = np.split(np.arange(len(boxes)), np.flatnonzero(np.diff(sides) != 0) + 1)
        multi += len(runs) > 1
        for run in runs:
            one = _evaluate(model, boxes[run], 0, True, opts, st, known=(state[run], region[run]))
            assert float(boxes[run][0, 2] - boxes[run][0, 0]) == float(sides[run[0]])
            assert np.array_equal(one.state, ev.state[run])
            assert one.qdmax.tobytes() == ev.qdmax[run].tobytes()
            for j, i in enumerate(run.tolist()):
                assert (j in one.cells) == (i in ev.cells)
                if i in ev.cells:
                    assert _cells_key(one.cells[j]) == _cells_key(ev.cells[i])
                    assert one.cdmax[j].tobytes() == ev.cdmax[i].tobytes()
    assert seen
    if name == "turbine_blade" and not certified:
        assert multi > 0  # (rounds with several levels met)


@pytest.mark.parametrize("name", ["turbine_blade", "fibre_cell"])
def test_arcs_tested_boxes(name):
    """``_sure_by_arcs``'s ``tested`` boxes (those the grid certificate then skips) are the boxes with an
    arc, every sure box among them; and the trees are the same with the certificates and without."""
    from meshing.quadtree import Options, _Stats, _sure_by_arcs, build_quadtree

    model = _example(name)
    rng = np.random.default_rng(2)
    opts = Options(4, 0.1, 8, 5, False)
    for boxes in _boxes(model, rng, (5, 6, 7), 60):
        tested = np.zeros(len(boxes), dtype=bool)
        sure = _sure_by_arcs(model, boxes, opts, _Stats(), tested)
        bi = model.cell_vertex_arcs(boxes)[0]
        has = np.zeros(len(boxes), dtype=bool)
        has[bi] = True
        assert not (tested & ~has).any() and not (sure & ~tested).any()
        assert np.array_equal(sure, _sure_by_arcs(model, boxes, opts, _Stats()))

    class Plain:  # the model without the certificates
        def __init__(self, m):
            self._m = m

        def __getattr__(self, k):
            if k in ("cell_clearance", "cell_vertex_arcs"):
                raise AttributeError(k)
            return getattr(self._m, k)

    res, alpha = (4, 0.5) if name == "turbine_blade" else (4, 0.1)
    a = build_quadtree(model, res, alpha)
    b = build_quadtree(Plain(model), res, alpha)
    assert a.counts["sure_split"] > 0
    assert np.array_equal(a.level, b.level) and np.array_equal(a.anchor, b.anchor)
    assert a.dmax.tobytes() == b.dmax.tobytes() and a.cell_dmax.tobytes() == b.cell_dmax.tobytes()


class _AllPoints(CellAssembler):
    """The ring points as they were computed: every parameter of each curved piece evaluated, the ends
    then replaced by the piece's start and dropped (the reference for the interior-only evaluation)."""

    def _points(self, ring, bx, deflection):
        pts = []
        memo = self._piece_pts
        for kind, item in ring:
            if kind == "box":
                x0, y0, x1, y1 = bx
                pts.extend([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
                continue
            if kind == "side":
                pts.append(item[0])
                continue
            k, lo, hi, rev, pa, pb = item[:6]
            E = self._E[k]
            if E.kind == _LINE:
                pts.append(pa)
                continue
            key = (k, lo, hi, deflection)
            q0 = memo.get(key)
            if q0 is None:
                c = self._adaptors[k]
                closed = E.closed and lo == E.u0 and hi == E.u1
                q0 = [g.Coord()[:2] for g in map(c.Value, self._curve_params(c, lo, hi, deflection, closed))]
                memo[key] = q0
            q = q0[::-1] if rev else list(q0)
            q[0] = pa
            q.pop()
            pts.extend(q)
        return pts

    _ring_points = _points  # (every piece evaluated at once, none deferred to _resolve_pieces)


def _assembler_args(model):
    """The arguments ``HetObject`` builds its :class:`CellAssembler` with."""
    return (model._edges, model._adaptors, model._ends, model._edge_regions, model._curve_images,
            model._tol.merge, model._tol.size, fmodel._curve_param_list, model._point_in, model._points_in)


def _assert_same_cells(model, new, old, box_sets):
    """``new.cells_many`` equals ``old.cells_many`` on every box set: the same results, regions, cell
    order and ring points bit for bit (deflections as ``HetObject`` passes them)."""
    for boxes in box_sets:
        B = [tuple(x) for x in boxes.tolist()]
        cands = [model._candidates(x) for x in B]
        defl = [max(1e-3 * max(b[2] - b[0], b[3] - b[1]), model._tol.geometry) for b in B]
        got, want = new.cells_many(B, cands, defl), old.cells_many(B, cands, defl)
        assert len(got) == len(want)
        for g, w in zip(got, want):
            if isinstance(w, str):
                assert g == w
                continue
            assert list(g) == list(w)
            for r in w:
                assert [(a, [x.tobytes() for x in rg]) for a, rg in g[r]] == \
                    [(a, [x.tobytes() for x in rg]) for a, rg in w[r]]


@pytest.mark.parametrize("name", NAMES)
def test_ring_points_from_interior_evaluations(name):
    """The cells' rings, areas and regions, bit for bit, with the curved pieces' interior points alone
    evaluated and with every point evaluated (boxes of several levels, on and off the grid, both
    orders of the calls)."""
    model = _example(name)
    rng = np.random.default_rng(17)
    args = _assembler_args(model)
    new, old = CellAssembler(*args), _AllPoints(*args)
    _assert_same_cells(model, new, old,
                       _boxes(model, rng, (3, 5, 7, 8), 30) + _boxes(model, rng, (4, 6), 30, mixed=True))


def test_lipschitz_asked_once_per_region_and_build():
    """The quadtree asks ``model.lipschitz`` once per region per build (and the tree is the model's):
    certified and not."""
    from meshing.quadtree import build_quadtree

    model = _example("turbine_blade")

    class Counting:
        def __init__(self, m):
            self._m = m
            self.asked: dict[int, int] = {}

        def lipschitz(self, r):
            self.asked[r] = self.asked.get(r, 0) + 1
            return self._m.lipschitz(r)

        def __getattr__(self, k):
            return getattr(self._m, k)

    for certified in (False, True):
        c = Counting(model)
        tree = build_quadtree(c, 3, 0.5, certified=certified)
        ref = build_quadtree(model, 3, 0.5, certified=certified)
        assert c.asked and max(c.asked.values()) == 1
        assert np.array_equal(tree.anchor, ref.anchor) and tree.dmax.tobytes() == ref.dmax.tobytes()


@pytest.mark.parametrize("name,res,alpha", [("turbine_blade", 4, 0.5), ("fibre_cell", 4, 0.1), ("paper_h2", 5, 0.1)])
def test_balanced_keeps_the_unsplit_leaves_cells(name, res, alpha):
    """The balanced tree's cells, gathered from the tree's arrays and the new leaves': every leaf that
    balancing left alone has its cells bit for bit (regions, areas, d_max, types, rings); the offsets
    and arrays agree; a tree without violations comes back with the same arrays."""
    from meshing.balance import balanced
    from meshing.quadtree import build_quadtree
    from meshing.tree import CellType

    model = _example(name)
    with model.cell_cache():
        tree = build_quadtree(model, res, alpha)
        out = balanced(tree, model)
    n_cells = int(out.cell_offsets[-1])
    assert len(out.cell_region) == len(out.cell_area) == len(out.cell_dmax) == len(out.cell_rings) == n_cells
    assert np.array_equal(out.cell_type, np.where(out.cell_dmax <= alpha, int(CellType.HOMO_C), int(CellType.HET_C)))
    where = {(int(lv), int(a), int(b)): i for i, (lv, (a, b)) in enumerate(zip(tree.level, tree.anchor))}
    kept = 0
    for j, (lv, (a, b)) in enumerate(zip(out.level, out.anchor)):
        i = where.get((int(lv), int(a), int(b)))
        if i is None:
            continue
        kept += 1
        s0, s1 = tree.cell_offsets[i], tree.cell_offsets[i + 1]
        t0, t1 = out.cell_offsets[j], out.cell_offsets[j + 1]
        assert out.cell_region[t0:t1].tolist() == tree.cell_region[s0:s1].tolist()
        assert out.cell_area[t0:t1].tobytes() == tree.cell_area[s0:s1].tobytes()
        assert out.cell_dmax[t0:t1].tobytes() == tree.cell_dmax[s0:s1].tobytes()
        assert out.cell_type[t0:t1].tolist() == tree.cell_type[s0:s1].tolist()
        assert [[r.tobytes() for r in rg] for rg in out.cell_rings[t0:t1]] == \
            [[r.tobytes() for r in rg] for rg in tree.cell_rings[s0:s1]]
    assert kept > 0
    if out.info["balance"]["splits"] == 0:
        assert out.n_leaves == tree.n_leaves and np.array_equal(out.cell_offsets, tree.cell_offsets)
        assert out.cell_area.tobytes() == tree.cell_area.tobytes()


@pytest.mark.parametrize("name,res,alpha", [("turbine_blade", 4, 0.5), ("fibre_cell", 3, 0.1), ("paper_h2", 4, 0.05)])
def test_area_above_alpha_as_summed_leaf_by_leaf(name, res, alpha):
    """``info["area_above_alpha"]``: the leaves' cell areas summed as numpy sums each leaf's slice (one,
    two and more cells), then in leaf order: the same float as the leaf-by-leaf loop."""
    from meshing.balance import balanced
    from meshing.quadtree import build_quadtree
    from meshing.tree import QuadrantType

    model = _example(name)
    with model.cell_cache():
        tree = build_quadtree(model, res, alpha)
        out = balanced(tree, model)
    for t in (tree, out):
        above = np.flatnonzero(t.above_alpha)
        contrib = np.zeros(above.size)
        for j, i in enumerate(above.tolist()):
            if t.type[i] == QuadrantType.HOMO:
                contrib[j] = t.sides()[i] ** 2
            else:
                contrib[j] = float(t.cell_area[t.cell_offsets[i]:t.cell_offsets[i + 1]].sum())
        want = float(np.cumsum(contrib)[-1]) if contrib.size else 0.0
        assert t.info["area_above_alpha"] == want
        assert t.info["n_above_alpha"] == above.size
    if name == "fibre_cell":
        return  # (19k leaves: the every-leaf check below on the smaller trees)
    # and with every leaf above alpha
    from meshing.quadtree import _above_alpha_info

    t = out
    t.above_alpha[:] = True
    _above_alpha_info(t)
    contrib = [t.sides()[i] ** 2 if t.type[i] == QuadrantType.HOMO
               else float(t.cell_area[t.cell_offsets[i]:t.cell_offsets[i + 1]].sum()) for i in range(t.n_leaves)]
    assert t.info["area_above_alpha"] == float(np.cumsum(contrib)[-1])


def test_area_above_alpha_with_many_cells_per_leaf():
    """Leaves of 0 to 9 cells of random areas (numpy's sum of three or more is pairwise, not sequential):
    the same float as the leaf-by-leaf loop."""
    from meshing.protocol import Cell
    from meshing.quadtree import Options, _above_alpha_info, make_tree
    from meshing.tree import QuadrantType

    rng = np.random.default_rng(4)
    opts = Options(2, 0.1, 6, 5, False)
    n = 40
    cells = [[Cell(0, float(a), (np.zeros((3, 2)),)) for a in rng.random(int(k)) * 10.0 ** rng.uniform(-9, 0)]
             for k in rng.integers(0, 10, n)]
    typ = np.array([QuadrantType.HET_BOUND if c else QuadrantType.HOMO for c in cells], dtype=np.int8)
    tree = make_tree(np.zeros(2), 1.0, opts, np.full(n, 6, np.int8), np.column_stack([np.arange(n), np.zeros(n)]),
                     typ, np.zeros(n, np.int64), np.zeros(n), rng.random(n) < 0.7, cells,
                     [rng.random(len(c)) for c in cells], {}, {})
    _above_alpha_info(tree)
    above = np.flatnonzero(tree.above_alpha)
    contrib = [tree.sides()[i] ** 2 if not cells[i] else float(tree.cell_area[tree.cell_offsets[i]:tree.cell_offsets[i + 1]].sum())
               for i in above.tolist()]
    assert tree.info["area_above_alpha"] == float(np.cumsum(contrib)[-1])


@pytest.mark.parametrize("name", ["turbine_blade", "plate_holes_cadquery"])
def test_check_pieces_are_check_piece(name):
    """The polygon check's pieces found for many boxes at once are ``_check_piece``'s, box by box (the
    same cached tile pieces; the whole polygon for a box no tile contains), for boxes of all sizes."""
    model = _example(name)
    rng = np.random.default_rng(8)
    for boxes in _boxes(model, rng, (1, 2, 3, 4, 6, 8), 30, mixed=True):
        regs = [int(r) for r in rng.integers(0, model.n_regions, len(boxes))]
        got = model._check_pieces(boxes, regs)
        want = [model._check_piece(r, tuple(b)) for r, b in zip(regs, boxes.tolist())]
        assert len(got) == len(want) and all(a is b for a, b in zip(got, want))
    assert len(model._check_pieces(np.zeros((0, 4)), [])) == 0


# ------------------------------------------------------------------------------------------------------
# the curved pieces' parameters without OCCT's discretisation (CellAssembler._resolve_pieces)


def _pieces(model, rng, kind, n):
    """``n`` random pieces ``(adaptor, edge, u0, u1, deflection)`` of the model's edges of ``kind``: spans
    from 1e-4 to the whole edge, deflections 1e-4 to 1e-2 of the span's chord scale (the cells' range:
    1e-3 of a box side, pieces of about a side), some at the ends of the edge."""
    asm = _fresh(model)
    edges = [e for e in asm._E if e.kind == kind]
    out = []
    for i in range(n):
        E = edges[i % len(edges)]
        L = E.u1 - E.u0
        s = L * 10 ** rng.uniform(-4, 0)
        u0 = E.u0 if i % 7 == 0 else rng.uniform(E.u0, E.u1 - s)
        u1 = E.u1 if i % 11 == 0 else min(u0 + s, E.u1)
        chord = float(np.hypot(*np.ptp(E.evaluate(np.linspace(u0, u1, 5)), axis=0)))
        d = max(chord, 1e-9 * model._tol.size) * 10 ** rng.uniform(-4, -1.5)
        out.append((model._adaptors[E.k], E, float(u0), float(u1), float(d)))
    return asm, out


@pytest.mark.parametrize("name", ["turbine_blade", "paper_h2", "plate_holes_cadquery", "fibre_cell"])
def test_circle_params_replay_occt(name):
    """A circle's parameters replayed (``_circle_gcpnts``, tidied) are ``_curve_param_list``'s, bit for
    bit, on random pieces and on whole (closed) circles."""
    from features.cells import _CIRCLE, _circle_gcpnts, _tidy_params

    model = _example(name)
    rng = np.random.default_rng(5)
    _asm, pieces = _pieces(model, rng, _CIRCLE, 400)
    replayed = 0
    for c, E, u0, u1, d in pieces:
        closed = E.closed and u0 == E.u0 and u1 == E.u1
        us = _circle_gcpnts(u0, u1, d, c.Circle().Radius())
        if us is None:
            continue
        replayed += 1
        assert _tidy_params(us, u0, u1, closed) == fmodel._curve_param_list(c, u0, u1, d, closed)
    assert replayed >= 390


def test_spline_two_points_are_occt_two_points():
    """Where ``_spline_two_points`` is sure, OCCT's ``GCPnts_UniformDeflection`` gives the two ends alone
    (the tidied parameters: the linspace of 3), on random pieces of the turbine blade's B-spline edges
    with deflections around every threshold it decides; and it is sure of most of the pieces the
    quadtree meets (few OCCT calls left)."""
    from OCP.GCPnts import GCPnts_UniformDeflection

    from features.cells import _spline_two_points, _xy_spline
    from features.geometry import curve_image

    model = _example("turbine_blade")
    rng = np.random.default_rng(9)
    asm, pieces = _pieces(model, rng, _BSPLINE, 3000)
    n_sure = 0
    for E in {id(p[1]): p[1] for p in pieces}.values():
        mine = [p for p in pieces if p[1] is E and not (E.closed and p[2] == E.u0 and p[3] == E.u1)]
        c = model._adaptors[E.k]
        xy = _xy_spline(curve_image(model._edges[E.k], model._curve_images))
        u0, u1, d = (np.array([p[i] for p in mine]) for i in (2, 3, 4))
        sure = _spline_two_points(xy, c.Resolution(1e-7), u0, u1, d, 1e-10 * model._tol.size)
        for (_c, _E, a, b, dd), su in zip(mine, sure.tolist()):
            if su:
                g = GCPnts_UniformDeflection(c, dd, a, b)
                assert g.NbPoints() == 2
                assert fmodel._curve_param_list(c, a, b, dd, False) == fmodel._linspace(a, b, 3)
        n_sure += int(sure.sum())
    assert n_sure >= 300
    # the pieces of a mesh: most are settled without OCCT
    calls = []
    asm = model._assembler_for()
    ref = asm._curve_params
    asm._curve_params = lambda *a: calls.append(a) or ref(*a)
    try:
        from meshing.quadtree import build_quadtree

        with model.cell_cache():
            build_quadtree(model, 4, 0.5)
    finally:
        asm._curve_params = ref
    assert 0 < len(calls) < 500  # (of ~1200 pieces; 249 asked when measured)


@pytest.mark.parametrize("name", ["turbine_blade", "paper_h2", "twin_part"])
def test_resolved_pieces_equal_occt_pieces(name, monkeypatch):
    """The cells with the pieces' parameters found without OCCT where certain (and B-spline edges with
    any number of pieces batched) are the cells with every piece's parameters from OCCT, bit for bit
    (boxes of several levels, on and off the grid)."""
    import features.cells as fcells

    model = _example(name)
    rng = np.random.default_rng(23)
    args = _assembler_args(model)
    new, old = CellAssembler(*args), CellAssembler(*args)
    old._edge_gcp = lambda k: None  # (every piece asked of OCCT)
    monkeypatch.setattr(fcells, "_SPLINE_BATCH", 1)
    _assert_same_cells(model, new, old,
                       _boxes(model, rng, (2, 3, 4, 6, 7, 8), 40) + _boxes(model, rng, (3, 5, 7), 40, mixed=True))


def _two_levels(model, rng, la, lb, k):
    """Cut boxes of levels ``la`` and ``lb > la`` with disjoint interiors (the finer ones in none of the
    coarser ones), interleaved at random: (boxes, level index 0 / 1)."""
    a = exload.cut_boxes(model, la)
    b = exload.cut_boxes(model, lb)
    a = a[rng.choice(len(a), size=min(k, len(a) // 2), replace=False)]
    inside = ((b[:, None, 0] >= a[None, :, 0] - 1e-12) & (b[:, None, 2] <= a[None, :, 2] + 1e-12)
              & (b[:, None, 1] >= a[None, :, 1] - 1e-12) & (b[:, None, 3] <= a[None, :, 3] + 1e-12)).any(axis=1)
    b = b[~inside]
    b = b[rng.choice(len(b), size=min(k, len(b)), replace=False)]
    boxes = np.vstack([a, b])
    lev = np.r_[np.zeros(len(a), int), np.ones(len(b), int)]
    order = rng.permutation(len(boxes))
    return boxes[order], lev[order]


@pytest.mark.parametrize("mode", ["splitter", "fallback"])
def test_box_cells_many_of_two_levels_is_one_call_per_level(mode, monkeypatch):
    """``HetObject.box_cells_many`` of boxes of two levels (the balancing's rounds) gives the cells one call
    per level gives, bit for bit, when the Splitter makes them: with ``cells="splitter"``, and for the
    boxes the assembled cells leave to it (here: every other box); the levels are grouped by
    ``_by_level``."""
    model = _example("turbine_blade")
    rng = np.random.default_rng(31)
    boxes, lev = _two_levels(model, rng, 5, 6, 12)
    assert fmodel._by_level([tuple(b) for b in boxes.tolist()], list(range(len(boxes)))) == \
        [np.flatnonzero(lev == lev[0]).tolist(), np.flatnonzero(lev != lev[0]).tolist()]
    if mode == "splitter":
        monkeypatch.setattr(model, "cells", "splitter")
    else:
        real = fmodel.HetObject._assembled

        def half(self, B, cands, rings=True):
            got = real(self, B, cands, rings)
            return [None if sum(b) * 1e6 % 2 < 1 else g for b, g in zip(B, got)]  # (by the box, not the call)

        monkeypatch.setattr(fmodel.HetObject, "_assembled", half)
    got = model.box_cells_many(boxes)
    for lv in (0, 1):
        idx = np.flatnonzero(lev == lv)
        want = model.box_cells_many(boxes[idx])
        for i, w in zip(idx.tolist(), want):
            assert _cells_key(got[i]) == _cells_key(w)


@pytest.mark.parametrize("name", ["turbine_blade", "fibre_cell", "paper_h2", "twin_part"])
def test_dwithin_pairs_are_the_strtree_query(name, monkeypatch):
    """``HetObject._dwithin_pairs`` (the envelope query, segment ends, GEOS for the rest) gives the fine
    STRtree's ``dwithin`` pairs, the same array in the same order: random boxes of several levels on and
    off the grid, and boxes just within / beyond the margin of a segment's end (and of its middle)."""
    import shapely

    model = _example(name)
    monkeypatch.setattr(fmodel, "_DWITHIN_BATCH", 1)
    rng = np.random.default_rng(41)
    delta, _polys, tree, _s = model._fine_data()
    margin = 2.0 * delta + 10 * model._tol.geometry
    segs = shapely.get_coordinates(tree.geometries).reshape(-1, 2, 2)
    sets = _boxes(model, rng, (3, 5, 7, 8), 60) + _boxes(model, rng, (4, 6), 60, mixed=True)
    # boxes beside a segment's end or middle, at the margin times (1 +- 1e-9), (1 +- 1e-6), 0.5, 2
    k = rng.choice(len(segs), size=min(len(segs), 80), replace=False)
    f = rng.choice([1 - 1e-9, 1 + 1e-9, 1 - 1e-6, 1 + 1e-6, 0.5, 2.0], size=len(k))
    p = np.where(rng.random(len(k))[:, None] < 0.5, segs[k, 0], 0.5 * (segs[k, 0] + segs[k, 1]))
    w = margin * rng.uniform(0.5, 50, size=len(k))
    side = rng.integers(0, 2, size=len(k))
    x0 = np.where(side == 0, p[:, 0] + f * margin, p[:, 0] - w / 2)
    y0 = np.where(side == 1, p[:, 1] + f * margin, p[:, 1] - w / 2)
    sets.append(np.column_stack([x0, y0, x0 + w, y0 + w]))
    n_pairs = 0
    for b in sets:
        g = shapely.box(b[:, 0], b[:, 1], b[:, 2], b[:, 3])
        want = tree.query(g, predicate="dwithin", distance=margin)
        got = model._dwithin_pairs(b, g, margin)
        assert got.shape == want.shape and np.array_equal(got, want)
        n_pairs += want.shape[1]
    assert n_pairs > 100


def test_dwithin_pairs_at_the_margin(monkeypatch):
    """``_dwithin_pairs`` on isolated segments with boxes beyond an end, along the segment, at the margin
    times (1 +- 1e-9), (1 +- 1e-6), (1 +- 1e-3): the STRtree's ``dwithin`` pairs exactly (an end nearer
    than the margin settles a pair in numpy; the pairs at the margin are GEOS's)."""
    import shapely

    model = _example("paper_h2")
    rng = np.random.default_rng(43)
    n = 300
    p = rng.uniform(0, 100, size=(n, 2))
    ang = rng.uniform(0, 2 * np.pi, size=n)
    u = np.column_stack([np.cos(ang), np.sin(ang)])
    q = p + rng.uniform(0.5, 3, size=(n, 1)) * u
    tree = shapely.STRtree(shapely.linestrings(np.stack([q, p], axis=1)))
    margin = 0.01
    monkeypatch.setattr(model, "_fine_data", lambda: (0.0, [], tree, np.zeros(n, bool)))
    monkeypatch.setattr(model, "_fine_segs", None)
    monkeypatch.setattr(fmodel, "_DWITHIN_BATCH", 1)
    f = rng.choice([1 - 1e-9, 1 + 1e-9, 1 - 1e-6, 1 + 1e-6, 1 - 1e-3, 1 + 1e-3], size=n)
    w = 0.002
    # a small box whose nearest point to p lies beyond p (away from q) at f * margin
    near_pt = p - u * (f * margin)[:, None]
    x0 = np.where(u[:, 0] > 0, near_pt[:, 0] - w, near_pt[:, 0])
    y0 = np.where(u[:, 1] > 0, near_pt[:, 1] - w, near_pt[:, 1])
    b = np.column_stack([x0, y0, x0 + w, y0 + w])
    g = shapely.box(b[:, 0], b[:, 1], b[:, 2], b[:, 3])
    want = tree.query(g, predicate="dwithin", distance=margin)
    got = model._dwithin_pairs(b, g, margin)
    assert got.shape == want.shape and np.array_equal(got, want)
    assert 0.3 * n < want.shape[1] < 0.9 * n  # (about half the boxes within the margin)
