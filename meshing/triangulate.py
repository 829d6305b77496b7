"""From the balanced material quadtree to a conforming triangulation (paper section 3.4).

Conformity comes from ONE global discretisation of the model's boundary (``model.discretise``) and ONE
global, deduplicated point set: leaf corners, hanging side midpoints, discretisation vertices and the
points where the discretised boundaries cross leaf sides. Every polygon that is triangulated first
gathers all global points lying on its boundary, so two leaves that share a side use the same points on
it.

Steps (all vectorised with numpy / scipy / shapely):

1. grid points (leaf corners on the finest integer grid; hanging midpoints are corners of the finer
   neighbours) -> *snapping*: a grid point closer than ``snap * h`` (``h`` the smallest side of the leaves
   it is a corner of) to a boundary polyline moves onto it (onto a polyline vertex if one is that close,
   else onto the nearest point of a chord, which is inserted into the polyline). Model vertices never move.
2. Homo leaves that are not deformed and have no global point on their sides other than their corners and
   hanging midpoints are triangulated by templates (all 16 hanging-midpoint configurations):
   no midpoint -> 2 triangles; with midpoints, the triangulation of the leaf's ring (corners and
   midpoints, no centre point) that maximises the smallest angle: 2 + (number of midpoints) triangles,
   none below 26.57 degrees (a fan around the centre would need 4 + midpoints). With ``quads=True``
   the leaves without midpoints are returned as one quad each.
3. Het-Bound leaves, deformed leaves and Homo leaves with extra side points: the region polygons (built from
   ``disc.region_rings``) are clipped with the (possibly deformed) leaf polygon (``shapely.intersection``
   with the leaf's box, then with its moved ring when deformed; a large region with many boxes window by
   window, :func:`_windowed_intersection`, the same pieces bit for bit); each piece gathers the global
   points on its boundary and is triangulated with ``shapely.constrained_delaunay_triangles`` (no Steiner points); the triangles get
   the piece's region. A template leaf whose side gets a crossing point of a cut neighbour's piece (the
   boundary grazes its corner or side, below the quadtree's resolution, and no grid point was snapped
   onto it: small ``snap``) is clipped too (``n_grazed_leaves``), until no template side gets one.
4. Quality (``min_angle``, default 26 degrees; the zone uses at most 26.5, the smallest template
   angle being 26.57): the cut pieces and the template leaves around them (two layers, the *zone*) are
   re-triangulated in ONE run of Shewchuk's Triangle (PyPI ``triangle``, switches ``pq<angle>A``). Leaf
   sides inside the zone are dropped (a boundary crossing a leaf side at a shallow angle no longer forces
   a sliver) and so are the crossing points that only served them; the boundary and interface chords,
   and the zone's outline against the remaining templates, are the segments. Triangle may split
   segments; a template leaf that gets a Steiner point on a side is re-triangulated on its own with
   those points (Triangle, quality bound, no Steiner points on its sides), so the remaining templates
   conform exactly (with ``ZONE_ROUNDS`` > 1 such leaves first join the zone, with their neighbours, and
   the zone run is repeated). Split boundary chords stay
   within the chord tolerance (a point on a chord), and the smoothing slides them onto the true curve.
   Because elements may now span leaves, refinement passes (Triangle's ``r``,
   :func:`meshing.delaunay.refine_delaunay`) bound every element's area by ``ZONE_AREA`` x the square of
   its leaf side and its composition variation (28-point lattice) by alpha. Template leaves that the depth
   limit left above alpha join the zone too (``ZONE_PAST_DEPTH``): their elements are refined by alpha down
   to two levels past the limit, and only an element at that floor keeps the leaf's own d_max as its
   bound. When the result does not tile the
   pieces or an element falls outside its region (crossing chords at a tangency), the per-leaf
   re-triangulation is used instead: every leaf with a CDT triangle below ``min_angle`` becomes one PSLG
   (``YY``: no Steiner points on its sides, so the neighbours conform). Licence: Triangle is free for
   research and non-commercial use only; commercial use needs its authors' permission.
   With ``ring_layers=None`` every leaf joins the zone (no templates; it also runs when no leaf is cut)
   and ``zone_area=math.inf`` drops the size bound: elements are refined only until each meets alpha
   and the quality bound, so sizes grade continuously (``generate_mesh(triangulation="delaunay")``);
   the pieces of that run are then the regions themselves, not clipped with the leaves
   (:data:`DELAUNAY_WITHOUT_PIECES`). With the templates (default), the zone's pieces are likewise the
   regions minus the template leaves outside the zone (:data:`TEMPLATES_WITHOUT_PIECES`): the leaf
   pieces of step 3 are made only when that run is rejected.

Discretisation: ``max_segment`` = the finest leaf side (``tree.finest_size``) and ``chord_tolerance``
defaults to ``min(1e-2 * h, 5e-5 * model size)`` (``h`` the finest Het-Bound leaf side).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from hetcad.errors import MeshingError
from meshing.protocol import Discretisation, MeshableModel
from meshing.tree import MaterialQuadtree, QuadrantType

__all__ = ["Triangulation", "triangulate", "TEMPLATES", "ZONE_MAX_ANGLE"]

log = logging.getLogger("hetcad")


# ---------------------------------------------------------------------------------------------------
# templates: local nodes 0..3 corners (LL, LR, UR, UL), 4..7 side midpoints (bottom, right, top, left),
# 8 the centre (unused by the current templates). Bit s of the configuration mask is set when side s has
# a hanging midpoint.
_LOC = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0], [1, 0.5], [0.5, 1], [0, 0.5], [0.5, 0.5]], dtype=np.float64)


def _best_convex_triangulation(ring: list[int]) -> list[tuple[int, int, int]]:
    """The triangulation of the convex polygon ``ring`` (local node numbers, CCW, collinear midpoints
    allowed) that maximises the smallest angle (then the sum of the triangles' smallest angles):
    dynamic programming over the polygon's diagonals, deterministic tie-breaking by the first best."""
    n = len(ring)

    def min_angle(a: int, b: int, c: int) -> float:
        P = _LOC[[a, b, c]]
        out = np.inf
        for i in range(3):
            u, v = P[(i + 1) % 3] - P[i], P[(i + 2) % 3] - P[i]
            cross = abs(u[0] * v[1] - u[1] * v[0])
            if cross < 1e-12:
                return -1.0  # degenerate (three collinear nodes)
            out = min(out, float(np.arctan2(cross, u @ v)))
        return out

    best: dict[tuple[int, int], tuple[float, float, list[tuple[int, int, int]]]] = {}
    for gap in range(1, n):
        for i in range(n - gap):
            j = i + gap
            if gap == 1:
                best[(i, j)] = (np.inf, 0.0, [])
                continue
            cand = None
            for k in range(i + 1, j):
                a = min_angle(ring[i], ring[k], ring[j])
                m1, s1, t1 = best[(i, k)]
                m2, s2, t2 = best[(k, j)]
                key = (min(a, m1, m2), a + s1 + s2)
                if cand is None or key > cand[:2]:
                    cand = (key[0], key[1], t1 + t2 + [(ring[i], ring[k], ring[j])])
            best[(i, j)] = cand  # type: ignore[assignment]
    return best[(0, n - 1)][2]


def _make_templates() -> list[NDArray[np.int64]]:
    """No midpoint: 2 triangles; otherwise the best-angle triangulation of the leaf's ring (corners and
    midpoints, no centre): ``2 + number of midpoints`` triangles, smallest angle 26.57 degrees."""
    out: list[NDArray[np.int64]] = []
    for mask in range(16):
        if mask == 0:
            tris = [(0, 1, 2), (0, 2, 3)]
        else:
            ring = []
            for s in range(4):
                ring.append(s)
                if mask >> s & 1:
                    ring.append(4 + s)
            tris = _best_convex_triangulation(ring)
        out.append(np.asarray(tris, dtype=np.int64))
    return out


TEMPLATES: list[NDArray[np.int64]] = _make_templates()

CHORD_REL = 1e-2
CHORD_REL_SIZE = 5e-5
"""Default chord tolerance: ``min(CHORD_REL * h, CHORD_REL_SIZE * model size)``, ``h`` the finest Het-Bound
leaf side. A chord of a linear element deviates from a curve of radius R by h^2 / (8 R) anyway; 1e-2 h
keeps the boundary well inside that, and 5e-5 of the model size bounds the area error of coarse trees
(about 2/3 x tolerance x perimeter)."""

ZONE_AREA = 1.0
"""Largest zone element area, in units of the square of the side of the leaf holding its centroid (a
template leaf is two triangles of 0.5; 1.0 measured 14 % fewer elements than 0.55 on paper_h2, same fidelity)."""

ZONE_ROUNDS = 1
"""Zone runs at most (each later one adds the template leaves Triangle put a side point on, with their
neighbours, and re-runs the whole zone); after the last one the leaves still getting side points are
fixed up leaf by leaf (:data:`ZONE_FIXUP_QUALITY`). One run: measured on the turbine blade, (4, 0.5):
triangulation 1.32 -> 0.81 s CPU (the 4-round zone ran 3 times for 36 then 1 joining leaves),
10602 -> 10614 elements, smallest angle after smoothing 26.07 -> 26.03 deg, mean 44.84 -> 44.80;
(5, 0.2): 9.9 -> 3.6 s, 34991 -> 33300 elements, 26.02 -> 26.00 deg; every example that needs no second
round is unchanged, and all stay conforming and within alpha outside the depth-limited leaves."""

ZONE_FIXUP_QUALITY = True
"""After the last zone round, the template leaves that still got a Steiner point on a side are CDT pieces of
their ring; True: those whose CDT has an angle below the zone's bound are re-triangulated one by one with
Triangle (quality bound, no Steiner points on their sides, ``_refine_pieces``: the zone and the templates
around conform). False: plain CDT (turbine blade (4, 0.5) with one round: smallest angle 18.97 deg)."""

ZONE_PAST_DEPTH = True
"""Template leaves that the depth limit (``max_level``) left above alpha join the zone (with the ring of
template leaves around them), and the zone refines their elements by alpha further, down to the area floor of
:data:`meshing.delaunay.DELAUNAY_PAST_DEPTH`, as ``triangulation="delaunay"`` does: a template cannot split
below its leaf, a zone element can. ``False``, and always with ``quads=True`` (a quad-dominant mesh keeps
its quads there; the zone's elements are triangles): those leaves keep their templates and their own d_max
as the bound (the mesh then exceeds alpha there; the report counts the elements). Measured on VM305 at
(3, 0.005, element="quad"), whose depth limit leaves most of the plate above alpha: 16384 quads without,
313,176 elements (309,976 of them triangles) with it."""

PAST_DEPTH_MAX = 8
"""The largest ``past_depth`` accepted (each level quarters the area floor)."""


def check_past_depth(past_depth: object, who: str) -> None:
    """Raise :class:`MeshingError` (prefixed ``who``) unless ``past_depth`` is None or an integer in
    ``[0, PAST_DEPTH_MAX]`` (shared by :func:`triangulate` and ``hetcad.mesh_model``, which checks
    before any work)."""
    if past_depth is not None and (isinstance(past_depth, bool) or not isinstance(past_depth, (int, np.integer))
                                   or not 0 <= past_depth <= PAST_DEPTH_MAX):
        raise MeshingError(f"{who}: past_depth must be an integer in [0, {PAST_DEPTH_MAX}], got {past_depth!r}")

ZONE_MAX_ANGLE = 26.5
"""The zone's quality bound is at most this (degrees): the one-midpoint template has a 26.57 degree angle,
so a higher bound would make Triangle split every template side next to the zone."""
"""Template triangles (local node numbers, CCW) for each of the 16 hanging-midpoint configurations."""

@dataclass
class Triangulation:
    """The raw conforming triangulation (before smoothing and composition evaluation).

    points : (n, 2) float64
    triangles : (t, 3) int64 CCW; tri_region : (t,) int64
    quads : (q, 4) int64 CCW (only with ``quads=True``); quad_region : (q,) int64
    curve_nodes : one (p_i,) int64 array per ``disc.curves[i]``: the mesh nodes along the curve, in order
    fixed : (n,) bool, nodes that must never move (model vertices, curve end points)
    structured : (n,) bool, nodes used by template elements only (the smoothing leaves them by default)
    disc : the discretisation used
    """

    points: NDArray[np.float64]
    triangles: NDArray[np.int64]
    tri_region: NDArray[np.int64]
    quads: NDArray[np.int64]
    quad_region: NDArray[np.int64]
    curve_nodes: list[NDArray[np.int64]]
    fixed: NDArray[np.bool_]
    disc: Discretisation
    info: dict[str, Any] = field(default_factory=dict)
    structured: NDArray[np.bool_] | None = None


# ---------------------------------------------------------------------------------------------------
class _Points:
    """The global, deduplicated point table (merge tolerance ``tol``)."""

    def __init__(self, tol: float) -> None:
        self.tol = tol
        self.xy = np.zeros((0, 2))
        self._tree: cKDTree | None = None

    def add(self, xy: NDArray[np.float64]) -> NDArray[np.int64]:
        """Ids of ``xy`` (n, 2): existing points within ``tol`` are reused, the others appended (merged
        among themselves: each point takes the lowest-index point within ``tol``)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        ids = np.full(len(xy), -1, dtype=np.int64)
        if len(xy) == 0:
            return ids
        if len(self.xy):
            d, j = self.tree.query(xy, distance_upper_bound=self.tol)
            hit = np.isfinite(d)
            ids[hit] = j[hit]
        new = np.flatnonzero(ids < 0)
        if len(new):
            q = xy[new]
            pairs = cKDTree(q).query_pairs(self.tol, output_type="ndarray")
            rep = np.arange(len(q), dtype=np.int64)
            if len(pairs):
                lo, hi = pairs.min(axis=1), pairs.max(axis=1)
                for _ in range(8):  # propagate the smallest index through chains of close points
                    np.minimum.at(rep, hi, rep[lo])
                    np.minimum.at(rep, lo, rep[hi])
                    rep = rep[rep]
            uniq, inv = np.unique(rep, return_inverse=True)
            ids[new] = len(self.xy) + inv
            self.xy = np.vstack([self.xy, q[uniq]])
            self._tree = None
        return ids

    @property
    def tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.xy)
        return self._tree

    def ids_of(self, xy: NDArray[np.float64], tol: float) -> NDArray[np.int64] | None:
        """Ids of the points ``xy`` ``(n, 2)``, each the nearest point within ``tol`` (``self.tree.query``
        with ``distance_upper_bound=tol``), or ``None`` when one has none. A point equal to a row of the
        table (the usual case: pieces are made of the table's coordinates) is that row, found by a sort
        (2x faster than the tree for 9000 points); the others go to the tree. Only when the table has no
        two equal rows (else the tree decides which one)."""
        xy = np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2)
        ids = np.full(len(xy), -1, dtype=np.int64)
        if len(self.xy) and len(xy):
            ck = np.ascontiguousarray(self.xy).view(np.complex128).ravel()
            o = np.argsort(ck, kind="stable")
            cs = ck[o]
            if not np.any(cs[1:] == cs[:-1]):
                cq = xy.view(np.complex128).ravel()
                pos = np.minimum(np.searchsorted(cs, cq), len(cs) - 1)
                hit = cs[pos] == cq
                ids[hit] = o[pos[hit]]
        rest = np.flatnonzero(ids < 0)
        if len(rest):
            d, j = self.tree.query(xy[rest], distance_upper_bound=tol)
            if not np.all(np.isfinite(d)):
                return None
            ids[rest] = j
        return ids


def _segments_points(
    a: NDArray[np.float64], b: NDArray[np.float64], P: NDArray[np.float64], tree: cKDTree, tol: float,
    cand: NDArray[np.int64] | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Points of ``P`` strictly inside segments ``a[i] -> b[i]`` (within ``tol``).

    Returns (segment index, point index, parameter t) rows sorted by segment then t. ``tree`` indexes
    ``P`` (or ``P[cand]`` when ``cand`` maps tree indices to point indices).
    """
    if len(a) == 0 or tree.n == 0:
        z = np.zeros(0, dtype=np.int64)
        return z, z, np.zeros(0)
    d = b - a
    L = np.hypot(d[:, 0], d[:, 1])
    mid = 0.5 * (a + b)
    rad = 0.5 * L + tol
    # candidates: the points within rad of a segment's midpoint (a superset of the points inside it),
    # found by one dual-tree query per group of segments whose radii are within a factor 2, returned as
    # arrays (a ball query per segment returns a Python list each: thousands of them set off the
    # garbage collector, measured 8.5 ms for 5000 leaf sides on paper_h2 against 1.2 ms)
    grp = np.frexp(rad)[1]
    segs, tids = [], []
    for gv in np.unique(grp):
        sel = np.flatnonzero(grp == gv)
        m = cKDTree(mid[sel]).sparse_distance_matrix(tree, float(rad[sel].max()), output_type="ndarray")
        if len(m):
            segs.append(sel[m["i"]])
            tids.append(m["j"].astype(np.int64))
    if not segs:
        z = np.zeros(0, dtype=np.int64)
        return z, z, np.zeros(0)
    seg, tid = np.concatenate(segs), np.concatenate(tids)
    pid = tid if cand is None else cand[tid]
    v = P[pid] - a[seg]
    Ls = np.maximum(L[seg], 1e-300)
    s = (v[:, 0] * d[seg, 0] + v[:, 1] * d[seg, 1]) / Ls  # distance along the segment
    dist = np.abs(v[:, 0] * d[seg, 1] - v[:, 1] * d[seg, 0]) / Ls
    keep = (s > tol) & (s < L[seg] - tol) & (dist <= tol)
    seg, pid, tid, s = seg[keep], pid[keep], tid[keep], s[keep] / Ls[keep]
    order = np.lexsort((tid, s, seg))  # ties in t by tree index, as the sorted ball lists had them
    return seg[order], pid[order], s[order]


def _densify(
    ids: NDArray[np.int64], offsets: NDArray[np.int64], closed: bool, P: NDArray[np.float64],
    tree: cKDTree, tol: float, cand: NDArray[np.int64] | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.int64], int]:
    """Insert into rings/polylines (flat ``ids`` with ``offsets``) every point of ``P`` lying strictly
    inside one of their segments. Returns new ids, new offsets and the number of inserted points."""
    n_r = len(offsets) - 1
    lens = np.diff(offsets)
    ring_of = np.repeat(np.arange(n_r), lens)
    nxt = np.arange(len(ids)) + 1
    last = offsets[1:] - 1
    if closed:
        nxt[last] = offsets[:-1]
        segmask = np.ones(len(ids), bool)
    else:
        segmask = np.ones(len(ids), bool)
        segmask[last] = False
    s_idx = np.flatnonzero(segmask)
    seg, pid, t = _segments_points(P[ids[s_idx]], P[ids[nxt[s_idx]]], P, tree, tol, cand)
    if len(seg) == 0:
        return ids, offsets, 0
    seg_v = s_idx[seg]  # the vertex (flat position) that starts the segment
    # drop points equal to the segment's own end points
    ok = (pid != ids[seg_v]) & (pid != ids[nxt[seg_v]])
    seg_v, pid, t = seg_v[ok], pid[ok], t[ok]
    all_pos = np.concatenate([np.arange(len(ids), dtype=np.float64), seg_v + 0.5 * (1 + t) * 0.999999])
    all_ids = np.concatenate([ids, pid])
    all_ring = np.concatenate([ring_of, ring_of[seg_v]])
    order = np.argsort(all_pos, kind="stable")
    new_ids = all_ids[order]
    new_lens = np.bincount(all_ring, minlength=n_r)
    return new_ids, np.concatenate([[0], np.cumsum(new_lens)]).astype(np.int64), len(pid)


def _boxes_near(boxes: NDArray[np.float64], lo: NDArray[np.float64], hi: NDArray[np.float64], pad: float) -> NDArray[np.bool_]:
    """``(n,)`` which ``boxes`` ``(n, 4)`` [x0, y0, x1, y1], grown by ``pad``, meet one of the query boxes
    ``lo``, ``hi`` ``(q, 2)`` (points when equal): a superset of the leaves whose sides can hold a point
    within ``pad / 2`` of them (an STRtree of the queries; the leaf sides are then tested exactly)."""
    out = np.zeros(len(boxes), bool)
    if len(boxes) == 0 or len(lo) == 0:
        return out
    q = shapely.box(lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1])
    q = np.where(np.all(lo == hi, axis=1), shapely.points(lo), q)
    grown = shapely.box(boxes[:, 0] - pad, boxes[:, 1] - pad, boxes[:, 2] + pad, boxes[:, 3] + pad)
    bi, _ = shapely.STRtree(q).query(grown)
    out[bi] = True
    return out


