"""The k-d tree and candidate-grid paths of polyline distances (features/sources.py, ``_PolylineIndex``,
``_CellGrid``): sites on long segments, the certification tests, and equality with brute force (bit for
bit) and with independent references."""

from __future__ import annotations

import math

import build123d as bd
import numpy as np
import pytest
import shapely

import features.sources as _fs
from features.sources import (
    _KS,
    _CellGrid,
    Source,
    _brute_sq,
    _cand_sq,
    _PolylineIndex,
    arc_distances,
    arc_polyline,
    polyline_distances,
)


def _blade_like_spline() -> bd.Edge:
    """A periodic B-spline through points of a slender ellipse (aspect 8): tight curvature at the two
    ends, nearly flat sides, so the discretisation has segments of very different lengths (as on the
    turbine blade's profiles)."""
    u = np.linspace(0.0, 2.0 * math.pi, 40, endpoint=False)
    pts = np.c_[4.0 * np.cos(u), 0.5 * np.sin(u) + 0.1 * np.cos(2 * u)]
    return bd.Edge.make_spline([bd.Vector(float(x), float(y), 0.0) for x, y in pts], periodic=True)


def _s_curve() -> bd.Edge:
    return bd.Spline((0, 0), (1, 1), (2, -1), (3, 0.5), (4, 0))


def _query_points(vertices: np.ndarray, size: float, seed: int) -> np.ndarray:
    """Points ``(n, 2)``: uniform far and wide, Gaussian clouds hugging the curve at several scales,
    the vertices themselves, and points a hair off them."""
    rng = np.random.default_rng(seed)
    lo, hi = vertices.min(axis=0) - size, vertices.max(axis=0) + size
    near = []
    for sigma in (1e-4, 1e-2, 0.1, 0.5):
        base = vertices[rng.integers(0, len(vertices), 1500)]
        near.append(base + rng.normal(0.0, sigma * size, base.shape))
    return np.concatenate(
        [rng.uniform(lo, hi, (3000, 2)), *near, vertices, vertices + 1e-9 * size]
    )


def _brute(points: np.ndarray, idx: _PolylineIndex) -> np.ndarray:
    return np.sqrt(_brute_sq(points, idx.A, idx.B))


@pytest.mark.parametrize("make, tol", [(_blade_like_spline, 1e-4), (_s_curve, None)])
def test_tree_equals_brute_force_and_shapely(make, tol) -> None:
    src = Source(make(), [1.0, 0.0], tolerance=tol)
    assert not src.arcs and len(src.paths) == 1 and len(src.paths[0]) > 100
    idx = _PolylineIndex(src.paths)
    v = src.paths[0]
    size = float(np.ptp(v, axis=0).max())
    pts = _query_points(v, size, 3)
    fast = idx.distances(pts)
    # same arithmetic on the same segments: equal bit for bit
    np.testing.assert_array_equal(fast, _brute(pts, idx))
    # the Source gives the same numbers
    np.testing.assert_array_equal(src.distances(pts), fast)
    # independent reference: GEOS
    ref = shapely.distance(shapely.points(pts), shapely.LineString(v))
    np.testing.assert_allclose(fast, ref, rtol=1e-12, atol=1e-14 * size)


