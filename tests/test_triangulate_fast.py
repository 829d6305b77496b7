"""Fast paths of meshing.triangulate against their references (session 7): the same results bit for bit."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import shapely

from meshcheck import grid_tree
from synthetic import ALL_FACTORIES, disk_in_square
from meshing.quadtree import build_quadtree
from meshing.balance import balanced
from meshing.tree import QuadrantType
from meshing.triangulate import _decimate_curves


def _decimate_reference(model, tree, disc, curve_pts, ctol):
    """The greedy thinning as it was before the vectorised screen (every ``ok`` evaluated, every chord
    projected)."""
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

        def ok(i, k):
            a, b = p[i], p[k]
            d = b - a
            L = float(np.hypot(d[0], d[1]))
            if L == 0.0 or L > float(h[i:k + 1].min()):
                return False
            if k == i + 1:
                return True
            v = p[i + 1:k] - a
            return bool((np.abs(v[:, 0] * d[1] - v[:, 1] * d[0]) / L).max() <= 0.75 * ctol)

        keep = [0]
        i = 0
        while i < n - 1:
            lo, step = i + 1, 1
            while lo + step < n and ok(i, lo + step):
                lo += step
                step *= 2
            hi = min(lo + step, n)
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if ok(i, mid):
                    lo = mid
                else:
                    hi = mid
            keep.append(lo)
            i = lo
        keep_a = np.asarray(keep, dtype=np.int64)
        a, b = p[keep_a[:-1]], p[keep_a[1:]]
        mid = 0.5 * (a + b)
        err = np.hypot(*(model.project(mid, np.full(len(mid), ci, dtype=np.int64)) - mid).T)
        bad = np.flatnonzero((err > ctol) & (np.diff(keep_a) > 1))
        mask = np.zeros(n, bool)
        mask[keep_a] = True
        for bi in bad:
            mask[keep_a[bi]:keep_a[bi + 1] + 1] = True
        out.append(p[mask])
        removed.append(p[~mask])
    return out, removed


class _Circles:
    """Curves on circles of centre (0.5, 0.5): ``project`` onto the circle of each curve's radius."""

    def __init__(self, radii):
        self.radii = np.asarray(radii, dtype=np.float64)
        self.n_projected = 0

    def project(self, pts, ids):
        self.n_projected += len(pts)
        c = np.array([0.5, 0.5])
        v = pts - c
        r = np.hypot(v[:, 0], v[:, 1])
        return c + v * (self.radii[ids] / np.maximum(r, 1e-300))[:, None]


@pytest.mark.parametrize("seed", range(6))
def test_decimate_same_as_reference(seed):
    """Random fine and coarse polylines on circles, some wobbling off them (so that chords get their
    points back), a balanced adaptive tree: the screened thinning equals the reference exactly, and
    projects fewer points."""
    rng = np.random.default_rng(seed)
    model = disk_in_square()
    tree = balanced(build_quadtree(model, int(rng.integers(4, 7)), 0.2), model)
    radii = rng.uniform(0.1, 0.45, 4)
    curves, pts = [], []
    for k, r in enumerate(radii):
        n = int(rng.integers(3, 400))
        t = np.sort(rng.uniform(0, np.pi * rng.uniform(0.3, 1.9), n))
        rr = r + (rng.normal(0, 1e-4, n) if k % 2 else 0.0)
        pts.append(np.column_stack([0.5 + rr * np.cos(t), 0.5 + rr * np.sin(t)]))
        curves.append(SimpleNamespace(straight=bool(k == 3 and seed % 2)))
    disc = SimpleNamespace(curves=curves)
    ctol = float(10.0 ** rng.uniform(-6, -3))
    m1, m2 = _Circles(radii), _Circles(radii)
    got = _decimate_curves(m1, tree, disc, pts, ctol)
    ref = _decimate_reference(m2, tree, disc, pts, ctol)
    assert len(got[0]) == len(ref[0]) and len(got[1]) == len(ref[1])
    for a, b in zip(got[0] + got[1], ref[0] + ref[1]):
        assert a.shape == b.shape and np.array_equal(a, b)
    assert m1.n_projected <= m2.n_projected
    assert sum(len(r) for r in ref[1]) > 0 or seed  # the data do thin some polylines


def test_decimate_grid_tree_no_skip():
    """A polyline already at the local leaf side keeps every point and projects nothing."""
    model = disk_in_square()
    tree = grid_tree(model, 4)
    h = float(tree.sides().min())
    t = np.arange(0, 2.0, 1.05 * h / 0.3)
    p = np.column_stack([0.5 + 0.3 * np.cos(t), 0.5 + 0.3 * np.sin(t)])
    m = _Circles([0.3])
    out, removed = _decimate_curves(m, tree, SimpleNamespace(curves=[SimpleNamespace(straight=False)]), [p], 1e-4)
    assert np.array_equal(out[0], p) and len(removed[0]) == 0
    assert m.n_projected == 0


