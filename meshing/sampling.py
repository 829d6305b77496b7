"""Sample points of quadrants and cells, and the d_max of paper eq. (2)-(3), vectorised.

Density (what the builder samples, ``n = samples_per_side``):

- a quadrant of side ``s``: the ``n x n`` regular grid including its four corners and the points on its
  sides, spacing ``h = s / (n - 1)``. Every point of the quadrant is within ``h / sqrt(2)`` of a sample.
- a cell of a cut quadrant: the same grid restricted to the *closed* cell polygon
  (``shapely.intersects_xy``, so grid points on the box sides and on the cell ring count), plus every
  vertex of the cell's rings. With ``crossings=True`` (certified mode) also the points where the cell's
  rings cross the grid lines: then every grid square that meets the cell holds a sample of the cell,
  so every point of the cell is within ``h * sqrt(2)`` of a sample.
"""

from __future__ import annotations

import functools
import math
from typing import Sequence

import numpy as np
import shapely
from numpy.typing import NDArray

__all__ = [
    "grid_unit",
    "quadrant_samples",
    "cell_samples",
    "cells_samples",
    "cells_samples_flat",
    "segment_dmax",
    "quadrant_cover_radius",
    "cell_cover_radius",
]


def grid_unit(n: int) -> NDArray[np.float64]:
    """``(n * n, 2)`` the sample grid of the unit square, x fastest, corners and sides included.

    Read-only and shared: built once per ``n`` (every cell of the quadtree asks for it; building it took
    10 ms of the paper example's 114 ms quadtree)."""
    return _grid_unit(int(n))


@functools.lru_cache(maxsize=32)
def _grid_unit(n: int) -> NDArray[np.float64]:
    t = np.linspace(0.0, 1.0, n)
    gx, gy = np.meshgrid(t, t, indexing="xy")
    out = np.stack([gx.ravel(), gy.ravel()], axis=1)
    out.setflags(write=False)
    return out