def test_sites_lie_on_their_segments_and_pieces_are_short() -> None:
    src = Source(_blade_like_spline(), [1.0, 0.0], tolerance=1e-4)
    idx = _PolylineIndex(src.paths)
    idx.distances(np.zeros((1, 2)))  # builds the sites
    sites, adj = idx._sites, idx._site_adj
    assert sites is not None and adj is not None
    # the segment lengths vary a lot; the longest piece is much shorter than the longest segment
    assert idx.lengths.max() > 10.0 * idx.lengths.min()
    assert idx.h < 0.25 * idx.h_segments
    # the number of sites is bounded (at most ~ 8 pieces per segment on average, plus the vertices)
    assert len(sites) <= len(idx.V) + 9 * len(idx.A)
    # the vertices come first and are unchanged
    np.testing.assert_array_equal(sites[: len(idx.V)], idx.V)
    # every site lies on both of its segments (up to rounding)
    for col in (0, 1):
        s = adj[:, col]
        d = np.sqrt(_cand_sq(sites, idx.seg, s[:, None]))
        assert d.max() <= 1e-14 * float(np.abs(idx.V).max())
    # along every segment, consecutive sites (end points included) are at most h apart
    inner = np.arange(len(idx.V), len(sites))
    seg = adj[inner, 0]
    assert np.all(np.diff(seg) >= 0)
    for i in np.unique(seg):
        on = sites[inner[seg == i]]
        chain = np.concatenate([idx.A[i : i + 1], on, idx.B[i : i + 1]])
        gaps = np.sqrt((np.diff(chain, axis=0) ** 2).sum(axis=1))
        assert gaps.max() <= idx.h
    unsplit = np.setdiff1d(np.arange(len(idx.A)), seg)
    assert idx.lengths[unsplit].max() <= idx.h


def test_certified_rows_contain_the_nearest_segment() -> None:
    """The certification test: whenever a row passes at K sites, the true nearest segment (brute-force
    argmin) is among its candidates. Checked row by row on clouds hugging the curve."""
    src = Source(_blade_like_spline(), [1.0, 0.0], tolerance=1e-4)
    idx = _PolylineIndex(src.paths)
    idx.distances(np.zeros((1, 2)))
    v = src.paths[0]
    size = float(np.ptp(v, axis=0).max())
    pts = _query_points(v, size, 5)
    # brute-force argmin segment
    best = np.full(len(pts), np.inf)
    arg = np.zeros(len(pts), dtype=np.int64)
    for i in range(len(idx.A)):
        d = _cand_sq(pts, idx.seg, np.full((len(pts), 1), i))
        better = d < best
        best[better] = d[better]
        arg[better] = i
    passed_first = None
    for k in _KS:
        r, site = idx._tree.query(pts, k=k)
        cand = idx._site_adj[site].reshape(len(pts), -1)
        d2 = _cand_sq(pts, idx.seg, cand)
        rk = r[:, -1]
        ok = rk * rk > (d2 + 0.25 * idx.h * idx.h) * (1.0 + 1e-9) + 1e-300
        assert ok.any()
        contains = (cand == arg[:, None]).any(axis=1) | (d2 == best)
        assert contains[ok].all(), k
        np.testing.assert_array_equal(d2[ok], best[ok])
        if passed_first is None:
            passed_first = ok.mean()
    # local pieces: few rows need more than K sites (with the longest SEGMENT as h, most did)
    assert passed_first is not None and passed_first > 0.95
    r, site = idx._tree.query(pts, k=_KS[0])
    d2 = _cand_sq(pts, idx.seg, idx._site_adj[site].reshape(len(pts), -1))
    old_ok = r[:, -1] ** 2 > (d2 + 0.25 * idx.h_segments**2) * (1.0 + 1e-9)
    assert old_ok.mean() < passed_first


