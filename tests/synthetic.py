"""An analytic :class:`meshing.protocol.MeshableModel` without any OCCT, for tests of the mesher.

Geometry is a set of *edges* (straight segments and circle arcs, kept analytically) and *regions* given
as rings of edge references (exterior ring counter-clockwise, holes clockwise, region on the left of every
edge it uses). Two regions sharing an edge reference the same edge object (one forward, one reversed), so
``discretise`` discretises it once and both regions' rings carry exactly the same coordinates.

What is exact and what is not:

- ``area()`` and the ``area`` of every cell of ``box_cells`` are exact (Green's theorem on the analytic
  segments and arcs, clipped analytically to the box), so tiling tests can compare to 1e-12.
- ``classify_boxes`` is exact up to floating point: a box is CUT iff some edge meets the *open* box
  (segments: strict Liang-Barsky; arcs: the arc is split at its crossings with the four box lines and the
  midpoint of every piece is tested strictly). A boundary lying on a box side or tangent to it does not
  cut the box. Uncut boxes take the region of their centre.
- ``regions_of`` is exact: winding numbers of the analytic rings (an arc's winding is its chord's plus
  one turn when the point lies in the circular segment between arc and chord); points within
  ``1e-12 * size`` of an edge are on it and get the lowest adjacent region.
- the *rings* of a cell come from a shapely intersection of the box with a fine polygon of the region
  (arcs discretised with vertices on the arc, chord tolerance ``1e-7 * size``); when region and box meet in
  several pieces each piece is a Cell and the exact area is shared in proportion to the pieces' polygon
  areas (the only approximation here).
- ``project`` is exact (clamped foot on the segment or arc). ``lipschitz`` returns the constants stated by
  the factory functions (derived by hand below).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import shapely
from numpy.typing import NDArray

from hetcad.tolerances import Tolerances
from meshing.protocol import BoxState, Cell, Curve, Discretisation

__all__ = [
    "Counting",
    "Segment",
    "Arc",
    "SyntheticModel",
    "unit_square_linear",
    "disk_in_square",
    "dyadic_rectangle",
    "tangent_circle",
    "tiny_feature",
    "sliver",
    "lone_disk",
    "ALL_FACTORIES",
]

CompositionFn = Callable[[NDArray[np.float64]], NDArray[np.float64]]


@dataclass(frozen=True, eq=False)
class Segment:
    """Straight edge from ``a`` to ``b``."""

    a: tuple[float, float]
    b: tuple[float, float]
    names: tuple[str, ...] = ()

    def point(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        a, b = np.asarray(self.a), np.asarray(self.b)
        return a + s[..., None] * (b - a)

    def vertices(self) -> list[tuple[float, float]]:
        return [self.a, self.b]


@dataclass(frozen=True, eq=False)
class Arc:
    """Circle arc of ``center``/``radius`` from angle ``t0`` to ``t1`` (counter-clockwise iff t1 > t0)."""

    center: tuple[float, float]
    radius: float
    t0: float
    t1: float
    names: tuple[str, ...] = ()

    def angle(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.t0 + s * (self.t1 - self.t0)

    def point(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        t = self.angle(s)
        return np.stack(
            [self.center[0] + self.radius * np.cos(t), self.center[1] + self.radius * np.sin(t)], axis=-1
        )

    def vertices(self) -> list[tuple[float, float]]:
        p = self.point(np.array([0.0, 1.0]))
        return [(float(p[0, 0]), float(p[0, 1])), (float(p[1, 0]), float(p[1, 1]))]


Edge = Segment | Arc
Ring = list[tuple[Edge, bool]]  # (edge, forward)


def _ring_edges(ring: Ring) -> list[tuple[Edge, bool]]:
    return list(ring)


# ----------------------------------------------------------------------------------------------------
# elementary analytic pieces
# ----------------------------------------------------------------------------------------------------


def _arc_crossings(arc: Arc, lines_x: NDArray[np.float64], lines_y: NDArray[np.float64]) -> NDArray:
    """Arc parameters ``s`` in [0, 1] where the arc crosses the vertical lines ``lines_x`` (m, p) and the
    horizontal lines ``lines_y`` (m, q). Returns (m, 2p + 2q) with 1.0 where there is no crossing."""
    cx, cy = arc.center
    r = arc.radius
    u = (lines_x - cx) / r
    v = (lines_y - cy) / r
    with np.errstate(invalid="ignore"):
        ax = np.arccos(np.where(np.abs(u) <= 1.0, u, np.nan))
        ay = np.arcsin(np.where(np.abs(v) <= 1.0, v, np.nan))
    thetas = np.concatenate([ax, -ax, ay, math.pi - ay], axis=1)
    delta = arc.t1 - arc.t0
    sgn = 1.0 if delta > 0 else -1.0
    s = np.mod((thetas - arc.t0) * sgn, 2.0 * math.pi) / abs(delta)
    s = np.where(np.isfinite(s) & (s <= 1.0), s, 1.0)
    return s


def _arc_pieces(arc: Arc, boxes: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """Split the arc at its crossings with the four lines of each box: ``s`` (m, 10) sorted parameters
    and the midpoints ``mid`` (m, 9, 2) of the pieces between consecutive parameters."""
    m = boxes.shape[0]
    cr = _arc_crossings(arc, boxes[:, [0, 2]], boxes[:, [1, 3]])
    s = np.sort(np.concatenate([np.zeros((m, 1)), np.ones((m, 1)), cr], axis=1), axis=1)
    smid = 0.5 * (s[:, :-1] + s[:, 1:])
    return s, arc.point(smid)


def _seg_open_hits(seg: Segment, boxes: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Whether the closed segment meets each open box (m, 4)."""
    ax, ay = seg.a
    dx, dy = seg.b[0] - ax, seg.b[1] - ay
    lo = np.zeros(boxes.shape[0])
    hi = np.ones(boxes.shape[0])
    ok = np.ones(boxes.shape[0], dtype=bool)
    for a0, d, c0, c1 in ((ax, dx, boxes[:, 0], boxes[:, 2]), (ay, dy, boxes[:, 1], boxes[:, 3])):
        if d == 0.0:
            ok &= (c0 < a0) & (a0 < c1)
        else:
            t0 = (c0 - a0) / d
            t1 = (c1 - a0) / d
            lo = np.maximum(lo, np.minimum(t0, t1))
            hi = np.minimum(hi, np.maximum(t0, t1))
    # open interval in x and y, intersected with the closed [0, 1]: strict where it comes from the box
    return ok & (lo < hi)


