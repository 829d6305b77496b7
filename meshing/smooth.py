"""Quality-driven vertex relocation ("smart Laplacian"), sliding boundary nodes on the true curves and
keeping every element's composition variation within alpha (the paper's stated future work, section 5).

Algorithm (vectorised by independent sets):

- nodes are coloured greedily into independent sets (deterministic Jones-Plassmann rounds with a
  fixed-seed priority, each node the smallest colour free among its neighbours, :func:`greedy_sets`;
  quad diagonals count as adjacency, so no element ever has two nodes moving at once);
- for each set, every movable node proposes the mean of its neighbours (interior nodes) or the mean of
  its two neighbours along its curve, projected onto the true curve with ``model.project`` (boundary
  nodes on exactly one curve); the full step and half of it are tried (the half step where the full one
  is refused; both are tested in one pass, see :func:`smooth`);
- a move is accepted only if the smallest mean ratio of the node's incident triangles (quads: their four
  corner triangles) strictly increases (which also forbids inversion) and their smallest angle does not
  drop (unless it stays at or above 30 degrees), the two new boundary chords stay
  within ``chord_tolerance`` of the true curve (sliding nodes), and no incident element's composition
  variation, sampled on 10 points per triangle (16 per quad) with the element's region, rises above
  ``max(alpha, its variation before the move)``. Elements whose region has a Lipschitz bound ``L`` with
  ``L * diameter <= alpha`` are certified without sampling.

After the templates mode's flips and smoothing, :func:`lattice_guard` measures every element they changed
on the guarantee's 28-point lattice (10 points can miss a rise above alpha between them) unless an exact
bound settles it, and puts moves back where they broke ``max(alpha, the value before)``.

Fixed: model vertices, curve end points (interface junctions), nodes on two or more curves, and the
nodes of an outer or interface edge that is not a chord between consecutive curve nodes (nothing to
slide along: a node on the mesh boundary or on an interface moves only along its curve).
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hetcad.errors import MeshingError
from meshing.pointmemo import PointEvaluator
from meshing.protocol import MeshableModel
from meshing.variation import variation_values
from meshing.verify import weighted_points

__all__ = ["smooth", "flip_edges", "independent_sets", "greedy_sets", "region_lipschitz", "lattice_guard"]

log = logging.getLogger("hetcad")

_S3 = float(np.sqrt(3.0))
_ANGLE_KEEP = float(np.radians(30.0))


def independent_sets(n: int, edges: NDArray[np.int64], seed: int = 0) -> NDArray[np.int64]:
    """Colour ``n`` nodes so that no edge ``(e, 2)`` joins two nodes of one colour. Returns ``(n,)``
    colour per node (deterministic: Luby rounds with a fixed-seed random priority, a new colour each)."""
    return _priority_rounds(n, edges, seed, smallest_free=False)


def greedy_sets(n: int, edges: NDArray[np.int64], seed: int = 0) -> NDArray[np.int64]:
    """Colour ``n`` nodes so that no edge ``(e, 2)`` joins two nodes of one colour, with few colours:
    Jones-Plassmann rounds (the nodes whose fixed-seed random priority beats every uncoloured neighbour's)
    where each picked node takes the smallest colour none of its coloured neighbours has (at most the
    largest degree + 1 colours; :func:`independent_sets` gives every round a new colour). Returns
    ``(n,)`` colour per node (deterministic)."""
    return _priority_rounds(n, edges, seed, smallest_free=True)


def _priority_rounds(n: int, edges: NDArray[np.int64], seed: int, smallest_free: bool) -> NDArray[np.int64]:
    """The rounds of :func:`independent_sets` (``smallest_free`` False: round k's nodes get colour k)
    and :func:`greedy_sets` (True: each picked node the smallest colour its coloured neighbours lack;
    the former's colouring when a degree is too high for the int64 masks)."""
    prio = np.random.default_rng(seed).permutation(n).astype(np.int64)
    colour = np.full(n, -1, dtype=np.int64)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    a, b = edges[:, 0], edges[:, 1]
    if smallest_free and n and len(edges) and int(np.bincount(edges.ravel(), minlength=n).max()) >= 62:
        smallest_free = False  # the neighbours' colours would not fit one int64 mask
    used = np.zeros(n, dtype=np.int64)  # bit c: a coloured neighbour has colour c
    c = 0
    while (colour < 0).any():
        free = colour < 0
        # only edges between two free nodes matter, now and in every later round: drop the others
        both = free[a] & free[b]
        a, b = a[both], b[both]
        best = np.full(n, -1, dtype=np.int64)
        np.maximum.at(best, a, prio[b])
        np.maximum.at(best, b, prio[a])
        pick = free & (prio > best)
        if not smallest_free:
            colour[pick] = c
            c += 1
            continue
        u = used[pick]
        low = ~u & (u + 1)  # the lowest clear bit
        colour[pick] = np.log2(low.astype(np.float64)).astype(np.int64)
        # the picked nodes' colours reach their uncoloured neighbours
        pa, pb = pick[a], pick[b]
        np.bitwise_or.at(used, b[pa], np.left_shift(1, colour[a[pa]]))
        np.bitwise_or.at(used, a[pb], np.left_shift(1, colour[b[pb]]))
    return colour


def region_lipschitz(model: MeshableModel) -> NDArray[np.float64]:
    """``(r,)`` the regions' Lipschitz bounds (``model.lipschitz``; ``inf`` where none is known), as
    :func:`smooth` and :func:`flip_edges` take them."""
    lips = [model.lipschitz(r) for r in range(model.n_regions)]
    return np.array([np.inf if l is None else float(l) for l in lips])


def _unique_edges(pairs: NDArray[np.int64], n: int) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """``np.unique(np.sort(pairs, axis=1), axis=0, return_inverse=True, return_counts=True)`` for node
    pairs ``(e, 2)`` in ``0..n-1`` (the same rows, inverse and counts) through one integer key per row
    (``np.unique(axis=0)`` sorts structured rows, several times slower)."""
    lo = np.minimum(pairs[:, 0], pairs[:, 1]).astype(np.int64)
    hi = np.maximum(pairs[:, 0], pairs[:, 1]).astype(np.int64)
    W = max(int(n), 1)
    if len(lo) and (int(lo.min()) < 0 or int(hi.max()) >= W or W * W >= 2**62):
        uk, inv, cnt = np.unique(np.column_stack([lo, hi]), axis=0, return_inverse=True, return_counts=True)
        return uk, inv.ravel(), cnt
    k, inv, cnt = np.unique(lo * W + hi, return_inverse=True, return_counts=True)
    return np.column_stack([k // W, k % W]), inv.ravel(), cnt


def _in_sorted(x: NDArray[np.int64], keys: NDArray[np.int64]) -> NDArray[np.bool_]:
    """``np.isin(x, keys)`` for ``keys`` sorted increasing (one binary search per entry of ``x``)."""
    if len(keys) == 0:
        return np.zeros(len(x), bool)
    pos = np.minimum(np.searchsorted(keys, x), len(keys) - 1)
    return keys[pos] == x


def _mean_ratio(P: NDArray[np.float64], T: NDArray[np.int64]) -> NDArray[np.float64]:
    return _mean_ratio_xy(P.take(T[:, 0], axis=0), P.take(T[:, 1], axis=0), P.take(T[:, 2], axis=0))


def _mean_ratio_xy(p0: NDArray[np.float64], p1: NDArray[np.float64], p2: NDArray[np.float64]) -> NDArray[np.float64]:
    """Mean ratio of the triangles with corners ``p0, p1, p2`` ``(t, 2)`` each (:func:`_mean_ratio`)."""
    u, v, w = p1 - p0, p2 - p1, p0 - p2
    area = 0.5 * (u[:, 0] * (-w[:, 1]) - u[:, 1] * (-w[:, 0]))
    # the squared lengths as (d * d).sum(1) adds them ((0.0 + x * x) + y * y, the 0.0 a no-op for squares),
    # column by column: numpy's sum over an axis of 2 costs 10x more
    l2 = ((u[:, 0] * u[:, 0] + u[:, 1] * u[:, 1]) + (v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])
          + (w[:, 0] * w[:, 0] + w[:, 1] * w[:, 1]))
    return 4.0 * _S3 * area / np.maximum(l2, 1e-300)


_BARY = np.array([(1, 0, 0), (0, 1, 0), (0, 0, 1), (0.5, 0.5, 0), (0, 0.5, 0.5), (0.5, 0, 0.5),
                  (1 / 3, 1 / 3, 1 / 3), (2 / 3, 1 / 6, 1 / 6), (1 / 6, 2 / 3, 1 / 6), (1 / 6, 1 / 6, 2 / 3)])
_s = np.linspace(0, 1, 4)
_U, _V = [a.ravel() for a in np.meshgrid(_s, _s)]
_BIL = np.column_stack([(1 - _U) * (1 - _V), _U * (1 - _V), _U * _V, (1 - _U) * _V])


def _variation(model: MeshableModel, P: NDArray[np.float64], E: NDArray[np.int64], reg: NDArray[np.int64],
               ev: PointEvaluator | None = None) -> NDArray[np.float64]:
    """d_max of elements ``E`` (m, 3) or (m, 4) sampled on 10 (16) points with their regions (``ev``:
    the evaluator of the values, default a fresh :class:`~meshing.pointmemo.PointEvaluator`)."""
    if len(E) == 0:
        return np.zeros(0)
    W = _BARY if E.shape[1] == 3 else _BIL
    pts = weighted_points(W, np.asarray(P, dtype=np.float64).take(E, axis=0))
    p = W.shape[0]
    # neighbours share sample points (vertices, side midpoints): each distinct point is evaluated once
    # when the model is slow enough for that to pay
    ev = PointEvaluator(model) if ev is None else ev
    comp = ev(pts.reshape(-1, 2), np.repeat(reg, p)).reshape(len(E), p, -1)
    return _comp_variation(comp)


def _comp_variation(comp: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(m,)`` the largest distance between two of the ``p`` sampled values ``comp`` ``(m, p, k)`` of each
    element (:func:`_variation` after the evaluation)."""
    m, p, k = comp.shape
    # every pair j > i at once: the same differences comp[j] - comp[i] and sums over k as pair by pair
    iu, ju = _PAIRS[p]
    best = np.zeros(m)
    if k < 8 and m >= 512:
        # the same differences, squares (added one by one from +0.0, as numpy's sum over a last axis
        # shorter than 8) and largest pair, point i against the points after it on contiguous rows of
        # elements ((k, p, m): no gathers of the pairs, 2-4x faster than below from ~1500 elements)
        ct = np.ascontiguousarray(comp.transpose(2, 1, 0))  # (k, p, m)
        for lo in range(0, m, 4096):
            c = ct[:, :, lo:lo + 4096]
            b = best[lo:lo + 4096]
            for i in range(p - 1):
                d = c[:, i + 1:] - c[:, i:i + 1]
                d *= d
                s = d[0] + 0.0
                for j in range(1, k):
                    s += d[j]
                np.maximum(b, s.max(axis=0), out=b)
        return np.sqrt(best)
    if k < 8:
        # the k squares added one by one, as numpy's sum over a last axis shorter than 8 does, on
        # contiguous (pairs) rows per value (2.5-3.5x faster than (d * d).sum(-1) for 2-4 values)
        ct = np.ascontiguousarray(comp.transpose(2, 0, 1))  # (k, m, p)
        for lo in range(0, m, 512):
            d = ct[:, lo:lo + 512, ju] - ct[:, lo:lo + 512, iu]
            d *= d
            s = d[0] + 0.0
            for j in range(1, k):
                s += d[j]
            best[lo:lo + 512] = np.maximum(0.0, s.max(axis=1))
        return np.sqrt(best)
    for lo in range(0, m, 512):  # (512, pairs, k) temporaries stay in the cache
        d = comp[lo:lo + 512, ju, :] - comp[lo:lo + 512, iu, :]
        best[lo:lo + 512] = np.maximum(0.0, (d * d).sum(-1).max(axis=1))
    return np.sqrt(best)


def _sample_variations(model: MeshableModel, reqs: list[tuple[int, NDArray[np.float64], NDArray[np.int64]]]
                       ) -> list[NDArray[np.float64]]:
    """d_max (as :func:`_variation`) of the elements of each request ``(kind, X, reg)`` (``kind`` 0
    triangles, 1 quads; their corners ``X`` ``(m, c, 2)`` and regions ``reg`` ``(m,)``), the sample points
    of all the requests in one call of the model (a costly model's calls have a fixed cost too).

    The points are evaluated as they are: nothing is deduplicated or remembered, so no timing decides
    anything. A call's points are ~28 % duplicates (the moving node's fan shares its vertex and its
    spokes' midpoints), but on the turbine blade (4, 0.5; 161,590 points in one smoothing, ~0.24 us a
    point) none of three ways of sparing them paid: finding them by the topology
    (:func:`meshing.pointmemo.lattice_unique`: 115,329 points left, 7.6 ms of its own) gave smooth 96.8
    against 94.3 ms (best of 15, interleaved in one process); hashing them (the former ``PointEvaluator``
    with ``SMOOTH_DEDUP_MIN_COST`` 1e-6 a point) 152 against 146 ms (session 10); the former per-element
    memo of the values whose corners kept their bits (``_SampleCache``, on from 4e-7 a point by its
    probe: 28k of 448k points spared in the stage) a stage of 161-176 against 153-159 ms (3 runs each).
    The timed switches of the last two could also decide differently from run to run."""
    pts_l, reg_l, sizes = [], [], []
    for kind, X, reg in reqs:
        W = _BARY if kind == 0 else _BIL
        p = W.shape[0]
        pts_l.append(weighted_points(W, X).reshape(-1, 2))
        reg_l.append(np.repeat(reg, p))
        sizes.append((len(X), p))
    allp = np.concatenate(pts_l) if pts_l else np.zeros((0, 2))
    if len(allp) == 0:
        return [np.zeros(0) for _ in reqs]
    vals = np.asarray(variation_values(model, model.compositions(allp, np.concatenate(reg_l))),
                      dtype=np.float64).reshape(len(allp), -1)
    out: list[NDArray[np.float64]] = []
    lo = 0
    for m, p in sizes:
        out.append(_comp_variation(vals[lo:lo + m * p].reshape(m, p, -1)) if m else np.zeros(0))
        lo += m * p
    return out


_PAIRS = {p: np.triu_indices(p, 1) for p in (3, 4, len(_BARY), len(_BIL))}


def _move_growth() -> float:
    """The most one corner's move by ``d`` can raise a sampled variation, over ``L * d`` (``L`` the
    region's Lipschitz bound): sample point ``i`` moves by its weight ``w_i`` on that corner times ``d``, so
    the distance between the values at points ``i`` and ``j`` grows by at most ``L d (w_i + w_j)``: the
    largest sum of two of a corner's weights (1 + 2/3 for the 10 triangle and the 16 quad points)."""
    return max(float(np.sort(W[:, c])[-2:].sum()) for W in (_BARY, _BIL) for c in range(W.shape[1]))


_MOVE_GROWTH = _move_growth()


def element_variations(model: MeshableModel, points: NDArray[np.float64], triangles: NDArray[np.int64],
                       tri_region: NDArray[np.int64], quads: NDArray[np.int64] | None = None,
                       quad_region: NDArray[np.int64] | None = None, chunk: int = 20000) -> NDArray[np.float64]:
    """``(t + q,)`` the sampled variation (10 points per triangle, 16 per quad) of every element,
    triangles first, as used by :func:`smooth` and :func:`flip_edges`."""
    ev = PointEvaluator(model)
    out = [_variation(model, points, triangles[i:i + chunk], tri_region[i:i + chunk], ev)
           for i in range(0, len(triangles), chunk)]
    if quads is not None and len(quads):
        out += [_variation(model, points, quads[i:i + chunk], quad_region[i:i + chunk], ev)  # type: ignore[index]
                for i in range(0, len(quads), chunk)]
    return np.concatenate(out) if out else np.zeros(0)


def smooth(
    model: MeshableModel,
    points: NDArray[np.float64],
    triangles: NDArray[np.int64],
    tri_region: NDArray[np.int64],
    curve_nodes: list[NDArray[np.int64]],
    fixed: NDArray[np.bool_],
    *,
    alpha: float,
    chord_tolerance: float,
    quads: NDArray[np.int64] | None = None,
    quad_region: NDArray[np.int64] | None = None,
    iterations: int = 4,
    variation: NDArray[np.float64] | None = None,
    lipschitz: NDArray[np.float64] | None = None,
    variation_bound: NDArray[np.float64] | None = None,
    tri_angles: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """Relocate nodes to improve quality (see module docstring). Returns new points ``(n, 2)`` and
    statistics (moves accepted per iteration, refusals for fidelity, time; ``stats["variation"]`` is the
    updated per-element variation cache, NaN where stale: entries of ``variation``, or when it is not
    given the elements never tested, are computed on demand). ``lipschitz``:
    the regions' bounds ``(r,)`` (``inf`` where none is known) when the caller has them, else
    ``model.lipschitz`` is asked. ``variation_bound``: upper bounds ``(t + q,)`` of the elements'
    variations where ``variation`` is stale (NaN or inf: none); when given, the updated bounds are
    ``stats["variation_bound"]`` (an element whose bound after a move is at most alpha is not sampled).
    ``tri_angles``: the triangles' smallest angles (as :func:`flip_edges` returns them, ``(t,)``); when
    given, those after the moves are ``stats["tri_angles"]``."""
    t0 = time.perf_counter()
    if iterations < 0:
        raise MeshingError(f"smooth: iterations must be >= 0, got {iterations}")
    P = np.array(points, dtype=np.float64, copy=True)
    n = len(P)
    T = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    Q = np.zeros((0, 4), np.int64) if quads is None else np.asarray(quads, dtype=np.int64).reshape(-1, 4)
    qreg = np.zeros(0, np.int64) if quad_region is None else np.asarray(quad_region, dtype=np.int64)
    # check triangles: the triangles, and the 4 corner triangles of each quad
    qt = Q[:, [[0, 1, 2], [1, 2, 3], [2, 3, 0], [3, 0, 1]]].reshape(-1, 3)
    CT = np.vstack([T, qt])
    ct_elem = np.concatenate([np.arange(len(T)), len(T) + np.repeat(np.arange(len(Q)), 4)])
    # element list for fidelity: triangles then quads
    elem_reg = np.concatenate([tri_region, qreg]).astype(np.int64)
    # incidences node -> check triangle
    inc_node = CT.ravel()
    inc_ct = np.repeat(np.arange(len(CT)), 3)
    # np.argsort(inc_node, kind="stable") by one plain sort of the keys (node, position), all distinct
    m3 = np.int64(max(len(inc_node), 1))
    if n * int(m3) < 2**62:
        order = np.sort(inc_node * m3 + np.arange(len(inc_node))) % m3
    else:
        order = np.argsort(inc_node, kind="stable")
    inc_node, inc_ct = inc_node[order], inc_ct[order]
    # edges (triangle edges, quad edges and quad diagonals)
    # (the real edges once: the Laplacian neighbours, and with the regions the boundary below)
    key = np.vstack([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]], Q[:, [0, 1]], Q[:, [1, 2]], Q[:, [2, 3]], Q[:, [3, 0]]])
    uk, einv, cnt = _unique_edges(key, n)
    LE = uk
    E = uk if len(Q) == 0 else _unique_edges(np.vstack([uk, Q[:, [0, 2]], Q[:, [1, 3]]]), n)[0]
    deg = np.maximum(np.bincount(LE.ravel(), minlength=n).astype(np.float64), 1.0)
    # adjacency rows with their columns increasing (scipy's canonical CSR of the symmetric edge matrix)
    W = np.int64(max(n, 1))
    akey = np.sort(np.concatenate([LE[:, 0] * W + LE[:, 1], LE[:, 1] * W + LE[:, 0]]))
    adj_col = akey % W
    adj_start = np.searchsorted(akey // W, np.arange(n))
    adj_cnt = np.bincount(akey // W, minlength=n)
    # node classes
    on_curves = np.zeros(n, dtype=np.int64)
    curve_of = np.full(n, -1, dtype=np.int64)
    prev_n = np.full(n, -1, dtype=np.int64)
    next_n = np.full(n, -1, dtype=np.int64)
    for ci, cn in enumerate(curve_nodes):
        cn = np.asarray(cn, dtype=np.int64)
        if len(cn) == 0:
            continue
        on_curves[cn] += 1
        curve_of[cn] = ci
        if len(cn) >= 3:
            prev_n[cn[1:-1]] = cn[:-2]
            next_n[cn[1:-1]] = cn[2:]
    # nodes on the mesh boundary that no curve claims are fixed too
    ereg = np.concatenate([np.tile(tri_region, 3), np.tile(qreg, 4)]).astype(np.int64)
    rlo = np.full(len(uk), np.iinfo(np.int64).max)
    rhi = np.full(len(uk), -1)
    np.minimum.at(rlo, einv, ereg)
    np.maximum.at(rhi, einv, ereg)
    bedge = (cnt == 1) | (rlo != rhi)  # outer and interface edges
    bnd = np.zeros(n, bool)
    bnd[uk[bedge].ravel()] = True
    # a boundary or interface edge that is not a chord between consecutive curve nodes (e.g. around a
    # piece lost at a corner) is not on a curve that its nodes could slide along: its nodes stay put
    ckey = [np.sort(np.column_stack([cn[:-1], cn[1:]]), axis=1) for cn in curve_nodes if len(cn) >= 2]
    W = np.int64(max(n, 1))
    on_chord = _in_sorted(uk[:, 0] * W + uk[:, 1], np.sort(np.concatenate([c[:, 0] * W + c[:, 1] for c in ckey]))
                          if ckey else np.zeros(0, np.int64))
    off = np.zeros(n, bool)
    off[uk[bedge & ~on_chord].ravel()] = True
    fix = np.asarray(fixed, bool).copy() | (on_curves >= 2) | (bnd & (on_curves == 0)) | off
    sliding = (~fix) & (on_curves == 1) & (prev_n >= 0)
    fix |= (on_curves == 1) & (prev_n < 0)
    interior = (~fix) & (on_curves == 0)
    movable = sliding | interior
    # only the movable nodes move, so only they need colours: the edges between two of them (a node that
    # stays put may share an element with anything), far fewer colours than colouring the whole graph
    # (greedy colours: about half as many sets as one colour per Luby round, 7 instead of 15 on the turbine
    # blade, so half the rounds of fixed per-set costs)
    colour = greedy_sets(n, E[movable[E[:, 0]] & movable[E[:, 1]]])
    n_col = int(colour.max()) + 1 if n else 0
    if lipschitz is None:
        L = region_lipschitz(model)
    else:
        L = np.asarray(lipschitz, dtype=np.float64).reshape(model.n_regions)
    stats: dict[str, Any] = {"accepted": [], "refused_fidelity": 0, "refused_chord": 0,
                             "n_movable": int(movable.sum()), "n_sliding": int(sliding.sum()), "n_colours": n_col,
                             "n_fixed_off_curve": int(off.sum()), "half_steps": 0, "half_after_fidelity": 0}
    starts = np.searchsorted(inc_node, np.arange(n + 1))
    all_E = [T, Q]
    # no cache given: every entry stale (NaN), computed when an element is first tested (the value it
    # had from the start: an element whose node moves gets its new value then)
    V = (np.full(len(T) + len(Q), np.nan) if variation is None
         else np.array(variation, dtype=np.float64, copy=True))
    # upper bounds of the elements' sampled variations where V is stale (inf: none known): an element
    # whose bound after a move is at most alpha is accepted without sampling (its value is not needed:
    # the move is refused only above max(alpha, the value before))
    U = _bounds(variation_bound, len(V))
    # element node table (triangles padded with the dummy node n)
    EN_all = np.vstack([np.pad(T, ((0, 0), (0, 1)), constant_values=n), Q])

    def elem_nodes(ei: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        return ei[ei < len(T)], ei[ei >= len(T)] - len(T)

    sets = [np.flatnonzero(movable & (colour == c)) for c in range(n_col)]
    # mean ratio and smallest angle of every check triangle, kept up to date as nodes move (the same bits
    # as recomputed: the same corners in the same order)
    XC = P.take(CT.T, axis=0)
    qc = _mean_ratio_xy(XC[0], XC[1], XC[2])
    if tri_angles is None:
        ac = _min_angle_xy(XC[0], XC[1], XC[2])
    else:  # the triangles' given, the quads' corner triangles' computed
        ac = np.concatenate([np.asarray(tri_angles, dtype=np.float64).reshape(len(T)),
                             _min_angle_xy(XC[0, len(T):], XC[1, len(T):], XC[2, len(T):])])
    adj_rows: dict[int, Any] = {}
    inc_rows: dict[int, tuple[Any, ...]] = {}

    def _fidelity(better: NDArray[np.bool_], cand: NDArray[np.float64], S: NDArray[np.int64], PS: NDArray[np.float64],
                  el_own: NDArray[np.int64], uel: NDArray[np.int64],
                  pend: list[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]]) -> NDArray[np.bool_]:
        """Which of the nodes ``better`` of ``S`` ``(s,)`` at their candidates ``cand`` ``(s, 2)`` (from ``PS``,
        their positions now) the fidelity of their incident elements refuses (only those not certified by
        Lipschitz are sampled); appends to ``pend`` the cache entries (elements, values, bounds) of the
        accepted ones' elements."""
        refused = np.zeros(len(S), bool)
        if not better.any():
            return refused
        bi = np.flatnonzero(better)
        bsel = better[el_own]
        els = uel[bsel]  # the elements of the accepted nodes (sorted, once each)
        els_own = el_own[bsel]  # and their node (index in S)
        tri_e, quad_e = elem_nodes(els)
        own_k = (els_own[els < len(T)], els_own[els >= len(T)])
        # how far each node of S moves (only the accepted ones' are used)
        dS = np.hypot(*(cand - PS).T)
        reqs: list[tuple[int, NDArray[np.float64], NDArray[np.int64]]] = []
        pnd: list[tuple[int, NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]] = []
        upd_e: list[NDArray[np.int64]] = []
        upd_v: list[NDArray[np.float64]] = []
        upd_u: list[NDArray[np.float64]] = []
        # the points with the nodes ``better`` at their candidates (a working copy of P, put back after)
        Sb = S[bi]
        Pw[Sb] = cand[bi]
        for kind, ids in ((0, tri_e), (1, quad_e)):
            if len(ids) == 0:
                continue
            EN = all_E[kind].take(ids, axis=0)
            gid = ids + (len(T) if kind else 0)
            reg = elem_reg[gid]
            Lr = L[reg]
            eo = own_k[kind]
            if (Lr == np.inf).all():  # no bound known: nothing is certified (inf x diam > alpha)
                doubt = np.ones(len(ids), bool)
                ub = np.full(len(ids), np.inf)
            else:
                X = Pw.take(EN, axis=0)
                # the longest of the corner pairs i < j (hypot(-x, -y) = hypot(x, y), the
                # diagonal's zeros never the largest: the same bits as over every pair)
                iu, ju = _PAIRS[EN.shape[1]]
                D = X.take(iu, axis=1) - X.take(ju, axis=1)
                h = np.hypot(D[:, :, 0], D[:, :, 1])
                diam = h[:, 0].copy()  # the max over the pairs (np.max(h, axis=1), column by column)
                for j in range(1, h.shape[1]):
                    np.maximum(diam, h[:, j], out=diam)
                # two upper bounds of the new sampled variation: L x diameter, and the value
                # (or bound) before the move plus the most the move can add to it (see
                # _MOVE_GROWTH)
                base = V[gid]
                nb = np.isnan(base)
                base[nb] = U[gid[nb]]
                with np.errstate(invalid="ignore"):  # inf x 0: no bound (NaN, ignored)
                    ub = np.fmin(Lr * diam, base + _MOVE_GROWTH * Lr * dS[eo])
                doubt = ~(ub <= alpha)
            # certified elements: the exact cache entry becomes stale (NaN, recomputed on
            # demand), the bound is kept
            cert = ~doubt
            upd_e.append(gid[cert])
            upd_v.append(np.full(int(cert.sum()), np.nan))
            upd_u.append(ub[cert])
            if not doubt.any():
                continue
            ENd = EN.compress(doubt, axis=0)
            reqs.append((kind, Pw.take(ENd, axis=0), reg[doubt]))
            pnd.append((kind, eo[doubt], gid[doubt], ENd, reg[doubt]))
        if reqs:
            vals = _sample_variations(model, reqs)
            # the value before the move decides only where the new one exceeds alpha (the
            # move is refused if it exceeds max(alpha, old) too): known (V), at most alpha
            # (U <= alpha: the threshold is alpha), else sampled now
            reqs_o: list[tuple[int, NDArray[np.float64], NDArray[np.int64]]] = []
            olds = []
            for (kind, eo, gidx, ENd, rd), v_new in zip(pnd, vals):
                v_old = V[gidx]
                need = np.flatnonzero((v_new > alpha + 1e-12) & np.isnan(v_old) & ~(U[gidx] <= alpha))
                olds.append((v_old, need))
                if len(need):
                    reqs_o.append((kind, P.take(ENd[need], axis=0), rd[need]))
            vals_o = _sample_variations(model, reqs_o) if reqs_o else []
            j = 0
            for (kind, eo, gidx, ENd, rd), v_new, (v_old, need) in zip(pnd, vals, olds):
                if len(need):
                    v_old[need] = vals_o[j]
                    # the elements' values now (valid until one of their nodes moves, when
                    # the update below replaces them): not sampled again at the half step
                    V[gidx[need]] = vals_o[j]
                    j += 1
                # unknown old values are at most alpha here (or the new one is)
                badel = v_new > np.maximum(alpha, np.where(np.isnan(v_old), alpha, v_old)) + 1e-12
                upd_e.append(gidx)
                upd_v.append(v_new)
                upd_u.append(v_new)
                refused[eo[badel]] = True
        Pw[Sb] = P.take(Sb, axis=0)
        if refused.any():
            stats["refused_fidelity"] += int((better & refused).sum())
        # the cache entries of the elements whose nodes all stay accepted
        if upd_e:
            ge, gv, gu = np.concatenate(upd_e), np.concatenate(upd_v), np.concatenate(upd_u)
            mv = np.zeros(n + 1, bool)
            mv[S[better & ~refused]] = True
            # an element is updated if one of its nodes moves (exactly one can: independent set)
            EG = EN_all.take(ge, axis=0)
            hit = mv.take(EG[:, 0]) | mv.take(EG[:, 1]) | mv.take(EG[:, 2]) | mv.take(EG[:, 3])
            pend.append((ge[hit], gv[hit], gu[hit]))
        return refused

    st_rows: dict[int, tuple[Any, ...]] = {}
    Pw = P.copy()  # P with some nodes at their candidates inside _fidelity (else equal to P)
    for it in range(iterations):
        acc_it = 0
        for c in range(n_col):
            S = sets[c]
            if len(S) == 0:
                continue
            # proposals
            lap = np.zeros((len(S), 2))
            sl = sliding[S]
            it_ = ~sl
            if it_.any():
                # mean of edge neighbours
                Si = S[it_]
                if c not in adj_rows:  # the same rows every iteration
                    # rows by decreasing degree: those with a k-th neighbour are the first nk[k]; NB[k]
                    # their k-th neighbours (columns increasing)
                    dg = adj_cnt[Si]
                    pm = np.argsort(-dg, kind="stable")
                    dmax = int(dg.max(initial=0))
                    nk = np.searchsorted(-dg[pm], -np.arange(dmax), side="left").tolist()
                    kk = np.arange(dmax)
                    NB = adj_col[np.minimum(adj_start[Si[pm]][None, :] + kk[:, None], max(len(adj_col) - 1, 0))] \
                        if dmax else np.zeros((0, len(Si)), np.int64)
                    inv = np.empty_like(pm)
                    inv[pm] = np.arange(len(pm))
                    adj_rows[c] = (NB, nk, inv)
                # the sum over each row's neighbours in column order from 0.0, as the sparse product
                # (scipy's csr_matvecs: y += 1.0 * x per stored entry) that this replaces
                NB, nk, inv = adj_rows[c]
                acc = np.zeros((len(Si), 2))
                for k, m_ in enumerate(nk):
                    acc[:m_] += P.take(NB[k, :m_], axis=0)
                lap[it_] = acc.take(inv, axis=0) / deg.take(Si)[:, None]
            if sl.any():
                Ss = S[sl]
                mid = 0.5 * (P.take(prev_n[Ss], axis=0) + P.take(next_n[Ss], axis=0))
                lap[sl] = mid
            # incident check triangles of S (the same every iteration)
            if c not in inc_rows:
                cnts = starts[S + 1] - starts[S]
                rows = np.repeat(starts[S], cnts) + (np.arange(cnts.sum()) - np.repeat(np.cumsum(cnts) - cnts, cnts))
                owner_ = np.repeat(np.arange(len(S)), cnts)
                CTc_ = CT[inc_ct[rows]]
                # the corners of each check triangle that are its node of S (one node: independent set;
                # one corner unless the triangle repeats a node)
                mc_ = (CTc_ == S[owner_, None]).T  # (3, t)
                if (mc_.sum(axis=0) == 1).all():  # (always, but for a degenerate triangle) its index
                    mc_ = np.argmax(mc_, axis=0)
                has_ = cnts > 0
                # the elements of the check triangles, once each (sorted), and their node of S
                uel_, fi_ = np.unique(ct_elem[inc_ct[rows]], return_index=True)
                inc_rows[c] = (owner_, inc_ct[rows], CTc_, mc_, ((np.cumsum(cnts) - cnts)[has_], has_),
                               uel_, owner_[fi_])
            owner, cts, CTc, mc, seg, uel, el_own = inc_rows[c]
            nS = len(S)
            PS = P.take(S, axis=0)
            X0 = P.take(CTc.T, axis=0)  # (3, t, 2) corners of the check triangles
            rq, ra = qc[cts], ac[cts]  # their mean ratios and smallest angles now
            q_old = _seg_min(rq, seg)
            a_old = _seg_min(ra, seg)
            a_floor = np.minimum(a_old, _ANGLE_KEEP)
            # both steps at once: the full step's and the half step's candidates are tested together
            # (mean ratio, angle, chords: one projection of each kind per set), rows 0..nS-1 the full
            # step, nS..2nS-1 the half step. The half step is taken only where the full one is refused,
            # so its fidelity is sampled with the full step's for the nodes that the cheaper tests refuse
            # at the full step, and after it for those the full step's fidelity refuses. The outcome is
            # the one of trying the half step after the full step: each node's tests depend only on its
            # own elements, which no other node of S shares, and the projection is point by point.
            cf = PS + 1.0 * (lap - PS)
            ch = PS + 0.5 * (lap - PS)
            if sl.any():
                ns_ = int(sl.sum())
                cs_ = curve_of[S[sl]]
                pr = model.project(np.vstack([cf.compress(sl, axis=0), ch.compress(sl, axis=0)]), np.concatenate([cs_, cs_]))
                cf[sl] = pr[:ns_]
                ch[sl] = pr[ns_:]
            C2 = np.vstack([cf, ch])
            if c not in st_rows:  # the check triangles twice (the same every iteration)
                first_, has_ = seg
                st_rows[c] = (np.concatenate([mc, mc], axis=-1), np.concatenate([owner, owner + nS]),
                              (np.concatenate([first_, first_ + len(owner)]), np.concatenate([has_, has_])))
            mc2, owner2, seg2 = st_rows[c]
            X02 = np.concatenate([X0, X0], axis=1)
            Xn = _at_candidates(X02, mc2, owner2, C2, None)
            qv = _mean_ratio_xy(Xn[0], Xn[1], Xn[2])
            q2 = _seg_min(qv, seg2)
            qo2 = np.concatenate([q_old, q_old])
            b2 = q2 > qo2 + 1e-12
            # the smallest incident angle may not drop (below 30 degrees) for a better mean ratio
            # (the angles only of the candidates that gained: the others' are never used)
            av = np.full(len(owner2), np.inf)
            rwa = np.flatnonzero(b2[owner2])
            if len(rwa):
                Xa = _at_candidates(X02, mc2, owner2, C2, rwa)
                av[rwa] = _min_angle_xy(Xa[0], Xa[1], Xa[2])
            a2 = _seg_min(av, seg2)
            b2 &= a2 >= np.concatenate([a_floor, a_floor]) - 1e-12
            bad_h = np.zeros(nS, bool)
            if sl.any():
                # the new chords must stay within the chord tolerance of the true curve (both chords'
                # midpoints of both steps in one call)
                sl2 = np.concatenate([sl, sl])
                chk = np.flatnonzero(b2 & sl2)
                if len(chk):
                    s_ids = np.concatenate([S, S])[chk]
                    Cc = C2.take(chk, axis=0)
                    m1 = 0.5 * (Cc + P.take(prev_n[s_ids], axis=0))
                    m2 = 0.5 * (Cc + P.take(next_n[s_ids], axis=0))
                    cid = curve_of[s_ids]
                    mm = np.vstack([m1, m2])
                    pr = model.project(mm, np.concatenate([cid, cid]))
                    dd = np.hypot(*(pr - mm).T)
                    d1, d2 = dd[:len(m1)], dd[len(m1):]
                    bad = (d1 > chord_tolerance) | (d2 > chord_tolerance)
                    badc = chk[bad]
                    b2[badc] = False
                    stats["refused_chord"] += int((badc < nS).sum())
                    bad_h[badc[badc >= nS] - nS] = True
            bf, bh = b2[:nS], b2[nS:]
            pend: list[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]] = []
            # fidelity: the full step's passes, and the half step's of the nodes whose full step failed
            # already
            r1h = bh & ~bf
            refused = _fidelity(bf | r1h, np.where(bf[:, None], cf, ch), S, PS, el_own, uel, pend)
            acc_f = bf & ~refused
            acc_h = r1h & ~refused
            r2 = bh & bf & refused  # the full step refused for fidelity: the half step's fidelity now
            if r2.any():
                acc_h |= r2 & ~_fidelity(r2, ch, S, PS, el_own, uel, pend)
                stats["half_after_fidelity"] += int(r2.sum())
            stats["half_steps"] += int(acc_h.sum())
            # the half step's chord refusals count where the half step is tried (the full one refused)
            stats["refused_chord"] += int((bad_h & ~acc_f).sum())
            best_pos = np.where(acc_f[:, None], cf, np.where(acc_h[:, None], ch, PS))
            # the check triangles of the accepted nodes: their new qualities
            rb = acc_f[owner]
            rq[rb] = qv[:len(owner)][rb]
            ra[rb] = av[:len(owner)][rb]
            rb = acc_h[owner]
            rq[rb] = qv[len(owner):][rb]
            ra[rb] = av[len(owner):][rb]
            moved = (best_pos[:, 0] != PS[:, 0]) | (best_pos[:, 1] != PS[:, 1])
            qc[cts] = rq
            ac[cts] = ra
            if pend:
                # the cache entries of the step taken (each element at most once: one node of S each)
                V[np.concatenate([p_[0] for p_ in pend])] = np.concatenate([p_[1] for p_ in pend])
                U[np.concatenate([p_[0] for p_ in pend])] = np.concatenate([p_[2] for p_ in pend])
            P[S] = best_pos
            Pw[S] = best_pos
            acc_it += int(moved.sum())
        stats["accepted"].append(acc_it)
        if acc_it <= 0.01 * max(int(movable.sum()), 1):
            break
    stats["time"] = time.perf_counter() - t0
    log.debug("smooth: %s", stats)
    stats["variation"] = V
    if variation_bound is not None:
        stats["variation_bound"] = U
    if tri_angles is not None:
        stats["tri_angles"] = ac[:len(T)]
    return P, stats


def _bounds(bound: NDArray[np.float64] | None, m: int) -> NDArray[np.float64]:
    """``(m,)`` the variation bounds given (a copy; NaN, meaning none, as inf), inf when none are given."""
    if bound is None:
        return np.full(m, np.inf)
    U = np.array(bound, dtype=np.float64, copy=True).reshape(m)
    U[np.isnan(U)] = np.inf
    return U


def _min_angle(P: NDArray[np.float64], T: NDArray[np.int64]) -> NDArray[np.float64]:
    """Smallest interior angle (radians) of triangles ``T`` (t, 3); negative-area triangles get -1."""
    return _min_angle_xy(P.take(T[:, 0], axis=0), P.take(T[:, 1], axis=0), P.take(T[:, 2], axis=0))


def _min_angle_xy(A: NDArray[np.float64], B: NDArray[np.float64], C: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`_min_angle` of the triangles with corners ``A, B, C`` ``(t, 2)`` each."""
    out = np.full(len(A), np.inf)
    area = None
    for p, q, r in ((A, B, C), (B, C, A), (C, A, B)):
        u, v = q - p, r - p
        cross = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
        if area is None:  # (B - A) x (C - A): the signed area (twice)
            area = cross
        dot = (u[:, 0] * v[:, 0] + 0.0) + u[:, 1] * v[:, 1]  # (u * v).sum(1) bit for bit (from +0.0), 10x faster
        out = np.minimum(out, np.arctan2(np.abs(cross), dot))
    return np.where(area > 0, out, -1.0)


def _at_candidates(X0: NDArray[np.float64], mc: NDArray[np.bool_], owner: NDArray[np.int64],
                   cand: NDArray[np.float64], rows: NDArray[np.int64] | None) -> NDArray[np.float64]:
    """Corners ``(3, t, 2)`` of the check triangles ``rows`` (None: all) with the corners ``mc`` ``(3, t)``
    of their node of S (or ``(t,)`` the one corner) at its candidate ``cand[owner]`` (the others as in
    ``X0``)."""
    if mc.ndim == 1:
        # X0.take and flat element writes: the same values as X0[:, rows] and X[mc, arange] = cand[owner],
        # 5-10x faster (numpy's fancy indexing of 2-D rows)
        if rows is None:
            X, m, o = X0.copy(), mc, owner
        else:
            X, m, o = X0.take(rows, axis=1), mc.take(rows), owner.take(rows)
        v = cand.take(o, axis=0)
        fl = (m * X.shape[1] + np.arange(len(m))) * 2
        Xr = X.reshape(-1)  # a view (copy and take give contiguous arrays)
        Xr[fl] = v[:, 0]
        Xr[fl + 1] = v[:, 1]
        return X
    if rows is None:
        X, m, o = X0.copy(), mc, owner
    else:
        X, m, o = X0[:, rows], mc[:, rows], owner[rows]
    for j in range(3):
        X[j][m[j]] = cand[o[m[j]]]
    return X


def _locally_delaunay(A: NDArray[np.float64], B: NDArray[np.float64], C: NDArray[np.float64],
                      D: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``(e,)`` whether ``D`` lies outside the circumcircle of the counter-clockwise triangles ``(A, B, C)``
    (corners ``(e, 2)`` each) by more than the incircle determinant's rounding (``1e-12`` of the sum of
    its terms' magnitudes, Shewchuk's bound being ~1e-15): then the edge ``AB`` of the quadrilateral
    ``A D B C`` is locally Delaunay, so flipping it cannot raise the smaller minimum angle of its two
    triangles (Lawson: of the two triangulations of a convex quadrilateral the Delaunay one has the
    larger minimum angle; a non-convex one's flip inverts a triangle)."""
    ax, ay = A[:, 0] - D[:, 0], A[:, 1] - D[:, 1]
    bx, by = B[:, 0] - D[:, 0], B[:, 1] - D[:, 1]
    cx, cy = C[:, 0] - D[:, 0], C[:, 1] - D[:, 1]
    la, lb, lc = ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy
    t1, t2, t3, t4, t5, t6 = by * lc, lb * cy, bx * lc, lb * cx, bx * cy, by * cx
    det = ax * (t1 - t2) - ay * (t3 - t4) + la * (t5 - t6)
    mag = (np.abs(ax) * (np.abs(t1) + np.abs(t2)) + np.abs(ay) * (np.abs(t3) + np.abs(t4))
           + la * (np.abs(t5) + np.abs(t6)))
    return det < -1e-12 * mag


def _seg_min(vals: NDArray[np.float64], seg: tuple[NDArray[np.int64], NDArray[np.bool_]]) -> NDArray[np.float64]:
    """Per node the smallest of its rows of ``vals`` (rows sorted by node; ``seg``: the first row of each
    node that has rows, and which nodes have rows); ``inf`` for nodes without rows
    (``np.minimum.at`` into ``inf``, exact, several times faster)."""
    first, has = seg
    out = np.full(len(has), np.inf)
    if len(first):
        out[has] = np.minimum.reduceat(vals, first)
    return out


def flip_edges(
    model: MeshableModel,
    points: NDArray[np.float64],
    triangles: NDArray[np.int64],
    tri_region: NDArray[np.int64],
    constrained: NDArray[np.int64],
    *,
    alpha: float,
    max_passes: int = 30,
    variation: NDArray[np.float64] | None = None,
    variation_bound: NDArray[np.float64] | None = None,
    angles: NDArray[np.float64] | None = None,
    lipschitz: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.int64], dict[str, Any]]:
    """Edge flips that raise the smaller minimum angle of the two triangles of an edge (a local
    max-min-angle / Delaunay criterion), never across a ``constrained`` edge ``(c, 2)`` (the curves) nor
    between two regions, never producing an inverted triangle, and refused when a new triangle's composition
    variation would exceed ``max(alpha, the variation of the two old triangles)`` (Lipschitz-certified or
    sampled like :func:`smooth`). Vectorised: each pass flips an independent set of edges.

    ``variation`` is the per-triangle variation cache (first ``t`` entries used; NaN or None: computed
    where needed); the updated cache is ``stats["variation"]`` (NaN where never computed).
    ``variation_bound``: upper bounds of the triangles' variations where the cache is stale (NaN or inf:
    none; as :func:`smooth` returns them): a triangle whose bound is at most alpha needs no sampling (the
    refusal threshold is alpha there); the updated bounds are ``stats["variation_bound"]``.
    ``angles``: the triangles' smallest angles (:func:`_min_angle` of ``points`` and ``triangles``, e.g.
    :func:`smooth`'s ``stats["tri_angles"]``; None: computed); those of the result are ``stats["angles"]``.
    ``lipschitz``: the regions' bounds ``(r,)`` (``inf`` where none is known) when the caller has them (as
    :func:`smooth` takes them), else ``model.lipschitz`` is asked.
    Returns the new triangles ``(t, 3)`` (same count, same regions per index) and statistics.
    """
    T = np.array(triangles, dtype=np.int64, copy=True)
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    W = np.int64(max(n, 1))
    ck = np.sort(np.asarray(constrained, dtype=np.int64).reshape(-1, 2), axis=1)
    ckey = np.unique(ck[:, 0] * W + ck[:, 1])
    L = region_lipschitz(model) if lipschitz is None else np.asarray(lipschitz, dtype=np.float64).reshape(model.n_regions)
    stats: dict[str, Any] = {"flips": [], "refused_fidelity": 0}
    nt = len(T)
    # no cache given: every entry stale (NaN), computed when a flip of the triangle is tested (as in
    # :func:`smooth`; most triangles never are)
    V = (np.full(nt, np.nan) if variation is None else np.array(variation, dtype=np.float64, copy=True))
    U = _bounds(variation_bound, nt)
    # the smallest angle of every triangle, and per edge (by key) its flipped pair's from the last pass:
    # kept up to date as triangles flip (the points do not move here, so the same bits as recomputed)
    tri_ang = _min_angle(points, T) if angles is None else np.array(angles, dtype=np.float64, copy=True)
    prev_key = np.zeros(0, np.int64)
    prev_new = np.zeros(0)
    changed = np.ones(nt, bool)  # triangles flipped in the last pass (all at the start)
    for _ in range(max_passes):
        # directed edges j: (T[:, j], T[:, j+1]), opposite vertex T[:, j+2]
        a = T.ravel()
        b = T[:, [1, 2, 0]].ravel()
        c = T[:, [2, 0, 1]].ravel()
        tri = np.repeat(np.arange(nt), 3)
        key = np.minimum(a, b) * W + np.maximum(a, b)
        # np.argsort(key, kind="stable") by one plain sort of the distinct keys (key, position)
        m3 = np.int64(max(len(key), 1))
        if int(W) * int(W) * int(m3) < 2**62:
            order = np.sort(key * m3 + np.arange(len(key))) % m3
        else:
            order = np.argsort(key, kind="stable")
        ks = key[order]
        same = np.flatnonzero(ks[1:] == ks[:-1])
        i1, i2 = order[same], order[same + 1]
        t1, t2 = tri[i1], tri[i2]
        ok = (tri_region[t1] == tri_region[t2]) & ~_in_sorted(ks[same], ckey)
        i1, i2, t1, t2 = i1[ok], i2[ok], t1[ok], t2[ok]
        if len(i1) == 0:
            stats["flips"].append(0)
            break
        ea, eb, ec, ed = a[i1], b[i1], c[i1], c[i2]  # t1 = (ea, eb, ec), t2 = (eb, ea, ed)
        new1 = np.column_stack([ea, ed, ec])
        new2 = np.column_stack([ed, eb, ec])
        old_q = np.minimum(tri_ang[t1], tri_ang[t2])
        ekey = ks[same][ok]
        # an edge whose two triangles did not flip has the same four corners in the same order (the same
        # positions in T): its flipped pair's angle from the last pass
        new_q = np.empty(len(ekey))
        fresh = changed[t1] | changed[t2]
        if len(prev_key):
            keep = np.flatnonzero(~fresh)
            new_q[keep] = prev_new[np.searchsorted(prev_key, ekey[keep])]
        else:
            fresh[:] = True
        fi = np.flatnonzero(fresh)
        # the locally Delaunay edges between two counter-clockwise triangles cannot gain (their gain is
        # at most 0, never above the 1e-9 below): no angles computed, -inf kept for the next pass
        dl = (tri_ang[t1[fi]] > 0) & (tri_ang[t2[fi]] > 0)
        fd = fi[dl]
        dl[dl] = _locally_delaunay(points.take(ea[fd], axis=0), points.take(eb[fd], axis=0), points.take(ec[fd], axis=0),
                                   points.take(ed[fd], axis=0))
        new_q[fi[dl]] = -np.inf
        fi = fi[~dl]
        na1 = _min_angle(points, new1[fi])
        na2 = _min_angle(points, new2[fi])
        new_q[fi] = np.minimum(na1, na2)
        prev_key, prev_new = ekey, new_q
        gain = new_q - old_q
        cand = gain > 1e-9
        if not cand.any():
            stats["flips"].append(0)
            break
        ci = np.flatnonzero(cand)
        # independent set: each triangle keeps its best candidate edge
        g = gain[ci]
        best = np.full(nt, -np.inf)
        np.maximum.at(best, t1[ci], g)
        np.maximum.at(best, t2[ci], g)
        pick = ci[(g >= best[t1[ci]]) & (g >= best[t2[ci]])]
        # ties: keep one edge per triangle
        used = np.zeros(nt, bool)
        keep = []
        for e in pick:  # small after the gain filter; deterministic order
            if not used[t1[e]] and not used[t2[e]]:
                used[t1[e]] = used[t2[e]] = True
                keep.append(e)
        pick = np.asarray(keep, dtype=np.int64)
        # fidelity of the new triangles
        reg = tri_region[t1[pick]]
        X = np.stack([points.take(new1[pick], axis=0), points.take(new2[pick], axis=0)])
        diam = np.max(np.linalg.norm(X[:, :, :, None, :] - X[:, :, None, :, :], axis=-1).reshape(2, len(pick), -1), axis=(0, 2))
        doubt = ~(L[reg] * diam <= alpha)
        cert = pick[~doubt]
        if doubt.any():
            dp = pick[doubt]
            rd = reg[doubt]
            # both new triangles of every pair in one call of the model (the bits of _variation each)
            vn1, vn2 = _sample_variations(model, [(0, points.take(new1[dp], axis=0), rd),
                                                  (0, points.take(new2[dp], axis=0), rd)])
            vnew = np.maximum(vn1, vn2)
            # the old triangles' values decide only where a new one exceeds alpha: known (V), at most
            # alpha (U <= alpha: the threshold is alpha), else sampled now
            hi = np.flatnonzero(vnew > alpha + 1e-12)
            for tt in (t1[dp[hi]], t2[dp[hi]]):
                st = np.flatnonzero(np.isnan(V[tt]) & ~(U[tt] <= alpha))
                if len(st):
                    V[tt[st]] = _variation(model, points, T[tt[st]], tri_region[tt[st]])
            # max(alpha, the old pair's values), those still unknown (NaN) at most alpha
            thr = np.full(len(dp), alpha)
            thr[hi] = np.fmax(np.fmax(thr[hi], V[t1[dp[hi]]]), V[t2[dp[hi]]])
            badf = vnew > thr + 1e-12
            okf = ~badf
            V[t1[dp[okf]]] = vn1[okf]
            V[t2[dp[okf]]] = vn2[okf]
            stats["refused_fidelity"] += int(badf.sum())
            keepm = np.ones(len(pick), bool)
            keepm[np.flatnonzero(doubt)[badf]] = False
            pick = pick[keepm]
        if len(pick) == 0:
            stats["flips"].append(0)
            break
        T[t1[pick]] = new1[pick]
        T[t2[pick]] = new2[pick]
        tri_ang[t1[pick]] = _min_angle(points, new1[pick])
        tri_ang[t2[pick]] = _min_angle(points, new2[pick])
        changed = np.zeros(nt, bool)
        changed[t1[pick]] = True
        changed[t2[pick]] = True
        V[t1[cert]] = np.nan
        V[t2[cert]] = np.nan
        # the certified pairs' bound: L x the larger diameter
        ub = L[reg[~doubt]] * diam[~doubt]
        U[t1[cert]] = ub
        U[t2[cert]] = ub
        stats["flips"].append(int(len(pick)))
    stats["variation"] = V
    stats["variation_bound"] = U
    stats["angles"] = tri_ang
    return T, stats


_LATTICE_GAP = (1.0 / 6.0, 7.0 / 36.0)
"""Per element kind (triangles, quads): the largest distance from a point of the 28-point (49-point)
lattice of :func:`meshing.verify.lattice_weights` to the nearest of the smoothing's 10 (16) sample
points, in units of the element's diameter (``max_lattice min_sample 0.5 |w - s|_1``, measured in
tests/test_smooth_guard.py): the lattice's d_max is at most the samples' + 2 x this x L x diameter."""


def lattice_guard(
    model: MeshableModel,
    P0: NDArray[np.float64],
    P: NDArray[np.float64],
    T0: NDArray[np.int64],
    T: NDArray[np.int64],
    tri_region: NDArray[np.int64],
    *,
    alpha: float,
    quads: NDArray[np.int64] | None = None,
    quad_region: NDArray[np.int64] | None = None,
    lipschitz: NDArray[np.float64] | None = None,
    variation: NDArray[np.float64] | None = None,
    variation_bound: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.int64], dict[str, Any]]:
    """The guarantee's own measure after the templates mode's flips and smoothing, which test fidelity on
    10 (16) points an element: every element that a move or a flip changed (``P`` against ``P0``, the
    triangles ``T`` against ``T0``, the same regions per index; quads are never flipped) is measured on
    the 28-point (49-point) lattice (:func:`meshing.verify.lattice_variation`) unless an exact bound
    settles it: ``L x diameter <= alpha`` (``L`` the region's Lipschitz bound), or the 10-point value
    (``variation``, NaN where stale; else ``variation_bound``) + 2 x :data:`_LATTICE_GAP` x ``L`` x
    diameter <= alpha. An element above ``max(alpha, its lattice value before)`` (a flipped triangle:
    the largest before of the old triangles it shares an edge with) gets its moved nodes back, repeated
    until none is; a flipped triangle still above with none of its nodes moved undoes everything
    (``P0``, ``T0``; counted as ``undone``). Returns the points, the triangles and statistics
    (``checked``, ``sampled``, ``reverted_nodes``, ``undone``)."""
    from meshing.verify import lattice_variation

    P0 = np.asarray(P0, dtype=np.float64)
    P = np.array(P, dtype=np.float64, copy=True)
    T0 = np.asarray(T0, dtype=np.int64).reshape(-1, 3)
    T = np.asarray(T, dtype=np.int64).reshape(-1, 3)
    Q = np.zeros((0, 4), np.int64) if quads is None else np.asarray(quads, dtype=np.int64).reshape(-1, 4)
    treg = np.asarray(tri_region, dtype=np.int64)
    qreg = np.zeros(0, np.int64) if quad_region is None else np.asarray(quad_region, dtype=np.int64)
    L = region_lipschitz(model) if lipschitz is None else np.asarray(lipschitz, dtype=np.float64)
    stats: dict[str, Any] = {"checked": 0, "sampled": 0, "reverted_nodes": 0, "undone": False}
    n = len(P0)
    W = np.int64(max(n, 1))

    def tkeys(X: NDArray[np.int64]) -> NDArray[np.int64]:
        # the sorted rows' key (lowest, middle, highest node): np.sort(X, axis=1)'s, without its sort
        a, b, c = X[:, 0], X[:, 1], X[:, 2]
        lo = np.minimum(np.minimum(a, b), c)
        hi = np.maximum(np.maximum(a, b), c)
        return ((lo * W + ((a + b + c) - lo - hi)) * W) + hi

    # the triangles not in T0 (as node sets): only a row that changed can be one (a row as T0's at its
    # index is in T0), looked up among all of T0
    new = np.zeros(len(T), bool)
    if len(T):
        diff = np.flatnonzero((T != T0).any(axis=1)) if T.shape == T0.shape else np.arange(len(T))
        if len(diff):
            new[diff] = ~np.isin(tkeys(T[diff]), tkeys(T0))
    # before of a flipped triangle: the old triangles sharing one of its edges (the sorted edge keys of
    # T0 built on first use: only an element above alpha needs them)
    edges0: list[tuple[NDArray[np.int64], NDArray[np.int64]]] = []

    def old_edges() -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        if not edges0:
            e0 = np.sort(np.vstack([T0[:, [0, 1]], T0[:, [1, 2]], T0[:, [2, 0]]]), axis=1)
            ek0 = e0[:, 0] * W + e0[:, 1]
            eo = np.argsort(ek0, kind="stable")
            edges0.append((ek0[eo], np.tile(np.arange(len(T0)), 3)[eo]))
        return edges0[0]

    before_t: dict[int, float] = {}
    before_q: dict[int, float] = {}
    # the lattice points are evaluated directly (lattice_variation's default), not deduplicated: finding
    # a call's shared points by the topology (PointEvaluator.element_values, on from its timed probe's
    # 3e-7 s a point) spares a third of them but costs as much as it saves on the examples' models
    # (guard CPU best of 25, interleaved, direct against probe: turbine blade (4, 0.5) 33.95 / 35.55 ms,
    # 5466 elements, ~0.2 us a point; plate 1.52 / 1.65; paper_h2 2.13 / 2.40; fibre_cell 8.82 / 9.66;
    # twin_part 1.14 / 1.19), and no timing decides anything

    def diam(X: NDArray[np.float64]) -> NDArray[np.float64]:
        c = X.shape[1]
        d2 = np.zeros(len(X))
        for i in range(c):
            for j in range(i + 1, c):
                d = X[:, i] - X[:, j]
                d2 = np.maximum(d2, d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
        return np.sqrt(d2)

    def old_tris(ti: int) -> NDArray[np.int64]:
        ek0s, et0 = old_edges()
        a, b, c = T[ti]
        out = []
        for u, v in ((a, b), (b, c), (c, a)):
            k = min(u, v) * W + max(u, v)
            lo, hi = np.searchsorted(ek0s, [k, k + 1])
            out.append(et0[lo:hi])
        return np.unique(np.concatenate(out))

    def before(kind: int, ids: NDArray[np.int64]) -> NDArray[np.float64]:
        memo = before_t if kind == 0 else before_q
        if kind == 0:
            need = sorted({int(o) for i in ids for o in (old_tris(int(i)) if new[i] else [i]) if int(o) not in memo})
            if need:
                memo.update(zip(need, lattice_variation(model, P0, T0[need], treg[need]).tolist()))
            return np.array([max([memo[int(o)] for o in old_tris(int(i))], default=np.inf) if new[i] else memo[int(i)]
                             for i in ids])
        need = [int(i) for i in ids if int(i) not in memo]
        if need:
            memo.update(zip(need, lattice_variation(model, P0, Q[need], qreg[need]).tolist()))
        return np.array([memo[int(i)] for i in ids])

    V = None if variation is None else np.asarray(variation, dtype=np.float64)
    U = None if variation_bound is None else np.asarray(variation_bound, dtype=np.float64)
    first = True
    touched = np.ones(n, bool)  # after the first round: the nodes just put back (only their elements changed)
    for _ in range(n + 2):  # each round puts at least one node back, or undoes all: it terminates
        moved = np.any(P != P0, axis=1)
        bad_nodes: list[NDArray[np.int64]] = []
        stuck = False
        for kind, E, reg, chg0 in ((0, T, treg, new), (1, Q, qreg, np.zeros(len(Q), bool))):
            if len(E) == 0:
                continue
            chk = np.flatnonzero((moved[E].any(axis=1) | chg0) & touched[E].any(axis=1))
            if len(chk) == 0:
                continue
            X = P[E[chk]]
            ld = L[reg[chk]] * diam(X)
            ok = ld <= alpha
            if first and V is not None:
                off = 0 if kind == 0 else len(T)
                v10 = V[off + chk] if len(V) >= off + len(E) else np.full(len(chk), np.nan)
                if U is not None and len(U) >= off + len(E):
                    v10 = np.where(np.isnan(v10), U[off + chk], v10)
                ok |= np.nan_to_num(v10, nan=np.inf) + 2.0 * _LATTICE_GAP[kind] * ld <= alpha
            if first:
                stats["checked"] += int(len(chk))
            s = chk[~ok]
            if len(s) == 0:
                continue
            # bound=alpha: an element whose value ranges keep it within alpha skips the pairwise distances
            v = lattice_variation(model, P, E[s], reg[s], bound=alpha)
            stats["sampled"] += int(len(s))
            over = v > alpha
            if not over.any():
                continue
            so = s[over]
            bad = v[over] > np.maximum(alpha, before(kind, so)) + 1e-12
            for e in so[bad]:
                nodes = E[e][moved[E[e]]]
                if len(nodes):
                    bad_nodes.append(nodes)
                else:
                    stuck = True
        first = False
        if stuck:
            stats["undone"] = True
            return P0.copy(), T0.copy(), stats
        if not bad_nodes:
            break
        back = np.unique(np.concatenate(bad_nodes))
        touched = np.zeros(n, bool)
        touched[back] = True
        P[back] = P0[back]
        stats["reverted_nodes"] += int(len(back))
    return P, T, stats
