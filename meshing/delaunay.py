"""The quality Delaunay run of the zone: the whole object with ``triangulation="delaunay"``
(``triangulate(ring_layers=None)``), the cut leaves and the template leaves around them with the
templates.

:func:`meshing.triangulate.triangulate` gathers the pieces (with every leaf in the zone: the cut leaves
clipped with the regions, the others whole; with the templates: the cut pieces and the zone's template
leaves) and calls :func:`refine_delaunay`. The PSLG: leaf sides between two pieces of one region dropped,
boundary and interface chords and the zone's outline against the remaining templates kept, crossings
that only served dropped sides removed. Until session 8 the templates' zone had a refinement loop of its
own (``_refine_zone``: one region seed per piece, every request 0.8 x the bound at most half the area,
the leaf's own d_max as the bound in a depth-limited leaf); this one replaced it (turbine blade (4, 0.5):
10956 -> 10227 elements, the zone refinement 0.35-0.53 -> 0.15 s; paper example 3054 -> 3048, plate with holes
2311 -> 2295; smallest angles unchanged). What it does:

- one region seed per set of pieces joined by dropped sides (an area of Triangle's between segments), not
  one per piece (Triangle spreads every seed over its whole area: the plain CDT that finds the hole
  points and the first quality run took 7-8 ms with thousands of seeds on the paper example, 1 ms now);
- refinement by alpha asks for the area that would bring an element to ``DELAUNAY_TARGET`` x its bound
  (variation ~ element size, so area ~ (bound / variation)^2 x area), clipped to
  ``DELAUNAY_SHRINK`` of its area: Triangle splits an element above the area it is given into pieces
  well below it, so the request aims above the bound; the elements still above it are caught by the next
  pass (measured, median / 90th percentile of the elements' variation over alpha: VM305 0.61 / 0.77 with
  the zone's request (0.8 x bound, at most half the area), 0.71 / 0.92 with this one; the paper example
  and the plate, where the boundary sets most sizes, 0.37 / 0.68 and 0.37 / 0.67 before, 0.23 / 0.82
  and 0.31 / 0.74 after). After ``DELAUNAY_GENTLE_PASSES``
  passes the zone's conservative request (0.8 x bound, at most half the area) takes over, so that the
  passes end;
- in a leaf the depth limit left above alpha, elements are refined by alpha too (the templates cannot
  do better than the leaf there), down to an area floor two levels past the limit
  (``DELAUNAY_PAST_DEPTH``): the turbine blade (4, 0.5) meets alpha at its default depth limit.

An element a pass leaves unchanged keeps its sampled variation (by its vertex numbers), and the 28-point
variations are reduced in chunks that stay in the cache.

:func:`smooth_delaunay` is the smoothing of this mode (see there).

Measured (resolution / alpha of the benchmark, elements before -> after): paper example H2 (7, 0.1)
2266 -> 1898, VM305 (5, 0.05) 5930 -> 3954, plate with holes (6, 0.1) 2075 -> 1821, same guarantee
(every element's variation on the 28-point lattice within alpha, smallest angle >= 26 degrees).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from meshing.balance import morton
from meshing.pointmemo import PointEvaluator
from meshing.protocol import MeshableModel
from meshing.tree import MaterialQuadtree

__all__ = ["refine_delaunay", "smooth_delaunay", "leaf_locator", "DELAUNAY_TARGET", "DELAUNAY_SHRINK", "DELAUNAY_GENTLE_PASSES",
           "DELAUNAY_PASSES", "DELAUNAY_PAST_DEPTH", "DELAUNAY_PASS_CACHE", "DELAUNAY_SMOOTH_MARGIN"]

log = logging.getLogger("hetcad")

DELAUNAY_TARGET = 1.3
"""Refinement by alpha asks Triangle for ``(DELAUNAY_TARGET * bound / variation)^2`` x the element's area
(measured on the paper example (7, 0.1), VM305 (5, 0.05) and the plate with holes (6, 0.1), elements:
the zone's 0.8 with the area clipped to 0.05-0.5: 2266 / 5930 / 2075; 1.0 and 0.05-0.8: 1998 / 4606 /
1891; 1.3 and 0.05-0.9: 1898 / 3954 / 1821 in 3-4 passes; 1.5 and 2.0: 1896-1908 / 3874-3928 / 1807-1817,
no better; every one of them within alpha and 26 degrees)."""

DELAUNAY_SHRINK = (0.05, 0.9)
"""The area request as a fraction of the element's present area is clipped to this range."""

DELAUNAY_GENTLE_PASSES = 10
"""Passes with the request above; later passes use the zone's (0.8 x bound, between 0.05 and 0.5 of the
area), which shrinks every element left above alpha at least by half."""

DELAUNAY_PASSES = 24
"""Refinement passes at most (the elements still above alpha after them stay so; none measured)."""

DELAUNAY_PAST_DEPTH = 2
"""In a leaf that the depth limit (``max_level``) left above alpha, elements are still refined by alpha,
down to the area of half a square of side ``2**-DELAUNAY_PAST_DEPTH`` x the finest quadrant's (a
composition that jumps inside a region would otherwise be refined without end); an element at that floor
and still above alpha keeps the leaf's own d_max as its bound, as the templates do, and counts in the
report's ``n_elements_above_alpha``. The quadtree itself stops at ``max_level``: unlike a template, an
element does not need a quadrant of its size. Measured on the turbine blade (4, 0.5): 0 (the leaf's d_max
as the bound everywhere in those leaves): 8481 elements, 859 above alpha, largest variation 0.79; 2:
10018 elements, none above alpha, in about the same time (4.3 s), where ``max_level=9`` needs twice it."""

DELAUNAY_PASS_CACHE = True
"""An element that a refinement pass leaves unchanged keeps its leaf, region check and sampled variation
(the same result as evaluating every pass afresh, which ``False`` does)."""


