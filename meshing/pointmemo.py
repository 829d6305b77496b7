"""Exact memos and deduplication keyed by rows of numbers (element vertices, sample points).

The zone refinement and the smoothing sample the composition at lattice points of elements. Neighbouring
elements share the points on their common sides and vertices (:func:`point_values` evaluates each
distinct point of a call once), and a refinement pass re-creates most elements of the previous one
unchanged (a :class:`RowMemo` remembers a value by the exact bits of its key row: an element's vertex
coordinates and region). A value is reused only for a bit-identical key, so the results are the same as
without them (the model's compositions are a function of each point and its region alone).

Measured on the turbine blade (4, 0.5): within one call the zone's 480k lattice points are 356k distinct,
the smoothing's 266k are 191k; across calls a dict of points would save 70k and 43k evaluations more, but
its lookups and inserts (about 0.3 us per point here) cost as much as those evaluations, so points are
deduplicated per call only, and only for models slow enough for it to pay (:class:`PointEvaluator`).
Who uses it (session 11): the zone refinement and the delaunay mode's smoothing check
(:mod:`meshing.delaunay`). The templates smoothing, its flips and its lattice guard
(:mod:`meshing.smooth`) evaluate their points directly (``smooth._variation``, which flip_edges uses
for the few old triangles it re-samples, and ``element_variations`` still go through a PointEvaluator): at
the examples' ~0.2 us a point, finding the shared ones cost as much as it spared (the measurements are in ``smooth._sample_variations`` and
``smooth.lattice_guard``).

The lattice points of a call of :func:`meshing.verify.lattice_variation` are deduplicated by the mesh's
topology instead (:func:`lattice_unique`, through :meth:`PointEvaluator.element_values`: corners and
shared sides found from the element vertex numbers, every merged point checked bit for bit), 2.7x cheaper
than hashing (121k turbine lattice points: 4.3 ms against 11.9 ms).

Keys are hashed with numpy (a 64-bit multiply-xor fold of the rows' bits and a final mix), looked up in
a dict of those hashes, and every hit is verified against the stored key row (a hash collision is a
miss, never a wrong value).
"""

from __future__ import annotations

import itertools
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from meshing.protocol import MeshableModel
from meshing.variation import variation_values

__all__ = ["RowMemo", "row_hashes", "unique_rows", "lattice_unique", "point_values", "PointEvaluator", "DEDUP_MIN_COST"]

_M1 = np.uint64(0x9E3779B97F4A7C15)
_M2 = np.uint64(0xBF58476D1CE4E5B9)
_M3 = np.uint64(0x94D049BB133111EB)


def _bits(rows: NDArray) -> NDArray[np.uint64]:
    """``(n, w)`` -> ``(n, w)`` uint64 view of the rows' bits (float64 / int64 rows)."""
    a = np.ascontiguousarray(rows)
    if a.dtype not in (np.float64, np.int64):
        a = a.astype(np.int64)
    return np.ascontiguousarray(a).view(np.uint64).reshape(a.shape)


def row_hashes(rows: NDArray) -> NDArray[np.uint64]:
    """``(n,)`` 64-bit hashes of the ``(n, w)`` rows (float64 or int64) by their bits."""
    b = _bits(rows)
    h = np.full(len(b), np.uint64(0x243F6A8885A308D3), dtype=np.uint64)
    with np.errstate(over="ignore"):
        for j in range(b.shape[1]):
            h = (h ^ b[:, j]) * _M1
            h ^= h >> np.uint64(31)
        h = (h ^ (h >> np.uint64(30))) * _M2
        h = (h ^ (h >> np.uint64(27))) * _M3
        h ^= h >> np.uint64(31)
    return h


def unique_rows(rows: NDArray) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Exact deduplication of the ``(n, w)`` rows by their bits: ``(first, inverse)`` with
    ``rows[first[inverse]]`` bit-equal to ``rows`` (``first`` the index of the first occurrence of each
    distinct row, increasing). O(n) passes around one sort of the 64-bit hashes."""
    n = len(rows)
    if n == 0:
        z = np.zeros(0, np.int64)
        return z, z
    b = _bits(rows)
    _, inv = np.unique(row_hashes(rows), return_inverse=True)
    inv = inv.ravel()
    return _first_occurrences(inv, int(inv.max()) + 1, b)  # hash collisions (practically never) split


def _first_occurrences(inv: NDArray[np.int64], n_keys: int, bits: NDArray[np.uint64],
                       ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``(first, inverse)`` of rows grouped by the candidate keys ``inv`` ``(N,)`` in ``[0, n_keys)``:
    the first row of each key represents it, and a row whose ``bits`` ``(N, w)`` differ from its
    representative's becomes an entry of its own (the grouping is then only a candidate: a hash
    collision, a lattice point not shared after all)."""
    N = len(inv)
    rep = np.empty(n_keys, np.int64)
    rep[inv[::-1]] = np.arange(N - 1, -1, -1)  # the first occurrence wins (the last write)
    rep_of = rep[inv]
    neq = bits[rep_of, 0] != bits[:, 0]
    for j in range(1, bits.shape[1]):
        neq |= bits[rep_of, j] != bits[:, j]
    bad = np.flatnonzero(neq)
    if len(bad):
        rep_of = rep_of.copy()
        rep_of[bad] = bad
    is_first = np.zeros(N, bool)
    is_first[rep_of] = True
    rank = np.cumsum(is_first) - 1
    return np.flatnonzero(is_first), rank[rep_of]


