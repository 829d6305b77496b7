"""Gradation laws, material sources and material functions (features/laws, sources, functions)."""

from __future__ import annotations

import json
import math

import build123d as bd
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeVertex
from OCP.BRepExtrema import BRepExtrema_DistShapeShape
from OCP.gp import gp_Pnt

from features.functions import Blend, Graded, Uniform, function_from_dict
from features.laws import (
    Callable,
    Exponential,
    Law,
    Linear,
    Power,
    Quadratic,
    SaturatingExponential,
    Smoothstep,
    law_from_dict,
)
from features.sources import Source, _brute_sq, _PolylineIndex
from hetcad.errors import ModelError

LAWS: list[tuple[Law, object]] = [
    (Linear(), lambda t: t),
    (Quadratic(), lambda t: t**2),
    (Power(0.5), lambda t: t**0.5),
    (Power(3.0), lambda t: t**3),
    (Exponential(2.0), lambda t: np.exp(2 * t) - 1),
    (SaturatingExponential(1.5, 3.0), lambda t: 3 * (1 - np.exp(-1.5 * t))),
    (Smoothstep(), lambda t: np.where(t < 1, 3 * t**2 - 2 * t**3, 1.0) + 1e-6 * t),
]


def _occt_distance(points: np.ndarray, shape: object) -> np.ndarray:
    out = []
    for x, y in points:
        v = BRepBuilderAPI_MakeVertex(gp_Pnt(float(x), float(y), 0.0)).Vertex()
        ext = BRepExtrema_DistShapeShape(v, shape)
        assert ext.IsDone()
        out.append(ext.Value())
    return np.array(out)


# ---------------------------------------------------------------------------------------------- laws
@pytest.mark.parametrize("law, ref", LAWS, ids=lambda v: v.describe() if isinstance(v, Law) else "")
def test_law_values_and_monotonicity(law: Law, ref: object) -> None:
    d = np.linspace(0.0, 6.0, 601)
    g = law.weight(d, scale=2.0)
    np.testing.assert_allclose(g, ref(d / 2.0), rtol=1e-13, atol=1e-15)  # type: ignore[operator]
    assert g[0] == 0.0 and (g[1:] > 0).all() and (np.diff(g) > 0).all()


@pytest.mark.parametrize("law, ref", LAWS, ids=lambda v: v.describe() if isinstance(v, Law) else "")
def test_two_point_sources_follow_the_law(law: Law, ref: object) -> None:
    """Between two point sources at distance L: c_1(x) = g(x) / (g(x) + g(L - x))."""
    L = 3.0
    f = Graded([Source((0.0, 0.0), [1.0, 0.0]), Source((L, 0.0), [0.0, 1.0])], law=law)
    x = np.linspace(0.0, L, 97)
    c = f.compositions(np.stack([x, np.zeros_like(x)], axis=1), scale=2.0)
    ga, gb = ref(x / 2.0), ref((L - x) / 2.0)  # type: ignore[operator]
    np.testing.assert_allclose(c[:, 1], ga / (ga + gb), rtol=1e-12, atol=1e-14)


def test_law_dicts_round_trip_and_errors() -> None:
    for law, _ in LAWS:
        assert law_from_dict(json.loads(json.dumps(law.to_dict()))) == law
    with pytest.raises(ModelError, match="'cubic' is unknown"):
        law_from_dict({"law": "cubic"})
    with pytest.raises(ModelError, match="missing keys \\['rate'\\]"):
        law_from_dict({"law": "exponential"})
    with pytest.raises(ModelError, match="cannot be stored without code"):
        Callable(np.sqrt, "root").to_dict()
    with pytest.raises(ModelError, match="rate"):
        Exponential(-1.0)
    with pytest.raises(ModelError, match="exponent p"):
        Power(0.0)


@pytest.mark.parametrize(
    "fn, pattern",
    [
        (lambda t: np.where(t > 0.5, np.nan, t), r"callable law 'bad'.*source 1 'right'.*not finite"),
        (lambda t: t - 0.5, r"callable law 'bad'.*source 1 'right'.*negative weight"),
        (lambda t: 1 / 0, r"callable law 'bad'.*source 1 'right'.*raised ZeroDivisionError"),
        (lambda t: t[:-1], r"callable law 'bad'.*source 1 'right'.*shape"),
    ],
)
def test_bad_callable_law(fn: object, pattern: str) -> None:
    f = Graded(
        [Source((0, 0), [1, 0], name="left"), Source((1, 0), [0, 1], name="right", law=Callable(fn, "bad"))],
        name="plate",
    )
    with pytest.raises(ModelError, match=pattern):
        f.compositions(np.array([[0.1, 0.0], [0.9, 0.0], [0.5, 2.0]]), 1.0)