def _green_seg(p: NDArray, q: NDArray) -> float:
    return 0.5 * float(p[0] * q[1] - q[0] * p[1])


def _green_arc(arc: Arc, a: float, b: float, origin: NDArray) -> float:
    """Green integral 0.5 * (x dy - y dx) along the arc from angle ``a`` to ``b`` about ``origin``."""
    cx, cy = arc.center[0] - origin[0], arc.center[1] - origin[1]
    r = arc.radius
    return 0.5 * (r * (cx * (math.sin(b) - math.sin(a)) - cy * (math.cos(b) - math.cos(a))) + r * r * (b - a))


# ----------------------------------------------------------------------------------------------------
# the model
# ----------------------------------------------------------------------------------------------------


class SyntheticModel:
    """A MeshableModel on analytic edges (see the module docstring).

    Parameters
    ----------
    regions : one list of rings per region; a ring is a list of ``(edge, forward)``
    functions : one vectorised callable per region, ``(n, 2) -> (n, k)``
    lipschitz : one stated constant (or None) per region
    """

    def __init__(
        self,
        regions: Sequence[Sequence[Ring]],
        functions: Sequence[CompositionFn],
        lipschitz: Sequence[float | None],
        *,
        region_names: Sequence[str] | None = None,
        material_names: Sequence[str] | None = None,
        name: str = "synthetic",
    ) -> None:
        self.name = name
        self._regions = [[list(r) for r in rings] for rings in regions]
        self._functions = list(functions)
        self._lipschitz = list(lipschitz)
        # edges in first-use order, with left/right regions
        self._edges: list[Edge] = []
        index: dict[int, int] = {}
        sides: list[list[int]] = []
        for ri, rings in enumerate(self._regions):
            for ring in rings:
                for edge, fwd in ring:
                    if id(edge) not in index:
                        index[id(edge)] = len(self._edges)
                        self._edges.append(edge)
                        sides.append([-1, -1])
                    sides[index[id(edge)]][0 if fwd else 1] = ri
        self._edge_index = index
        self._edge_sides = [tuple(s) for s in sides]
        pts = np.vstack([self._edge_sample(e, 1025) for e in self._edges])
        xmin, ymin = pts.min(axis=0)
        xmax, ymax = pts.max(axis=0)
        for e in self._edges:  # exact extremes of arcs
            if isinstance(e, Arc):
                for k, (dx, dy) in enumerate(((1, 0), (0, 1), (-1, 0), (0, -1))):
                    th = k * math.pi / 2
                    s = np.mod((th - e.t0) * np.sign(e.t1 - e.t0), 2 * math.pi) / abs(e.t1 - e.t0)
                    if s <= 1.0:
                        x, y = e.center[0] + dx * e.radius, e.center[1] + dy * e.radius
                        xmin, xmax = min(xmin, x), max(xmax, x)
                        ymin, ymax = min(ymin, y), max(ymax, y)
        for e in self._edges:
            for x, y in e.vertices():
                xmin, xmax = min(xmin, x), max(xmax, x)
                ymin, ymax = min(ymin, y), max(ymax, y)
        self._bounds = (float(xmin), float(ymin), float(xmax), float(ymax))
        self._tol = Tolerances(max(xmax - xmin, ymax - ymin))
        self._eps = 1e-12 * self._tol.size
        k = int(np.asarray(self._functions[0](np.zeros((1, 2)))).shape[1])
        self._k = k
        self._region_names = tuple(region_names or [f"region{i}" for i in range(len(self._regions))])
        self._material_names = tuple(material_names or [f"m{i}" for i in range(k)])
        fine = self.discretise(1e-7 * self._tol.size, self._tol.size)
        self._fine_polys = [shapely.Polygon(rr[0], list(rr[1:])) for rr in fine.region_rings]
        for p in self._fine_polys:
            shapely.prepare(p)
        self._region_bbox = np.array([p.bounds for p in self._fine_polys])
        self.n_box_cells_calls = 0
        self.n_classify_calls = 0
        self.n_composition_calls = 0

    # --- protocol properties -------------------------------------------------------------------------
    @property
    def bounds(self) -> tuple[float, float, float, float]:
        return self._bounds

    @property
    def tolerances(self) -> Tolerances:
        return self._tol

    @property
    def n_materials(self) -> int:
        return self._k

    @property
    def n_regions(self) -> int:
        return len(self._regions)

    @property
    def region_names(self) -> Sequence[str]:
        return self._region_names

    @property
    def material_names(self) -> Sequence[str]:
        return self._material_names

    # --- helpers -------------------------------------------------------------------------------------
    @staticmethod
    def _edge_sample(e: Edge, n: int) -> NDArray[np.float64]:
        return e.point(np.linspace(0.0, 1.0, n))

    def _region_edges(self, r: int) -> list[tuple[Edge, bool]]:
        return [(e, f) for ring in self._regions[r] for e, f in ring]

    def _dist_to_edge(self, e: Edge, pts: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.hypot(*(self._project_edge(e, pts) - pts).T)

    @staticmethod
    def _project_edge(e: Edge, pts: NDArray[np.float64]) -> NDArray[np.float64]:
        if isinstance(e, Segment):
            a, b = np.asarray(e.a), np.asarray(e.b)
            d = b - a
            t = np.clip(((pts - a) @ d) / float(d @ d), 0.0, 1.0)
            return a + t[:, None] * d
        c = np.asarray(e.center)
        th = np.arctan2(pts[:, 1] - c[1], pts[:, 0] - c[0])
        delta = e.t1 - e.t0
        s = np.mod((th - e.t0) * np.sign(delta), 2 * math.pi) / abs(delta)
        # outside the arc: the nearer end point
        ends = e.point(np.array([0.0, 1.0]))
        inside = s <= 1.0
        d0 = np.hypot(*(pts - ends[0]).T)
        d1 = np.hypot(*(pts - ends[1]).T)
        s = np.where(inside, s, np.where(d0 <= d1, 0.0, 1.0))
        return e.point(s)

    def _winding(self, r: int, pts: NDArray[np.float64]) -> NDArray[np.float64]:
        total = np.zeros(pts.shape[0])
        for e, fwd in self._region_edges(r):
            ends = e.point(np.array([0.0, 1.0]))
            a, b = (ends[0], ends[1]) if fwd else (ends[1], ends[0])
            va, vb = a - pts, b - pts
            chord = np.arctan2(va[:, 0] * vb[:, 1] - va[:, 1] * vb[:, 0], (va * vb).sum(axis=1))
            if isinstance(e, Segment):
                total += chord
                continue
            # seen from a point inside the circle, the direction to q(t) is t + delta(t) with
            # delta = angle between (q - c) and (q - p), in (-pi/2, pi/2): exact and robust
            c = np.asarray(e.center)
            inside = np.hypot(*(pts - c).T) < e.radius
            dl = []
            for q in ends:
                u, w = q - c, q - pts
                dl.append(np.arctan2(u[0] * w[:, 1] - u[1] * w[:, 0], w @ u))
            arc = (e.t1 - e.t0) + dl[1] - dl[0]
            total += np.where(inside, arc if fwd else -arc, chord)
        return total / (2 * math.pi)

    def _in_region(self, r: int, pts: NDArray[np.float64], closed: bool) -> NDArray[np.bool_]:
        on = np.zeros(pts.shape[0], dtype=bool)
        for e, _ in self._region_edges(r):
            on |= self._dist_to_edge(e, pts) <= self._eps
        inside = np.abs(self._winding(r, pts)) > 0.5
        return (inside | on) if closed else (inside & ~on)

    # --- protocol methods ----------------------------------------------------------------------------
    def area(self) -> float:
        origin = np.array([(self._bounds[0] + self._bounds[2]) / 2, (self._bounds[1] + self._bounds[3]) / 2])
        total = 0.0
        for r in range(self.n_regions):
            for e, fwd in self._region_edges(r):
                if isinstance(e, Segment):
                    a, b = np.asarray(e.a) - origin, np.asarray(e.b) - origin
                    total += _green_seg(a, b) if fwd else _green_seg(b, a)
                else:
                    total += _green_arc(e, e.t0, e.t1, origin) * (1 if fwd else -1)
        return total

    def regions_of(self, points: NDArray[np.float64]) -> NDArray[np.int64]:
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        out = np.full(pts.shape[0], -1, dtype=np.int64)
        for r in range(self.n_regions):
            todo = out < 0
            if not todo.any():
                break
            hit = self._in_region(r, pts[todo], closed=True)
            idx = np.flatnonzero(todo)[hit]
            out[idx] = r
        return out

    def compositions(
        self, points: NDArray[np.float64], regions: NDArray[np.int64] | None = None
    ) -> NDArray[np.float64]:
        self.n_composition_calls += 1
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        reg = self.regions_of(pts) if regions is None else np.asarray(regions, dtype=np.int64)
        out = np.full((pts.shape[0], self._k), np.nan)
        for r in range(self.n_regions):
            sel = reg == r
            if sel.any():
                out[sel] = self._functions[r](pts[sel])
        return out

    def classify_boxes(self, boxes: NDArray[np.float64]) -> tuple[NDArray[np.int8], NDArray[np.int64]]:
        self.n_classify_calls += 1
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        m = boxes.shape[0]
        cut = np.zeros(m, dtype=bool)
        for e in self._edges:
            pts = self._edge_sample(e, 2) if isinstance(e, Segment) else None
            if isinstance(e, Segment):
                lo, hi = pts.min(axis=0), pts.max(axis=0)
            else:
                c, rr = np.asarray(e.center), e.radius
                lo, hi = c - rr, c + rr
            near = (boxes[:, 0] <= hi[0]) & (boxes[:, 2] >= lo[0]) & (boxes[:, 1] <= hi[1]) & (boxes[:, 3] >= lo[1])
            near &= ~cut
            idx = np.flatnonzero(near)
            if idx.size == 0:
                continue
            b = boxes[idx]
            if isinstance(e, Segment):
                hit = _seg_open_hits(e, b)
            else:
                s, mid = _arc_pieces(e, b)
                valid = s[:, 1:] > s[:, :-1]
                inside = (
                    (mid[..., 0] > b[:, None, 0]) & (mid[..., 0] < b[:, None, 2])
                    & (mid[..., 1] > b[:, None, 1]) & (mid[..., 1] < b[:, None, 3])
                )
                hit = (valid & inside).any(axis=1)
            cut[idx[hit]] = True
        state = np.where(cut, int(BoxState.CUT), int(BoxState.OUTSIDE)).astype(np.int8)
        region = np.full(m, -1, dtype=np.int64)
        unc = np.flatnonzero(~cut)
        if unc.size:
            centres = 0.5 * (boxes[unc, :2] + boxes[unc, 2:])
            reg = self.regions_of(centres)
            region[unc] = reg
            state[unc[reg >= 0]] = int(BoxState.INSIDE)
        return state, region

    def _exact_cell_area(self, r: int, box: NDArray[np.float64]) -> float:
        """Exact area of region ``r`` inside the closed box (Green's theorem on the clipped boundary)."""
        x0, y0, x1, y1 = box
        origin = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        eps = self._eps
        total = 0.0
        edges = self._region_edges(r)
        # 1. region boundary inside the closed box
        for e, fwd in edges:
            if isinstance(e, Segment):
                a, b = np.asarray(e.a), np.asarray(e.b)
                if not fwd:
                    a, b = b, a
                d = b - a
                lo, hi, ok = 0.0, 1.0, True
                for k, (c0, c1) in enumerate(((x0, x1), (y0, y1))):
                    if abs(d[k]) <= 0.0:
                        ok &= c0 <= a[k] <= c1
                    else:
                        t0, t1 = (c0 - a[k]) / d[k], (c1 - a[k]) / d[k]
                        lo, hi = max(lo, min(t0, t1)), min(hi, max(t0, t1))
                if not ok or hi <= lo:
                    continue
                p, q = a + lo * d, a + hi * d
                # a piece lying on a box side counts only if it runs the box's counter-clockwise way
                on_side = None
                if abs(d[1]) <= eps and abs(p[1] - y0) <= eps:
                    on_side = d[0] > 0
                elif abs(d[1]) <= eps and abs(p[1] - y1) <= eps:
                    on_side = d[0] < 0
                elif abs(d[0]) <= eps and abs(p[0] - x0) <= eps:
                    on_side = d[1] < 0
                elif abs(d[0]) <= eps and abs(p[0] - x1) <= eps:
                    on_side = d[1] > 0
                if on_side is False:
                    continue
                total += _green_seg(p - origin, q - origin)
            else:
                s, mid = _arc_pieces(e, box[None, :])
                s, mid = s[0], mid[0]
                sign = 1.0 if fwd else -1.0
                for i in range(s.size - 1):
                    if s[i + 1] <= s[i]:
                        continue
                    mx, my = mid[i]
                    if x0 <= mx <= x1 and y0 <= my <= y1:
                        ta, tb = e.angle(np.array([s[i], s[i + 1]]))
                        total += sign * _green_arc(e, float(ta), float(tb), origin)
        # 2. box sides inside the open region
        corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        verts = np.array([v for e, _ in edges for v in e.vertices()])
        for k in range(4):
            a, b = corners[k], corners[(k + 1) % 4]
            d = b - a
            L2 = float(d @ d)
            params = [0.0, 1.0]
            # vertices on the side
            t = ((verts - a) @ d) / L2
            foot = a + t[:, None] * d
            on = (np.hypot(*(verts - foot).T) <= eps) & (t > 0) & (t < 1)
            params.extend(t[on].tolist())
            for e, _ in edges:
                if isinstance(e, Segment):
                    p0, p1 = np.asarray(e.a), np.asarray(e.b)
                    e_d = p1 - p0
                    den = d[0] * e_d[1] - d[1] * e_d[0]
                    if den == 0.0:
                        continue
                    w = p0 - a
                    ts = (w[0] * e_d[1] - w[1] * e_d[0]) / den
                    us = (w[0] * d[1] - w[1] * d[0]) / den
                    if 0 < ts < 1 and -1e-15 <= us <= 1 + 1e-15:
                        params.append(ts)
                else:
                    c = np.asarray(e.center)
                    f = a - c
                    A, B, C = L2, 2 * float(f @ d), float(f @ f) - e.radius**2
                    disc = B * B - 4 * A * C
                    if disc < 0:
                        continue
                    sq = math.sqrt(disc)
                    for ts in ((-B - sq) / (2 * A), (-B + sq) / (2 * A)):
                        if 0 < ts < 1:
                            params.append(ts)
            ps = np.unique(np.array(params))
            mids = a + (0.5 * (ps[:-1] + ps[1:]))[:, None] * d
            ins = self._in_region(r, mids, closed=False)
            for i in np.flatnonzero(ins):
                total += _green_seg(a + ps[i] * d - origin, a + ps[i + 1] * d - origin)
        return total

    def box_cells(self, box: NDArray[np.float64]) -> list[Cell]:
        self.n_box_cells_calls += 1
        box = np.asarray(box, dtype=np.float64).reshape(4)
        bpoly = shapely.box(*box)
        cells: list[Cell] = []
        thresh = 1e-15 * self._tol.size**2
        for r in range(self.n_regions):
            rb = self._region_bbox[r]
            if rb[0] > box[2] or rb[2] < box[0] or rb[1] > box[3] or rb[3] < box[1]:
                continue
            area = self._exact_cell_area(r, box)
            if area <= thresh:
                continue
            geom = shapely.intersection(self._fine_polys[r], bpoly)
            polys = [g for g in shapely.get_parts(geom) if isinstance(g, shapely.Polygon) and g.area > 0]
            if not polys:
                # the boundary enters the box by less than the fine polygon's chord error: the exact
                # sliver is kept with a ring taken from the box (rare; area is exact)
                polys = [bpoly]
            parea = np.array([p.area for p in polys])
            for p, pa in zip(polys, parea):
                p = shapely.orient_polygons(p) if hasattr(shapely, "orient_polygons") else shapely.geometry.polygon.orient(p)
                rings = [np.asarray(p.exterior.coords)[:-1]] + [np.asarray(h.coords)[:-1] for h in p.interiors]
                cells.append(Cell(region=r, area=float(area * pa / parea.sum()), rings=tuple(rings)))
        return cells

    def lipschitz(self, region: int) -> float | None:
        return self._lipschitz[region]

    def discretise(self, chord_tolerance: float, max_segment: float) -> Discretisation:
        if not (chord_tolerance > 0 and max_segment > 0):
            raise ValueError("discretise: chord_tolerance and max_segment must be positive")
        pts_of: list[NDArray[np.float64]] = []
        curves: list[Curve] = []
        for e, (left, right) in zip(self._edges, self._edge_sides):
            if isinstance(e, Segment):
                length = math.dist(e.a, e.b)
                n = max(1, math.ceil(length / max_segment))
                straight = True
            else:
                dth = abs(e.t1 - e.t0)
                length = dth * e.radius
                ratio = min(1.0, chord_tolerance / e.radius)
                step = 2.0 * math.acos(1.0 - ratio) if ratio < 1.0 else math.pi / 2
                n = max(2, math.ceil(dth / step), math.ceil(length / max_segment))
                straight = False
            p = e.point(np.linspace(0.0, 1.0, n + 1))
            ends = np.array(e.vertices())  # exact end points
            p[0], p[-1] = ends[0], ends[1]
            pts_of.append(p)
            curves.append(Curve(points=p, regions=(left, right), names=e.names, straight=straight))
        region_rings = []
        for rings in self._regions:
            out = []
            for ring in rings:
                parts = []
                for e, fwd in ring:
                    p = pts_of[self._edge_index[id(e)]]
                    parts.append((p if fwd else p[::-1])[:-1])
                out.append(np.vstack(parts))
            region_rings.append(tuple(out))
        verts = np.unique(np.array([v for e in self._edges for v in e.vertices()]), axis=0)
        return Discretisation(
            curves=tuple(curves),
            region_rings=tuple(region_rings),
            chord_tolerance=chord_tolerance,
            max_segment=max_segment,
            vertices=verts,
        )

    def project(self, points: NDArray[np.float64], curve_ids: NDArray[np.int64]) -> NDArray[np.float64]:
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        ids = np.asarray(curve_ids, dtype=np.int64).reshape(-1)
        out = pts.copy()
        for c in np.unique(ids):
            sel = ids == c
            out[sel] = self._project_edge(self._edges[int(c)], pts[sel])
        return out

    def __repr__(self) -> str:
        return f"SyntheticModel({self.name!r}, regions={self.n_regions}, materials={self._k})"


# ----------------------------------------------------------------------------------------------------
# factories
# ----------------------------------------------------------------------------------------------------


def _polygon_ring(points: Sequence[tuple[float, float]], names: Sequence[tuple[str, ...]] | None = None) -> Ring:
    n = len(points)
    return [
        (Segment(tuple(points[i]), tuple(points[(i + 1) % n]), tuple(names[i]) if names else ()), True)
        for i in range(n)
    ]


def _reverse(ring: Ring) -> Ring:
    return [(e, not f) for e, f in reversed(ring)]


def _square_ring() -> Ring:
    return _polygon_ring(
        [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)], [("bottom",), ("right",), ("top",), ("left",)]
    )