# the zone's PSLG, Triangle runs and refinement passes (in meshing.triangulate until session 8, when the
# templates' zone began to use refine_delaunay too)
def _piece_edges(
    polys: NDArray[Any], preg: NDArray[np.int64], Pt: Any, tol: float,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_], NDArray[np.int64], NDArray[np.int64]] | None:
    """The edges of the pieces ``polys`` (regions ``preg``) as global point ids of ``Pt`` (shared by the
    zone and ``triangulation="delaunay"``): the unique sorted edges ``uk``, the unique edge of every ring
    edge (``inv``, in ``order``), which unique edges are dropped (two pieces of one region share them:
    leaf sides inside a region), the piece of every ring edge ``epiece`` and the sort ``order``.
    ``None`` when a piece vertex is not a global point (within ``tol``)."""
    rings, ring_piece = shapely.get_rings(polys, return_index=True)
    coords, cidx = shapely.get_coordinates(rings, return_index=True)
    last = np.r_[cidx[1:] != cidx[:-1], True]
    coords, cidx = coords[~last], cidx[~last]
    gid = Pt.ids_of(coords, tol)
    if gid is None:
        return None
    nxt = np.arange(len(gid)) + 1
    ends = np.r_[cidx[1:] != cidx[:-1], True]
    starts = np.flatnonzero(np.r_[True, cidx[1:] != cidx[:-1]])
    nxt[ends] = starts
    a, b = gid, gid[nxt]
    epiece = ring_piece[cidx]
    ok = a != b
    a, b, epiece = a[ok], b[ok], epiece[ok]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    ereg = preg[epiece]
    # sorted by (lo, hi, region), stable: one integer key when it fits (the same order as the lexsort)
    n_pt = int(max(len(Pt.xy), 1))
    n_rg = int(ereg.max()) + 1 if len(ereg) else 1
    if len(ereg) and int(ereg.min()) >= 0 and n_pt * n_pt * n_rg < 2**62:
        order = np.argsort((lo * n_pt + hi) * n_rg + ereg, kind="stable")
    else:
        order = np.lexsort((ereg, hi, lo))
    lo, hi, ereg = lo[order], hi[order], ereg[order]
    # unique edges of the sorted rows: the runs of equal (lo, hi); the region range of a run is its first
    # and last region (sorted within the run)
    new = np.r_[True, (lo[1:] != lo[:-1]) | (hi[1:] != hi[:-1])] if len(lo) else np.zeros(0, bool)
    run0 = np.flatnonzero(new)
    uk = np.column_stack([lo[run0], hi[run0]])
    inv = np.cumsum(new) - 1
    cnt = np.diff(np.r_[run0, len(lo)])
    run1 = np.r_[run0[1:], len(lo)] - 1
    drop = (cnt == 2) & (ereg[run0] == ereg[run1])
    return uk, inv, drop, epiece, order


def _remove_crossings(
    S: NDArray[np.int64], S_side: NDArray[np.float64], protected: NDArray[np.bool_], xy: NDArray[np.float64],
    tol: float,
) -> tuple[NDArray[np.int64], NDArray[np.float64], int]:
    """Drop the crossing points that only served dropped leaf sides (shared by the zone and
    ``triangulation="delaunay"``): a vertex of exactly two segments ``S`` (vertex ids into ``xy``), not
    ``protected``, whose neighbours' chord is no longer than the local leaf side (``S_side`` per segment)
    and within ``4 tol`` of it, is removed and its two segments merged; an independent set per round, at
    most 16 rounds. Returns the segments, their sides and the number of points removed."""
    prot = protected if len(protected) >= len(xy) else np.pad(protected, (0, len(xy) - len(protected)))
    n_removed = 0
    for _ in range(16):
        if len(S) == 0:
            break
        deg = np.bincount(S.ravel(), minlength=len(xy))
        cand = (deg == 2) & ~prot[: len(deg)]
        ends_ = np.column_stack([S.ravel(), np.repeat(np.arange(len(S)), 2)])  # (vertex, segment)
        ends_ = ends_[cand[ends_[:, 0]]]
        if len(ends_) == 0:
            break
        o = np.argsort(ends_[:, 0], kind="stable")
        ends_ = ends_[o]
        B = ends_[0::2, 0]
        s1, s2 = ends_[0::2, 1], ends_[1::2, 1]
        A = np.where(S[s1, 0] == B, S[s1, 1], S[s1, 0])
        C = np.where(S[s2, 0] == B, S[s2, 1], S[s2, 0])
        AC = xy[C] - xy[A]
        L = np.hypot(AC[:, 0], AC[:, 1])
        AB = xy[B] - xy[A]
        off = np.abs(AC[:, 0] * AB[:, 1] - AC[:, 1] * AB[:, 0]) / np.maximum(L, 1e-300)
        sl = np.minimum(S_side[s1], S_side[s2])
        ok = (A != C) & (L <= sl) & (off <= 4 * tol)
        # an independent set: no two removed points share a segment
        okv = np.zeros(len(xy), bool)
        okv[B[ok]] = True
        ok &= ~(okv[A] & (A < B)) & ~(okv[C] & (C < B))
        if not ok.any():
            break
        rm = np.zeros(len(S), bool)
        rm[s1[ok]] = True
        rm[s2[ok]] = True
        S = np.vstack([S[~rm], np.sort(np.column_stack([A[ok], C[ok]]), axis=1)])
        S_side = np.concatenate([S_side[~rm], sl[ok]])
        n_removed += int(ok.sum())
    return S, S_side, n_removed