def test_callable_law_works_and_has_no_lipschitz_bound() -> None:
    f = Graded([Source((0, 0), [1, 0]), Source((1, 0), [0, 1])], law=Callable(lambda t: t**2, "sq"))
    g = Graded([Source((0, 0), [1, 0]), Source((1, 0), [0, 1])], law=Quadratic())
    p = np.random.default_rng(3).uniform(-1, 2, (50, 2))
    np.testing.assert_array_equal(f.compositions(p, 1.0), g.compositions(p, 1.0))
    assert f.lipschitz(1.0, (0.2, 0.2, 0.4, 0.4)) is None


# ------------------------------------------------------------------------------------------- sources
CURVES = {
    "circle_arc": lambda: bd.CenterArc((0.3, -0.2), 1.3, 10, 140),
    "bspline": lambda: bd.Spline((0, 0), (1, 1.2), (2, -0.5), (3, 0.4)),
    "s_curve": lambda: bd.Spline((0, 0), (1, 1), (2, -1), (3, 0)),
    "ellipse_arc": lambda: bd.Edge.make_ellipse(2.0, 0.7, bd.Plane.XY.offset(0), -30, 200).moved(bd.Location((0.5, 0.5))),
}


@pytest.mark.parametrize("name", sorted(CURVES))
def test_distances_match_occt(name: str) -> None:
    edge = CURVES[name]()
    src = Source(edge, [1.0, 0.0], name=name)
    bb = edge.bounding_box()
    size = max(bb.size.X, bb.size.Y)
    rng = np.random.default_rng(7)
    lo = np.array([bb.min.X, bb.min.Y]) - 0.5 * size
    pts = lo + rng.uniform(0, 2 * size, (150, 2))
    # a few points on or very near the curve, and near its centre of curvature
    on = np.array([[v.X, v.Y] for v in (edge @ t for t in np.linspace(0, 1, 11))])
    pts = np.concatenate([pts, on, on + 1e-4])
    ref = _occt_distance(pts, edge.wrapped)
    err = np.abs(src.distances(pts) - ref).max()
    assert err <= 1e-6 * size, (name, err)


def test_fast_polyline_distance_equals_brute_force() -> None:
    src = Source(CURVES["s_curve"](), [1.0, 0.0])
    assert not src.arcs and len(src.paths[0]) > 100
    idx = _PolylineIndex(src.paths)
    rng = np.random.default_rng(11)
    pts = np.concatenate([rng.uniform(-3, 6, (3000, 2)), rng.normal([1.5, 0.0], 0.3, (3000, 2))])
    exact = np.sqrt(_brute_sq(pts, idx.A, idx.B))
    np.testing.assert_allclose(idx.distances(pts), exact, rtol=1e-12, atol=1e-15)


def test_sources_from_every_front_end_agree() -> None:
    line = bd.Line((0, 0), (2, 1))
    pts = np.random.default_rng(1).uniform(-1, 3, (200, 2))
    ref = Source(line, [1, 0]).distances(pts)
    assert Source(line, [1, 0]).straight and len(Source(line, [1, 0]).paths[0]) == 2
    np.testing.assert_array_equal(Source(line.wrapped, [1, 0]).distances(pts), ref)
    np.testing.assert_array_equal(Source(bd.Wire([line]), [1, 0]).distances(pts), ref)
    v = Source(bd.Vertex(0.5, 0.25, 0.0), [1, 0])
    assert v.is_point
    np.testing.assert_allclose(v.distances(pts), np.hypot(pts[:, 0] - 0.5, pts[:, 1] - 0.25), rtol=1e-15)
    np.testing.assert_array_equal(Source(np.array([0.5, 0.25]), [1, 0]).distances(pts), v.distances(pts))


def test_cadquery_sources() -> None:
    cq = pytest.importorskip("cadquery")
    pts = np.random.default_rng(2).uniform(-2, 2, (200, 2))
    edge = cq.Edge.makeCircle(1.0, cq.Vector(0, 0, 0), cq.Vector(0, 0, 1), 0, 90)
    np.testing.assert_allclose(
        Source(edge, [1, 0]).distances(pts), Source(bd.CenterArc((0, 0), 1, 0, 90), [1, 0]).distances(pts),
        atol=1e-12,
    )
    wp = cq.Workplane("XY").spline([(0, 0), (1, 1), (2, 0)])
    s = Source(wp, [1, 0])
    ref = _occt_distance(pts[:40], wp.val().wrapped)
    assert np.abs(s.distances(pts[:40]) - ref).max() < 1e-6 * 2