def quadrant_samples(lo: NDArray[np.float64], side: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """Samples of ``m`` quadrants: ``lo`` ``(m, 2)`` lower-left corners, ``side`` ``(m,)``.

    Returns ``(m, n * n, 2)``.
    """
    u = grid_unit(n)
    m = lo.shape[0]
    # side * u + lo, computed on (m, 2 n^2) rows (broadcasting over a trailing axis of 2 is slow)
    sides = np.broadcast_to(np.asarray(side, dtype=np.float64), (m,)).reshape(m, 1)
    out = np.multiply(sides, u.reshape(1, -1)).reshape(m, n * n, 2)
    out[:, :, 0] += lo[:, 0, None]
    out[:, :, 1] += lo[:, 1, None]
    return out


def quadrant_cover_radius(side: NDArray[np.float64] | float, n: int) -> NDArray[np.float64] | float:
    """Largest distance from a point of a quadrant to its nearest sample: ``h / sqrt(2)``."""
    return np.asarray(side) / (n - 1) / math.sqrt(2.0)


def cell_cover_radius(side: NDArray[np.float64] | float, n: int) -> NDArray[np.float64] | float:
    """Covering radius of the certified cell samples: ``h * sqrt(2)`` (one grid square's diagonal)."""
    return np.asarray(side) / (n - 1) * math.sqrt(2.0)


def _ring_grid_crossings(ring: NDArray[np.float64], box: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """Points where the closed polyline ``ring`` ``(p, 2)`` crosses the ``n`` vertical and ``n``
    horizontal grid lines of ``box``."""
    a = ring
    b = np.roll(ring, -1, axis=0)
    out = []
    for k, (c0, c1) in enumerate(((box[0], box[2]), (box[1], box[3]))):
        lines = np.linspace(c0, c1, n)
        lo = np.minimum(a[:, k], b[:, k])
        hi = np.maximum(a[:, k], b[:, k])
        d = b[:, k] - a[:, k]
        ii, jj = np.nonzero((lines[None, :] >= lo[:, None]) & (lines[None, :] <= hi[:, None]) & (d[:, None] != 0))
        if ii.size:
            t = (lines[jj] - a[ii, k]) / d[ii]
            out.append(a[ii] + t[:, None] * (b[ii] - a[ii]))
    return np.vstack(out) if out else np.zeros((0, 2))


def cell_samples(
    rings: Sequence[NDArray[np.float64]], box: NDArray[np.float64], n: int, *, crossings: bool = False
) -> NDArray[np.float64]:
    """Samples ``(p, 2)`` of one cell (``rings``: exterior first) of the quadrant ``box`` ``[x0, y0, x1, y1]``.

    The grid of :func:`quadrant_samples` restricted to the closed cell polygon, then the ring vertices,
    then (``crossings``) the ring/grid-line crossings. Deterministic order.
    """
    poly = shapely.Polygon(rings[0], [r for r in rings[1:]])
    g = box[:2] + (box[2] - box[0]) * grid_unit(n)
    keep = shapely.intersects_xy(poly, g[:, 0], g[:, 1])
    parts = [g[keep]] + [np.asarray(r, dtype=np.float64) for r in rings]
    if crossings:
        parts += [_ring_grid_crossings(np.asarray(r, dtype=np.float64), box, n) for r in rings]
    return np.vstack(parts)


def cells_samples(
    rings: Sequence[Sequence[NDArray[np.float64]]], boxes: NDArray[np.float64], n: int, *, crossings: bool = False
) -> list[NDArray[np.float64]]:
    """:func:`cell_samples` of many cells: ``rings[j]`` the rings of cell ``j`` (exterior first), ``boxes``
    ``(c, 4)`` its quadrant. The same arrays bit for bit, from one grid computation and one shapely
    predicate call for all cells (the polygons of the hole-free cells made in one call too): measured
    on the paper example's 210 level-7 cells 3.9 -> 1.4 ms."""
    if not crossings:
        pts, sizes = cells_samples_flat(rings, boxes, n)
        return np.split(pts, np.cumsum(sizes)[:-1]) if len(sizes) else []
    c = len(rings)
    if c == 0:
        return []
    b = np.asarray(boxes, dtype=np.float64).reshape(c, 4)
    g = b[:, None, :2] + (b[:, 2] - b[:, 0])[:, None, None] * grid_unit(n)[None]  # (c, n n, 2)
    polys = np.empty(c, dtype=object)
    plain = [j for j in range(c) if len(rings[j]) == 1]
    if plain:
        shells = [np.asarray(rings[j][0], dtype=np.float64) for j in plain]
        idx = np.repeat(np.arange(len(plain)), [len(r) for r in shells])
        polys[plain] = shapely.polygons(shapely.linearrings(np.concatenate(shells, axis=0), indices=idx))
    for j in range(c):
        if len(rings[j]) != 1:
            polys[j] = shapely.Polygon(rings[j][0], [r for r in rings[j][1:]])
    keep = shapely.intersects_xy(polys[:, None], g[:, :, 0], g[:, :, 1])  # (c, n n)
    out = []
    for j in range(c):
        parts = [g[j][keep[j]]] + [np.asarray(r, dtype=np.float64) for r in rings[j]]
        if crossings:
            parts += [_ring_grid_crossings(np.asarray(r, dtype=np.float64), b[j], n) for r in rings[j]]
        out.append(np.vstack(parts))
    return out


def cells_samples_flat(
    rings: Sequence[Sequence[NDArray[np.float64]]], boxes: NDArray[np.float64], n: int, *, crossings: bool = False
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """:func:`cells_samples` as one array: the samples of all cells ``(N, 2)``, cell after cell, and
    the number of each cell's samples ``(c,)``; the same points bit for bit, placed by one scatter
    instead of one ``vstack`` per cell (turbine blade, 2.9k cells a mesh: 8 ms of the 28 ms). With
    ``crossings`` the per-cell :func:`cells_samples`, concatenated."""
    c = len(rings)
    if c == 0:
        return np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
    if crossings:
        parts = cells_samples(rings, boxes, n, crossings=True)
        return np.vstack(parts), np.array([len(p) for p in parts], dtype=np.int64)
    b = np.asarray(boxes, dtype=np.float64).reshape(c, 4)
    g = b[:, None, :2] + (b[:, 2] - b[:, 0])[:, None, None] * grid_unit(n)[None]  # (c, n n, 2)
    n_rings = np.array([len(r) for r in rings], dtype=np.int64)
    flat = [np.asarray(r, dtype=np.float64) for rs in rings for r in rs]
    ring_len = np.array([len(r) for r in flat], dtype=np.int64)
    plain = np.flatnonzero(n_rings == 1)
    polys = np.empty(c, dtype=object)
    if len(plain):
        first_ring = np.cumsum(n_rings) - n_rings
        shells = [flat[i] for i in first_ring[plain].tolist()]
        idx = np.repeat(np.arange(len(plain)), ring_len[first_ring[plain]])
        polys[plain] = shapely.polygons(shapely.linearrings(np.concatenate(shells, axis=0), indices=idx))
    for j in np.flatnonzero(n_rings != 1).tolist():
        polys[j] = shapely.Polygon(rings[j][0], [r for r in rings[j][1:]])
    # (prepared: GEOS answers each polygon's n n points from one index of its rings, the same answers;
    # turbine blade, 1.3k level-8 cells: 4.4 -> 2.7 ms with the preparation)
    shapely.prepare(polys)
    keep = shapely.intersects_xy(polys[:, None], g[:, :, 0], g[:, :, 1])  # (c, n n)
    n_grid = keep.sum(axis=1)
    n_vert = np.add.reduceat(ring_len, np.cumsum(n_rings) - n_rings)  # every cell has a ring
    sizes = n_grid + n_vert
    start = np.cumsum(sizes) - sizes
    total = int(sizes.sum())
    n_g = int(n_grid.sum())
    gpos = np.repeat(start - (np.cumsum(n_grid) - n_grid), n_grid) + np.arange(n_g)
    verts = np.concatenate(flat, axis=0)
    vpos = np.repeat(start + n_grid - (np.cumsum(n_vert) - n_vert), n_vert) + np.arange(len(verts))
    # (the kept grid points, then the vertices, put in place by one row gather: numpy's 2-D boolean and
    # fancy indexing are several times slower than compress / take; the same rows)
    src = np.empty(total, dtype=np.int64)
    src[gpos] = np.arange(n_g)
    src[vpos] = n_g + np.arange(len(verts))
    both = np.concatenate([g.reshape(-1, 2).compress(keep.reshape(-1), axis=0), verts], axis=0)
    return both.take(src, axis=0), sizes


def _pair_sq(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """``a``, ``b`` ``(g, p, k)`` -> ``(g, p)`` squared distances ``sum_k (a - b)**2``, always through the
    same einsum (one summation order for every caller, so the values compare bit for bit)."""
    d = a - b
    return np.einsum("gpk,gpk->gp", d, d)


def _dmax_sq_pairs(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``v`` ``(g, s, k)`` -> ``(g,)`` max over all pairs of the squared distance (every pair computed)."""
    g, s, k = v.shape
    best = np.zeros(g)
    chunk = max(1, int(4_000_000 // max(1, s * s * k)))
    for c0 in range(0, g, chunk):
        w = v[c0 : c0 + chunk]
        b = best[c0 : c0 + chunk]
        for i in range(s - 1):
            np.maximum(b, _pair_sq(w[:, i + 1 :, :], w[:, i : i + 1, :]).max(axis=1), out=b)
    return best


def _dmax_block(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``v`` ``(g, s, k)`` -> ``(g,)`` max over pairs of ||v_i - v_j|| (eq. 3).

    Exact (the largest of the computed pair distances, bit for bit) without computing every pair where
    possible: the squared diagonal of the per-group bounding box, ``U = sum_k (max_k - min_k)**2``, is
    at least every computed pair value (rounding is monotone), and the pair of the extreme points along
    the widest axis attains ``U`` in the common case (compositions on a line, e.g. two materials). Groups
    where it does not are done pair by pair.
    """
    g, s, k = v.shape
    if s < 2 or g == 0:
        return np.zeros(g)
    # per coordinate: reducing (g, s) strided views is several times faster than v.min(axis=1)
    lo = np.stack([v[:, :, c].min(axis=1) for c in range(k)], axis=1)
    hi = np.stack([v[:, :, c].max(axis=1) for c in range(k)], axis=1)
    upper = _pair_sq(hi[:, None, :], lo[:, None, :])[:, 0]
    axis = np.argmax(hi - lo, axis=1)
    rows = np.arange(g)
    col = v[rows, :, axis]  # (g, s) the widest coordinate
    a = v[rows, np.argmin(col, axis=1)]
    b = v[rows, np.argmax(col, axis=1)]
    out = _pair_sq(b[:, None, :], a[:, None, :])[:, 0]
    rest = np.flatnonzero(~(out == upper))  # also NaN rows
    if rest.size:
        out[rest] = _dmax_sq_reaching(v[rest], lo[rest], hi[rest], out[rest])
    return np.sqrt(out)


def _dmax_sq_reaching(v: NDArray[np.float64], lo: NDArray[np.float64], hi: NDArray[np.float64],
                      low: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`_dmax_sq_pairs` of ``v`` ``(g, s, k)`` (the same value, bit for bit) from the pairs of the
    points that may attain it: ``lo``, ``hi`` ``(g, k)`` are the groups' coordinate bounds and ``low``
    ``(g,)`` a computed pair value of each group. No pair value of point ``i`` exceeds its reach
    ``sum_k max(v_ik - lo_k, hi_k - v_ik)**2`` (rounding is monotone), so a point whose reach is below
    ``low`` (with a margin of 1e-9 for the summation order) is in no pair that attains the maximum; the
    pairs of the others are computed as :func:`_dmax_sq_pairs` computes them. Groups with a NaN go pair
    by pair. On the paper example's quadrants (25 samples, 3 materials) 3.4 points of 25 reach on average."""
    g, s, _ = v.shape
    far = np.maximum(v - lo[:, None, :], hi[:, None, :] - v)
    reach = np.einsum("gpk,gpk->gp", far, far)
    keep = reach >= low[:, None] * (1.0 - 1e-9)
    count = keep.sum(axis=1)
    ok = np.isfinite(reach).all(axis=1) & np.isfinite(low) & (count >= 2)  # (two reach always: low's pair)
    out = np.empty(g)
    bad = np.flatnonzero(~ok)
    if bad.size:
        out[bad] = _dmax_sq_pairs(v[bad])
    # the reaching points first (in their order), then copies of the first one (pairs already counted,
    # or zero), in buckets of up to 4, 8, 16, ... points
    order = np.argsort(~keep, axis=1, kind="stable")
    top = 2
    while True:
        grp = np.flatnonzero(ok & (count <= top) & (count > top // 2 if top > 2 else True))
        if grp.size:
            idx = order[grp, :top] if top <= s else order[grp]
            idx = np.where(np.arange(idx.shape[1])[None, :] < count[grp, None], idx, idx[:, :1])
            out[grp] = _dmax_sq_pairs(v[grp[:, None], idx])
        if top >= s:
            break
        top *= 2
    return out


def segment_dmax(values: NDArray[np.float64], offsets: NDArray[np.int64]) -> NDArray[np.float64]:
    """d_max of consecutive groups of rows: ``values`` ``(N, k)``, group ``i`` is
    ``values[offsets[i]:offsets[i + 1]]``. Returns ``(m,)``; a group of fewer than two rows has 0.

    Groups are batched by size class (one numpy block per class of :data:`_SIZE_CLASSES`, a group
    padded to its class's size with copies of its last row), so the cost is vectorised. Copies change
    no bit of :func:`_dmax_block`: the coordinate bounds are the same, ``argmin`` / ``argmax`` return
    the first occurrence (an original row), and the pairs they add are pairs already counted (the same
    subtraction up to its sign, squared) or zero. The cells of one quadtree level have a hundred and
    more distinct sample counts (turbine blade: 218 in 11 calls): one block each cost 10.4 ms a mesh,
    size classes 4.7 ms.
    """
    offsets = np.asarray(offsets, dtype=np.int64)
    m = offsets.size - 1
    out = np.zeros(m)
    if m == 0:
        return out
    sizes = np.diff(offsets)
    cls = np.searchsorted(_SIZE_CLASSES, sizes)  # the smallest class >= the size
    for c in np.unique(cls[sizes >= 2]):
        if c >= len(_SIZE_CLASSES):  # beyond the classes: one block per size
            big = np.flatnonzero((cls == c) & (sizes >= 2))
            for s in np.unique(sizes[big]):
                idx = big[sizes[big] == s]
                out[idx] = _dmax_block(values[offsets[idx][:, None] + np.arange(s)[None, :]])
            continue
        idx = np.flatnonzero((cls == c) & (sizes >= 2))
        width = int(_SIZE_CLASSES[c])
        rows = offsets[idx][:, None] + np.minimum(np.arange(width)[None, :], sizes[idx][:, None] - 1)
        out[idx] = _dmax_block(values[rows])
    return out


_SIZE_CLASSES = np.array([2, 4, 8, 16, 32, 64, 128, 256], dtype=np.int64)
"""Group sizes of :func:`segment_dmax`'s blocks (powers of two: fewer blocks paid better than less
padding, turbine blade 4.7 ms against 5.6 ms with half steps and 7.0 ms with quarter steps)."""
