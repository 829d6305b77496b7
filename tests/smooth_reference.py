"""The templates smoothing as it was before its two steps were tested together (main 6f45e45): each set
tries the full step, then the half step for the nodes the full step did not move, each with its own
projections and samples. The reference of tests/test_smooth_steps.py (the merged steps of
:func:`meshing.smooth.smooth` must give the same bits). ``pre_project`` False: the half step's candidates
projected in a call of their own (the older form, the same bits)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hetcad.errors import MeshingError
from meshing.pointmemo import PointEvaluator
from meshing.protocol import MeshableModel
from meshing.smooth import (_ANGLE_KEEP, _BARY, _BIL, _MOVE_GROWTH, _PAIRS, _at_candidates, _bounds, _comp_variation,
                            _in_sorted, _mean_ratio_xy, _min_angle_xy, _seg_min, _unique_edges, greedy_sets)
from meshing.verify import weighted_points

SMOOTH_DEDUP_MIN_COST = 1e-6
"""The smoothing's deduplication threshold (seconds a point, as the evaluator's probe measures it) and,
below, its per-element memo of sampled values: meshing.smooth's own until session 10 (it evaluates its
points directly since session 11); kept here with the reference that uses them."""

_NZ = [(_BARY != 0).T.astype(np.uint8), (_BIL != 0).T.astype(np.uint8)]  # (c, p) corner c weighs on point p


class _SampleCache:
    """The sampled values of each element at its last evaluation, with the corners they were sampled
    with: a sample point whose weighted corners (weight != 0) are all bit-identical to the cached ones is
    the same point, its value is reused (the compositions are a function of the point and its region
    alone). In the smoothing one corner of an element moves at a time, so the points away from it (3 of
    10 per triangle, 7 of 16 per quad) are not evaluated again, nor on the half step after the full one."""

    def __init__(self, ev: PointEvaluator, sizes: tuple[int, int]) -> None:
        self.ev = ev
        self.sizes = sizes
        self.X: list[NDArray[np.float64] | None] = [None, None]
        self.C: list[NDArray[np.float64] | None] = [None, None]
        # the bookkeeping costs about as much as evaluating a cheap model's points: the values are
        # reused only when the evaluation measured on the first PROBE points costs at least MIN_COST a
        # point (the turbine blade's B-spline distances, ~1 us; not the examples' closed-form fields,
        # 0.05-0.25 us). Both ways give the same bits.
        self.on: bool | None = None
        self._t = 0.0
        self._n = 0

    PROBE = 2000
    MIN_COST = 4e-7

    def _eval(self, pts: NDArray[np.float64], reg: NDArray[np.int64]) -> NDArray[np.float64]:
        if self.on is not None:
            return self.ev(pts, reg)
        t = time.perf_counter()
        out = self.ev(pts, reg)
        self._t += time.perf_counter() - t
        self._n += len(pts)
        if self._n >= self.PROBE:
            self.on = self._t >= self.MIN_COST * self._n
            if not self.on:
                self.X = [None, None]
                self.C = [None, None]
        return out

    def variation(self, kind: int, ids: NDArray[np.int64], X: NDArray[np.float64],
                  reg: NDArray[np.int64]) -> NDArray[np.float64]:
        """d_max (as :func:`_variation`) of the elements ``ids`` of ``kind`` (0 triangles, 1 quads) with
        corners ``X`` ``(m, c, 2)`` and regions ``reg``; remembers their values."""
        return self.variations([(kind, ids, X, reg)])[0]

    def variations(self, reqs: list[tuple[int, NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]]
                   ) -> list[NDArray[np.float64]]:
        """:meth:`variation` of several requests ``(kind, ids, X, reg)`` with one evaluation of the
        points (a costly model's calls have a fixed cost too); the cache is looked up before and
        updated in order after (an element twice: its last corners are remembered)."""
        out: list[NDArray[np.float64]] = []
        todo = []  # per request: (sample points, which to evaluate or None for all)
        pts_l, reg_l = [], []
        for kind, ids, X, reg in reqs:
            W = _BARY if kind == 0 else _BIL
            p = W.shape[0]
            pts = weighted_points(W, X)
            Xc, Cc = self.X[kind], self.C[kind]
            if self.on is False or Xc is None or Cc is None or len(ids) == 0:
                need = None
                pts_l.append(pts.reshape(-1, 2))
                reg_l.append(np.repeat(reg, p))
            else:
                Xb = np.ascontiguousarray(X)
                # (m, c) corners whose bits changed (all of them where never sampled: NaN)
                stale = ~(Xc[ids].view(np.int64) == Xb.view(np.int64)).all(axis=2)
                need = np.nonzero((stale.astype(np.uint8) @ _NZ[kind]) > 0)  # points with a changed corner
                pts_l.append(pts[need])
                reg_l.append(reg[need[0]])
                base = Cc[ids]
            todo.append((need, base if need is not None else None))
        allp = np.concatenate(pts_l) if pts_l else np.zeros((0, 2))
        # every point cached (no corner changed): nothing to evaluate, and no (0, -1) reshape
        vals = self._eval(allp, np.concatenate(reg_l)).reshape(len(allp), -1) if len(allp) else np.zeros((0, 1))
        lo = 0
        for (kind, ids, X, reg), (need, base), pl in zip(reqs, todo, pts_l):
            p = (_BARY if kind == 0 else _BIL).shape[0]
            v = vals[lo:lo + len(pl)]
            lo += len(pl)
            if len(ids) == 0:
                out.append(np.zeros(0))
                continue
            if need is None:
                comp = v.reshape(len(ids), p, -1)
            else:
                comp = base
                comp[need] = v
            if self.on is not False:
                if self.X[kind] is None:
                    self.X[kind] = np.full((self.sizes[kind], X.shape[1], 2), np.nan)
                    self.C[kind] = np.zeros((self.sizes[kind], p, comp.shape[2]))
                self.X[kind][ids] = X  # type: ignore[index]
                self.C[kind][ids] = comp  # type: ignore[index]
            out.append(_comp_variation(comp))
        return out



def smooth_reference(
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
    pre_project: bool = True,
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
        lips = [model.lipschitz(r) for r in range(model.n_regions)]
        L = np.array([np.inf if l is None else float(l) for l in lips])
    else:
        L = np.asarray(lipschitz, dtype=np.float64).reshape(model.n_regions)
    stats: dict[str, Any] = {"accepted": [], "refused_fidelity": 0, "refused_chord": 0,
                             "n_movable": int(movable.sum()), "n_sliding": int(sliding.sum()), "n_colours": n_col,
                             "n_fixed_off_curve": int(off.sum())}
    starts = np.searchsorted(inc_node, np.arange(n + 1))
    all_E = [T, Q]
    # a smoothing call's sample points are ~25 % duplicates (the moving node's fan shares its vertex and
    # spokes; 31 % before the bounds spared the certified elements), so hashing them (0.1-0.15 us a
    # point) pays only from ~0.6 us a point (the turbine blade's 0.35-0.4 us: 4 % faster without)
    ev = PointEvaluator(model, min_cost=SMOOTH_DEDUP_MIN_COST)
    cache = _SampleCache(ev, (len(T), len(Q)))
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
    XC = P[CT.T]
    qc = _mean_ratio_xy(XC[0], XC[1], XC[2])
    if tri_angles is None:
        ac = _min_angle_xy(XC[0], XC[1], XC[2])
    else:  # the triangles' given, the quads' corner triangles' computed
        ac = np.concatenate([np.asarray(tri_angles, dtype=np.float64).reshape(len(T)),
                             _min_angle_xy(XC[0, len(T):], XC[1, len(T):], XC[2, len(T):])])
    adj_rows: dict[int, Any] = {}
    inc_rows: dict[int, tuple[Any, ...]] = {}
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
                    acc[:m_] += P[NB[k, :m_]]
                lap[it_] = acc[inv] / deg[Si, None]
            if sl.any():
                Ss = S[sl]
                mid = 0.5 * (P[prev_n[Ss]] + P[next_n[Ss]])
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
            X0 = P[CTc.T]  # (3, t, 2) corners of the check triangles
            rq, ra = qc[cts], ac[cts]  # their mean ratios and smallest angles now
            q_old = _seg_min(rq, seg)
            a_old = _seg_min(ra, seg)
            a_floor = np.minimum(a_old, _ANGLE_KEEP)
            best_q = q_old.copy()
            best_pos = P[S].copy()
            pend_e: list[NDArray[np.int64]] = []
            pend_v: list[NDArray[np.float64]] = []
            pend_u: list[NDArray[np.float64]] = []
            tried = np.ones(len(S), bool)
            # the half step's projected candidates of the sliding nodes the full step's mean ratio or angle
            # already refused, projected with the full step's chords (one call less per set)
            pre = np.zeros(len(S), bool)
            pre_q = np.zeros((len(S), 2))
            for step in (1.0, 0.5):
                if step < 1.0:
                    tried = best_q == q_old  # the half step only for nodes the full step did not move
                    if not tried.any():
                        break
                cand = P[S] + step * (lap - P[S])
                # project only the sliding nodes still trying (the others' candidates are never used:
                # ``better`` needs ``tried``, and no other node of S shares an element with them)
                pj = sl & tried
                if step < 1.0 and pre.any():
                    cand[pre] = pre_q[pre]  # (pre: refused at the full step, so still trying)
                    pj &= ~pre
                if pj.any():
                    cand[pj] = model.project(cand[pj], curve_of[S[pj]])
                # the check triangles with their node of S at the candidate (at the half step only those
                # of the nodes still trying: the others' q_new, a_new are never used)
                if step < 1.0:
                    rws = np.flatnonzero(tried[owner])
                    Xn = _at_candidates(X0, mc, owner, cand, rws)
                    qv = np.full(len(owner), np.inf)
                    qv[rws] = _mean_ratio_xy(Xn[0], Xn[1], Xn[2])
                else:
                    Xn = _at_candidates(X0, mc, owner, cand, None)
                    qv = _mean_ratio_xy(Xn[0], Xn[1], Xn[2])
                q_new = _seg_min(qv, seg)
                better = (q_new > best_q + 1e-12) & tried
                # the smallest incident angle may not drop (below 30 degrees) for a better mean ratio
                # (the angles only of the nodes that gained: the others' are never used)
                av = np.full(len(owner), np.inf)
                rwa = np.flatnonzero(better[owner])
                if len(rwa):
                    Xa = _at_candidates(X0, mc, owner, cand, rwa)
                    av[rwa] = _min_angle_xy(Xa[0], Xa[1], Xa[2])
                a_new = _seg_min(av, seg)
                better &= a_new >= a_floor - 1e-12
                if sl.any() and better[sl].any():
                    # the new chords must stay within the chord tolerance of the true curve
                    Ss = S[sl]
                    chk = np.flatnonzero(better[sl])
                    s_ids = Ss[chk]
                    m1 = 0.5 * (cand[sl][chk] + P[prev_n[s_ids]])
                    m2 = 0.5 * (cand[sl][chk] + P[next_n[s_ids]])
                    cid = curve_of[s_ids]
                    # both chords' midpoints in one call (the projection is point by point), at the full
                    # step with the half step's candidates of the sliding nodes refused already
                    mm = np.vstack([m1, m2])
                    ids = np.concatenate([cid, cid])
                    if step == 1.0 and pre_project:
                        pre = sl & ~better
                        hq = P[S[pre]] + 0.5 * (lap[pre] - P[S[pre]])  # the half step's cand, as below
                        pr = model.project(np.vstack([mm, hq]), np.concatenate([ids, curve_of[S[pre]]]))
                        pre_q[pre] = pr[len(mm):]
                        pr = pr[:len(mm)]
                    else:
                        pr = model.project(mm, ids)
                    dd = np.hypot(*(pr - mm).T)
                    d1, d2 = dd[:len(m1)], dd[len(m1):]
                    bad = (d1 > chord_tolerance) | (d2 > chord_tolerance)
                    idx_sl = np.flatnonzero(sl)[chk[bad]]
                    better[idx_sl] = False
                    stats["refused_chord"] += int(bad.sum())
                if better.any():
                    # fidelity of incident elements (only those not certified by Lipschitz)
                    bi = np.flatnonzero(better)
                    bmask = np.zeros(len(S), bool)
                    bmask[bi] = True
                    bsel = bmask[el_own]
                    els = uel[bsel]  # the elements of the accepted nodes (sorted, once each)
                    els_own = el_own[bsel]  # and their node (index in S)
                    tri_e, quad_e = elem_nodes(els)
                    own_k = (els_own[els < len(T)], els_own[els >= len(T)])
                    refused = np.zeros(len(S), bool)
                    # how far each node of S moves (only the accepted ones' are used)
                    dS = np.hypot(*(cand - P[S]).T)
                    reqs: list[tuple[int, NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]] = []
                    pend: list[tuple[int, NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]] = []
                    upd_e: list[NDArray[np.int64]] = []
                    upd_v: list[NDArray[np.float64]] = []
                    upd_u: list[NDArray[np.float64]] = []
                    Pn2 = P.copy()
                    Pn2[S[bi]] = cand[bi]
                    for kind, ids in ((0, tri_e), (1, quad_e)):
                        if len(ids) == 0:
                            continue
                        EN = all_E[kind][ids]
                        gid = ids + (len(T) if kind else 0)
                        reg = elem_reg[gid]
                        Lr = L[reg]
                        eo = own_k[kind]
                        if (Lr == np.inf).all():  # no bound known: nothing is certified (inf x diam > alpha)
                            doubt = np.ones(len(ids), bool)
                            ub = np.full(len(ids), np.inf)
                        else:
                            X = Pn2[EN]
                            # the longest of the corner pairs i < j (hypot(-x, -y) = hypot(x, y), the
                            # diagonal's zeros never the largest: the same bits as over every pair)
                            iu, ju = _PAIRS[EN.shape[1]]
                            D = X[:, iu] - X[:, ju]
                            diam = np.max(np.hypot(D[:, :, 0], D[:, :, 1]), axis=1)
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
                        reqs.append((kind, ids[doubt], Pn2[EN[doubt]], reg[doubt]))
                        pend.append((kind, eo[doubt], gid[doubt], EN[doubt], reg[doubt]))
                    if reqs:
                        vals = cache.variations(reqs)
                        # the value before the move decides only where the new one exceeds alpha (the
                        # move is refused if it exceeds max(alpha, old) too): known (V), at most alpha
                        # (U <= alpha: the threshold is alpha), else sampled now
                        reqs_o: list[tuple[int, NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]] = []
                        olds = []
                        for (kind, eo, gidx, ENd, rd), v_new in zip(pend, vals):
                            v_old = V[gidx]
                            need = np.flatnonzero((v_new > alpha + 1e-12) & np.isnan(v_old) & ~(U[gidx] <= alpha))
                            olds.append((v_old, need))
                            if len(need):
                                reqs_o.append((kind, gidx[need] - (len(T) if kind else 0), P[ENd[need]], rd[need]))
                        vals_o = cache.variations(reqs_o) if reqs_o else []
                        j = 0
                        for (kind, eo, gidx, ENd, rd), v_new, (v_old, need) in zip(pend, vals, olds):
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
                    if refused.any():
                        stats["refused_fidelity"] += int((better & refused).sum())
                        better &= ~refused
                    # refresh the cache of the elements whose nodes all stay accepted
                    if upd_e:
                        ge, gv, gu = np.concatenate(upd_e), np.concatenate(upd_v), np.concatenate(upd_u)
                        mv = np.zeros(n + 1, bool)
                        mv[S[better]] = True
                        # an element is updated if one of its nodes moves (exactly one can: independent set)
                        hit = mv[EN_all[ge]].any(axis=1)
                        pend_e.append(ge[hit])
                        pend_v.append(gv[hit])
                        pend_u.append(gu[hit])
                best_q = np.where(better, q_new, best_q)
                best_pos[better] = cand[better]
                rb = better[owner]  # the check triangles of the accepted nodes: their new qualities
                rq[rb] = qv[rb]
                ra[rb] = av[rb]
            moved = np.any(best_pos != P[S], axis=1)
            qc[cts] = rq
            ac[cts] = ra
            if pend_e:
                # keep the cache entries of the step finally taken (the last accepted one wins)
                ge, gv = np.concatenate(pend_e), np.concatenate(pend_v)
                V[ge] = gv
                U[ge] = np.concatenate(pend_u)
            P[S] = best_pos
            acc_it += int(moved.sum())
        stats["accepted"].append(acc_it)
        if acc_it <= 0.01 * max(int(movable.sum()), 1):
            break
    stats["time"] = time.perf_counter() - t0
    stats["variation"] = V
    if variation_bound is not None:
        stats["variation_bound"] = U
    if tri_angles is not None:
        stats["tri_angles"] = ac[:len(T)]
    return P, stats
