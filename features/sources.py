"""Material sources: reference geometry carrying a composition, and fast distances to it.

A :class:`Source` is a point or a curve (an edge or a wire of build123d, cadquery or raw OCCT) in the
plane z = 0, a composition and optionally its own gradation law. Curves are discretised ONCE, at
construction, into polylines with OCCT ``GCPnts_UniformDeflection`` (deflection ``tol`` = 1e-7 x the
source's bounding size, or ``tolerance=``); straight edges keep their two end points. The polylines are the
source from then on: distances are exact distances to them, ``to_dict`` stores them and ``from_dict``
rebuilds a source that gives the same distances bit for bit, without OCCT.

Distances to a polyline with many segments (:func:`polyline_distances`) use a k-d tree on SITES: the
vertices plus, if the longest segment is longer than 3 x the step ``s`` (the 25 % quantile of the
segment lengths, at least total length / (8 x segments)), on every segment longer than ``s``, ``n - 1``
evenly spaced interior points cutting it into ``n`` pieces of length ``<= s``; each site points to the
segments it lies on (nearly uniform polylines, e.g. of arcs, keep their vertices only: more sites would
slow the queries of points far from the curve and shrink ``h`` little). For each point the ``K``
nearest sites are found and the exact distances to their segments are taken; call their minimum ``d_c``.
The sites only choose the candidates: distances are always point-to-segment distances of the ORIGINAL
segments, with the same arithmetic as the brute force, so the result does not depend on the sites.
Correctness: the true nearest segment ``s*`` lies at distance ``d* <= d_c``; the foot of the
perpendicular lies on a piece of ``s*`` (length ``<= h``, ``h`` the longest piece plus a rounding
margin for the computed interior sites), so it is within ``h / 2`` of a site of ``s*`` and by Pythagoras
that site is at distance ``<= sqrt(d*^2 + h^2/4) <= sqrt(d_c^2 + h^2/4)``. If the K-th nearest site is
farther than that, the site is among the K found, ``s*`` was examined, and ``d_c`` is exact. Rows where
the test fails (points near a centre of curvature, where many sites are nearly equidistant) are retried
with more sites, then recomputed by brute force over all segments. Splitting the long segments keeps
``h`` local: with the longest SEGMENT as ``h`` (before), B-spline polylines whose segment lengths vary
thirty-fold failed the test for most points near the curve.

The k-d tree query is most of that cost (about 0.5 us per point for K = 3 on 2.7k sites), and the
points asked for are dense (quadrant samples, element lattices, nodes: tens of points per 0.1 mm on the
turbine blade). So the index keeps a uniform grid of cells (:class:`_CellGrid`, side 2 ``h``), each
cell with the few segments that can be nearest to any of its points, certified once per cell by the
same site argument at the cell's centre; a point in a built cell costs a table look-up and the exact
distances to those segments (the same arithmetic again, so the same bits). Points outside the grid,
in cells that fail the certificate or have many candidates go to the tree as above.
"""

from __future__ import annotations

import itertools
import math
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hetcad.errors import ModelError

from features.laws import Law, law_from_dict
from features.materials import check_compositions

__all__ = ["Source", "polyline_distances", "discretise_edge"]

REL_DEFLECTION = 1e-7
"""Deflection of a curved source's polyline, relative to the source's bounding size."""

_KS = (3, 16, 64)  # nearest sites examined per point, escalating for points that fail the test
_STEP_QUANTILE = 0.25  # sites cut segments into pieces no longer than this quantile of the lengths
_MAX_SITES_PER_SEGMENT = 8  # ... unless that makes more than 8 x (segments) pieces in all
_SPLIT_RATIO = 3.0  # ... and only if the longest segment is longer than this x the step
_BRUTE_MAX_SEGMENTS = 32  # below this, brute force is faster than the tree
_CHUNK = 1 << 16
_GRID_STEP = 2.0  # side of a cell of the candidate grid / h
_GRID_MARGIN = 0.1  # the grid covers the vertices' bounding box grown by this x its larger side
_GRID_MAX_CELLS = 1 << 20  # ... in at most about this many cells (coarser cells if needed)
_GRID_K = 32  # nearest sites examined at a new cell's centre (where its coarse cell has no list)
_GRID_COARSE = 4  # a coarse cell is this many cells wide
_GRID_COARSE_MAX = 256  # at most this many candidates in a coarse cell's list
_GRID_MIN_POINTS = 2  # a cell is built once this many points have been asked for in it (one call or more)
_GRID_BUILD_UNDER_COARSE = True  # ... or on its first point if its coarse cell has its list already
_GRID_FREEZE_AFTER = 4096  # no more cells once this many are built and more than
_GRID_FREEZE_FAILED = 0.5  # ... this fraction of them failed
_GRID_WIDTHS = (2, 3, 4, 6, 8, 12, 16, 24, 32)  # candidate lists padded to these lengths; longer: tree