def test_arc_sources_and_arc_polylines() -> None:
    """Arcs: the analytic distance against a fine polyline (through the tree) and against GEOS; a wire
    of a B-spline and an arc gives the minimum of both parts."""
    arc = (0.3, -0.2, 1.5, 0.4, 2.5)
    tol = 1e-7
    poly = arc_polyline(arc, tol)
    assert len(poly) > 100
    idx = _PolylineIndex([poly])
    pts = _query_points(poly, 3.0, 9)
    pts = np.concatenate([pts, [[0.3, -0.2], [0.3 + 1e-6, -0.2]]])  # the centre of curvature
    fast = idx.distances(pts)
    np.testing.assert_array_equal(fast, _brute(pts, idx))
    exact = arc_distances(pts, arc)
    assert np.abs(fast - exact).max() <= 2 * tol
    np.testing.assert_array_equal(polyline_distances(pts, [poly]), fast)
    # a uniform polyline keeps its vertices as the only sites
    assert idx._sites is not None and len(idx._sites) == len(poly) and idx.h == idx.h_segments

    spline = bd.Spline((1.5, 0.0), (2.5, 1.0), (3.5, 0.0))
    circ = bd.CenterArc((0.0, 0.0), 1.5, 0.0, 120.0)
    both = Source(bd.Compound([spline, circ]), [1.0, 0.0])  # the ends do not meet: a compound
    assert len(both.arcs) == 1 and len(both.paths) == 1
    only_spline = Source(spline, [1.0, 0.0], tolerance=both.tolerance)
    only_arc = Source(circ, [1.0, 0.0])
    q = np.random.default_rng(4).uniform(-2, 4, (4000, 2))
    np.testing.assert_array_equal(
        both.distances(q), np.minimum(only_spline.distances(q), only_arc.distances(q))
    )


def test_several_paths_points_and_zero_length_segments() -> None:
    rng = np.random.default_rng(8)
    t = np.linspace(0.0, 1.0, 60) ** 3  # strongly non-uniform spacing
    a = np.c_[t, np.sin(3 * t)]
    b = np.c_[2.0 + np.cos(t * 6), 1.0 + t]
    b = np.insert(b, 10, b[10], axis=0)  # a repeated vertex: a zero-length segment
    paths = [a, np.array([[0.5, 0.5]]), b]
    idx = _PolylineIndex(paths)
    assert len(idx.A) > 32  # the tree path
    idx.distances(np.zeros((1, 2)))
    assert idx._sites is not None and len(idx._sites) > len(idx.V)  # the long segments were split
    pts = np.concatenate([rng.uniform(-1, 3, (5000, 2)), rng.normal([0.5, 0.5], 1e-3, (500, 2))])
    fast = idx.distances(pts)
    np.testing.assert_array_equal(fast, _brute(pts, idx))
    geos = shapely.distance(
        shapely.points(pts),
        shapely.GeometryCollection([shapely.LineString(a), shapely.Point(0.5, 0.5), shapely.LineString(b)]),
    )
    np.testing.assert_allclose(fast, geos, rtol=1e-12, atol=1e-15)
    # deterministic
    np.testing.assert_array_equal(_PolylineIndex(paths).distances(pts), fast)


def test_all_zero_length_segments() -> None:
    p = np.repeat([[1.0, 2.0]], 40, axis=0)
    idx = _PolylineIndex([p])
    pts = np.random.default_rng(0).uniform(0, 3, (100, 2))
    d = idx.distances(pts)
    np.testing.assert_array_equal(d, _brute(pts, idx))
    np.testing.assert_allclose(d, np.hypot(pts[:, 0] - 1.0, pts[:, 1] - 2.0), rtol=1e-15)


# ------------------------------------------------------------------------------ the candidate grid


def _argmin_segments(pts: np.ndarray, idx: _PolylineIndex) -> tuple[np.ndarray, np.ndarray]:
    """Brute force, segment by segment: the minimum squared distance ``(n,)`` and the set of segments
    ``(n, m)`` bool that attain it (ties)."""
    d = np.stack([_cand_sq(pts, idx.seg, np.full((len(pts), 1), i)) for i in range(len(idx.A))], axis=1)
    best = d.min(axis=1)
    return best, d == best[:, None]


