"""The evaluated heterogeneous object: region faces sharing their edges, each with a material function.

:class:`HetObject` implements :class:`meshing.protocol.MeshableModel` structurally. ``features`` must
not import ``meshing`` (tests/test_layers.py), so the :class:`Cell`, :class:`Curve` and
:class:`Discretisation` returned here are this module's own frozen dataclasses with exactly the fields and
meaning of ``meshing.protocol``'s (duck-typed), and box states are the plain ints of ``BoxState``.

Costs (2-core machine, see the H2 report): ``classify_boxes`` settles most boxes with shapely
(STRtree over a fine boundary discretisation). Cut boxes' cells and the doubtful boxes of
``classify_boxes`` come by default (``cells="assembled"``) from :mod:`features.cells`: the region edges
cut at their crossings with the box sides (closed forms, bisection on B-splines, cached per grid line)
and closed along the sides, no Boolean (~0.1 ms per box on the turbine blade, against ~1.5 ms for the
Splitter's faces and their walk). Boxes it cannot certify, and every box with ``cells="splitter"`` (the
paper-faithful reference), go to OCCT: many boxes at once (``box_cells_many``, and four or more doubtful
boxes of one ``classify_boxes`` call) cost ONE Splitter of the candidate regions by the box sides (about
1.5 ms per box on the turbine blade's B-spline faces, a few ms fixed), with one Common per region and box
(~1 ms) as its fallback.
"""

from __future__ import annotations

import contextlib
import logging
import math
from dataclasses import dataclass, field
from typing import Any, Iterator, Mapping, Sequence

import numpy as np
import shapely
from numpy.typing import NDArray
from OCP.BRep import BRep_Tool
from OCP.BRepAdaptor import BRepAdaptor_Curve, BRepAdaptor_Surface
from OCP.BRepAlgoAPI import BRepAlgoAPI_Common, BRepAlgoAPI_Splitter
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeFace
from OCP.BRepTools import BRepTools, BRepTools_WireExplorer
from OCP.IntTools import IntTools_FClass2d
from OCP.Extrema import Extrema_ExtPC, Extrema_LocateExtPC
from OCP.GCPnts import GCPnts_UniformDeflection
from OCP.GeomAbs import GeomAbs_Circle, GeomAbs_Line
from OCP.gp import gp_Pln, gp_Pnt, gp_Pnt2d
from OCP.Precision import Precision
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_FORWARD, TopAbs_IN, TopAbs_ON, TopAbs_REVERSED, TopAbs_VERTEX
from OCP.TopExp import TopExp, TopExp_Explorer
from OCP.TopoDS import TopoDS_Edge, TopoDS_Face

from features.geometry import edge_green, face_area, face_wires, loops_close, shape_bounds, to_edge, to_face, to_vertex
from features.hft import edge_lies_on
from features.occ import IndexedMapOfShape, _compound, list_of_shapes, shapes_of
from hetcad.errors import ModelError
from hetcad.tolerances import Tolerances

__all__ = ["HetObject", "Cell", "Curve", "Discretisation", "BoxState"]

log = logging.getLogger("hetcad")

# BoxState values of meshing.protocol (IntEnum there; plain ints here, same values)
OUTSIDE, INSIDE, CUT = 0, 1, 2

_LINE = GeomAbs_Line.value  # OCP enums compare slowly (~1 us): their int values
_REVERSED = TopAbs_REVERSED.value

_COMPOSITION_CHUNK = 1 << 15
"""Points per material-function call in :meth:`HetObject.compositions` (cache-sized chunks)."""


class BoxState:  # mirror of meshing.protocol.BoxState values (features must not import meshing)
    OUTSIDE = OUTSIDE
    INSIDE = INSIDE
    CUT = CUT


@dataclass(frozen=True)
class Cell:
    """Same fields and meaning as ``meshing.protocol.Cell``."""

    region: int
    area: float
    rings: tuple[NDArray[np.float64], ...]


@dataclass(frozen=True)
class Curve:
    """Same fields and meaning as ``meshing.protocol.Curve``."""

    points: NDArray[np.float64]
    regions: tuple[int, int]
    names: tuple[str, ...] = ()
    straight: bool = False


@dataclass(frozen=True)
class Discretisation:
    """Same fields and meaning as ``meshing.protocol.Discretisation``."""

    curves: tuple[Curve, ...]
    region_rings: tuple[tuple[NDArray[np.float64], ...], ...]
    chord_tolerance: float
    max_segment: float
    vertices: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))


def _signed_area(ring: NDArray[np.float64]) -> float:
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


CELL_METHODS = ("assembled", "splitter")
"""Values of ``HetObject.cells``."""

MIN_SIZE = 1e3 * 1e-7
"""Smallest model size accepted: a thousand times OCCT's absolute Precision::Confusion (1e-7)."""

_CHECK_REL = 1e-7
"""Chord error (relative to the model size) of the polygons that check every OCCT Common."""

_CHECK_TILES = 16
"""Tiles per side of the grid whose pieces of the check polygons the boxes are clipped from."""

_DWITHIN_BATCH = 64
"""Fewest boxes of a :meth:`HetObject.classify_boxes` call whose pairs near the fine segments come from the
envelope query (:meth:`HetObject._dwithin_pairs`; its numpy costs more than it saves on a few boxes)."""

_FALLBACK_REL = 1e-10
"""Chord error (relative to the model size) of the polygons whose cells replace a failed OCCT Common."""


def _box_areas_in(geoms: NDArray[Any], full: NDArray[np.float64], poly: Any) -> NDArray[np.float64]:
    """``(f,)`` the area of each box ``geoms`` (shapely boxes, areas ``full``) inside the prepared polygon
    ``poly``, for :meth:`HetObject._polygon_box_state`'s tests: a box the polygon covers gets its own area
    ``full``, a box it does not meet 0 (two fast prepared predicates), the others the overlay's area
    (``shapely.area(shapely.intersection(geoms, poly))``, ~20-30 us a box). The same states: the overlay
    of a covered box is the box (its area within rounding of ``full``, far inside the ``1e-9 x full``
    test) and of a box it does not meet is empty (0)."""
    out = np.zeros(len(geoms))
    meet = shapely.intersects(poly, geoms)
    cov = meet & shapely.covers(poly, geoms)
    out[cov] = full[cov]
    rest = np.flatnonzero(meet & ~cov)
    if len(rest):
        out[rest] = shapely.area(shapely.intersection(geoms[rest], poly))
    return out


def _box_face(box: Sequence[float]) -> TopoDS_Face:
    """The planar face of box ``[x0, y0, x1, y1]`` (on ``gp_Pln()``: u = x, v = y; normal +Z)."""
    x0, y0, x1, y1 = (float(v) for v in box)
    return BRepBuilderAPI_MakeFace(gp_Pln(), x0, x1, y0, y1).Face()


def _curve_params(c: BRepAdaptor_Curve, u0: float, u1: float, deflection: float, closed: bool) -> np.ndarray:
    """Parameters of a deflection-bounded discretisation of a curved edge.

    (Plain Python on the few parameters of a cell's edge piece, where numpy's clip / unique / linspace
    cost ~50 us per edge; the values are exactly numpy's.)"""
    return np.array(_curve_param_list(c, u0, u1, deflection, closed), dtype=float)


def _curve_param_list(c: BRepAdaptor_Curve, u0: float, u1: float, deflection: float, closed: bool) -> list[float]:
    """:func:`_curve_params` as a list (the assembled cells' pieces, which need the floats, not an array)."""
    d = GCPnts_UniformDeflection(c, deflection, u0, u1)
    if d.IsDone() and d.NbPoints() >= 2:
        us = [min(max(d.Parameter(i), u0), u1) for i in range(1, d.NbPoints() + 1)]
    else:  # pragma: no cover - OCCT failure fallback
        us = _linspace(u0, u1, 65)
    us[0], us[-1] = u0, u1
    us.sort()
    us = [u for k, u in enumerate(us) if k == 0 or u != us[k - 1]]  # np.unique
    minimum = 4 if closed else 2  # a closed curve needs a proper polygon
    if len(us) < minimum + 1:
        us = _linspace(u0, u1, minimum + 1)
    return us


def _linspace(a: float, b: float, n: int) -> list[float]:
    """``np.linspace(a, b, n).tolist()`` (n >= 2), bit for bit: ``i * step + a``, the last exactly ``b``."""
    step = (b - a) / (n - 1)
    if step == 0:
        return [i / (n - 1) * (b - a) + a for i in range(n - 1)] + [b]
    return [i * step + a for i in range(n - 1)] + [b]


def _circle_params(c: BRepAdaptor_Curve) -> tuple[Any, ...]:
    """A circular arc edge's centre ``(2,)``, axes X, Y ``(2,)``, radius and parameter range (read once)."""
    circ = c.Circle()
    pos = circ.Position()
    o, xd, yd = pos.Location(), pos.XDirection(), pos.YDirection()
    centre = np.array([o.X(), o.Y()])
    X = np.array([xd.X(), xd.Y()])
    Y = np.array([yd.X(), yd.Y()])
    return centre, X, Y, circ.Radius(), c.FirstParameter(), c.LastParameter()


def _project_circle(
    c: BRepAdaptor_Curve, p: NDArray[np.float64], a0: NDArray[np.float64], a1: NDArray[np.float64],
    params: tuple[Any, ...] | None = None,
) -> NDArray[np.float64]:
    """Closest points ``(n, 2)`` of ``p`` ``(n, 2)`` on a circular arc edge (clamped to its ends a0, a1);
    ``params``: its :func:`_circle_params` when the caller has them."""
    centre, X, Y, R, u0, u1 = _circle_params(c) if params is None else params
    d = p - centre
    u = np.arctan2(d @ Y, d @ X)
    u = u0 + np.mod(u - u0, 2.0 * math.pi)  # in [u0, u0 + 2 pi)
    q = centre + R * (np.cos(u)[:, None] * X + np.sin(u)[:, None] * Y)
    outside = u > u1
    if outside.any():
        po = p[outside]
        d0 = np.sum((po - a0) ** 2, axis=1)
        d1 = np.sum((po - a1) ** 2, axis=1)
        q[outside] = np.where((d0 <= d1)[:, None], a0, a1)
    return q


_CLOSED_FORMS_TOGETHER = 4
"""Straight / circular groups in one :meth:`HetObject.project` call from which their closed forms run on
all their points at once (fewer: curve by curve; the same bits either way)."""