def _size_and_span(
    tv: NDArray[np.float64], tt: NDArray[np.int64], inside: NDArray[np.bool_], leaf: NDArray[np.int64],
    ar: NDArray[np.float64], sides: NDArray[np.float64], boxes: NDArray[np.float64], zone_area: float,
    unbounded: NDArray[np.bool_] | None = None, min_area: float = 0.0, min_area_unbounded: float = 0.02,
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.int64]]:
    """One refinement pass's size test (shared by the zone and ``triangulation="delaunay"``): the side
    ``s`` of each element's leaf (inf without one), the elements larger than ``zone_area * s**2``, and the
    elements to sample for their variation (``span``: inside, not too big, not of negligible area, and
    not inside the leaf holding their centroid, whose d_max bounds them otherwise, unless that leaf is
    flagged in ``unbounded`` (per leaf)); negligible: at most ``min_area`` x the square of the leaf side,
    ``min_area_unbounded`` in a leaf flagged in ``unbounded`` (the depth limit's leaves, refined down to an
    area floor anyway). ``min_area`` was 0.02 until session 10, which let a tiny element spanning two leaves
    next to a steep point source stay at 0.2115 > alpha 0.2 (tests/test_zone_pieces.py); 0 samples every
    element spanning leaves that alpha bounds."""
    has = leaf >= 0
    s = np.where(has, sides[np.maximum(leaf, 0)], np.inf)
    too_big = inside & has & (ar > zone_area * s * s)
    bx = boxes[np.maximum(leaf, 0)]
    slack = (1e-9 * np.where(has, s, 0.0))[:, None]
    XY = tv[tt]
    X, Y = XY[:, :, 0], XY[:, :, 1]
    inleaf = has & np.all((X >= bx[:, None, 0] - slack) & (X <= bx[:, None, 2] + slack)
                          & (Y >= bx[:, None, 1] - slack) & (Y <= bx[:, None, 3] + slack), axis=1)
    if unbounded is not None:
        inleaf &= ~unbounded[np.maximum(leaf, 0)]
    frac = min_area if unbounded is None else np.where(has & unbounded[np.maximum(leaf, 0)], min_area_unbounded, min_area)
    span = np.flatnonzero(inside & ~inleaf & ~too_big & (ar > frac * np.where(np.isfinite(s), s * s, 0.0)))
    return s, too_big, span


OWN_REGION_LOOP_PIECES = 64
"""Up to this many pieces, :func:`_own_region_hits` finds its candidate pairs by a bounds test per piece
(a few vectorised comparisons over the centroids of that piece's region) instead of an STRtree query,
whose ``shapely.points`` alone costs about 0.2 us per point. Measured on the turbine blade (4, 0.5),
templates, whose zone has 2 pieces (the regions minus the templates): the region check of its 6 passes'
12617 new centroids 7.7 ms (min of 10) with the query of every centroid and the predicate on every
candidate, 2.4 ms with the loop and the own region's candidates only."""


