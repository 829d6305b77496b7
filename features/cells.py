"""The cells of cut boxes assembled from the model's edges, without an OCCT Boolean per level.

A cut box's cells are the pieces of the model's region faces inside the box. Instead of splitting the region
faces by the box sides (``BRepAlgoAPI_Splitter``, the paper-faithful reference, ``cells="splitter"``), this
module (``cells="assembled"``, the default):

1. intersects every model edge with the lines of the box sides: lines and circular arcs in closed form,
   polynomial B-splines by bisection on their x- (y-) monotone pieces (the roots of the derivative of the
   spline's piecewise-polynomial image, :mod:`features.splines`), each (edge, line) once per model
   (cached: the lines of a level are the lines of the next level's even positions);
2. splits each edge at its crossings into pieces that lie inside the closed box, and snaps the piece ends
   that lie within the merge tolerance of a side onto it (the same bits in the two boxes that share it):
   so a vertex on a grid line, a crossing at a box corner, a straight edge along a side need nothing
   special; a curve tangent to a side line (an extremum of x or y within the merge tolerance of it) is
   split at the tangency point instead of at its two near-coincident crossings;
3. chains the pieces of each region inside the box (the region is on the left of its oriented edges:
   FORWARD edges of its face) from an entry on the box boundary to an exit, and closes them along the box
   sides counter-clockwise (a Weiler-Atherton walk; where an exit and an entry meet at one point, a
   vertex or a tangency on a side, the walk connects them unless the box side leaving that point lies in
   the region's angle there: two lobes touching); pieces that never touch the box boundary form closed
   loops (counter-clockwise: outer rings, clockwise: holes, given to the outer ring that contains them);
   a straight edge lying along a box side belongs to the box it has on its left;
4. discretises the rings exactly as ``HetObject._face_cell`` does the Splitter's faces (a line's start, a
   curve by ``_curve_params`` with the same deflection: its parameters found without OCCT where they are
   certain, :meth:`CellAssembler._resolve_pieces`) and integrates the exact area by Green's theorem
   on the pieces (:func:`features.geometry.edge_green`; box sides in closed form).

For the quadtree's certificate that a cut box must split (``meshing.quadtree._sure_by_arcs``),
:meth:`CellAssembler.perimeter_arcs` gives, without the walk or the rings, the arcs of a box's perimeter
between consecutive boundary crossings: the crossings at their ends and the corners on them are ring
vertices of one cell (doubtful boxes give none).

Anything it cannot certify (a curve type without a closed form or polynomial image: ellipses, offsets,
rational B-splines; a near-tangency just beyond a box corner; ambiguous chaining; two entries at one
point; an inconsistent walk or ring orientation; a hole in no outer ring; a box centre classified ON a
boundary) makes the box *degenerate*: the caller computes that box's cells with the Splitter instead and
counts the reason in ``HetObject.cell_fallbacks``. Measured: no fallback on any example, on random box
sets over them, or on the fuzz models (tests/test_cells_assembled.py).
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from itertools import chain
from operator import itemgetter
from typing import Any, Callable, Iterator

import numpy as np
from numpy.typing import NDArray
from OCP.BRep import BRep_Tool
from OCP.GeomAbs import GeomAbs_BezierCurve, GeomAbs_BSplineCurve, GeomAbs_C2, GeomAbs_Circle, GeomAbs_Line

from features.geometry import curve_image, shape_bounds

__all__ = ["CellAssembler", "Degenerate"]

_LINE, _CIRCLE = GeomAbs_Line.value, GeomAbs_Circle.value
_BSPLINE = -1  # (our own kind for the polynomial B-spline and Bezier curves)
_SPLINES = (GeomAbs_BSplineCurve.value, GeomAbs_BezierCurve.value)
_TWO_PI = 2.0 * math.pi
_other = itemgetter(1)


class Degenerate(Exception):
    """A box whose cells this construction cannot certify; ``args[0]`` names the reason."""


def _bisect(E: "_Edge", axis: int, lo: NDArray[np.float64], hi: NDArray[np.float64], flo: NDArray[np.float64],
            c: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """The roots of ``E``'s ``axis`` coordinate minus ``c`` (a scalar or one per bracket) in the brackets
    ``[lo, hi]`` ``(m,)`` (``flo`` the values at ``lo``, of the other sign than at ``hi``), bisected
    together to the last bit of the parameter: the middles ``(m,)`` of the final brackets."""
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if np.all((mid <= lo) | (mid >= hi)):
            break
        fm = E.evaluate(mid)[:, axis] - c
        left = (fm * flo) <= 0  # the root is in [lo, mid]
        hi = np.where(left, mid, hi)
        lo = np.where(left, lo, mid)
        flo = np.where(left, flo, fm)
    return 0.5 * (lo + hi)


def _linspace(a: float, b: float, n: int) -> list[float]:
    """``np.linspace(a, b, n).tolist()`` (n >= 2), bit for bit (``features.model._linspace``)."""
    step = (b - a) / (n - 1)
    if step == 0:
        return [i / (n - 1) * (b - a) + a for i in range(n - 1)] + [b]
    return [i * step + a for i in range(n - 1)] + [b]


def _tidy_params(us: list[float], u0: float, u1: float, closed: bool) -> list[float]:
    """What ``features.model._curve_param_list`` makes of ``GCPnts_UniformDeflection``'s parameters ``us``
    (at least two): clamped to ``[u0, u1]``, the ends exactly ``u0`` and ``u1``, sorted, distinct, and a
    ``linspace`` of 3 (closed: 5) when fewer are left."""
    us = [min(max(u, u0), u1) for u in us]
    us[0], us[-1] = u0, u1
    us.sort()
    us = [u for k, u in enumerate(us) if k == 0 or u != us[k - 1]]
    minimum = 4 if closed else 2
    if len(us) < minimum + 1:
        us = _linspace(u0, u1, minimum + 1)
    return us


def _circle_gcpnts(u0: float, u1: float, deflection: float, radius: float) -> list[float] | None:
    """``GCPnts_UniformDeflection``'s parameters on ``[u0, u1]`` of a circle of ``radius`` (OCCT's
    ``PerformCircular`` and its final ``Controle``, replayed operation by operation: the same floats),
    or ``None`` when the number of points is within rounding of the next integer (``ACos`` may round
    otherwise than Python's ``math.acos``: only the count depends on it) or out of range."""
    angle = 2.0 * math.acos(max(1.0 - deflection / radius, 0.0))
    if not angle > 0.0:
        return None
    q = (u1 - u0) / angle
    if not 0.0 <= q < 1e6 or abs(q - round(q)) <= 1e-9 * max(1.0, q):
        return None
    n = int(q) + 2
    step = (u1 - u0) / (n - 1)
    us = []
    u = u0
    for _ in range(n):
        us.append(u)
        u += step
    if n > 2:  # GCPnts_UniformDeflection's control of the last points
        ua, ub = us[n - 3], us[n - 2]
        if u1 - ub < 0.33 * (u1 - ua):
            us[n - 2] = (u1 + ua) * 0.5
    return us


_GCP_MARGIN = 1e-4
"""The relative margin by which every comparison that :func:`_spline_two_points` replays must be decided
(far more than the difference between the numpy image's values and OCCT's)."""


def _xy_spline(img: Any) -> Any:
    """The ``(x, y)`` of a polynomial :class:`features.splines.SplineImage` as one scipy ``BSpline``
    (its homogeneous ``w`` is 1): C-contiguous ``(n, 2)`` values, read as complex ``x + iy``."""
    from scipy.interpolate import BSpline

    sp = img.spline
    return BSpline(sp.t, np.ascontiguousarray(sp.c[:, :2]), sp.k, extrapolate=sp.extrapolate)


_SPLINE_BATCH = 12
"""Fewest open pieces of one B-spline edge in a :meth:`CellAssembler.cells_many` call for which
:func:`_spline_two_points` is asked (it costs ~65 us for 5 pieces, ~360 us for 500; OCCT's discretisation
~7 us a piece)."""


def _spline_two_points(xy: Any, tol: float, u0: NDArray[np.float64], u1: NDArray[np.float64],
                       d: NDArray[np.float64], eabs: float) -> NDArray[np.bool_]:
    """``(n,)`` True where ``GCPnts_UniformDeflection(c, d, u0, u1)`` on a polynomial B-spline edge
    (``img`` its :class:`features.splines.SplineImage`, ``tol`` the adaptor's ``Resolution(1e-7)``, no C2
    break in any ``[u0, u1]``: OCCT's ``CPnts_UniformDeflection`` on the range) surely returns the two
    ends alone (then ``_curve_param_list`` gives the ``linspace`` of 3): OCCT's steps are replayed on
    the image, arrays over the pieces, and a piece is sure only when every comparison on its way is
    decided by more than :data:`_GCP_MARGIN` of its threshold (``eabs`` more on the distances between
    points: a bound of the image's error). The two ways to two points taken (turbine blade (4, 0.5):
    986 of the 1229 pieces of a mesh asked; the others go to OCCT):

    - "C": the step from the curvature at ``u0`` (``sqrt(8 d |D1| / |D1 x D2|)``) reaches ``u1`` (clamped to
      the span) and the control (the deviation of the middle point from the chord at most ``d / 5``, or a
      chord shorter than ``d``) keeps it;
    - "CRCZ": the first step reduced by the control, the second (from the curvature there) reaching ``u1``,
      kept by its control, and the end correction removing the middle point (the whole chord shorter
      than ``d``, or that point within ``d`` of it)."""
    m = _GCP_MARGIN
    n = len(u0)
    sure = np.zeros(n, dtype=bool)
    if n == 0:
        return sure
    s = u1 - u0

    def pts(*us: NDArray[np.float64]) -> list[NDArray[np.complex128]]:
        """The points at each parameter array of ``us`` (one evaluation)."""
        z = xy(np.concatenate(us)).view(np.complex128).ravel()
        k = len(us[0])
        return [z[i * k:(i + 1) * k] for i in range(len(us))]

    def step(a: NDArray[np.float64], d: NDArray[np.float64]
             ) -> tuple[NDArray[np.complex128], NDArray[np.float64], NDArray[np.bool_]]:
        """The point at ``a``, the curvature step there and whether it is decided (OCCT's third case: a
        tangent and a curvature clear of the tolerance and of collinearity)."""
        p = xy(a).view(np.complex128).ravel()
        d1 = xy(a, 1).view(np.complex128).ravel()
        d2 = xy(a, 2).view(np.complex128).ravel()
        n1, nd2 = np.abs(d1), np.abs(d2)
        n2 = np.abs((d1.conjugate() * d2).imag)
        ok = (n1 > tol * (1 + m)) & (nd2 > tol * (1 + m)) & (n2 > n1 * d * (1 + m))
        ok &= n2 > 1e-3 * n1 * nd2  # (D1 and D2 far from parallel: n2 is accurate)
        du = np.sqrt(8.0 * d * n1 / np.maximum(n2, 1e-300))
        return p, du, ok

    def control(p0: NDArray[np.complex128], p: NDArray[np.complex128], p1: NDArray[np.complex128],
                d: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_]]:
        """The deviation of ``p1`` from the chord ``p0 p``, whether the control surely keeps the step
        and whether it surely reduces it."""
        v1 = p - p0
        L = np.abs(v1)
        dev = np.abs((v1.conjugate() * (p1 - p0)).imag) / np.maximum(L, 1e-300)
        keep = (L < d * (1 - m) - eabs) | (dev < 0.2 * d * (1 - m) - 4 * eabs)
        cut = (L > d * (1 + m) + eabs) & (dev > 0.2 * d * (1 + m) + 4 * eabs)
        return dev, keep, cut

    # the first step (from u0, OCCT's first du = s / 2 is not used by its third case)
    ok = tol > 1e6 * np.spacing(np.maximum(np.abs(u0), np.abs(u1)))  # (OCCT's Epsilon(u) far below tol)
    p0, duc, ok1 = step(u0, d)
    ok &= ok1
    clamp = duc > s * (1 + m)  # -> du = s exactly, as OCCT's Min(..., myDwmax)
    free = (duc < s * (1 - m)) & (duc > tol * (1 + m))
    ok &= clamp | free
    du = np.where(clamp, s, duc)
    dev, keep, cut = control(p0, *pts(u0 + du, u0 + du / 2.0), d)
    ok &= keep | cut
    # "C": clamped and kept: u0 + s, OCCT's own float, ends the walk (two points)
    one = ok & clamp & keep & (u1 - (u0 + s) < tol)
    sure |= one
    # "CRCZ": reduced (OCCT: du * Sqrt(d / Max(dev, 1.1 d)), bounded by the tolerance and the span)
    go = ok & cut & ~one
    if not go.any():
        return sure
    du = np.minimum(np.maximum(du * np.sqrt(d / np.maximum(dev, 1.1 * d)), tol), s)
    first = u0 + du
    rem = u1 - first
    go &= (du > tol * (1 + m)) & (rem > tol + m * s)  # (the walk goes on, surely)
    idx = np.flatnonzero(go)
    if idx.size == 0:
        return sure
    f1, r1, uu0, uu1, dd, ss = first[idx], rem[idx], u0[idx], u1[idx], d[idx], s[idx]
    q0, du2, ok2 = step(f1, dd)
    ok2 &= np.minimum(du2, ss) > r1 * (1 + m)  # the second step reaches u1: du = the rest (OCCT's own)
    f2 = f1 + r1
    fz = (uu1 * (f1 - uu0) + uu0 * r1) / (f2 - uu0)  # (f2 - uu0 > du > 0)
    pq, pq1, pe, pz = pts(f2, f1 + r1 / 2.0, uu1, fz)
    _dev2, keep2, _cut2 = control(q0, pq, pq1, dd)
    ok2 &= keep2
    # the end correction (nb == 1): the whole chord shorter than d, or the middle point removed
    pa = p0[idx]
    vv = pa - pe
    n1 = np.abs(vv)
    short = n1 < dd * (1 - m) - eabs
    longer = n1 > dd * (1 + m) + eabs
    dev3 = np.abs((vv.conjugate() * (pa - pz)).imag) / np.maximum(n1, 1e-300)
    removed = longer & (dev3 < dd * (1 - m) - 4 * eabs) & (uu0 >= uu1 - (uu1 - uu0))
    sure[idx[ok2 & (short | removed)]] = True
    return sure


