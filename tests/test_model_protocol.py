"""HetObject against the mesher protocol, each fast path checked against a brute-force OCCT reference."""

from __future__ import annotations

import math

import build123d as bd
import numpy as np
import pytest
import shapely
from OCP.BRepAlgoAPI import BRepAlgoAPI_Common
from OCP.BRepClass import BRepClass_FaceClassifier
from OCP.gp import gp_Pnt
from OCP.TopAbs import TopAbs_IN, TopAbs_ON

from features.functions import Graded, Uniform
from features.geometry import face_area
from features.hft import Feature, Model, Union
from features.materials import Material
from features.sources import Source
from meshcheck import exact_project
from meshing.protocol import BoxState, MeshableModel

MATS = [Material("A", E=100.0, nu=0.3), Material("B", E=200.0, nu=0.25)]
UA = Uniform([1.0, 0.0])
UB = Uniform([0.0, 1.0])


def rect(x0, y0, w, h):
    return bd.Pos(x0, y0) * bd.Rectangle(w, h, align=bd.Align.MIN)


@pytest.fixture(scope="module")
def disc():
    return Model(Feature(bd.Pos(2, 2) * bd.Circle(1.3), UA, "disc"), MATS)


@pytest.fixture(scope="module")
def tangent():
    """A circle tangent to the grid lines x = 1, 3 and y = 1, 3 (grid step 1 at level 2 of [0, 4])."""
    return Model(Feature(bd.Pos(2, 2) * bd.Circle(1.0), UA, "disc"), MATS)


@pytest.fixture(scope="module")
def corners():
    """Boundaries through box corners: a triangle whose hypotenuse runs along grid diagonals, and a
    circle through the grid points (1, 1), (3, 1), (3, 3), (1, 3)."""
    tri = Feature(bd.Polygon((0, 0), (4, 0), (0, 4), align=None), UA, "tri")
    ring = Feature(bd.Pos(2, 2) * bd.Circle(math.sqrt(2.0)), UB, "ring")
    return Model(Union(tri, ring), MATS)


@pytest.fixture(scope="module")
def dyadic():
    """Two rectangles on grid lines sharing the interface x = 2, plus a hole on grid lines."""
    a = Feature(rect(0.5, 0.5, 1.5, 3.0), UA, "a")
    b = Feature(rect(2.0, 0.5, 1.5, 3.0), UB, "b")
    hole = Feature(rect(2.5, 1.5, 0.5, 1.0), UB, "hole")
    return Model((a | b) - hole, MATS)


@pytest.fixture(scope="module")
def mixed():
    """A plate with an arc-bounded inclusion (blend) and a graded function."""
    plate = bd.Rectangle(4, 3, align=bd.Align.MIN)
    left = [e for e in plate.edges() if abs(e.position_at(0.5).X) < 1e-9][0]
    g = Graded([Source(left, [1.0, 0.0]), Source((4.0, 1.5), [0.0, 1.0])])
    p = Feature(plate, g, "plate", edges={"left": left})
    inc = Feature(bd.Pos(3, 1.5) * bd.Circle(0.9), UB, "inc")
    return Model(Union(p, inc, overlap="blend"), MATS)


def grid_boxes(lo: float, size: float, levels) -> np.ndarray:
    out = []
    for lev in levels:
        n = 2**lev
        h = size / n
        i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        x0 = lo + i.ravel() * h
        y0 = lo + j.ravel() * h
        out.append(np.stack([x0, y0, x0 + h, y0 + h], axis=1))
    return np.concatenate(out)


def brute_state(obj, box) -> tuple[int, int]:
    """Reference: OCCT Common of the box with every region, no shortcut."""
    bf = rect(box[0], box[1], box[2] - box[0], box[3] - box[1]).face().wrapped
    full = (box[2] - box[0]) * (box[3] - box[1])
    areas = [face_area(BRepAlgoAPI_Common(bf, f).Shape()) for f in obj.regions]
    tiny = obj.tolerances.area
    hit = [(r, a) for r, a in enumerate(areas) if a > tiny]
    if not hit:
        return BoxState.OUTSIDE, -1
    if len(hit) == 1 and abs(hit[0][1] - full) <= 1e-9 * full:
        return BoxState.INSIDE, hit[0][0]
    return BoxState.CUT, -1


