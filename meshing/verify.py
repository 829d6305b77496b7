"""Independent checks of a finished mesh: conformity and material fidelity.

These are the checks the tests assert and the ``--report`` prints (``conforming``,
``max_element_variation``). They look only at the mesh and, for fidelity, at the model's compositions,
sampled far more densely than the quadtree builder did.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from hetcad.errors import MeshingError
from meshing.mesh import Mesh
from meshing.protocol import MeshableModel
from meshing.variation import variation_values

__all__ = ["conformity_problems", "element_edges", "element_variation", "lattice_barycentric", "lattice_variation",
           "lattice_weights", "weighted_points", "LATTICE_CHUNK", "LATTICE_POINTS_CHUNK"]


def element_edges(
    mesh: Mesh, with_mid: bool = False
) -> tuple[NDArray[np.int64], ...]:
    """All corner-to-corner element edges.

    Returns ``edges`` ``(e, 2)`` (node pairs, in element orientation) and ``owner`` ``(e, 2)`` rows
    (element index, local edge index); with ``with_mid`` also ``mid`` ``(e,)``, the mid-side node of each
    edge of a 6-node triangle (``-1`` for edges of linear elements).
    """
    edges, owner, mids = [], [], []
    offset = 0
    for b in mesh.blocks:
        c = b.corners
        nc = c.shape[1]
        for j in range(nc):
            edges.append(np.column_stack([c[:, j], c[:, (j + 1) % nc]]))
            owner.append(np.column_stack([offset + np.arange(b.n_elements), np.full(b.n_elements, j)]))
            mids.append(b.nodes[:, 3 + j] if b.kind == "triangle6" else np.full(b.n_elements, -1))
        offset += b.n_elements
    if not edges:
        empty = np.zeros((0, 2), np.int64)
        return (empty, empty, np.zeros(0, np.int64)) if with_mid else (empty, empty)
    out = (np.vstack(edges).astype(np.int64), np.vstack(owner).astype(np.int64))
    return out + (np.concatenate(mids).astype(np.int64),) if with_mid else out


def conformity_problems(mesh: Mesh, tol: float | None = None, limit: int = 10) -> list[str]:
    """Everything that makes ``mesh`` non-conforming; an empty list means conforming.

    Checks: every element counter-clockwise with positive area; no two nodes closer than ``tol``; every
    edge used by at most two elements, in opposite directions when two; no node strictly inside another
    element's edge. ``tol`` defaults to 1e-9 of the mesh's bounding size.
    """
    problems: list[str] = []
    pts = mesh.points
    if mesh.n_elements == 0:
        return ["mesh has no elements"]
    size = float(np.ptp(pts, axis=0).max()) or 1.0
    tol = 1e-9 * size if tol is None else tol
    areas = mesh.areas()
    bad = np.flatnonzero(areas <= 0.0)
    for e in bad[:limit]:
        problems.append(f"element {e} is not counter-clockwise or has zero area ({areas[e]:.3g})")
    pairs = cKDTree(pts).query_pairs(tol, output_type="ndarray")
    for i, j in pairs[:limit]:
        problems.append(f"nodes {i} and {j} coincide (closer than {tol:.3g})")
    edges, owner, mid = element_edges(mesh, with_mid=True)
    key = np.sort(edges, axis=1)
    uniq, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    # the mid-side node of each unique edge (6-node triangles): both users must agree on it
    uniq_mid = np.full(len(uniq), -1, dtype=np.int64)
    has_mid = mid >= 0
    uniq_mid[inverse[has_mid]] = mid[has_mid]
    disagree = has_mid & (uniq_mid[inverse] != mid)
    for e in np.flatnonzero(disagree)[:limit]:
        problems.append(f"edge {tuple(edges[e])} has two different mid-side nodes")
    for u in np.flatnonzero(counts > 2)[:limit]:
        problems.append(f"edge {tuple(uniq[u])} is shared by {counts[u]} elements")
    # two users of an edge must traverse it in opposite directions
    twice = np.flatnonzero(counts[inverse] == 2)
    if twice.size:
        order = np.argsort(inverse[twice], kind="stable")
        t = twice[order].reshape(-1, 2)
        same = np.all(edges[t[:, 0]] == edges[t[:, 1]], axis=1)
        for a, _ in t[same][:limit]:
            problems.append(f"edge {tuple(edges[a])} is used twice in the same direction (overlap)")
    # hanging nodes: a node strictly inside an edge
    a, b = pts[uniq[:, 0]], pts[uniq[:, 1]]
    mid, half = 0.5 * (a + b), 0.5 * np.linalg.norm(b - a, axis=1)
    tree = cKDTree(pts)
    near = tree.query_ball_point(mid, half * (1 - 1e-12))
    for ei, cand in enumerate(near):
        if not cand:
            continue
        own = (uniq[ei, 0], uniq[ei, 1], uniq_mid[ei])
        cand = np.asarray([c for c in cand if c not in own], dtype=np.int64)
        if cand.size == 0:
            continue
        d = b[ei] - a[ei]
        length = np.linalg.norm(d)
        rel = pts[cand] - a[ei]
        t = rel @ d / (length * length)
        dist = np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]) / length
        inside = (t > 1e-9) & (t < 1 - 1e-9) & (dist <= max(tol, 1e-9 * length))
        for c in cand[inside][:1]:
            problems.append(f"node {c} lies inside edge {tuple(uniq[ei])} (hanging node)")
            if len(problems) >= 4 * limit:
                return problems
    return problems


def lattice_barycentric(order: int) -> NDArray[np.float64]:
    """``(p, 3)`` barycentric coordinates of the triangular lattice of ``order`` (corners included):
    ``(order + 1)(order + 2) / 2`` points."""
    pts = [(i / order, j / order, (order - i - j) / order)
           for i in range(order + 1) for j in range(order + 1 - i)]
    return np.asarray(pts, dtype=np.float64)


def weighted_points(weights: NDArray[np.float64], corners: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(m, p, 2)`` the points ``sum_c weights[p, c] * corners[m, c]`` (``weights`` ``(p, c)``, ``corners``
    ``(m, c, 2)``): ``np.einsum("pc,mcd->mpd", weights, corners)`` bit for bit (the same products summed
    in the same order, c = 0, 1, ...), 10-15x faster (einsum's strided loop over that layout costs
    2.3 ms for 2000 triangles x 28 points)."""
    W = np.asarray(weights, dtype=np.float64)
    X = np.asarray(corners, dtype=np.float64)
    m, nc = X.shape[0], X.shape[1]
    if m == 0 or nc == 0:
        return np.einsum("pc,mcd->mpd", W, X)
    Xt = np.ascontiguousarray(X.transpose(1, 2, 0))  # (c, 2, m)
    acc = W[:, 0, None, None] * Xt[0]  # (p, 2, m)
    acc += 0.0  # einsum starts its sums at +0.0 (-0.0 + 0.0 is +0.0; nothing else changes)
    for c in range(1, nc):
        acc += W[:, c, None, None] * Xt[c]
    return np.ascontiguousarray(acc.transpose(2, 0, 1))