SPLIT_TABLE_WIDTH = 64
"""The region rings' long segments of at most this many samples have their parts summed in one table
(see ``_split_rings`` in :func:`triangulate`), the others one segment at a time (0: all of them)."""


DELAUNAY_WITHOUT_PIECES = True
"""With ``ring_layers=None`` and no size bound (``triangulation="delaunay"``): the pieces of the Triangle
run are the region polygons themselves instead of the regions clipped with every cut leaf (an overlay
per cut leaf and region and one more per deformed leaf, about 3600 on the turbine blade (4, 0.5), 0.09
of its 0.27 s: the PSLG then dropped every side the pieces of a region share), and no grid point is
snapped onto the boundary (a snapped point served the leaf pieces only; on a region ring it is one
more boundary vertex, often close to a polyline vertex: a short segment that Triangle refines around).
The region rings get the global points on them (grid points on a boundary along a leaf side) and
their segments longer than the leaf sides along them are split into the fewest parts no longer than
the local side (what the crossings with the leaf sides did); an element's leaf is the leaf holding its
centroid (:func:`meshing.delaunay.leaf_locator`). A run that Triangle's result rejects is made again
with the leaf pieces (and their fallback). Measured (triangulate, one process, interleaved best of
9-15): turbine blade (4, 0.5) 276 ms with the leaf pieces, 181 over the regions with snapping, 146
without; elements (benchmark configurations, before -> after): turbine 10016 -> 8725, paper example
(7, 0.1) 1898 -> 1871, plate with holes (6, 0.1) 1821 -> 1703, VM305 (5, 0.05) 3954 (the same mesh);
smallest angles the same or larger, every element within alpha (see the commit)."""

TEMPLATES_WITHOUT_PIECES = True
"""With the templates and a zone run (the default mode): the zone's pieces are the region polygons minus
the template leaves outside the zone (one overlay per region) instead of the regions clipped with every
cut leaf, whose sides the zone's PSLG dropped anyway; as with :data:`DELAUNAY_WITHOUT_PIECES`, no grid
point is snapped, the region rings get the global points on them and their long segments are split to
the local leaf side, and an element's leaf is the leaf holding its centroid. A run that Triangle's result
rejects is made again with the leaf pieces. ``False``: the leaf pieces (meshes of session 9). The zone runs
once (its pieces are made once; :data:`ZONE_ROUNDS` applies to the leaf pieces). Measured (triangulate,
interleaved best of 4 x 3, GC paused; elements, smallest angle and mean smallest angle of the smoothed mesh,
before -> after): turbine blade (4, 0.5) 270 -> 138 ms, 10227 -> 8970 elements, 26.03 -> 26.55 deg,
45.40 -> 45.76; plate with holes (6, 0.1) 29 -> 21 ms, 2295 -> 2189, 26.39 -> 26.39, 42.92 -> 42.64; paper
example (7, 0.1) 30 -> 22 ms, 3048 -> 2977, 26.57, 43.01 -> 42.99; VM305 (5, 0.05) unchanged (no cut leaf);
every element within alpha; mesh_model of the turbine blade 653 -> 477 ms (the smoothing 174 -> 140 ms, fewer
elements). It was off at first: the templates' smoothing checks fidelity on 10 points per triangle, and on one
fuzz model at HETCAD_FUZZ_SCALE=4 (test_fuzz_unions, resolution 4, alpha 0.3) it moved the three nodes of a
zone element within alpha (0.2926 on the 28-point lattice) to 0.29996 on its 10 points and 0.30027 on the
28. :func:`meshing.smooth.lattice_guard` now checks the changed elements on the 28-point lattice after the
smoothing (moves that break alpha are put back); with it the 4x fuzz passes (1464 cases)."""

CLIP_WINDOWS = True
"""Clip a large region polygon with many leaf boxes window by window (:func:`_windowed_intersection`): the
same pieces bit for bit (measured on every example), half the time on the turbine blade's larger region.
False: every box against the whole region (the reference of the tests)."""

CLIP_WINDOW_MIN_VERTICES = 1000
CLIP_WINDOW_MIN_BOXES = 256
"""A region polygon with at least this many vertices, clipped with at least this many boxes, goes window by
window (below, the windows' own overlays and checks cost about what they save: measured 899 vertices x 722
boxes on the turbine blade, 19 -> 24 ms; 1389 x 1369: 59 -> 28 ms)."""

CLIP_WINDOW_CELLS = 5
"""The windows: the boxes grouped by the cell of a ``CLIP_WINDOW_CELLS`` x ``CLIP_WINDOW_CELLS`` grid over
the region's bounds holding their centre; a window is its boxes' bounding box grown by their largest
side. Measured (ms CPU, the whole region / grids of 4, 6, 8, 12, 16): turbine blade 1389 vertices x 1369
boxes 59 / 37, 33, 35, 39, 47; fibre cell 2537 x 2641 108 / 51, 53, 56, 64, 83."""