@pytest.mark.parametrize("make, tol", [(_blade_like_spline, 1e-4), (_s_curve, None)])
def test_grid_equals_brute_force_cold_and_warm(make, tol) -> None:
    """The grid path (cells built on the way, then looked up) gives the brute force's bits, on points
    near and far, in one call and in many small calls, and whatever the order of the calls."""
    src = Source(make(), [1.0, 0.0], tolerance=tol)
    v = src.paths[0]
    size = float(np.ptp(v, axis=0).max())
    pts = _query_points(v, size, 11)
    far = np.random.default_rng(2).uniform(-20 * size, 20 * size, (500, 2))  # outside the grid
    pts = np.concatenate([pts, far])
    idx = _PolylineIndex(src.paths)
    ref = _brute(pts, idx)
    cold = idx.distances(pts)
    grid = idx._grid
    assert isinstance(grid, _CellGrid) and grid.enabled
    built = grid.table >= 0
    assert built.sum() > 100 and not grid.frozen  # the fast path was used
    np.testing.assert_array_equal(cold, ref)
    np.testing.assert_array_equal(idx.distances(pts), ref)  # warm: the same cells looked up
    # many small calls in another order, on a fresh index
    idx2 = _PolylineIndex(src.paths)
    perm = np.random.default_rng(3).permutation(len(pts))
    out = np.empty(len(pts))
    for s in range(0, len(pts), 97):
        out[perm[s : s + 97]] = idx2.distances(pts[perm[s : s + 97]])
    np.testing.assert_array_equal(out, ref)


def test_grid_cells_hold_the_nearest_segment_of_every_point() -> None:
    """For built cells: every point of the cell (random inside, its corners, points on its sides and
    a hair outside them, where the cell of a point is decided by rounding) has a brute-force nearest
    segment among the cell's candidates."""
    src = Source(_blade_like_spline(), [1.0, 0.0], tolerance=1e-4)
    idx = _PolylineIndex(src.paths)
    v = src.paths[0]
    rng = np.random.default_rng(7)
    first = v[rng.integers(0, len(v), 300)] + rng.normal(0.0, 0.3, (300, 2))
    idx.distances(first)
    idx.distances(first)  # the second point in each cell builds it
    g = idx._grid
    cells = np.flatnonzero(g.table >= 0)
    assert len(cells) >= 120
    cells = cells[rng.permutation(len(cells))[:120]]
    cy, cx = np.divmod(cells, g.nx)
    x0, y0 = g.x0 + cx * g.w, g.y0 + cy * g.w
    u = np.concatenate([rng.uniform(0, 1, (20, 2)), [[0, 0], [1, 0], [0, 1], [1, 1], [0.5, 0], [0, 0.5]]])
    u = np.concatenate([u, u * (1 + 1e-13) - 0.5e-13])
    pts = (np.stack([x0, y0], 1)[:, None, :] + g.w * u[None]).reshape(-1, 2)
    owner = np.repeat(cells, len(u))
    cell, valid = g._cells(pts)
    assert valid.all()
    best, ties = _argmin_segments(pts, idx)
    for j in range(len(pts)):
        slot = g.table[cell[j]]
        if slot < 0:
            continue
        cand = g._cand[slot & 15][:, slot >> 4]
        assert ties[j, cand].any(), (j, owner[j], cell[j])
    np.testing.assert_array_equal(idx.distances(pts), np.sqrt(best))