def _own_region_hits(
    c: NDArray[np.float64], creg: NDArray[np.int64], polys: NDArray[Any], preg: NDArray[np.int64],
    pbounds: NDArray[np.float64], pst: Any,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The pairs ``(i, j)`` of centroids ``c`` ``(n, 2)`` (regions ``creg`` ``(n,)``) and pieces ``polys``
    ``j`` of the same region (``preg``) that the centroid meets (``shapely.intersects_xy`` on the prepared
    piece): the hits of ``pst.query(points)`` + the exact predicate that the region check of
    :func:`refine_delaunay` keeps (a piece of another region is never asked), in no particular order. The
    candidates: the pieces whose bounds (``pbounds`` ``(p, 4)``, closed) hold the centroid, a superset of
    the pieces it meets; found by a comparison per piece up to :data:`OWN_REGION_LOOP_PIECES` pieces, by
    the tree ``pst`` above."""
    if len(c) == 0 or len(polys) == 0:
        z = np.zeros(0, np.int64)
        return z, z
    x, y = c[:, 0], c[:, 1]
    if len(polys) <= OWN_REGION_LOOP_PIECES:
        qs, ps = [], []
        for j in range(len(polys)):
            b = pbounds[j]
            i = np.flatnonzero((creg == preg[j]) & (x >= b[0]) & (x <= b[2]) & (y >= b[1]) & (y <= b[3]))
            qs.append(i)
            ps.append(np.full(len(i), j, np.int64))
        qi, pj = np.concatenate(qs), np.concatenate(ps)
    else:
        qi, pj = pst.query(shapely.points(c))
        keep = preg[pj] == creg[qi]
        qi, pj = qi[keep], pj[keep]
    if len(qi):
        hit = shapely.intersects_xy(polys[pj], x[qi], y[qi])
        qi, pj = qi[hit], pj[hit]
    return qi.astype(np.int64), pj.astype(np.int64)


def _any_within(xy: NDArray[np.float64], polys: NDArray[Any], pbounds: NDArray[np.float64], pst: Any) -> bool:
    """Whether one of the points ``xy`` ``(n, 2)`` lies within one of the prepared pieces ``polys``
    (``len(pst.query(shapely.points(xy), predicate="within")[0]) > 0``, which tests each candidate against
    the unprepared piece: 2.24 ms (min of 10) for the turbine blade's (4, 0.5) 349 hole points and its 2
    pieces of about 1000 vertices each, 0.12 ms this way): ``shapely.contains_xy`` (a point within a
    polygon is one the polygon contains) on the pieces whose bounds hold the point, found by a comparison
    per piece up to :data:`OWN_REGION_LOOP_PIECES` pieces, by the tree ``pst`` above."""
    if len(xy) == 0 or len(polys) == 0:
        return False
    x, y = xy[:, 0], xy[:, 1]
    if len(polys) > OWN_REGION_LOOP_PIECES:
        qi, pj = pst.query(shapely.points(xy))
        return bool(len(qi) and shapely.contains_xy(polys[pj], x[qi], y[qi]).any())
    for j in range(len(polys)):
        b = pbounds[j]
        i = np.flatnonzero((x >= b[0]) & (x <= b[2]) & (y >= b[1]) & (y <= b[3]))
        if len(i) and shapely.contains_xy(polys[j], x[i], y[i]).any():
            return True
    return False


def _centroids(P: NDArray[np.float64], T: NDArray[np.int64]) -> NDArray[np.float64]:
    """``(t, 2)`` centroids of triangles ``T`` ``(t, 3)``: ``P[T].mean(axis=1)`` bit for bit (the same sum
    in the same order, divided by 3), 2.5x faster."""
    return (P[T[:, 0]] + P[T[:, 1]] + P[T[:, 2]]) / 3.0


def _read_run(
    res: dict[str, Any], Vx: NDArray[np.float64], what: str,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_], NDArray[np.float64]] | None:
    """The arrays of a Triangle run ``res`` over the input vertices ``Vx`` (shared by the zone and
    ``triangulation="delaunay"``): vertices ``(v, 2)``, triangles ``(t, 3)``, region attributes ``(t,)``
    (0 outside every piece), which are inside, areas ``(t,)``. ``None`` (logged) when Triangle made no
    triangle or changed or dropped an input vertex."""
    tv = np.asarray(res["vertices"], dtype=np.float64)
    tt = np.asarray(res.get("triangles", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    att = np.asarray(res.get("triangle_attributes", np.zeros((len(tt), 1)))).reshape(-1).round().astype(np.int64)
    n_in = len(Vx)
    if len(tt) == 0 or len(tv) < n_in or not np.array_equal(tv[:n_in], Vx):
        log.debug("triangulate: %s run rejected: Triangle changed or dropped input vertices", what)
        return None
    e1, e2 = tv[tt[:, 1]] - tv[tt[:, 0]], tv[tt[:, 2]] - tv[tt[:, 0]]
    ar = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    return tv, tt, att, att > 0, ar


@dataclass
class _Passes:
    """The counts of one refinement run (the zone's or the delaunay run's): passes made, elements refined
    for their size and for their variation (shared by both runs: :func:`_refine_pass` counts,
    :func:`_finish_run` reports)."""

    done: int = 0
    n_size: int = 0
    n_fid: int = 0

    def info(self) -> dict[str, int]:
        return {"passes": self.done, "n_size_refined": self.n_size, "n_fidelity_refined": self.n_fid}


def _refine_pass(
    res: dict[str, Any], too_big: NDArray[np.bool_], bad_fid: NDArray[np.bool_], fid_shrink: NDArray[np.float64],
    ar: NDArray[np.float64], s: NDArray[np.float64], zone_area: float, min_angle: float, what: str,
    counts: _Passes,
) -> dict[str, Any] | None:
    """One Triangle refinement pass (``r``) of the run ``res``: element area limits 0.9 ``zone_area s**2``
    for the too big ones and ``fid_shrink`` x their area for the ones above their variation bound, counted
    in ``counts``. ``None`` (logged) when Triangle refuses."""
    import triangle as _triangle  # Shewchuk's Triangle (see meshing.triangulate for its licence)

    counts.n_size += int(too_big.sum())
    counts.n_fid += int(bad_fid.sum())
    lim = np.full(len(ar), -1.0)
    lim[too_big] = 0.9 * zone_area * s[too_big] ** 2
    lim[bad_fid] = fid_shrink[bad_fid] * ar[bad_fid]
    res = dict(res)
    res["triangle_max_area"] = lim
    res.pop("regions", None)
    try:
        out = _triangle.triangulate(res, f"rpq{min_angle:.6g}AaQ")
    except Exception:  # pragma: no cover
        log.debug("triangulate: %s run rejected: Triangle refused a refinement pass", what)
        return None
    counts.done += 1
    return out


def _finish_run(
    tv: NDArray[np.float64], tt: NDArray[np.int64], att: NDArray[np.int64], ar: NDArray[np.float64],
    preg: NDArray[np.int64], polys: NDArray[Any], n_regions: int, area_tol: float, n_in: int,
    uid: NDArray[np.int64], n_points: int, what: str, counts: _Passes,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], dict[str, Any]] | None:
    """The end of a Triangle run over pieces ``polys`` (regions ``preg``): its inside elements ``tt``
    (regions ``att``, areas ``ar``) must tile the pieces region by region (within ``area_tol``, or 1e-9
    relative), else ``None`` (logged). Returns the elements as global point ids (the ``n_in`` input
    vertices are ``uid``, the new ones used by an element are numbered from ``n_points`` on), their
    regions, the new vertices' coordinates, and the run's info so far (``n_steiner`` and the pass
    ``counts``)."""
    got = np.bincount(att, weights=ar, minlength=n_regions)
    want = np.bincount(preg, weights=shapely.area(polys), minlength=n_regions)
    if not np.all(np.abs(got - want) <= np.maximum(area_tol, 1e-9 * want)):
        log.debug("triangulate: %s run rejected: the result does not tile the pieces (area per region)", what)
        return None
    used = np.zeros(len(tv), bool)
    used[tt.ravel()] = True
    used[:n_in] = True
    newpos = np.cumsum(used) - 1
    n_new = int(used[n_in:].sum())
    g = np.concatenate([uid.astype(np.int64), n_points + np.arange(n_new, dtype=np.int64)])
    return g[newpos[tt]], att, tv[n_in:][used[n_in:]], {"n_steiner": n_new, **counts.info()}


def _pslg(polys: NDArray[Any], preg: NDArray[np.int64], pleaf: NDArray[np.int64], sides: NDArray[np.float64],
          Pt: Any, tol: float, protected: NDArray[np.bool_]) -> tuple[NDArray[np.int64], NDArray[np.int64], dict[str, int]] | None:
    """The zone's PSLG: ``(segments (s, 2) ids of Pt, component (p,) of each
    piece (pieces joined by dropped sides), counts)`` or ``None`` when a piece vertex is not a global point."""
    pe = _piece_edges(polys, preg, Pt, tol)
    if pe is None:
        return None
    uk, inv, drop, epiece, order = pe
    S = uk[~drop]
    # pieces joined by a dropped side lie in one area of Triangle's (bounded by segments): one region seed
    # per such component is enough (Triangle spreads every seed over its whole area: thousands of seeds,
    # one per piece, cost 6-7 ms of the 8 of the first run on the paper example)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    ep = epiece[order]
    de = np.flatnonzero(drop[inv])
    de = de[np.argsort(inv[de], kind="stable")].reshape(-1, 2)  # the two pieces of each dropped side
    n_p = len(polys)
    graph = coo_matrix((np.ones(len(de)), (ep[de[:, 0]], ep[de[:, 1]])), shape=(n_p, n_p))
    _, label = connected_components(graph, directed=False)
    # points that only served the dropped sides go (the two chord halves become one chord again when it
    # is not longer than the local leaf side)
    # a region piece (pleaf -1: its rings already split to the local leaf sides, no side of it dropped)
    # lets no point go: side 0 (before, sides[-1], the last leaf's side, was read; no example removed one)
    pside = np.where(pleaf >= 0, sides[np.maximum(pleaf, 0)], 0.0)
    eside = np.full(len(uk), np.inf)
    np.minimum.at(eside, inv, pside[epiece[order]])
    S_side = eside[~drop]
    S, S_side, n_removed = _remove_crossings(S, S_side, protected, Pt.xy, tol)
    return S, label, {"n_dropped_sides": int(drop.sum()), "n_crossings_removed": n_removed}


def refine_delaunay(
    model: MeshableModel, tree: MaterialQuadtree, polys: NDArray[Any], preg: NDArray[np.int64],
    pleaf: NDArray[np.int64], Pt: Any, tol: float, min_angle: float, area_tol: float,
    protected: NDArray[np.bool_], zone_area: float = float("inf"),
    max_passes: int = DELAUNAY_PASSES, locate: Any = None, past_depth: int | None = None,
    span_min_area: float = 0.0,
) -> tuple[NDArray[np.int64], NDArray[np.int64], dict[str, Any], NDArray[np.float64]] | None:
    """One quality Triangle run over all ``polys`` (pieces: shapely polygons whose vertices are points of
    ``Pt``; ``preg`` / ``pleaf`` (p,) their region and leaf), refined until every element meets alpha (see
    the module docstring) and, for a finite ``zone_area``, is not larger than ``zone_area`` x the square of
    the side of the leaf holding its centroid. An element that a refinement pass leaves as it was (the same three vertex numbers: Triangle
    keeps the numbers of its vertices) keeps its leaf, region check and sampled variation.

    ``locate``: ``points (n, 2) -> leaf (n,)`` (-1 outside the kept leaves), the leaf of an element's
    centroid when the pieces are not leaf pieces (``pleaf`` -1: the regions themselves,
    ``meshing.triangulate.DELAUNAY_WITHOUT_PIECES``).

    ``past_depth``: levels past the depth limit down to which elements in leaves it left above alpha are
    refined by alpha (the area floor; ``None``: :data:`DELAUNAY_PAST_DEPTH`).

    ``span_min_area``: elements not inside one leaf are sampled for their variation unless their area is at
    most this x the square of their leaf's side (default 0: all of them).

    Returns (triangles (t, 3) ids (Steiner points numbered from ``len(Pt.xy)``), regions (t,), info, new
    points (n, 2)) or ``None`` when Triangle's result does not tile the pieces (the caller then uses the
    per-leaf refinement).
    """
    import triangle as _triangle  # Shewchuk's Triangle (see meshing.triangulate for its licence)

    n_p = len(polys)
    sides = tree.sides()
    built = _pslg(polys, preg, pleaf, sides, Pt, tol, protected)
    if built is None:
        log.debug("triangulate: delaunay run rejected: a piece vertex is not a global point")
        return None
    S, label, pinfo = built
    uid, Sl = np.unique(S, return_inverse=True)
    Sl = Sl.reshape(-1, 2)
    Vx = Pt.xy[uid]
    n_in = len(Vx)
    _, first = np.unique(label, return_index=True)
    seeds = np.column_stack([shapely.get_coordinates(shapely.point_on_surface(polys[first])), preg[first] + 1.0,
                             np.zeros(len(first))])
    inp: dict[str, Any] = {"vertices": Vx, "segments": Sl.astype(np.int32), "regions": seeds}
    pst = shapely.STRtree(polys)
    shapely.prepare(polys)
    pbounds = shapely.bounds(polys)
    try:
        # a plain CDT first: its triangles outside every piece give the hole points (the object's holes,
        # and the gaps the pieces leave where a sliver was dropped: a gap without a hole point would be
        # refined for quality, without end at its small angles; with a few region seeds this run costs
        # 0.2-0.8 ms on the benchmark models, holes from the region polygons 0.1-0.7 ms)
        for _attempt in range(2):
            res0 = _triangle.triangulate(inp, "pYYAQ")
            t0_ = np.asarray(res0.get("triangles", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
            a0 = np.asarray(res0.get("triangle_attributes", np.zeros((len(t0_), 1)))).reshape(-1).round()
            v0 = np.asarray(res0["vertices"], dtype=np.float64)
            holes = v0[t0_[a0 == 0]].mean(axis=1) if (a0 == 0).any() else np.zeros((0, 2))
            # a hole point inside a piece: an area between segments that no seed reached (a component the
            # segments split): seed every piece, as the zone does
            if _attempt or not len(holes) or not _any_within(holes, polys, pbounds, pst):
                break
            seeds = np.column_stack([shapely.get_coordinates(shapely.point_on_surface(polys)), preg + 1.0,
                                     np.zeros(n_p)])
            inp["regions"] = seeds
        if len(holes):
            inp["holes"] = holes
        res = _triangle.triangulate(inp, f"pq{min_angle:.6g}AQ")
    except Exception:  # pragma: no cover - Triangle refused the input
        log.debug("triangulate: delaunay run rejected: Triangle refused the PSLG")
        return None

    boxes = tree.boxes()
    alpha = float(tree.alpha)
    # refinement by alpha past the depth limit stops at this area (``past_depth`` levels past it, default
    # DELAUNAY_PAST_DEPTH)
    depth = DELAUNAY_PAST_DEPTH if past_depth is None else int(past_depth)
    floor_area = 0.5 * (tree.finest_size / 2.0**depth) ** 2
    counts = _Passes()
    n_var_evaluated = n_var_cached = n_var_certified = 0
    lips = _lipschitz(model)
    pev = PointEvaluator(model)  # one per run: it measures the model's cost per point once
    # per element of the previous pass (keyed by its sorted vertex numbers: Triangle keeps the numbers of
    # the vertices it had): its leaf, whether it lies in a piece of its region, its sampled variation
    prev_key = np.zeros(0, np.int64)
    prev_leaf = np.zeros(0, np.int64)
    prev_same = np.zeros(0, bool)
    prev_var = np.zeros(0)
    # and its size test (inside, area, leaf side, too big, sampled: see _size_and_span)
    prev_in = np.zeros(0, bool)
    prev_ar = prev_s = np.zeros(0)
    prev_big = prev_span = np.zeros(0, bool)
    while True:
        run = _read_run(res, Vx, "delaunay")
        if run is None:
            return None
        tv, tt, att, inside, ar = run
        # the sorted vertex numbers by min / max / rest (np.sort along rows of three is several times slower)
        lo3 = np.minimum(np.minimum(tt[:, 0], tt[:, 1]), tt[:, 2])
        hi3 = np.maximum(np.maximum(tt[:, 0], tt[:, 1]), tt[:, 2])
        mi3 = tt[:, 0] + tt[:, 1] + tt[:, 2] - lo3 - hi3
        key = (lo3 * 2**21 + mi3) * 2**21 + hi3 if (DELAUNAY_PASS_CACHE and len(tv) < 2**21) else None
        if key is not None and len(prev_key):
            pos = np.minimum(np.searchsorted(prev_key, key), len(prev_key) - 1)
            known = prev_key[pos] == key
        else:
            pos = np.zeros(len(tt), np.int64)
            known = np.zeros(len(tt), bool)
        leaf = np.full(len(tt), -1, dtype=np.int64)
        same = np.zeros(len(tt), bool)
        leaf[known] = prev_leaf[pos[known]]
        same[known] = prev_same[pos[known]]
        idx = np.flatnonzero(inside & ~known)
        c = _centroids(tv, tt[idx])
        if locate is None:
            # the pieces each centroid meets: the tree's candidates by envelope, then the exact predicate on
            # the prepared pieces (the pairs and their order of ``pst.query(points, predicate="intersects")``,
            # which tests every candidate against the unprepared piece: 1.5x the time on the turbine blade's
            # leaf pieces, far more on large pieces)
            qi, pj = pst.query(shapely.points(c))
            if len(qi):
                hit = shapely.intersects_xy(polys[pj], c[qi, 0], c[qi, 1])
                qi, pj = qi[hit], pj[hit]
            leaf[idx[qi[::-1]]] = pleaf[pj[::-1]]  # the first hit wins
        else:
            leaf[idx] = locate(c)
            # only the region check below reads the hits: the pieces of each centroid's own region it meets
            qi, pj = _own_region_hits(c, att[idx] - 1, polys, preg, pbounds, pst)
        # every element must lie in a piece of its own region (crossing chords of two curves, e.g. at a
        # tangency, can let a region's attribute flood the wrong side): else the caller falls back
        same[idx[qi[preg[pj] == att[idx[qi]] - 1]]] = True
        if np.any(inside & ~same & (ar > area_tol)):
            log.debug("triangulate: delaunay run rejected: an element lies outside its region's pieces")
            return None
        var_all = np.full(len(tt), np.nan)
        var_all[known] = prev_var[pos[known]]
        if key is not None:
            o = np.argsort(key)
            prev_key, prev_leaf, prev_same = key[o], leaf[o], same[o]
        if counts.done >= max_passes:
            break
        # the size test of an element the pass left as it was (same vertices, leaf, inside and area) is
        # the one it had: only the new elements are tested (the same arrays as testing them all)
        kept = known & (inside == prev_in[pos]) & (ar == prev_ar[pos]) if len(prev_in) else np.zeros(len(tt), bool)
        if kept.any():
            sub = np.flatnonzero(~kept)
            s = np.empty(len(tt))
            too_big = np.zeros(len(tt), bool)
            in_span = np.zeros(len(tt), bool)
            pk = pos[kept]
            s[kept], too_big[kept], in_span[kept] = prev_s[pk], prev_big[pk], prev_span[pk]
            s_n, big_n, span_n = _size_and_span(tv, tt[sub], inside[sub], leaf[sub], ar[sub], sides, boxes,
                                                zone_area, tree.above_alpha, span_min_area)
            s[sub], too_big[sub] = s_n, big_n
            in_span[sub[span_n]] = True
            span = np.flatnonzero(in_span)
        else:
            s, too_big, span = _size_and_span(tv, tt, inside, leaf, ar, sides, boxes, zone_area, tree.above_alpha,
                                              span_min_area)
            in_span = np.zeros(len(tt), bool)
            in_span[span] = True
        bad_fid = np.zeros(len(tt), bool)
        fid_shrink = np.ones(len(tt))
        if len(span) and alpha > 0:
            var = var_all[span]
            lf = leaf[span]
            # in a leaf the depth limit left above alpha, an element at the area floor cannot do better:
            # the leaf's own d_max is its bound (DELAUNAY_PAST_DEPTH)
            stop = tree.above_alpha[lf] & (ar[span] <= floor_area)
            thr = np.where(stop, np.maximum(alpha, tree.dmax[lf]), alpha)
            todo = np.flatnonzero(np.isnan(var))
            n_var_cached += len(span) - len(todo)
            if len(todo):
                # certified by the region's Lipschitz bound: L x diameter <= bound (kept as the variation:
                # an upper bound, below the bound)
                cert = _certified(lips, tv, tt[span[todo]], att[span[todo]] - 1, thr[todo])
                var[todo[cert[0]]] = cert[1]
                todo = todo[~cert[0]]
                n_var_certified += int(cert[0].sum())
            if len(todo):
                var[todo] = _lattice_variation(model, tv, tt[span[todo]], att[span[todo]] - 1, thr[todo], pev)
                n_var_evaluated += len(todo)
            var_all[span] = var
            bad = var > thr
            bad_fid[span[bad]] = True
            if counts.done < DELAUNAY_GENTLE_PASSES:
                f, lo, hi = DELAUNAY_TARGET, DELAUNAY_SHRINK[0], DELAUNAY_SHRINK[1]
            else:
                f, lo, hi = 0.8, 0.05, 0.5
            fid_shrink[span[bad]] = np.clip((f * thr[bad] / var[bad]) ** 2, lo, hi)
            past = bad & tree.above_alpha[lf]
            if past.any():  # not below the floor (at most ``hi`` of the area: the element still shrinks)
                fid_shrink[span[past]] = np.maximum(fid_shrink[span[past]],
                                                    np.minimum(floor_area / ar[span[past]], hi))
        if key is not None:
            prev_var = var_all[o]
            prev_in, prev_ar, prev_s, prev_big, prev_span = inside[o], ar[o], s[o], too_big[o], in_span[o]
        if not (too_big.any() or bad_fid.any()):
            break
        res = _refine_pass(res, too_big, bad_fid, fid_shrink, ar, s, zone_area, min_angle, "delaunay", counts)
        if res is None:
            return None
    fin = _finish_run(tv, tt[inside], att[inside] - 1, ar[inside], preg, polys, model.n_regions,
                      area_tol * n_p, n_in, uid, len(Pt.xy), "delaunay", counts)
    if fin is None:
        return None
    elements, att, new_xy, info = fin
    info.update({"n_segments": int(len(S)), **pinfo, "n_variation_evaluated": n_var_evaluated,
                 "n_variation_cached": n_var_cached, "n_variation_certified": n_var_certified,
                 "n_holes": int(len(holes)), "n_region_seeds": int(len(seeds))})
    return elements, att, info, new_xy


DELAUNAY_SMOOTH_MARGIN = 1.0
"""``triangulation="delaunay"`` smooths only the nodes of the elements whose smallest angle is below the
quality bound + this (degrees; with the default bound of 26: 27) and the elements around them: Triangle's
elements are Delaunay with angles >= the bound already. Measured (paper example (7, 0.1) / plate with
holes (6, 0.1); smallest angle, 1st percentile of the elements' smallest angles, smoothing seconds):
no smoothing 26.1 / 26.0, 26.8 / 26.2; margin 1: 26.2 / 26.1, 27.3 / 26.7, 0.018 / 0.026; margin 4:
26.6 / 26.1, 28.5 / 27.0, 0.057 / 0.059; every node (margin inf): 26.6 / 26.1, 28.4 / 27.3, 0.084 / 0.11."""


def leaf_locator(tree: MaterialQuadtree) -> Any:
    """``points (n, 2) -> (n,)`` the kept leaf holding each point (-1 outside them and outside the root
    square; a point on a side: one of the leaves on either side, the one above / right of it but for
    rounding), by the Morton codes of the leaves' finest-grid cells."""
    M = 2 ** int(tree.max_level)
    fs = float(tree.finest_size)
    ox, oy = (float(v) for v in np.asarray(tree.origin, dtype=np.float64))
    side = (2 ** (int(tree.max_level) - tree.level.astype(np.int64))).astype(np.int64)
    code = morton(tree.anchor).astype(np.int64)  # (codes < 2**62: int64, to add the spans)
    order = np.argsort(code, kind="stable")
    codes, span = code[order], (side * side)[order]

    def locate(xy: NDArray[np.float64]) -> NDArray[np.int64]:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if len(codes) == 0 or len(xy) == 0:
            return np.full(len(xy), -1, np.int64)
        fx, fy = np.floor((xy[:, 0] - ox) / fs), np.floor((xy[:, 1] - oy) / fs)
        out = ~((fx >= 0) & (fx < M) & (fy >= 0) & (fy < M))  # outside the root square (or NaN)
        ix = np.where(out, 0, fx).astype(np.int64)
        iy = np.where(out, 0, fy).astype(np.int64)
        pc = morton(np.column_stack([ix, iy])).astype(np.int64)
        pos = np.searchsorted(codes, pc, side="right") - 1
        ok = ~out & (pos >= 0) & (pc < codes[np.maximum(pos, 0)] + span[np.maximum(pos, 0)])
        return np.where(ok, order[np.maximum(pos, 0)], -1).astype(np.int64)

    return locate


def _lipschitz(model: MeshableModel) -> NDArray[np.float64]:
    """``(r,)`` each region's Lipschitz bound of the variation (``inf`` where the model knows none)."""
    f = getattr(model, "lipschitz", None)
    out = []
    for r in range(model.n_regions):
        v = None if f is None else f(r)
        out.append(np.inf if v is None else float(v))
    return np.asarray(out, dtype=np.float64)


def _certified(lips: NDArray[np.float64], P: NDArray[np.float64], T: NDArray[np.int64], reg: NDArray[np.int64],
               bound: NDArray[np.float64] | float) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """Triangles ``T`` whose variation the Lipschitz bound certifies (``L x longest edge <= bound``: the
    longest edge is the diameter of a triangle), and that upper bound for them."""
    if np.isposinf(lips[reg]).all():  # no bound known: none (inf x diameter > bound)
        return np.zeros(len(T), bool), np.zeros(0)
    X = P[T]
    diam = np.sqrt(np.max([((X[:, i] - X[:, j]) ** 2).sum(1) for i, j in ((0, 1), (1, 2), (2, 0))], axis=0))
    ub = lips[reg] * diam
    ok = ub <= bound
    return ok, ub[ok]


def _lattice_variation(model: MeshableModel, P: NDArray[np.float64], T: NDArray[np.int64],
                       reg: NDArray[np.int64], bound: NDArray[np.float64] | float | None = None,
                       values: PointEvaluator | None = None) -> NDArray[np.float64]:
    """``(t,)`` d_max of triangles ``T`` on the 28-point lattice (what the guarantee is measured on):
    :func:`meshing.verify.lattice_variation` (see there for ``bound``: the caller compares with it only),
    the values from ``values`` (a :class:`meshing.pointmemo.PointEvaluator`: the lattice points on the
    sides that neighbouring triangles share are evaluated once, for models slow enough for that to pay;
    the same bits either way)."""
    from meshing.verify import lattice_variation

    return lattice_variation(model, P, T, reg, bound=bound, values=values)


def smooth_delaunay(
    model: MeshableModel, points: NDArray[np.float64], triangles: NDArray[np.int64],
    tri_region: NDArray[np.int64], curve_nodes: list[NDArray[np.int64]], fixed: NDArray[np.bool_], *,
    alpha: float, chord_tolerance: float, iterations: int = 2, below: float = 26.0 + DELAUNAY_SMOOTH_MARGIN,
) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """Smoothing of a ``triangulation="delaunay"`` mesh: :func:`meshing.smooth.smooth` on the nodes of the
    elements whose smallest angle is below ``below`` degrees (the caller: the quality bound +
    :data:`DELAUNAY_SMOOTH_MARGIN`; 0: every node) and their incident elements, no edge flips (the mesh
    is Delaunay), then a check on the 28-point lattice (the smoothing's own fidelity test samples 10
    points per triangle, and the refinement leaves elements close to alpha; elements that the region's
    Lipschitz bound certifies are not sampled): a changed element that is inverted, varies more than ``max(alpha, its variation before)``
    or lost smallest angle below ``min(its angle before, 26 degrees)`` gets its nodes back, repeated until
    none does (all nodes back is the unsmoothed mesh). Returns the new points ``(n, 2)`` and statistics
    (``smooth``'s, plus ``active_elements``, ``reverted_nodes``)."""
    from meshing.smooth import smooth as _smooth
    from meshing.triangulate import _tri_min_angle

    below = float(below)
    P0 = np.asarray(points, dtype=np.float64)
    T = np.asarray(triangles, dtype=np.int64)
    ang0 = _tri_min_angle(P0, T)
    mov = np.zeros(len(P0), bool)
    mov[T[ang0 < below].ravel() if below > 0 else T.ravel()] = True
    mov &= ~fixed
    act = mov[T].any(axis=1)
    if not act.any() or iterations <= 0:
        return P0.copy(), {"active_elements": 0, "reverted_nodes": 0}
    Ta, ra = T[act], tri_region[act]
    lips = _lipschitz(model)
    P, stats = _smooth(model, P0, Ta, ra, curve_nodes, fixed | ~mov, alpha=alpha,
                       chord_tolerance=chord_tolerance, iterations=iterations, lipschitz=lips)
    stats.pop("variation", None)
    a0 = ang0[act]
    pev = PointEvaluator(model)
    v_old: dict[int, float] = {}
    n_rev = 0
    for _ in range(len(P0) + 1):  # each round puts at least one node back: it terminates
        moved = np.any(P != P0, axis=1)
        chk = np.flatnonzero(moved[Ta].any(axis=1))
        if len(chk) == 0:
            break
        Tc = Ta[chk]
        e1, e2 = P[Tc[:, 1]] - P[Tc[:, 0]], P[Tc[:, 2]] - P[Tc[:, 0]]
        area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        e1o, e2o = P0[Tc[:, 1]] - P0[Tc[:, 0]], P0[Tc[:, 2]] - P0[Tc[:, 0]]
        area0 = e1o[:, 0] * e2o[:, 1] - e1o[:, 1] * e2o[:, 0]
        bad = np.sign(area) != np.sign(area0)
        bad |= _tri_min_angle(P, Tc) < np.minimum(a0[chk], 26.0) - 1e-9
        v = np.zeros(len(chk))
        cert, ub = _certified(lips, P, Tc, ra[chk], alpha)
        v[cert] = ub
        v[~cert] = _lattice_variation(model, P, Tc[~cert], ra[chk][~cert], alpha, pev)
        over = np.flatnonzero(~bad & (v > alpha))
        if len(over):
            need = [int(chk[j]) for j in over if int(chk[j]) not in v_old]
            if need:
                vo = _lattice_variation(model, P0, Ta[need], ra[need], values=pev)
                v_old.update(zip(need, vo.tolist()))
            bad[over] = v[over] > np.array([max(alpha, v_old[int(chk[j])]) for j in over]) + 1e-12
        if not bad.any():
            break
        back = np.unique(Tc[bad].ravel())
        back = back[moved[back]]
        P[back] = P0[back]
        n_rev += len(back)
    stats.update(active_elements=int(act.sum()), reverted_nodes=int(n_rev))
    return P, stats