def _point_seg(px: NDArray[np.float64], py: NDArray[np.float64], ax: NDArray[np.float64], ay: NDArray[np.float64],
               bx: NDArray[np.float64], by: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distances ``(n,)`` of points ``(px, py)`` to the segments ``(ax, ay)-(bx, by)``, elementwise."""
    dx, dy = bx - ax, by - ay
    qx, qy = px - ax, py - ay
    t = np.clip((qx * dx + qy * dy) / np.maximum(dx * dx + dy * dy, 1e-300), 0.0, 1.0)
    return np.hypot(qx - t * dx, qy - t * dy)


def _by_level(B: list[tuple[float, ...]], idx: list[int]) -> list[list[int]]:
    """The indices ``idx`` of boxes ``B`` grouped by level (their side a power of 2 of the largest one),
    each group in order, the groups in the order of their first box (:meth:`HetObject.box_cells_many`'s
    Splitter takes one level at a time: its tolerances follow the largest side)."""
    if not idx:
        return []
    w = [max(B[i][2] - B[i][0], B[i][3] - B[i][1]) for i in idx]
    top = max(w)
    groups: dict[int, list[int]] = {}
    for i, wi in zip(idx, w):
        groups.setdefault(round(math.log2(top / wi)) if wi > 0 else -1, []).append(i)
    return list(groups.values())


def _eval(c: BRepAdaptor_Curve, us: np.ndarray) -> np.ndarray:
    """Points ``(n, 2)`` of curve ``c`` at parameters ``us`` ``(n,)``."""
    return np.array([(p.X(), p.Y()) for p in map(c.Value, us.tolist())], dtype=float).reshape(-1, 2)


class HetObject:
    """An evaluated heterogeneous object (implements ``meshing.protocol.MeshableModel``).

    Built by :func:`features.hft.Model` / ``Node.evaluate``; not normally constructed directly.
    ``regions`` are OCCT faces sharing their common edges (one compound); ``functions[r]`` is region
    ``r``'s material function; ``named_source_edges`` maps edge names to the user's edges, matched to the
    final edges by geometry.
    """

    def __init__(
        self,
        regions: Sequence[TopoDS_Face],
        functions: Sequence[Any],
        region_names: Sequence[str],
        materials: Sequence[Any],
        named_source_edges: Mapping[str, Sequence[TopoDS_Edge]] | None = None,
        name: str = "model",
        description: str = "",
        cells: str = "assembled",
    ) -> None:
        if not (len(regions) == len(functions) == len(region_names)) or not regions:
            raise ModelError(f"model {name!r}: needs as many functions and names as regions (at least one)")
        if cells not in CELL_METHODS:
            raise ModelError(f"model {name!r}: cells must be one of {CELL_METHODS}, got {cells!r}")
        self.cells = cells
        """How cut boxes get their cells: ``"assembled"`` (:mod:`features.cells`: the region edges cut at
        their crossings with the box sides and closed along them, no Boolean; degenerate boxes by the
        Splitter) or ``"splitter"`` (one OCCT Splitter of the regions by the box sides per call, the
        paper-faithful reference)."""
        self.cell_fallbacks: dict[str, int] = {}
        """Boxes the assembled cells left to the Splitter, by reason (see :mod:`features.cells`)."""
        self._assembler: Any = None
        self.name = name
        self.description = description
        self._regions = tuple(regions)
        self._functions = tuple(functions)
        self._region_names = tuple(region_names)
        self._materials = tuple(materials)
        self._compound = _compound(list(self._regions))
        self._bounds = shape_bounds(self._compound)
        xmin, ymin, xmax, ymax = self._bounds
        size = max(xmax - xmin, ymax - ymin)
        if size < MIN_SIZE:
            raise ModelError(
                f"model {name!r}: its size {size:.3g} is below {MIN_SIZE:g}, too small for OpenCASCADE, whose "
                f"absolute precision is {Precision.Confusion_s():g}: scale the model up (e.g. work in "
                "micrometres instead of millimetres)"
            )
        self._tol = Tolerances(size=size)
        self._check_chord = _CHECK_REL * self._tol.size
        self._check_polys: dict[tuple[int, bool], Any] = {}
        self._check_tiles: dict[tuple[int, int, int], Any] = {}
        self.kernel_fallbacks: list[tuple[int, tuple[float, float, float, float]]] = []
        """(region, box) of every box whose OCCT Common had to be replaced by polygon cells."""
        self._region_bounds = tuple(shape_bounds(f) for f in self._regions)
        self._curve_images: dict[int, Any] = {}
        """numpy images of the B-spline curves of the cell faces (features.geometry.curve_image)."""
        self._region_areas = tuple(face_area(f, self._curve_images) for f in self._regions)
        self._area: float | None = None  # area(), computed on first use

        # unique edges of the compound: curve id = map index - 1
        emap = IndexedMapOfShape()
        TopExp.MapShapes_s(self._compound, TopAbs_EDGE, emap)
        self._edge_map = emap
        self._edges = tuple(
            to_edge(emap.FindKey(i).Oriented(TopAbs_FORWARD)) for i in range(1, emap.Extent() + 1)
        )
        left = [-1] * len(self._edges)
        right = [-1] * len(self._edges)
        for r, face in enumerate(self._regions):
            exp = TopExp_Explorer(face, TopAbs_EDGE)
            while exp.More():
                e = exp.Current()
                k = emap.FindIndex(e) - 1
                if e.Orientation() == TopAbs_FORWARD:
                    left[k] = r
                elif e.Orientation() == TopAbs_REVERSED:
                    right[k] = r
                exp.Next()
        self._edge_regions = tuple(zip(left, right))
        self._adaptors = tuple(BRepAdaptor_Curve(e) for e in self._edges)
        self._straight = tuple(a.GetType() == GeomAbs_Line for a in self._adaptors)
        ends = []
        for e in self._edges:
            v0 = BRep_Tool.Pnt_s(TopExp.FirstVertex_s(e, True))
            v1 = BRep_Tool.Pnt_s(TopExp.LastVertex_s(e, True))
            ends.append(((v0.X(), v0.Y()), (v1.X(), v1.Y())))
        self._ends = tuple(ends)
        vmap = IndexedMapOfShape()
        TopExp.MapShapes_s(self._compound, TopAbs_VERTEX, vmap)
        self._vertices = np.array(
            [(lambda p: (p.X(), p.Y()))(BRep_Tool.Pnt_s(to_vertex(vmap.FindKey(i))))
             for i in range(1, vmap.Extent() + 1)],
            dtype=float,
        ).reshape(-1, 2)

        # named edges -> curve ids (geometric match of the final edges on the user's edges)
        tol = max(self._tol.geometry * 10, 1e-9)
        names_of: list[list[str]] = [[] for _ in self._edges]
        self._named: dict[str, tuple[int, ...]] = {}
        for ename in sorted(named_source_edges or {}):
            ids = []
            for src in (named_source_edges or {})[ename]:
                sb = shape_bounds(src)
                for k, e in enumerate(self._edges):
                    eb = shape_bounds(e)
                    if (eb[0] > sb[2] + tol or eb[2] < sb[0] - tol or eb[1] > sb[3] + tol
                            or eb[3] < sb[1] - tol):
                        continue
                    if e.IsSame(src) or edge_lies_on(e, src, tol):
                        if k not in ids:
                            ids.append(k)
            ids.sort()
            self._named[ename] = tuple(ids)
            for k in ids:
                names_of[k].append(ename)
            if not ids:
                log.warning("model %r: named edge %r does not survive in the evaluated object", name, ename)
        self._edge_names = tuple(tuple(n) for n in names_of)

        self._disc_cache: dict[tuple[float, float], Discretisation] = {}
        self._exact_projection = False  # True: Extrema for circles too (the reference path of the tests)
        self.split_boxes = True
        """``box_cells_many`` by one OCCT Splitter of the regions by the box sides (False: one Common per
        region with all the box faces, the reference path of the tests)."""
        self._cell_cache: dict[tuple[float, ...], dict[int, list[TopoDS_Face]]] | None = None
        """Inside :meth:`cell_cache`: the faces of every box split so far, by box (else None)."""
        self._classifiers: dict[int, Any] = {}
        self._fine: Any = None
        self._fine_segs: NDArray[np.float64] | None = None  # (s, 2, 2) the fine segments' ends
        self._seed_polys: dict[int, Any] = {}  # curve id -> (params, points, k-d tree) for project()
        self._proj_images: dict[int, tuple[Any, bool]] = {}  # curve id -> (polynomial image or None, wraps)
        self._proj_data: dict[int, tuple[int, Any, Any, Any]] = {}  # curve id -> _projection_data
        self._cf_tables: tuple[NDArray[Any], ...] | None = None  # _closed_form_tables
        self._proj_ranges: dict[int, tuple[float, float]] = {}  # curve id -> its parameter range
        self.numpy_projection = True
        """:meth:`project` on polynomial B-spline / Bezier edges by Newton on their numpy image (False:
        Newton in OCCT, ``Extrema_LocateExtPC``, the reference path of the tests)."""

    # ------------------------------------------------------------------------------------------------
    # properties

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the object."""
        return self._bounds

    @property
    def tolerances(self) -> Tolerances:
        return self._tol

    @property
    def n_materials(self) -> int:
        return len(self._materials)

    @property
    def n_regions(self) -> int:
        return len(self._regions)

    @property
    def region_names(self) -> tuple[str, ...]:
        return self._region_names

    @property
    def material_names(self) -> tuple[str, ...]:
        return tuple(str(getattr(m, "name", m)) for m in self._materials)

    @property
    def materials(self) -> tuple[Any, ...]:
        return self._materials

    @property
    def regions(self) -> tuple[TopoDS_Face, ...]:
        """The region faces (they share their common edges; see :attr:`compound`)."""
        return self._regions

    @property
    def compound(self) -> Any:
        """All regions in one ``TopoDS_Compound`` (TopExp.MapShapes gives each shared edge once)."""
        return self._compound

    @property
    def region_functions(self) -> tuple[Any, ...]:
        return self._functions

    @property
    def region_areas(self) -> tuple[float, ...]:
        return self._region_areas

    @property
    def named_edges(self) -> dict[str, tuple[int, ...]]:
        """Edge name -> curve ids (indices into ``discretise(...).curves``)."""
        return dict(self._named)

    @property
    def edges(self) -> tuple[TopoDS_Edge, ...]:
        """The unique boundary edges, indexed by curve id (FORWARD orientation)."""
        return self._edges

    @property
    def edge_regions(self) -> tuple[tuple[int, int], ...]:
        """``(left, right)`` region of each curve id (-1 outside)."""
        return self._edge_regions

    def area(self) -> float:
        """Exact (GProp) area of the whole object (computed once: the regions never change; GProp costs
        ~9 ms on the turbine blade, and every build_quadtree asks)."""
        if self._area is None:
            self._area = face_area(self._compound)
        return self._area

    def edge_curves_for_name(self, name: str) -> tuple[int, ...]:
        """Curve ids of the edges named ``name``; unknown name -> ModelError listing the known ones."""
        if name not in self._named:
            raise ModelError(
                f"model {self.name!r}: no edge named {name!r}; known edge names: {sorted(self._named)}"
            )
        return self._named[name]

    def summary(self) -> str:
        """A human-readable description (used by ``hetcad info``)."""
        xmin, ymin, xmax, ymax = self._bounds
        lines = [f"model {self.name!r}: {self.n_regions} region(s), {self.n_materials} material(s)"]
        lines.append(f"  bounds: x [{xmin:.6g}, {xmax:.6g}], y [{ymin:.6g}, {ymax:.6g}]")
        lines.append(f"  area: {self.area():.9g}")
        lines.append("  materials:")
        for i, m in enumerate(self.material_names):
            lines.append(f"    {i}: {m}")
        lines.append("  regions:")
        for r, (n, a) in enumerate(zip(self._region_names, self._region_areas)):
            fn = self._functions[r]
            desc = fn.describe() if hasattr(fn, "describe") else type(fn).__name__
            lines.append(f"    {r}: {n}  area {a:.9g}  {desc}")
        lines.append(f"  edges: {len(self._edges)} ({sum(self._straight)} straight)")
        if self._named:
            lines.append("  named edges:")
            for n, ids in self._named.items():
                lines.append(f"    {n}: curves {list(ids)}")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"HetObject({self.name!r}, regions={list(self._region_names)}, materials={list(self.material_names)})"

    # ------------------------------------------------------------------------------------------------
    # compositions and point location

    def compositions(
        self, points: NDArray[np.float64], regions: NDArray[np.int64] | None = None
    ) -> NDArray[np.float64]:
        """Compositions ``(n, k)`` at ``points`` ``(n, 2)``; NaN rows outside (see the protocol)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        reg = self.regions_of(pts) if regions is None else np.asarray(regions, dtype=np.int64).reshape(-1)
        if reg.shape[0] != pts.shape[0]:
            raise ModelError(f"compositions: {pts.shape[0]} points but {reg.shape[0]} regions")
        out = np.empty((pts.shape[0], self.n_materials))  # NaN rows outside: set chunk by chunk below
        if reg.size and int(reg.max()) >= self.n_regions:
            bad = int(reg[reg >= self.n_regions].min())
            raise ModelError(f"compositions: region index {bad} out of range 0..{self.n_regions - 1}")
        size = self._tol.size
        n_mat = self.n_materials
        # in chunks of _COMPOSITION_CHUNK points: the functions are pointwise, and chunks that fit in the
        # cache are several times faster than one pass over millions of points (same values, bit for bit)
        for s in range(0, pts.shape[0], _COMPOSITION_CHUNK):
            p = pts[s : s + _COMPOSITION_CHUNK]
            rg = reg[s : s + _COMPOSITION_CHUNK]
            o = out[s : s + _COMPOSITION_CHUNK]
            r0 = int(rg[0])
            if r0 >= 0 and (rg == r0).all():  # one region: no masks, no copies
                o[:] = self._functions[r0].compositions(p, scale=size)
                continue
            # several regions: the points by region with one stable sort (outside first), each region's
            # function on its points in their order (the rows a mask ``rg == r`` would give, the same
            # bits), one gather and one gather back by the inverse permutation (``take`` along axis 0:
            # numpy's 2-D fancy indexing and masks, read or write, cost several times more)
            key = np.maximum(rg, -1) + 1
            key = key.astype(np.uint8 if self.n_regions < 255 else np.int64)
            order = np.argsort(key, kind="stable")  # radix sort for small keys
            bounds = np.cumsum(np.bincount(key, minlength=self.n_regions + 1)).tolist()
            ps = p.take(order, axis=0)
            res = np.empty((len(ps), n_mat))
            res[: bounds[0]] = np.nan
            for r in range(self.n_regions):
                a, b = bounds[r], bounds[r + 1]
                if b > a:
                    res[a:b] = self._functions[r].compositions(ps[a:b], scale=size)
            inv = np.empty_like(order)
            inv[order] = np.arange(len(order))
            res.take(inv, axis=0, out=o)
        return out

    def _fine_data(self) -> Any:
        """Shapely image of the regions on a fine discretisation (built once)."""
        if self._fine is None:
            delta = self._tol.size * 2e-5
            disc = self.discretise(delta, math.inf)
            polys = []
            for rings in disc.region_rings:
                poly = shapely.Polygon(rings[0], [r for r in rings[1:]])
                shapely.prepare(poly)
                polys.append(poly)
            segs = []
            seg_straight = []
            for k, c in enumerate(disc.curves):
                p = c.points
                segs.append(np.stack([p[:-1], p[1:]], axis=1))
                seg_straight.append(np.full(len(p) - 1, self._straight[k]))
            seg = np.concatenate(segs, axis=0)
            lines = shapely.linestrings(seg)
            tree = shapely.STRtree(lines)
            self._fine = (delta, polys, tree, np.concatenate(seg_straight))
        return self._fine

    def _classifier(self, r: int) -> tuple[Any, tuple[float, ...]]:
        if r not in self._classifiers:
            face = self._regions[r]
            pos = BRepAdaptor_Surface(face, False).Plane().Position()
            o, xd, yd = pos.Location(), pos.XDirection(), pos.YDirection()
            frame = (o.X(), o.Y(), xd.X(), xd.Y(), yd.X(), yd.Y())
            self._classifiers[r] = (IntTools_FClass2d(face, self._tol.geometry), frame)
        return self._classifiers[r]

    def _exact_region(self, x: float, y: float) -> int:
        g = self._tol.geometry
        for r, b in enumerate(self._region_bounds):
            if x < b[0] - g or x > b[2] + g or y < b[1] - g or y > b[3] + g:
                continue
            cls, (ox, oy, xx, xy, yx, yy) = self._classifier(r)
            u = (x - ox) * xx + (y - oy) * xy
            v = (x - ox) * yx + (y - oy) * yy
            if cls.Perform(gp_Pnt2d(u, v)) in (TopAbs_IN, TopAbs_ON):
                return r
        return -1

    def regions_of(self, points: NDArray[np.float64]) -> NDArray[np.int64]:
        """Region ``(n,)`` of each point ``(n, 2)``, -1 outside; on an interface the lowest index.

        Shapely point-in-polygon on a fine discretisation; points within a band of the boundary are
        settled exactly by OCCT (``IntTools_FClass2d``, a few microseconds each).
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        out = self._polygon_regions(pts)
        if pts.shape[0] == 0:
            return out
        delta, _polys, tree, _straight = self._fine_data()
        band = 2.0 * delta + 10 * self._tol.geometry
        near = tree.query(shapely.points(pts), predicate="dwithin", distance=band)
        for i in np.unique(near[0]):
            out[i] = self._exact_region(float(pts[i, 0]), float(pts[i, 1]))
        return out

    def _polygon_regions(self, pts: NDArray[np.float64]) -> NDArray[np.int64]:
        """Region ``(n,)`` of each point ``(n, 2)`` by the fine polygons alone (:meth:`regions_of` without
        its exact band: right for the points farther than the band from every boundary segment)."""
        out = np.full(pts.shape[0], -1, dtype=np.int64)
        if pts.shape[0] == 0:
            return out
        _delta, polys, _tree, _straight = self._fine_data()
        x, y = pts[:, 0], pts[:, 1]
        for r, poly in enumerate(polys):
            free = out < 0
            if not free.any():
                break
            hit = np.zeros_like(free)
            hit[free] = shapely.contains_xy(poly, x[free], y[free])
            out[hit] = r
        return out

    # ------------------------------------------------------------------------------------------------
    # boxes

    def _candidates(self, box: Sequence[float]) -> list[int]:
        x0, y0, x1, y1 = box
        g = self._tol.geometry
        return [
            r for r, b in enumerate(self._region_bounds)
            if b[0] < x1 - g and b[2] > x0 + g and b[1] < y1 - g and b[3] > y0 + g
        ]

    def _common_in_box(self, box_face: TopoDS_Face, box: Sequence[float], r: int) -> list[TopoDS_Face]:
        """``_common_faces`` with the box named in any failure (so a kernel failure says where)."""
        try:
            return self._common_faces(box_face, r)
        except ModelError as exc:
            x0, y0, x1, y1 = box
            raise ModelError(f"{exc} (box [{x0:.9g}, {y0:.9g}, {x1:.9g}, {y1:.9g}])") from exc

    def _common_faces(self, box_face: TopoDS_Face, r: int) -> list[TopoDS_Face]:
        op = BRepAlgoAPI_Common()
        op.SetArguments(list_of_shapes([box_face]))
        op.SetTools(list_of_shapes([self._regions[r]]))
        op.SetRunParallel(False)
        op.SetUseOBB(True)
        op.Build()
        if not op.IsDone():
            raise ModelError(f"model {self.name!r}: OCCT Common of a box with region {r} failed")
        out = []
        exp = TopExp_Explorer(op.Shape(), TopAbs_FACE)
        while exp.More():
            out.append(to_face(exp.Current()))
            exp.Next()
        return out

    def _exact_box_state(self, box: Sequence[float]) -> tuple[int, int]:
        x0, y0, x1, y1 = box
        full = (x1 - x0) * (y1 - y0)
        bf = _box_face(box)
        tiny = self._tol.area
        found = []
        for r in self._candidates(box):
            a = sum(face_area(f, self._curve_images) for f in self._common_in_box(bf, box, r))
            if a > tiny:
                found.append((r, a))
        if not found:
            return OUTSIDE, -1
        if len(found) == 1 and abs(found[0][1] - full) <= max(tiny, 1e-9 * full):
            return INSIDE, found[0][0]
        return CUT, -1

    def _exact_box_states_split(self, boxes: NDArray[np.float64]) -> list[tuple[int, int]] | None:
        """:meth:`_exact_box_state` of every box ``(m, 4)`` from one Splitter (:meth:`_split_many`) instead
        of one Common per box and candidate region; ``None`` when the Splitter does not apply (overlapping
        boxes) or fails."""
        B = [tuple(float(v) for v in x) for x in boxes]
        cands = [self._candidates(x) for x in B]
        areas: list[dict[int, float] | None] = [None] * len(B)
        if self.cells == "assembled":  # the assembled cells' areas (no Boolean); the Splitter for the rest
            for i, cells in enumerate(self._assembled(B, cands, rings=False)):
                if cells is not None:
                    d: dict[int, float] = {}
                    for cl in cells:
                        d[cl.region] = d.get(cl.region, 0.0) + cl.area
                    areas[i] = d
        todo = [i for i, a in enumerate(areas) if a is None]
        per = None
        if todo and self.split_boxes and len(todo) >= 4:
            per = self._split_many([B[i] for i in todo], [cands[i] for i in todo])
            if per is None:
                return None
        for k, i in enumerate(todo):
            if per is None:
                faces = {r: self._common_in_box(_box_face(B[i]), B[i], r) for r in cands[i]}
            else:
                faces = per[k]
            areas[i] = {r: sum(face_area(f, self._curve_images) for f in faces.get(r, [])) for r in cands[i]}
        tiny = self._tol.area
        out = []
        for (x0, y0, x1, y1), c, ar in zip(B, cands, areas):
            full = (x1 - x0) * (y1 - y0)
            found = []
            for r in c:
                a = ar.get(r, 0.0)  # type: ignore[union-attr]
                if a > tiny:
                    found.append((r, a))
            if not found:
                out.append((OUTSIDE, -1))
            elif len(found) == 1 and abs(found[0][1] - full) <= max(tiny, 1e-9 * full):
                out.append((INSIDE, found[0][0]))
            else:
                out.append((CUT, -1))
        return out

    def _polygon_box_state(
        self, b: NDArray[np.float64], geoms: NDArray[Any], polys: list[Any]
    ) -> tuple[NDArray[np.int8], NDArray[np.int64]]:
        """Exact state of boxes whose nearby boundary is straight (exact polygon edges), with shapely."""
        full = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
        tiny = self._tol.area
        areas = np.stack([_box_areas_in(geoms, full, p) for p in polys], axis=1)  # (f, R)
        hit = areas > tiny
        nhit = hit.sum(axis=1)
        state = np.full(len(b), CUT, dtype=np.int8)
        region = np.full(len(b), -1, dtype=np.int64)
        state[nhit == 0] = OUTSIDE
        one = nhit == 1
        r1 = np.argmax(hit, axis=1)
        a1 = areas[np.arange(len(b)), r1]
        inside = one & (np.abs(a1 - full) <= np.maximum(tiny, 1e-9 * full))
        state[inside] = INSIDE
        region[inside] = r1[inside]
        return state, region

    def classify_boxes(self, boxes: NDArray[np.float64]) -> tuple[NDArray[np.int8], NDArray[np.int64]]:
        """``state`` ``(m,)`` (BoxState values) and ``region`` ``(m,)`` of boxes ``(m, 4)``.

        Conservative and exact: boxes farther than the discretisation deflection from every boundary
        segment are classified by their centre; boxes whose interior, shrunk by that margin, is crossed
        by a segment are CUT; the rest (a boundary on or tangent to a side, through a corner) pay for an
        OCCT Common with the candidate regions.
        """
        return self._classify(boxes, False)

    def inside_boxes(self, boxes: NDArray[np.float64]) -> NDArray[np.bool_]:
        """``(m,)`` whether each box ``(m, 4)`` is INSIDE one region: ``classify_boxes(boxes)[0] ==
        INSIDE``, the same answers (the quadtree's contact test asks only this, of grown boxes). A
        doubtful box (near a boundary, not surely cut) with a side in the void is settled without its
        overlay or Common: a side at distance ``d`` from every boundary segment, its midpoint outside
        every region, bounds a strip of the box of width ``d`` (less the fine discretisation's band where
        a curve is near) outside every region; when that strip's area exceeds twice the area tolerance
        (and ``2e-9`` of the box's area) no region can hold the box within them (:meth:`_void_side`)."""
        return self._classify(boxes, True)[0] == INSIDE

    def _void_side(self, b: NDArray[np.float64], curved: NDArray[np.bool_], pairs: NDArray[np.int64],
                   margin: float) -> NDArray[np.bool_]:
        """``(f,)`` whether box ``b[i]`` ``(f, 4)`` has a side whose strip (see :meth:`inside_boxes`) is
        certainly outside every region by more than twice the tolerances of the INSIDE test
        (``curved[i]``: a curved segment is near the box, where the fine polygons are exact only to
        their band). ``pairs`` ``(2, q)``: (box, fine segment) within ``margin`` of the box (the others
        are farther: a side's distance is taken as at most ``margin``)."""
        delta, _polys, tree, _straight = self._fine_data()
        if self._fine_segs is None:
            self._fine_segs = shapely.get_coordinates(tree.geometries).reshape(-1, 2, 2)
        band = 2.0 * delta + 10 * self._tol.geometry
        x0, y0, x1, y1 = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
        W, H = x1 - x0, y1 - y0
        d = np.full((len(b), 4), np.inf)  # sides: bottom, right, top, left
        bi, si = pairs
        if len(bi):
            S = self._fine_segs[si]
            px, py, qx, qy = S[:, 0, 0], S[:, 0, 1], S[:, 1, 0], S[:, 1, 1]
            for k in range(4):
                horizontal = k in (0, 2)
                c = (y0, x1, y1, x0)[k][bi]  # the side's line (y = c or x = c)
                lo = (x0, y0, x0, y0)[k][bi]  # its extent along the line
                hi = (x1, y1, x1, y1)[k][bi]
                # in the side's frame: u along it, v across (v = 0 on the side)
                pu, pv, qu, qv = (px, py - c, qx, qy - c) if horizontal else (py, px - c, qy, qx - c)
                # a segment reaching the side's line within its extent may meet it: distance 0 (the signs
                # of the differences are exact; the extents compared exactly: never missed)
                meet = (np.sign(pv) != np.sign(qv)) | (pv == 0) | (qv == 0)
                meet &= (np.minimum(pu, qu) <= hi) & (np.maximum(pu, qu) >= lo)
                # else the segments are disjoint: the least of the four end point distances
                du, dv = qu - pu, qv - pv
                ll = np.maximum(du * du + dv * dv, 1e-300)
                e1 = np.hypot(np.clip(pu, lo, hi) - pu, pv)
                e2 = np.hypot(np.clip(qu, lo, hi) - qu, qv)
                t = np.clip(((lo - pu) * du + (0.0 - pv) * dv) / ll, 0.0, 1.0)
                e3 = np.hypot(pu + t * du - lo, pv + t * dv)
                t = np.clip(((hi - pu) * du + (0.0 - pv) * dv) / ll, 0.0, 1.0)
                e4 = np.hypot(pu + t * du - hi, pv + t * dv)
                dist = np.where(meet, 0.0, np.minimum(np.minimum(e1, e2), np.minimum(e3, e4)))
                np.minimum.at(d[:, k], bi, dist)
        # (the segments not within margin of the box are farther than margin (>= band) from its sides)
        farther = d > band  # the side is farther than the band from every segment
        d = np.minimum(d, float(margin))  # a lower bound of the side's distance
        L = np.column_stack([W, H, W, H])
        across = np.column_stack([H, W, H, W])
        g10 = 10 * self._tol.geometry
        # the strip: the side's distance less how far the true boundary may lie from the fine segments
        # (the deflection where a curve is near; the straight edges are exact)
        width = np.minimum(d - np.where(curved, delta + g10, g10)[:, None], across)
        full = W * H
        big = width * L > 2.0 * np.maximum(self._tol.area, 1e-9 * full)[:, None]
        # the midpoint farther than the band from every segment (the fine polygons settle it), or near
        # straight edges only (exact polygons) farther than 10 x the geometric tolerance
        big &= np.where(curved[:, None], farther, d > g10)
        big &= width > 100 * self._tol.geometry  # (a strip far wider than the kernel's fuzzy tolerance)
        out = np.zeros(len(b), dtype=bool)
        fi, sk = np.nonzero(big)
        if len(fi):
            mx = np.where(sk == 1, x1[fi], np.where(sk == 3, x0[fi], 0.5 * (x0[fi] + x1[fi])))
            my = np.where(sk == 0, y0[fi], np.where(sk == 2, y1[fi], 0.5 * (y0[fi] + y1[fi])))
            void = self._polygon_regions(np.column_stack([mx, my])) < 0
            out[fi[void]] = True
        return out

    def _dwithin_pairs(self, b: NDArray[np.float64], geoms: NDArray[Any], margin: float) -> NDArray[np.int64]:
        """``(2, q)`` the (box, fine segment) pairs of boxes ``b`` ``(m, 4)`` (``geoms`` their shapely boxes)
        within ``margin`` of each other: the pairs, in the order, of the fine STRtree's
        ``query(geoms, predicate="dwithin", distance=margin)``. From ``_DWITHIN_BATCH`` boxes on, from its
        envelope query of the boxes grown by ``margin`` instead (the same candidates: the same envelopes),
        GEOS's ``dwithin`` only for the candidates that no segment end settles (an end within
        ``margin (1 - 1e-7)`` of the box: surely within). Measured on the quadtree and balancing's
        classify calls (best of 7): turbine blade (4, 0.5) 5.9 -> 4.2 ms, fibre cell (5, 0.1) 27.8 ->
        20.7 ms, the paper example and the plate with holes unchanged (settling the other candidates in
        numpy too, by the segments' crossings and the corners' distances, cost more than GEOS saved)."""
        _delta, _polys, tree, _straight = self._fine_data()
        if len(b) < _DWITHIN_BATCH:
            return tree.query(geoms, predicate="dwithin", distance=margin)
        if self._fine_segs is None:
            self._fine_segs = shapely.get_coordinates(tree.geometries).reshape(-1, 2, 2)
        cand = tree.query(shapely.box(b[:, 0] - margin, b[:, 1] - margin, b[:, 2] + margin, b[:, 3] + margin))
        bi, si = cand
        if bi.size == 0:
            return cand
        B = b[bi]
        S = self._fine_segs[si]
        near = np.zeros(bi.size, dtype=bool)
        for e in (0, 1):  # a segment end's distance to the box
            dx = np.maximum(np.maximum(B[:, 0] - S[:, e, 0], S[:, e, 0] - B[:, 2]), 0.0)
            dy = np.maximum(np.maximum(B[:, 1] - S[:, e, 1], S[:, e, 1] - B[:, 3]), 0.0)
            near |= np.hypot(dx, dy) < margin * (1.0 - 1e-7)
        rest = np.flatnonzero(~near)
        if rest.size:
            near[rest] = shapely.dwithin(geoms[bi[rest]], tree.geometries[si[rest]], margin)
        return cand[:, near]

    def _classify(self, boxes: NDArray[np.float64], inside_only: bool) -> tuple[NDArray[np.int8], NDArray[np.int64]]:
        """:meth:`classify_boxes`; with ``inside_only`` a box :meth:`_void_side` settles is reported CUT
        (only whether it is INSIDE is meant: it may be OUTSIDE)."""
        b = np.asarray(boxes, dtype=float).reshape(-1, 4)
        m = b.shape[0]
        bad = ~((b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1]))
        if bad.any():
            i = int(np.argmax(bad))
            raise ModelError(f"classify_boxes: box {i} {b[i].tolist()} is empty (need x0 < x1 and y0 < y1)")
        state = np.full(m, OUTSIDE, dtype=np.int8)
        region = np.full(m, -1, dtype=np.int64)
        if m == 0:
            return state, region
        delta, polys, tree, seg_straight = self._fine_data()
        margin = 2.0 * delta + 10 * self._tol.geometry
        geoms = shapely.box(b[:, 0], b[:, 1], b[:, 2], b[:, 3])
        near_pairs = self._dwithin_pairs(b, geoms, margin)
        near = np.zeros(m, dtype=bool)
        near[near_pairs[0]] = True
        far = np.nonzero(~near)[0]
        if far.size:
            # a far box is farther than margin (regions_of's band) from every segment, and so is its
            # centre: no centre is in the band, the polygons alone settle them (skipping the band query
            # of regions_of, whose shapely points cost ~10 ms of the paper example's ~90 ms quadtree)
            centres = 0.5 * (b[far, :2] + b[far, 2:])
            rc = self._polygon_regions(centres)
            state[far] = np.where(rc >= 0, INSIDE, OUTSIDE)
            region[far] = rc
        cand = np.nonzero(near)[0]
        sure = np.zeros(m, dtype=bool)
        if cand.size:
            bc = b[cand]
            ok = ((bc[:, 2] - bc[:, 0]) > 2 * margin) & ((bc[:, 3] - bc[:, 1]) > 2 * margin)
            idx = cand[ok]
            if idx.size:
                shrunk = shapely.box(b[idx, 0] + margin, b[idx, 1] + margin, b[idx, 2] - margin, b[idx, 3] - margin)
                hits = tree.query(shrunk, predicate="intersects")
                sure[idx[np.unique(hits[0])]] = True
        state[sure] = CUT
        doubtful = near & ~sure
        # doubtful boxes near straight edges only: the polygons are exact there, shapely decides exactly
        curved_near = np.zeros(m, dtype=bool)
        curved_near[near_pairs[0][~seg_straight[near_pairs[1]]]] = True
        if inside_only and doubtful.any():
            dl = np.flatnonzero(doubtful)
            pos = np.full(m, -1, dtype=np.int64)
            pos[dl] = np.arange(len(dl))
            sel = pos[near_pairs[0]] >= 0
            pairs = np.stack([pos[near_pairs[0][sel]], near_pairs[1][sel]])
            vs = dl[self._void_side(b[dl], curved_near[dl], pairs, margin)]
            state[vs] = CUT  # not INSIDE (see inside_boxes)
            doubtful[vs] = False
        flat = np.nonzero(doubtful & ~curved_near)[0]
        if flat.size:
            fs, fr = self._polygon_box_state(b[flat], geoms[flat], polys)
            state[flat] = fs
            region[flat] = fr
        occt = np.nonzero(doubtful & curved_near)[0]
        split = (self._exact_box_states_split(b[occt])
                 if (self.cells == "assembled" and occt.size) or (self.split_boxes and occt.size >= 4) else None)
        for k, i in enumerate(occt):
            s, r = split[k] if split is not None else self._exact_box_state(tuple(float(v) for v in b[i]))
            state[i] = s
            region[i] = r
        log.debug("classify_boxes: %d boxes, %d far, %d surely cut, %d by exact polygons, %d by OCCT", m,
                  far.size, int(sure.sum()), flat.size, occt.size)
        return state, region

    def _face_cell(self, face: TopoDS_Face, deflection: float) -> tuple[float, tuple[NDArray[np.float64], ...]]:
        """The exact area and the rings of a cell face from one walk of its wires (the outer wire first,
        each in connection order, ``BRepTools_WireExplorer``), one curve adaptor per edge for both.

        Rings: each edge's points as the face orients it (a line's start only: its end is the next
        edge's start; a curved edge discretised with ``deflection``, :func:`_curve_params`), consecutive
        points closer than ``tolerances.merge`` merged, exterior CCW, holes CW, ``(p, 2)`` each.
        Area: Green's theorem (:func:`features.geometry.edge_green`, the closed forms and spline quadrature
        of :func:`features.geometry.face_area`) summed over the same walk about its first edge's start,
        when every edge is a line, an arc or an imageable spline, the walk met every edge of every wire
        and the edges close up (:func:`features.geometry.loops_close`); else
        :func:`features.geometry.face_area` (GProp for other curves and gaps). Measured on the paper
        example's 210 level-7 cells: 0.09 ms per face for what took 0.11 ms in two walks."""
        outer = BRepTools.OuterWire_s(face)
        wires = [outer] if face.NbChildren() == 1 else [outer] + [w for w in face_wires(face) if not w.IsSame(outer)]
        merge = self._tol.merge
        images = self._curve_images
        rings = []
        chains: list[int] = []  # where each wire's edges begin in sx, ...
        total = 0.0
        ox = oy = 0.0
        sx: list[float] = []  # start and end points of the edges, as the face orients them
        sy: list[float] = []
        ex: list[float] = []
        ey: list[float] = []
        green = True  # Green's theorem applies so far
        for wi, w in enumerate(wires):
            pts: list[tuple[float, float]] = []
            n_walked = 0
            chains.append(len(sx))
            we = BRepTools_WireExplorer(w, face)
            while we.More():
                e = we.Current()
                we.Next()
                n_walked += 1
                c = BRepAdaptor_Curve(e)
                kind = c.GetType().value  # an int: comparing OCP's enums costs ~1 us each
                u0, u1 = c.FirstParameter(), c.LastParameter()
                pa, pb = c.Value(u0), c.Value(u1)
                ax, ay, bx, by = pa.X(), pa.Y(), pb.X(), pb.Y()
                rev = e.Orientation().value == _REVERSED  # ints: comparing OCP's enums costs ~0.5 us more
                if green:
                    if not sx:
                        ox, oy = ax, ay  # no cancellation for small far faces
                    if kind == _LINE:  # edge_green's closed form, inline (the common case)
                        v = (ax - ox) * (by - oy) - (ay - oy) * (bx - ox)
                    else:
                        v = edge_green(e, c, kind, u0, u1, ax, ay, bx, by, ox, oy, images)
                    if v is None:
                        green = False
                    elif rev:
                        sx.append(bx)
                        sy.append(by)
                        ex.append(ax)
                        ey.append(ay)
                        total -= v
                    else:
                        sx.append(ax)
                        sy.append(ay)
                        ex.append(bx)
                        ey.append(by)
                        total += v
                if kind == _LINE:  # the start only: the end is the next edge's start
                    pts.append((bx, by) if rev else (ax, ay))
                    continue
                us = _curve_params(c, u0, u1, deflection, BRep_Tool.IsClosed_s(e))
                q = [g.Coord()[:2] for g in map(c.Value, us.tolist())]  # (the same floats as X(), Y())
                if rev:
                    q.reverse()
                q.pop()
                pts.extend(q)
            if n_walked != w.NbChildren():  # the explorer skipped edges: Green's sum would miss them
                green = False
            if not pts:
                continue
            # drop each point that repeats its predecessor, and a last point that repeats the first
            kept = [pts[0]] + [p for o, p in zip(pts, pts[1:]) if abs(p[0] - o[0]) > merge or abs(p[1] - o[1]) > merge]
            if len(kept) > 1 and abs(kept[-1][0] - kept[0][0]) <= merge and abs(kept[-1][1] - kept[0][1]) <= merge:
                kept.pop()
            ring = np.array(kept, dtype=float)
            # orientation from the sign of the shoelace sum (slices, not np.roll: a cell has few points)
            x, y = ring[:, 0], ring[:, 1]
            sa = float(x[:-1] @ y[1:] - x[1:] @ y[:-1]) + float(x[-1] * y[0] - x[0] * y[-1])
            if (wi == 0 and sa < 0) or (wi > 0 and sa > 0):
                ring = ring[::-1].copy()
            rings.append(ring)
        if green and sx and loops_close(sx, sy, ex, ey, chains):
            area = abs(0.5 * total)
        else:
            area = face_area(face, images)
        return area, tuple(rings)

    def box_cells(self, box: NDArray[np.float64]) -> list[Cell]:
        """Cells of box ``[x0, y0, x1, y1]``: OCCT Common of the box face with each candidate region
        (with ``cells="assembled"``, the default: :mod:`features.cells`, the Commons only if it cannot
        certify the box).

        Each cell: its region, its exact area (GProp) and its rings (exterior CCW, holes CW, ``(p, 2)``
        each, curved edges discretised with deflection 1e-3 of the box side). Cells with an area below
        ``tolerances.area`` are dropped.

        Every Common is checked against the region's fine polygonal image clipped to the box (shapely):
        OCCT's Boolean can return nothing for a box it should cut (seen at the seam of periodic B-spline
        faces). When the two areas disagree by more than the polygon's own error bound, the cells of that
        region in that box come from a finer polygon instead (chord error ``_FALLBACK_REL`` of the model
        size, so its area is within 1e-9 of the model's), and the box is recorded in
        ``kernel_fallbacks`` and logged.
        """
        bx = tuple(float(v) for v in np.asarray(box, dtype=float).reshape(4))
        if self.cells == "assembled":
            got = self._assembled([bx], [self._candidates(bx)])[0]
            if got is not None:
                return got
        bf = _box_face(bx)
        cells = []
        for r in self._candidates(bx):
            cells.extend(self._cells_of(bx, r, self._common_in_box(bf, bx, r)))
        return cells

    def box_cells_many(self, boxes: NDArray[np.float64]) -> list[list[Cell]]:
        """:meth:`box_cells` of every box ``(m, 4)`` (disjoint interiors; of several levels, the boxes of
        each level (side) go to the Splitter together, as one call per level), with ONE
        OCCT Common per region whose arguments are all the boxes that region may cut; each box's cells
        are the result faces its box face became (the Boolean's ``Modified`` history; the face itself when
        it lies inside). Same cells and the same polygon check as :meth:`box_cells` (measured 2.3x faster
        on the turbine blade's B-spline faces). If a batched Boolean fails, that region's boxes are done
        one by one, so a kernel failure still names its box. With ``split_boxes`` (the default) the faces
        come instead from ONE Splitter of all candidate regions by the box sides (:meth:`_split_many`,
        about 3x faster again); the Commons above are its fallback.

        With ``cells="assembled"`` (the default) the cells come from :mod:`features.cells` instead (no
        Boolean; the same cells, areas to ~1e-13 of the box area, and the same polygon check), and only
        the boxes it cannot certify go the way above (counted in ``cell_fallbacks``)."""
        B = [tuple(x) for x in np.asarray(boxes, dtype=float).reshape(-1, 4).tolist()]  # (plain floats)
        cands = [self._candidates(b) for b in B]
        if self.cells != "assembled":
            got: list[list[Cell] | None] = [None] * len(B)
            todo = list(range(len(B)))
        else:
            got = self._assembled(B, cands)  # (box by box: boxes of several levels are fine)
            todo = [i for i, g in enumerate(got) if g is None]
        for idx in _by_level(B, todo):
            for i, cells in zip(idx, self._splitter_cells([B[i] for i in idx], [cands[i] for i in idx])):
                got[i] = cells
        return got  # type: ignore[return-value]

    def cell_clearance(self, boxes: NDArray[np.float64], points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Which points of each box surely lie in one cell of it, without building the cells.

        ``boxes`` ``(m, 4)``, ``points`` ``(m, p, 2)`` (points of box ``i`` in ``points[i]``). Returns
        ``clearance`` ``(m, p)``: where ``clearance > 0``, the disc of that radius about the point meets
        no region boundary, and the point, if it lies in a region (:meth:`regions_of`), lies inside the
        closed polygon of the cell of that region that contains it (as :meth:`box_cells` /
        :meth:`box_cells_many` build and discretise it, whichever way: assembled, Splitter, finer
        polygon; so it is one of that cell's grid samples when it is one of the box's grid points). So
        two points of one box whose discs overlap (``|p - q| < c_p + c_q``) are in the same cell (the
        segment joining them lies in the box and crosses no boundary). Elsewhere 0 (not known: near a
        boundary, outside the closed box, or near a box side that a boundary comes near).

        How: a lower bound of each point's distance to the true boundaries is its distance to the fine
        segments (:meth:`_fine_data`; those within a quarter of the box side of the box, farther ones
        count as at that distance) less their band; ``clearance`` is that less a margin for the cells'
        own discretisation (deflection ``1e-3`` of the box side and the merge tolerance: 1 % of the side
        plus 10 merge tolerances). A point within the margin of a box side is used only when that whole
        side is farther than the margin from every boundary: then every cell polygon runs along it
        through vertices exactly on its line (box corners, the Splitter's side lines, the rectangle
        clip's points), so a point on it is on the polygon's boundary, which counts. A point whose disc
        (in the box: a quarter at least) holds no more than twice the area tolerance is not used (a
        cell below it is dropped)."""
        b = np.asarray(boxes, dtype=float).reshape(-1, 4)
        m = b.shape[0]
        P = np.asarray(points, dtype=float).reshape(m, -1, 2)
        p = P.shape[1]
        clear = np.zeros((m, p))
        if m == 0 or p == 0:
            return clear
        delta, _polys, tree, _straight = self._fine_data()
        if self._fine_segs is None:
            self._fine_segs = shapely.get_coordinates(tree.geometries).reshape(-1, 2, 2)
        x0, y0, x1, y1 = (b[:, k] for k in range(4))
        side = np.maximum(x1 - x0, y1 - y0)
        cap = 0.25 * side
        band = 2.0 * delta + 10 * self._tol.geometry
        margin = band + 0.01 * side + 10 * self._tol.merge
        x, y = P[:, :, 0], P[:, :, 1]
        inbox = (x >= x0[:, None]) & (x <= x1[:, None]) & (y >= y0[:, None]) & (y <= y1[:, None])
        raw = np.broadcast_to(cap[:, None], (m, p)).copy()
        sided = np.broadcast_to(cap[:, None], (m, 4)).copy()  # sides: bottom, right, top, left
        bi, si = tree.query(shapely.box(x0 - cap, y0 - cap, x1 + cap, y1 + cap), predicate="intersects")
        if len(bi):
            order = np.argsort(bi, kind="stable")
            bi, si = bi[order], si[order]
            S = self._fine_segs[si]
            ax, ay = S[:, 0, 0], S[:, 0, 1]
            dx, dy = S[:, 1, 0] - ax, S[:, 1, 1] - ay
            ll = np.maximum(dx * dx + dy * dy, 1e-300)
            starts = np.flatnonzero(np.r_[True, bi[1:] != bi[:-1]])
            rows = bi[starts]

            def seg_dist(qx: NDArray[np.float64], qy: NDArray[np.float64]) -> NDArray[np.float64]:
                # distances of points (pairs, k) to their pair's segment
                px, py = qx - ax[:, None], qy - ay[:, None]
                t = np.clip((px * dx[:, None] + py * dy[:, None]) / ll[:, None], 0.0, 1.0)
                return np.hypot(px - t * dx[:, None], py - t * dy[:, None])

            raw[rows] = np.minimum(raw[rows], np.minimum.reduceat(seg_dist(P[bi, :, 0], P[bi, :, 1]), starts, axis=0))
            # each side's distance: 0 where the segment crosses or touches it, else the least distance of
            # the four end points to the other segment
            X0, Y0, X1, Y1 = x0[bi], y0[bi], x1[bi], y1[bi]
            bx_, by_ = S[:, 1, 0], S[:, 1, 1]
            for k, (cx0, cy0, cx1, cy1) in enumerate(((X0, Y0, X1, Y0), (X1, Y0, X1, Y1), (X0, Y1, X1, Y1),
                                                       (X0, Y0, X0, Y1))):
                e = np.minimum(seg_dist(np.column_stack([cx0, cx1]), np.column_stack([cy0, cy1])).min(axis=1),
                               _point_seg(ax, ay, cx0, cy0, cx1, cy1))
                e = np.minimum(e, _point_seg(bx_, by_, cx0, cy0, cx1, cy1))
                if k in (0, 2):  # horizontal side y = c, x in [cx0, cx1]
                    v0, v1 = ay - cy0, by_ - cy0
                    lo_, hi_ = np.minimum(ax, bx_), np.maximum(ax, bx_)
                    crosses = (np.sign(v0) != np.sign(v1)) | (v0 == 0) | (v1 == 0)
                    u = np.where(v0 != v1, ax + (bx_ - ax) * (v0 / np.where(v0 != v1, v0 - v1, 1.0)), ax)
                    crosses &= (u >= cx0 - 1e-12 * side[bi]) & (u <= cx1 + 1e-12 * side[bi]) & (hi_ >= cx0) & (lo_ <= cx1)
                else:
                    v0, v1 = ax - cx0, bx_ - cx0
                    lo_, hi_ = np.minimum(ay, by_), np.maximum(ay, by_)
                    crosses = (np.sign(v0) != np.sign(v1)) | (v0 == 0) | (v1 == 0)
                    u = np.where(v0 != v1, ay + (by_ - ay) * (v0 / np.where(v0 != v1, v0 - v1, 1.0)), ay)
                    crosses &= (u >= cy0 - 1e-12 * side[bi]) & (u <= cy1 + 1e-12 * side[bi]) & (hi_ >= cy0) & (lo_ <= cy1)
                e = np.where(crosses, 0.0, e)
                sided[rows, k] = np.minimum(sided[rows, k], np.minimum.reduceat(e, starts))
        c = raw - margin[:, None]
        # near which sides each point is (within the margin of their lines), and whether those are clear
        side_ok = sided - band > margin[:, None]
        near_bad = ((((y - y0[:, None]) <= margin[:, None]) & ~side_ok[:, 0, None])
                    | (((x1[:, None] - x) <= margin[:, None]) & ~side_ok[:, 1, None])
                    | (((y1[:, None] - y) <= margin[:, None]) & ~side_ok[:, 2, None])
                    | (((x - x0[:, None]) <= margin[:, None]) & ~side_ok[:, 3, None]))
        rho = np.minimum(raw - band, side[:, None])
        ok = inbox & (c > 0) & ~near_bad & (0.25 * math.pi * rho * rho > 2.0 * self._tol.area)
        clear[ok] = c[ok]
        return clear

    def cell_vertex_arcs(self, boxes: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64],
                                                                    NDArray[np.float64], NDArray[np.int64], float]:
        """Groups of points that are (within ``delta``) ring vertices of one cell of their box, found
        without building the cells: the ends and corners of each arc of the box perimeter between two
        consecutive boundary crossings (:meth:`features.cells.CellAssembler.perimeter_arcs`; doubtful
        boxes give none).

        Returns ``box`` ``(a,)`` (index into ``boxes``), ``region`` ``(a,)``, ``points`` ``(N, 2)``,
        ``offsets`` ``(a + 1,)`` (arc ``j``'s points ``points[offsets[j]:offsets[j + 1]]``) and ``delta``:
        each point is within ``delta`` of a vertex of the ring of the cell of ``region`` along the arc,
        whichever way the cells are built (the assembled piece ends: the same points, or a merged
        neighbour within the merge tolerance; the Splitter's vertices: within OCCT's tolerance; the
        finer polygon's: within its chord error over the crossing angle's sine, > 0.1)."""
        b = np.asarray(boxes, dtype=float).reshape(-1, 4)
        delta = 10.0 * self._tol.geometry + 10.0 * self._tol.merge + 10.0 * _FALLBACK_REL * self._tol.size
        B = [tuple(x) for x in b.tolist()]  # (plain floats)
        asm = self._assembler_for()
        asm.prefetch(B)
        side = np.maximum(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]) if len(b) else np.zeros(0)
        gap = float(1e-3 * side.min()) if len(b) else 0.0
        gap = max(gap, 100.0 * delta)
        # (the arcs of every box at once: CellAssembler.perimeter_arc_arrays, the same as perimeter_arcs)
        bi, rg, pts, sizes = asm.perimeter_arc_arrays(B, gap)
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        return bi, rg, pts.reshape(-1, 2), offsets, float(delta)

    def clear_regions(self, points: NDArray[np.float64]) -> NDArray[np.int64]:
        """:meth:`regions_of` of points ``(n, 2)`` that :meth:`cell_clearance` gave a positive clearance
        (farther than the band from every fine segment): the fine polygons alone, without the band's
        query (the same answers for those points)."""
        return self._polygon_regions(np.asarray(points, dtype=float).reshape(-1, 2))

    def _assembler_for(self) -> Any:
        if self._assembler is None:
            from features.cells import CellAssembler

            self._assembler = CellAssembler(self._edges, self._adaptors, self._ends, self._edge_regions,
                                            self._curve_images, self._tol.merge, self._tol.size, _curve_param_list,
                                            self._point_in, self._points_in)
        return self._assembler

    def _point_in(self, r: int, x: float, y: float) -> bool | None:
        """Whether ``(x, y)`` is IN region ``r`` (True), OUT (False) or ON its boundary (None), exactly."""
        cls, (ox, oy, xx, xy, yx, yy) = self._classifier(r)
        st = cls.Perform(gp_Pnt2d((x - ox) * xx + (y - oy) * xy, (x - ox) * yx + (y - oy) * yy))
        if st == TopAbs_IN:
            return True
        if st == TopAbs_ON:
            return None
        return False

    def _points_in(self, queries: list[tuple[int, float, float]]) -> list[bool | None]:
        """:meth:`_point_in` of every ``(r, x, y)`` of ``queries``, the same answers: a point farther than
        :meth:`regions_of`'s band from every segment of the fine discretisation is IN region ``r`` exactly
        when the region's fine polygon contains it (as :meth:`classify_boxes` settles its far boxes), one
        shapely call per region for all of them; the points within the band are asked exactly
        (:meth:`_point_in`, ``IntTools_FClass2d``, ~10-20 us each). The assembled cells ask it for the
        centres of the boxes that a region has no piece in (turbine blade: ~800 a mesh, 9 of them near a
        boundary)."""
        if not queries:
            return []
        q = np.array(queries, dtype=float).reshape(-1, 3)
        delta, polys, tree, _straight = self._fine_data()
        band = 2.0 * delta + 10 * self._tol.geometry
        near = np.zeros(len(q), dtype=bool)
        near[tree.query(shapely.points(q[:, 1:]), predicate="dwithin", distance=band)[0]] = True
        ans = np.zeros(len(q), dtype=bool)
        rs = q[:, 0].astype(np.int64)
        for r in np.unique(rs[~near]).tolist():
            sel = np.flatnonzero((rs == r) & ~near)
            ans[sel] = shapely.contains_xy(polys[r], q[sel, 1], q[sel, 2])
        out: list[bool | None] = ans.tolist()
        for i in np.flatnonzero(near).tolist():
            r, x, y = queries[i]
            out[i] = self._point_in(int(r), float(x), float(y))
        return out

    def _assembled(self, B: list[tuple[float, ...]], cands: list[list[int]], rings: bool = True
                   ) -> list[list[Cell] | None]:
        """The cells of boxes ``B`` by :class:`features.cells.CellAssembler` (each checked against the
        region's polygon like the Splitter's); ``None`` for a box it cannot certify (counted by reason in
        ``cell_fallbacks``)."""
        asm = self._assembler_for()
        asm.prefetch(B)
        defl = [max(1e-3 * max(b[2] - b[0], b[3] - b[1]), self._tol.geometry) if rings else None for b in B]
        # per box: its (box, region, cells) for the check, all boxes' checked at once
        out: list[list[tuple[tuple[float, ...], int, list[Cell]]] | None] = []
        for b, c, per in zip(B, cands, asm.cells_many(B, cands, defl)):
            if isinstance(per, str):
                self.cell_fallbacks[per] = self.cell_fallbacks.get(per, 0) + 1
                log.debug("model %r: box %s: assembled cells not certified (%s); the Splitter instead",
                          self.name, b, per)
                out.append(None)
                continue
            items = [(b, r, [Cell(region=r, area=a, rings=rg) for a, rg in per[r] if a >= self._tol.area])
                     for r in c]
            out.append(items)
        flat = [it for items in out if items is not None for it in items]
        checked = iter(self._checked_many(flat) if rings else [g for _b, _r, g in flat])
        return [None if items is None else [cl for _it in items for cl in next(checked)] for items in out]

    def _splitter_cells(self, B: list[tuple[float, ...]], cands: list[list[int]]) -> list[list[Cell]]:
        """:meth:`box_cells_many` by the Splitter (``cells="splitter"``, and the boxes the assembled cells
        leave to it)."""
        split = self._split_many(B, cands) if self.split_boxes and len(B) > 1 else None
        per: list[dict[int, list[TopoDS_Face]]] = split if split is not None else [{} for _ in B]
        faces = [_box_face(b) for b in B] if split is None else []
        for r in range(self.n_regions) if split is None else ():
            idx = [i for i, c in enumerate(cands) if r in c]
            if not idx:
                continue
            got = self._common_many([faces[i] for i in idx], r) if len(idx) > 1 else None
            for k, i in enumerate(idx):
                per[i][r] = got[k] if got is not None else self._common_in_box(faces[i], B[i], r)
        out = []
        for i, b in enumerate(B):
            cells: list[Cell] = []
            for r in cands[i]:
                cells.extend(self._cells_of(b, r, per[i][r]))
            out.append(cells)
        return out

    def _split_many(
        self, B: list[tuple[float, ...]], cands: list[list[int]]
    ) -> list[dict[int, list[TopoDS_Face]]] | None:
        """The faces of every candidate region in every box ``B`` (disjoint interiors), from ONE OCCT
        ``BRepAlgoAPI_Splitter``: the candidate region faces split by the boxes' sides (collinear sides
        merged into one edge per run, so neighbouring boxes share it); each result face goes to the box
        that contains its (optimal) bounding box, the faces outside every box are dropped. Measured 3x
        faster than one Common per region with all the box faces on the turbine blade's B-spline faces
        (the boxes' own coincident sides cost the Common most of its time). ``None`` when OCCT fails
        (the caller then uses the Commons).

        Inside :meth:`cell_cache` (the pipeline's quadtree and balancing), when every box is a quadrant
        of a box split before (its parent, twice its side), the Splitter's arguments are instead the
        parents' faces and its tools the parents' two mid-lines: the same cells from small faces
        (see :meth:`cell_cache` for the measured gain)."""
        regs = sorted({r for c in cands for r in c})
        if not regs:
            return [{} for _ in B]
        bx = np.array(B, dtype=float)
        side = float(np.max(np.maximum(bx[:, 2] - bx[:, 0], bx[:, 3] - bx[:, 1])))
        tol = max(1e-9 * side, self._tol.merge)
        # the faces go to boxes by containment: overlapping boxes (e.g. the grown boxes of a contact
        # test) need the Commons
        shrunk = shapely.box(bx[:, 0] + tol, bx[:, 1] + tol, bx[:, 2] - tol, bx[:, 3] - tol)
        qa, qb = shapely.STRtree(shrunk).query(shrunk, predicate="intersects")
        if np.any(qa != qb):
            return None
        per = None
        cache = self._cell_cache
        if cache is not None:
            parents = self._cached_parents(bx)
            if parents is not None:
                P = np.array(parents, dtype=float)
                args = [(r, f) for p in parents for r in sorted(cache[p]) for f in cache[p][r]]
                mx, my = 0.5 * (P[:, 0] + P[:, 2]), 0.5 * (P[:, 1] + P[:, 3])
                hs = np.column_stack([my, P[:, 0], P[:, 2]])
                vs = np.column_stack([mx, P[:, 1], P[:, 3]])
                per = self._split_faces(bx, cands, args, hs, vs, side, tol)
        if per is None:
            # horizontal sides (y, x0, x1) and vertical sides (x, y0, y1)
            hs = np.vstack([bx[:, [1, 0, 2]], bx[:, [3, 0, 2]]])
            vs = np.vstack([bx[:, [0, 1, 3]], bx[:, [2, 1, 3]]])
            per = self._split_faces(bx, cands, [(r, self._regions[r]) for r in regs], hs, vs, side, tol)
        if per is not None and cache is not None:
            for b, d in zip(B, per):
                cache[b] = d
        return per

    def _cached_parents(self, bx: NDArray[np.float64]) -> list[tuple[float, ...]] | None:
        """The cached boxes (keys of ``_cell_cache``) of which boxes ``bx`` ``(m, 4)`` are quadrants (to
        1e-9 of their side), each once, in the order of their first quadrant; ``None`` unless every box
        is a quadrant of one."""
        keys = list(self._cell_cache or ())
        if not keys:
            return None
        K = np.array(keys, dtype=float)
        mid = 0.5 * (K[:, :2] + K[:, 2:])
        x0, y0, x1, y1 = (bx[:, k, None] for k in range(4))  # (m, 1) each, against the K keys
        e = 1e-9 * (x1 - x0)
        # x range [K.x0, mid] or [mid, K.x1], y likewise: (m, K)
        qx = (((np.abs(K[:, 0] - x0) <= e) & (np.abs(mid[:, 0] - x1) <= e))
              | ((np.abs(mid[:, 0] - x0) <= e) & (np.abs(K[:, 2] - x1) <= e)))
        hit = qx & (((np.abs(K[:, 1] - y0) <= e) & (np.abs(mid[:, 1] - y1) <= e))
                    | ((np.abs(mid[:, 1] - y0) <= e) & (np.abs(K[:, 3] - y1) <= e)))
        if not hit.any(axis=1).all():
            return None
        out = []
        seen: set[int] = set()
        for j in np.argmax(hit, axis=1).tolist():  # the first key each box is a quadrant of
            if j not in seen:
                seen.add(j)
                out.append(keys[j])
        return out

    @contextlib.contextmanager
    def cell_cache(self) -> Iterator[None]:
        """Within this context, :meth:`box_cells_many` and :meth:`classify_boxes` remember the faces of
        every box they split, and split a box whose parent (the box it is a quadrant of) was split before
        from the parent's faces (two mid-lines) instead of the whole region faces. The pipeline opens it
        around the quadtree and the balancing (level by level, every cut box's children are asked for
        next). Outside it nothing is remembered, so every call stands alone.

        Measured on the turbine blade at (4, 0.5): Splitter time 3.1-3.2 s -> 2.6-3.0 s, the same mesh
        byte for byte."""
        if self._cell_cache is not None:  # nested: the outer context owns the cache
            yield
            return
        self._cell_cache = {}
        try:
            yield
        finally:
            self._cell_cache = None

    def _split_faces(
        self, bx: NDArray[np.float64], cands: list[list[int]], args: list[tuple[int, TopoDS_Face]],
        hs: NDArray[np.float64], vs: NDArray[np.float64], side: float, tol: float,
    ) -> list[dict[int, list[TopoDS_Face]]] | None:
        """Split the faces ``args`` (region, face) by the segments ``hs`` ``(a, 3)`` horizontal ``(y, x0, x1)``
        and ``vs`` ``(b, 3)`` vertical ``(x, y0, y1)`` (collinear touching ones merged into one edge per
        run) with one OCCT Splitter; each result face goes to the box of ``bx`` ``(m, 4)`` that contains
        its bounding box. ``None`` when OCCT fails."""
        edges = []
        for segs, horizontal in ((hs, True), (vs, False)):
            # lines: sorted coordinates closer than tol are one line (at its first coordinate); then the
            # sides of each line by their start
            segs = segs[np.argsort(segs[:, 0], kind="stable")]
            line_id = np.cumsum(np.r_[True, np.diff(segs[:, 0]) > tol])
            line_val = segs[np.r_[0, np.flatnonzero(np.diff(line_id)) + 1], 0][line_id - 1]
            o = np.lexsort((segs[:, 2], segs[:, 1], line_id))
            segs, line_id, line_val = segs[o], line_id[o], line_val[o]
            new_line = np.r_[True, np.diff(line_id) > 0]
            runs: list[list[float]] = []
            for c, a, b, first in zip(line_val.tolist(), segs[:, 1].tolist(), segs[:, 2].tolist(), new_line.tolist()):
                if not first and a <= runs[-1][2] + tol:
                    runs[-1][2] = max(runs[-1][2], b)
                else:
                    runs.append([c, a, b])
            for c, a, b in runs:
                p, q = (gp_Pnt(a, c, 0.0), gp_Pnt(b, c, 0.0)) if horizontal else (gp_Pnt(c, a, 0.0), gp_Pnt(c, b, 0.0))
                edges.append(BRepBuilderAPI_MakeEdge(p, q).Edge())
        try:
            op = BRepAlgoAPI_Splitter()
            op.SetArguments(list_of_shapes([f for _, f in args]))
            op.SetTools(list_of_shapes(edges))
            op.SetRunParallel(False)
            op.SetUseOBB(True)
            op.Build()
            if not op.IsDone():
                log.debug("model %r: box splitter failed; one Common per region instead", self.name)
                return None
            per: list[dict[int, list[TopoDS_Face]]] = [{r: [] for r in c} for c in cands]
            # OCCT's bounding boxes carry a gap of Precision::Confusion: containment with some slack
            slack = max(1e-6 * side, 10.0 * Precision.Confusion_s(), self._tol.geometry)
            grown = bx + np.array([-slack, -slack, slack, slack])
            tree = shapely.STRtree(shapely.box(grown[:, 0], grown[:, 1], grown[:, 2], grown[:, 3]))
            faces: list[TopoDS_Face] = []  # every result face, argument by argument, and its region
            f_reg: list[int] = []
            for r, face in args:
                mod = op.Modified(face)
                if mod.Size() > 0:
                    got = [to_face(g) for g in shapes_of(mod)]  # not Python iteration: ~0.5 ms per list
                elif op.IsDeleted(face):  # pragma: no cover - a region face is never deleted by a split
                    got = []
                else:
                    got = [face]
                faces.extend(got)
                f_reg.extend([r] * len(got))
            if not faces:
                return per
            fb = np.array([shape_bounds(f) for f in faces], dtype=float).reshape(-1, 4)
            cx, cy = 0.5 * (fb[:, 0] + fb[:, 2]), 0.5 * (fb[:, 1] + fb[:, 3])
            # the boxes near each face's bounding-box centre that contain the whole bounding box (with the
            # slack); of those the one it sticks out of least (a sliver along a shared side), ties to the
            # lower index; the faces in order (one query for all of them)
            qi, bi = tree.query(shapely.points(cx, cy), predicate="intersects")
            inside = ((fb[qi, 0] >= grown[bi, 0]) & (fb[qi, 2] <= grown[bi, 2])
                      & (fb[qi, 1] >= grown[bi, 1]) & (fb[qi, 3] <= grown[bi, 3]))
            qi, bi = qi[inside], bi[inside]
            out_by = np.max(np.maximum(0.0, np.column_stack([bx[bi, 0] - fb[qi, 0], fb[qi, 2] - bx[bi, 2],
                                                             bx[bi, 1] - fb[qi, 1], fb[qi, 3] - bx[bi, 3]])),
                            axis=1) if len(qi) else np.zeros(0)
            order = np.lexsort((bi, out_by, qi))
            qi, bi = qi[order], bi[order]
            first = np.r_[True, qi[1:] != qi[:-1]] if len(qi) else np.zeros(0, bool)
            for k, i in zip(qi[first].tolist(), bi[first].tolist()):
                r = f_reg[k]
                if r in per[i]:
                    per[i][r].append(faces[k])
            return per
        except Exception:  # pragma: no cover - a kernel exception: one Common per region instead
            log.debug("model %r: box splitter raised; one Common per region instead", self.name)
            return None

    def _common_many(self, box_faces: list[TopoDS_Face], r: int) -> list[list[TopoDS_Face]] | None:
        """Faces of the Common of each of ``box_faces`` with region ``r``, from one Boolean; ``None`` when
        OCCT fails (the caller then goes box by box)."""
        try:
            op = BRepAlgoAPI_Common()
            op.SetArguments(list_of_shapes(box_faces))
            op.SetTools(list_of_shapes([self._regions[r]]))
            op.SetRunParallel(False)
            op.SetUseOBB(True)
            op.Build()
            if not op.IsDone():
                return None
            out = []
            for f in box_faces:
                mod = op.Modified(f)
                if mod.Size() > 0:
                    out.append([to_face(g) for g in shapes_of(mod)])
                elif op.IsDeleted(f):
                    out.append([])
                else:
                    out.append([f])
            return out
        except Exception:  # pragma: no cover - a kernel exception: box by box instead
            log.debug("model %r: batched Common with region %d failed; box by box", self.name, r)
            return None

    def _cells_of(self, bx: tuple[float, ...], r: int, faces: list[TopoDS_Face]) -> list[Cell]:
        """The cells of region ``r`` in box ``bx`` from the Common's faces, checked against the region's
        polygon (see :meth:`box_cells`)."""
        side = max(bx[2] - bx[0], bx[3] - bx[1])
        defl = max(1e-3 * side, self._tol.geometry)
        got = []
        for f in faces:
            a, rings = self._face_cell(f, defl)
            if a < self._tol.area:
                continue
            got.append(Cell(region=r, area=a, rings=rings))
        return self._checked(bx, r, got)

    def _checked(self, bx: tuple[float, ...], r: int, got: list[Cell]) -> list[Cell]:
        """``got``, the cells of region ``r`` in box ``bx``, checked against the region's polygon (see
        :meth:`box_cells`): replaced by the fine polygon's cells when the areas disagree."""
        return self._checked_many([(bx, r, got)])[0]

    def _checked_many(self, items: list[tuple[tuple[float, ...], int, list[Cell]]]) -> list[list[Cell]]:
        """:meth:`_checked` of every ``(box, region, cells)`` of ``items``, the polygon pieces clipped to
        their boxes in one vectorised shapely call (GEOS's rectangle clip, the same polygons as one
        ``clip_by_rect`` each)."""
        if not items:
            return []
        R = np.array([bx for bx, _r, _g in items], dtype=float).reshape(-1, 4)
        pieces = self._check_pieces(R, [r for _bx, r, _g in items])
        # (shapely.clip_by_rect takes one rectangle; its ufunc broadcasts them)
        expected = shapely.lib.clip_by_rect(pieces, R[:, 0], R[:, 1], R[:, 2], R[:, 3])
        side = np.maximum(R[:, 2] - R[:, 0], R[:, 3] - R[:, 1])
        ea = shapely.area(expected)
        bound = 4.0 * self._check_chord * (shapely.length(expected) + 4.0 * side) + self._tol.area
        out = []
        for (bx, r, got), e, b, pc in zip(items, ea.tolist(), bound.tolist(), pieces):
            a = 0 + got[0].area if len(got) == 1 else sum(c.area for c in got)  # (the same sum)
            if abs(a - e) > b:
                # GEOS's rectangle clip can be wrong where a polygon vertex lies on a corner of the
                # rectangle (seen at hole vertices: the hole's part instead of the rest): the general
                # overlay decides before the polygon's cells replace these
                ov = shapely.intersection(pc, shapely.box(*bx))
                ov_bound = 4.0 * self._check_chord * (ov.length + 4.0 * max(bx[2] - bx[0], bx[3] - bx[1])) + self._tol.area
                if abs(a - ov.area) <= ov_bound:
                    out.append(got)
                    continue
                fine = shapely.clip_by_rect(self._check_polygon(r, fine=True), *bx)
                got = self._polygon_cells(r, fine)
                self.kernel_fallbacks.append((r, bx))
                log.warning("model %r: the cells of box %s with region %d (%s) disagree with the region's "
                            "polygon; using the polygon's cells", self.name, bx, r, self._region_names[r])
            out.append(got)
        return out

    def _check_piece(self, r: int, bx: tuple[float, ...]) -> Any:
        """The part of :meth:`_check_polygon` ``(r)`` that box ``bx`` needs: the polygon clipped to the tile
        of a ``_CHECK_TILES`` x ``_CHECK_TILES`` grid over the bounding square (grown by 1e-6 of a tile)
        that contains the box, cached; the whole polygon for a box that no tile contains. Clipping a
        piece costs a fraction of clipping the whole fine polygon (0.14 ms per box on the turbine blade)
        and gives the same polygon inside the box."""
        x0, y0, x1, y1 = self._bounds
        tile = max(x1 - x0, y1 - y0) / _CHECK_TILES
        i = math.floor((0.5 * (bx[0] + bx[2]) - x0) / tile)
        j = math.floor((0.5 * (bx[1] + bx[3]) - y0) / tile)
        g = 1e-6 * tile
        tx0, ty0 = x0 + i * tile - g, y0 + j * tile - g
        tx1, ty1 = x0 + (i + 1) * tile + g, y0 + (j + 1) * tile + g
        if not (bx[0] >= tx0 and bx[1] >= ty0 and bx[2] <= tx1 and bx[3] <= ty1):
            return self._check_polygon(r)
        key = (r, i, j)
        piece = self._check_tiles.get(key)
        if piece is None:
            piece = shapely.clip_by_rect(self._check_polygon(r), tx0, ty0, tx1, ty1)
            self._check_tiles[key] = piece
        return piece

    def _check_pieces(self, R: NDArray[np.float64], regs: list[int]) -> NDArray[Any]:
        """:meth:`_check_piece` of every box ``R[i]`` ``(n, 4)`` and region ``regs[i]``, the tile of each box
        found in numpy (the same floats as one box at a time)."""
        out = np.empty(len(regs), dtype=object)
        if not len(regs):
            return out
        x0, y0, x1, y1 = self._bounds
        tile = max(x1 - x0, y1 - y0) / _CHECK_TILES
        i = np.floor((0.5 * (R[:, 0] + R[:, 2]) - x0) / tile)
        j = np.floor((0.5 * (R[:, 1] + R[:, 3]) - y0) / tile)
        g = 1e-6 * tile
        inside = ((R[:, 0] >= x0 + i * tile - g) & (R[:, 1] >= y0 + j * tile - g)
                  & (R[:, 2] <= x0 + (i + 1) * tile + g) & (R[:, 3] <= y0 + (j + 1) * tile + g))
        tiles = self._check_tiles
        for k, (r, ii, jj, ok) in enumerate(zip(regs, i.astype(np.int64).tolist(), j.astype(np.int64).tolist(),
                                                inside.tolist())):
            piece = tiles.get((r, ii, jj)) if ok else None
            out[k] = piece if piece is not None else self._check_piece(r, tuple(R[k].tolist()))
        return out

    def _check_polygon(self, r: int, fine: bool = False) -> Any:
        """Region ``r``'s polygonal image (cached): chord error ``_check_chord`` for the check of every
        Common, ``_FALLBACK_REL`` of the size for the cells that replace a failed one (area error below
        1e-9 of the model's)."""
        key = (r, fine)
        if key not in self._check_polys:
            chord = _FALLBACK_REL * self._tol.size if fine else self._check_chord
            rings = self.discretise(chord, math.inf).region_rings[r]
            poly = shapely.make_valid(shapely.Polygon(rings[0], rings[1:]))
            shapely.prepare(poly)
            self._check_polys[key] = poly
        return self._check_polys[key]

    def _polygon_cells(self, r: int, piece: Any) -> list[Cell]:
        out = []
        for g in getattr(piece, "geoms", [piece]):
            if g.geom_type != "Polygon" or g.area < self._tol.area:
                continue
            g = shapely.geometry.polygon.orient(g, 1.0)
            rings = (np.asarray(g.exterior.coords)[:-1],) + tuple(np.asarray(i.coords)[:-1] for i in g.interiors)
            out.append(Cell(region=r, area=float(g.area), rings=rings))
        return out

    def lipschitz(self, region: int) -> float | None:
        """Lipschitz bound of region ``region``'s function over its bounding box (None if unknown)."""
        fn = self._functions[int(region)]
        if not hasattr(fn, "lipschitz"):
            return None
        return fn.lipschitz(self._tol.size, self._region_bounds[int(region)])

    # ------------------------------------------------------------------------------------------------
    # discretisation and projection

    def _edge_points(self, k: int, chord_tolerance: float, max_segment: float) -> NDArray[np.float64]:
        c = self._adaptors[k]
        u0, u1 = c.FirstParameter(), c.LastParameter()
        (a0, a1) = self._ends[k]
        if self._straight[k]:
            length = math.hypot(a1[0] - a0[0], a1[1] - a0[1])
            n = max(1, int(math.ceil(length / max_segment))) if math.isfinite(max_segment) else 1
            t = np.linspace(0.0, 1.0, n + 1)[:, None]
            pts = (1 - t) * np.asarray(a0) + t * np.asarray(a1)
        else:
            closed = BRep_Tool.IsClosed_s(self._edges[k])
            us = _curve_params(c, u0, u1, chord_tolerance, closed)
            pts = _eval(c, us)
            if math.isfinite(max_segment):
                for _ in range(60):
                    seg = np.hypot(*(np.diff(pts, axis=0).T))
                    long = seg > max_segment
                    if not long.any():
                        break
                    new_us = [us[:1]]
                    for j in range(len(seg)):
                        if long[j]:
                            n = int(math.ceil(seg[j] / max_segment))
                            new_us.append(np.linspace(us[j], us[j + 1], n + 1)[1:])
                        else:
                            new_us.append(us[j + 1:j + 2])
                    us = np.concatenate(new_us)
                    pts = _eval(c, us)
            pts[0] = a0
            pts[-1] = a1
        return np.ascontiguousarray(pts, dtype=float)

    def discretise(self, chord_tolerance: float, max_segment: float) -> Discretisation:
        """Every boundary edge discretised once; region rings assembled from the same points (cached)."""
        if not (chord_tolerance > 0) or not (max_segment > 0):
            raise ModelError(
                f"discretise: chord_tolerance and max_segment must be positive, got {chord_tolerance}, {max_segment}"
            )
        key = (float(chord_tolerance), float(max_segment))
        if key in self._disc_cache:
            return self._disc_cache[key]
        curve_pts = [self._edge_points(k, *key) for k in range(len(self._edges))]
        curves = tuple(
            Curve(points=p, regions=self._edge_regions[k], names=self._edge_names[k], straight=self._straight[k])
            for k, p in enumerate(curve_pts)
        )
        for p in curve_pts:
            p.setflags(write=False)
        all_rings = []
        for r, face in enumerate(self._regions):
            outer = BRepTools.OuterWire_s(face)
            wires = [outer] + [w for w in face_wires(face) if not w.IsSame(outer)]
            rings = []
            for wi, w in enumerate(wires):
                parts = []
                we = BRepTools_WireExplorer(w, face)
                while we.More():
                    e = we.Current()
                    k = self._edge_map.FindIndex(e) - 1
                    p = curve_pts[k]
                    if e.Orientation() == TopAbs_REVERSED:
                        p = p[::-1]
                    parts.append(p[:-1])
                    we.Next()
                ring = np.concatenate(parts, axis=0)
                sa = _signed_area(ring)
                if (wi == 0 and sa < 0) or (wi > 0 and sa > 0):
                    log.warning("discretise: ring %d of region %d had the wrong orientation", wi, r)
                    ring = ring[::-1]
                ring = np.ascontiguousarray(ring)
                ring.setflags(write=False)
                rings.append(ring)
            all_rings.append(tuple(rings))
        disc = Discretisation(
            curves=curves,
            region_rings=tuple(all_rings),
            chord_tolerance=key[0],
            max_segment=key[1],
            vertices=self._vertices.copy(),
        )
        self._disc_cache[key] = disc
        return disc

    def _projection_data(self, k: int) -> tuple[int, NDArray[np.float64], NDArray[np.float64], Any]:
        """For :meth:`project` (read once per curve): the kind of curve ``k`` (0 straight, 1 circular arc,
        2 other), its end points ``(2,)`` each, and for a line its direction and squared length, for an
        arc its :func:`_circle_params`."""
        hit = self._proj_data.get(k)
        if hit is None:
            a0, a1 = (np.asarray(v) for v in self._ends[k])
            c = self._adaptors[k]
            if self._straight[k]:
                d = a1 - a0
                hit = (0, a0, a1, (d, float(d @ d)))
            elif c.GetType() == GeomAbs_Circle:
                hit = (1, a0, a1, _circle_params(c))
            else:
                hit = (2, a0, a1, None)
            self._proj_data[k] = hit
        return hit

    def _seed_poly(self, k: int) -> tuple[NDArray[np.float64], NDArray[np.float64], Any]:
        """The fine polyline of curve ``k`` for :meth:`project` (chord error 1e-5 of the model size, built
        once): its parameters ``(m,)``, points ``(m, 2)`` and their k-d tree."""
        if k not in self._seed_polys:
            from scipy.spatial import cKDTree

            c = self._adaptors[k]
            us = _curve_params(c, c.FirstParameter(), c.LastParameter(), 1e-5 * self._tol.size,
                               BRep_Tool.IsClosed_s(self._edges[k]))
            xy = _eval(c, us)
            self._seed_polys[k] = (us, xy, cKDTree(xy))
        return self._seed_polys[k]

    def _projection_seeds(self, k: int, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Parameters ``(n,)`` on curve ``k`` near the closest points of ``p`` ``(n, 2)``: the foot on a fine
        polyline of the curve (chord error 1e-5 of the model size, built once), on the segments next to
        its nearest vertex."""
        us, xy, tree = self._seed_poly(k)
        _, j = tree.query(p)
        best_u = us[j].copy()
        best_d = np.sum((p - xy[j]) ** 2, axis=1)
        for a in (j - 1, j):  # the segments (a, a + 1) at the nearest vertex
            ok = (a >= 0) & (a + 1 < len(us))
            a = np.clip(a, 0, len(us) - 2)
            e = xy[a + 1] - xy[a]
            ee = np.maximum(np.sum(e * e, axis=1), 1e-300)
            t = np.clip(np.sum((p - xy[a]) * e, axis=1) / ee, 0.0, 1.0)
            d = np.sum((p - xy[a] - t[:, None] * e) ** 2, axis=1)
            better = ok & (d < best_d)
            best_d = np.where(better, d, best_d)
            best_u = np.where(better, us[a] + t * (us[a + 1] - us[a]), best_u)
        return best_u

    def _projection_image(self, k: int) -> tuple[Any, bool]:
        """The numpy image of curve ``k`` for :meth:`project` when it is a polynomial B-spline / Bezier curve
        (else None), and whether the edge is a whole period of a periodic curve (parameters wrap)."""
        if k not in self._proj_images:
            from features.geometry import curve_image

            img = curve_image(self._edges[k], self._curve_images)
            wrap = False
            if img is not None and img.rational:
                img = None
            if img is not None:
                c = self._adaptors[k]
                span = c.LastParameter() - c.FirstParameter()
                wrap = bool(BRep_Tool.IsClosed_s(self._edges[k]) and img.period > 0
                            and abs(span - img.period) <= 1e-12 * img.period)
            self._proj_images[k] = (img, wrap)
        return self._proj_images[k]

    @staticmethod
    def _located(
        c: BRepAdaptor_Curve, x: float, y: float, seed: float, u0: float, u1: float,
        a0: NDArray[np.float64], a1: NDArray[np.float64],
    ) -> tuple[float, float] | None:
        """The closest point of ``(x, y)`` on curve ``c`` by Newton from ``seed`` (Extrema_LocateExtPC,
        bounded to the edge), or the nearer edge end; ``None`` when the local search fails."""
        loc = Extrema_LocateExtPC(gp_Pnt(x, y, 0.0), c, seed, u0, u1, 1e-10)
        if not loc.IsDone():
            return None
        d2 = loc.SquareDistance()
        q = loc.Point().Value()
        best = (q.X(), q.Y())
        for a in (a0, a1):
            da = (x - a[0]) ** 2 + (y - a[1]) ** 2
            if da < d2:
                d2, best = da, (float(a[0]), float(a[1]))
        return best

    def _closed_form_tables(self) -> tuple[NDArray[Any], ...]:
        """For :meth:`project`'s calls on several curves (built once, every edge): per edge its kind (0
        straight, 1 circular arc, 2 other, as :meth:`_projection_data`), the base point of the closed
        form ``(E, 2)`` (a line's start, an arc's centre), the first direction ``(E, 2)`` (a line's
        vector, an arc's X axis), the arc's Y axis ``(E, 2)``, a line's squared length ``(E,)``, the arc's
        radius, first and last parameter ``(E,)`` each and the edge's end points ``(E, 2)`` each."""
        if self._cf_tables is None:
            ne = len(self._edges)
            kind = np.zeros(ne, np.int64)
            base, dir1, dir2, a0s, a1s = (np.zeros((ne, 2)) for _ in range(5))
            dd, rad, u0s, u1s = (np.zeros(ne) for _ in range(4))
            for k in range(ne):
                kd, a0, a1, extra = self._projection_data(k)
                kind[k], a0s[k], a1s[k] = kd, a0, a1
                if kd == 0:
                    base[k], dir1[k], dd[k] = a0, extra[0], extra[1]
                elif kd == 1:
                    base[k], dir1[k], dir2[k], rad[k], u0s[k], u1s[k] = extra
            self._cf_tables = (kind, base, dir1, dir2, dd, rad, u0s, u1s, a0s, a1s)
        return self._cf_tables

    def _project_closed_forms(
        self, ps: NDArray[np.float64], si: NDArray[np.int64], rows: list[tuple[int, int, int, int]],
        res: NDArray[np.float64],
    ) -> None:
        """:meth:`project` on the straight and circular groups ``rows`` (``(curve, kind, start, end)``,
        the rows ``start:end`` of ``ps`` ``(n, 2)``, sorted by curve ``si`` ``(n,)``) at once, into
        ``res``: the arithmetic of the per-curve closed forms (:func:`_project_circle`) row by row, with
        the products by the curve's directions (``@``, BLAS: its bits depend on the batch) per curve on
        exactly the curve's rows, as the per-curve form."""
        kind, base, dir1, dir2, dd, rad, u0s, u1s, a0s, a1s = self._closed_form_tables()
        d = ps - base[si]
        v1 = np.empty(len(ps))
        v2 = np.empty(len(ps))
        for k, kd, a, b in rows:
            da = d[a:b]
            if kd == 0:
                v1[a:b] = da @ dir1[k]
            else:
                v2[a:b] = da @ dir2[k]
                v1[a:b] = da @ dir1[k]
        rk = kind[si]
        lr = np.flatnonzero(rk == 0)
        if len(lr):
            sl = si[lr]
            t = np.clip(v1[lr] / dd[sl], 0.0, 1.0)
            res[lr] = a0s[sl] + t[:, None] * dir1[sl]
        cr = np.flatnonzero(rk == 1)
        if len(cr):
            sc = si[cr]
            u0 = u0s[sc]
            u = np.arctan2(v2[cr], v1[cr])
            u = u0 + np.mod(u - u0, 2.0 * math.pi)  # in [u0, u0 + 2 pi)
            q = base[sc] + rad[sc][:, None] * (np.cos(u)[:, None] * dir1[sc] + np.sin(u)[:, None] * dir2[sc])
            outside = u > u1s[sc]
            if outside.any():
                so = sc[outside]
                po = ps[cr[outside]]
                e0, e1 = a0s[so], a1s[so]
                d0 = np.sum((po - e0) ** 2, axis=1)
                d1 = np.sum((po - e1) ** 2, axis=1)
                q[outside] = np.where((d0 <= d1)[:, None], e0, e1)
            res[cr] = q

    def project(self, points: NDArray[np.float64], curve_ids: NDArray[np.int64]) -> NDArray[np.float64]:
        """Closest points ``(n, 2)`` on the true edges ``curve_ids`` ``(n,)`` (clamped to the edge ends).

        Straight edges and circular arcs are projected in numpy (closed form); polynomial B-spline and
        Bezier curves by a vectorised Newton on their numpy image (:meth:`features.splines.SplineImage.
        project`, point by point, about 1 us a point) from the foot on a fine polyline of the curve;
        other curves, and the points that Newton does not converge for, by Newton in OCCT
        (``Extrema_LocateExtPC``, 10-20 us a point) from the same foot, with ``Extrema_ExtPC`` (the full
        search, the reference path with ``_exact_projection``) where the local search fails. The points
        are grouped by curve with one stable sort; with ``_CLOSED_FORMS_TOGETHER`` or more straight /
        circular curves in the call their closed forms run on all their points at once
        (:meth:`_project_closed_forms`), each curve's points giving the bits of a call on that curve alone.
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        ids = np.asarray(curve_ids, dtype=np.int64).reshape(-1)
        if ids.shape[0] != pts.shape[0]:
            raise ModelError(f"project: {pts.shape[0]} points but {ids.shape[0]} curve ids")
        if ids.size and (ids.min() < 0 or ids.max() >= len(self._edges)):
            raise ModelError(f"project: curve ids must be in 0..{len(self._edges) - 1}")
        out = np.empty_like(pts)
        if len(ids) == 0:
            return out
        k0 = int(ids[0])
        if (ids == k0).all():  # one curve (the usual call): no grouping
            self._project_curve(k0, pts.copy(), out)
            return out
        # the points of each curve in their order (as ``ids == k``), by one stable sort
        order = np.argsort(ids, kind="stable")
        si = ids[order]
        ps = pts[order]
        cuts = np.flatnonzero(si[1:] != si[:-1]) + 1
        starts, ends = np.r_[0, cuts].tolist(), np.r_[cuts, len(si)].tolist()
        res = np.empty_like(ps)
        closed, other = [], []
        for a, b in zip(starts, ends):
            k = int(si[a])
            kd = self._projection_data(k)[0]
            if kd == 0 or (kd == 1 and not self._exact_projection):
                closed.append((k, kd, a, b))
            else:
                other.append((k, a, b))
        if len(closed) >= _CLOSED_FORMS_TOGETHER:
            self._project_closed_forms(ps, si, closed, res)
        else:
            other = [(k, a, b) for k, _, a, b in closed] + other
        for k, a, b in other:
            self._project_curve(k, ps[a:b], res[a:b])
        out[order] = res
        return out

    def _project_curve(self, k: int, p: NDArray[np.float64], out: NDArray[np.float64]) -> None:
        """:meth:`project` of the points ``p`` ``(n, 2)`` on curve ``k`` alone, into ``out`` ``(n, 2)``."""
        kind, a0, a1, extra = self._projection_data(k)
        if kind == 0:
            d, dd = extra
            t = np.clip(((p - a0) @ d) / dd, 0.0, 1.0)
            out[:] = a0 + t[:, None] * d
            return
        if kind == 1 and not self._exact_projection:
            out[:] = _project_circle(self._adaptors[k], p, a0, a1, extra)
            return
        c = self._adaptors[k]
        rng = self._proj_ranges.get(k)
        if rng is None:
            rng = self._proj_ranges[k] = (c.FirstParameter(), c.LastParameter())
        u0, u1 = rng
        res = out  # (a view of) the caller's rows
        todo: Any = range(len(p))
        img, wrap = (None, False) if self._exact_projection or not self.numpy_projection else self._projection_image(k)
        if img is not None:
            # Newton on the numpy image from the nearest vertex of the seed polyline, point by point
            # (the nearer edge end when it is closer, as _located); the points it does not converge
            # for go the OCCT way below
            us, _, tree = self._seed_poly(k)
            q, ok = img.project(p, us[tree.query(p)[1]], u0, u1, wrap)
            dq = np.sum((q - p) ** 2, axis=1)
            for a in (a0, a1):
                da = np.sum((p - a) ** 2, axis=1)
                nearer = da < dq
                q[nearer] = a
                dq = np.where(nearer, da, dq)
            if ok.all():
                res[:] = q
                return
            res[ok] = q[ok]
            todo = np.flatnonzero(~ok).tolist()
        seeds = None
        if len(todo) and not self._exact_projection:
            seeds = np.zeros(len(p))
            seeds[todo] = self._projection_seeds(k, p[todo])
        for i in todo:
            x, y = p[i]
            if seeds is not None:  # Newton from the seed (Extrema_LocateExtPC), else the full search
                q = self._located(c, float(x), float(y), float(seeds[i]), u0, u1, a0, a1)
                if q is not None:
                    res[i] = q
                    continue
            g = gp_Pnt(float(x), float(y), 0.0)
            best = a0 if (x - a0[0]) ** 2 + (y - a0[1]) ** 2 <= (x - a1[0]) ** 2 + (y - a1[1]) ** 2 else a1
            bd2 = (x - best[0]) ** 2 + (y - best[1]) ** 2
            bp = (float(best[0]), float(best[1]))
            ext = Extrema_ExtPC(g, c, u0, u1)
            if ext.IsDone():
                for j in range(1, ext.NbExt() + 1):
                    if ext.SquareDistance(j) < bd2:
                        bd2 = ext.SquareDistance(j)
                        q = ext.Point(j).Value()
                        bp = (q.X(), q.Y())
            res[i] = bp

