"""Accepting 2D faces from every front end, and small OCCT geometry helpers.

:func:`as_face` turns whatever a user holds (build123d ``Face`` / ``Sketch`` / ``BuildSketch``, cadquery
``Workplane`` / ``Sketch`` / ``Face``, a raw ``TopoDS_Face`` or a closed planar ``TopoDS_Wire``) into one
validated ``TopoDS_Face`` in the plane z = 0 whose normal is +Z. Every problem is a
:class:`hetcad.errors.ModelError` whose message starts with ``where`` (e.g. ``"feature 'plate'"``).
"""

from __future__ import annotations

import math
from typing import Any

from OCP.Bnd import Bnd_Box
from OCP.BRep import BRep_Tool
from OCP.BRepAdaptor import BRepAdaptor_Curve, BRepAdaptor_Surface
from OCP.BRepBndLib import BRepBndLib
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.BRepGProp import BRepGProp
from OCP.GeomAbs import GeomAbs_BezierCurve, GeomAbs_BSplineCurve, GeomAbs_Circle, GeomAbs_Line, GeomAbs_Plane
from OCP.GProp import GProp_GProps
from OCP.ShapeAnalysis import ShapeAnalysis_Wire
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_REVERSED, TopAbs_SHELL, TopAbs_SOLID, TopAbs_WIRE
from OCP.TopAbs import TopAbs_COMPSOLID, TopAbs_ShapeEnum
from OCP.TopExp import TopExp, TopExp_Explorer
from OCP.TopLoc import TopLoc_Location
from OCP.TopoDS import TopoDS, TopoDS_Edge, TopoDS_Face, TopoDS_Shape, TopoDS_Wire

from features.occ import IndexedMapOfShape, unwrap
from features.splines import SplineImage, spline_image
from hetcad.errors import ModelError

__all__ = [
    "as_face",
    "face_area",
    "shape_bounds",
    "face_edges",
    "face_wires",
    "count_shapes",
    "to_face",
    "to_edge",
    "to_wire",
    "to_vertex",
]

_PLANE_TOL = 1e-7  # relative to the face size

# downcasts: ``TopoDS.Face_s`` on OCP 7.9, ``TopoDS.Face`` on OCP 8.0
to_face = getattr(TopoDS, "Face_s", None) or getattr(TopoDS, "Face")
to_edge = getattr(TopoDS, "Edge_s", None) or getattr(TopoDS, "Edge")
to_wire = getattr(TopoDS, "Wire_s", None) or getattr(TopoDS, "Wire")
to_vertex = getattr(TopoDS, "Vertex_s", None) or getattr(TopoDS, "Vertex")


def count_shapes(shape: TopoDS_Shape, kind: TopAbs_ShapeEnum) -> int:
    """Number of distinct sub-shapes of type ``kind`` (TopExp.MapShapes)."""
    m = IndexedMapOfShape()
    TopExp.MapShapes_s(shape, kind, m)
    return m.Extent()


def _sub_shapes(shape: TopoDS_Shape, kind: TopAbs_ShapeEnum) -> list[TopoDS_Shape]:
    m = IndexedMapOfShape()
    TopExp.MapShapes_s(shape, kind, m)
    return [m.FindKey(i) for i in range(1, m.Extent() + 1)]


AREA_EPS = 1e-10
"""Relative accuracy asked of OCCT's adaptive area integration. Without it, BRepGProp integrates with a
fixed Gauss rule that is badly wrong on faces bounded by periodic B-splines (measured on the turbine
blade's coating: 12.017 instead of 55.066 mm^2; pinned by tests/test_geometry.py)."""


_LINE, _CIRCLE = GeomAbs_Line.value, GeomAbs_Circle.value
_REVERSED = TopAbs_REVERSED.value
_SPLINES = (GeomAbs_BSplineCurve.value, GeomAbs_BezierCurve.value)