# ----------------------------------------------------------------------------------------- distances
def _segment_arrays(paths: Sequence[NDArray[np.float64]]) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Segments ``A, B`` ``(m, 2)``, vertices ``V`` ``(v, 2)`` and for each vertex its two adjacent
    segment indices ``(v, 2)`` (a path end repeats its only segment; a one-point path is a zero-length
    segment)."""
    a_list, b_list, v_list, adj_list = [], [], [], []
    m = 0
    for p in paths:
        q = len(p)
        if q == 1:
            a_list.append(p)
            b_list.append(p)
            v_list.append(p)
            adj_list.append(np.array([[m, m]], dtype=np.int64))
            m += 1
            continue
        a_list.append(p[:-1])
        b_list.append(p[1:])
        v_list.append(p)
        idx = np.arange(q, dtype=np.int64)
        prev = m + np.maximum(idx - 1, 0)
        nxt = m + np.minimum(idx, q - 2)
        adj_list.append(np.stack([prev, nxt], axis=1))
        m += q - 1
    return (
        np.concatenate(a_list),
        np.concatenate(b_list),
        np.concatenate(v_list),
        np.concatenate(adj_list),
    )


def _brute_sq(points: NDArray[np.float64], A: NDArray[np.float64], B: NDArray[np.float64]) -> NDArray[np.float64]:
    """Squared distance ``(n,)`` from each point to the nearest of all segments, looping over segments."""
    px, py = points[:, 0], points[:, 1]
    best = np.full(len(points), np.inf)
    for (ax, ay), (bx, by) in zip(A.tolist(), B.tolist()):
        ex, ey = bx - ax, by - ay
        ll = ex * ex + ey * ey
        dx = px - ax
        dy = py - ay
        if ll > 0.0:
            t = np.clip((dx * ex + dy * ey) * (1.0 / ll), 0.0, 1.0)
            dx = dx - t * ex
            dy = dy - t * ey
        np.minimum(best, dx * dx + dy * dy, out=best)
    return best


def _cand_sq(points: NDArray[np.float64], seg: "_SegmentTable", cand: NDArray[np.int64]) -> NDArray[np.float64]:
    """Squared distance ``(n,)`` from each point to the nearest of its candidate segments ``(n, c)``."""
    dx = points[:, 0:1] - seg.ax[cand]
    dy = points[:, 1:2] - seg.ay[cand]
    ex = seg.ex[cand]
    ey = seg.ey[cand]
    t = (dx * ex + dy * ey) * seg.inv_ll[cand]
    np.clip(t, 0.0, 1.0, out=t)
    dx -= t * ex
    dy -= t * ey
    dx *= dx
    dy *= dy
    dx += dy
    return dx.min(axis=1)


_ROW_ELEMENTS = 1 << 15  # (point, candidate) pairs per block of :func:`_cols_sq` (temporaries in cache)
_KERNEL_PAIRS = 1024  # a kernel call costs about as much as this many pairs: classes smaller share one


def _cols_sq(
    px: NDArray[np.float64],
    py: NDArray[np.float64],
    seg: "_SegmentTable",
    cand: NDArray[np.int64],
    row: NDArray[np.int64],
) -> NDArray[np.float64]:
    """:func:`_cand_sq` for points ``(px, py)`` ``(n,)`` whose candidates are the columns ``row``
    ``(n,)`` of the padded candidate table ``cand`` ``(width, rows)`` (a cell's candidates down one
    column): the same operations on the same floats (the same bits), in blocks of about
    ``_ROW_ELEMENTS`` pairs (temporaries in the cache).

    A block's pairs are ``(width, m)`` arrays, candidate by candidate: the gather of the block's
    columns is one ``take`` along axis 1, the points broadcast along the leading axis and the minimum
    runs down the columns, every inner loop ``m`` long (a point's few candidates side by side, row-major,
    made numpy run loops ``width`` long: the broadcast index, the row-wise minimum; measured 1.3-1.5x
    slower on the turbine blade). The minimum of the same floats does not depend on its order."""
    width = cand.shape[0]
    n = len(row)
    out = np.empty(n)
    step = max(1, _ROW_ELEMENTS // width)
    for s in range(0, n, step):
        r = row[s : s + step]
        _pairs_min(px[s : s + len(r)], py[s : s + len(r)], seg, cand.take(r, axis=1), out[s : s + len(r)])
    return out


def _pairs_min(
    px: NDArray[np.float64],
    py: NDArray[np.float64],
    seg: "_SegmentTable",
    fi: NDArray[np.int64],
    out: NDArray[np.float64],
) -> None:
    """The kernel of :func:`_cols_sq`: into ``out`` ``(m,)`` the smallest squared distance from each
    point ``(px, py)`` ``(m,)`` to its segments ``fi[:, i]`` (``fi`` ``(w, m)``, ``w >= 1``), with the
    arithmetic of :func:`_brute_sq`."""
    dx = seg.ax.take(fi)
    np.subtract(px, dx, out=dx)
    dy = seg.ay.take(fi)
    np.subtract(py, dy, out=dy)
    ex = seg.ex.take(fi)
    ey = seg.ey.take(fi)
    t = dx * ex
    tmp = dy * ey
    t += tmp
    t *= seg.inv_ll.take(fi)
    np.clip(t, 0.0, 1.0, out=t)
    np.multiply(t, ex, out=tmp)
    dx -= tmp
    np.multiply(t, ey, out=tmp)
    dy -= tmp
    dx *= dx
    dy *= dy
    dx += dy
    if len(fi) == 1:
        out[:] = dx[0]
        return
    np.minimum(dx[0], dx[1], out=out)
    for i in range(2, len(fi)):
        np.minimum(out, dx[i], out=out)


class _SegmentTable:
    """Segments as separate coordinate arrays ``(m,)``: start (ax, ay), direction (ex, ey), 1/length^2
    (0 for a zero-length segment)."""

    def __init__(self, A: NDArray[np.float64], B: NDArray[np.float64]) -> None:
        self.ax = np.ascontiguousarray(A[:, 0])
        self.ay = np.ascontiguousarray(A[:, 1])
        self.ex = np.ascontiguousarray(B[:, 0] - A[:, 0])
        self.ey = np.ascontiguousarray(B[:, 1] - A[:, 1])
        ll = self.ex * self.ex + self.ey * self.ey
        with np.errstate(divide="ignore"):
            self.inv_ll = np.where(ll > 0.0, 1.0 / np.where(ll > 0.0, ll, 1.0), 0.0)


class _PolylineIndex:
    """Segments of a set of polylines with a k-d tree on their sites (see the module docstring)."""

    def __init__(self, paths: Sequence[NDArray[np.float64]], grid: bool = True) -> None:
        self.use_grid = bool(grid)  # False: the tree alone (one-shot queries: no cells to reuse)
        self.A, self.B, self.V, self.adj = _segment_arrays(paths)
        self.seg = _SegmentTable(self.A, self.B)
        self.lengths = np.sqrt(((self.B - self.A) ** 2).sum(axis=1))
        self.h_segments = float(self.lengths.max())
        self._tree: Any = None
        self._sites: NDArray[np.float64] | None = None
        self._site_adj: NDArray[np.int64] | None = None
        self._grid: _CellGrid | None = None
        self.h = self.h_segments  # set to the longest piece (plus margin) when the sites are built

    def _build_sites(self) -> None:
        """Sites ``(v + extra, 2)`` (vertices, then interior points of the long segments), their
        segments ``(., 2)``, and ``h`` (see the module docstring)."""
        L = self.lengths
        m = len(L)
        total = float(L.sum())
        step = max(float(np.quantile(L, _STEP_QUANTILE)), total / (_MAX_SITES_PER_SEGMENT * m))
        if self.h_segments > _SPLIT_RATIO * step:
            n = np.maximum(1, np.ceil(L / step)).astype(np.int64)
        else:  # nearly uniform (or all zero-length) segments: the longest segment is local enough
            n = np.ones(m, dtype=np.int64)
        extra = n - 1
        seg = np.repeat(np.arange(m, dtype=np.int64), extra)
        first = np.repeat(np.cumsum(extra) - extra, extra)
        t = (np.arange(len(seg), dtype=np.int64) - first + 1) / n[seg]
        inner = self.A[seg] + t[:, None] * (self.B[seg] - self.A[seg])
        self._sites = np.concatenate([self.V, inner])
        self._site_adj = np.concatenate([self.adj, np.stack([seg, seg], axis=1)])
        # computed interior sites lie within a few ulp of the coordinates off their exact positions
        if len(seg):
            margin = 16.0 * np.finfo(np.float64).eps * float(np.abs(self.V).max())
            self.h = float((L / n).max()) * (1.0 + 1e-12) + margin
        else:
            self.h = self.h_segments

    def distances(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Exact distances ``(n,)`` from ``points`` ``(n, 2)`` to the union of the segments."""
        n = len(points)
        if n == 0:
            return np.zeros(0)
        if len(self.A) <= _BRUTE_MAX_SEGMENTS:
            return np.sqrt(_brute_sq(points, self.A, self.B))
        if self._tree is None:
            from scipy.spatial import cKDTree

            # sliding-midpoint tree: several times faster than the balanced default on curve vertices
            self._build_sites()
            self._tree = cKDTree(self._sites, leafsize=64, balanced_tree=False, compact_nodes=False)
        if self._grid is None and self.use_grid:
            self._grid = _CellGrid(self)
        out = np.empty(n)
        for s in range(0, n, _CHUNK):
            p = points[s : s + _CHUNK]
            out[s : s + len(p)] = np.sqrt(self._grid.sq(p) if self._grid is not None else self._tree_sq(p))
        return out

    def _tree_sq(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Squared distances of ``p`` ``(n, 2)``: K nearest sites, certified, K escalating for the rows
        that fail the test, brute force for what is left."""
        assert self._sites is not None and self._site_adj is not None
        quarter_h2 = 0.25 * self.h * self.h
        nv = len(self._sites)
        dc2 = np.empty(len(p))
        todo = np.arange(len(p))
        for k in _KS:
            k = min(k, nv)
            q = p[todo]
            # one thread: scipy's workers=-1 starts Python threads per call, which cost more than they
            # save at these chunk sizes (measured: 0.9 vs 0.16 ms per 100 points, 17 vs 13 ms per 50k)
            r, idx = self._tree.query(q, k=k, workers=1)
            if k == 1:
                r, idx = r[:, None], idx[:, None]
            d2 = _cand_sq(q, self.seg, self._site_adj[idx].reshape(len(q), -1))
            dc2[todo] = d2
            if k == nv:
                return dc2
            rk = r[:, -1]
            bad = ~(rk * rk > (d2 + quarter_h2) * (1.0 + 1e-9) + 1e-300)
            todo = todo[bad]
            if len(todo) == 0:
                return dc2
        dc2[todo] = _brute_sq(p[todo], self.A, self.B)
        return dc2


class _CellGrid:
    """Candidate segments per cell of a uniform grid, for :class:`_PolylineIndex` (module docstring).

    A cell of side ``w`` (``_GRID_STEP`` x ``h``, coarser if the grid would have more than
    ``_GRID_MAX_CELLS`` cells), centre ``c``, half diagonal ``r`` (with a rounding margin), is built when
    points fall in it (see below): with ``d_c`` the distance from ``c`` to the nearest of the segments of
    its ``_GRID_K`` nearest sites, every point ``p`` of the cell has ``d(p) <= d_c + r``, and a segment
    that is nearest to ``p`` (or within rounding of it) has ``d(c, s) <= d(p, s) + r <= d_c + 2 r =: T``.
    Such a segment has a site within ``sqrt(T^2 + h^2 / 4)`` of ``c`` (as in the module docstring); if
    the ``_GRID_K``-th site is farther, the examined segments with ``d(c, s) <= T`` (margins of 1e-9
    relative and 1e-12 of the coordinates) are all the candidates the cell's points need. A point's
    distance is then the minimum over its cell's candidates, with the arithmetic of the brute force: the
    same bits. Cells that fail the test, have more than ``_GRID_WIDTHS[-1]`` candidates or lie outside
    the grid (and NaN points) go to :meth:`_PolylineIndex._tree_sq`. The cells persist: later calls
    near the same points only look them up.

    A cell is built once ``_GRID_MIN_POINTS`` points have been asked for in it (in one call or over
    several; before that its points go to the tree): building costs about as much as ten points'
    tree queries, so a cell asked for once (sparse one-off queries) should not be built; on the turbine
    blade this costs 10-15 ms a mesh against building every cell asked for. When more than
    ``_GRID_FREEZE_FAILED`` of the first ``_GRID_FREEZE_AFTER`` or more built cells failed, no more are
    built (a curve whose cells mostly hold too many candidates).

    Cells are built from COARSE cells (``_GRID_COARSE`` cells wide, the same test with their larger
    half diagonal ``R``, the sites from a ball query: :meth:`_coarse`): a coarse cell's list holds every
    segment that can be nearest to a point within ``R`` of its centre, so it holds a cell's (the cell lies in it), and the
    cell's list is that list filtered by the cell's own test, without a tree query. A coarse cell that
    fails its test (or has more than ``_GRID_COARSE_MAX`` candidates) leaves its cells to the tree query
    above. Measured on the turbine blade's two B-spline profiles, the 754k distance evaluations of one
    mesh (in-process A/B, best of 3, on a shared 2-core machine): 550-640 ms by the tree alone;
    175-220 ms with the grid, its cells built on the way (coarse cells: 20 ms less than cells built
    from the tree each); 115-145 ms when the cells are built already (a second mesh of the model).
    Since then (598k evaluations a delaunay mesh): 75 -> 57-60 ms warm with the candidate-major kernel
    (:func:`_cols_sq`), about 105-110 ms cold with ball-query coarse lists and cells built on their
    first point under a built coarse cell. Smaller cells would need fewer candidates (5.2 padded a
    point at side 2 h; 4.5 at 1.5 h, 3.7 at h) but cost more to build than they save in one mesh (side
    h: 7 ms less warm, 25-30 ms more cold; side 1.5 h: 5 ms less warm, 3-7 ms more cold); sub-cells in
    the cells with many candidates saved no time (the extra look-up of their points).

    Dense table ``(ny * nx,)`` int32: ``-1`` not built, ``-2`` tree path, else ``row * 16 + class``:
    the cell's candidates are the column ``self._cand[class][:, row]``, padded with repeats to
    ``_GRID_WIDTHS[class]`` (tables ``(width, rows)``: see :func:`_cols_sq`).
    """

    def __init__(self, index: "_PolylineIndex") -> None:
        self.index = index
        V = index.V
        lo, hi = V.min(axis=0), V.max(axis=0)
        ext = float((hi - lo).max())
        margin = _GRID_MARGIN * ext
        wx, wy = float(hi[0] - lo[0]) + 2.0 * margin, float(hi[1] - lo[1]) + 2.0 * margin
        w = max(_GRID_STEP * index.h, math.sqrt(wx * wy / _GRID_MAX_CELLS))
        self.enabled = bool(ext > 0.0 and w > 0.0 and math.isfinite(w))
        if not self.enabled:
            return
        self.w = w
        self.x0, self.y0 = float(lo[0]) - margin, float(lo[1]) - margin
        self.nx, self.ny = int(math.ceil(wx / w)) + 1, int(math.ceil(wy / w)) + 1
        coord = max(abs(self.x0), abs(self.y0), abs(self.x0 + self.nx * w), abs(self.y0 + self.ny * w))
        self.abs_eps = 1e-12 * coord
        self.r = 0.5 * math.sqrt(2.0) * w * (1.0 + 1e-6) + self.abs_eps
        self.table = np.full(self.nx * self.ny, -1, dtype=np.int32)
        self._hits = np.zeros(self.nx * self.ny, dtype=np.uint8)  # points asked for in unbuilt cells
        self._cand = [np.zeros((k, 0), dtype=np.int64) for k in _GRID_WIDTHS]  # (width, rows) each
        self._n = [0] * len(_GRID_WIDTHS)
        self.ncx = -(-self.nx // _GRID_COARSE)
        self.ncy = -(-self.ny // _GRID_COARSE)
        self.R = 0.5 * math.sqrt(2.0) * _GRID_COARSE * w * (1.0 + 1e-6) + self.abs_eps
        self._ctable = np.full(self.ncx * self.ncy, -1, dtype=np.int64)
        self._cstart = np.zeros(0, dtype=np.int64)
        self._ccount = np.zeros(0, dtype=np.int64)
        self._cseg = np.zeros(0, dtype=np.int64)
        self.n_built = 0
        self.n_failed = 0
        self.frozen = False

    def _cells(self, p: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Cell index ``(n,)`` of each point and whether it lies in the grid ``(n,)``."""
        gx = np.floor((p[:, 0] - self.x0) * (1.0 / self.w))
        gy = np.floor((p[:, 1] - self.y0) * (1.0 / self.w))
        valid = (gx >= 0.0) & (gx < self.nx) & (gy >= 0.0) & (gy < self.ny)  # False for NaN
        cell = np.where(valid, gy * self.nx + gx, 0.0).astype(np.int64)
        return cell, valid

    def _tree_pairs(
        self, c: NDArray[np.float64], k: int
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
        """The distinct (centre row, segment) pairs ``(q,)``, ``(q,)`` of the ``k`` nearest sites of each
        centre ``c`` ``(c, 2)`` (rows in order; a site on one segment repeats it), and the distance of
        the ``k``-th site ``(c,)`` (``inf`` if ``k`` covers all the sites)."""
        ix = self.index
        assert ix._tree is not None and ix._site_adj is not None
        k = min(k, len(ix._sites))
        rk, site = ix._tree.query(c, k=k, workers=1)
        if k == 1:
            rk, site = rk[:, None], site[:, None]
        seg = np.sort(ix._site_adj[site].reshape(len(c), -1), axis=1)
        first_of = np.ones(seg.shape, dtype=bool)
        first_of[:, 1:] = seg[:, 1:] != seg[:, :-1]
        row, col = np.nonzero(first_of)
        far = rk[:, -1] if k < len(ix._sites) else np.full(len(c), np.inf)
        return row, seg[row, col], far

    def _filter(
        self, c: NDArray[np.float64], row: NDArray[np.int64], sg: NDArray[np.int64], r: float
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
        """Of the pairs (row, segment) (rows in increasing order), the segments that can be
        nearest to a point within ``r`` of the centre ``c[row]``: ``d(c, s) <= d_c + 2 r`` (with
        margins), ``d_c`` the smallest ``d(c, s)`` of the centre's pairs. Also ``sqrt(T^2 + h^2 / 4)``
        ``(c,)`` with that bound ``T`` (``inf`` for a centre without pairs): a centre's pairs hold every
        such segment if they hold every site within that distance (the certificate)."""
        t = self.index.seg
        dx = c[row, 0] - t.ax[sg]
        dy = c[row, 1] - t.ay[sg]
        u = (dx * t.ex[sg] + dy * t.ey[sg]) * t.inv_ll[sg]
        np.clip(u, 0.0, 1.0, out=u)
        dx -= u * t.ex[sg]
        dy -= u * t.ey[sg]
        d2 = dx * dx + dy * dy
        is_start = np.r_[True, row[1:] != row[:-1]]
        start = np.flatnonzero(is_start)
        dc = np.sqrt(np.minimum.reduceat(d2, start))
        T = (dc + 2.0 * r) * (1.0 + 1e-9) + self.abs_eps
        h = self.index.h
        need = np.full(len(c), np.inf)
        need[row[start]] = np.sqrt(T * T + 0.25 * h * h) * (1.0 + 1e-9) + self.abs_eps
        keep = d2 <= (T * T)[np.cumsum(is_start) - 1]
        return row[keep], sg[keep], need

    def _coarse(self, parents: NDArray[np.int64]) -> None:
        """Candidates (``_cstart``, ``_ccount`` into ``_cseg``) of the distinct, not yet built coarse
        cells ``parents`` (side ``_GRID_COARSE`` x ``w``), from the tree.

        By a ball query, not a fixed number of nearest sites: the nearest site of the centre ``c``, at
        ``r1 >= d(c)``, bounds the test's ``T = d_c + 2 R`` by ``T_up = r1 + 2 R``; every segment with
        ``d(c, s) <= T`` has a site within ``sqrt(T^2 + h^2 / 4) <= rho`` (``rho`` the same with
        ``T_up``), so the sites within ``rho`` hold them all (certified when :meth:`_filter`'s bound
        is within ``rho``, i.e. unless rounding made ``d_c > r1``). The same lists as the ``k``
        nearest sites gave where those were enough (the segments with ``d(c, s) <= T``), in a third of
        the time on the turbine blade (about 37 sites a coarse cell against 128)."""
        ix = self.index
        assert ix._tree is not None and ix._site_adj is not None
        f = _GRID_COARSE * self.w
        cy, cx = np.divmod(parents, self.ncx)
        c = np.stack([self.x0 + (cx + 0.5) * f, self.y0 + (cy + 0.5) * f], axis=1)
        r1, _ = ix._tree.query(c, k=1, workers=1)
        t_up = (r1 + 2.0 * self.R) * (1.0 + 1e-9) + self.abs_eps
        rho = np.sqrt(t_up * t_up + 0.25 * ix.h * ix.h) * (1.0 + 1e-9) + self.abs_eps
        near = ix._tree.query_ball_point(c, rho, workers=1, return_sorted=False)
        lens = np.fromiter(map(len, near), dtype=np.int64, count=len(near))
        site = np.fromiter(itertools.chain.from_iterable(near), dtype=np.int64, count=int(lens.sum()))
        m = len(ix.A)
        key = np.unique(np.repeat(np.arange(len(c), dtype=np.int64), 2 * lens) * m + ix._site_adj[site].reshape(-1))
        row, sg = np.divmod(key, m)  # distinct (centre, segment) pairs, rows in order
        row, sg, need = self._filter(c, row, sg, self.R)
        cnt = np.bincount(row, minlength=len(c))
        ok = (need <= rho) & (cnt <= _GRID_COARSE_MAX)
        keep = ok[row]
        row, sg = row[keep], sg[keep]
        cnt = np.where(ok, cnt, 0)
        n0 = len(self._cseg)
        self._cseg = np.concatenate([self._cseg, sg])
        start = n0 + np.cumsum(cnt) - cnt
        self._ctable[parents] = np.where(ok, len(self._cstart) + np.arange(len(c)), -2)
        self._cstart = np.concatenate([self._cstart, start])
        self._ccount = np.concatenate([self._ccount, cnt])

    def _build(self, cells: NDArray[np.int64]) -> None:
        """Candidates of the distinct, not yet built ``cells`` ``(c,)`` (see the class docstring): from
        their coarse cell's candidates, or from the tree where the coarse cell has none."""
        cy, cx = np.divmod(cells, self.nx)
        c = np.stack([self.x0 + (cx + 0.5) * self.w, self.y0 + (cy + 0.5) * self.w], axis=1)
        parent = (cy // _GRID_COARSE) * self.ncx + cx // _GRID_COARSE
        new = np.unique(parent[self._ctable[parent] == -1])
        if len(new):
            self._coarse(new)
        pslot = self._ctable[parent]
        via = np.flatnonzero(pslot >= 0)
        direct = np.flatnonzero(pslot < 0)
        ok = np.ones(len(c), dtype=bool)
        rows, sgs = [], []
        if len(via):
            n = self._ccount[pslot[via]]
            row = np.repeat(via, n)
            first = np.cumsum(n) - n
            sg = self._cseg[np.repeat(self._cstart[pslot[via]] - first, n) + np.arange(int(n.sum()))]
            row, sg, _ = self._filter(c, row, sg, self.r)  # a coarse cell's list holds the cell's
            rows.append(row)
            sgs.append(sg)
        if len(direct):
            row, sg, far = self._tree_pairs(c[direct], _GRID_K)
            row, sg, need = self._filter(c[direct], row, sg, self.r)
            ok[direct] = far > need
            rows.append(direct[row])
            sgs.append(sg)
        row = np.concatenate(rows)
        sg = np.concatenate(sgs)
        order = np.argsort(row, kind="stable")
        row, sg = row[order], sg[order]
        cnt = np.bincount(row, minlength=len(c))
        first = np.cumsum(cnt) - cnt
        pos = np.arange(len(row)) - first[row]
        slot = np.full(len(c), -2, dtype=np.int32)
        lo = 0
        for j, width in enumerate(_GRID_WIDTHS):
            mine = np.flatnonzero(ok & (cnt > lo) & (cnt <= width))
            lo = width
            if len(mine) == 0:
                continue
            tab = np.repeat(sg[first[mine]][:, None], width, axis=1)  # padded with the first
            local = np.full(len(c), -1, dtype=np.int64)
            local[mine] = np.arange(len(mine))
            sel = local[row] >= 0
            tab[local[row[sel]], pos[sel]] = sg[sel]
            n0 = self._n[j]
            if n0 + len(mine) > self._cand[j].shape[1]:
                grown = np.empty((width, max(2 * self._cand[j].shape[1], n0 + len(mine), 256)), dtype=np.int64)
                grown[:, :n0] = self._cand[j][:, :n0]
                self._cand[j] = grown
            self._cand[j][:, n0 : n0 + len(mine)] = tab.T
            self._n[j] = n0 + len(mine)
            slot[mine] = ((n0 + np.arange(len(mine))) * 16 + j).astype(np.int32)
        self.table[cells] = slot
        self.n_built += len(cells)
        self.n_failed += int((slot == -2).sum())
        if self.n_built >= _GRID_FREEZE_AFTER and self.n_failed > _GRID_FREEZE_FAILED * self.n_built:
            self.frozen = True  # most cells fail here: stop building (the built ones stay in use)

    def sq(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Squared distances ``(n,)`` of ``p`` ``(n, 2)``, bit for bit those of the brute force."""
        ix = self.index
        if not self.enabled:
            return ix._tree_sq(p)
        cell, valid = self._cells(p)
        slot = np.where(valid, self.table[cell], -2)
        new = slot == -1
        if new.any() and not self.frozen:
            cells, count = np.unique(cell[new], return_counts=True)
            hits = np.minimum(self._hits[cells] + count, 255)
            self._hits[cells] = hits
            build = hits >= _GRID_MIN_POINTS
            if _GRID_BUILD_UNDER_COARSE and not build.all():
                # a cell whose coarse cell has its list costs a filter of that list (about a tree query
                # of one point): built on its first point
                cy, cx = np.divmod(cells, self.nx)
                build |= self._ctable[(cy // _GRID_COARSE) * self.ncx + cx // _GRID_COARSE] >= 0
            dense = cells[build]
            if len(dense):
                self._build(dense)
                slot = np.where(valid, self.table[cell], -2)
        out = np.empty(len(p))
        # the points by class (15: the tree path; _GRID_WIDTHS has fewer than 15 classes), each class's
        # in increasing order: one stable (radix) sort instead of a mask per class
        key = np.where(slot >= 0, slot & 15, 15).astype(np.uint8)
        order = np.argsort(key, kind="stable")
        nb = np.bincount(key, minlength=16)  # points per class
        bounds = np.cumsum(nb)
        row = slot >> 4
        px, py = p[:, 0], p[:, 1]
        present = np.flatnonzero(nb[: len(_GRID_WIDTHS)])
        if len(present) > 1:
            # one kernel for the classes whose points are few (each class's kernel call costs about
            # _KERNEL_PAIRS pairs): their candidates padded to the widest of them (repeats of a cell's
            # first candidate: the same minimum)
            few = present[nb[present] * np.asarray(_GRID_WIDTHS)[present] < _KERNEL_PAIRS]
            if len(few) > 1:
                # the narrowest of them, as many as save more kernel calls than they add padded pairs
                w_few = np.asarray(_GRID_WIDTHS)[few]
                pts = np.cumsum(nb[few])
                pairs = np.cumsum(nb[few] * w_few)
                gain = np.arange(len(few)) * _KERNEL_PAIRS - (pts * w_few - pairs)
                best = int(np.argmax(gain))
                few = few[: best + 1] if gain[best] > 0 else few[:0]
            if len(few) > 1:
                wmax = _GRID_WIDTHS[int(few[-1])]
                m = int(nb[few].sum())
                fi = np.empty((wmax, m), dtype=np.int64)
                sel_all = []
                at = 0
                for j in few.tolist():
                    sel = order[int(bounds[j]) - int(nb[j]) : int(bounds[j])]
                    c = self._cand[j].take(row[sel], axis=1)
                    w = len(c)
                    fi[:w, at : at + len(sel)] = c
                    fi[w:, at : at + len(sel)] = c[0]
                    at += len(sel)
                    sel_all.append(sel)
                sel = np.concatenate(sel_all)
                o = np.empty(m)
                _pairs_min(px[sel], py[sel], ix.seg, fi, o)
                out[sel] = o
                nb[few] = 0
        hi = bounds.tolist()
        for j in present.tolist():
            if nb[j]:
                sel = order[hi[j] - int(nb[j]) : hi[j]]
                out[sel] = _cols_sq(px[sel], py[sel], ix.seg, self._cand[j], row[sel].astype(np.int64))
        rest = order[hi[14] :]
        if len(rest):
            out[rest] = ix._tree_sq(p[rest])
        return out


def polyline_distances(points: ArrayLike, paths: Sequence[ArrayLike]) -> NDArray[np.float64]:
    """Exact distances ``(n,)`` from ``points`` ``(n, 2)`` to the union of polylines ``paths`` (each
    ``(p, 2)``). Convenience wrapper (builds the index each call, without the cell grid: one call has
    no cells to reuse)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    index = _PolylineIndex([np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in paths], grid=False)
    return index.distances(pts)


def arc_polyline(arc: Sequence[float], tol: float) -> NDArray[np.float64]:
    """Points ``(p, 2)`` on the circular arc ``(cx, cy, R, start, span)`` (counter-clockwise from angle
    ``start`` by ``span``), uniform in angle, chord sagitta <= ``tol``."""
    cx, cy, r, start, span = (float(v) for v in arc)
    if tol >= r:
        n = 2
    else:
        n = max(2, int(math.ceil(span / (2.0 * math.acos(1.0 - tol / r)))) + 1)
    a = start + span * np.linspace(0.0, 1.0, n)
    return np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1)


def arc_distances(points: NDArray[np.float64], arc: Sequence[float]) -> NDArray[np.float64]:
    """Exact distances ``(n,)`` from ``points`` ``(n, 2)`` to the circular arc ``(cx, cy, R, start,
    span)``: | |p - c| - R | where the polar angle of p lies in the arc's range, else the distance to the
    nearer end point."""
    cx, cy, r, start, span = (float(v) for v in arc)
    dx = points[:, 0] - cx
    dy = points[:, 1] - cy
    radial = np.abs(np.hypot(dx, dy) - r)
    if span >= 2.0 * math.pi:  # a full circle: every angle is in range (np.mod's result is <= 2 pi)
        return radial
    rel = np.mod(np.arctan2(dy, dx) - start, 2.0 * math.pi)
    e0 = (cx + r * math.cos(start), cy + r * math.sin(start))
    e1 = (cx + r * math.cos(start + span), cy + r * math.sin(start + span))
    ends = np.minimum(
        np.hypot(points[:, 0] - e0[0], points[:, 1] - e0[1]),
        np.hypot(points[:, 0] - e1[0], points[:, 1] - e1[1]),
    )
    return np.where(rel <= span, radial, ends)


# ----------------------------------------------------------------------------------------- OCCT side
def discretise_edge(edge: Any, deflection: float) -> tuple[NDArray[np.float64], bool]:
    """Points ``(p, 3)`` along a ``TopoDS_Edge`` in parameter order, and whether the edge is a line.

    Straight edges (``GeomAbs_Line``) give their two end points; others ``GCPnts_UniformDeflection``.
    """
    from OCP.BRepAdaptor import BRepAdaptor_Curve
    from OCP.GCPnts import GCPnts_UniformDeflection
    from OCP.GeomAbs import GeomAbs_Line

    curve = BRepAdaptor_Curve(edge)
    u0, u1 = curve.FirstParameter(), curve.LastParameter()
    if curve.GetType() == GeomAbs_Line:
        pts = [curve.Value(u0), curve.Value(u1)]
        straight = True
    else:
        disc = GCPnts_UniformDeflection(curve, deflection, u0, u1)
        if not disc.IsDone() or disc.NbPoints() < 2:
            raise ModelError(f"OCCT could not discretise an edge with deflection {deflection:g}")
        pts = [disc.Value(i) for i in range(1, disc.NbPoints() + 1)]
        straight = False
    return np.array([[p.X(), p.Y(), p.Z()] for p in pts], dtype=np.float64), straight


def _circle_arc(edge: Any, tol: float) -> tuple[float, float, float, float, float] | None:
    """``(cx, cy, R, start, span)`` if the edge is a circular arc in a plane z = const with axis +-Z."""
    from OCP.BRepAdaptor import BRepAdaptor_Curve
    from OCP.GeomAbs import GeomAbs_Circle

    curve = BRepAdaptor_Curve(edge)
    if curve.GetType() != GeomAbs_Circle:
        return None
    circ = curve.Circle()
    ax = circ.Position()
    z = ax.Direction().Z()
    if abs(abs(z) - 1.0) > 1e-12:
        return None
    c = circ.Location()
    xd = ax.XDirection()
    a0 = math.atan2(xd.Y(), xd.X())
    u0, u1 = curve.FirstParameter(), curve.LastParameter()
    span = u1 - u0
    if not (0.0 < span <= 2.0 * math.pi + 1e-12):
        return None
    span = min(span, 2.0 * math.pi)
    start = a0 + u0 if z > 0 else a0 - u1
    start = math.fmod(start, 2.0 * math.pi)
    return (c.X(), c.Y(), circ.Radius(), start, span)


def _bounding_size(shape: Any) -> float:
    from OCP.Bnd import Bnd_Box
    from OCP.BRepBndLib import BRepBndLib

    box = Bnd_Box()
    BRepBndLib.AddOptimal_s(shape, box, False, False)
    lo, hi = box.CornerMin(), box.CornerMax()  # Bnd_Box.Get() is not wrapped in OCP 8
    return max(hi.X() - lo.X(), hi.Y() - lo.Y(), hi.Z() - lo.Z())


def _shape_paths(
    shape: Any, tolerance: float | None, label: str
) -> tuple[list[NDArray[np.float64]], list[tuple[float, ...]], bool, float]:
    """Polylines ``(p, 3)`` of a TopoDS vertex / edge / wire (circular arcs apart, as
    ``(cx, cy, R, start, span)``), whether all edges are straight, and the tolerance used."""
    from OCP.BRep import BRep_Tool
    from OCP.TopAbs import TopAbs_COMPOUND, TopAbs_EDGE, TopAbs_VERTEX, TopAbs_WIRE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    to_vertex = getattr(TopoDS, "Vertex_s", None) or TopoDS.Vertex  # OCP 7.9 / OCP 8
    to_edge = getattr(TopoDS, "Edge_s", None) or TopoDS.Edge
    st = shape.ShapeType()
    if st == TopAbs_VERTEX:
        p = BRep_Tool.Pnt_s(to_vertex(shape))
        xyz = np.array([[p.X(), p.Y(), p.Z()]])
        tol = tolerance if tolerance is not None else REL_DEFLECTION * max(1.0, float(np.abs(xyz).max()))
        return [xyz], [], True, tol
    if st == TopAbs_EDGE:
        edges = [to_edge(shape)]
    elif st in (TopAbs_WIRE, TopAbs_COMPOUND):
        edges = []
        exp = TopExp_Explorer(shape, TopAbs_EDGE)
        while exp.More():
            edges.append(to_edge(exp.Current()))
            exp.Next()
        if not edges:
            raise ModelError(f"{label}: the {'wire' if st == TopAbs_WIRE else 'compound'} has no edges")
    else:
        raise ModelError(f"{label}: geometry must be a point, vertex, edge, wire or compound of edges, got a {st}")
    if tolerance is None:
        size = _bounding_size(shape)
        if not size > 0.0:
            raise ModelError(f"{label}: the curve has zero size")
        tol = REL_DEFLECTION * size
    else:
        tol = float(tolerance)
    paths, arcs, straight = [], [], True
    for e in edges:
        pts, is_line = discretise_edge(e, tol)
        zmax = float(np.abs(pts[:, 2]).max())
        if zmax > tol:
            raise ModelError(f"{label} is outside the plane z = 0 (|z| up to {zmax:g}, tolerance {tol:g})")
        arc = _circle_arc(e, tol)
        if arc is not None:
            arcs.append(arc)
        else:
            paths.append(pts)
        straight = straight and is_line
    return paths, arcs, straight, tol


class Source:
    """A material source: a point or a curve in the plane z = 0 carrying a composition.

    ``geometry``: a point (``(x, y)``, ``(x, y, 0)`` or a ``(2,)`` array), a build123d / cadquery
    ``Vertex``, ``Edge`` or ``Wire``, or a raw ``TopoDS_Vertex`` / ``Edge`` / ``Wire``.
    ``composition`` ``(k,)`` (checked: in [0, 1], sums to 1). ``law`` overrides the material function's
    law for this source. ``tolerance`` is the deflection of the discretisation and the tolerance of the
    z = 0 check (default 1e-7 x the source's bounding size).

    Attributes: ``paths`` (list of ``(p, 2)`` polylines; one ``(1, 2)`` path for a point),
    ``is_point``, ``straight`` (every edge is a line segment, the polylines are exact), ``tolerance``.
    """

    def __init__(
        self,
        geometry: Any,
        composition: ArrayLike,
        law: Law | None = None,
        name: str = "",
        tolerance: float | None = None,
    ) -> None:
        self.name = str(name)
        label = f"source {self.name!r}" if self.name else "source"
        if law is not None and not isinstance(law, Law):
            raise ModelError(f"{label}: law {law!r} is not a Law")
        self.law = law
        comp = np.asarray(composition, dtype=np.float64) if _is_numeric(composition) else composition
        if not isinstance(comp, np.ndarray) or comp.ndim != 1 or comp.size < 1:
            raise ModelError(f"{label}: composition {composition!r} must be a 1D sequence of fractions")
        self.composition: NDArray[np.float64] = check_compositions(comp, comp.size, label)[0]
        if tolerance is not None and not (math.isfinite(tolerance) and tolerance > 0.0):
            raise ModelError(f"{label}: tolerance {tolerance!r} must be positive and finite")
        paths3, arcs, straight, tol = self._geometry_paths(geometry, tolerance, label)
        for p in paths3:
            zmax = float(np.abs(p[:, 2]).max())
            if zmax > tol:
                raise ModelError(
                    f"{label} is outside the plane z = 0 (|z| up to {zmax:g}, tolerance {tol:g})"
                )
        self._init_paths([np.ascontiguousarray(p[:, :2]) for p in paths3], arcs, straight, tol)

    def _init_paths(
        self, paths: list[NDArray[np.float64]], arcs: Sequence[Sequence[float]], straight: bool, tol: float
    ) -> None:
        for p in paths:
            p.setflags(write=False)
        self.arcs: list[tuple[float, float, float, float, float]] = [
            tuple(float(v) for v in a) for a in arcs  # type: ignore[misc]
        ]
        self.paths: list[NDArray[np.float64]] = paths
        self.is_point = not self.arcs and len(paths) == 1 and len(paths[0]) == 1
        self.straight = bool(straight)
        self.tolerance = float(tol)
        self._index: _PolylineIndex | None = None
        self._shapely: Any = None

    @staticmethod
    def _geometry_paths(
        geometry: Any, tolerance: float | None, label: str
    ) -> tuple[list[NDArray], list[tuple[float, ...]], bool, float]:
        if _is_numeric(geometry):
            p = np.asarray(geometry, dtype=np.float64).ravel()
            if p.size not in (2, 3) or not np.isfinite(p).all():
                raise ModelError(f"{label}: point {geometry!r} must be finite (x, y) or (x, y, z)")
            xyz = np.array([[p[0], p[1], p[2] if p.size == 3 else 0.0]])
            tol = tolerance if tolerance is not None else REL_DEFLECTION * max(1.0, float(np.abs(xyz).max()))
            return [xyz], [], True, tol
        from features.occ import unwrap

        try:
            shape = unwrap(geometry)
        except TypeError as exc:
            raise ModelError(f"{label}: unsupported geometry ({exc})") from None
        return _shape_paths(shape, tolerance, label)

    # --------------------------------------------------------------------------------- queries
    @property
    def n_materials(self) -> int:
        return int(self.composition.size)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the (discretised) source."""
        allp = np.concatenate(self._all_polylines())
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    def distances(self, points: ArrayLike) -> NDArray[np.float64]:
        """Distances ``(n,)`` from ``points`` ``(n, 2)`` to the source (exact for its polylines)."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ModelError(f"source {self.name!r}: points must have shape (n, 2), got {pts.shape}")
        if self.is_point:
            q = self.paths[0][0]
            return np.hypot(pts[:, 0] - q[0], pts[:, 1] - q[1])
        out: NDArray[np.float64] | None = None
        if self.paths:
            if self._index is None:
                self._index = _PolylineIndex(self.paths)
            out = self._index.distances(pts)
        for arc in self.arcs:
            d = arc_distances(pts, arc)
            out = d if out is None else np.minimum(out, d)
        assert out is not None
        return out

    def _all_polylines(self) -> list[NDArray[np.float64]]:
        """The polylines plus a discretisation of each circular arc (sagitta <= tolerance)."""
        return list(self.paths) + [arc_polyline(a, self.tolerance) for a in self.arcs]

    def box_distance_range(self, box: Sequence[float]) -> tuple[float, float]:
        """``(lo, hi)`` with ``lo <= d(p) <= hi`` for every p in the box ``(x0, y0, x1, y1)``.

        Point: exact. Curve: ``lo`` exact (shapely distance from the box to the polylines); ``hi`` =
        d(centre) + half diagonal (d is 1-Lipschitz).
        """
        x0, y0, x1, y1 = (float(v) for v in box)
        if self.is_point:
            qx, qy = self.paths[0][0]
            dx = max(x0 - qx, 0.0, qx - x1)
            dy = max(y0 - qy, 0.0, qy - y1)
            fx = max(abs(qx - x0), abs(qx - x1))
            fy = max(abs(qy - y0), abs(qy - y1))
            return math.hypot(dx, dy), math.hypot(fx, fy)
        import shapely

        if self._shapely is None:
            geoms = [shapely.Point(p[0]) if len(p) == 1 else shapely.LineString(p) for p in self._all_polylines()]
            self._shapely = shapely.GeometryCollection(geoms) if len(geoms) > 1 else geoms[0]
        lo = float(shapely.distance(shapely.box(x0, y0, x1, y1), self._shapely))
        if self.arcs:  # chords of an arc lie within tolerance of the true arc
            lo = max(0.0, lo - self.tolerance)
        c = np.array([[0.5 * (x0 + x1), 0.5 * (y0 + y1)]])
        hi = float(self.distances(c)[0]) + 0.5 * math.hypot(x1 - x0, y1 - y0)
        return lo, max(hi, lo)

    # --------------------------------------------------------------------------------- storage
    def to_dict(self) -> dict[str, Any]:
        """JSON-safe: the polylines, composition, law and name (the polylines are the source)."""
        d: dict[str, Any] = {
            "name": self.name,
            "composition": self.composition.tolist(),
            "law": None if self.law is None else self.law.to_dict(),
            "tolerance": self.tolerance,
            "straight": self.straight,
        }
        if self.is_point:
            d["point"] = self.paths[0][0].tolist()
        else:
            d["paths"] = [p.tolist() for p in self.paths]
            d["arcs"] = [list(a) for a in self.arcs]
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Source":
        """Inverse of :meth:`to_dict` (no OCCT): identical polylines, hence identical distances."""
        allowed = {"name", "composition", "law", "tolerance", "straight", "point", "paths", "arcs"}
        if not isinstance(d, Mapping):
            raise ModelError(f"source: expected a mapping, got {type(d).__name__}")
        unknown = sorted(str(k) for k in d if k not in allowed)
        if unknown:
            raise ModelError(f"source {d.get('name', '?')!r}: unknown keys {unknown}")
        if ("point" in d) == ("paths" in d):
            raise ModelError(f"source {d.get('name', '?')!r}: exactly one of 'point' and 'paths' is required")
        name = d.get("name", "")
        if not isinstance(name, str):
            raise ModelError(f"source: name {name!r} must be a string")
        law = None if d.get("law") is None else law_from_dict(d["law"])
        if "composition" not in d:
            raise ModelError(f"source {name!r}: missing key 'composition'")
        if "point" in d:
            return cls(d["point"], d["composition"], law=law, name=name, tolerance=d.get("tolerance"))
        obj = cls.__new__(cls)
        obj.name = name
        obj.law = law
        label = f"source {name!r}"
        comp = np.asarray(d["composition"], dtype=np.float64)
        if comp.ndim != 1:
            raise ModelError(f"{label}: composition must be 1D")
        obj.composition = check_compositions(comp, comp.size, label)[0]
        paths = []
        for p in d.get("paths", []):
            a = np.array(p, dtype=np.float64)
            if a.ndim != 2 or a.shape[1] != 2 or len(a) < 1 or not np.isfinite(a).all():
                raise ModelError(f"{label}: a stored path must be a finite (p, 2) array")
            paths.append(a)
        arcs = []
        for a in d.get("arcs", []):
            a = np.array(a, dtype=np.float64)
            if a.shape != (5,) or not np.isfinite(a).all() or a[2] <= 0 or not (0 < a[4] <= 2 * math.pi):
                raise ModelError(f"{label}: a stored arc must be finite (cx, cy, R > 0, start, 0 < span <= 2 pi)")
            arcs.append(tuple(a.tolist()))
        if not paths and not arcs:
            raise ModelError(f"{label}: no paths")
        tol = d.get("tolerance", REL_DEFLECTION)
        obj._init_paths(paths, arcs, bool(d.get("straight", False)), float(tol))
        return obj

    def describe(self) -> str:
        kind = "point" if self.is_point else f"{'straight' if self.straight else 'curved'} curve"
        law = "" if self.law is None else f", law {self.law.describe()}"
        return f"{self.name or 'source'}: {kind} -> {np.round(self.composition, 6).tolist()}{law}"

    def __repr__(self) -> str:
        return f"Source({self.describe()})"


def _is_numeric(obj: Any) -> bool:
    if isinstance(obj, np.ndarray):
        return obj.dtype.kind in "iuf"
    if isinstance(obj, (list, tuple)):
        return all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) for v in obj)
    return False