# ------------------------------------------------------------------------ lattice points by topology
from scipy.spatial import Delaunay  # noqa: E402

from meshing.pointmemo import PointEvaluator, lattice_unique, unique_rows  # noqa: E402
from meshing.verify import lattice_variation, lattice_weights, weighted_points  # noqa: E402


def _random_tris(rng, n=300):
    xy = rng.uniform(-1, 1, (n, 2))
    xy[:5, 0] = 0.0  # some zeros (and, below, negative zeros)
    xy[5:8, 0] = -0.0
    T = Delaunay(xy).simplices.astype(np.int64)
    T = T[rng.permutation(len(T))]
    T[::3] = T[::3][:, [1, 2, 0]]  # corners in different orders
    T[1::3] = T[1::3][:, [0, 2, 1]]  # and orientations
    return xy, T


@pytest.mark.parametrize("seed", range(5))
def test_lattice_unique_same_as_unique_rows(seed):
    """The topology's deduplication gives exactly unique_rows' (first, inverse) on random triangulations
    with several regions (an interface side is two entries), triangles and bilinear quads."""
    rng = np.random.default_rng(seed)
    xy, T = _random_tris(rng)
    reg = rng.integers(0, 3, len(T)) if seed % 2 else np.zeros(len(T), np.int64)
    for order in (2, 6):
        W = lattice_weights(3, order)
        pts = weighted_points(W, xy[T]).reshape(-1, 2)
        rows = np.column_stack([pts, np.repeat(reg, len(W)).astype(np.float64)])
        f1, i1 = unique_rows(rows)
        f2, i2 = lattice_unique(W, T, reg, pts)
        assert np.array_equal(f1, f2) and np.array_equal(i1, i2)
        assert len(f2) < len(pts)
    # quads of a grid (shared sides and corners)
    g = np.stack(np.meshgrid(np.linspace(0, 1, 9), np.linspace(0, 2, 7)), -1).reshape(-1, 2)
    Q = np.array([[j * 9 + i, j * 9 + i + 1, (j + 1) * 9 + i + 1, (j + 1) * 9 + i] for j in range(6) for i in range(8)])
    Q = np.roll(Q, seed, axis=1)
    qreg = rng.integers(0, 2, len(Q))
    W = lattice_weights(4, 6)
    pts = weighted_points(W, g[Q]).reshape(-1, 2)
    f1, i1 = unique_rows(np.column_stack([pts, np.repeat(qreg, len(W)).astype(np.float64)]))
    f2, i2 = lattice_unique(W, Q, qreg, pts)
    assert np.array_equal(f1, f2) and np.array_equal(i1, i2)


def test_lattice_unique_checks_bits():
    """Points that the topology makes one but whose bits differ (a perturbed copy) stay apart."""
    rng = np.random.default_rng(7)
    xy, T = _random_tris(rng, 60)
    W = lattice_weights(3, 6)
    pts = weighted_points(W, xy[T]).reshape(-1, 2).copy()
    pts[5] = np.nextafter(pts[5], np.inf)  # a lattice vertex of element 0 moved by one ulp
    pts[100, 1] = -pts[100, 1] if pts[100, 1] == 0 else pts[100, 1]
    reg = np.zeros(len(T), np.int64)
    f1, i1 = unique_rows(np.column_stack([pts, np.zeros(len(pts))]))
    f2, i2 = lattice_unique(W, T, reg, pts)
    assert np.array_equal(pts[f2][i2].view(np.uint64), pts.view(np.uint64))
    assert len(f2) == len(f1)


class _Counting:
    """A model stand-in for the values: a smooth field of the point and its region, counting points."""

    n_regions = 3
    n_materials = 2

    def __init__(self):
        self.n = 0

    def compositions(self, pts, reg):
        self.n += len(pts)
        w = 0.5 + 0.5 * np.sin(3 * pts[:, 0] + 2 * pts[:, 1] + reg)
        return np.column_stack([w, 1 - w])


def test_element_values_same_bits_and_fewer_points():
    """lattice_variation with a deduplicating PointEvaluator (now by the topology) gives the bits of the
    plain evaluation and evaluates each shared point once."""
    rng = np.random.default_rng(3)
    xy, T = _random_tris(rng, 400)
    reg = (xy[T].mean(axis=1)[:, 0] > 0.3).astype(np.int64) + (xy[T].mean(axis=1)[:, 1] > 0.5)  # 3 areas
    plain, dedup = _Counting(), _Counting()
    ref = lattice_variation(plain, xy, T, reg)
    pev = PointEvaluator(dedup)
    pev.cost = 1.0  # as for a slow model: deduplicate
    got = lattice_variation(dedup, xy, T, reg, values=pev)
    assert np.array_equal(ref, got)
    assert dedup.n < 0.75 * plain.n
    bnd = np.quantile(ref, 0.5)
    assert np.array_equal(lattice_variation(plain, xy, T, reg, bound=bnd),
                          lattice_variation(dedup, xy, T, reg, bound=bnd, values=pev))


