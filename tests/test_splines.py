"""features.splines / geometry.face_area: exact Green's-theorem areas of faces bounded by B-spline and
Bezier curves (polynomial and rational), checked against GProp, exact circle areas and the pieces OCCT's
Booleans cut from them (the quadtree's cell faces)."""

from __future__ import annotations

import math

import build123d as bd
import numpy as np
import pytest
from OCP.BRepAlgoAPI import BRepAlgoAPI_Common
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeFace, BRepBuilderAPI_MakeWire
from OCP.BRepGProp import BRepGProp
from OCP.GC import GC_MakeCircle
from OCP.GeomConvert import GeomConvert
from OCP.GProp import GProp_GProps
from OCP.TopAbs import TopAbs_FACE
from OCP.TopExp import TopExp_Explorer
from OCP.gp import gp_Pln, gp_Pnt
import OCP.Convert as Convert

from features.geometry import AREA_EPS, _line_arc_area, as_face, face_area, to_face


def _gprop(face) -> float:
    p = GProp_GProps()
    BRepGProp.SurfaceProperties_s(face, p, AREA_EPS)
    return float(p.Mass())


def _common_faces(face, box):
    x0, y0, x1, y1 = box
    bf = BRepBuilderAPI_MakeFace(gp_Pln(), x0, x1, y0, y1).Face()
    out = []
    exp = TopExp_Explorer(BRepAlgoAPI_Common(face, bf).Shape(), TopAbs_FACE)
    while exp.More():
        out.append(to_face(exp.Current()))
        exp.Next()
    return out


def _periodic_spline_face():
    t = np.linspace(0, 2 * math.pi, 23)[:-1]
    pts = [bd.Vector(3 + 2.0 * math.cos(a) + 0.3 * math.cos(3 * a), -1 + 1.2 * math.sin(a), 0) for a in t]
    return as_face(bd.Face(bd.Wire([bd.Edge.make_spline(pts, periodic=True)])), "periodic")


def test_periodic_bspline_face_and_its_box_pieces() -> None:
    """A periodic cubic B-spline face and every piece of it that a grid of boxes cuts (pieces across the
    seam included): the Green's-theorem area agrees with GProp to 1e-10 (GProp's own accuracy is 1e-10),
    the pieces add up to the whole to 1e-12, and one image serves every piece (same curve handle)."""
    face = _periodic_spline_face()
    images: dict = {}
    whole = face_area(face, images)
    assert _line_arc_area(face, images) == whole
    assert _line_arc_area(face, splines=False) is None
    assert whole == pytest.approx(_gprop(face), rel=1e-10)
    assert len(images) == 1
    xs, ys = np.linspace(0.5, 5.5, 6), np.linspace(-2.5, 0.5, 5)
    total, n_spline = 0.0, 0
    for x0, x1 in zip(xs[:-1], xs[1:]):
        for y0, y1 in zip(ys[:-1], ys[1:]):
            for f in _common_faces(face, (x0, y0, x1, y1)):
                a = _line_arc_area(f, images)
                assert a is not None
                assert a == pytest.approx(_gprop(f), rel=1e-10)
                if _line_arc_area(f, splines=False) is None:
                    n_spline += 1
                total += a
    assert n_spline >= 12
    assert total == pytest.approx(whole, rel=1e-12)
    assert len(images) == 1


@pytest.mark.parametrize("ptype", ["Convert_TgtThetaOver2", "Convert_QuasiAngular", "Convert_RationalC1"])
def test_rational_circle_areas_exact(ptype: str) -> None:
    """OCCT's NURBS circles (three parameterisations): the disk, a quarter disk and a circular segment
    cut by Booleans have their exact areas to 1e-13 relative."""
    cx, cy, r = 3.0, -2.0, 1.7
    circ = GC_MakeCircle(gp_Pnt(cx + r, cy, 0), gp_Pnt(cx, cy + r, 0), gp_Pnt(cx - r, cy, 0)).Value()
    bs = GeomConvert.CurveToBSplineCurve_s(circ, getattr(Convert.Convert_ParameterisationType, ptype))
    assert bs.IsRational()
    edge = BRepBuilderAPI_MakeEdge(bs).Edge()
    disk = as_face(BRepBuilderAPI_MakeFace(BRepBuilderAPI_MakeWire(edge).Wire()).Face(), "nurbs disk")
    images: dict = {}
    assert _line_arc_area(disk, images) == pytest.approx(math.pi * r * r, rel=1e-13)
    quarter = _common_faces(disk, (cx, cy, cx + 2 * r, cy + 2 * r))
    assert len(quarter) == 1
    assert _line_arc_area(quarter[0], images) == pytest.approx(math.pi * r * r / 4, rel=1e-13)
    d = 0.6
    seg = _common_faces(disk, (cx + d, cy - 2 * r, cx + 2 * r, cy + 2 * r))
    exact = r * r * math.acos(d / r) - d * math.sqrt(r * r - d * d)
    assert len(seg) == 1
    assert _line_arc_area(seg[0], images) == pytest.approx(exact, rel=1e-13)
    assert face_area(seg[0], images) == _line_arc_area(seg[0], images)


def test_bezier_face_exact() -> None:
    """A cubic Bezier closed by a line: the area in closed form (shoelace of the exact polynomial integral)."""
    P = np.array([(0.0, 0.0), (1.0, 2.0), (3.0, 2.5), (4.0, 0.5)])
    face = as_face(bd.Face(bd.Wire([bd.Bezier(*[tuple(p) for p in P]), bd.Line(tuple(P[-1]), tuple(P[0]))])), "bez")
    # exact: integral of x dy along the Bezier (polynomial in t) plus the closing line, halved form
    t = np.polynomial.Polynomial([0, 1])
    B = [(1 - t) ** 3, 3 * t * (1 - t) ** 2, 3 * t**2 * (1 - t), t**3]
    x = sum(b * p for b, p in zip(B, P[:, 0]))
    y = sum(b * p for b, p in zip(B, P[:, 1]))
    g = (x * y.deriv() - y * x.deriv()).integ()
    v = g(1.0) - g(0.0) + (P[-1, 0] * P[0, 1] - P[0, 0] * P[-1, 1])
    a = _line_arc_area(face)
    assert a == pytest.approx(abs(0.5 * v), rel=1e-14)
    assert a == pytest.approx(_gprop(face), rel=1e-10)


def test_other_curves_keep_gprop() -> None:
    """An ellipse is neither a line, an arc nor a B-spline: no closed form, GProp's area."""
    face = as_face(bd.Ellipse(3, 1), "ellipse")
    assert _line_arc_area(face) is None
    assert face_area(face) == pytest.approx(math.pi * 3, rel=1e-10)


def test_located_spline_face_keeps_gprop() -> None:
    """A moved face's B-spline edges carry a location: no image (the curve is not where its poles say),
    GProp's area, the same as the unmoved face's."""
    from OCP.TopoDS import TopoDS_Face

    face = _periodic_spline_face()
    moved = as_face(bd.Pos(7, -3) * bd.Face(face), "moved")
    assert isinstance(moved, TopoDS_Face)
    images: dict = {}
    a = face_area(moved, images)
    assert a == pytest.approx(face_area(face), rel=1e-10)
    assert _line_arc_area(moved, images) is None  # a location on the edge: GProp
    assert a == _gprop(moved)
