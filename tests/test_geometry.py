"""features.geometry.as_face: every accepted input kind and every rejected one."""

from __future__ import annotations

import math

import build123d as bd
import pytest
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_MakePolygon
from OCP.gp import gp_Pln, gp_Pnt
from OCP.TopoDS import TopoDS_Face

from features.geometry import as_face, face_area, face_edges, face_normal_z, shape_bounds
from hetcad.errors import ModelError


def _ok(face: TopoDS_Face, area: float) -> None:
    assert isinstance(face, TopoDS_Face)
    assert face_normal_z(face) > 0.99
    assert face_area(face) == pytest.approx(area, rel=1e-12)


# ------------------------------------------------------------------------------------------ build123d
def test_build123d_face() -> None:
    _ok(as_face(bd.Rectangle(2, 3).face(), "f"), 6.0)


def test_build123d_sketch() -> None:
    _ok(as_face(bd.Rectangle(2, 3) - bd.Circle(0.5), "f"), 6.0 - math.pi * 0.25)


def test_build123d_buildsketch() -> None:
    with bd.BuildSketch() as sk:
        bd.Circle(1)
    _ok(as_face(sk, "f"), math.pi)


def test_build123d_located_face() -> None:
    f = as_face(bd.Pos(10, -5) * bd.Rectangle(2, 2), "f")
    _ok(f, 4.0)
    assert shape_bounds(f) == pytest.approx((9, -6, 11, -4), abs=1e-9)


def test_raw_topods_face_and_reversed_face_normalised() -> None:
    raw = bd.Rectangle(2, 3).face().wrapped
    _ok(as_face(raw, "f"), 6.0)
    rev = raw.Reversed()
    assert face_normal_z(rev) < 0
    _ok(as_face(rev, "f"), 6.0)


def test_raw_closed_wire() -> None:
    poly = BRepBuilderAPI_MakePolygon(gp_Pnt(0, 0, 0), gp_Pnt(2, 0, 0), gp_Pnt(0, 2, 0), True)
    _ok(as_face(poly.Wire(), "f"), 2.0)


def test_face_edges_deterministic() -> None:
    f = as_face(bd.Rectangle(2, 3).face(), "f")
    e1 = face_edges(f)
    e2 = face_edges(f)
    assert len(e1) == 4 and all(a.IsSame(b) for a, b in zip(e1, e2))


# ------------------------------------------------------------------------------------------ cadquery
def test_cadquery_inputs() -> None:
    cq = pytest.importorskip("cadquery")
    _ok(as_face(cq.Workplane().rect(2, 3), "wp wire"), 6.0)
    _ok(as_face(cq.Workplane().rect(2, 3).extrude(1).faces("<Z"), "wp face"), 6.0)
    _ok(as_face(cq.Sketch().rect(2, 3), "sketch"), 6.0)
    circle = cq.Face.makeFromWires(cq.Wire.makeCircle(1, cq.Vector(), cq.Vector(0, 0, 1)))
    _ok(as_face(circle, "face"), math.pi)


def test_cadquery_solid_rejected() -> None:
    cq = pytest.importorskip("cadquery")
    with pytest.raises(ModelError, match="wp: a 3D solid"):
        as_face(cq.Workplane().rect(2, 2).extrude(1), "wp")


# ------------------------------------------------------------------------------------------ bad input
def test_not_a_shape() -> None:
    with pytest.raises(ModelError, match="feature 'x': expected a 2D face, got not a shape"):
        as_face(42, "feature 'x'")


def test_solid() -> None:
    with pytest.raises(ModelError, match="feature 'x': a 3D solid"):
        as_face(bd.Box(1, 1, 1), "feature 'x'")


def test_shell() -> None:
    with pytest.raises(ModelError, match="feature 'x': a shell"):
        as_face(bd.Box(1, 1, 1).shells()[0], "feature 'x'")


def test_several_faces() -> None:
    two = bd.Rectangle(1, 1) + bd.Pos(3, 0) * bd.Rectangle(1, 1)
    with pytest.raises(ModelError, match="got 2 faces"):
        as_face(two, "feature 'x'")


def test_not_planar() -> None:
    cyl = bd.Cylinder(1, 1).faces().filter_by(bd.GeomType.CYLINDER)[0]
    with pytest.raises(ModelError, match="not planar"):
        as_face(cyl, "feature 'x'")


