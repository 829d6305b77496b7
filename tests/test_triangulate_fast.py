"""Fast paths of meshing.triangulate against their references (session 7): the same results bit for bit."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import shapely

from meshcheck import grid_tree
from synthetic import disk_in_square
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