def test_is_meshable_model(disc, dyadic, mixed) -> None:
    for obj in (disc, dyadic, mixed):
        assert isinstance(obj, MeshableModel)
        assert obj.n_materials == 2 and obj.material_names == ("A", "B")
        assert obj.tolerances.size == pytest.approx(max(obj.bounds[2] - obj.bounds[0], obj.bounds[3] - obj.bounds[1]))
        assert len(obj.region_names) == obj.n_regions == len(obj.regions) == len(obj.region_functions)
    assert disc.area() == pytest.approx(math.pi * 1.3**2, rel=1e-9)
    assert disc.lipschitz(0) == 0.0
    assert "disc" in disc.summary() and "named edges" in mixed.summary()


@pytest.mark.parametrize("name", ["disc", "tangent", "dyadic", "mixed", "corners"])
def test_classify_boxes_vs_brute_force(name, request) -> None:
    obj = request.getfixturevalue(name)
    boxes = grid_boxes(0.0, 4.0, [1, 2, 3, 4])
    state, region = obj.classify_boxes(boxes)
    assert state.shape == region.shape == (len(boxes),)
    for k, box in enumerate(boxes):
        s, r = brute_state(obj, box)
        assert (state[k], region[k]) == (s, r), f"box {box.tolist()}: got {(state[k], region[k])}, want {(s, r)}"
    assert (state == BoxState.INSIDE).any() and (state == BoxState.CUT).any()


def test_classify_boxes_tangent_and_corner_cases(tangent, dyadic) -> None:
    # box touching the circle only at the tangent point (2, 3): outside; the box below it: cut
    s, r = tangent.classify_boxes(np.array([[1.5, 3.0, 2.5, 4.0], [1.5, 2.0, 2.5, 3.0], [1.0, 1.0, 3.0, 3.0]]))
    assert s.tolist() == [BoxState.OUTSIDE, BoxState.CUT, BoxState.CUT]
    # interface x = 2 on a box side: inside one region each; boundary through a corner only
    s, r = dyadic.classify_boxes(np.array([[1.0, 1.0, 2.0, 2.0], [2.0, 1.0, 2.5, 1.5], [3.5, 3.5, 4.0, 4.0],
                                           [2.5, 1.5, 3.0, 2.5], [0.0, 0.0, 0.5, 0.5]]))
    assert s.tolist() == [BoxState.INSIDE, BoxState.INSIDE, BoxState.OUTSIDE, BoxState.OUTSIDE, BoxState.OUTSIDE]
    assert r.tolist() == [0, 1, -1, -1, -1]


@pytest.mark.parametrize("name", ["disc", "dyadic", "mixed", "corners"])
def test_box_cells_areas(name, request) -> None:
    obj = request.getfixturevalue(name)
    boxes = grid_boxes(0.0, 4.0, [2, 3])
    state, _ = obj.classify_boxes(boxes)
    compound = obj.compound
    n = 0
    for box, s in zip(boxes, state):
        if s != BoxState.CUT:
            continue
        cells = obj.box_cells(box)
        bf = rect(box[0], box[1], box[2] - box[0], box[3] - box[1]).face().wrapped
        ref = face_area(BRepAlgoAPI_Common(bf, compound).Shape())
        assert sum(c.area for c in cells) == pytest.approx(ref, rel=1e-9, abs=1e-12)
        for c in cells:
            assert c.area > 0 and 0 <= c.region < obj.n_regions
            ext = c.rings[0]
            poly = shapely.Polygon(ext, list(c.rings[1:]))
            assert shapely.is_ccw(shapely.LinearRing(ext))
            assert poly.area == pytest.approx(c.area, rel=5e-3)
            assert ext[:, 0].min() >= box[0] - 1e-9 and ext[:, 0].max() <= box[2] + 1e-9
        n += 1
    assert n > 0


def test_box_cells_boundary_on_side(dyadic) -> None:
    cells = dyadic.box_cells(np.array([1.0, 1.0, 3.0, 2.0]))  # interface x = 2 inside, hole side x = 2.5
    areas = {c.region: c.area for c in cells}
    assert areas == pytest.approx({0: 1.0, 1: 0.75})
    assert all(c.area > dyadic.tolerances.area for c in cells)


def _ref_regions(obj, pts) -> np.ndarray:
    out = np.full(len(pts), -1)
    for i, (x, y) in enumerate(pts):
        for r, f in enumerate(obj.regions):
            st = BRepClass_FaceClassifier(f, gp_Pnt(float(x), float(y), 0.0), obj.tolerances.geometry).State()
            if st in (TopAbs_IN, TopAbs_ON):
                out[i] = r
                break
    return out


