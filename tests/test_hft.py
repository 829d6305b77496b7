"""The heterogeneous feature tree: Booleans on OCCT, shared edges, overlap rules, named edges, errors."""

from __future__ import annotations

import math

import build123d as bd
import numpy as np
import pytest
from OCP.TopAbs import TopAbs_EDGE

from features.functions import Uniform
from features.geometry import count_shapes
from features.hft import Difference, Feature, Intersection, Model, Union, union
from features.materials import Material
from hetcad.errors import ModelError

MATS = [Material("A", E=100.0, nu=0.3), Material("B", E=200.0, nu=0.25)]
UA = Uniform([1.0, 0.0])
UB = Uniform([0.0, 1.0])


def square(x0: float, y0: float, w: float = 2.0, h: float = 2.0) -> bd.Sketch:
    return bd.Pos(x0, y0) * bd.Rectangle(w, h, align=bd.Align.MIN)


def edge_at(sk: bd.Sketch, x: float, y: float) -> bd.Edge:
    """The edge of ``sk`` whose midpoint is (x, y)."""
    for e in sk.edges():
        c = e.position_at(0.5)
        if abs(c.X - x) < 1e-9 and abs(c.Y - y) < 1e-9:
            return e
    raise AssertionError(f"no edge with midpoint ({x}, {y})")


def test_union_sharing_an_edge_gives_one_shared_edge() -> None:
    a = Feature(square(0, 0), UA, "a")
    b = Feature(square(2, 0), UB, "b")
    obj = Model(a | b, MATS)
    assert obj.n_regions == 2 and obj.region_names == ("a", "b")
    # TopExp.MapShapes of the compound: 4 + 4 edges, the common one once
    assert count_shapes(obj.compound, TopAbs_EDGE) == 7
    shared = [k for k, (l, r) in enumerate(obj.edge_regions) if l >= 0 and r >= 0]
    assert len(shared) == 1
    assert sorted(obj.edge_regions[shared[0]]) == [0, 1]
    # the same TShape is in both region faces
    e = obj.edges[shared[0]]
    for face in obj.regions:
        assert any(x.IsSame(e) for x in _edges(face))
    assert obj.area() == pytest.approx(8.0, rel=1e-12)
    np.testing.assert_array_equal(obj.regions_of(np.array([[1.0, 1.0], [3.0, 1.0], [2.0, 1.0]])), [0, 1, 0])


def _edges(face):
    from features.geometry import face_edges

    return face_edges(face)


@pytest.mark.parametrize("overlap", ["override", "blend"])
def test_overlap_rules(overlap: str) -> None:
    a = Feature(square(0, 0), UA, "a")
    b = Feature(square(1, 0), UB, "b")
    obj = Model(Union(a, b, overlap=overlap), MATS)
    assert obj.area() == pytest.approx(6.0, rel=1e-12)
    p = np.array([[0.5, 1.0], [1.5, 1.0], [2.5, 1.0]])
    c = obj.compositions(p)
    np.testing.assert_allclose(c[0], [1, 0])
    np.testing.assert_allclose(c[2], [0, 1])
    if overlap == "override":
        assert obj.region_names == ("a", "b")
        np.testing.assert_allclose(c[1], [0, 1])
        assert obj.region_areas == pytest.approx((2.0, 4.0))
    else:
        assert obj.region_names == ("a", "a+b", "b")
        np.testing.assert_allclose(c[1], [0.5, 0.5])
        assert dict(zip(obj.region_names, obj.region_areas)) == pytest.approx({"a": 2.0, "a+b": 2.0, "b": 2.0})
    # every region edge shared by at most two regions, interfaces shared exactly
    assert all(l != r for l, r in obj.edge_regions)


def test_blend_region_areas() -> None:
    a = Feature(square(0, 0), UA, "a")
    b = Feature(square(1, 0), UB, "b")
    obj = Model(Union(a, b, overlap="blend"), MATS)
    assert dict(zip(obj.region_names, obj.region_areas)) == pytest.approx({"a": 2.0, "a+b": 2.0, "b": 2.0})


def test_difference_and_intersection_areas_exact() -> None:
    r = 0.7
    sq = Feature(square(0, 0), UA, "sq")
    disc = Feature(bd.Pos(2, 1) * bd.Circle(r), UB, "disc")
    diff = Model(sq - disc, MATS)
    assert diff.area() == pytest.approx(4.0 - 0.5 * math.pi * r * r, rel=1e-9)
    assert diff.n_regions == 1
    inter = Model(sq & disc, MATS)
    assert inter.area() == pytest.approx(0.5 * math.pi * r * r, rel=1e-9)
    np.testing.assert_allclose(inter.compositions(np.array([[1.8, 1.0]])), [[0, 1]])  # override: later
    inter_b = Model(Intersection(sq, disc, overlap="blend"), MATS)
    np.testing.assert_allclose(inter_b.compositions(np.array([[1.8, 1.0]])), [[0.5, 0.5]])
    # a hole: difference leaves one region with two wires
    hole = Model(sq - Feature(bd.Pos(1, 1) * bd.Circle(0.5), UB, "h"), MATS)
    assert hole.area() == pytest.approx(4.0 - math.pi * 0.25, rel=1e-9)
    assert len(hole.discretise(1e-3, 0.5).region_rings[0]) == 2