def _cross(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


def curve_image(edge: TopoDS_Edge, images: dict[int, tuple[Any, SplineImage | None]] | None) -> SplineImage | None:
    """The :class:`features.splines.SplineImage` of an edge's B-spline / Bezier 3D curve (``None`` if it has
    none, or a location), cached in ``images`` by the curve handle: the pieces a Boolean cuts from one edge
    share its curve handle, so a model reads each curve's poles once. ``images`` maps ``id(handle)`` to
    ``(handle, image)``; holding the handle keeps its Python wrapper (and so the id) alive, and the entry
    is used only when the handle returned is that same object."""
    loc = TopLoc_Location()
    g = BRep_Tool.Curve_s(edge, loc, 0.0, 0.0)
    if g is None or not loc.IsIdentity():
        return None
    if images is None:
        return spline_image(g)
    hit = images.get(id(g))
    if hit is not None and hit[0] is g:
        return hit[1]
    img = spline_image(g)
    images[id(g)] = (g, img)
    return img


def edge_green(e: TopoDS_Edge, c: BRepAdaptor_Curve, kind: int, u0: float, u1: float, ax: float, ay: float,
               bx: float, by: float, ox: float, oy: float,
               images: dict[int, tuple[Any, SplineImage | None]] | None, splines: bool = True) -> float | None:
    """The integral of (x - ox) dy - (y - oy) dx along edge ``e`` in its curve's parameter direction
    (``c`` its adaptor, ``kind`` the int value of ``c.GetType()``, ``u0``, ``u1`` its parameter range,
    ``(ax, ay)``, ``(bx, by)`` its points there): lines and circular arcs in closed form, B-spline /
    Bezier curves (with ``splines``) by :meth:`features.splines.SplineImage.green`; ``None`` for other
    curves or a spline that cannot be imaged. The caller negates it for a REVERSED edge."""
    if kind == _LINE:
        return _cross(ax - ox, ay - oy, bx - ox, by - oy)
    if kind == _CIRCLE:
        circ = c.Circle()
        ctr, r = circ.Location(), circ.Radius()
        X, Y = circ.XAxis().Direction(), circ.YAxis().Direction()
        cx, cy = ctr.X() - ox, ctr.Y() - oy
        return (r * ((math.cos(u1) - math.cos(u0)) * _cross(cx, cy, X.X(), X.Y())
                     + (math.sin(u1) - math.sin(u0)) * _cross(cx, cy, Y.X(), Y.Y()))
                + r * r * _cross(X.X(), X.Y(), Y.X(), Y.Y()) * (u1 - u0))
    if splines and kind in _SPLINES:
        img = curve_image(e, images)
        if img is None:
            return None
        return img.green(u0, u1, ox, oy)
    return None


def loops_close(sx: list[float], sy: list[float], ex: list[float], ey: list[float],
                chains: list[int] | None = None) -> bool:
    """Whether the edges with starts ``(sx, sy)`` and ends ``(ex, ey)`` (as the face orients them) form
    closed loops: every edge's start is some edge's end and every end some start, within 1e-9 of the
    points' extent. A Boolean may leave gaps within the vertex tolerance (an interface closer to a box
    side than OCCT's tolerance); Green's theorem needs closed loops (the callers integrate such faces
    with GProp instead). ``chains``: the indices where the edges of each wire begin when the edges come
    in connection order (``BRepTools_WireExplorer``): then each edge's end is first compared with the
    next edge's start only (the last edge of a wire with its first), which settles the common case in
    O(n) with the same answer (a match for every start and every end); the all-pairs comparison decides
    the rest. (Plain Python: a cell has a few edges, where numpy's per-call cost dominated.)"""
    lim = 1e-9 * max(max(max(sx) - min(sx), max(sy) - min(sy)), 1e-300)
    n = len(sx)
    if chains is not None:
        ends = chains[1:] + [n]
        if all(max(abs(sx[i + 1 if i + 1 < b else a] - ex[i]), abs(sy[i + 1 if i + 1 < b else a] - ey[i])) <= lim
               for a, b in zip(chains, ends) for i in range(a, b)):
            return True
    gap = [[max(abs(sx[i] - ex[j]), abs(sy[i] - ey[j])) for j in range(n)] for i in range(n)]
    return not (max(min(row) for row in gap) > lim or max(min(gap[i][j] for i in range(n)) for j in range(n)) > lim)


def _line_arc_area(face: TopoDS_Face, images: dict[int, tuple[Any, SplineImage | None]] | None = None,
                   splines: bool = True) -> float | None:
    """The area of a planar face bounded by lines, circular arcs and (with ``splines``) B-spline / Bezier
    curves, by Green's theorem: half the sum over its edges of the integral of x dy - y dx, each edge with
    the orientation the face gives it; lines and arcs in closed form, B-splines by Gauss-Legendre
    quadrature per knot span (exact for polynomial ones, :mod:`features.splines`; ``images`` caches the
    curves, see :func:`curve_image`). ``None`` when an edge is of another kind or its curve cannot be
    imaged, or the edges do not close up (the caller integrates with GProp). :func:`edge_green` and
    :func:`loops_close` are its steps (``features.model`` gathers them while it walks a cell's wires)."""
    total = 0.0
    ox = oy = None  # the sum is taken about the first edge's start: no cancellation for small far faces
    sx: list[float] = []  # start and end points of the edges, as the face orients them
    sy: list[float] = []
    ex: list[float] = []
    ey: list[float] = []
    exp = TopExp_Explorer(face, TopAbs_EDGE)
    while exp.More():
        e = to_edge(exp.Current())
        exp.Next()
        c = BRepAdaptor_Curve(e)
        kind = c.GetType().value  # an int: comparing OCP's enums costs ~1 us each
        u0, u1 = c.FirstParameter(), c.LastParameter()
        pa, pb = c.Value(u0), c.Value(u1)
        ax, ay, bx, by = pa.X(), pa.Y(), pb.X(), pb.Y()
        if ox is None:
            ox, oy = ax, ay
        v = edge_green(e, c, kind, u0, u1, ax, ay, bx, by, ox, oy, images, splines)
        if v is None:
            return None
        if e.Orientation().value == _REVERSED:  # ints: comparing OCP's enums costs ~0.5 us more
            ax, ay, bx, by, v = bx, by, ax, ay, -v
        sx.append(ax)
        sy.append(ay)
        ex.append(bx)
        ey.append(by)
        total += v
    # (no chains: the explorer's order is not the connection order; measured on the Splitter's cells)
    if not sx or not loops_close(sx, sy, ex, ey):
        return None
    return abs(0.5 * total)


def face_area(face: TopoDS_Shape, images: dict[int, tuple[Any, SplineImage | None]] | None = None) -> float:
    """Exact area of a face or a compound of faces: for a single face bounded by lines, circular arcs and
    B-spline / Bezier curves by Green's theorem (:func:`_line_arc_area`: measured ~60-75 us per quadtree
    cell face, line/arc or B-spline, against GProp's ~200-340 us on this loaded 2-core machine; they
    agree with GProp to its own accuracy, 2e-10 relative at worst, median 3e-14 on the turbine blade's
    cells; tests/test_geometry.py and tests/test_splines.py; ``images`` caches the B-spline curves, see
    :func:`curve_image`), else by GProp surface properties (adaptive, relative accuracy AREA_EPS)."""
    if face.ShapeType() == TopAbs_FACE:
        a = _line_arc_area(to_face(face), images)
        if a is not None:
            return a
    props = GProp_GProps()
    BRepGProp.SurfaceProperties_s(face, props, AREA_EPS)
    return float(props.Mass())


def shape_bounds(shape: TopoDS_Shape, optimal: bool = True) -> tuple[float, float, float, float]:
    """``(xmin, ymin, xmax, ymax)`` of a shape (optimal bounding box, no enlargement gap)."""
    box = Bnd_Box()
    if optimal:
        BRepBndLib.AddOptimal_s(shape, box, False, False)
    else:
        BRepBndLib.Add_s(shape, box)
    xmin, ymin, _zmin, xmax, ymax, _zmax = _box_get(box)
    return (float(xmin), float(ymin), float(xmax), float(ymax))


def _bounds3(shape: TopoDS_Shape) -> tuple[float, ...]:
    box = Bnd_Box()
    BRepBndLib.AddOptimal_s(shape, box, False, False)
    return _box_get(box)


def _box_get(box: Bnd_Box) -> tuple[float, float, float, float, float, float]:
    """``Bnd_Box.Get()`` without it (OCP 8 cannot convert its return value): corners."""
    lo, hi = box.CornerMin(), box.CornerMax()
    return (lo.X(), lo.Y(), lo.Z(), hi.X(), hi.Y(), hi.Z())


def face_edges(face: TopoDS_Shape) -> list[TopoDS_Edge]:
    """The distinct edges of a face, in the deterministic order of ``TopExp.MapShapes``."""
    return [to_edge(e) for e in _sub_shapes(face, TopAbs_EDGE)]


def face_wires(face: TopoDS_Face) -> list[TopoDS_Wire]:
    """The wires of a face, in explorer order."""
    out = []
    exp = TopExp_Explorer(face, TopAbs_WIRE)
    while exp.More():
        out.append(to_wire(exp.Current()))
        exp.Next()
    return out


def face_normal_z(face: TopoDS_Shape) -> float:
    """z component of the topological normal of a planar face (sign includes the face orientation)."""
    face = to_face(face)
    surf = BRepAdaptor_Surface(face, False)
    nz = surf.Plane().Axis().Direction().Z()
    if face.Orientation() == TopAbs_REVERSED:
        nz = -nz
    return float(nz)


def _wire_to_face(wire: TopoDS_Wire, where: str) -> TopoDS_Face:
    if not BRep_Tool.IsClosed_s(wire):
        raise ModelError(f"{where}: the wire is open (not closed), cannot make a face from it")
    mk = BRepBuilderAPI_MakeFace(wire, True)
    if not mk.IsDone():
        raise ModelError(f"{where}: the closed wire is not planar, cannot make a face from it")
    return mk.Face()


def as_face(obj: Any, where: str = "face") -> TopoDS_Face:
    """One validated planar face in z = 0 with normal +Z from any front-end object.

    Raises :class:`ModelError` (message starting with ``where``) when ``obj`` is not a shape, is a solid
    or shell, holds several faces (the count is given) or none, is not planar or not in z = 0, has an
    open or self-intersecting boundary, is invalid for OCCT, or has zero area.
    """
    try:
        shape = unwrap(obj)
    except TypeError as exc:
        raise ModelError(f"{where}: expected a 2D face, got {exc}") from None
    if shape is None or shape.IsNull():
        raise ModelError(f"{where}: the shape is empty (null)")

    st = shape.ShapeType()
    if st in (TopAbs_SOLID, TopAbs_COMPSOLID) or count_shapes(shape, TopAbs_SOLID) > 0:
        raise ModelError(f"{where}: a 3D solid where a 2D face is expected")
    if st == TopAbs_SHELL or count_shapes(shape, TopAbs_SHELL) > 0:
        raise ModelError(f"{where}: a shell where a single 2D face is expected")

    n_faces = count_shapes(shape, TopAbs_FACE)
    if n_faces > 1:
        raise ModelError(f"{where}: expected one face, got {n_faces} faces (use one feature per face)")
    if n_faces == 1:
        face = to_face(_sub_shapes(shape, TopAbs_FACE)[0])
    else:
        wires = _sub_shapes(shape, TopAbs_WIRE)
        if len(wires) == 1:
            face = _wire_to_face(to_wire(wires[0]), where)
        elif len(wires) > 1:
            raise ModelError(f"{where}: expected one face or one closed wire, got {len(wires)} wires")
        else:
            n_edges = count_shapes(shape, TopAbs_EDGE)
            if n_edges:
                raise ModelError(f"{where}: {n_edges} loose edge(s), not a closed wire or a face")
            raise ModelError(f"{where}: the shape holds no face")

    # planar and in z = 0
    surf = BRepAdaptor_Surface(face, False)
    if surf.GetType() != GeomAbs_Plane:
        raise ModelError(f"{where}: the face is not planar (surface type {surf.GetType().name})")
    b = _bounds3(face)
    size = max(b[3] - b[0], b[4] - b[1], 1e-300)
    tol = _PLANE_TOL * size + 1e-9
    dz = surf.Plane().Axis().Direction()
    if abs(abs(dz.Z()) - 1.0) > 1e-9 or abs(b[2]) > tol or abs(b[5]) > tol:
        raise ModelError(
            f"{where}: the face is not in the plane z = 0 (normal ({dz.X():.3g}, {dz.Y():.3g}, "
            f"{dz.Z():.3g}), z in [{b[2]:.6g}, {b[5]:.6g}])"
        )

    # closed, non-self-intersecting wires
    wires = face_wires(face)
    if not wires:
        raise ModelError(f"{where}: the face has no boundary wire")
    for i, w in enumerate(wires):
        if not BRep_Tool.IsClosed_s(w):
            raise ModelError(f"{where}: boundary wire {i} is open (not closed)")
        saw = ShapeAnalysis_Wire(w, face, tol)
        if saw.CheckSelfIntersection():
            raise ModelError(f"{where}: boundary wire {i} is self-intersecting")
    area = face_area(face)
    if not (abs(area) > 1e-12 * size * size) or size <= 1e-300:
        raise ModelError(f"{where}: the face has zero area")
    if len(wires) > 1 and not BRepCheck_Analyzer(face).IsValid():
        raise ModelError(f"{where}: the face is invalid (holes intersect the outer boundary or each other)")
    if not BRepCheck_Analyzer(face).IsValid():
        raise ModelError(f"{where}: the face is invalid for OpenCASCADE (BRepCheck_Analyzer)")


    if face_normal_z(face) < 0:
        face = to_face(face.Reversed())
    return face