def test_source_outside_the_plane() -> None:
    with pytest.raises(ModelError, match="source 'top' is outside the plane z = 0"):
        Source(bd.Line((0, 0, 1), (1, 0, 1)), [1, 0], name="top")
    with pytest.raises(ModelError, match="outside the plane z = 0"):
        Source((0.0, 0.0, 0.5), [1, 0])
    with pytest.raises(ModelError, match="outside the plane z = 0"):
        Source(bd.CenterArc((0, 0), 1, 0, 90).rotate(bd.Axis.X, 30), [1, 0])
    with pytest.raises(ModelError, match="source 'f'.*unsupported geometry"):
        Source("abc", [1, 0], name="f")
    with pytest.raises(ModelError, match="source 'c'.*sums to"):
        Source((0, 0), [0.5, 0.6], name="c")


# ---------------------------------------------------------------------------------------- functions
def test_linear_grading_between_parallel_edges() -> None:
    W = 2.5
    f = Graded([Source(bd.Line((0, -1), (0, 2)), [1, 0]), Source(bd.Line((W, -1), (W, 2)), [0, 1])])
    rng = np.random.default_rng(5)
    p = np.stack([rng.uniform(0, W, 500), rng.uniform(-1, 2, 500)], axis=1)
    c = f.compositions(p, scale=W)
    np.testing.assert_allclose(c[:, 1], p[:, 0] / W, rtol=0, atol=1e-14)
    np.testing.assert_allclose(c.sum(axis=1), 1.0, atol=1e-15)


def test_vm305_is_expressible_without_code() -> None:
    beta = math.log(8.0)
    a = Source(bd.Line((0, 0), (0, 1)), [1, 0], law=Exponential(rate=beta), name="A")
    b = Source(bd.Line((1, 0), (1, 1)), [0, 1], law=SaturatingExponential(rate=beta, gain=math.exp(beta)), name="B")
    f = Graded([a, b])
    rng = np.random.default_rng(0)
    p = np.concatenate([rng.uniform(0, 1, (2000, 2)), np.stack([np.linspace(0, 1, 101), np.full(101, 0.5)], 1)])
    c = f.compositions(p, scale=1.0)
    np.testing.assert_allclose(c[:, 1], np.expm1(beta * p[:, 0]) / 7.0, rtol=0, atol=1e-12)
    g = function_from_dict(json.loads(json.dumps(f.to_dict())))
    np.testing.assert_array_equal(g.compositions(p, 1.0), c)


def test_single_source_and_coincident_sources() -> None:
    one = Graded([Source(bd.CenterArc((0, 0), 1, 0, 90), [0.2, 0.3, 0.5])])
    p = np.random.default_rng(0).uniform(-2, 2, (100, 2))
    np.testing.assert_array_equal(one.compositions(p, 1.0), np.tile([0.2, 0.3, 0.5], (100, 1)))
    assert one.lipschitz(1.0, (0, 0, 1, 1)) == 0.0
    f = Graded([Source((0, 0), [1, 0, 0]), Source((0, 0), [0, 1, 0]), Source((1, 0), [0, 0, 1])])
    c = f.compositions(np.array([[0.0, 0.0], [1.0, 0.0]]), 1.0)
    np.testing.assert_array_equal(c, [[0.5, 0.5, 0.0], [0.0, 0.0, 1.0]])
    with pytest.raises(ModelError, match="source 1 'b' has 3 fractions"):
        Graded([Source((0, 0), [1, 0], name="a"), Source((1, 0), [1, 0, 0], name="b")])


def test_uniform_and_blend() -> None:
    u = Uniform([0.25, 0.75])
    p = np.zeros((3, 2))
    np.testing.assert_array_equal(u.compositions(p, 1.0), [[0.25, 0.75]] * 3)
    assert u.lipschitz(1.0, (0, 0, 1, 1)) == 0.0
    with pytest.raises(ModelError, match="Uniform 'x'.*sums to"):
        Uniform([0.25, 0.7], name="x")
    g = Graded([Source((0, 0), [1, 0]), Source((1, 0), [0, 1])])
    b = Blend(u, g)
    q = np.random.default_rng(0).uniform(0, 1, (20, 2))
    np.testing.assert_allclose(b.compositions(q, 1.0), 0.5 * (u.compositions(q, 1.0) + g.compositions(q, 1.0)))
    assert b.lipschitz(1.0, (0.4, 0.4, 0.6, 0.6)) == pytest.approx(0.5 * g.lipschitz(1.0, (0.4, 0.4, 0.6, 0.6)))
    with pytest.raises(ModelError, match="2 and 3 materials"):
        Blend(u, Uniform([1, 0, 0]))
    for fn in (u, g, b):
        back = function_from_dict(json.loads(json.dumps(fn.to_dict())))
        np.testing.assert_array_equal(back.compositions(q, 1.0), fn.compositions(q, 1.0))
    with pytest.raises(ModelError, match="'spline' is unknown"):
        function_from_dict({"type": "spline"})