def test_nary_union_and_operators() -> None:
    fs = [Feature(square(2 * i, 0), Uniform([1 - i / 2, i / 2]), f"f{i}") for i in range(3)]
    obj = Model(union(*fs), MATS)
    assert obj.region_names == ("f0", "f1", "f2")
    assert obj.area() == pytest.approx(12.0)
    assert count_shapes(obj.compound, TopAbs_EDGE) == 10
    assert isinstance(fs[0] | fs[1], Union)
    assert isinstance(fs[0] - fs[1], Difference)
    assert isinstance(fs[0] & fs[1], Intersection)


def test_named_edge_survives_union() -> None:
    sa = square(0, 0)
    a = Feature(sa, UA, "a", edges={"left": edge_at(sa, 0, 1), "top": edge_at(sa, 1, 2)})
    b = Feature(square(1, 1), UB, "b")  # covers the right half of a's top edge
    obj = Model(a | b, MATS)
    assert set(obj.named_edges) == {"left", "top"}
    disc = obj.discretise(1e-3, 10.0)
    (left,) = obj.edge_curves_for_name("left")
    np.testing.assert_allclose(disc.curves[left].points[:, 0], 0.0)
    assert disc.curves[left].names == ("left",)
    top = obj.edge_curves_for_name("top")
    pts = np.concatenate([disc.curves[k].points for k in top])
    # only the part of the top edge outside b survives: x in [0, 1], y = 2
    np.testing.assert_allclose(pts[:, 1], 2.0)
    assert pts[:, 0].min() == pytest.approx(0.0) and pts[:, 0].max() == pytest.approx(1.0)


def test_named_edge_survives_difference_and_two_names() -> None:
    sq = square(0, 0)
    c = bd.Pos(1, 1) * bd.Circle(0.5)
    plate = Feature(sq, UA, "plate", edges={"left": edge_at(sq, 0, 1)})
    plate = plate.named("fixed", edge_at(sq, 0, 1))  # the same edge, second name
    hole = Feature(c, UB, "hole", edges={"bore": c.edges()[0]})
    obj = Model(plate - hole, MATS)
    (bore,) = obj.edge_curves_for_name("bore")
    disc = obj.discretise(1e-4, 0.1)
    r = np.hypot(*(disc.curves[bore].points - [1.0, 1.0]).T)
    np.testing.assert_allclose(r, 0.5, atol=1e-9)
    assert obj.edge_curves_for_name("left") == obj.edge_curves_for_name("fixed")
    assert set(disc.curves[obj.named_edges["left"][0]].names) == {"left", "fixed"}


def test_named_edge_by_geometry_raw_edge() -> None:
    # an edge built separately but geometrically equal to an edge of the face
    e = bd.Edge.make_line((0, 0), (0, 2))
    a = Feature(square(0, 0), UA, "a", edges={"left": e.wrapped})
    assert len(a.edges["left"]) == 1


def test_edge_not_on_face() -> None:
    with pytest.raises(ModelError, match=r"feature 'a', edge 'far'.*not an edge"):
        Feature(square(0, 0), UA, "a", edges={"far": bd.Edge.make_line((5, 5), (6, 6))})


def test_unknown_edge_name_lists_known_names() -> None:
    sa = square(0, 0)
    obj = Model(Feature(sa, UA, "a", edges={"left": edge_at(sa, 0, 1)}), MATS)
    with pytest.raises(ModelError, match=r"no edge named 'right'.*\['left'\]"):
        obj.edge_curves_for_name("right")


def test_empty_difference_and_intersection() -> None:
    a = Feature(square(0, 0), UA, "a")
    big = Feature(square(-1, -1, 4, 4), UB, "big")
    with pytest.raises(ModelError, match="is empty"):
        Model(a - big, MATS)
    far = Feature(square(10, 10), UB, "far")
    with pytest.raises(ModelError, match="is empty"):
        Model(a & far, MATS)


def test_wrong_number_of_materials() -> None:
    three = Feature(square(0, 0), Uniform([1.0, 0.0, 0.0]), "three")
    with pytest.raises(ModelError, match="feature 'three'.*3 composition columns.*2 materials"):
        Model(three, MATS)


def test_duplicate_names_and_bad_overlap() -> None:
    with pytest.raises(ModelError, match="named"):
        Model(Feature(square(0, 0), UA, "x") | Feature(square(3, 0), UB, "x"), MATS)
    with pytest.raises(ModelError, match="overlap"):
        Union(Feature(square(0, 0), UA, "a"), Feature(square(3, 0), UB, "b"), overlap="mean")