class _Edge:
    """One model edge (FORWARD) prepared for crossings: its kind, parameter range, end points, bounds, a
    vectorised evaluator and the parameters where x' = 0 and y' = 0 (monotone pieces)."""

    __slots__ = ("k", "kind", "u0", "u1", "a0", "a1", "bounds", "closed", "evaluate", "breaks", "ok", "circle",
                 "green_c")

    def __init__(self, k: int, edge: Any, adaptor: Any, ends: Any, images: dict[int, Any], grow: float) -> None:
        self.k = k
        self.kind = adaptor.GetType().value
        self.u0, self.u1 = adaptor.FirstParameter(), adaptor.LastParameter()
        self.a0 = (float(ends[0][0]), float(ends[0][1]))
        self.a1 = (float(ends[1][0]), float(ends[1][1]))
        b = shape_bounds(edge)
        self.bounds = (b[0] - grow, b[1] - grow, b[2] + grow, b[3] + grow)
        self.closed = bool(BRep_Tool.IsClosed_s(edge))
        self.ok = True
        self.circle: tuple[float, ...] | None = None
        self.breaks: tuple[NDArray[np.float64], NDArray[np.float64]] = (np.zeros(0), np.zeros(0))
        self.evaluate: Callable[[NDArray[np.float64]], NDArray[np.float64]]
        if self.kind == _LINE:
            ax, ay = self.a0
            dx, dy = self.a1[0] - ax, self.a1[1] - ay
            du = self.u1 - self.u0
            u0 = self.u0
            self.evaluate = lambda u: np.column_stack([ax + (u - u0) / du * dx, ay + (u - u0) / du * dy])
        elif self.kind == _CIRCLE:
            circ = adaptor.Circle()
            ctr, r = circ.Location(), circ.Radius()
            X, Y = circ.XAxis().Direction(), circ.YAxis().Direction()
            cx, cy = ctr.X(), ctr.Y()
            xx, xy, yx, yy = r * X.X(), r * X.Y(), r * Y.X(), r * Y.Y()
            self.circle = (cx, cy, xx, xy, yx, yy)
            # (for the arcs' Green integrals: features.geometry.edge_green's constants, r * r * (X x Y)
            # grouped as it groups them)
            self.green_c = (cx, cy, r, X.X(), X.Y(), Y.X(), Y.Y(), r * r * (X.X() * Y.Y() - X.Y() * Y.X()))
            self.evaluate = lambda u: np.column_stack([cx + np.cos(u) * xx + np.sin(u) * yx,
                                                       cy + np.cos(u) * xy + np.sin(u) * yy])
            # x' = -sin u xx + cos u yx = 0 at u = atan2(yx, xx) (+ pi); likewise y
            self.breaks = tuple(self._wrap(np.array([math.atan2(a, b), math.atan2(a, b) + math.pi]))
                                for a, b in ((yx, xx), (yy, xy)))  # type: ignore[assignment]
        elif self.kind in _SPLINES:
            self.kind = _BSPLINE
            img = curve_image(edge, images)
            if img is None or img.rational:
                self.ok = False
                return
            from scipy.interpolate import PPoly

            self.evaluate = img.points
            breaks = []
            for axis in (0, 1):
                sp = img.spline
                pp = PPoly.from_spline((sp.t, sp.c[:, axis], sp.k), extrapolate=False)
                # (with the sign changes of x' across a knot where the curve is only C0: a corner)
                roots = pp.derivative().roots(discontinuity=True, extrapolate=False)
                roots = roots[np.isfinite(roots)]
                if img.period:
                    roots = self.u0 + np.mod(roots - self.u0, img.period)
                breaks.append(np.unique(roots[(roots > self.u0) & (roots < self.u1)]))
            self.breaks = (breaks[0], breaks[1])
        else:
            self.ok = False

    def _wrap(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        u = self.u0 + np.mod(u - self.u0, _TWO_PI)
        return np.unique(u[(u > self.u0) & (u < self.u1)])


class CellAssembler:
    """Cells of cut boxes from a model's edges (see the module docstring).

    ``edges``, ``adaptors``, ``ends``, ``edge_regions``: the model's (curve id order); ``images``: its
    B-spline image cache; ``merge``: the snapping tolerance (``tolerances.merge``); ``curve_params``:
    ``features.model._curve_param_list`` (a list of parameters); ``inside(r, x, y)``: whether a point is
    IN region ``r`` (True), OUT (False), or ON its boundary (None); ``inside_many([(r, x, y), ...])``: the same for many points at
    once (optional: :meth:`cells_many` then asks it once per call for the centres of the boxes that a
    candidate region has no piece in, instead of ``inside`` once per such box and region)."""

    _one_piece = True
    """Whether :meth:`_region_cells` walks a region's one boundary-to-boundary piece by its short path (the
    same steps as the general walk; False: the general walk, for the tests)."""

    def __init__(self, edges: Any, adaptors: Any, ends: Any, edge_regions: Any, images: dict[int, Any],
                 merge: float, size: float, curve_params: Callable[..., NDArray[np.float64]],
                 inside: Callable[[int, float, float], bool | None],
                 inside_many: Callable[[list[tuple[int, float, float]]], list[bool | None]] | None = None) -> None:
        self._E = [_Edge(k, e, a, en, images, 1e-9 * size + merge) for k, (e, a, en) in
                   enumerate(zip(edges, adaptors, ends))]
        self._edges = edges
        self._adaptors = adaptors
        self._regions = edge_regions
        self._images = images
        self._merge = merge
        self._size = size
        self._curve_params = curve_params
        self._inside = inside
        self._inside_many = inside_many
        # within cells_many (with inside_many): the centre queries of the regions without a piece in the
        # box being assembled, ``(r, x, y)``, settled for all boxes of the call at once
        self._pending: list[tuple[int, float, float]] | None = None
        self._eb = np.array([e.bounds for e in self._E], dtype=float).reshape(-1, 4)
        # the model's vertices (the edges' ends), exact: ring points within the merge tolerance of one are
        # put on it (see :meth:`_cell`)
        ends_xy = np.array([p for e in self._E for p in (e.a0, e.a1)], dtype=float).reshape(-1, 2)
        self._verts = np.unique(ends_xy, axis=0) if len(ends_xy) else ends_xy
        self._roots: dict[tuple[int, int, float, float], tuple[list[Any], list[Any], list[Any]]] = {}
        # per (edge, axis, tolerance): the lines :meth:`prefetch` has seen (their keys are in _roots once it
        # returns)
        self._fetched: dict[tuple[int, int, float], set[float]] = {}
        # per key of _roots: its roots sorted by their other coordinate (and those coordinates), its
        # tangencies and dropped roots (for _split_params: the roots on a box side by two bisections)
        self._by_other: dict[tuple[int, int, float, float], tuple[list[float], list[Any], list[Any], list[Any]]] = {}
        self._vtree: Any = None  # a k-d tree of _verts (built when first needed)
        # per key of _by_other: its roots' other coordinates and tangents (:meth:`_arc_roots`)
        self._edge_arr: tuple[NDArray[Any], ...] | None = None
        self._arc_memo: dict[tuple[int, int, float, float], tuple[list[float], list[float], list[float], list[float], bool]] = {}
        self._raw: list[tuple[list[tuple[float, float]], tuple[float, ...], bool]] = []
        self._piece_pts: dict[tuple[int, float, float, float], list[tuple[float, float]]] = {}
        # within cells_many: the curved pieces whose interior points are still to be computed (key ->
        # (edge, lo, hi, deflection, closed, the memo's list to fill)) and where they go in the rings'
        # points (ring, position, that list, reversed), settled together by _resolve_pieces
        self._todo: dict[tuple[int, float, float, float], tuple[int, float, float, float, bool, list[Any]]] = {}
        self._splices: list[tuple[int, int, list[Any], bool]] = []
        # per edge: what _resolve_pieces needs to replay OCCT's discretisation (read once)
        self._gcp: dict[int, Any] = {}
        self.tangencies = 0
        """Tangency points of curves with box sides met so far (handled: a split point)."""

    # ----------------------------------------------------------------------------------------------
    # crossings of an edge with a line x = c (axis 0) or y = c (axis 1)

    def _crossings(self, E: _Edge, axis: int, c: float, tol: float) -> tuple[list[Any], list[Any], list[Any]]:
        """``(roots, tangencies, dropped)``: the parameters strictly inside the edge's range where its
        ``axis`` coordinate equals ``c``, each with the other coordinate there (``(t, other)``, by OCCT's
        evaluation); the points where that coordinate has an extremum within ``tol`` of ``c`` (a tangency
        with the line: ``(t, other)``); and the roots dropped because they lie on a monotone piece next
        to a tangency (the curve stays within ``tol`` of the line between them and the tangency point: the
        tangency point replaces them). Cached per (edge, axis, c)."""
        key = (E.k, axis, c, tol)
        hit = self._roots.get(key)
        if hit is not None:
            return hit
        if E.kind == _BSPLINE:
            self._spline_batch(E, axis, [c], tol)
            return self._roots[key]
        roots: list[float] = []
        tang: list[float] = []
        if E.kind == _LINE:
            a, b = E.a0[axis], E.a1[axis]
            d = b - a
            out = []
            if abs(d) > 1e-15 * self._size:
                s = (c - a) / d
                if 0.0 < s < 1.0:
                    out.append((E.u0 + s * (E.u1 - E.u0), E.a0[1 - axis] + s * (E.a1[1 - axis] - E.a0[1 - axis])))
            res: tuple[list[Any], list[Any], list[Any]] = (out, [], [])
            self._roots[key] = res
            return res
        spans: list[tuple[float, float]] = []  # the parameter ranges next to each tangency
        if E.kind == _CIRCLE:
            cx, cy, xx, xy, yx, yy = E.circle  # type: ignore[misc]
            ctr, p, q = (cx, xx, yx) if axis == 0 else (cy, xy, yy)
            rho = math.hypot(p, q)
            phi = math.atan2(q, p)
            v = (c - ctr) / rho
            if abs(abs(c - ctr) - rho) <= tol:  # the line within tol of the circle's extreme: a tangency
                u = E.u0 + (((phi if v > 0 else phi + math.pi) - E.u0) % _TWO_PI)
                if u > E.u1 + 1e-12 and u - _TWO_PI >= E.u0 - 1e-12:
                    u -= _TWO_PI
                if E.u0 - 1e-12 <= u <= E.u1 + 1e-12:
                    tang.append(min(max(u, E.u0), E.u1))
                spans.append((-math.inf, math.inf))  # every root of a circle's near-tangent line is near it
            if abs(v) < 1.0:
                w = math.acos(v)
                us = E.u0 + np.mod(np.array([phi - w, phi + w]) - E.u0, _TWO_PI)
                eps = 1e-13 * _TWO_PI
                roots = sorted(float(u) for u in us if E.u0 + eps < u < E.u1 - eps)
        else:  # polynomial B-spline: bisection on the monotone pieces
            br = E.breaks[axis]
            nodes = np.r_[E.u0, br, E.u1]
            vals = E.evaluate(nodes)[:, axis] - c
            for i in range(1, len(nodes) - 1):
                if abs(vals[i]) <= tol:
                    tang.append(float(nodes[i]))
                    spans.append((float(nodes[i - 1]), float(nodes[i + 1])))
            lo, hi = nodes[:-1], nodes[1:]
            flo, fhi = vals[:-1], vals[1:]
            m = (flo * fhi) < 0
            lo, hi, flo = lo[m], hi[m], flo[m]
            if lo.size:
                roots = sorted(_bisect(E, axis, lo, hi, flo, c).tolist())
        a = self._adaptors[E.k]

        def other(u: float) -> float:
            p = a.Value(u)
            return p.Y() if axis == 0 else p.X()

        kept, dropped = [], []
        for u in roots:
            (dropped if any(lo < u < hi for lo, hi in spans) else kept).append((u, other(u)))
        res = (kept, [(u, other(u)) for u in tang], dropped)
        self._roots[key] = res
        return res

    def _spline_batch(self, E: _Edge, axis: int, cs: list[float], tol: float) -> None:
        """:meth:`_crossings` of B-spline edge ``E`` with the lines ``axis`` = each of ``cs``, all at once
        (one vectorised bisection over every bracketing monotone piece of every line)."""
        br = E.breaks[axis]
        nodes = np.r_[E.u0, br, E.u1]
        cv = np.asarray(cs, dtype=float)
        F = E.evaluate(nodes)[:, axis][None, :] - cv[:, None]  # (m, n + 1)
        ci, pi = np.nonzero(F[:, :-1] * F[:, 1:] < 0)
        lo, hi = nodes[pi], nodes[pi + 1]
        flo = F[ci, pi]
        cc = cv[ci]
        roots = _bisect(E, axis, lo, hi, flo, cc) if lo.size else 0.5 * (lo + hi)
        a = self._adaptors[E.k]

        def other(u: float) -> float:
            p = a.Value(u)
            return p.Y() if axis == 0 else p.X()

        ti, tj = np.nonzero(np.abs(F[:, 1:-1]) <= tol)  # tangencies at the interior breaks
        for i, c in enumerate(cs):
            spans = [(float(nodes[j]), float(nodes[j + 2])) for j in tj[ti == i].tolist()]
            tang = [(float(nodes[j + 1]), other(float(nodes[j + 1]))) for j in tj[ti == i].tolist()]
            kept, dropped = [], []
            for u in sorted(roots[ci == i].tolist()):
                (dropped if any(lo_ < u < hi_ for lo_, hi_ in spans) else kept).append((u, other(u)))
            self._roots[(E.k, axis, c, tol)] = (kept, tang, dropped)

    def prefetch(self, boxes: list[tuple[float, ...]]) -> None:
        """Compute the B-spline crossings every box of ``boxes`` will ask for, in one batch per edge and
        axis (:meth:`_spline_batch`)."""
        splines = [E for E in self._E if E.kind == _BSPLINE and E.ok]
        if not splines or not boxes:
            return
        bx = np.asarray(boxes, dtype=float).reshape(-1, 4)
        tol_all = np.maximum(1e-9 * np.maximum(bx[:, 2] - bx[:, 0], bx[:, 3] - bx[:, 1]), self._merge)
        roots = self._roots
        for E in splines:
            b = E.bounds
            for axis in (0, 1):
                # the distinct (line, tolerance) pairs of the boxes' sides on this axis that meet the edge's
                # bounds (neighbouring boxes share their lines: a few distinct pairs for many boxes); the
                # same keys, so the same batches, as asking box by box
                pos = (bx[:, 1 - axis] <= b[3 - axis]) & (bx[:, 3 - axis] >= b[1 - axis])
                v = np.concatenate([bx[pos, axis], bx[pos, axis + 2]])
                t_ = np.concatenate([tol_all[pos], tol_all[pos]])
                m = (v >= b[axis]) & (v <= b[axis + 2])
                if not m.any():
                    continue
                vm, tm = v[m], t_[m]
                # (the pairs prefetched before, all in _roots since, are skipped as one set difference:
                # turbine blade, ~2500 pairs a mesh, nearly all known)
                if tm.min() == tm.max():  # (one box size: the distinct lines)
                    t0 = float(tm[0])
                    per_t = {t0: set(np.unique(vm).tolist())}
                else:
                    per_t = {}
                    for c, t in set(zip(vm.tolist(), tm.tolist())):
                        per_t.setdefault(t, set()).add(c)
                want: dict[float, list[float]] = {}
                for t, cs in per_t.items():
                    cs -= self._fetched.get((E.k, axis, t), set())
                    for c in cs:
                        if (E.k, axis, c, t) not in roots:
                            want.setdefault(t, []).append(c)
                for t, cs in want.items():
                    self._spline_batch(E, axis, sorted(cs), t)
                for t, cs in per_t.items():  # (all in _roots now)
                    self._fetched.setdefault((E.k, axis, t), set()).update(cs)

    # ----------------------------------------------------------------------------------------------
    # the box perimeter's arcs between consecutive boundary crossings (for the quadtree's certificate)

    def perimeter_arcs(self, boxes: list[tuple[float, ...]], gap: float) -> list[list[tuple[int, list[tuple[float, float]]]]]:
        """Per box: ``[(region, points), ...]``, one per arc of the box perimeter between two consecutive
        crossings of the model's edges with it (counter-clockwise): the arc lies in ``region`` and meets
        no other boundary, so the crossing points at its ends and the box corners on it are vertices of
        the ring of that region's cell that runs along it (``points``: the start crossing, the corners,
        the end crossing; the crossings as :meth:`_crossings` computes them, which :meth:`_box_pieces_cells`
        makes the piece ends). Only for boxes where nothing is doubtful, else ``[]``: every crossing
        farther than ``gap`` (a length) from the box corners and from each other, crossing its side at
        more than ~6 degrees (|sin| > 0.1), each arc's region the same from its two ends; no tangency,
        dropped root, unsupported curve or straight edge along a side line, no model vertex within
        ``gap`` of the perimeter. Arcs in the void and boxes with fewer than two crossings give
        nothing."""
        from OCP.gp import gp_Pnt, gp_Vec

        out: list[list[tuple[int, list[tuple[float, float]]]]] = []
        V = self._verts
        pnt, vec = gp_Pnt(), gp_Vec()
        Bx = np.asarray(boxes, dtype=float).reshape(-1, 4)
        if len(V) and len(Bx):
            # a model vertex within gap of the perimeter (in the box grown by gap, not in the box shrunk by it)
            vx, vy = V[None, :, 0], V[None, :, 1]
            x0s, y0s, x1s, y1s = (Bx[:, k, None] for k in range(4))
            vbad = ((vx >= x0s - gap) & (vx <= x1s + gap) & (vy >= y0s - gap) & (vy <= y1s + gap)
                    & ~((vx > x0s + gap) & (vx < x1s - gap) & (vy > y0s + gap) & (vy < y1s - gap))).any(axis=1).tolist()
        else:
            vbad = [False] * len(Bx)
        by_other = self._by_other
        dirs = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))  # the sides counter-clockwise
        for bx, near, bad_v in zip(boxes, self._near_edges(boxes), vbad):
            out.append([])
            if bad_v:
                continue
            x0, y0, x1, y1 = bx
            W, H = x1 - x0, y1 - y0
            P = 2.0 * (W + H)
            side = max(W, H)
            tol = max(1e-9 * side, self._merge)
            ok = True
            cross: list[tuple[float, float, float, int, int]] = []  # (s, x, y, region after, region before)
            for k in near:
                E = self._E[k]
                if not E.ok:
                    ok = False
                    break
                left, right = self._regions[k]
                a = self._adaptors[k]
                for sd, (axis, c, lo_o, hi_o) in enumerate(((1, y0, x0, x1), (0, x1, y0, y1), (1, y1, x0, x1),
                                                            (0, x0, y0, y1))):
                    if E.bounds[axis] > c or E.bounds[axis + 2] < c:
                        continue
                    if E.kind == _LINE and abs(E.a0[axis] - c) <= tol and abs(E.a1[axis] - c) <= tol:
                        ok = False  # a straight edge along the side line
                        break
                    key = (k, axis, c, tol)
                    got = by_other.get(key)
                    if got is None:  # (as _split_params fills it)
                        roots, tang, dropped = self._crossings(E, axis, c, tol)
                        srt = sorted(roots, key=_other)
                        got = ([o for _u, o in srt], srt, tang, dropped)
                        by_other[key] = got
                    os_, srt, tang, dropped = got
                    if (tang and any(lo_o - gap <= o <= hi_o + gap for _u, o in tang)) or \
                            (dropped and any(lo_o - gap <= o <= hi_o + gap for _u, o in dropped)):
                        ok = False
                        break
                    i0, i1 = bisect_left(os_, lo_o - gap), bisect_right(os_, hi_o + gap)
                    if i0 == i1:
                        continue
                    if os_[i0] <= lo_o + gap or os_[i1 - 1] >= hi_o - gap:
                        ok = False  # near a corner
                        break
                    d = dirs[sd]
                    for u, o in srt[i0:i1]:
                        a.D1(u, pnt, vec)
                        tx, ty = vec.X(), vec.Y()
                        nt = math.hypot(tx, ty)
                        cr = (tx * d[1] - ty * d[0]) / nt if nt > 0 else 0.0  # cross(t, d) / |t|
                        if not abs(cr) > 0.1:
                            ok = False
                            break
                        x, y = (c, o) if axis == 0 else (o, c)
                        s = (x - x0, W + (y - y0), W + H + (x1 - x), 2.0 * W + H + (y1 - y))[sd]
                        # d to the left of the edge: the region after the crossing is its left region
                        cross.append((s, x, y, left if cr > 0 else right, right if cr > 0 else left))
                    if not ok:
                        break
                if not ok:
                    break
            if not ok or len(cross) < 2:
                continue
            cross.sort()
            ss = [c[0] for c in cross]
            if any(b - a <= gap for a, b in zip(ss, ss[1:])) or ss[0] + P - ss[-1] <= gap:
                continue
            corners = ((W, (x1, y0)), (W + H, (x1, y1)), (2.0 * W + H, (x0, y1)), (P, (x0, y0)))
            arcs = []
            for i, (s0, ax, ay, reg, _before) in enumerate(cross):
                s1, bx_, by_, _after, before = cross[(i + 1) % len(cross)]
                if before != reg:
                    arcs = []
                    break
                if reg < 0:
                    continue
                e = s1 if i + 1 < len(cross) else s1 + P
                pts = [(ax, ay)]
                pts += [q for sc, q in corners + tuple((sc + P, q) for sc, q in corners) if s0 < sc < e]
                pts.append((bx_, by_))
                arcs.append((reg, pts))
            out[-1] = arcs
        return out

    def _arc_roots(self, key: tuple[int, int, float, float]) -> tuple[list[float], list[float], list[float], list[float], bool]:
        """For :meth:`perimeter_arc_arrays`: the roots of ``key`` (as :meth:`_split_params` keeps them in
        ``_by_other``: sorted by their other coordinate) as lists of that coordinate and of the edge's
        tangent ``(tx, ty)`` and its length there (``D1``, ``math.hypot``: what :meth:`perimeter_arcs`
        computes per crossing), and whether the line has tangencies or dropped roots; once per key."""
        hit = self._arc_memo.get(key)
        if hit is not None:
            return hit
        got = self._by_other.get(key)
        if got is None:  # (as _split_params fills it)
            roots, tang, dropped = self._crossings(self._E[key[0]], key[1], key[2], key[3])
            srt = sorted(roots, key=_other)
            got = ([o for _u, o in srt], srt, tang, dropped)
            self._by_other[key] = got
        from OCP.gp import gp_Pnt, gp_Vec

        pnt, vec = gp_Pnt(), gp_Vec()
        a = self._adaptors[key[0]]
        tx, ty, nt = [], [], []
        for u, _o in got[1]:
            a.D1(u, pnt, vec)
            x, y = vec.X(), vec.Y()
            tx.append(x)
            ty.append(y)
            nt.append(math.hypot(x, y))
        res = (got[0], tx, ty, nt, bool(got[2] or got[3]))
        self._arc_memo[key] = res
        return res

    def _edge_arrays(self) -> tuple[NDArray[Any], ...]:
        """Per edge (curve id order): supported, straight, start and end points ``(n, 2)``, left and right
        regions (built once)."""
        if self._edge_arr is None:
            E = self._E
            self._edge_arr = (np.array([e.ok for e in E], dtype=bool), np.array([e.kind == _LINE for e in E], dtype=bool),
                              np.array([e.a0 for e in E], dtype=float).reshape(-1, 2),
                              np.array([e.a1 for e in E], dtype=float).reshape(-1, 2),
                              np.array([int(r[0]) for r in self._regions], dtype=np.int64),
                              np.array([int(r[1]) for r in self._regions], dtype=np.int64))
        return self._edge_arr

    def perimeter_arc_arrays(self, boxes: list[tuple[float, ...]], gap: float) -> tuple[
            NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:
        """:meth:`perimeter_arcs` of every box as arrays, computed with numpy over all the boxes' crossings
        at once (the same arcs, the same points bit for bit, in the same order): ``box`` ``(a,)`` the
        index of each arc's box, ``region`` ``(a,)``, ``points`` ``(N, 2)`` and ``sizes`` ``(a,)`` (arc
        ``j``'s points follow arc ``j - 1``'s). Each (edge, side line) pair of the call is looked up once
        (the boxes of a level share their lines), and each root's tangent once per model."""
        Bx = np.asarray(boxes, dtype=float).reshape(-1, 4)
        m = len(Bx)
        empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0, np.int64))
        nE = len(self._E)
        if m == 0 or nE == 0:
            return empty
        x0, y0, x1, y1 = Bx[:, 0], Bx[:, 1], Bx[:, 2], Bx[:, 3]
        W, H = x1 - x0, y1 - y0
        P = 2.0 * (W + H)
        tol = np.maximum(1e-9 * np.maximum(W, H), self._merge)
        fail = np.zeros(m, dtype=bool)
        V = self._verts
        if len(V):
            vx, vy = V[None, :, 0], V[None, :, 1]
            x0s, y0s, x1s, y1s = (Bx[:, k, None] for k in range(4))
            fail |= ((vx >= x0s - gap) & (vx <= x1s + gap) & (vy >= y0s - gap) & (vy <= y1s + gap)
                     & ~((vx > x0s + gap) & (vx < x1s - gap) & (vy > y0s + gap) & (vy < y1s - gap))).any(axis=1)
        eb = self._eb  # (the edges near each box: _near_edges)
        tc = tol[:, None]
        hit = ((eb[None, :, 0] <= Bx[:, 2:3] + tc) & (eb[None, :, 2] >= Bx[:, 0:1] - tc)
               & (eb[None, :, 1] <= Bx[:, 3:4] + tc) & (eb[None, :, 3] >= Bx[:, 1:2] - tc))
        hit &= ~fail[:, None]
        ok_e, is_line, A0, A1, left_e, right_e = self._edge_arrays()
        fail |= (hit & ~ok_e[None, :]).any(axis=1)
        hit &= ok_e[None, :] & ~fail[:, None]
        hb, hk = np.nonzero(hit)
        # the sides counter-clockwise: (axis of the line, its coordinate, the extent along it)
        axis_s = np.array([1, 0, 1, 0], dtype=np.int64)
        c_s = np.stack([y0, x1, y1, x0], axis=1)  # (m, 4)
        lo_s = np.stack([x0, y0, x0, y0], axis=1)
        hi_s = np.stack([x1, y1, x1, y1], axis=1)
        tb = np.repeat(hb, 4)
        tk = np.repeat(hk, 4)
        tsd = np.tile(np.arange(4), len(hb))
        tax = axis_s[tsd]
        tcv = c_s[tb, tsd]
        lo_b = np.where(tax == 0, eb[tk, 0], eb[tk, 1])
        hi_b = np.where(tax == 0, eb[tk, 2], eb[tk, 3])
        sel = ~((lo_b > tcv) | (hi_b < tcv))
        tb, tk, tsd, tax, tcv = tb[sel], tk[sel], tsd[sel], tax[sel], tcv[sel]
        ttol = tol[tb]
        # a straight edge along the side line
        along = is_line[tk] & (np.abs(A0[tk, tax] - tcv) <= ttol) & (np.abs(A1[tk, tax] - tcv) <= ttol)
        fail[tb[along]] = True
        keep = ~fail[tb]
        tb, tk, tsd, tax, tcv, ttol = tb[keep], tk[keep], tsd[keep], tax[keep], tcv[keep], ttol[keep]
        if len(tb) == 0:
            return empty
        # one lookup per distinct (edge, axis, line, tolerance): the keys of _by_other
        cu, ic = np.unique(tcv, return_inverse=True)
        tu, it = np.unique(ttol, return_inverse=True)
        code = ((tk * 2 + tax) * len(cu) + ic.reshape(-1)) * len(tu) + it.reshape(-1)
        uc, tj = np.unique(code, return_inverse=True)
        tj = tj.reshape(-1)
        u_it = uc % len(tu)
        u_ic = (uc // len(tu)) % len(cu)
        u_ka = uc // (len(tu) * len(cu))
        keys = list(zip((u_ka // 2).tolist(), (u_ka % 2).tolist(), cu[u_ic].tolist(), tu[u_it].tolist()))
        data = [self._arc_roots(q) for q in keys]
        lens = np.array([len(d[0]) for d in data], dtype=np.int64)
        L = max(1, int(lens.max()))
        nK = len(data)
        O = np.full((nK, L), np.inf)
        TX, TY, NT = np.zeros((nK, L)), np.zeros((nK, L)), np.zeros((nK, L))
        flat = np.flatnonzero(np.arange(L)[None, :] < lens[:, None])
        if len(flat):
            O.reshape(-1)[flat] = list(chain.from_iterable(d[0] for d in data))
            TX.reshape(-1)[flat] = list(chain.from_iterable(d[1] for d in data))
            TY.reshape(-1)[flat] = list(chain.from_iterable(d[2] for d in data))
            NT.reshape(-1)[flat] = list(chain.from_iterable(d[3] for d in data))
        tlo, thi = lo_s[tb, tsd], hi_s[tb, tsd]
        glo, ghi = tlo - gap, thi + gap
        # tangencies / dropped roots within the side's extent (grown by gap): rare, asked one by one
        doubt = np.array([d[4] for d in data], dtype=bool)[tj]
        for t in np.flatnonzero(doubt).tolist():
            got = self._by_other[keys[int(tj[t])]]
            g0, g1 = float(glo[t]), float(ghi[t])
            if any(g0 <= o <= g1 for _u, o in got[2]) or any(g0 <= o <= g1 for _u, o in got[3]):
                fail[tb[t]] = True
        Ot = O[tj]  # (t, L): bisect_left / bisect_right on the sorted roots (inf: padding)
        i0 = (Ot < glo[:, None]).sum(axis=1)
        i1 = (Ot <= ghi[:, None]).sum(axis=1)
        has = i1 > i0
        rows = np.arange(len(tj))
        near_corner = has & ((Ot[rows, np.minimum(i0, L - 1)] <= tlo + gap)
                             | (Ot[rows, np.maximum(i1 - 1, 0)] >= thi - gap))
        fail[tb[near_corner]] = True
        # the crossings: (triple, root) pairs
        cnt = np.where(has, i1 - i0, 0)
        ct = np.repeat(rows, cnt)
        ci = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt) + np.repeat(i0, cnt)
        cj = tj[ct]
        o = O[cj, ci]
        sd = tsd[ct]
        # cross(t, d) / |t| with d the side's direction: (1, 0), (0, 1), (-1, 0), (0, -1)
        d0 = np.array([1.0, 0.0, -1.0, 0.0])[sd]
        d1 = np.array([0.0, 1.0, 0.0, -1.0])[sd]
        nt = NT[cj, ci]
        cr = np.where(nt > 0, (TX[cj, ci] * d1 - TY[cj, ci] * d0) / np.where(nt > 0, nt, 1.0), 0.0)
        cb = tb[ct]
        fail[cb[~(np.abs(cr) > 0.1)]] = True
        c = tcv[ct]
        vert = tax[ct] == 0
        x = np.where(vert, c, o)
        y = np.where(vert, o, c)
        bx0, by0, bx1, by1, bW, bH = x0[cb], y0[cb], x1[cb], y1[cb], W[cb], H[cb]
        s = np.select([sd == 0, sd == 1, sd == 2], [x - bx0, bW + (y - by0), bW + bH + (bx1 - x)],
                      2.0 * bW + bH + (by1 - y))
        left, right = left_e[tk[ct]], right_e[tk[ct]]
        after = np.where(cr > 0, left, right)
        before = np.where(cr > 0, right, left)
        live = ~fail[cb]
        cb, s, x, y, after, before = cb[live], s[live], x[live], y[live], after[live], before[live]
        # per box: its crossings sorted by s (two at one s: closer than gap, the box fails below)
        order = np.lexsort((s, cb))
        cb, s, x, y, after, before = cb[order], s[order], x[order], y[order], after[order], before[order]
        nb = np.bincount(cb, minlength=m)
        fail |= nb < 2
        first = np.cumsum(nb) - nb  # (per box)
        n = len(cb)
        if n == 0:
            return empty
        pos = np.arange(n) - first[cb]
        last = pos == nb[cb] - 1
        nxt = np.where(last, first[cb], np.arange(n) + 1)
        Pb = P[cb]
        gaps = np.where(last, s[nxt] + Pb - s, s[nxt] - s)  # (the wrap: ss[0] + P - ss[-1])
        fail[cb[gaps <= gap]] = True
        fail[cb[before[nxt] != after]] = True
        keep = ~fail[cb] & (after >= 0)
        a = np.flatnonzero(keep)
        if len(a) == 0:
            return empty
        ab = cb[a]
        s0 = s[a]
        e = np.where(last[a], s[nxt[a]] + Pb[a], s[nxt[a]])
        aW, aH, aP = W[ab], H[ab], P[ab]
        c1, c2, c3 = aW, aW + aH, 2.0 * aW + aH
        sc = np.stack([c1, c2, c3, aP, c1 + aP, c2 + aP, c3 + aP, aP + aP], axis=1)
        inner = (s0[:, None] < sc) & (sc < e[:, None])
        ax0, ay0, ax1, ay1 = x0[ab], y0[ab], x1[ab], y1[ab]
        cx = np.stack([ax1, ax1, ax0, ax0], axis=1)
        cy = np.stack([ay0, ay1, ay1, ay0], axis=1)
        k = len(a)
        cand = np.empty((k, 10, 2))
        cand[:, 0, 0], cand[:, 0, 1] = x[a], y[a]
        cand[:, 1:9, 0] = np.tile(cx, 2)
        cand[:, 1:9, 1] = np.tile(cy, 2)
        cand[:, 9, 0], cand[:, 9, 1] = x[nxt[a]], y[nxt[a]]
        mask = np.ones((k, 10), dtype=bool)
        mask[:, 1:9] = inner
        pts = cand.reshape(-1, 2).compress(mask.reshape(-1), axis=0)
        return ab.astype(np.int64), after[a].astype(np.int64), pts, mask.sum(axis=1).astype(np.int64)

    # ----------------------------------------------------------------------------------------------

    def box_cells(self, bx: tuple[float, ...], cands: list[int], deflection: float | None,
                  ) -> dict[int, list[tuple[float, tuple[NDArray[np.float64], ...]]]]:
        """``{region: [(area, rings), ...]}`` for the candidate regions ``cands`` of box ``bx`` (rings
        discretised with ``deflection``; none when it is None: areas only); raises :class:`Degenerate`
        when the box cannot be certified."""
        got = self.cells_many([bx], [cands], [deflection])[0]
        if isinstance(got, str):
            raise Degenerate(got)
        return got

    def cells_many(self, boxes: list[tuple[float, ...]], cands: list[list[int]], deflections: list[float | None],
                   ) -> list[dict[int, list[tuple[float, tuple[NDArray[np.float64], ...]]]] | str]:
        """:meth:`box_cells` of every box (``deflections``: one per box, or None: areas only), a box that
        cannot be certified as the reason (a string). The curve evaluations and the B-spline pieces'
        Green integrals of all boxes are batched: one numpy call per edge."""
        prepared: list[Any] = []
        want: dict[int, list[list[float]]] = {}
        grown: dict[int, list[tuple[float, float, float, float]]] = {}
        for bx, c, near in zip(boxes, cands, self._near_edges(boxes)):
            try:
                ets = self._split_params(bx, c, near)
            except Degenerate as exc:
                prepared.append(str(exc.args[0]))
                continue
            prepared.append(ets)
            x0, y0, x1, y1 = bx
            tol = max(1e-9 * max(x1 - x0, y1 - y0), self._merge)
            g = (x0 - tol, x1 + tol, y0 - tol, y1 + tol)
            for k, _ts, um in ets:
                want.setdefault(k, []).append(um)
                grown.setdefault(k, []).append(g)
        # per edge: the curve points at the middles of all its intervals in all boxes, and whether each
        # lies in its box grown by the box's tolerance (one numpy call each)
        evald: dict[int, Iterator[tuple[list[list[float]], list[bool]]]] = {}
        for k, lst in want.items():
            allp = self._E[k].evaluate(np.array([u for um in lst for u in um], dtype=float))
            sizes = [len(u) for u in lst]
            G = np.repeat(np.array(grown[k], dtype=float).reshape(-1, 4), sizes, axis=0)
            ins = ((allp[:, 0] >= G[:, 0]) & (allp[:, 0] <= G[:, 1])
                   & (allp[:, 1] >= G[:, 2]) & (allp[:, 1] <= G[:, 3])).tolist()
            cuts = np.cumsum(sizes).tolist()
            pl = allp.tolist()  # (the same floats as indexing the array, without a view per box)
            evald[k] = iter([(pl[a:b], ins[a:b]) for a, b in zip([0] + cuts[:-1], cuts)])
        self._acc: list[float] = []  # per ring: its closed-form Green sum, then its total
        self._raw: list[tuple[list[tuple[float, float]], tuple[float, ...], bool]] = []  # per ring: see _cell
        self._piece_pts: dict[tuple[int, float, float, float], list[tuple[float, float]]] = {}
        self._todo, self._splices = {}, []
        self._terms: dict[int, list[tuple[float, float, float, float, float, int]]] = {}
        out: list[Any] = []
        pending: list[list[tuple[int, float, float]]] = []  # per box: its regions' centre queries (in order)
        batched = self._inside_many is not None
        for bx, c, ets, deflection in zip(boxes, cands, prepared, deflections):
            if isinstance(ets, str):
                out.append(ets)
                pending.append([])
                continue
            if batched:
                self._pending = []
            try:
                out.append(self._box_pieces_cells(bx, c, [(k, ts, *next(evald[k])) for k, ts, _um in ets], deflection))
            except Degenerate as exc:
                out.append(str(exc.args[0]))
            finally:
                pending.append(self._pending or [])
                self._pending = None
        if batched:
            self._settle_pending(boxes, deflections, out, pending)
        # the B-spline pieces' Green integrals, one batch per edge
        acc = self._acc
        for k, terms in self._terms.items():
            img = curve_image(self._edges[k], self._images)
            T = np.array(terms, dtype=float).reshape(-1, 6)
            v = img.green_many(T[:, 0], T[:, 1], T[:, 3], T[:, 4]) * T[:, 2]
            for ring, g in zip(T[:, 5].astype(np.int64).tolist(), v.tolist()):
                acc[ring] += g
        arrays = self._finish_rings()
        self._raw, self._piece_pts, self._todo, self._splices = [], {}, {}, []
        final: list[Any] = []
        for got in out:
            if isinstance(got, str):
                final.append(got)
                continue
            res: dict[int, list[tuple[float, tuple[NDArray[np.float64], ...]]]] = {}
            bad = False
            for r, cells in got.items():
                lst = []
                for ids, rings in cells:
                    if len(ids) == 1:  # (no holes: the expressions below for one ring, without generators)
                        a = acc[ids[0]]
                        if not a > 0:
                            bad = True
                        lst.append((0.5 * (0 + a), (arrays[rings[0]],) if rings else ()))
                        continue
                    if any((wi == 0) != (acc[i] > 0) for wi, i in enumerate(ids)):
                        bad = True
                    lst.append((0.5 * sum(acc[i] for i in ids), tuple(arrays[j] for j in rings)))
                res[r] = lst
            final.append("orientation" if bad else res)
        return final

    def _settle_pending(self, boxes: list[tuple[float, ...]], deflections: list[float | None], out: list[Any],
                        pending: list[list[tuple[int, float, float]]]) -> None:
        """Complete ``out`` (per box: its cells by region, or a reason) with the regions that have no piece
        in their box (``pending``, per box: ``(r, centre x, centre y)`` in the order its regions were
        assembled, up to a Degenerate raised for a later region): one ``inside_many`` call for all of them;
        a region whose box centre is IN it is the whole box (one cell), OUT nothing; a centre ON its
        boundary makes the box degenerate ("ON"), as when each was asked in turn (the regions before a
        raise were asked first)."""
        flat = [q for qs in pending for q in qs]
        if not flat:
            return
        st = iter(self._inside_many(flat))  # type: ignore[misc]
        for i, (bx, qs, deflection) in enumerate(zip(boxes, pending, deflections)):
            if not qs:
                continue
            got = [next(st) for _q in qs]
            if any(s is None for s in got):
                out[i] = "ON"
                continue
            if isinstance(out[i], str):
                continue
            tol = max(1e-9 * max(bx[2] - bx[0], bx[3] - bx[1]), self._merge)
            for (r, _x, _y), s in zip(qs, got):
                if s:
                    out[i][r] = [self._cell([[("box", None)]], bx, deflection, tol)]

    def _near_edges(self, boxes: list[tuple[float, ...]], chunk: int = 512) -> Iterator[list[int]]:
        """Per box of ``boxes``: the model edges (in order) whose grown bounds meet the box grown by its
        snapping tolerance (as :meth:`_split_params` uses them), ``chunk`` boxes per numpy call."""
        eb = self._eb
        for i in range(0, len(boxes), chunk):
            B = np.array(boxes[i:i + chunk], dtype=float).reshape(-1, 4)
            tol = np.maximum(1e-9 * np.maximum(B[:, 2] - B[:, 0], B[:, 3] - B[:, 1]), self._merge)[:, None]
            hit = ((eb[None, :, 0] <= B[:, 2:3] + tol) & (eb[None, :, 2] >= B[:, 0:1] - tol)
                   & (eb[None, :, 1] <= B[:, 3:4] + tol) & (eb[None, :, 3] >= B[:, 1:2] - tol))
            rows, cols = np.nonzero(hit)
            cuts = np.searchsorted(rows, np.arange(1, len(B)))
            yield from (c.tolist() for c in np.split(cols, cuts))

    def _split_params(self, bx: tuple[float, ...], cands: list[int], near: list[int]) -> list[Any]:
        """Per model edge ``near`` box ``bx`` (:meth:`_near_edges`) that bounds a candidate region:
        ``(k, ts, um)``, its split parameters ``ts`` (``(u, x, y, at a tangency)``, sorted: its ends and
        its crossings with the box sides) and the middles ``um`` (a list) of the intervals between them."""
        x0, y0, x1, y1 = bx
        side = max(x1 - x0, y1 - y0)
        tol = max(1e-9 * side, self._merge)
        cset = set(cands)
        out = []
        by_other = self._by_other
        for k in near:
            E = self._E[k]
            left, right = self._regions[k]
            if left not in cset and right not in cset:
                continue
            if not E.ok:
                raise Degenerate("curve type")
            # split parameters: (u, x, y, at a tangency)
            ts: list[tuple[float, float, float, bool]] = [(E.u0, E.a0[0], E.a0[1], False),
                                                          (E.u1, E.a1[0], E.a1[1], False)]
            for axis, c, lo_o, hi_o in ((0, x0, y0, y1), (0, x1, y0, y1), (1, y0, x0, x1), (1, y1, x0, x1)):
                if E.bounds[axis] > c or E.bounds[axis + 2] < c:
                    continue
                key = (k, axis, c, tol)
                got = by_other.get(key)
                if got is None:
                    roots, tang, dropped = self._crossings(E, axis, c, tol)
                    srt = sorted(roots, key=_other)
                    got = ([o for _u, o in srt], srt, tang, dropped)
                    by_other[key] = got
                os_, srt, tang, dropped = got
                # the roots with lo_o - tol <= o <= hi_o + tol (ts is sorted below: their order is free)
                for u, o in srt[bisect_left(os_, lo_o - tol):bisect_right(os_, hi_o + tol)]:
                    ts.append((u, c, o, False) if axis == 0 else (u, o, c, False))
                if not tang:
                    continue
                n_in = 0
                for u, o in tang:
                    if lo_o - tol <= o <= hi_o + tol:
                        ts.append((u, c, o, True) if axis == 0 else (u, o, c, True))
                        self.tangencies += 1
                        n_in += 1
                if n_in < len(tang) and any(lo_o - tol <= o <= hi_o + tol for _u, o in dropped):
                    raise Degenerate("tangency beyond a corner")
            ts.sort()
            out.append((k, ts, [0.5 * (a[0] + b[0]) for a, b in zip(ts, ts[1:])]))
        return out

    def _box_pieces_cells(self, bx: tuple[float, ...], cands: list[int], ets: list[Any],
                          deflection: float | None) -> dict[int, list[Any]]:
        """The cells of box ``bx`` from the split parameters and the curve points at the middles of each
        edge's intervals, with whether each lies in the box grown by its tolerance (``(k, ts, mids,
        ins)``): ``{region: [(ring ids, rings), ...]}`` (the ring ids index the Green sums
        completed by :meth:`cells_many`)."""
        x0, y0, x1, y1 = bx
        side = max(x1 - x0, y1 - y0)
        tol = max(1e-9 * side, self._merge)
        cset = set(cands)
        # pieces per region: [k, lo, hi, rev, start point, end point, s_start, s_end]
        per: dict[int, list[list[Any]]] = {r: [] for r in cands}
        W, H = x1 - x0, y1 - y0
        P = 2.0 * (W + H)

        def snap(x: float, y: float) -> tuple[float, float, float | None]:
            if abs(x - x0) <= tol:
                x = x0
            elif abs(x - x1) <= tol:
                x = x1
            if abs(y - y0) <= tol:
                y = y0
            elif abs(y - y1) <= tol:
                y = y1
            if y == y0:
                s: float | None = x - x0
            elif x == x1:
                s = W + (y - y0)
            elif y == y1:
                s = W + H + (x1 - x)
            elif x == x0:
                s = 2.0 * W + H + (y1 - y)
            else:
                s = None
            return x, y, s

        for k, ts, mids, ins in ets:
            E = self._E[k]
            left, right = self._regions[k]
            # tiny sub-intervals (a crossing at a vertex, through a corner) are dropped
            pieces: list[tuple[int, int]] = []
            for i, inside in enumerate(ins):
                if not inside:
                    continue
                a, b = ts[i], ts[i + 1]
                mx, my = mids[i]
                if max(abs(a[1] - mx), abs(a[2] - my), abs(b[1] - mx), abs(b[2] - my)) <= tol:
                    continue
                if pieces and pieces[-1][1] == i and not a[3]:
                    pieces[-1] = (pieces[-1][0], i + 1)
                else:
                    pieces.append((i, i + 1))
            for i, j in pieces:
                a, b = ts[i], ts[j]
                ax, ay, sa = snap(a[1], a[2])
                bxx, byy, sb = snap(b[1], b[2])
                on_side = None
                if E.kind == _LINE and sa is not None and sb is not None:
                    # a straight piece along a side: both ends and the middle on the same side line
                    for sd, (lo_s, hi_s) in enumerate(((0.0, W), (W, W + H), (W + H, 2 * W + H), (2 * W + H, P))):
                        if (lo_s - tol <= sa <= hi_s + tol or (sd == 3 and sa <= tol)) and \
                                (lo_s - tol <= sb <= hi_s + tol or (sd == 3 and sb <= tol)):
                            mx, my = 0.5 * (ax + bxx), 0.5 * (ay + byy)
                            d = (abs(my - y0), abs(mx - x1), abs(my - y1), abs(mx - x0))[sd]
                            if d <= tol:
                                on_side = sd
                                break
                for r, rev in ((left, False), (right, True)):
                    if r not in cset:
                        continue
                    if on_side is not None:
                        # keep it for the region on its left if that is the box: the piece runs
                        # counter-clockwise along the box side
                        dx, dy = (bxx - ax, byy - ay) if not rev else (ax - bxx, ay - byy)
                        ccw = (dx > 0, dy > 0, dx < 0, dy < 0)[on_side]
                        if not ccw:
                            continue
                    if rev:
                        per[r].append([k, a[0], b[0], True, (bxx, byy), (ax, ay), sb, sa])
                    else:
                        per[r].append([k, a[0], b[0], False, (ax, ay), (bxx, byy), sa, sb])
        out: dict[int, list[tuple[float, tuple[NDArray[np.float64], ...]]]] = {}
        for r in cands:
            out[r] = self._region_cells(bx, r, per[r], tol, deflection)
        return out

    def _region_cells(self, bx: tuple[float, ...], r: int, pieces: list[list[Any]], tol: float,
                      deflection: float | None) -> list[tuple[list[int], tuple[NDArray[np.float64], ...]]]:
        """The cells of region ``r`` in box ``bx`` from its oriented pieces there (see :meth:`_cell`)."""
        x0, y0, x1, y1 = bx
        W, H = x1 - x0, y1 - y0
        P = 2.0 * (W + H)
        n = len(pieces)
        if n == 0:
            cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
            if self._pending is not None:  # settled by cells_many with the other boxes' (_settle_pending)
                self._pending.append((r, cx, cy))
                return []
            st = self._inside(r, cx, cy)
            if st is None:
                raise Degenerate("ON")
            if not st:
                return []
            return [self._cell([[("box", None)]], bx, deflection, tol)]
        if n == 1 and self._one_piece and pieces[0][6] is not None and pieces[0][7] is not None:
            # one piece from the box boundary to the box boundary (most cut boxes): the walk below with
            # one chain, its steps in its order
            pc = pieces[0]
            se = pc[7]
            bd = (pc[6] - se) % P
            if bd > P - tol or bd <= tol:
                bd = P if self._side_inside(pc, pc, se, W, H) else 0.0
            one: list[Any] = [("edge", pc)]
            p = pc[5]
            # (the corners' distances along the perimeter from the exit, sorted: a list, not a generator)
            corners = [((0.0 - se) % P, (x0, y0)), ((W - se) % P, (x1, y0)), ((W + H - se) % P, (x1, y1)),
                       ((2 * W + H - se) % P, (x0, y1))]
            corners.sort()
            for dc, q in corners:
                if tol < dc < bd - tol:
                    one.append(("side", (p, q)))
                    p = q
            q = pc[4]
            if bd > 0.0 or p != q:
                one.append(("side", (p, q)))
            return [self._cell([one], bx, deflection, tol)]
        # chain interior ends to interior starts
        nxt = [-1] * n
        starts = [i for i in range(n) if pieces[i][6] is None]
        for i in range(n):
            if pieces[i][7] is not None:
                continue
            ex, ey = pieces[i][5]
            hit = [j for j in starts if abs(pieces[j][4][0] - ex) <= tol and abs(pieces[j][4][1] - ey) <= tol]
            if len(hit) != 1:
                raise Degenerate("chaining")
            nxt[i] = hit[0]
        if len(set(j for j in nxt if j >= 0)) != sum(1 for j in nxt if j >= 0) or len(starts) != sum(
                1 for j in nxt if j >= 0):
            raise Degenerate("chaining")
        used = [False] * n
        chains: list[list[int]] = []  # from an entry to an exit
        for i in range(n):
            if pieces[i][6] is None:
                continue
            ch = [i]
            used[i] = True
            while pieces[ch[-1]][7] is None:
                j = nxt[ch[-1]]
                if used[j]:
                    raise Degenerate("chaining")
                used[j] = True
                ch.append(j)
            chains.append(ch)
        loops: list[list[int]] = []
        for i in range(n):
            if used[i]:
                continue
            lp = [i]
            used[i] = True
            j = nxt[i]
            while j != i:
                if j < 0 or used[j]:
                    raise Degenerate("chaining")
                used[j] = True
                lp.append(j)
                j = nxt[j]
            loops.append(lp)
        rings: list[list[Any]] = []  # each a list of ("edge", piece) / ("side", (p, q))
        if chains:
            entry_s = [pieces[ch[0]][6] for ch in chains]
            taken = [False] * len(chains)
            for c0 in range(len(chains)):
                if taken[c0]:
                    continue
                ring: list[Any] = []
                c = c0
                while True:
                    taken[c] = True
                    ring.extend(("edge", pieces[i]) for i in chains[c])
                    last = pieces[chains[c][-1]]
                    se = last[7]
                    best, bd = -1, math.inf
                    for c2, s2 in enumerate(entry_s):
                        d = (s2 - se) % P
                        if d > P - tol or d <= tol:
                            # an entry where this chain exits: connect directly, unless the box side after
                            # the point belongs to the region (two lobes meet there: walk on)
                            d = P if self._side_inside(last, pieces[chains[c2][0]], se, W, H) else 0.0
                        if d < bd - tol:
                            best, bd = c2, d
                        elif abs(d - bd) <= tol:
                            raise Degenerate("walk")
                    # the box corners passed on the way (counter-clockwise)
                    p = last[5]
                    corners = sorted(((sc - se) % P, q) for sc, q in
                                     ((0.0, (x0, y0)), (W, (x1, y0)), (W + H, (x1, y1)), (2 * W + H, (x0, y1))))
                    for dc, q in corners:
                        if tol < dc < bd - tol:
                            ring.append(("side", (p, q)))
                            p = q
                    q = pieces[chains[best][0]][4]
                    if bd > 0.0 or p != q:
                        ring.append(("side", (p, q)))
                    if best == c0:
                        break
                    if taken[best]:
                        raise Degenerate("walk")
                    c = best
                rings.append(ring)
        holes: list[list[Any]] = []
        outers: list[list[Any]] = list(rings)
        n_walk = len(rings)
        for lp in loops:
            ring = [("edge", pieces[i]) for i in lp]
            if self._green(ring, *pieces[lp[0]][4]) > 0:
                if n_walk:
                    raise Degenerate("loop")
                outers.append(ring)
            else:
                holes.append(ring)
        if not outers:
            outers.append([("box", None)])  # holes only: the region surrounds them, the box is its
        cells = []
        groups: list[list[list[Any]]] = [[o] for o in outers]
        if holes:
            import shapely

            polys = [shapely.Polygon(self._points(o, bx, deflection or 1e-3 * (bx[2] - bx[0]))) for o in outers]
            for h in holes:
                px, py = h[0][1][4]
                inn = [i for i, pg in enumerate(polys) if shapely.contains_xy(pg, px, py)]
                if len(inn) != 1:
                    raise Degenerate("hole")
                groups[inn[0]].append(h)
        for g in groups:
            cells.append(self._cell(g, bx, deflection, tol))
        return cells

    def _near(self, piece: list[Any], at_start: bool) -> tuple[float, float]:
        """A point of ``piece`` (as the region orients it) just after its start / just before its end."""
        k, lo, hi, rev = piece[:4]
        E = self._E[k]
        if E.kind == _LINE:
            return piece[5] if at_start else piece[4]
        h = 1e-3 * (hi - lo)
        u = (hi - h if rev else lo + h) if at_start else (lo + h if rev else hi - h)
        p = E.evaluate(np.array([u]))[0]
        return float(p[0]), float(p[1])

    def _side_inside(self, a: list[Any], b: list[Any], s: float, W: float, H: float) -> bool:
        """Whether the box side leaving the point where piece ``a`` exits and piece ``b`` enters (perimeter
        coordinate ``s``) runs into the region there: its direction strictly inside the region's angle at
        the point, from ``b``'s way out counter-clockwise to ``a``'s way in."""
        vx, vy = a[5]
        P = 2.0 * (W + H)
        s = s % P
        if s >= P - 1e-12 * P:
            s = 0.0
        dx, dy = (1.0, 0.0) if s < W else (0.0, 1.0) if s < W + H else (-1.0, 0.0) if s < 2 * W + H else (0.0, -1.0)
        ax, ay = self._near(a, False)
        bx, by = self._near(b, True)
        t0 = math.atan2(by - vy, bx - vx)
        ra = (math.atan2(ay - vy, ax - vx) - t0) % _TWO_PI
        rs = (math.atan2(dy, dx) - t0) % _TWO_PI
        return 1e-12 < rs < ra - 1e-12

    def _green_parts(self, ring: list[Any], ox: float, oy: float) -> tuple[float, list[tuple[int, float, float, float]]]:
        """Twice the signed area of a ring of pieces about ``(ox, oy)``: the sum over its lines, box sides
        and circular arcs (closed forms), and its B-spline pieces as ``(edge, u0, u1, sign)`` terms."""
        total = 0.0
        terms = []
        for kind, item in ring:
            if kind == "side":
                (ax, ay), (bx, by) = item
                total += (ax - ox) * (by - oy) - (ay - oy) * (bx - ox)
                continue
            k, lo, hi, rev, pa, pb = item[:6]
            E = self._E[k]
            if E.kind == _LINE:
                (ax, ay), (bx, by) = pa, pb
                total += (ax - ox) * (by - oy) - (ay - oy) * (bx - ox)
                continue
            if E.kind == _BSPLINE:
                terms.append((k, lo, hi, -1.0 if rev else 1.0))
                continue
            (ax, ay), (bx, by) = (pb, pa) if rev else (pa, pb)
            if E.kind != _CIRCLE:  # pragma: no cover - other kinds are not ok (Degenerate before)
                raise Degenerate("area")
            # features.geometry.edge_green's closed form for an arc, its operations in its order (the same
            # bits) on the circle's constants read once per edge
            cX, cY, r, Xx, Xy, Yx, Yy, rrc = E.green_c  # type: ignore[misc]
            cx, cy = cX - ox, cY - oy
            v = (r * ((math.cos(hi) - math.cos(lo)) * (cx * Xy - cy * Xx)
                      + (math.sin(hi) - math.sin(lo)) * (cx * Yy - cy * Yx))
                 + rrc * (hi - lo))
            total += -v if rev else v
        return total, terms

    def _green(self, ring: list[Any], ox: float, oy: float) -> float:
        """Twice the signed area of a ring of pieces about ``(ox, oy)`` (B-spline pieces one by one)."""
        total, terms = self._green_parts(ring, ox, oy)
        for k, lo, hi, sign in terms:
            img = curve_image(self._edges[k], self._images)
            total += sign * img.green(lo, hi, ox, oy)
        return total

    def _points(self, ring: list[Any], bx: tuple[float, ...], deflection: float) -> list[tuple[float, float]]:
        """The ring's points (before merging): each piece's start and, for a curve, its interior points
        (a curved piece's points are computed once per :meth:`cells_many` call: the two regions of an
        edge share its pieces)."""
        pts: list[tuple[float, float]] = []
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
            if key in self._todo:  # (deferred by _ring_points: computed now, the same list filled)
                q0 = None
                del self._todo[key]
            if q0 is None:
                c = self._adaptors[k]
                closed = E.closed and lo == E.u0 and hi == E.u1
                # the interior points only: the ring takes the piece's start from its (snapped) end point
                # and its end from the next piece (most pieces at the finest level: one interior point
                # of three, two curve evaluations of three saved)
                # (gp_Pnt.Coord(): the same floats as (X(), Y()), one call instead of two)
                got = [g.Coord()[:2] for g in map(c.Value, self._curve_params(c, lo, hi, deflection, closed)[1:-1])]
                q0 = memo.setdefault(key, got)
                q0[:] = got
            pts.append(pa)
            pts.extend(reversed(q0) if rev else q0)
        return pts

    def _ring_points(self, ring: list[Any], bx: tuple[float, ...], deflection: float) -> list[tuple[float, float]]:
        """:meth:`_points` of a ring that :meth:`_cell` collects: the same points in the end, but the
        interior points of a curved piece met for the first time in this :meth:`cells_many` call are left
        to :meth:`_resolve_pieces` (all of the call's pieces at once; spliced into this list before
        :meth:`_finish_rings` reads it)."""
        pts: list[tuple[float, float]] = []
        memo = self._piece_pts
        todo = self._todo
        for kind, item in ring:
            if kind == "side":
                pts.append(item[0])
                continue
            if kind == "box":
                x0, y0, x1, y1 = bx
                pts.extend([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
                continue
            k, lo, hi, rev, pa, pb = item[:6]
            E = self._E[k]
            pts.append(pa)
            if E.kind == _LINE:
                continue
            key = (k, lo, hi, deflection)
            q0 = memo.get(key)
            if q0 is None:
                q0 = memo[key] = []
                todo[key] = (k, lo, hi, deflection, E.closed and lo == E.u0 and hi == E.u1, q0)
            if key in todo:
                self._splices.append((len(self._raw), len(pts), q0, rev))
            else:
                pts.extend(reversed(q0) if rev else q0)
        return pts

    def _edge_gcp(self, k: int) -> Any:
        """How :meth:`_resolve_pieces` discretises edge ``k``'s pieces: ``("circle", radius)``, ``("spline",
        image, resolution, error bound)`` (a polynomial B-spline / Bezier curve without C2 breaks), or
        None (OCCT, piece by piece)."""
        if k not in self._gcp:
            E, c = self._E[k], self._adaptors[k]
            got: Any = None
            if E.kind == _CIRCLE:
                got = ("circle", c.Circle().Radius())
            elif E.kind == _BSPLINE and E.ok and c.NbIntervals(GeomAbs_C2) == 1:
                img = curve_image(self._edges[k], self._images)
                if img is not None and not img.rational:
                    # (the image agrees with OCCT to 1e-12 of the curve's size: spline_image's check)
                    got = ("spline", _xy_spline(img), c.Resolution(1e-7), 1e-10 * self._size)
            self._gcp[k] = got
        return self._gcp[k]

    def _resolve_pieces(self) -> None:
        """The interior points of the pieces :meth:`_ring_points` deferred, spliced into their rings: the
        parameters of ``curve_params`` (``features.model._curve_param_list``: OCCT's
        ``GCPnts_UniformDeflection``, tidied), found without OCCT where its result is certain, one edge at
        a time: a circle's replayed (:func:`_circle_gcpnts`), a B-spline piece that surely gets the two
        ends alone (:func:`_spline_two_points`) the ``linspace`` of 3; the others asked. The points are
        OCCT's evaluations at those parameters, as in :meth:`_points` (turbine blade (4, 0.5): 1035 of
        the 1293 pieces of a mesh skip OCCT's discretisation, ~7 us each: 986 B-spline pieces, 49 arcs;
        ~2.5 ms a mesh less, measured in one process with and without)."""
        todo = self._todo
        if not todo:
            self._splices = []
            return
        by_edge: dict[int, list[tuple[int, float, float, float, bool, list[Any]]]] = {}
        for t in todo.values():
            by_edge.setdefault(t[0], []).append(t)
        cp = self._curve_params
        for k, items in by_edge.items():
            c = self._adaptors[k]
            how = self._edge_gcp(k)
            params: list[Any] = [None] * len(items)  # (per piece: its parameters, () when its points are in)
            if how is not None and how[0] == "circle":
                for i, (_k, lo, hi, d, closed, _q) in enumerate(items):
                    us = _circle_gcpnts(lo, hi, d, how[1])
                    if us is not None:
                        params[i] = _tidy_params(us, lo, hi, closed)
            elif how is not None:
                _kind, img, tol, eabs = how
                open_ = [i for i, t in enumerate(items) if not t[4]]
                if len(open_) >= _SPLINE_BATCH:
                    arr = np.array([items[i][1:4] for i in open_], dtype=float).reshape(-1, 3)
                    sure = _spline_two_points(img, tol, arr[:, 0], arr[:, 1], arr[:, 2], eabs)
                    # the linspace of 3's middle, _linspace's (hi - lo) / 2 + lo (lo < hi), its one point
                    mid = (arr[sure, 1] - arr[sure, 0]) / 2 + arr[sure, 0]
                    for i, u in zip(np.array(open_)[sure].tolist(), mid.tolist()):
                        items[i][5].append(c.Value(u).Coord()[:2])
                        params[i] = ()
            for (_k, lo, hi, d, closed, q0), us in zip(items, params):
                if us is None:
                    us = cp(c, lo, hi, d, closed)
                elif not us:  # (done above)
                    continue
                q0.extend(g.Coord()[:2] for g in map(c.Value, us[1:-1]))
        todo.clear()
        raw = self._raw
        for ring, pos, q0, rev in reversed(self._splices):  # (the later positions of a ring first)
            raw[ring][0][pos:pos] = reversed(q0) if rev else q0
        self._splices = []

    def _finish_one(self, kept: NDArray[np.float64], bx: tuple[float, ...], outer: bool) -> NDArray[np.float64]:
        """One ring's array from its merged points ``kept`` ``(p, 2)`` in box ``bx``: model vertices and
        orientation (what :meth:`_finish_rings` does for many rings at once; the reference it falls back
        to)."""
        merge = self._merge
        arr = np.array(kept, dtype=float)
        # a point within the merge tolerance of a model vertex is that vertex, bit for bit (the piece
        # ends are snapped onto the box sides for the walk; a vertex that lies that close to a side
        # or corner would otherwise be sampled a few ulp off it, where a material function may jump:
        # two sources at one point), as the Splitter's faces keep their vertices
        V = self._verts
        vn = V[(V[:, 0] >= bx[0] - merge) & (V[:, 0] <= bx[2] + merge)
               & (V[:, 1] >= bx[1] - merge) & (V[:, 1] <= bx[3] + merge)]
        if len(vn):
            for v in vn:
                on = np.flatnonzero((np.abs(arr[:, 0] - v[0]) <= merge) & (np.abs(arr[:, 1] - v[1]) <= merge))
                arr[on] = v
            # (two points put on one vertex: once)
            arr = arr[np.any(arr != np.roll(arr, 1, axis=0), axis=1) | (len(arr) == 1)]
        # orientation of the polygon as _face_cell sets it (a tiny cell's polygon may disagree with the
        # exact sign)
        x, y = arr[:, 0], arr[:, 1]
        sa = float(x[:-1] @ y[1:] - x[1:] @ y[:-1]) + float(x[-1] * y[0] - x[0] * y[-1])
        if (outer and sa < 0) or (not outer and sa > 0):
            arr = arr[::-1].copy()
        return arr

    def _finish_rings(self) -> list[NDArray[np.float64]]:
        """The arrays of the rings :meth:`_cell` collected in this :meth:`cells_many` call (their points
        before merging: :meth:`_points`), as :meth:`_finish_one` makes them from the merged points, with
        numpy over all rings at once: the rings with a point within
        twice the merge tolerance of a model vertex (Chebyshev distance), and those whose polygon area
        is too small for its sign to be certain, go through :meth:`_finish_one`; for the others no
        vertex moves a point and the sign of the shoelace sum, summed in another order, is the same."""
        self._resolve_pieces()
        raw = self._raw
        if not raw:
            return []
        merge = self._merge
        lens = np.array([len(k) for k, _b, _o in raw], dtype=np.int64)
        # (the same floats as np.array of the point tuples, without a tuple per row to inspect)
        P = np.fromiter(chain.from_iterable(chain.from_iterable(k for k, _b, _o in raw)), dtype=float,
                        count=2 * int(lens.sum())).reshape(-1, 2)
        starts = np.r_[0, np.cumsum(lens)[:-1]]
        rid = np.repeat(np.arange(len(raw)), lens)
        # consecutive points closer than the merge tolerance (either coordinate) merged: a point is kept
        # when it is farther than that from the point before it; then a ring's last kept point when it is
        # that close to its first
        keep = np.ones(len(P), dtype=bool)
        d = np.abs(P[1:] - P[:-1])
        keep[1:] = (d[:, 0] > merge) | (d[:, 1] > merge)
        keep[starts] = True
        K = np.flatnonzero(keep)
        n_kept = np.bincount(rid[K], minlength=len(raw))
        last = K[np.cumsum(n_kept) - 1]
        dl = np.abs(P[last] - P[starts])
        keep[last[(n_kept > 1) & (dl[:, 0] <= merge) & (dl[:, 1] <= merge)]] = False
        P, rid = P[keep], rid[keep]
        lens = np.bincount(rid, minlength=len(raw))
        starts = np.r_[0, np.cumsum(lens)[:-1]]
        slow = np.zeros(len(raw), dtype=bool)
        if len(self._verts):
            if self._vtree is None:
                from scipy.spatial import cKDTree

                self._vtree = cKDTree(self._verts)
            d, _i = self._vtree.query(P, k=1, p=np.inf, distance_upper_bound=2.0 * self._merge + 1e-300)
            slow[rid[np.isfinite(d)]] = True
        # the shoelace terms about each ring's first point (a bound on their rounding from the terms about
        # the origin, as _finish_one sums them)
        nxt = np.arange(len(P)) + 1
        ends = starts + lens - 1
        nxt[ends] = starts
        x, y = P[:, 0], P[:, 1]
        t = x * y[nxt] - x[nxt] * y
        sa = np.add.reduceat(t, starts)
        mag = np.add.reduceat(np.abs(x * y[nxt]) + np.abs(x[nxt] * y), starts)
        slow |= ~(np.abs(sa) > 1e-9 * mag) | (lens < 3)
        outer = np.array([o for _k, _b, o in raw], dtype=bool)
        flip = np.where(outer, sa < 0, sa > 0)
        out = []
        stops = (starts + lens).tolist()
        for (_k, b, o), s0, s1, sl, fl in zip(raw, starts.tolist(), stops, slow.tolist(), flip.tolist()):
            a = P[s0:s1]
            if sl:
                out.append(self._finish_one(a, b, o))
            else:
                out.append(a[::-1].copy() if fl else a.copy())
        return out

    def _cell(self, group: list[list[Any]], bx: tuple[float, ...], deflection: float | None,
              tol: float) -> tuple[list[int], tuple[NDArray[np.float64], ...]]:
        """One cell: its outer ring and its holes, each a list of pieces (see :meth:`_region_cells`): the
        ids of its rings' Green sums (completed, checked and added up by :meth:`cells_many`: the exact
        area) and the ids of its rings' merged points (finished by :meth:`_finish_rings`; ``()`` when
        ``deflection`` is None: areas only)."""
        rings = []
        ids = []
        first = group[0][0]
        if first[0] == "box":
            ox, oy = bx[0], bx[1]
        else:
            ox, oy = first[1][4] if first[0] == "edge" else first[1][0]
        for wi, ring in enumerate(group):
            if ring[0][0] == "box":
                g, terms = 2.0 * (bx[2] - bx[0]) * (bx[3] - bx[1]), []
            else:
                g, terms = self._green_parts(ring, ox, oy)
            rid = len(self._acc)
            self._acc.append(g)
            ids.append(rid)
            for k, lo, hi, sign in terms:
                self._terms.setdefault(k, []).append((lo, hi, sign, ox, oy, rid))
            if deflection is None:
                continue
            # (merged, put on the model's vertices and oriented by :meth:`_finish_rings`, for all rings of
            # the call at once)
            rings.append(len(self._raw))
            self._raw.append((self._ring_points(ring, bx, deflection), bx, wi == 0))
        return ids, tuple(rings)