def test_round_trip_of_curved_sources_is_bit_for_bit() -> None:
    f = Graded(
        [
            Source(bd.Spline((0, 0), (1, 1), (2, -1), (3, 0)), [1, 0, 0], name="s", law=Quadratic()),
            Source(bd.CenterArc((1, 3), 1, 180, 180), [0, 1, 0], name="arc"),
            Source(bd.Wire([bd.Line((4, 0), (4, 2)), bd.Line((4, 2), (3, 3))]), [0, 0, 1]),
        ],
        law=Exponential(1.3),
    )
    back = function_from_dict(json.loads(json.dumps(f.to_dict())))
    p = np.random.default_rng(9).uniform(-1, 5, (5000, 2))
    np.testing.assert_array_equal(back.compositions(p, 4.0), f.compositions(p, 4.0))
    assert back.lipschitz(4.0, (0, 0, 1, 1)) == f.lipschitz(4.0, (0, 0, 1, 1))


@settings(max_examples=40, deadline=None)
@given(
    st.integers(min_value=2, max_value=5).flatmap(
        lambda m: st.tuples(
            st.lists(st.tuples(st.floats(-2, 2), st.floats(-2, 2)), min_size=m, max_size=m),
            st.lists(st.lists(st.floats(0, 1), min_size=3, max_size=3), min_size=m, max_size=m),
            st.sampled_from([law for law, _ in LAWS]),
            st.integers(0, 2**31),
        )
    )
)
def test_rows_sum_to_one_and_lie_in_unit_interval(args: tuple) -> None:
    pts, comps, law, seed = args
    sources = []
    for i, (xy, c) in enumerate(zip(pts, comps)):
        c = np.array(c) + 1e-3
        geom = xy if i % 2 == 0 else bd.Line(xy, (xy[0] + 0.7, xy[1] - 0.3))
        sources.append(Source(geom, c / c.sum()))
    f = Graded(sources, law=law)
    rng = np.random.default_rng(seed)
    p = np.concatenate([rng.uniform(-3, 3, (300, 2)), np.array(pts, dtype=float)])
    c = f.compositions(p, scale=4.0)
    assert c.shape == (len(p), 3)
    assert np.isfinite(c).all() and (c >= 0).all() and (c <= 1).all()
    np.testing.assert_allclose(c.sum(axis=1), 1.0, rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------------------- Lipschitz
def _max_ratio(f: Graded, box: tuple[float, float, float, float], scale: float, n: int = 4000) -> float:
    rng = np.random.default_rng(13)
    x0, y0, x1, y1 = box
    p = rng.uniform([x0, y0], [x1, y1], (n, 2))
    dq = rng.normal(0, 1, (n, 2))
    dq *= (rng.uniform(1e-4, 1.0, n) * min(x1 - x0, y1 - y0) / np.linalg.norm(dq, axis=1))[:, None]
    q = np.clip(p + dq, [x0, y0], [x1, y1])
    ok = np.linalg.norm(p - q, axis=1) > 0
    cp, cq = f.compositions(p[ok], scale), f.compositions(q[ok], scale)
    return float((np.linalg.norm(cp - cq, axis=1) / np.linalg.norm(p[ok] - q[ok], axis=1)).max())


LIP_CASES = {
    "linear": Linear(),
    "quadratic": Quadratic(),
    "exponential": Exponential(2.0),
    "saturating": SaturatingExponential(1.0, 2.0),
    "smoothstep": Smoothstep(),
    "power3": Power(3.0),
}


@pytest.mark.parametrize("law_name", sorted(LIP_CASES))
def test_lipschitz_bound_holds_in_boxes(law_name: str) -> None:
    f = Graded(
        [
            Source((0.0, 0.0), [1, 0, 0]),
            Source(bd.Line((2, 0), (2, 2)), [0, 1, 0]),
            Source(bd.CenterArc((0, 2), 1.0, -90, 90), [0, 0, 1]),
        ],
        law=LIP_CASES[law_name],
    )
    boxes = [(0.2, 0.2, 0.6, 0.6), (1.0, 0.0, 1.9, 0.9), (0.05, 0.05, 1.95, 1.95), (1.5, 1.5, 1.6, 1.6), (0.0, 0.0, 0.3, 0.3)]
    for box in boxes:
        bound = f.lipschitz(2.0, box)
        assert bound is not None and math.isfinite(bound)
        ratio = _max_ratio(f, box, 2.0)
        assert ratio <= bound, (law_name, box, ratio, bound)
    # a smaller box inside a bigger one never gets a larger bound
    assert f.lipschitz(2.0, (0.3, 0.3, 0.5, 0.5)) <= f.lipschitz(2.0, (0.2, 0.2, 0.6, 0.6))


def test_lipschitz_none_when_unbounded() -> None:
    two = [Source((0, 0), [1, 0]), Source((1, 0), [0, 1])]
    assert Graded(two, law=Power(0.5)).lipschitz(1.0, (-0.1, -0.1, 0.1, 0.1)) is None
    assert Graded(two, law=Power(0.5)).lipschitz(1.0, (0.2, 0.2, 0.4, 0.4)) is not None
    # sources that touch each other inside the box, with different compositions: no finite bound
    touching = [Source(bd.Line((0, 0), (1, 0)), [1, 0]), Source((1.0, 0.0), [0, 1])]
    assert Graded(touching).lipschitz(1.0, (0.5, -0.5, 1.5, 0.5)) is None
    assert Graded(touching).lipschitz(1.0, (0.0, 0.5, 1.0, 1.0)) is not None


def test_lipschitz_finite_on_boxes_touching_disjoint_sources() -> None:
    """d_i + d_k >= separation keeps the bound finite on a box that contains both sources."""
    two = Graded([Source((0, 0), [1, 0]), Source((1, 0), [0, 1])], law=Linear())
    box = (-0.5, -0.5, 1.5, 0.5)
    bound = two.lipschitz(1.0, box)
    assert bound is not None and bound >= _max_ratio(two, box, 1.0)
    beta = math.log(8.0)
    vm = Graded(
        [
            Source(bd.Line((0, 0), (0, 1)), [1, 0], law=Exponential(beta)),
            Source(bd.Line((1, 0), (1, 1)), [0, 1], law=SaturatingExponential(beta, 8.0)),
        ]
    )
    exact = math.sqrt(2.0) * beta * 8.0 / 7.0  # max |dM/dx|_2 of M = (1 - c, c), c = (8^x - 1) / 7
    bound = vm.lipschitz(1.0, (0.0, 0.0, 1.0, 1.0))
    assert bound is not None and exact <= bound < 10 * exact
    assert _max_ratio(vm, (0.0, 0.0, 1.0, 1.0), 1.0) <= exact * (1 + 1e-6)


@pytest.mark.parametrize(
    "make",
    [
        lambda: bd.CenterArc((0, 0), 1, 90, -120),  # clockwise
        lambda: bd.CenterArc((0.5, 0), 2, 200, 300),  # crosses angle 0
        lambda: bd.ThreePointArc((2, 0), (1, 1), (0, 0)),
        lambda: bd.CenterArc((0, 0), 1, 0, 360),  # full circle
        lambda: bd.Edge.make_circle(1.5, bd.Plane((0, 0, 0), (1, 0, 0), (0, 0, -1)), 20, 250),  # axis -Z
        lambda: bd.Edge.make_circle(1.5, bd.Plane.XY.rotated((0, 0, 37)), 20, 250),  # rotated x axis
    ],
)
def test_circular_arcs_are_exact_in_every_orientation(make: object) -> None:
    edge = make()  # type: ignore[operator]
    src = Source(edge, [1, 0])
    assert len(src.arcs) == 1 and not src.paths
    p = np.random.default_rng(0).uniform(-3, 3, (120, 2))
    np.testing.assert_allclose(src.distances(p), _occt_distance(p, edge.wrapped), rtol=0, atol=1e-12)


def test_compound_of_edges_and_bad_geometry() -> None:
    a, b = bd.Line((0, 0), (1, 0)), bd.CenterArc((3, 0), 1, 0, 180)
    comp = bd.Compound([a, b])
    pts = np.random.default_rng(4).uniform(-1, 4, (200, 2))
    ref = np.minimum(Source(a, [1, 0]).distances(pts), Source(b, [1, 0]).distances(pts))
    np.testing.assert_allclose(Source(comp, [1, 0]).distances(pts), ref, rtol=0, atol=1e-15)
    with pytest.raises(ModelError, match="source 'face'.*must be a point, vertex, edge, wire"):
        Source(bd.Rectangle(1, 1).faces()[0], [1, 0], name="face")