def lattice_weights(n_corners: int, order: int = 6) -> NDArray[np.float64]:
    """``(p, n_corners)`` the sample weights of an element: the triangular lattice of ``order``
    (:func:`lattice_barycentric`, 28 points for 6) for 3 corners, the ``(order + 1)^2`` bilinear grid for 4."""
    if n_corners == 3:
        return lattice_barycentric(order)
    if n_corners != 4:
        raise MeshingError(f"lattice_weights: elements have 3 or 4 corners, got {n_corners}")
    s = np.linspace(0.0, 1.0, order + 1)
    u, v = [a.ravel() for a in np.meshgrid(s, s)]
    return np.column_stack([(1 - u) * (1 - v), u * (1 - v), u * v, (1 - u) * v])


LATTICE_CHUNK = 64
"""Elements per block of the pairwise distances in :func:`lattice_variation` (the (block, p, p)
temporaries stay in the cache: measured 13 ms for 5000 triangles against 25-270 ms in one block; 1500
triangles of 28 points: 6.5 ms in blocks of 256, 3.2 ms in blocks of 64 with the products doubled and
subtracted in place, 3.4-3.7 ms in blocks of 32 or 16)."""

LATTICE_EXPLICIT_BELOW = 1e-10
"""An element whose largest squared distance ``|a|^2 + |b|^2 - 2 a.b`` is at most this times its values'
largest squared norm is measured again by the explicit differences: the expansion's absolute error is
a few ulp of ``|a|^2``, so the variation's relative error is about ``eps |a|^2 / d^2``: below 1e-6 above
this threshold (a variation of ``1e-5 |a|``), all rounding near 0 (measured before: a uniform element
reported 1.5e-8 instead of 0)."""

LATTICE_POINTS_CHUNK = 4096
"""Elements per call of the values in :func:`lattice_variation` (bounds the memory of large meshes; the
values of a point do not depend on the other points of the call)."""