_LATTICE_ROWS: dict[tuple[bytes, tuple[int, ...]], tuple[NDArray[np.int64], ...]] = {}


def _lattice_rows(W: NDArray[np.float64]) -> tuple[Any, ...]:
    """What :func:`lattice_unique` needs of the weights ``W`` ``(p, c)`` alone (computed once per
    lattice): the vertex rows and their corner, the side rows, the distinct corner pairs of the sides
    and each side row's pair, the position of each side row's weight on its first and second corner
    among the distinct side weights, how many those are, and the other (interior) rows."""
    key = (W.tobytes(), W.shape)
    got = _LATTICE_ROWS.get(key)
    if got is not None:
        return got
    p = len(W)
    nz = W != 0.0
    cnt = nz.sum(axis=1)
    vrows = np.flatnonzero(cnt == 1)
    vcol = nz[vrows].argmax(axis=1)
    erows = np.flatnonzero(cnt == 2)
    if len(erows):
        ab = np.array([np.flatnonzero(nz[l]) for l in erows], dtype=np.int64)  # (e, 2) corners, a < b
        pairs, pair_of = np.unique(ab, axis=0, return_inverse=True)
        pair_of = pair_of.ravel()
        uw = np.unique(W[erows][nz[erows]])
        pa = np.searchsorted(uw, W[erows, ab[:, 0]])
        pb = np.searchsorted(uw, W[erows, ab[:, 1]])
        nw = len(uw)
    else:
        pairs = np.zeros((0, 2), np.int64)
        pair_of = pa = pb = np.zeros(0, np.int64)
        nw = 0
    orows = np.setdiff1d(np.arange(p), np.concatenate([vrows, erows]))
    got = (vrows, vcol, erows, pairs, pair_of, pa, pb, nw, orows)
    if len(_LATTICE_ROWS) < 64:
        _LATTICE_ROWS[key] = got
    return got