def _signed_area(c: NDArray[np.float64]) -> float:
    """The signed area of the ring ``c`` ``(n, 2)`` (no closing point; > 0 counter-clockwise)."""
    return 0.5 * float(np.sum(c[:, 0] * np.roll(c[:, 1], -1) - np.roll(c[:, 0], -1) * c[:, 1]))


def _windowed_intersection(poly: Any, bxs: NDArray[Any], bx: NDArray[np.float64]) -> NDArray[Any]:
    """``shapely.intersection(poly, bxs)`` (``bxs`` boxes, ``bx`` ``(k, 4)`` their bounds) for a region
    polygon with many vertices, bit for bit: an overlay costs about 20 us plus 0.05 us per vertex of its
    input, so the boxes are grouped into windows (:data:`CLIP_WINDOW_CELLS`) and each group is intersected
    with the region clipped to its window (one overlay), rearranged so that GEOS sees what it sees in the
    whole region near each box:

    - every ring of the clipped region is oriented as the region's rings it comes from and starts at the
      region ring's first vertex when it holds one (a ring's first vertex is a node of GEOS's overlay and
      its result rings start from there), else at a vertex on the window's outline (outside every box);
    - a region segment that the window cuts gets new end points: the boxes whose clip envelope (GEOS clips
      an overlay's input to the other operand's envelope grown by 0.1 x its smaller side) such a segment's
      bounding box meets are intersected with the whole region, as are the groups whose rearrangement is
      ambiguous (two ring starts in one clipped ring, a ring from two region parts) and regions whose holes
      are not oriented against their exterior;
    - a box near two *portions* of the clipped region (runs of consecutive region vertices; GEOS orders the
      segments near a box by the region's rings, the clipped region joins its portions along the window's
      outline in another order) is intersected with the whole region.

    Checked with the windows forced on every region and group (thresholds 3 vertices, 2 boxes, 4 cells):
    the fuzz tests and the triangulation tests, 45k boxes, every piece bit for bit.
    """
    out = np.empty(len(bxs), dtype=object)
    kind = shapely.get_type_id(poly)
    if not CLIP_WINDOWS or kind not in (3, 6):
        out[:] = shapely.intersection(poly, bxs)
        return out
    # the region's rings: first vertices, every vertex (sorted, with its part), each part's orientation
    starts, keys, part_of, ring_of, vert_of, ext_sign, seg = [], [], [], [], [], [], []
    for pi, p in enumerate(shapely.get_parts(poly)):
        rs = [p.exterior, *p.interiors]
        for j, rg in enumerate(rs):
            c = shapely.get_coordinates(rg)
            seg.append(np.hstack([c[:-1], c[1:]]))
            c = np.ascontiguousarray(c[:-1])
            s = np.sign(_signed_area(c))
            if j == 0:
                ext_sign.append(s)
            elif s != -ext_sign[-1]:
                out[:] = shapely.intersection(poly, bxs)
                return out
            starts.append(complex(c[0, 0], c[0, 1]))
            keys.append(c.view(np.complex128).ravel())
            part_of.append(np.full(len(c), pi))
            ring_of.append(np.full(len(c), len(starts) - 1))
            vert_of.append(np.arange(len(c)))
    start_c = np.asarray(starts)
    k_all = np.concatenate(keys)
    o = np.argsort(k_all, kind="stable")
    k_sorted, part_sorted = k_all[o], np.concatenate(part_of)[o]
    ring_sorted, vert_sorted = np.concatenate(ring_of)[o], np.concatenate(vert_of)[o]
    S = np.vstack(seg)
    slo, shi = np.minimum(S[:, :2], S[:, 2:]), np.maximum(S[:, :2], S[:, 2:])

    def rearranged(sub: Any, W: tuple[float, float, float, float]) -> tuple[Any, NDArray[np.float64]] | None:
        """The clipped region ``sub`` rearranged, and the bounds ``(q, 4)`` of its *portions*: the runs of
        consecutive region vertices in its rings (with the points next to them)."""
        parts = []
        portions: list[tuple[NDArray[np.float64], NDArray[np.int64]]] = []
        n_portions = [0]
        for p in shapely.get_parts(sub):
            if shapely.get_type_id(p) != 3:
                return None
            rings = []
            for j, ring in enumerate([p.exterior, *p.interiors]):
                c = np.ascontiguousarray(shapely.get_coordinates(ring)[:-1])
                cc = c.view(np.complex128).ravel()
                pos = np.minimum(np.searchsorted(k_sorted, cc), len(k_sorted) - 1)
                isA = k_sorted[pos] == cc
                if isA.any():
                    po = part_sorted[pos[isA]]
                    if np.any(po != po[0]):
                        return None
                    want = ext_sign[po[0]] * (1.0 if j == 0 else -1.0)
                    if np.sign(_signed_area(c)) != want:
                        c, cc = c[::-1], cc[::-1]
                hit = np.flatnonzero(np.isin(cc, start_c))
                if len(hit) > 1:
                    return None
                if len(hit) == 1:
                    k = int(hit[0])
                else:
                    onw = np.flatnonzero((c[:, 0] == W[0]) | (c[:, 0] == W[2]) | (c[:, 1] == W[1]) | (c[:, 1] == W[3]))
                    if len(onw) == 0:
                        return None
                    k = int(onw[0])
                c = np.roll(c, -k, axis=0)
                rings.append(c)
                cc = c.view(np.complex128).ravel()
                pos = np.minimum(np.searchsorted(k_sorted, cc), len(k_sorted) - 1)
                isA = k_sorted[pos] == cc
                rg, vt = np.where(isA, ring_sorted[pos], -1), np.where(isA, vert_sorted[pos], -2)
                # a new portion starts at every region vertex that does not follow its predecessor
                nxt = np.r_[False, isA[1:] & isA[:-1] & (rg[1:] == rg[:-1]) & (vt[1:] == vt[:-1] + 1)]
                head = np.flatnonzero(isA & ~nxt)
                lab = np.cumsum(isA & ~nxt) - 1
                # the segments of each portion (from the point before its first vertex to the point after
                # its last one): their bounds, labelled by portion
                if len(head):
                    cn = np.roll(c, -1, axis=0)
                    sb = np.hstack([np.minimum(c, cn), np.maximum(c, cn)])  # segment j: c[j] -> c[j + 1]
                    seg_lab = np.where(isA, lab, -1)  # the portion of each segment's start vertex
                    both = np.concatenate([seg_lab, np.roll(seg_lab, -1)])  # ... and of its end vertex
                    sbb = np.vstack([sb, sb])
                    okl = both >= 0
                    portions.append((sbb[okl], both[okl] + n_portions[0]))
                    n_portions[0] += len(head)
            parts.append(shapely.Polygon(rings[0], rings[1:]))
        pb = (np.vstack([q[0] for q in portions]) if portions else np.zeros((0, 4)),
              np.concatenate([q[1] for q in portions]) if portions else np.zeros(0, np.int64), n_portions[0])
        if shapely.get_type_id(sub) == 3 and len(parts) == 1:
            return parts[0], pb
        return shapely.MultiPolygon(parts), pb

    X0, Y0, X1, Y1 = shapely.bounds(poly)
    G = CLIP_WINDOW_CELLS
    cx = np.clip(np.floor((0.5 * (bx[:, 0] + bx[:, 2]) - X0) / max(X1 - X0, 1e-300) * G), 0, G - 1).astype(np.int64)
    cy = np.clip(np.floor((0.5 * (bx[:, 1] + bx[:, 3]) - Y0) / max(Y1 - Y0, 1e-300) * G), 0, G - 1).astype(np.int64)
    key = cx * G + cy
    order = np.argsort(key, kind="stable")
    ks = key[order]
    g0 = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    g1 = np.r_[g0[1:], len(ks)]
    for a0, a1 in zip(g0.tolist(), g1.tolist()):
        sel = order[a0:a1]
        b = bx[sel]
        m = float(np.max(np.maximum(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1])))
        W = (float(b[:, 0].min()) - m, float(b[:, 1].min()) - m, float(b[:, 2].max()) + m, float(b[:, 3].max()) + m)
        # region segments that the window may cut (bounding box meets it, not strictly inside)
        meet = ~((slo[:, 0] > W[2]) | (shi[:, 0] < W[0]) | (slo[:, 1] > W[3]) | (shi[:, 1] < W[1]))
        inside = (slo[:, 0] > W[0]) & (shi[:, 0] < W[2]) & (slo[:, 1] > W[1]) & (shi[:, 1] < W[3])
        cut = np.flatnonzero(meet & ~inside)
        direct = np.zeros(len(sel), bool)
        if len(cut):
            e = 0.15 * np.minimum(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1])[:, None]
            blo, bhi = b[:, :2] - e, b[:, 2:] + e
            direct = ~((slo[cut, None, 0] > bhi[None, :, 0]) | (shi[cut, None, 0] < blo[None, :, 0])
                       | (slo[cut, None, 1] > bhi[None, :, 1]) | (shi[cut, None, 1] < blo[None, :, 1]))
            direct = direct.any(axis=0)
        sub = None
        if not direct.all():
            try:
                sub = shapely.intersection(poly, shapely.box(*W))
                ra = (sub, (np.zeros((0, 4)), np.zeros(0, np.int64), 0)) if shapely.is_empty(sub) else rearranged(sub, W)
            except shapely.errors.GEOSException:  # pragma: no cover
                ra = None
            sub = None if ra is None else ra[0]
            if ra is not None and ra[1][2] > 1:
                # a box near two portions: GEOS orders the region's segments near it by the region ring,
                # the clipped region by its own rings (portions joined along the window's outline): whole
                pb, pl, n_pl = ra[1]
                e = 0.15 * np.minimum(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1])[:, None]
                blo, bhi = b[:, :2] - e, b[:, 2:] + e
                near = ~((pb[:, None, 0] > bhi[None, :, 0]) | (pb[:, None, 2] < blo[None, :, 0])
                         | (pb[:, None, 1] > bhi[None, :, 1]) | (pb[:, None, 3] < blo[None, :, 1]))
                si, bi = np.nonzero(near)
                hitp = np.zeros((n_pl, len(b)), bool)
                hitp[pl[si], bi] = True
                direct |= hitp.sum(axis=0) > 1
        if sub is None:
            direct[:] = True
        if direct.any():
            out[sel[direct]] = shapely.intersection(poly, bxs[sel[direct]])
        if not direct.all():
            out[sel[~direct]] = shapely.intersection(sub, bxs[sel[~direct]])
    return out