def test_grid_fallbacks_keep_the_bits(monkeypatch) -> None:
    """Cells that fail the certificate (few sites examined), coarse cells that fail theirs or hold too
    many candidates, cells with more candidates than the widest list, and grids coarsened by the cell
    cap all fall back to the tree or stay exact."""
    src = Source(_s_curve(), [1.0, 0.0])
    v = src.paths[0]
    pts = _query_points(v, 4.0, 13)
    ref = _brute(pts, _PolylineIndex(src.paths))
    cases = (
        {"_GRID_K": 2, "_GRID_COARSE_MAX": 1},  # certificates fail: the tree path
        {"_GRID_K": 2},  # coarse lists only
        {"_GRID_COARSE_MAX": 1},  # coarse lists fail: every cell from the tree
        {"_GRID_WIDTHS": (2,)},  # long lists: the tree path
        {"_GRID_MAX_CELLS": 64},  # coarse cells
        {"_GRID_COARSE": 1},  # coarse cells as fine as the cells
        {"_GRID_K": 2, "_GRID_COARSE_MAX": 1, "_GRID_FREEZE_AFTER": 16},  # most fail: no more builds
        {"_GRID_MIN_POINTS": 1},  # every cell asked for is built
    )
    for case in cases:
        with monkeypatch.context() as mp:
            for name, value in case.items():
                mp.setattr(_fs, name, value)
            idx = _PolylineIndex(src.paths)
            np.testing.assert_array_equal(idx.distances(pts), ref)
            np.testing.assert_array_equal(idx.distances(pts[::-1]), ref[::-1])
            g = idx._grid
            if "_GRID_K" in case and "_GRID_COARSE_MAX" in case or "_GRID_WIDTHS" in case:
                assert (g.table == -2).any()  # some cells went to the tree path
            if "_GRID_COARSE_MAX" in case and "_GRID_K" not in case:
                assert (g._ctable == -2).any() and (g.table >= 0).any()
            if "_GRID_K" in case and len(case) == 1:
                assert (g._ctable >= 0).any() and (g.table >= 0).any()
            if "_GRID_MAX_CELLS" in case:
                assert g.nx * g.ny <= 4 * 64
            if "_GRID_FREEZE_AFTER" in case:
                assert g.frozen and (g.table == -1).any()


def test_grid_on_the_turbine_blade_sources() -> None:
    """The example's two B-spline profiles (742 and 712 segments): grid == brute force on points in
    and around the coating, and the Source's distances are these."""
    from exload import example

    mod = example("turbine_blade", "sources_fast")
    graded = mod.model.region_functions[0]
    rng = np.random.default_rng(17)
    for src in graded.sources:
        assert len(src.paths) == 1 and len(src.paths[0]) > 500
        v = src.paths[0]
        idx = _PolylineIndex(src.paths)
        pts = np.concatenate([
            v[rng.integers(0, len(v), 4000)] + rng.normal(0.0, 0.4, (4000, 2)),
            v[rng.integers(0, len(v), 1000)] + rng.normal(0.0, 1e-4, (1000, 2)),
            rng.uniform(v.min(0) - 5, v.max(0) + 5, (1000, 2)),
        ])
        ref = _brute(pts, idx)
        np.testing.assert_array_equal(idx.distances(pts), ref)
        np.testing.assert_array_equal(src.distances(pts), ref)
        assert (idx._grid.table >= 0).sum() > 300 and not idx._grid.frozen