# ------------------------------------------------------------------------------- windowed clipping
import meshing.triangulate as _tri  # noqa: E402
from meshing.triangulate import _windowed_intersection, triangulate  # noqa: E402


def _wavy(cx, cy, r, n, amp, k, ccw=True):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rr = r * (1 + amp * np.sin(k * t))
    c = np.column_stack([cx + rr * np.cos(t), cy + rr * np.sin(t)])
    return c if ccw else c[::-1]


def _same_geoms(a, b):
    return all(shapely.get_type_id(p) == shapely.get_type_id(q) and shapely.get_num_geometries(p) == shapely.get_num_geometries(q)
               and np.array_equal(shapely.get_coordinates(p), shapely.get_coordinates(q)) for p, q in zip(a, b))


@pytest.mark.parametrize("seed", range(4))
def test_windowed_intersection_bit_for_bit(seed):
    """Wavy regions of 1500-3000 vertices (with holes, as a MultiPolygon, rotated ring starts, long
    straight chords) clipped with a grid of boxes along their boundary: the windowed clip gives exactly
    GEOS's pieces of the whole region, coordinates and order."""
    rng = np.random.default_rng(seed)
    shell = _wavy(0.5, 0.5, 0.4, int(rng.integers(1500, 3000)), 0.08, int(rng.integers(3, 9)), ccw=bool(seed % 2))
    shell = np.roll(shell, int(rng.integers(0, len(shell))), axis=0)
    if seed == 2:  # a few long straight chords: drop runs of vertices
        shell = np.concatenate([shell[:200], shell[400:900], shell[1000:]])
    hole = _wavy(0.5, 0.5, 0.15, 600, 0.1, 5, ccw=not bool(seed % 2))
    poly = shapely.Polygon(shell, [hole])
    if seed == 3:
        poly = shapely.MultiPolygon([poly, shapely.Polygon(_wavy(1.3, 0.5, 0.2, 1200, 0.05, 4))])
    # boxes of a grid of side h cut by the boundary, plus some inside
    h = 1.0 / int(rng.integers(24, 48))
    xs = np.arange(-0.1, 1.6, h)
    ys = np.arange(-0.1, 1.1, h)
    X, Y = np.meshgrid(xs, ys)
    bx = np.column_stack([X.ravel(), Y.ravel(), X.ravel() + h, Y.ravel() + h])
    bxs = shapely.box(bx[:, 0], bx[:, 1], bx[:, 2], bx[:, 3])
    keep = shapely.intersects(poly, bxs)
    bx, bxs = bx[keep], bxs[keep]
    ref = shapely.intersection(poly, bxs)
    got = _windowed_intersection(poly, bxs, bx)
    assert _same_geoms(ref, got)
    assert abs(shapely.area(got).sum() - poly.area) < 1e-9


@pytest.mark.parametrize("name", sorted(ALL_FACTORIES))
def test_windowed_clip_triangulation_unchanged(monkeypatch, name):
    """The whole triangulation (both modes) with the windows on for every region (thresholds lowered) is
    the one without them, bit for bit, on every synthetic model."""
    monkeypatch.setattr("meshing.triangulate.TEMPLATES_WITHOUT_PIECES", False)  # the leaf pieces' behaviour
    model = ALL_FACTORIES[name]()
    tree = balanced(build_quadtree(model, 5, 0.1), model)
    monkeypatch.setattr(_tri, "CLIP_WINDOW_MIN_VERTICES", 3)
    monkeypatch.setattr(_tri, "CLIP_WINDOW_MIN_BOXES", 2)
    monkeypatch.setattr(_tri, "CLIP_WINDOW_CELLS", 4)
    calls = []
    orig = _tri._windowed_intersection

    def counting(*a):
        calls.append(len(a[1]))
        return orig(*a)

    monkeypatch.setattr(_tri, "_windowed_intersection", counting)
    for kw in ({}, {"ring_layers": None, "zone_area": float("inf")}):
        monkeypatch.setattr(_tri, "CLIP_WINDOWS", True)
        a = triangulate(model, tree, **kw)
        monkeypatch.setattr(_tri, "CLIP_WINDOWS", False)
        b = triangulate(model, tree, **kw)
        assert np.array_equal(a.points, b.points) and np.array_equal(a.triangles, b.triangles)
        assert np.array_equal(a.tri_region, b.tri_region)
    assert calls or name not in ("disk_in_square", "tangent_circle", "lone_disk")  # curved: cut leaves