def _gather(flat: NDArray[np.int64], off: NDArray[np.int64], sel: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Concatenate the rings ``sel`` of (flat, off). Returns flat ids and new offsets."""
    lens = np.diff(off)[sel]
    new_off = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
    idx = np.repeat(off[sel] - new_off[:-1], lens) + np.arange(int(lens.sum()))
    return flat[idx], new_off


def _clean_rings(ids: NDArray[np.int64], offsets: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
    """Drop consecutive duplicate ids (cyclically). Returns ids, offsets, ``valid`` (n_rings,) (>= 3 ids)."""
    n_r = len(offsets) - 1
    ring_of = np.repeat(np.arange(n_r), np.diff(offsets))
    prev = np.arange(len(ids)) - 1
    prev[offsets[:-1][np.diff(offsets) > 0]] = offsets[1:][np.diff(offsets) > 0] - 1
    keep = ids != ids[prev]
    ids2, ring2 = ids[keep], ring_of[keep]
    lens = np.bincount(ring2, minlength=n_r)
    return ids2, np.concatenate([[0], np.cumsum(lens)]).astype(np.int64), lens >= 3


def _decimate_curves(
    model: MeshableModel, tree: MaterialQuadtree, disc: Discretisation, curve_pts: list[NDArray[np.float64]],
    ctol: float,
) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]:
    """Greedy thinning of every curved polyline: a chord may skip points while it is not longer than the
    smallest leaf side along it and the skipped points are within ``0.75 * ctol`` of it; chords whose
    midpoint is then farther than ``ctol`` from the true curve (``model.project``) get their points back.
    Returns the new polylines and, per curve, the removed points."""
    if all(c.straight or len(p) <= 2 for c, p in zip(disc.curves, curve_pts)):
        return list(curve_pts), []
    hb = tree.type == int(QuadrantType.HET_BOUND)
    if not hb.any():
        hb = np.ones(tree.n_leaves, bool)
    boxes = tree.boxes()[hb]
    sides = tree.sides()[hb]
    st = shapely.STRtree(shapely.box(boxes[:, 0], boxes[:, 1], boxes[:, 2], boxes[:, 3]))
    out, removed = [], []
    for ci, (c, p) in enumerate(zip(disc.curves, curve_pts)):
        n = len(p)
        if c.straight or n <= 2:
            out.append(p)
            continue
        qi, li = st.query(shapely.points(p), predicate="intersects")
        h = np.full(n, float(sides.min()))
        if len(qi):
            hh = np.full(n, np.inf)
            np.minimum.at(hh, qi, sides[li])
            h = np.where(np.isfinite(hh), hh, h)
        # prefix minimum of h is not needed: ok(i, k) takes min(h[i..k]) directly
        def ok(i: int, k: int) -> bool:
            a, b = p[i], p[k]
            d = b - a
            L = float(np.hypot(d[0], d[1]))
            if L == 0.0 or L > float(h[i:k + 1].min()):
                return False
            if k == i + 1:
                return True
            v = p[i + 1:k] - a
            return bool((np.abs(v[:, 0] * d[1] - v[:, 1] * d[0]) / L).max() <= 0.75 * ctol)

        # a necessary condition of ok(i, i + 2), for every i at once (with a margin over the rounding of
        # the scalar test): where it fails, the search from i stops at i + 1 without calling ok (most
        # points of a polyline that the discretisation already made as coarse as the local leaf side)
        d2 = p[2:] - p[:-2]
        L2 = np.hypot(d2[:, 0], d2[:, 1])
        v2 = p[1:-1] - p[:-2]
        dev2 = np.abs(v2[:, 0] * d2[:, 1] - v2[:, 1] * d2[:, 0]) / np.maximum(L2, 1e-300)
        h3 = np.minimum(np.minimum(h[:-2], h[1:-1]), h[2:])
        may2 = np.zeros(n, bool)
        may2[:-2] = (L2 > 0.0) & (L2 <= h3 * (1.0 + 1e-9)) & (dev2 <= 0.75 * ctol * (1.0 + 1e-9))
        keep = [0]
        i = 0
        while i < n - 1:
            if not may2[i]:  # ok(i, i + 2) is False (or i + 2 is past the end): the next point is kept
                keep.append(i + 1)
                i += 1
                continue
            # exponential then binary search for the farthest acceptable end point
            lo, step = i + 1, 1
            while lo + step < n and ok(i, lo + step):
                lo += step
                step *= 2
            hi = min(lo + step, n)  # first index known (or assumed) not acceptable
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if ok(i, mid):
                    lo = mid
                else:
                    hi = mid
            keep.append(lo)
            i = lo
        keep_a = np.asarray(keep, dtype=np.int64)
        # verify the new chords against the true curve; restore the points of the bad ones
        # (only the chords that skip points: the others are the discretisation's own)
        skip = np.flatnonzero(np.diff(keep_a) > 1)
        a, b = p[keep_a[skip]], p[keep_a[skip + 1]]
        mid = 0.5 * (a + b)
        err = np.hypot(*(model.project(mid, np.full(len(mid), ci, dtype=np.int64)) - mid).T) if len(skip) else np.zeros(0)
        bad = skip[err > ctol]
        mask = np.zeros(n, bool)
        mask[keep_a] = True
        for bi in bad:
            mask[keep_a[bi]:keep_a[bi + 1] + 1] = True
        out.append(p[mask])
        removed.append(p[~mask])
    return out, removed



def _tri_min_angle(P: NDArray[np.float64], T: NDArray[np.int64]) -> NDArray[np.float64]:
    """Smallest interior angle (degrees) of each triangle ``(t, 3)`` (orientation ignored)."""
    A, B, C = P[T[:, 0]], P[T[:, 1]], P[T[:, 2]]
    out = np.full(len(T), np.inf)
    for p, q, r in ((A, B, C), (B, C, A), (C, A, B)):
        u, v = q - p, r - p
        out = np.minimum(out, np.arctan2(np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]), (u * v).sum(1)))
    return np.degrees(out)


def _refine_pieces(
    polys: NDArray[Any], preg: NDArray[np.int64], pleaf: NDArray[np.int64], leaf_poly: Any,
    cdt_tri: NDArray[np.int64], tidx: NDArray[np.int64], Pt: _Points, tol: float, min_angle: float,
    area_tol: float, max_steiner_per_vertex: int = 40,
) -> tuple[NDArray[np.int64], NDArray[np.int64], int, int]:
    """Quality re-triangulation of the leaves that have a CDT triangle below ``min_angle`` degrees.

    All pieces of such a leaf (shapely polygons whose vertices are global points; ``pleaf`` (p,) their
    leaf) plus the void rest of the leaf polygon (``leaf_poly(leaf)``) form one PSLG for Triangle with
    ``p`` (PSLG), ``A`` (a region attribute per piece, the void gets none and is dropped),
    ``q<min_angle>`` (quality), ``YY`` (no Steiner points on any segment: leaf sides and boundary chords
    keep exactly their points) and ``Q`` (quiet). (A single ``Y`` would let Triangle split the chords
    inside the leaf, both sides being triangulated in one call; measured worse after smoothing, 5.6 deg
    on paper_h2.) Steiner points lie strictly inside the pieces and are appended to ``Pt`` unmerged. A leaf whose result does not tile its
    pieces (area per piece off by more than ``area_tol``), references an unknown vertex, or that Triangle
    refuses keeps its CDT. Returns the new (triangles, regions), the number of re-triangulated leaves and
    of Steiner points. Triangle may add at most ``max_steiner_per_vertex`` Steiner points per input vertex
    of a leaf (``S`` switch): small input angles between interface chords would otherwise make it refine
    without end.
    """
    import triangle as _triangle  # Shewchuk's Triangle (see the module docstring for its licence)

    bad_t = _tri_min_angle(Pt.xy, cdt_tri) < min_angle
    bad_leaves = np.unique(pleaf[np.unique(tidx[bad_t])])
    if len(bad_leaves) == 0:
        return cdt_tri, preg[tidx], 0, 0
    piece_bad = np.isin(pleaf, bad_leaves)
    keep = ~piece_bad[tidx]
    out_t: list[NDArray[np.int64]] = [cdt_tri[keep]]
    out_r: list[NDArray[np.int64]] = [preg[tidx[keep]]]
    fallback: list[NDArray[np.int64]] = []
    new_xy: list[NDArray[np.float64]] = []
    n_next = len(Pt.xy)
    n_done = 0
    opts = f"pq{min_angle:.6g}YYAQ"
    order = np.argsort(pleaf, kind="stable")
    bounds = np.searchsorted(pleaf[order], bad_leaves)
    ends = np.searchsorted(pleaf[order], bad_leaves, side="right")
    for leaf, b0, b1 in zip(bad_leaves, bounds, ends):
        pcs = order[b0:b1]
        geoms = [polys[p] for p in pcs]
        try:
            void = shapely.difference(leaf_poly(int(leaf)), shapely.union_all(geoms))
        except shapely.errors.GEOSException:  # pragma: no cover
            fallback.append(pcs)
            continue
        ring_xy = []
        for g in geoms + [v for v in shapely.get_parts(void) if shapely.get_type_id(v) == 3
                          and v.area > area_tol]:
            for r in [g.exterior, *g.interiors]:
                ring_xy.append(np.asarray(r.coords, dtype=np.float64)[:-1])
        allxy = np.vstack(ring_xy)
        d, gid = Pt.tree.query(allxy, distance_upper_bound=tol)
        if not np.all(np.isfinite(d)):
            fallback.append(pcs)
            continue
        uid, inv = np.unique(gid, return_inverse=True)
        inv = inv.ravel()
        segs = []
        off = 0
        for c in ring_xy:
            m = len(c)
            k = inv[off:off + m]
            segs.append(np.column_stack([k, np.roll(k, -1)]))
            off += m
        S = np.unique(np.sort(np.vstack(segs), axis=1), axis=0)
        S = S[S[:, 0] != S[:, 1]]
        seeds = np.array([[*np.asarray(g.representative_point().coords)[0], j + 1, 0.0]
                          for j, g in enumerate(geoms)])
        Vx = Pt.xy[uid]
        n_in = len(Vx)
        try:
            res = _triangle.triangulate({"vertices": Vx, "segments": S.astype(np.int32), "regions": seeds},
                                        f"{opts}S{max_steiner_per_vertex * n_in + 16}")
        except Exception:  # pragma: no cover - Triangle refused the input: keep the CDT
            fallback.append(pcs)
            continue
        tv = np.asarray(res.get("vertices", np.zeros((0, 2))), dtype=np.float64)
        tt = np.asarray(res.get("triangles", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
        att = np.asarray(res.get("triangle_attributes", np.zeros((len(tt), 1)))).reshape(-1).round().astype(np.int64)
        n_in = len(Vx)
        ok = len(tt) > 0 and len(tv) >= n_in and np.array_equal(tv[:n_in], Vx)
        if ok:
            inside = att > 0
            tt, att = tt[inside], att[inside] - 1
            e1, e2 = tv[tt[:, 1]] - tv[tt[:, 0]], tv[tt[:, 2]] - tv[tt[:, 0]]
            ar = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
            got = np.bincount(att, weights=ar, minlength=len(geoms))
            want = np.array([g.area for g in geoms])
            ok = bool(np.all(np.abs(got - want) <= np.maximum(area_tol, 1e-9 * want)))
        if not ok:
            fallback.append(pcs)
            continue
        used = np.zeros(len(tv), bool)
        used[tt.ravel()] = True
        used[:n_in] = True
        newpos = np.cumsum(used) - 1
        g = np.concatenate([uid.astype(np.int64), n_next + np.arange(int(used[n_in:].sum()), dtype=np.int64)])
        new_xy.append(tv[n_in:][used[n_in:]])
        n_next += int(used[n_in:].sum())
        out_t.append(g[newpos[tt]])
        out_r.append(preg[pcs[att]])
        n_done += 1
    if fallback:
        fb = np.isin(tidx, np.concatenate(fallback))
        out_t.append(cdt_tri[fb])
        out_r.append(preg[tidx[fb]])
    n_steiner = n_next - len(Pt.xy)
    if n_steiner:
        Pt.xy = np.vstack([Pt.xy, *new_xy])
        Pt._tree = None
    return np.vstack(out_t), np.concatenate(out_r), n_done, n_steiner


def triangulate(
    model: MeshableModel,
    tree: MaterialQuadtree,
    *,
    chord_tolerance: float | None = None,
    snap: float = 0.2,
    quads: bool = False,
    decimate: bool = True,
    min_angle: float = 26.0,
    zone: bool = True,
    ring_layers: int | None = 2,
    zone_area: float | None = None,
    past_depth: int | None = None,
    _without_pieces: bool | None = None,
) -> Triangulation:
    """Triangulate the kept leaves of a BALANCED material quadtree into a conforming mesh.

    ``chord_tolerance`` defaults to ``min(CHORD_REL * h, CHORD_REL_SIZE * model size)``; ``max_segment`` is ``tree.finest_size``.
    ``snap`` (fraction of the local leaf side, 0 disables) controls the snapping of grid points onto the
    boundary. ``decimate`` thins curved polylines to the local leaf side (chords stay within
    ``chord_tolerance``, checked with ``model.project``). See the module docstring for the algorithm.
    ``min_angle`` (degrees, 0 disables; at most 34): quality bound of the zone triangulation (step 4 of
    the module docstring; ``zone=False`` or a failed zone run uses the per-leaf re-triangulation, whose
    angles the piece boundary itself can force below the bound). ``ring_layers``: how many layers of
    template leaves join the zone at the start; ``None``: every leaf (no templates: one quality Delaunay
    triangulation of the whole object, with or without cut leaves). ``zone_area``: the zone's element
    size limit in squared leaf sides (default ``ZONE_AREA``; ``math.inf``: elements are limited by
    alpha and the quality bound only, so their sizes vary continuously instead of by powers of 2).
    ``past_depth``: in leaves the depth limit left above alpha, elements are refined by alpha down to
    half a square of side ``2**-past_depth`` x the finest leaf's (default
    :data:`meshing.delaunay.DELAUNAY_PAST_DEPTH`, 2); 0: not past the depth limit (template leaves there
    keep their templates, as with ``ZONE_PAST_DEPTH`` off).
    Raises :class:`MeshingError` on bad options.
    """
    t0 = time.perf_counter()
    if not (0.0 <= min_angle <= 34.0):
        raise MeshingError(f"triangulate: min_angle must be in [0, 34] degrees, got {min_angle!r}")
    if not (0.0 <= snap < 0.5):
        raise MeshingError(f"triangulate: snap must be in [0, 0.5), got {snap!r}")
    if tree.n_leaves == 0:
        raise MeshingError("triangulate: the quadtree has no kept leaves (empty model?)")
    if ring_layers is not None and (isinstance(ring_layers, bool) or not isinstance(ring_layers, (int, np.integer))
                                    or ring_layers < 1):
        raise MeshingError(f"triangulate: ring_layers must be a positive integer or None, got {ring_layers!r}")
    check_past_depth(past_depth, "triangulate")
    z_area = ZONE_AREA if zone_area is None else float(zone_area)
    if not z_area > 0:
        raise MeshingError(f"triangulate: zone_area must be positive, got {zone_area!r}")
    all_zone = ring_layers is None
    tol = model.tolerances.merge
    # the finest leaf side at the boundary (Het-Bound leaves), else the finest leaf side
    sides_all = tree.sides()
    hb = tree.type == int(QuadrantType.HET_BOUND)
    h_min = float(sides_all[hb].min() if hb.any() else sides_all.min())
    if chord_tolerance is None:
        chord_tolerance = min(CHORD_REL * h_min, CHORD_REL_SIZE * model.tolerances.size)
    if not (chord_tolerance > 0):
        raise MeshingError(f"triangulate: chord_tolerance must be positive, got {chord_tolerance!r}")
    disc = model.discretise(chord_tolerance, h_min)
    timings: dict[str, float] = {}

    M = 2 ** tree.max_level
    W = M + 1
    fs = tree.finest_size
    origin = np.asarray(tree.origin, dtype=np.float64)
    lvl = tree.level.astype(np.int64)
    side = (2 ** (tree.max_level - lvl)).astype(np.int64)
    ax, ay = tree.anchor[:, 0].astype(np.int64), tree.anchor[:, 1].astype(np.int64)
    n_leaves = tree.n_leaves

    # ---- grid points: leaf corners (keys on the finest grid) ---------------------------------------
    cx = np.stack([ax, ax + side, ax + side, ax], axis=1)
    cy = np.stack([ay, ay, ay + side, ay + side], axis=1)
    ckeys = cx * W + cy  # (n, 4)
    gkeys, ginv = np.unique(ckeys.ravel(), return_inverse=True)
    corner_g = ginv.reshape(-1, 4)
    # hanging midpoints: the side midpoint is a corner of some leaf
    half = side // 2
    mx = np.stack([ax + half, ax + side, ax + half, ax], axis=1)
    my = np.stack([ay, ay + half, ay + side, ay + half], axis=1)
    mkeys = mx * W + my
    pos = np.searchsorted(gkeys, mkeys)
    pos_c = np.minimum(pos, len(gkeys) - 1)
    has_mid = (gkeys[pos_c] == mkeys) & (side[:, None] >= 2)
    mid_g = np.where(has_mid, pos_c, -1)
    gxy0 = origin + np.column_stack([gkeys // W, gkeys % W]).astype(np.float64) * fs
    # local size h of each grid point: smallest side of the leaves it is a corner of
    gh = np.full(len(gkeys), np.inf)
    np.minimum.at(gh, corner_g.ravel(), np.repeat(side.astype(np.float64) * fs, 4))

    # ---- boundary polylines -------------------------------------------------------------------------
    curve_pts = [np.asarray(c.points, dtype=np.float64).reshape(-1, 2) for c in disc.curves]
    # straight edges need no interior points (their chords are exact): the crossings with the leaf sides
    # provide the vertices, so Homo leaves along a straight boundary keep their templates
    drop = [p[1:-1] for c, p in zip(disc.curves, curve_pts) if c.straight and len(p) > 2]
    curve_pts = [p[[0, -1]] if (c.straight and len(p) > 2) else p for c, p in zip(disc.curves, curve_pts)]
    # curved edges: thin the polyline to the LOCAL leaf side (the discretisation used the finest one)
    # while keeping every chord within the chord tolerance of the true curve
    n_decimated = 0
    if decimate:
        curve_pts, removed = _decimate_curves(model, tree, disc, curve_pts, float(chord_tolerance))
        drop += removed
        n_decimated = int(sum(len(r) for r in removed))
    drop_tree = cKDTree(np.vstack(drop)) if drop else None
    verts = np.asarray(disc.vertices, dtype=np.float64).reshape(-1, 2)
    all_curve = np.vstack(curve_pts) if curve_pts else np.zeros((0, 2))

    # ---- snapping -------------------------------------------------------------------------------------
    gxy = gxy0.copy()
    moved = np.zeros(len(gkeys), bool)
    # with every leaf in the zone and no size bound (triangulation="delaunay"), the pieces are the regions
    # themselves (DELAUNAY_WITHOUT_PIECES): the leaf sides would be dropped from the PSLG anyway; and no
    # grid point is snapped (a snapped point only served the leaf pieces; on a region ring it is one more
    # boundary vertex, often close to a polyline vertex: a short segment that Triangle refines around)
    no_pieces = bool((DELAUNAY_WITHOUT_PIECES if _without_pieces is None else _without_pieces) and all_zone and zone
                     and min_angle > 0 and not quads and not np.isfinite(z_area))
    # with the templates, the zone's pieces are the regions minus the template leaves outside it
    # (TEMPLATES_WITHOUT_PIECES), not snapped either
    zone_pieces = bool((TEMPLATES_WITHOUT_PIECES if _without_pieces is None else _without_pieces) and not all_zone
                       and zone and min_angle > 0 and not quads)
    if snap > 0 and len(all_curve) >= 2 and not no_pieces and not zone_pieces:
        rad = snap * gh
        # only grid points of Het-Bound leaves can be within snap * h of a boundary (else the boundary
        # would run along a grid line, at distance 0 or at least one local leaf side)
        near = np.zeros(len(gkeys), bool)
        hbl = tree.type == int(QuadrantType.HET_BOUND)
        near[corner_g[hbl].ravel()] = True
        mh = mid_g[hbl]
        near[mh[mh >= 0]] = True
        rad = np.where(near, rad, 0.0)
        rmax = float(rad.max())
        cidx_near = np.flatnonzero(near)
        # 1) onto a polyline vertex
        vt = cKDTree(all_curve)
        dv = np.full(len(gkeys), np.inf)
        jv = np.zeros(len(gkeys), dtype=np.int64)
        dv[cidx_near], jv[cidx_near] = vt.query(gxy0[cidx_near], distance_upper_bound=rmax)
        jv = np.minimum(jv, len(all_curve) - 1)
        tgt = np.full_like(gxy0, np.nan)
        hitv = np.isfinite(dv) & (dv < rad)
        tgt[hitv] = all_curve[jv[hitv]]
        # 2) onto the nearest point of a chord: the target of the points without a vertex that close, and
        # the fallback of the others (when their vertex target is refused below)
        segs_a = np.vstack([p[:-1] for p in curve_pts if len(p) >= 2])
        segs_b = np.vstack([p[1:] for p in curve_pts if len(p) >= 2])
        tgt_c = np.full_like(gxy0, np.nan)
        if len(cidx_near):
            st = shapely.STRtree(shapely.linestrings(np.stack([segs_a, segs_b], axis=1)))
            (qi, si), dd = st.query_nearest(shapely.points(gxy0[cidx_near]), max_distance=rmax, return_distance=True, all_matches=False)
            ok = dd < rad[cidx_near[qi]]
            qi, si = qi[ok], si[ok]
            g = cidx_near[qi]
            a, b = segs_a[si], segs_b[si]
            d = b - a
            t = np.clip(np.einsum("ij,ij->i", gxy0[g] - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300), 0, 1)
            tgt_c[g] = a + t[:, None] * d
        tgt[~hitv] = tgt_c[~hitv]
        # a vertex target may fall back to the chord target (when that is a different point)
        alt = hitv & np.isfinite(tgt_c[:, 0]) & ~(np.hypot(*(tgt_c - tgt).T) <= tol)
        has = np.isfinite(tgt[:, 0])
        # never move a point that is already on the boundary
        has &= ~(np.hypot(*(tgt - gxy0).T) <= tol)
        # points inside the union of the kept leaves (all four quadrants around them kept: a corner covers
        # one quadrant, a hanging midpoint two) move freely; a point on the border of the kept leaves
        # moves only if its border sides lose no material (checked below)
        cov = np.bincount(corner_g.ravel(), minlength=len(gkeys))
        cov += 2 * np.bincount(mid_g[mid_g >= 0], minlength=len(gkeys))
        bs = np.zeros((0, 2), np.int64)
        if (has & (cov < 4)).any():
            # the border sides (used by one kept leaf), with that leaf
            ring_g = np.full((n_leaves, 8), -1, dtype=np.int64)
            ring_g[:, 0::2] = corner_g
            ring_g[:, 1::2] = mid_g
            a_list, b_list, l_list = [], [], []
            for k in range(8):
                a = ring_g[:, k]
                b = ring_g[:, (k + 1) % 8]
                b2 = ring_g[:, (k + 2) % 8]
                ok = a >= 0
                nb = np.where(b >= 0, b, b2)
                a_list.append(a[ok])
                b_list.append(nb[ok])
                l_list.append(np.flatnonzero(ok))
            sa, sb, sl = np.concatenate(a_list), np.concatenate(b_list), np.concatenate(l_list)
            # unique sides by one integer key (np.unique(axis=0) of the sorted pairs, several times faster)
            Wg = np.int64(max(len(gkeys), 1))
            sk, first, cnt = np.unique(np.minimum(sa, sb) * Wg + np.maximum(sa, sb), return_index=True,
                                       return_counts=True)
            uk = np.column_stack([sk // Wg, sk % Wg])
            one = cnt == 1
            bs, bs_leaf = uk[one], sl[first[one]]
            cand_b = (cov < 4) & (has | alt)
            sel_b = cand_b[bs[:, 0]] | cand_b[bs[:, 1]]
            bs, bs_leaf = bs[sel_b], bs_leaf[sel_b]
            if len(bs):
                obj = shapely.union_all([shapely.Polygon(rr[0], list(rr[1:])) for rr in disc.region_rings if len(rr)])
                shapely.prepare(obj)
                lb = tree.boxes()[bs_leaf]
                # the material in each side's leaf: made when a sweep's interior meets the material
                obj_leaf = np.full(len(bs), None, dtype=object)
        # per border side: whether its sweep was measured, with which moved ends (ta, tb), and the answer
        sw_seen = np.zeros(len(bs), bool)
        sw_ab = np.zeros((len(bs), 4))
        sw_lost = np.zeros(len(bs), bool)
        for _round in range(4 * len(gkeys) + 1):  # each round switches or stops a point: it terminates
            changed = False
            # two points never share a target: the farther one falls back to its chord target, or stays
            idx = np.flatnonzero(has)
            if len(idx) > 1:
                pairs = cKDTree(tgt[idx]).query_pairs(max(tol, 1e-6 * h_min), output_type="ndarray")
                if len(pairs):
                    dist = np.hypot(*(tgt - gxy0).T)
                    i, j = idx[pairs[:, 0]], idx[pairs[:, 1]]
                    far = np.unique(np.where(dist[i] >= dist[j], i, j))
                    sw, stop = far[alt[far]], far[~alt[far]]
                    tgt[sw] = tgt_c[sw]
                    alt[sw] = False
                    has[stop] = False
                    changed = True
            # a border side may not lose material: the area it sweeps inside its leaf holds none (e.g. the
            # void strip between a tight boundary and the root square); sweeping into the void next to the
            # kept leaves is fine (the pieces are clipped with the regions, and a sliver of material that
            # the Void quadrant held below the area tolerance is meshed instead of lost)
            mv_b = has & (cov < 4)
            chk = np.flatnonzero(mv_b[bs[:, 0]] | mv_b[bs[:, 1]]) if len(bs) else np.zeros(0, np.int64)
            if len(chk):
                e0, e1 = bs[chk, 0], bs[chk, 1]
                ta = np.where(has[e0][:, None], tgt[e0], gxy0[e0])
                tb = np.where(has[e1][:, None], tgt[e1], gxy0[e1])
                # a side whose ends are where they were when its sweep was last measured keeps its answer
                # (the sweep is the same quadrilateral; the rounds after the first change a few points)
                new_q = ~(sw_seen[chk] & np.all(sw_ab[chk] == np.hstack([ta, tb]), axis=1))
                lost = sw_lost[chk]
                if new_q.any():
                    cq = chk[new_q]
                    quad = np.stack([gxy0[e0[new_q]], gxy0[e1[new_q]], tb[new_q], ta[new_q]], axis=1)
                    sw_ = shapely.make_valid(shapely.polygons(quad))
                    # a sweep whose interior misses the material's (an exact predicate, ~3 us against ~20 us
                    # for an overlay, and the material of its leaf is then not needed) loses none: the
                    # overlay's area would be 0
                    meet = shapely.relate_pattern(obj, sw_, "T********")
                    lq = np.zeros(len(cq), bool)
                    if meet.any():
                        cm = cq[meet]
                        todo = cm[np.array([g is None for g in obj_leaf[cm]], dtype=bool)]
                        if len(todo):
                            b_ = lb[todo]
                            obj_leaf[todo] = shapely.intersection(obj, shapely.box(b_[:, 0], b_[:, 1], b_[:, 2], b_[:, 3]))
                        lq[meet] = shapely.area(shapely.intersection(sw_[meet], obj_leaf[cm])) > model.tolerances.area
                    lost[new_q] = lq
                    sw_seen[cq] = True
                    sw_ab[cq] = np.hstack([ta[new_q], tb[new_q]])
                    sw_lost[cq] = lost[new_q]
                if lost.any():
                    bad = np.unique(bs[chk[lost]].ravel())
                    bad = bad[mv_b[bad]]
                    sw, stop = bad[alt[bad]], bad[~alt[bad]]
                    tgt[sw] = tgt_c[sw]
                    alt[sw] = False
                    has[stop] = False
                    changed = True
            if not changed:
                break
        gxy[has] = tgt[has]
        moved = has
    n_snapped = int(moved.sum())

    # ---- the global point table -----------------------------------------------------------------------
    Pt = _Points(tol)
    vid = Pt.add(verts)
    curve_ids_flat = Pt.add(all_curve)
    gid = Pt.add(gxy)  # grid points (snapped ones coincide with boundary vertices where they were snapped)
    c_off = np.concatenate([[0], np.cumsum([len(p) for p in curve_pts])]).astype(np.int64)
    # region rings as ids
    ring_list = [np.asarray(r, dtype=np.float64).reshape(-1, 2) for rr in disc.region_rings for r in rr]
    if drop_tree is not None:
        vt_keep = cKDTree(verts) if len(verts) else None
        def _keep(r: NDArray[np.float64]) -> NDArray[np.float64]:
            d, _ = drop_tree.query(r, distance_upper_bound=tol)
            rm = np.isfinite(d)
            if vt_keep is not None and rm.any():
                dv, _ = vt_keep.query(r[rm], distance_upper_bound=tol)
                rm[np.flatnonzero(rm)[np.isfinite(dv)]] = False
            return r[~rm]
        ring_list = [_keep(r) for r in ring_list]
    ring_reg = np.concatenate([[ri] * len(rr) for ri, rr in enumerate(disc.region_rings)] or [[]]).astype(np.int64)
    ring_hole = np.concatenate([[0] + [1] * (len(rr) - 1) for rr in disc.region_rings if len(rr)] or [[]]).astype(bool)
    r_off = np.concatenate([[0], np.cumsum([len(r) for r in ring_list])]).astype(np.int64)
    r_ids = Pt.add(np.vstack(ring_list)) if ring_list else np.zeros(0, np.int64)
    # insert snapped points into rings and curves
    snapped_ids = np.unique(gid[moved])
    if len(snapped_ids):
        st_tree = cKDTree(Pt.xy[snapped_ids])
        r_ids, r_off, _ = _densify(r_ids, r_off, True, Pt.xy, st_tree, tol, snapped_ids)
        curve_ids_flat, c_off, _ = _densify(curve_ids_flat, c_off, False, Pt.xy, st_tree, tol, snapped_ids)
    r_ids, r_off, r_valid = _clean_rings(r_ids, r_off)
    timings["snap"] = time.perf_counter() - t0

    # ---- region polygons ---------------------------------------------------------------------------
    def _region_polygons(r_ids: NDArray[np.int64], r_off: NDArray[np.int64], r_valid: NDArray[np.bool_]) -> list[Any]:
        out = []
        for r in range(model.n_regions):
            rings = np.flatnonzero(ring_reg == r)
            shells = [Pt.xy[r_ids[r_off[i]:r_off[i + 1]]] for i in rings if not ring_hole[i] and r_valid[i]]
            holes = [Pt.xy[r_ids[r_off[i]:r_off[i + 1]]] for i in rings if ring_hole[i] and r_valid[i]]
            if not shells:
                out.append(shapely.Polygon())
                continue
            shell_polys = [shapely.Polygon(s) for s in shells]
            poly = shapely.union_all(shell_polys) if len(shell_polys) > 1 else shell_polys[0]
            if holes:
                poly = shapely.difference(poly, shapely.union_all([shapely.Polygon(h) for h in holes]))
            out.append(poly)
        return out

    region_polys = _region_polygons(r_ids, r_off, r_valid)
    for p in region_polys:
        shapely.prepare(p)

    # ---- leaf rings (ids of corners and hanging midpoints, CCW) -------------------------------------
    lr = np.full((n_leaves, 8), -1, dtype=np.int64)
    lr[:, 0::2] = gid[corner_g]
    lr[:, 1::2] = np.where(mid_g >= 0, gid[np.maximum(mid_g, 0)], -1)
    lmask = (lr >= 0)
    leaf_ids = lr[lmask]
    leaf_off = np.concatenate([[0], np.cumsum(lmask.sum(1))]).astype(np.int64)
    g_moved_leaf = np.zeros(n_leaves, bool)
    for k in range(4):
        g_moved_leaf |= moved[corner_g[:, k]]
        g_moved_leaf |= (mid_g[:, k] >= 0) & moved[np.maximum(mid_g[:, k], 0)]

    is_homo = tree.type == int(QuadrantType.HOMO)
    # which Homo, undeformed leaves have extra global points on their sides?
    cand = np.flatnonzero(is_homo & ~g_moved_leaf)
    # only points that are not unmoved grid points can be extra: on a side of a balanced leaf the only
    # grid points are its corners and its hanging midpoint, both already in its ring
    maybe = np.ones(len(Pt.xy), bool)
    maybe[gid[~moved]] = False
    maybe_ids = np.flatnonzero(maybe)
    extra = np.zeros(len(cand), bool)
    if len(maybe_ids):
        # only the leaves near such a point can get one (an undeformed leaf's ring is its box, within tol)
        near = np.flatnonzero(_boxes_near(tree.boxes()[cand], Pt.xy[maybe_ids], Pt.xy[maybe_ids], 4 * tol))
        sub_ids, sub_off = _gather(leaf_ids, leaf_off, cand[near])
        _, new_off, _ = _densify(sub_ids, sub_off, True, Pt.xy, cKDTree(Pt.xy[maybe_ids]), tol, maybe_ids)
        extra[near] = np.diff(new_off) > np.diff(sub_off)
    template = np.zeros(n_leaves, bool)
    template[cand[~extra]] = True
    to_cdt_homo = cand[extra]
    timings["leaf_rings"] = time.perf_counter() - t0

    def _grazed(cands: NDArray[np.int64], parts: NDArray[Any]) -> NDArray[np.int64]:
        """The template leaves of ``cands`` with a point of the pieces ``parts``' rings on a side (within
        ``tol``): the boundary grazes them, so they cannot keep their templates."""
        pxy = shapely.get_coordinates(shapely.get_rings(parts))
        tflat, toff = _gather(leaf_ids, leaf_off, cands)
        tnxt = np.arange(len(tflat)) + 1
        tnxt[toff[1:] - 1] = toff[:-1]
        seg_g, _, _ = _segments_points(Pt.xy[tflat], Pt.xy[tflat[tnxt]], pxy, cKDTree(pxy), tol)
        if len(seg_g) == 0:
            return np.zeros(0, np.int64)
        owner_g = np.repeat(np.arange(len(cands)), np.diff(toff))
        return cands[np.unique(owner_g[seg_g])]

    def _split_rings(r_ids: NDArray[np.int64], r_off: NDArray[np.int64], locate: Any,
                     ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
        """The region rings (flat ids, offsets) with the global points on them and their segments longer than
        the leaf sides along them split (the pieces' crossings with the leaf sides did it); returns the rings
        and the ids of the split points."""
        split_ids = np.zeros(0, np.int64)
        # the region rings get the global points on them (grid points on a boundary along a leaf side)
        r_ids, r_off, _ = _densify(r_ids, r_off, True, Pt.xy, Pt.tree, tol)
        # then their segments longer than the leaf sides along them are split (the crossings with the leaf
        # sides did it with the pieces; a straight edge keeps only its end points): into the fewest parts no
        # longer than the local leaf side (the smaller of the leaves on either side, sampled every finest side)
        ri, roff = r_ids, r_off
        nxt = np.arange(len(ri)) + 1
        nxt[roff[1:] - 1] = roff[:-1]
        a_id, b_id = np.minimum(ri, ri[nxt]), np.maximum(ri, ri[nxt])
        segs = np.unique(np.column_stack([a_id, b_id]), axis=0)
        A, B = Pt.xy[segs[:, 0]], Pt.xy[segs[:, 1]]
        D_ = B - A
        L = np.hypot(D_[:, 0], D_[:, 1])
        long_ = np.flatnonzero(L > fs * (1 + 1e-9))
        new_pts = []
        if len(long_):
            # samples at the middles of ns equal intervals (not at the ends: a neighbour there is not along it)
            ns = np.ceil(L[long_] / fs * (1 - 1e-9)).astype(np.int64)
            own = np.repeat(np.arange(len(long_)), ns)
            tt_ = (np.arange(len(own)) - np.repeat(np.cumsum(ns) - ns, ns) + 0.5) / np.repeat(ns, ns)
            sa, sd, sl = A[long_][own], D_[long_][own], L[long_][own]
            nrm = np.column_stack([-sd[:, 1], sd[:, 0]]) / sl[:, None] * (1e-6 * fs)
            base_ = sa + tt_[:, None] * sd
            hs = np.full(len(own), np.inf)
            for off_ in (nrm, -nrm):
                lf = locate(base_ + off_)
                hs = np.minimum(hs, np.where(lf >= 0, sides_all[np.maximum(lf, 0)], np.inf))
            hs = np.where(np.isfinite(hs), hs, fs)
            starts_ = np.cumsum(ns) - ns
            # the parts each long segment needs (F[-1] below), for the segments of at most SPLIT_TABLE_WIDTH
            # samples at once: the rows of a zero-padded table summed along them by cumsum, the sequential
            # sum of the loop's cumsum bit for bit (the padding 0.0 adds nothing); most need one part (the
            # plate with holes (6, 0.1): 439 long segments, none split: 2.6 ms of Python per run in the loop
            # over all of them). The longer ones (paper example (7, 0.1): 286 long segments of up to 1781
            # samples, 5903 in all; a table as wide as the widest would hold 509k entries) and those that
            # split go through the loop.
            narrow = np.flatnonzero(ns <= SPLIT_TABLE_WIDTH)
            one_part = np.zeros(len(long_), bool)
            if len(narrow):
                sel = np.repeat(ns <= SPLIT_TABLE_WIDTH, ns)
                rows = np.cumsum(ns <= SPLIT_TABLE_WIDTH)[own[sel]] - 1  # the table row of each sample
                tab = np.zeros((len(narrow), int(ns[narrow].max())))
                tab[rows, (np.arange(len(own)) - np.repeat(starts_, ns))[sel]] = (L[long_][own] / hs / ns[own])[sel]
                one_part[narrow] = np.ceil(np.cumsum(tab, axis=1)[:, -1] - 1e-9) <= 1
            split_q = np.flatnonzero(~one_part)
            for q in split_q.tolist():
                si = int(long_[q])
                h_ = hs[starts_[q]:starts_[q] + ns[q]]
                F = np.concatenate([[0.0], np.cumsum(L[si] / h_ / ns[q])])  # parts needed up to each interval end
                k = int(np.ceil(F[-1] - 1e-9))
                if k > 1:
                    tk = np.interp(np.arange(1, k) * (F[-1] / k), F, np.linspace(0.0, 1.0, ns[q] + 1))
                    new_pts.append(A[si] + tk[:, None] * D_[si])
        if new_pts:
            split_ids = np.unique(Pt.add(np.vstack(new_pts)))
            r_ids, r_off, _ = _densify(r_ids, r_off, True, Pt.xy, cKDTree(Pt.xy[split_ids]), tol, split_ids)
        return r_ids, r_off, split_ids

    boxes = tree.boxes()
    n_grazed = 0
    split_ids = np.zeros(0, np.int64)
    if no_pieces:
        from meshing.delaunay import leaf_locator

        locate = leaf_locator(tree)
        r_ids, r_off, split_ids = _split_rings(r_ids, r_off, locate)
        region_polys = _region_polygons(r_ids, r_off, r_valid)
        parts, pidx = shapely.get_parts(np.asarray(region_polys, dtype=object), return_index=True)
        okp_ = (shapely.get_type_id(parts) == 3) & ~shapely.is_empty(parts)
        parts, preg = parts[okp_], pidx[okp_].astype(np.int64)
        pleaf = np.full(len(parts), -1, np.int64)
        template[:] = False
    elif zone_pieces and not ((~template).any() or (ZONE_PAST_DEPTH and past_depth != 0
                                                    and (template & np.asarray(tree.above_alpha, bool)).any())):
        # every leaf a template and none past the depth limit: no zone (VM305: 6 ms instead of 15)
        parts, preg, pleaf = np.zeros(0, dtype=object), np.zeros(0, np.int64), np.zeros(0, np.int64)
        locate = None
        zone_ring = (np.flatnonzero(template), np.zeros(int(template.sum()), bool))
    elif zone_pieces:
        from meshing.delaunay import leaf_locator

        locate = leaf_locator(tree)
        r_ids, r_off, split_ids = _split_rings(r_ids, r_off, locate)
        region_polys = _region_polygons(r_ids, r_off, r_valid)
        # the zone (as the zone section below makes it from the leaf pieces): every leaf that is not a
        # template, the ring_layers of template leaves around them and the template leaves the depth limit
        # left above alpha; its pieces: each region minus the template leaves outside it (one overlay per
        # region). A template leaf outside it on whose side a piece has a point (the boundary grazes it)
        # stops being a template (as n_grazed_leaves with the leaf pieces) and the zone is made again.
        for _ in range(n_leaves + 1):
            tl_z = np.flatnonzero(template)
            ring_z = np.zeros(len(tl_z), bool)
            if len(tl_z):
                tbz = boxes[tl_z]
                tbz_boxes = shapely.box(tbz[:, 0], tbz[:, 1], tbz[:, 2], tbz[:, 3])
                tstz = shapely.STRtree(tbz_boxes)
                nz = np.flatnonzero(~template)
                if len(nz):
                    zb = boxes[nz]
                    _, ti = tstz.query(shapely.box(zb[:, 0], zb[:, 1], zb[:, 2], zb[:, 3]), predicate="intersects")
                    ring_z[ti] = True
                if ZONE_PAST_DEPTH and past_depth != 0:
                    ring_z |= np.asarray(tree.above_alpha, bool)[tl_z]
                for _layer in range(ring_layers - 1):  # type: ignore[operator]
                    _, tj = tstz.query(tbz_boxes[ring_z], predicate="intersects")
                    ring_z[tj] = True
            out_t = tl_z[~ring_z]
            if len(out_t):
                flat, off = _gather(leaf_ids, leaf_off, out_t)
                tpoly = shapely.polygons(shapely.linearrings(Pt.xy[flat], indices=np.repeat(np.arange(len(out_t)), np.diff(off))))
                # the template leaves' rings (corners and hanging midpoints: the shared sides match vertex for
                # vertex) are a coverage: its union by edges, 10x faster than the overlay union (paper example
                # 943 leaves: 1.6 against 17 ms); checked by the area
                tunion = shapely.coverage_union_all(tpoly)
                if not abs(shapely.area(tunion) - float(shapely.area(tpoly).sum())) <= model.tolerances.area:
                    tunion = shapely.union_all(tpoly)  # pragma: no cover - not a coverage after all
                geoms = np.asarray([p if p.is_empty else shapely.difference(p, tunion) for p in region_polys], dtype=object)
            else:
                geoms = np.asarray(region_polys, dtype=object)
            parts, pidx = shapely.get_parts(geoms, return_index=True)
            okp_ = (shapely.get_type_id(parts) == 3) & ~shapely.is_empty(parts)
            parts, preg = parts[okp_], pidx[okp_].astype(np.int64)
            pa = shapely.area(parts)
            big = (pa > model.tolerances.area) | (pa > 0.5 * model.tolerances.geometry * shapely.length(parts))
            parts, preg = parts[big], preg[big]
            pleaf = np.full(len(parts), -1, np.int64)
            if len(out_t) == 0 or len(parts) == 0:
                break
            grazed = _grazed(out_t, parts)
            if len(grazed) == 0:
                break
            template[grazed] = False
            n_grazed += len(grazed)
        zone_ring = (tl_z, ring_z)
    else:
        locate = None
        # ---- pieces: clip region polygons with the leaf polygons ---------------------------------------
        clip = np.flatnonzero(~template)
        boxes = tree.boxes()
        piece_geoms: list[Any] = []
        piece_reg: list[NDArray[np.int64]] = []
        piece_leaf: list[NDArray[np.int64]] = []
        # (a) Homo leaves with extra side points and no deformation: the leaf polygon itself is the piece
        homo_extra = np.zeros(n_leaves, bool)
        homo_extra[to_cdt_homo] = True
        clip = clip[~homo_extra[clip]]
        if len(to_cdt_homo):
            flat, off = _gather(leaf_ids, leaf_off, to_cdt_homo)
            rings = shapely.linearrings(Pt.xy[flat], indices=np.repeat(np.arange(len(to_cdt_homo)), np.diff(off)))
            piece_geoms.append(shapely.polygons(rings))
            piece_reg.append(tree.region[to_cdt_homo].astype(np.int64))
            piece_leaf.append(to_cdt_homo.astype(np.int64))
        # (b) the others: clip with every region whose bbox meets the leaf
        rb = np.array([p.bounds if not p.is_empty else (np.inf, np.inf, -np.inf, -np.inf) for p in region_polys])

        def _clip_pieces(clip: NDArray[np.int64]) -> None:
            """Append to piece_geoms/piece_reg/piece_leaf the region polygons clipped with the leaves ``clip``
            (their moved ring when deformed, else their box)."""
            if len(clip) == 0:
                return
            deformed = g_moved_leaf[clip]
            # bounding boxes of deformed leaves (of their moved ring)
            bx = boxes[clip].copy()
            if deformed.any():
                dl = clip[deformed]
                flat, off = _gather(leaf_ids, leaf_off, dl)
                owner = np.repeat(np.arange(len(dl)), np.diff(off))
                xy = Pt.xy[flat]
                lo = np.full((len(dl), 2), np.inf)
                hi = np.full((len(dl), 2), -np.inf)
                np.minimum.at(lo, owner, xy)
                np.maximum.at(hi, owner, xy)
                bx[deformed] = np.hstack([lo, hi])
                def_polys = shapely.polygons(shapely.linearrings(xy, indices=owner))
            for r in range(model.n_regions):
                if region_polys[r].is_empty:
                    continue
                hit = ~((bx[:, 0] >= rb[r, 2]) | (bx[:, 2] <= rb[r, 0]) | (bx[:, 1] >= rb[r, 3]) | (bx[:, 3] <= rb[r, 1]))
                sel = np.flatnonzero(hit)
                if len(sel) == 0:
                    continue
                bxs = shapely.box(bx[sel, 0], bx[sel, 1], bx[sel, 2], bx[sel, 3])
                # the boxes that meet the (prepared) region only: the others' intersections are empty (the
                # pieces drop them), and the predicate costs ~1 us a box against ~25-45 us for an overlay
                meet = shapely.intersects(region_polys[r], bxs)
                if not meet.all():
                    sel, bxs = sel[meet], bxs[meet]
                    if len(sel) == 0:
                        continue
                if len(sel) >= CLIP_WINDOW_MIN_BOXES and shapely.get_num_coordinates(region_polys[r]) >= CLIP_WINDOW_MIN_VERTICES:
                    g = _windowed_intersection(region_polys[r], bxs, bx[sel])
                else:
                    g = shapely.intersection(region_polys[r], bxs)
                dsel = deformed[sel]
                if dsel.any():
                    dpos = np.cumsum(deformed) - 1  # index into def_polys
                    g[dsel] = shapely.intersection(g[dsel], def_polys[dpos[sel[dsel]]])
                piece_geoms.append(g)
                piece_reg.append(np.full(len(sel), r, dtype=np.int64))
                piece_leaf.append(clip[sel].astype(np.int64))

        def _pieces() -> tuple[NDArray[Any], NDArray[np.int64], NDArray[np.int64]]:
            """The polygon parts of the pieces so far (parts, region, leaf), slivers dropped."""
            if not piece_geoms:
                return np.zeros(0, dtype=object), np.zeros(0, np.int64), np.zeros(0, np.int64)
            geoms = np.concatenate(piece_geoms)
            regs = np.concatenate(piece_reg)
            leafs = np.concatenate(piece_leaf)
            parts, pidx = shapely.get_parts(geoms, return_index=True)
            ispoly = shapely.get_type_id(parts) == 3
            parts, preg, pleaf = parts[ispoly], regs[pidx[ispoly]], leafs[pidx[ispoly]]
            # drop the slivers that clipping leaves along a leaf side (mean width below the geometric
            # tolerance); a small piece that is not thin is material (e.g. the tip of a corner between two
            # curves cut off by a leaf side) and is kept, else the mesh would have a hole there
            pa = shapely.area(parts)
            big = (pa > model.tolerances.area) | (pa > 0.5 * model.tolerances.geometry * shapely.length(parts))
            return parts[big], preg[big], pleaf[big]

        _clip_pieces(clip)
        parts, preg, pleaf = _pieces()
        # a Homo leaf whose corner or side the boundary only grazes (material below the quadtree's resolution
        # on the other side) was taken as a template above, but its cut neighbours' pieces have the crossing
        # points on the shared sides: such leaves are clipped too (else the crossings are hanging nodes on
        # their template sides; without snapping nothing moves a grid point onto such a boundary). Clipping
        # them can put crossings on further template sides: repeat until none gets one.
        n_grazed = 0
        for _ in range(n_leaves):
            tl_g = np.flatnonzero(template)
            if len(tl_g) == 0 or len(parts) == 0:
                break
            # only the template leaves near a piece can have one of its points on a side
            pb = shapely.bounds(parts)
            tl_g = tl_g[_boxes_near(boxes[tl_g], pb[:, :2], pb[:, 2:], 4 * tol)]
            if len(tl_g) == 0:
                break
            grazed = _grazed(tl_g, parts)
            if len(grazed) == 0:
                break
            template[grazed] = False
            n_grazed += len(grazed)
            _clip_pieces(grazed)
            parts, preg, pleaf = _pieces()
    timings["clip"] = time.perf_counter() - t0

    # ---- gather global points on every piece ring, then CDT ------------------------------------------
    rings, ring_piece = shapely.get_rings(parts, return_index=True)
    coords, cidx = shapely.get_coordinates(rings, return_index=True)
    # drop the closing point of each ring
    last = np.r_[cidx[1:] != cidx[:-1], True] if len(cidx) else np.zeros(0, bool)
    coords, cidx = coords[~last], cidx[~last]
    pc_ids = Pt.add(coords)
    p_off = np.concatenate([[0], np.cumsum(np.bincount(cidx, minlength=len(rings)))]).astype(np.int64)
    pc_ids, p_off, n_ins = _densify(pc_ids, p_off, True, Pt.xy, Pt.tree, tol)
    pc_ids, p_off, p_valid = _clean_rings(pc_ids, p_off)
    lens = np.diff(p_off)
    ring_of = np.repeat(np.arange(len(rings)), lens)
    keep_r = p_valid[ring_of]
    compact = np.cumsum(p_valid) - 1
    ring_geom = np.empty(len(rings), dtype=object)
    if keep_r.any():
        ring_geom[p_valid] = shapely.linearrings(Pt.xy[pc_ids[keep_r]], indices=compact[ring_of[keep_r]])
    # group rings into polygons: first ring of each piece is the exterior
    first = np.r_[True, ring_piece[1:] != ring_piece[:-1]] if len(ring_piece) else np.zeros(0, bool)
    n_holes = np.bincount(ring_piece, minlength=len(parts)) - 1
    polys = np.empty(len(parts), dtype=object)
    simple = np.flatnonzero(n_holes == 0)
    ext_ring = np.flatnonzero(first)
    ok_simple = p_valid[ext_ring[simple]]
    polys[simple[ok_simple]] = shapely.polygons(ring_geom[ext_ring[simple[ok_simple]]])
    for pi in np.flatnonzero(n_holes > 0):
        rr = np.flatnonzero(ring_piece == pi)
        if not p_valid[rr[0]]:
            continue
        polys[pi] = shapely.Polygon(ring_geom[rr[0]], [ring_geom[j] for j in rr[1:] if p_valid[j]])
    okp = np.array([p is not None for p in polys], dtype=bool)
    polys, preg, pleaf = polys[okp], preg[okp], pleaf[okp]
    timings["gather"] = time.perf_counter() - t0

    def _cdt() -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
        """The plain CDT of every piece: (triangles (t, 3) global ids, regions (t,), piece of each)."""
        tri_coll = shapely.constrained_delaunay_triangles(polys)
        tris, tidx_ = shapely.get_parts(tri_coll, return_index=True)
        tc = shapely.get_coordinates(tris).reshape(-1, 4, 2)[:, :3]
        j = Pt.ids_of(tc.reshape(-1, 2), tol)
        if j is None:
            raise MeshingError("triangulate: a CDT triangle vertex is not a global point (internal error)")
        return j.reshape(-1, 3), preg[tidx_], tidx_

    # with a zone run (both modes) the CDT is only the fallback of a rejected zone run (its triangles are
    # thrown away when the zone succeeds: 9 ms of the turbine blade's (4, 0.5) templates triangulation):
    # made then (it does not change the point table, so the meshes are the same)
    lazy_cdt = zone and min_angle > 0
    if lazy_cdt:
        cdt_tri, cdt_reg, tidx = np.zeros((0, 3), np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
    else:
        cdt_tri, cdt_reg, tidx = _cdt()
    timings["cdt"] = time.perf_counter() - t0
    n_refined, n_steiner = 0, 0

    def leaf_poly(leaf: int) -> Any:
        return shapely.Polygon(Pt.xy[leaf_ids[leaf_off[leaf]:leaf_off[leaf + 1]]])

    zone_info: dict[str, Any] = {}
    # template leaves the depth limit left above alpha (ZONE_PAST_DEPTH): the zone refines them further
    past_tpl = (template & np.asarray(tree.above_alpha, bool)
                if (ZONE_PAST_DEPTH and past_depth != 0 and not all_zone and not quads) else None)
    if past_tpl is not None and not past_tpl.any():
        past_tpl = None
    if min_angle > 0 and ((len(polys) if lazy_cdt else len(cdt_tri)) or (all_zone and zone)
                          or (zone and past_tpl is not None)):
        zres = None
        if zone:
            # the zone grows by a ring of template leaves (every template leaf touching a cut leaf), and by
            # the template leaves on whose sides Triangle put a Steiner point, until none does: the
            # remaining templates then conform with the zone exactly
            protected = np.zeros(len(Pt.xy), bool)
            protected[gid] = True
            protected[curve_ids_flat] = True
            protected[vid] = True
            protected[split_ids] = True
            tl_ = np.flatnonzero(template)
            in_ring = np.zeros(len(tl_), bool)
            if not all_zone:  # with every leaf in the zone the templates' boxes are not needed
                tb_ = boxes[tl_]
                tpl_boxes = shapely.box(tb_[:, 0], tb_[:, 1], tb_[:, 2], tb_[:, 3])
                tst = shapely.STRtree(tpl_boxes)
            if all_zone:
                in_ring[:] = True
            elif zone_pieces:  # the zone of the region pieces (made with them above)
                assert np.array_equal(zone_ring[0], tl_)
                in_ring = zone_ring[1].copy()
            else:
                zl = np.unique(pleaf)
                zb = boxes[zl]
                _, ti = tst.query(shapely.box(zb[:, 0], zb[:, 1], zb[:, 2], zb[:, 3]), predicate="intersects")
                in_ring[ti] = True
                if past_tpl is not None:
                    in_ring |= past_tpl[tl_]

            def _neighbours(sel: NDArray[np.bool_]) -> NDArray[np.bool_]:
                _, tj = tst.query(tpl_boxes[sel], predicate="intersects")
                out_ = np.zeros(len(tl_), bool)
                out_[tj] = True
                return out_

            for _ in range(0 if (all_zone or zone_pieces) else ring_layers - 1):  # type: ignore[operator]
                in_ring |= _neighbours(in_ring)
            from meshing.delaunay import refine_delaunay

            for _round in range(ZONE_ROUNDS):
                ring = tl_[in_ring]
                if zone_pieces:  # the zone's template leaves are in the region pieces already
                    ring = ring[:0]
                flat, off = _gather(leaf_ids, leaf_off, ring)
                rpoly = shapely.polygons(shapely.linearrings(Pt.xy[flat], indices=np.repeat(np.arange(len(ring)), np.diff(off)))) if len(ring) else np.zeros(0, dtype=object)
                zpolys = np.concatenate([polys, rpoly])
                zreg = np.concatenate([preg, tree.region[ring].astype(np.int64)])
                zleaf = np.concatenate([pleaf, ring.astype(np.int64)])
                # one refinement loop for both modes (meshing.delaunay): the zone's pieces, refined for
                # quality, by alpha and, with the templates, by ZONE_AREA x the square of the leaf side
                zres = refine_delaunay(model, tree, zpolys, zreg, zleaf, Pt, tol, min(float(min_angle), ZONE_MAX_ANGLE),
                                       model.tolerances.area, protected, zone_area=z_area, locate=locate,
                                       past_depth=past_depth)
                if zres is None:
                    break
                new_xy = zres[3]
                grow = np.zeros(len(tl_), bool)
                if len(new_xy) and not all_zone:  # with every leaf in the zone none can join
                    _, hit = tst.query(shapely.points(new_xy), predicate="dwithin", distance=tol)
                    grow[hit] = True
                    grow &= ~in_ring
                log.debug("triangulate: zone round %d: %d template leaves join (%d element variations evaluated, "
                          "%d cached)", _round, int(grow.sum()), zres[2]["n_variation_evaluated"],
                          zres[2]["n_variation_cached"])
                if not grow.any() or _round == ZONE_ROUNDS - 1 or zone_pieces:  # (one round: its pieces are made once)
                    break
                in_ring |= _neighbours(grow)
                zres = None  # a template leaf got a side point: retry with it in the zone
            if zres is not None:
                template[tl_[in_ring]] = False
                if len(zres[3]):
                    Pt.xy = np.vstack([Pt.xy, zres[3]])
                    Pt._tree = None
                info_z = zres[2]
                info_z["rounds"] = _round + 1
                info_z["n_fixup_leaves"] = 0
                if grow.any():
                    # still growing after the last round: the few template leaves with a Steiner point on a
                    # side become plain CDT pieces of their ring with those points (conforming, their
                    # angles are not bounded)
                    fix = tl_[grow]
                    fflat, foff = _gather(leaf_ids, leaf_off, fix)
                    fflat, foff, _ = _densify(fflat, foff, True, Pt.xy, Pt.tree, tol)
                    fpoly = shapely.polygons(shapely.linearrings(Pt.xy[fflat], indices=np.repeat(np.arange(len(fix)), np.diff(foff))))
                    ftri, fidx = shapely.get_parts(shapely.constrained_delaunay_triangles(fpoly), return_index=True)
                    fc = shapely.get_coordinates(ftri).reshape(-1, 4, 2)[:, :3]
                    dd, jj = Pt.tree.query(fc.reshape(-1, 2), distance_upper_bound=tol)
                    if not np.all(np.isfinite(dd)):
                        raise MeshingError("triangulate: a fix-up CDT vertex is not a global point (internal error)")
                    template[fix] = False
                    f_tri, f_reg = jj.reshape(-1, 3).astype(np.int64), tree.region[fix][fidx].astype(np.int64)
                    if ZONE_FIXUP_QUALITY:
                        # the leaves whose CDT has an angle below the bound: one Triangle run each, no
                        # Steiner point on their sides (YY: the zone and the templates around conform)
                        f_tri, f_reg, n_fq, n_fs = _refine_pieces(
                            fpoly, tree.region[fix].astype(np.int64), fix.astype(np.int64), leaf_poly, f_tri, fidx,
                            Pt, tol, min(float(min_angle), ZONE_MAX_ANGLE), model.tolerances.area)
                        info_z["n_fixup_refined"] = int(n_fq)
                        info_z["n_steiner"] += int(n_fs)
                    zres = (np.vstack([zres[0], f_tri]), np.concatenate([zres[1], f_reg]), info_z)
                    info_z["n_fixup_leaves"] = int(len(fix))
                    log.debug("triangulate: zone still growing after %d rounds; %d template leaves fixed up on their "
                              "own (%s)", ZONE_ROUNDS, len(fix),
                              f"{info_z['n_fixup_refined']} by Triangle" if ZONE_FIXUP_QUALITY else "CDT")
                else:
                    zres = zres[:3]
        if zres is None and (no_pieces or zone_pieces):
            # the run over the regions was rejected: the leaf pieces (and their fallback)
            log.debug("triangulate: the delaunay run over the regions was rejected; the leaf pieces used")
            return triangulate(model, tree, chord_tolerance=chord_tolerance, snap=snap, quads=quads,
                               decimate=decimate, min_angle=min_angle, zone=zone, ring_layers=ring_layers,
                               zone_area=zone_area, past_depth=past_depth, _without_pieces=False)
        if zres is not None:
            cdt_tri, cdt_reg, zone_info = zres
            n_refined, n_steiner = len(polys), zone_info["n_steiner"]
        else:
            if zone:
                log.warning("triangulate: the zone triangulation was rejected (see the debug log); per-leaf "
                            "refinement used")
            if lazy_cdt:
                cdt_tri, cdt_reg, tidx = _cdt()
            cdt_tri, cdt_reg, n_refined, n_steiner = _refine_pieces(polys, preg, pleaf, leaf_poly, cdt_tri, tidx, Pt,
                                                                    tol, float(min_angle), model.tolerances.area)
    timings["refine"] = time.perf_counter() - t0

    # ---- templates -----------------------------------------------------------------------------------
    tl = np.flatnonzero(template)
    conf = (has_mid[tl] * (1 << np.arange(4))).sum(1)
    loc = np.zeros((len(tl), 9), dtype=np.int64)
    loc[:, 0:4] = lr[tl, 0::2]
    loc[:, 4:8] = np.maximum(lr[tl, 1::2], 0)
    need_c = np.isin(conf, [m for m in range(16) if (TEMPLATES[m] == 8).any()])
    if need_c.any():
        b = boxes[tl[need_c]]
        centres = np.column_stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2])
        loc[need_c, 8] = len(Pt.xy) + np.arange(need_c.sum())
        Pt.xy = np.vstack([Pt.xy, centres])
        Pt._tree = None
    tpl_tris, tpl_reg, quad_list, quad_reg = [], [], [], []
    for m in range(16):
        sel = np.flatnonzero(conf == m)
        if len(sel) == 0:
            continue
        if m == 0 and quads:
            quad_list.append(loc[sel][:, [0, 1, 2, 3]])
            quad_reg.append(tree.region[tl[sel]])
            continue
        T = TEMPLATES[m]
        tpl_tris.append(loc[sel][:, T].reshape(-1, 3))
        tpl_reg.append(np.repeat(tree.region[tl[sel]], len(T)))
    triangles = np.vstack([cdt_tri] + tpl_tris) if tpl_tris else cdt_tri
    from_cdt = np.zeros(len(triangles), bool)
    from_cdt[: len(cdt_tri)] = True
    tri_region = np.concatenate([cdt_reg] + tpl_reg).astype(np.int64) if tpl_reg else cdt_reg
    Q = np.vstack(quad_list).astype(np.int64) if quad_list else np.zeros((0, 4), np.int64)
    Qr = np.concatenate(quad_reg).astype(np.int64) if quad_reg else np.zeros(0, np.int64)

    # orientation: CCW; drop degenerate triangles
    P = Pt.xy
    e1 = P[triangles[:, 1]] - P[triangles[:, 0]]
    e2 = P[triangles[:, 2]] - P[triangles[:, 0]]
    ar = 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    flip = ar < 0
    triangles[flip] = triangles[flip][:, [0, 2, 1]]
    nondeg = np.abs(ar) > model.tolerances.area * 1e-3
    n_degenerate = int((~nondeg).sum())
    triangles, tri_region, from_cdt = triangles[nondeg], tri_region[nondeg], from_cdt[nondeg]

    # ---- compact ---------------------------------------------------------------------------------------
    used = np.zeros(len(P), bool)
    used[triangles.ravel()] = True
    used[Q.ravel()] = True
    new_index = np.cumsum(used) - 1
    points = P[used]
    triangles = new_index[triangles]
    Q = new_index[Q]
    # curve nodes: densify the curves with every mesh node on them
    pt_tree = cKDTree(points)
    cids = np.where(used[curve_ids_flat], new_index[curve_ids_flat], -1)
    # curve vertices not used by the mesh (outside every leaf?) would be an error; keep as -1 and drop
    cur_ids = cids
    keepc = cur_ids >= 0
    cur_ids2 = cur_ids[keepc]
    cur_off2 = np.concatenate([[0], np.cumsum(np.bincount(np.repeat(np.arange(len(c_off) - 1), np.diff(c_off))[keepc], minlength=len(c_off) - 1))]).astype(np.int64)
    cur_ids2, cur_off2, _ = _densify(cur_ids2, cur_off2, False, points, pt_tree, tol)
    curve_nodes = [cur_ids2[cur_off2[i]:cur_off2[i + 1]] for i in range(len(c_off) - 1)]
    # nodes of template elements only (no zone / CDT triangle uses them)
    structured = np.ones(len(points), bool)
    structured[triangles[from_cdt].ravel()] = False
    fixed = np.zeros(len(points), bool)
    vt_used = vid[used[vid]] if len(vid) else vid
    fixed[new_index[vt_used]] = True
    for cn in curve_nodes:
        if len(cn):
            fixed[cn[0]] = True
            fixed[cn[-1]] = True
    timings["total"] = time.perf_counter() - t0
    info = {
        "chord_tolerance": float(chord_tolerance),
        "max_segment": float(h_min),
        "snap": float(snap),
        "n_snapped": n_snapped,
        "n_decimated": n_decimated,
        "n_template_leaves": int(template.sum()),
        "n_grazed_leaves": int(n_grazed),
        "n_cdt_pieces": int(len(polys)),
        "n_refined_pieces": int(n_refined),
        "n_steiner": int(n_steiner),
        "n_degenerate_dropped": n_degenerate,
        "zone": zone_info,
        "timings": timings,
    }
    log.debug("triangulate: %s", info)
    return Triangulation(points, triangles.astype(np.int64), tri_region, Q.astype(np.int64), Qr,
                         curve_nodes, fixed, disc, info, structured)