# ------------------------------------------------------------------ sampling fast paths (meshing/)
def _group_dmax(values: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Reference: every pair of every group, one group at a time (0 for groups of fewer than 2)."""
    out = np.zeros(len(offsets) - 1)
    for i in range(len(out)):
        v = values[offsets[i] : offsets[i + 1]]
        if len(v) < 2:
            continue
        iu, ju = np.triu_indices(len(v), 1)
        d = v[iu] - v[ju]
        out[i] = np.sqrt(np.einsum("pk,pk->p", d, d).max())
    return out


@pytest.mark.parametrize("k", [2, 3])
def test_segment_dmax_size_classes_equal_every_pair(k: int) -> None:
    """Groups padded to size classes with copies of their last row: the same d_max bit for bit as every
    pair of the group, for sizes 0 to past the largest class, with ties, NaN and two-material lines."""
    from meshing.sampling import _SIZE_CLASSES, segment_dmax

    rng = np.random.default_rng(21 + k)
    sizes = np.concatenate([np.arange(0, 70), rng.integers(0, 40, 300), [int(_SIZE_CLASSES[-1]) + 7, 300]])
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    n = int(offsets[-1])
    cases = [rng.random((n, k)), np.round(rng.random((n, k)), 1)]
    x = rng.random((n, 1))
    cases.append(np.concatenate([x, 1.0 - x] + [0.0 * x] * (k - 2), axis=1))  # on a line
    nan = rng.random((n, k))
    nan[offsets[5:-1:7] + 1] = np.nan  # second row of some groups (size >= 2 or the next group's first)
    cases.append(nan)
    for v in cases:
        got = segment_dmax(v, offsets)
        assert np.array_equal(got, _group_dmax(v, offsets), equal_nan=True)


def test_cells_samples_flat_equals_per_cell_samples() -> None:
    """The flat samples are the per-cell arrays of cell_samples, concatenated, with their sizes: cells
    cut from boxes (grid points on the cut and on the sides), convex cells, cells with holes; and with
    crossings."""
    from meshing.sampling import cell_samples, cells_samples, cells_samples_flat

    rng = np.random.default_rng(5)
    rings, boxes = [], []
    for k in range(200):
        lo = rng.random(2) * 50.0
        s = rng.random() * 2.0 + 0.05
        boxes.append([lo[0], lo[1], lo[0] + s, lo[1] + s])
        if k % 3 == 0:
            rings.append((np.array([[0, 0], [1, 0], [1, 0.5], [0.5, 1], [0, 1]]) * s + lo,))
        elif k % 3 == 1:
            a = np.sort(rng.random(rng.integers(3, 12)) * 2 * np.pi)
            rings.append(((0.5 + 0.45 * np.column_stack([np.cos(a), np.sin(a)])) * s + lo,))
        else:
            outer = np.array([[0, 0], [1, 0], [1, 1], [0, 1]]) * s + lo
            hole = np.array([[0.25, 0.25], [0.25, 0.75], [0.75, 0.75], [0.75, 0.25]]) * s + lo
            rings.append((outer, hole))
    boxes = np.array(boxes)
    for n in (3, 5):
        for crossings in (False, True):
            pts, sizes = cells_samples_flat(rings, boxes, n, crossings=crossings)
            want = [cell_samples(r, b, n, crossings=crossings) for r, b in zip(rings, boxes)]
            assert sizes.tolist() == [len(w) for w in want]
            assert pts.tobytes() == np.vstack(want).tobytes()
            lst = cells_samples(rings, boxes, n, crossings=crossings)
            assert [a.tobytes() for a in lst] == [w.tobytes() for w in want]
    pts, sizes = cells_samples_flat([], np.zeros((0, 4)), 5)
    assert pts.shape == (0, 2) and sizes.shape == (0,)


def test_full_circle_distances_skip_the_angle_test() -> None:
    """A full circle (span 2 pi) returns | |p - c| - R | directly: the same bits as the general arc
    formula (whose angle test always passes there), on random points, the centre, points on the
    circle and points at polar angles next to the start (where np.mod rounds to 2 pi)."""
    rng = np.random.default_rng(31)
    for arc in ((0.1, 0.1, 0.071, 0.0, 2 * math.pi), (25.0, -3.0, 12.0, 1.3, 2 * math.pi)):
        cx, cy, r, start, span = arc
        a = np.concatenate([rng.uniform(0, 2 * math.pi, 2000), start + np.array([0.0, 1e-17, -1e-17, -1e-12])])
        rad = np.concatenate([rng.uniform(0, 3 * r, 2000), [r, r, r, 2 * r]])
        pts = np.column_stack([cx + rad * np.cos(a), cy + rad * np.sin(a)])
        pts = np.concatenate([pts, [[cx, cy]], rng.uniform(-50, 50, (500, 2))])
        dx, dy = pts[:, 0] - cx, pts[:, 1] - cy
        rel = np.mod(np.arctan2(dy, dx) - start, 2.0 * math.pi)
        assert (rel <= span).all()
        e = np.hypot(pts[:, 0] - (cx + r * math.cos(start)), pts[:, 1] - (cy + r * math.sin(start)))
        want = np.where(rel <= span, np.abs(np.hypot(dx, dy) - r), e)
        got = arc_distances(pts, arc)
        assert got.tobytes() == want.tobytes()
        ref = shapely.distance(shapely.points(pts), shapely.Point(cx, cy).buffer(r, 4096).exterior)
        np.testing.assert_allclose(got, ref, atol=r * 1e-6)


def test_grid_cells_are_built_on_their_second_point() -> None:
    """A cell asked for once is left to the tree (one-off sparse queries build nothing); the second
    point in it, in the same call or a later one, builds it; the one-shot wrapper builds no grid."""
    src = Source(_s_curve(), [1.0, 0.0])
    idx = _PolylineIndex(src.paths)
    v = src.paths[0]
    p = v[100:101] + 1e-3
    np.testing.assert_array_equal(idx.distances(p), _brute(p, idx))
    g = idx._grid
    assert (g.table >= 0).sum() == 0 and g.n_built == 0
    np.testing.assert_array_equal(idx.distances(p), _brute(p, idx))  # the same cell again: built
    cell, _ = g._cells(p)
    assert g.table[cell[0]] >= 0 and g.n_built == 1
    q = np.repeat(v[300:301] + 2e-3, 2, axis=0)  # two points of one new cell in one call
    np.testing.assert_array_equal(idx.distances(q), _brute(q, idx))
    assert g.table[g._cells(q)[0][0]] >= 0
    one_shot = polyline_distances(q, src.paths)
    np.testing.assert_array_equal(one_shot, _brute(q, idx))
    assert _PolylineIndex(src.paths, grid=False)._grid is None


@pytest.mark.parametrize("under_coarse", [True, False])
def test_grid_cells_under_a_built_coarse_cell_are_built_on_their_first_point(monkeypatch, under_coarse) -> None:
    """Once a coarse cell has its list, a cell in it is built on its first point (a filter of that
    list); a cell whose coarse cell has none waits for its second point, as before."""
    monkeypatch.setattr(_fs, "_GRID_BUILD_UNDER_COARSE", under_coarse)
    src = Source(_s_curve(), [1.0, 0.0])
    idx = _PolylineIndex(src.paths)
    v = src.paths[0]
    p = np.repeat(v[100:101] + 1e-3, 2, axis=0)  # two points: the cell and its coarse cell are built
    np.testing.assert_array_equal(idx.distances(p), _brute(p, idx))
    g = idx._grid
    cell = int(g._cells(p)[0][0])
    cy, cx = divmod(cell, g.nx)
    assert g.table[cell] >= 0 and g._ctable[(cy // _fs._GRID_COARSE) * g.ncx + cx // _fs._GRID_COARSE] >= 0
    nx2 = cx ^ 1  # the neighbour in the same coarse cell (_GRID_COARSE is even)
    assert nx2 // _fs._GRID_COARSE == cx // _fs._GRID_COARSE
    q = np.array([[g.x0 + (nx2 + 0.5) * g.w, g.y0 + (cy + 0.5) * g.w]])
    assert int(g._cells(q)[0][0]) == cy * g.nx + nx2 and g.table[cy * g.nx + nx2] == -1
    np.testing.assert_array_equal(idx.distances(q), _brute(q, idx))
    assert (g.table[cy * g.nx + nx2] != -1) == under_coarse
    far = np.array([[g.x0 + 0.5 * g.w, g.y0 + 0.5 * g.w]])  # a corner cell: its coarse cell has no list
    corner = (0 // _fs._GRID_COARSE) * g.ncx
    assert g._ctable[corner] == -1
    np.testing.assert_array_equal(idx.distances(far), _brute(far, idx))
    assert g.table[0] == -1 and g._ctable[corner] == -1


@pytest.mark.parametrize("block", [1, 7, 64, 1 << 15])
def test_rows_kernel_equals_cand_sq_bit_for_bit(monkeypatch, block: int) -> None:
    """``_cols_sq`` (blocks of candidate-major pairs, minimum down the columns) gives the bits of ``_cand_sq`` on
    the same candidate rows, for every width (odd, even, powers of two, one), blocks that split the
    points anywhere, repeated and unsorted rows, zero-length segments and no points at all."""
    monkeypatch.setattr(_fs, "_ROW_ELEMENTS", block)
    rng = np.random.default_rng(11)
    src = Source(_s_curve(), [1.0, 0.0])
    paths = [src.paths[0], np.array([[0.5, 0.25]]), np.array([[2.0, 2.0], [2.0, 2.0], [2.5, 1.0]])]
    idx = _PolylineIndex(paths)
    m = len(idx.A)
    zero = np.flatnonzero(idx.seg.inv_ll == 0.0)
    assert len(zero) >= 2
    near = paths[0][::7]
    pts = np.concatenate([rng.uniform(-1.0, 5.0, (300, 2)), near + rng.normal(0.0, 1e-6, near.shape)])
    for width in (1, 2, 3, 4, 5, 6, 8, 12, 16, 24, 32, 33):
        rows = int(rng.integers(1, 40))
        cand = rng.integers(0, m, (rows, width))
        cand[0, :] = zero[np.arange(width) % len(zero)]  # the zero-length segments
        row = rng.integers(0, rows, len(pts))
        want = _cand_sq(pts, idx.seg, cand[row])
        got = _fs._cols_sq(pts[:, 0].copy(), pts[:, 1].copy(), idx.seg, np.ascontiguousarray(cand.T), row)
        assert got.tobytes() == want.tobytes(), width
        empty = _fs._cols_sq(pts[:0, 0], pts[:0, 1], idx.seg, np.ascontiguousarray(cand.T), row[:0])
        assert empty.shape == (0,)


@pytest.mark.parametrize("kernel_pairs", [0, 1024, 1 << 30])
def test_small_classes_share_one_kernel_bit_for_bit(monkeypatch, kernel_pairs: int) -> None:
    """The candidate classes with few points in a call share one kernel, their candidates padded to the
    widest of them (never, by default, everything): the brute force's bits, on calls of 1 to 3000
    points of many classes (points on vertices, on segments, a hair off them, far outside the grid),
    warm and cold; a zero-length segment and a one-point path among the polylines."""
    monkeypatch.setattr(_fs, "_KERNEL_PAIRS", kernel_pairs)
    src = Source(_blade_like_spline(), [1.0, 0.0], tolerance=1e-4)
    v = src.paths[0]
    paths = [v, np.array([[10.0, 1.0]]), np.array([[12.0, 0.0], [12.0, 0.0], [13.0, 0.5]])]
    idx = _PolylineIndex(paths)
    size = float(np.ptp(v, axis=0).max())
    rng = np.random.default_rng(17)
    pts = _query_points(v, size, 5)
    t = rng.uniform(0.0, 1.0, (300, 1))
    i = rng.integers(0, len(idx.A), 300)
    on_seg = idx.A[i] + t * (idx.B[i] - idx.A[i])  # on segments (within rounding)
    pts = np.concatenate([pts, on_seg, v[::5], v[::7] + 1e-12, [[12.0, 0.0], [10.0, 1.0], [1e6, -1e6]]])
    pts = pts[rng.permutation(len(pts))]
    ref = _brute(pts, idx)
    for size_call, n in ((1, 200), (3, 600), (17, len(pts)), (120, len(pts)), (3000, len(pts))):
        out = np.empty(n)
        for s in range(0, n, size_call):
            out[s : s + size_call] = idx.distances(pts[s : min(s + size_call, n)])
        assert out.tobytes() == ref[:n].tobytes(), size_call
    g = idx._grid
    cell, valid = g._cells(pts)
    slot = np.where(valid, g.table[cell], -2)
    assert len(np.unique(slot[slot >= 0] & 15)) >= 6  # many classes were mixed in the calls