@pytest.mark.parametrize(
    "shape",
    [bd.Plane.XZ * bd.Rectangle(1, 1), bd.Pos(0, 0, 1) * bd.Rectangle(1, 1)],
    ids=["vertical", "offset"],
)
def test_not_in_plane_z0(shape) -> None:
    with pytest.raises(ModelError, match="not in the plane z = 0"):
        as_face(shape, "feature 'x'")


def test_open_wire() -> None:
    with pytest.raises(ModelError, match="open"):
        as_face(bd.Polyline((0, 0), (1, 0), (1, 1)), "feature 'x'")


def test_self_intersecting() -> None:
    bow = bd.Polyline((0, 0), (1, 0), (0, 1), (1, 1), close=True)
    with pytest.raises(ModelError, match="self-intersecting"):
        as_face(bow, "feature 'x'")


def test_zero_area() -> None:
    flat = BRepBuilderAPI_MakeFace(gp_Pln(), 0.0, 1.0, 0.0, 0.0).Face()
    with pytest.raises(ModelError, match="zero area"):
        as_face(flat, "feature 'x'")
    sliver = BRepBuilderAPI_MakePolygon(gp_Pnt(0, 0, 0), gp_Pnt(1, 0, 0), gp_Pnt(1, 1e-14, 0), True)
    with pytest.raises(ModelError, match="zero area"):
        as_face(sliver.Wire(), "feature 'x'")


def test_loose_edges_and_empty() -> None:
    with pytest.raises(ModelError, match="loose edge"):
        as_face(bd.Edge.make_line((0, 0), (1, 0)), "feature 'x'")



def _gprop_area(face) -> float:
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    from features.geometry import AREA_EPS

    p = GProp_GProps()
    BRepGProp.SurfaceProperties_s(face, p, AREA_EPS)
    return float(p.Mass())


@pytest.mark.parametrize("make, exact", [
    (lambda: bd.Rectangle(40, 30) - bd.Pos(3, 2) * bd.Circle(7.5), 40 * 30 - math.pi * 7.5**2),
    (lambda: bd.Pos(1e4, -2e4) * bd.Circle(1e-3), math.pi * 1e-6),  # small and far: no cancellation
    (lambda: bd.RectangleRounded(120, 60, 8), 120 * 60 - (4 - math.pi) * 64),
    (lambda: bd.Pos(-2, 3) * bd.Rot(0, 0, 33) * bd.SlotOverall(10, 4), 6 * 4 + math.pi * 4),
    (lambda: bd.Circle(5) & bd.Pos(4, 0) * bd.Rectangle(3, 3), None),  # trimmed arc, REVERSED edges
    (lambda: bd.Circle(5) - bd.Pos(2.5, 0) * bd.Circle(1) - bd.Pos(-2.5, 0) * bd.Circle(1), math.pi * 23),
])
def test_line_arc_area_in_closed_form(make, exact) -> None:
    """Faces bounded by lines and circular arcs get their area in closed form; it agrees with OCCT's
    adaptive integration (and with the exact value where it is known) to 1e-11 relative."""
    from features.geometry import _line_arc_area

    face = as_face(make(), "t")
    a = _line_arc_area(face)
    assert a is not None
    assert a == pytest.approx(_gprop_area(face), rel=1e-11)
    if exact is not None:
        assert a == pytest.approx(exact, rel=1e-12)
    assert face_area(face) == a
    # mirrored (a REVERSED face): the same area
    assert _line_arc_area(face.Reversed()) == pytest.approx(a, rel=1e-14)


def test_face_area_of_splines_in_closed_form_and_compounds_by_occt() -> None:
    """B-spline faces: Green's theorem with exact quadrature (tests/test_splines.py), not GProp; compounds
    still go to GProp."""
    from features.geometry import _line_arc_area

    spline = as_face(bd.Face(bd.Wire([bd.Spline((0, 0), (2, 1), (4, 0)), bd.Line((4, 0), (0, 0))])), "s")
    assert _line_arc_area(spline, splines=False) is None
    assert face_area(spline) == _line_arc_area(spline)
    assert face_area(spline) == pytest.approx(_gprop_area(spline), rel=1e-12) and face_area(spline) > 0
    two = (bd.Rectangle(2, 2) + bd.Pos(5, 0) * bd.Rectangle(1, 1)).wrapped
    assert face_area(two) == pytest.approx(5.0, rel=1e-12)