@pytest.mark.parametrize("name", ["disc", "dyadic", "mixed", "corners"])
def test_regions_of_vs_occt(name, request) -> None:
    obj = request.getfixturevalue(name)
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.2, 4.2, size=(600, 2))
    # plus points exactly on the boundary (chord vertices of the curves) and on grid lines
    disc = obj.discretise(obj.tolerances.size * 1e-3, 0.25)
    on = np.concatenate([c.points for c in disc.curves])
    grid = np.stack(np.meshgrid(np.linspace(0, 4, 9), np.linspace(0, 4, 9)), -1).reshape(-1, 2)
    pts = np.concatenate([pts, on, grid])
    np.testing.assert_array_equal(obj.regions_of(pts), _ref_regions(obj, pts))


def test_compositions_dispatch(mixed) -> None:
    pts = np.array([[0.0, 1.5], [3.0, 1.5], [10.0, 10.0], [1.0, 1.0]])
    c = mixed.compositions(pts)
    assert c.shape == (4, 2)
    np.testing.assert_allclose(c[0], [1.0, 0.0], atol=1e-12)  # on the left source
    assert np.isnan(c[2]).all()
    r = mixed.regions_of(pts)
    blend = mixed.region_names.index("plate+inc")
    assert r[1] == blend
    fn = mixed.region_functions[blend]
    np.testing.assert_allclose(c[1], fn.compositions(pts[1:2], scale=mixed.tolerances.size)[0])
    np.testing.assert_allclose(c.sum(axis=1)[[0, 1, 3]], 1.0)
    # explicit regions override the lookup
    c2 = mixed.compositions(pts[:1], regions=np.array([blend]))
    np.testing.assert_allclose(c2[0], 0.5 * (np.array([1.0, 0.0]) + np.array([0.0, 1.0])), atol=1e-12)
    assert mixed.region_names == ("plate", "plate+inc")  # the inclusion lies inside the plate
    lp = mixed.lipschitz(blend)
    assert lp is None or lp > 0


@pytest.mark.parametrize("name", ["disc", "dyadic", "mixed", "corners"])
def test_discretise(name, request) -> None:
    obj = request.getfixturevalue(name)
    ct, ms = 1e-3, 0.2
    d = obj.discretise(ct, ms)
    assert obj.discretise(ct, ms) is d  # cached
    coarse = obj.discretise(1e-2, 1.0)
    assert [c.regions for c in coarse.curves] == [c.regions for c in d.curves]  # ids independent of tolerances
    for k, c in enumerate(d.curves):
        p = c.points
        seg = np.hypot(*np.diff(p, axis=0).T)
        assert seg.max() <= ms * (1 + 1e-9)
        mids = 0.5 * (p[:-1] + p[1:])
        proj = obj.project(mids, np.full(len(mids), k))
        assert np.hypot(*(proj - mids).T).max() <= ct * 1.01
        on = obj.project(p, np.full(len(p), k))
        np.testing.assert_allclose(on, p, atol=1e-7)
        assert c.regions[0] != c.regions[1]
    # rings: orientation, areas, shared coordinates
    for r, rings in enumerate(d.region_rings):
        assert shapely.is_ccw(shapely.LinearRing(rings[0]))
        for h in rings[1:]:
            assert not shapely.is_ccw(shapely.LinearRing(h))
        poly = shapely.Polygon(rings[0], list(rings[1:]))
        # chords deviate at most ct from the curve: |area error| <= perimeter * ct
        assert abs(poly.area - obj.region_areas[r]) <= poly.length * ct
    for k, c in enumerate(d.curves):
        l, rr = c.regions
        for reg in (l, rr):
            if reg < 0:
                continue
            allpts = np.concatenate(d.region_rings[reg])
            # every point of the curve appears bit-for-bit in the region's rings
            keys = {tuple(q) for q in allpts.tolist()}
            assert all(tuple(q) in keys for q in c.points.tolist())
        # left is left: a point just left of the first chord lies in region `l`
        t = c.points[1] - c.points[0]
        mid = obj.project(0.5 * (c.points[:1] + c.points[1:2]), np.array([k]))[0]  # on the true curve
        nrm = np.array([-t[1], t[0]]) / np.hypot(*t)
        eps = 1e-4
        got = obj.regions_of(np.array([mid + eps * nrm, mid - eps * nrm]))
        assert got.tolist() == [l, rr]
    assert len(d.vertices) >= 1