def test_disconnected_group_gives_numbered_regions() -> None:
    a = Feature(square(0, 0, 6, 2), UA, "bar")
    cut = Feature(square(2, -1, 2, 4), UB, "cut")
    obj = Model(a - cut, MATS)
    assert obj.region_names == ("bar", "bar#2")
    assert obj.region_areas == pytest.approx((4.0, 4.0))


def test_deterministic() -> None:
    def build():
        a = Feature(square(0, 0), UA, "a")
        b = Feature(bd.Pos(2, 1) * bd.Circle(0.8), UB, "b")
        return Model(Union(a, b, overlap="blend"), MATS)

    o1, o2 = build(), build()
    assert o1.region_names == o2.region_names
    d1, d2 = o1.discretise(1e-3, 0.3), o2.discretise(1e-3, 0.3)
    assert len(d1.curves) == len(d2.curves)
    for c1, c2 in zip(d1.curves, d2.curves):
        assert c1.regions == c2.regions
        np.testing.assert_array_equal(c1.points, c2.points)


# ------------------------------------------------------------------------------------------ examples
def _example(name: str):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "examples" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"_h2_example_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_paper_h2_example() -> None:
    mod = _example("paper_h2")
    obj = mod.model
    assert mod.mesh_options == {"resolution": 7, "alpha": 0.1}
    assert obj.n_materials == 3 and obj.n_regions == 1
    assert set(obj.named_edges) == {"e1", "e2", "e3", "e4"}
    d = obj.discretise(0.01, 5.0)
    assert not d.curves[obj.edge_curves_for_name("e3")[0]].straight  # the curved top edge
    # the compositions the paper states
    c = obj.compositions(np.array([[0.0, 30.0], [100.0, 0.0], [100.0, 60.0]]))
    np.testing.assert_allclose(c, [[0, 1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    # along the arc e3 the composition moves from v1's to v2's, continuously (no source on the arc)
    arc = obj.discretise(0.001, 1.0).curves[obj.edge_curves_for_name("e3")[0]].points
    ca = obj.compositions(arc)
    assert np.all(np.abs(np.diff(ca, axis=0)).max(axis=1) < 0.05)  # no jump along e3
    np.testing.assert_allclose(ca.sum(axis=1), 1.0, atol=1e-12)
    inner = obj.compositions(np.random.default_rng(0).uniform([1, 1], [99, 59], size=(500, 2)))
    np.testing.assert_allclose(inner.sum(axis=1), 1.0, atol=1e-12)
    # area: rectangle plus the circular segment of chord 60 and rise 15
    R = (30.0**2 + 15.0**2) / 30.0
    half = math.asin(30.0 / R)
    segment = R * R * half - 30.0 * (R - 15.0)
    assert obj.area() == pytest.approx(6000.0 + segment, rel=1e-9)
    assert "e3" in obj.summary()


def test_twin_part_cadquery_equals_build123d() -> None:
    pytest.importorskip("cadquery")
    mod = _example("twin_part")
    a, b = mod.build123d_model(), mod.cadquery_model()
    assert b.area() == pytest.approx(a.area(), rel=1e-9)
    assert a.area() == pytest.approx(80 * 50 - math.pi * 100 - (64 - math.pi * 16), rel=1e-9)
    rng = np.random.default_rng(7)
    pts = np.column_stack([rng.uniform(-1, 81, 10_000), rng.uniform(-1, 51, 10_000)])
    ca, cb = a.compositions(pts), b.compositions(pts)
    np.testing.assert_array_equal(np.isnan(ca), np.isnan(cb))
    np.testing.assert_allclose(ca, cb, atol=1e-12, equal_nan=True)
    assert sorted(a.named_edges) == sorted(b.named_edges) == ["hole", "left"]


def test_atoms_of_one_leaf_merge_back_into_one_region() -> None:
    a = Feature(square(0, 0, 4, 4), UA, "a")
    b = Feature(square(1, 1, 2, 2), UB, "b")
    c = Feature(square(2, 1, 3, 2), UB, "c")  # leaves of a in and outside c are several atoms
    obj = Model(a | (b - c), MATS)
    assert obj.region_names == ("a", "b")
    assert obj.region_areas == pytest.approx((14.0, 2.0))
    d = obj.discretise(1e-3, 10.0)
    assert len(d.region_rings[0]) == 2  # one face with one hole, not several atoms
    # the outer square keeps 4 edges (merged back), the hole boundary is shared with b
    shared = [k for k, (l, r) in enumerate(obj.edge_regions) if min(l, r) >= 0]
    assert len(shared) >= 3
    assert sum(1 for l, r in obj.edge_regions if -1 in (l, r)) == 4


def test_bad_materials() -> None:
    a = Feature(square(0, 0), UA, "a")
    with pytest.raises(ModelError, match="at least one material"):
        Model(a, [])
    with pytest.raises(ModelError, match="material 1 .*not a Material"):
        Model(a, [MATS[0], 3.0])
    with pytest.raises(ModelError, match=r"materials are named \['A'\]"):
        Model(a, [MATS[0], MATS[0]])