def lattice_variation(
    model: MeshableModel, P: NDArray[np.float64], E: NDArray[np.int64], reg: NDArray[np.int64], *,
    order: int = 6, bound: NDArray[np.float64] | float | None = None,
    values: Callable[[NDArray[np.float64], NDArray[np.int64]], NDArray[np.float64]] | None = None,
    points_chunk: int = LATTICE_POINTS_CHUNK,
) -> NDArray[np.float64]:
    """``(m,)`` d_max of the elements ``E`` ``(m, 3)`` or ``(m, 4)`` (node ids into ``P`` ``(n, 2)``,
    regions ``reg`` ``(m,)``) on the lattice of ``order`` (:func:`lattice_weights`: 28 points on a
    triangle, 49 on a quad), each point evaluated with its element's region: the measure of the
    guarantee, used by the mesher's refinement (zone and ``triangulation="delaunay"``), the delaunay
    smoothing's check and :func:`element_variation`, so all of them agree bit for bit.

    ``values(points (n, 2), regions (n,)) -> (n, q)``: what d_max is measured on (default
    :func:`meshing.variation.variation_values` of the model's compositions; the zone passes its
    deduplicating :class:`meshing.pointmemo.PointEvaluator`; an object with an ``element_values`` method
    is given the elements too, :meth:`meshing.pointmemo.PointEvaluator.element_values`, the same bits).

    d_max is the largest ``|a|^2 + |b|^2 - 2 a.b`` over pairs of an element's values (clipped at 0,
    square root), in blocks of :data:`LATTICE_CHUNK` elements (the values in calls of ``points_chunk``
    elements). With ``bound`` (scalar or ``(m,)``), an
    element whose values' ranges give ``sum_k range_k^2 <= bound^2`` (an upper bound of every distance
    between two of its values) gets ``sqrt`` of that instead of its d_max, without the pairwise
    distances (for two materials, compositions summing to 1, the two are equal): for callers that
    compare with ``bound`` only.
    """
    E = np.asarray(E, dtype=np.int64)
    m = len(E)
    if m == 0:
        return np.zeros(0)
    W = lattice_weights(E.shape[1], order)
    p = len(W)
    reg = np.asarray(reg, dtype=np.int64).reshape(-1)
    if values is None:
        def values(pts: NDArray[np.float64], rg: NDArray[np.int64]) -> NDArray[np.float64]:
            return np.asarray(variation_values(model, model.compositions(pts, rg)), dtype=np.float64)
    bnd2 = None if bound is None else np.broadcast_to(np.asarray(bound, dtype=np.float64), (m,)) ** 2
    out = np.full(m, np.nan)
    step = max(int(points_chunk), 1)
    for b0 in range(0, m, step):
        b1 = min(b0 + step, m)
        pts = weighted_points(W, P[E[b0:b1]])
        by_elements = getattr(values, "element_values", None)  # PointEvaluator: the same bits, faster
        if by_elements is not None:
            comp = by_elements(pts, E[b0:b1], reg[b0:b1], W)
        else:
            comp = values(pts.reshape(-1, 2), np.repeat(reg[b0:b1], p)).reshape(b1 - b0, p, -1)
        todo = np.arange(b1 - b0)
        if bnd2 is not None:
            # the ranges over the p values, reduced along contiguous rows (3x faster than along axis 1)
            ct = np.ascontiguousarray(comp.transpose(0, 2, 1))
            rng = ct.max(axis=2) - ct.min(axis=2)
            ub = np.einsum("mk,mk->m", rng, rng)
            ok = ub <= bnd2[b0:b1]
            out[b0:b1][ok] = ub[ok]
            todo = np.flatnonzero(~ok)
        for lo in range(0, len(todo), LATTICE_CHUNK):
            sel = todo[lo:lo + LATTICE_CHUNK]
            c = comp[sel]
            sq = np.einsum("mpk,mpk->mp", c, c)
            g = np.matmul(c, c.transpose(0, 2, 1))
            g *= 2.0  # exact: the same bits as 2.0 * g
            d2 = sq[:, :, None] + sq[:, None, :]
            d2 -= g  # (sq_i + sq_j) - 2 g_ij, as written out in one expression
            dm = d2.reshape(len(sel), -1).max(axis=1)
            # where the largest squared distance is tiny against the values' squared norms, the
            # expansion above has lost its digits (absolute error ~ eps |a|^2): those elements get the
            # explicit differences (exact to rounding; far below any alpha, so no refinement decision
            # changes, only what a report shows: 0 for a uniform element instead of ~1e-8 noise)
            small = np.flatnonzero(dm <= LATTICE_EXPLICIT_BELOW * sq.max(axis=1))
            if len(small):
                cs = c[small]
                flat = np.all(cs == cs[:, :1, :], axis=(1, 2))  # one value: 0 without the pairs
                dm[small[flat]] = 0.0
                small, cs = small[~flat], cs[~flat]
            if len(small):
                diff = cs[:, :, None, :] - cs[:, None, :, :]
                dm[small] = np.einsum("mijk,mijk->mij", diff, diff).reshape(len(small), -1).max(axis=1)
            out[b0 + sel] = dm
    return np.sqrt(np.maximum(out, 0.0))


def element_variation(mesh: Mesh, model: MeshableModel, order: int = 6,
                      chunk: int = LATTICE_POINTS_CHUNK) -> NDArray[np.float64]:
    """``(m,)`` the composition variation d_max of every element (eq. 2-3 of the paper), measured on
    a dense lattice inside the element (``order`` 6: 28 points on a triangle, 49 on a quad), each point
    evaluated with the element's own region (compositions may jump across interfaces): the mesher's own
    measure, :func:`lattice_variation`. For a model wrapped by
    :func:`meshing.variation.with_variation` the variation is measured on the metric's values (what
    alpha bounds there)."""
    out = np.zeros(mesh.n_elements)
    offs = mesh.block_offsets
    for bi, blk in enumerate(mesh.blocks):
        out[offs[bi]: offs[bi + 1]] = lattice_variation(
            model, mesh.points, blk.corners, mesh.element_region[offs[bi]: offs[bi + 1]], order=order,
            points_chunk=chunk)
    return out