def lattice_unique(
    W: NDArray[np.float64], E: NDArray[np.int64], reg: NDArray[np.int64], pts: NDArray[np.float64],
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Exact deduplication of the lattice points of elements by the mesh's topology: ``(first, inverse)``
    as :func:`unique_rows` gives them for the rows ``(x, y, region)`` of ``pts`` ``(m * p, 2)`` (the
    points ``weights W (p, c)`` x corners of the elements ``E`` ``(m, c)``, element by element; regions
    ``reg`` ``(m,)``), without hashing: a lattice point with one nonzero weight is its corner's vertex, one
    with two lies on the side between those corners (the same side of two elements of one region: the
    same point, at the same weight on the side's lower vertex number), the others are the element's own.
    Points that this makes one are checked bit for bit (every point against its representative); a
    mismatch (e.g. a -0.0) becomes its own entry, so the result is exact whatever the rounding.
    ``first`` is the first occurrence of every distinct point; two distinct entries may still hold equal
    bits (far apart in the mesh: never for a conforming one), which only costs an evaluation."""
    W = np.asarray(W, dtype=np.float64)
    E = np.asarray(E, dtype=np.int64)
    reg = np.asarray(reg, dtype=np.int64).reshape(-1)
    m, c = E.shape
    p = len(W)
    if m == 0:
        z = np.zeros(0, np.int64)
        return z, z
    rmin = int(reg.min())
    R = int(reg.max()) - rmin + 1
    rg = (reg - rmin)[:, None]
    NV = int(E.max()) + 1
    vrows, vcol, erows, pairs, pair_of, pa, pb, nw, orows = _lattice_rows(W)
    idx = np.empty((p, m), np.int64)  # the entry of every (lattice point, element), transposed
    n = 0
    if len(vrows):
        vk = E[:, vcol].T * R + rg[:, 0]
        if NV * R <= 4 * vk.size + 65536:
            # the vertex keys are dense: marks and a running count instead of a sort (the entries' numbers
            # only group the points: first and inverse come from the positions)
            mark = np.zeros(NV * R, bool)
            mark[vk] = True
            lab = np.cumsum(mark) - 1
            idx[vrows] = lab[vk]
            n += int(lab[-1]) + 1
        else:
            u, vi = np.unique(vk.ravel(), return_inverse=True)
            idx[vrows] = vi.reshape(len(vrows), m)
            n += len(u)
    if len(erows) and NV * NV * R < 2**62:
        ET = np.ascontiguousarray(E.T)
        ea, eb = ET[pairs[:, 0]], ET[pairs[:, 1]]
        ek = (np.minimum(ea, eb) * NV + np.maximum(ea, eb)) * R + rg[:, 0]
        ue, ei = np.unique(ek.ravel(), return_inverse=True)
        ei = ei.reshape(len(pairs), m)
        a_lower = ea < eb  # (pairs, m)
        # every side row: its side's entry, at the weight on the side's lower vertex number
        idx[erows] = n + ei[pair_of] * nw + np.where(a_lower[pair_of], pa[:, None], pb[:, None])
        n += len(ue) * nw
    else:
        orows = np.setdiff1d(np.arange(p), vrows)
    if len(orows):
        idx[orows] = n + np.arange(m * len(orows), dtype=np.int64).reshape(m, len(orows)).T
        n += m * len(orows)
    # points not bit-identical after all become their own entries
    b = np.ascontiguousarray(pts, dtype=np.float64).reshape(-1, 2).view(np.uint64)
    return _first_occurrences(idx.T.ravel(), n, b)


class RowMemo:
    """Values ``(q,)`` remembered by exact key rows ``(w,)`` (float64 or int64 bits)."""

    def __init__(self, width: int, n_values: int | None = None) -> None:
        self.width = int(width)
        self.n_values = n_values
        self._index: dict[int, int] = {}
        self._keys = np.zeros((0, self.width), np.uint64)
        self._vals: NDArray[np.float64] | None = None
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def lookup(self, rows: NDArray) -> NDArray[np.int64]:
        """``(n,)`` the memo slot of each key row, ``-1`` where it is not known."""
        if len(rows) == 0 or self._n == 0:
            return np.full(len(rows), -1, np.int64)
        h = row_hashes(rows).tolist()
        slot = np.fromiter(map(self._index.get, h, itertools.repeat(-1)), dtype=np.int64, count=len(h))
        hit = np.flatnonzero(slot >= 0)
        if len(hit):
            same = np.all(self._keys[slot[hit]] == _bits(rows[hit]), axis=1)
            slot[hit[~same]] = -1
        return slot

    def values(self, slot: NDArray[np.int64]) -> NDArray[np.float64]:
        """``(n, q)`` the stored values of known slots."""
        if self._vals is None:
            return np.zeros((len(slot), self.n_values or 1))
        return self._vals[slot]

    def add(self, rows: NDArray, values: NDArray[np.float64]) -> None:
        """Remember ``values`` ``(n, q)`` for the distinct key rows ``(n, w)`` that :meth:`lookup` did not
        know."""
        if len(rows) == 0:
            return
        values = np.asarray(values, dtype=np.float64).reshape(len(rows), -1)
        b = _bits(rows)
        n_new = len(rows)
        # a key whose hash another key holds (practically never) takes the slot over: a later lookup of
        # the other key then fails the verification and is a miss
        self._index.update(zip(row_hashes(rows).tolist(), range(self._n, self._n + n_new)))
        need = self._n + n_new
        if self._vals is None:
            self._vals = np.zeros((max(need, 1024), values.shape[1]))
            self._keys = np.zeros((max(need, 1024), self.width), np.uint64)
        elif need > len(self._vals):
            cap = max(need, 2 * len(self._vals))
            self._vals = np.concatenate([self._vals, np.zeros((cap - len(self._vals), values.shape[1]))])
            self._keys = np.concatenate([self._keys, np.zeros((cap - len(self._keys), self.width), np.uint64)])
        self._vals[self._n:need] = values
        self._keys[self._n:need] = b
        self._n = need


def point_values(model: MeshableModel, points: NDArray[np.float64], regions: NDArray[np.int64]) -> NDArray[np.float64]:
    """``(n, q)`` what d_max is measured on (:func:`meshing.variation.variation_values` of the model's
    compositions) at ``points`` ``(n, 2)`` with ``regions`` ``(n,)``, each distinct ``(x, y, region)``
    of the call evaluated once (lattice points on sides shared by neighbouring elements)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    reg = np.asarray(regions, dtype=np.int64).reshape(-1)
    first, inv = unique_rows(np.column_stack([pts, reg.astype(np.float64)]))
    if len(first) == len(pts):
        return np.asarray(variation_values(model, model.compositions(pts, reg)), dtype=np.float64)
    v = np.asarray(variation_values(model, model.compositions(pts[first], reg[first])), dtype=np.float64)
    return v.reshape(len(first), -1)[inv]


DEDUP_MIN_COST = 3e-7
"""Seconds per point of a model's compositions above which :class:`PointEvaluator` deduplicates: the
hashing and sorting cost about 0.1-0.15 us per point here and a call's points are 20-30 % duplicates, so
it pays for the turbine blade's B-spline distances (0.7-1 us per point: smoothing 1.02 -> 0.92 s CPU)
and not for paper_h2's graded functions (0.05 us per point: 0.056 -> 0.063 s)."""


class PointEvaluator:
    """:func:`point_values` for a model whose cost per point is measured on the first ``probe`` points of
    the first call that has that many (evaluated directly): from then on calls deduplicate when that cost
    is at least :data:`DEDUP_MIN_COST`. Both ways give the same bits (the deduplication is exact), so the
    measured time changes only the speed."""

    def __init__(self, model: MeshableModel, probe: int = 2000, min_cost: float | None = None) -> None:
        self.model = model
        self.probe = int(probe)
        # the cost per point from which calls deduplicate (default DEDUP_MIN_COST; a caller whose
        # points have fewer duplicates needs a dearer model for the hashing to pay)
        self.min_cost = DEDUP_MIN_COST if min_cost is None else float(min_cost)
        self.cost: float | None = None

    def _direct(self, pts: NDArray[np.float64], reg: NDArray[np.int64]) -> NDArray[np.float64]:
        return np.asarray(variation_values(self.model, self.model.compositions(pts, reg)), dtype=np.float64)

    def __call__(self, points: NDArray[np.float64], regions: NDArray[np.int64]) -> NDArray[np.float64]:
        """``(n, q)`` values at ``points`` ``(n, 2)`` with ``regions`` ``(n,)``."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        reg = np.asarray(regions, dtype=np.int64).reshape(-1)
        if self.cost is None:
            if len(pts) < self.probe:
                return self._direct(pts, reg)
            k = self.probe
            t = time.perf_counter()
            head = self._direct(pts[:k], reg[:k])
            self.cost = (time.perf_counter() - t) / k
            if len(pts) == k:
                return head
            return np.concatenate([head, self(pts[k:], reg[k:]).reshape(len(pts) - k, -1)])
        if self.cost >= self.min_cost:
            return point_values(self.model, pts, reg)
        return self._direct(pts, reg)

    def element_values(self, pts: NDArray[np.float64], E: NDArray[np.int64], reg: NDArray[np.int64],
                       W: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(m, p, q)`` the values at the lattice points ``pts`` ``(m, p, 2)`` of the elements ``E``
        ``(m, c)`` (``W`` ``(p, c)`` their weights, regions ``reg`` ``(m,)``): ``self(pts, regions)``
        bit for bit; when this model deduplicates, the points shared by neighbouring elements are found
        by the topology (:func:`lattice_unique`) instead of by hashing."""
        m, p = pts.shape[0], pts.shape[1]
        flat = pts.reshape(-1, 2)
        rg = np.repeat(np.asarray(reg, dtype=np.int64).reshape(-1), p)
        if self.cost is None and m * p >= self.probe and p > 0:
            # the probe on the points of the first elements (at least ``probe`` points, evaluated directly),
            # the other elements by the chosen way (by the topology rather than by hashing, as __call__
            # would: the first call of a refinement run is its largest, turbine blade 2859 elements)
            k = -(-self.probe // p)
            t = time.perf_counter()
            head = self._direct(flat[: k * p], rg[: k * p])
            self.cost = (time.perf_counter() - t) / (k * p)
            if k >= m:
                return head.reshape(m, p, -1)
            rest = self.element_values(pts[k:], E[k:], np.asarray(reg).reshape(-1)[k:], W)
            return np.concatenate([head.reshape(k, p, -1), rest])
        if self.cost is None or self.cost < self.min_cost:
            return np.asarray(self(flat, rg)).reshape(m, p, -1)
        first, inv = lattice_unique(W, E, reg, flat)
        if len(first) == len(flat):
            return self._direct(flat, rg).reshape(m, p, -1)
        return self._direct(flat[first], rg[first]).reshape(len(first), -1)[inv].reshape(m, p, -1)