def _circle_ring(cx: float, cy: float, r: float, name: str = "circle") -> Ring:
    """A counter-clockwise circle as two arcs (so that its two vertices are distinct)."""
    return [
        (Arc((cx, cy), r, 0.0, math.pi, (name,)), True),
        (Arc((cx, cy), r, math.pi, 2 * math.pi, (name,)), True),
    ]


def _linear_x(points: NDArray[np.float64]) -> NDArray[np.float64]:
    x = np.clip(points[:, 0], 0.0, 1.0)
    return np.stack([x, 1.0 - x], axis=1)


def _uniform(comp: Sequence[float]) -> CompositionFn:
    c = np.asarray(comp, dtype=np.float64)

    def f(points: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.broadcast_to(c, (points.shape[0], c.size)).copy()

    return f


def unit_square_linear() -> SyntheticModel:
    """The unit square, one region, composition ``(x, 1 - x)``; Lipschitz ``sqrt(2)``."""
    return SyntheticModel([[_square_ring()]], [_linear_x], [math.sqrt(2.0)], name="unit_square_linear")


def disk_in_square() -> SyntheticModel:
    """Region 0: the unit square minus the disk of centre (0.5, 0.5) radius 0.3, graded radially
    ``w = clip((|p - c| - 0.3) / 0.4, 0, 1)``, composition ``(w, 1 - w, 0)`` (Lipschitz sqrt(2) / 0.4);
    region 1: the disk, uniform ``(0, 0, 1)``. The circle is an interface (composition jumps across it)."""
    circle = _circle_ring(0.5, 0.5, 0.3, "interface")

    def ring_fn(points: NDArray[np.float64]) -> NDArray[np.float64]:
        w = np.clip((np.hypot(points[:, 0] - 0.5, points[:, 1] - 0.5) - 0.3) / 0.4, 0.0, 1.0)
        return np.stack([w, 1.0 - w, np.zeros_like(w)], axis=1)

    return SyntheticModel(
        [[_square_ring(), _reverse(circle)], [circle]],
        [ring_fn, _uniform((0.0, 0.0, 1.0))],
        [math.sqrt(2.0) / 0.4, 0.0],
        region_names=["ring", "disk"],
        name="disk_in_square",
    )


def dyadic_rectangle() -> SyntheticModel:
    """The unit square graded ``(x, 1 - x)`` with an inner rectangle [0.25, 0.75] x [0.25, 0.5] of uniform
    ``(0.5, 0.5)``: every boundary lies on grid lines (level 2)."""
    inner = _polygon_ring([(0.25, 0.25), (0.75, 0.25), (0.75, 0.5), (0.25, 0.5)])
    return SyntheticModel(
        [[_square_ring(), _reverse(inner)], [inner]],
        [_linear_x, _uniform((0.5, 0.5))],
        [math.sqrt(2.0), 0.0],
        region_names=["outer", "rect"],
        name="dyadic_rectangle",
    )


def tangent_circle() -> SyntheticModel:
    """The unit square graded ``(x, 1 - x)`` with a disk of centre (0.375, 0.625) radius 0.125, uniform
    ``(1, 0)``: the circle is tangent to the grid lines x = 0.25, x = 0.5, y = 0.5, y = 0.75."""
    circle = _circle_ring(0.375, 0.625, 0.125)
    return SyntheticModel(
        [[_square_ring(), _reverse(circle)], [circle]],
        [_linear_x, _uniform((1.0, 0.0))],
        [math.sqrt(2.0), 0.0],
        region_names=["outer", "disk"],
        name="tangent_circle",
    )


def tiny_feature(side: float = 1e-4) -> SyntheticModel:
    """The unit square graded ``(x, 1 - x)`` with a tiny square of side ``side`` at (0.3001, 0.3001),
    uniform ``(0.25, 0.75)``: smaller than the finest quadrant of any test."""
    x0 = 0.3001
    inner = _polygon_ring([(x0, x0), (x0 + side, x0), (x0 + side, x0 + side), (x0, x0 + side)])
    return SyntheticModel(
        [[_square_ring(), _reverse(inner)], [inner]],
        [_linear_x, _uniform((0.25, 0.75))],
        [math.sqrt(2.0), 0.0],
        region_names=["outer", "tiny"],
        name="tiny_feature",
    )


def sliver(width: float = 1e-3) -> SyntheticModel:
    """The unit square graded ``(x, 1 - x)`` with a thin slanted quadrilateral (0.1, 0.2), (0.9, 0.7),
    (0.9, 0.7 + width), (0.1, 0.2 + width) of uniform ``(0, 1)``."""
    inner = _polygon_ring([(0.1, 0.2), (0.9, 0.7), (0.9, 0.7 + width), (0.1, 0.2 + width)])
    return SyntheticModel(
        [[_square_ring(), _reverse(inner)], [inner]],
        [_linear_x, _uniform((0.0, 1.0))],
        [math.sqrt(2.0), 0.0],
        region_names=["outer", "sliver"],
        name="sliver",
    )


def lone_disk() -> SyntheticModel:
    """One disk of centre (0.3, -0.2) radius 0.5, graded ``(w, 1 - w)`` with ``w = clip(y + 0.7, 0, 1)``
    (Lipschitz sqrt(2)): the circle is tangent to its bounding square on all four sides."""

    def fn(points: NDArray[np.float64]) -> NDArray[np.float64]:
        w = np.clip(points[:, 1] + 0.7, 0.0, 1.0)
        return np.stack([w, 1.0 - w], axis=1)

    return SyntheticModel([[_circle_ring(0.3, -0.2, 0.5)]], [fn], [math.sqrt(2.0)], name="lone_disk")


ALL_FACTORIES: dict[str, Callable[[], SyntheticModel]] = {
    "unit_square_linear": unit_square_linear,
    "disk_in_square": disk_in_square,
    "dyadic_rectangle": dyadic_rectangle,
    "tangent_circle": tangent_circle,
    "tiny_feature": tiny_feature,
    "sliver": sliver,
    "lone_disk": lone_disk,
}


class Counting:
    """``model`` with its ``compositions`` calls counted (``points``: points evaluated), everything else
    delegated."""

    def __init__(self, model):
        self._m = model
        self.points = 0

    def compositions(self, points, regions=None):
        self.points += len(np.asarray(points).reshape(-1, 2))
        return self._m.compositions(points, regions)

    def __getattr__(self, name):
        return getattr(self._m, name)