def test_project_on_arc_and_clamp() -> None:
    # a half disc: its arc from (3, 2) to (1, 2)
    half = Feature(bd.Pos(2, 2) * bd.Circle(1.0) - bd.Pos(2, 1) * bd.Rectangle(3, 2), UA, "half")
    obj = Model(half, MATS)
    d = obj.discretise(1e-3, 0.5)
    (arc,) = [k for k, c in enumerate(d.curves) if not c.straight]
    pts = np.array([[2.0, 4.0], [2.9, 2.9], [2.1, 2.2], [3.5, 1.0], [0.2, 0.5]])
    q = obj.project(pts, np.full(len(pts), arc))
    r = np.hypot(q[:, 0] - 2, q[:, 1] - 2)
    np.testing.assert_allclose(r, 1.0, atol=1e-9)
    np.testing.assert_allclose(q[0], [2.0, 3.0], atol=1e-9)
    np.testing.assert_allclose(q[1], [2 + 1 / math.sqrt(2), 2 + 1 / math.sqrt(2)], atol=1e-9)
    np.testing.assert_allclose(q[3], [3.0, 2.0], atol=1e-9)  # below the arc's range: clamped to its end
    np.testing.assert_allclose(q[4], [1.0, 2.0], atol=1e-9)
    (line,) = [k for k, c in enumerate(d.curves) if c.straight]
    ql = obj.project(np.array([[2.5, 0.0], [5.0, 1.0]]), np.array([line, line]))
    np.testing.assert_allclose(ql, [[2.5, 2.0], [3.0, 2.0]], atol=1e-12)


def test_empty_box_rejected(disc) -> None:
    from hetcad.errors import ModelError

    with pytest.raises(ModelError, match=r"box 1 .* is empty"):
        disc.classify_boxes(np.array([[0.0, 0.0, 1.0, 1.0], [1.0, 1.0, 1.0, 2.0]]))
    s, r = disc.classify_boxes(np.zeros((0, 4)))
    assert s.shape == r.shape == (0,)


def test_project_circle_closed_form_matches_extrema(mixed, disc) -> None:
    rng = np.random.default_rng(3)
    for obj in (mixed, disc):
        d = obj.discretise(1e-3, 0.5)
        arcs = [k for k, c in enumerate(d.curves) if not c.straight]
        assert arcs
        pts = rng.uniform(-0.5, 4.5, size=(300, 2))
        for k in arcs:
            ids = np.full(len(pts), k)
            fast = obj.project(pts, ids)
            ref = exact_project(obj, pts, ids)
            np.testing.assert_allclose(fast, ref, atol=1e-9)


def test_box_cells_survive_an_empty_occt_common_on_a_bspline_seam() -> None:
    """OCCT's Common returns nothing for this box at the trailing edge of the turbine blade (periodic
    B-spline faces); box_cells must notice (the region's polygon says otherwise), use the polygon's
    cells and record the box, so that no area is lost."""
    import importlib.util
    import pathlib

    import shapely

    path = pathlib.Path(__file__).resolve().parents[1] / "examples" / "turbine_blade.py"
    spec = importlib.util.spec_from_file_location("_tb_for_cells", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    obj = mod.model
    obj.cells = "splitter"  # the Splitter's failure (the assembled cells need no fallback here: below)
    h = 0.8079205536379489
    box = np.array([49.8832632972024, -1.648338095737799, 49.8832632972024 + h, -1.648338095737799 + h])
    cells = obj.box_cells(box)
    disc = obj.discretise(1e-9 * obj.tolerances.size, math.inf)
    for r in range(obj.n_regions):
        rings = disc.region_rings[r]
        exact = shapely.clip_by_rect(shapely.Polygon(rings[0], rings[1:]), *box).area
        got = sum(c.area for c in cells if c.region == r)
        assert got == pytest.approx(exact, rel=1e-4)  # two discretisations of the spline
    assert {r for r, _ in obj.kernel_fallbacks} == {0, 1}
    obj.cells = "assembled"
    n = len(obj.kernel_fallbacks)
    got = obj.box_cells(box)
    assert len(obj.kernel_fallbacks) == n and not obj.cell_fallbacks
    fine = obj.discretise(1e-11 * obj.tolerances.size, math.inf)  # area error ~1e-9 relative here
    for r in range(obj.n_regions):
        rings = fine.region_rings[r]
        exact = shapely.clip_by_rect(shapely.Polygon(rings[0], rings[1:]), *box).area
        assert sum(c.area for c in got if c.region == r) == pytest.approx(exact, rel=1e-8)
