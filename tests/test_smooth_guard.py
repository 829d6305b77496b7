"""meshing.smooth.lattice_guard: the templates mode's flips and moves, tested on 10 (16) points an element,
checked on the guarantee's 28-point (49-point) lattice afterwards."""

from __future__ import annotations

import math

import numpy as np
import pytest

import meshing.smooth as sm
from synthetic import disk_in_square, unit_square_linear
from meshing.balance import balanced
from meshing.quadtree import build_quadtree
from meshing.smooth import lattice_guard
from meshing.triangulate import triangulate
from meshing.verify import lattice_variation, lattice_weights, weighted_points


def test_lattice_gap_constants():
    """The largest distance from a lattice point to the nearest sample point, as a fraction of the
    diameter bound 0.5 |w - s|_1: 1/6 on triangles (28 against 10 points), 7/36 on quads (49 against 16)."""
    for kind, (W, S) in enumerate(((lattice_weights(3, 6), sm._BARY), (lattice_weights(4, 6), sm._BIL))):
        gap = (0.5 * np.abs(W[:, None, :] - S[None, :, :]).sum(-1)).min(axis=1).max()
        assert sm._LATTICE_GAP[kind] == pytest.approx(gap, abs=1e-15)


def _dmax(vals):
    """The largest distance between two of the values ``(p, k)``."""
    d = vals[:, None, :] - vals[None, :, :]
    return float(np.sqrt((d * d).sum(-1).max()))


def test_lattice_bound_from_the_samples():
    """For an L-Lipschitz map, the lattice's d_max is at most the samples' + 2 gap L diameter (the bound
    the guard skips elements with), on random triangles and quads; and it is not loose by much."""
    rng = np.random.default_rng(3)
    tight = 0.0
    for kind, c in ((0, 3), (1, 4)):
        W, S = lattice_weights(c, 6), (sm._BARY if c == 3 else sm._BIL)
        for _ in range(400):
            om = rng.uniform(1.0, 60.0)
            u1, u2 = rng.normal(size=2), rng.normal(size=2)
            u1, u2 = u1 / np.linalg.norm(u1), u2 / np.linalg.norm(u2)
            L = math.sqrt(2.0) * om

            def f(p):
                return np.stack([np.sin(om * p @ u1), np.cos(om * p @ u2)], axis=-1)

            X = rng.uniform(0, 1, size=(1, c, 2))
            if c == 4:  # a convex quad: corners in angular order around their centroid
                m = X[0].mean(axis=0)
                X = X[:, np.argsort(np.arctan2(*(X[0] - m).T[::-1]))]
            d = max(float(np.hypot(*(X[0, i] - X[0, j]))) for i in range(c) for j in range(i + 1, c))
            v10 = _dmax(f(weighted_points(S, X))[0])
            v28 = _dmax(f(weighted_points(W, X))[0])
            assert v28 <= v10 + 2 * sm._LATTICE_GAP[kind] * L * d + 1e-12
            tight = max(tight, (v28 - v10) / (L * d))
    assert tight > 0.02  # the lattice does see more than the samples


def _mesh(model, res=4, alpha=0.2):
    tree = balanced(build_quadtree(model, res, alpha, max_level=res + 2), model)
    tri = triangulate(model, tree)
    return tri


def test_nothing_changed_nothing_sampled():
    model = disk_in_square()
    tri = _mesh(model)
    P, T = tri.points, tri.triangles
    P1, T1, st = lattice_guard(model, P, P, T, T, tri.tri_region, alpha=0.2)
    assert np.array_equal(P1, P) and np.array_equal(T1, T)
    assert st == {"checked": 0, "sampled": 0, "reverted_nodes": 0, "undone": False}


def _worst_move(model, tri, alpha_pad=1e-3):
    """A node, a move of it and an alpha such that the move takes an incident triangle above alpha (on the
    lattice) while every incident triangle was within alpha before."""
    P, T, reg = tri.points, tri.triangles, tri.tri_region
    v0 = lattice_variation(model, P, T, reg)
    fixed = tri.fixed
    rng = np.random.default_rng(1)
    for n in rng.permutation(len(P)):
        if fixed[n]:
            continue
        inc = np.flatnonzero((T == n).any(axis=1))
        if len(inc) < 3:
            continue
        h = min(np.hypot(*(P[T[i]] - P[n]).T).max() for i in inc)
        for ang in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            Pn = P.copy()
            Pn[n] += 0.2 * h * np.array([math.cos(ang), math.sin(ang)])
            v1 = lattice_variation(model, Pn, T[inc], reg[inc])
            if v1.max() > v0[inc].max() + 5 * alpha_pad:
                return n, Pn, float(v0[inc].max() + alpha_pad)
    raise AssertionError("no move raises a variation")


def test_a_move_above_alpha_is_put_back():
    model = unit_square_linear()
    tri = _mesh(model, 4, 0.2)
    n, Pn, alpha = _worst_move(model, tri)
    T, reg = tri.triangles, tri.tri_region
    # no Lipschitz bound and no sample values: everything changed is measured on the lattice
    P1, T1, st = lattice_guard(model, tri.points, Pn, T, T, reg, alpha=alpha,
                               lipschitz=np.full(model.n_regions, np.inf))
    assert np.array_equal(P1[n], tri.points[n]) and st["reverted_nodes"] >= 1 and not st["undone"]
    assert np.array_equal(T1, T)
    moved = np.any(P1 != tri.points, axis=1)
    chk = np.flatnonzero(moved[T].any(axis=1))
    v = lattice_variation(model, P1, T[chk], reg[chk])
    assert (v <= alpha + 1e-12).all() or len(chk) == 0


def test_sample_values_within_the_gap_skip_the_lattice():
    """Elements whose 10-point value + 2 gap L d is within alpha are not sampled; others are."""
    model = unit_square_linear()
    tri = _mesh(model, 4, 0.2)
    P, T, reg = tri.points, tri.triangles, tri.tri_region
    Pn = P.copy()
    mov = ~tri.fixed
    Pn[mov] += 1e-6
    L = sm.region_lipschitz(model)
    V = sm.element_variations(model, Pn, T, reg)
    _, _, st = lattice_guard(model, P, Pn, T, T, reg, alpha=10.0, lipschitz=L, variation=V)
    assert st["checked"] > 0 and st["sampled"] == 0
    _, _, st2 = lattice_guard(model, P, Pn, T, T, reg, alpha=float(V.max()) * 0.999, lipschitz=np.full_like(L, np.inf),
                              variation=V)
    assert st2["sampled"] == st2["checked"] > 0


def test_a_flip_above_alpha_undoes_the_smoothing():
    """A flipped triangle above max(alpha, the old triangles') whose nodes did not move: the whole change is
    undone; within that bound it is kept. Composition (x, 1 - x): d_max = sqrt(2) x the x-extent."""
    model = unit_square_linear()
    P = np.array([[0.4, 0.0], [0.6, 0.5], [0.4, 1.0], [0.2, 0.5]])  # A, B, C, D: a kite
    T_old = np.array([[0, 1, 2], [0, 2, 3]])  # diagonal AC: x-extents 0.2
    T_new = np.array([[0, 1, 3], [1, 2, 3]])  # diagonal BD: x-extents 0.4
    reg = np.zeros(2, np.int64)
    inf = np.full(1, np.inf)
    assert lattice_variation(model, P, T_new, reg).max() > lattice_variation(model, P, T_old, reg).max() + 0.1
    P1, T1, st = lattice_guard(model, P, P, T_old, T_new, reg, alpha=0.1, lipschitz=inf)
    assert st["undone"] and np.array_equal(T1, T_old) and np.array_equal(P1, P)
    # alpha above the new ones' variation (0.4 sqrt 2): kept
    P2, T2, st2 = lattice_guard(model, P, P, T_old, T_new, reg, alpha=0.6, lipschitz=inf)
    assert not st2["undone"] and np.array_equal(T2, T_new) and st2["sampled"] == 2
    # the reverse flip lowers the variation: kept whatever alpha
    _, T3, st3 = lattice_guard(model, P, P, T_new, T_old, reg, alpha=0.1, lipschitz=inf)
    assert not st3["undone"] and np.array_equal(T3, T_old)


def test_changed_rows_that_are_old_triangles_are_not_new():
    """A row of T that differs from T0's at its index but is an old triangle as a node set (rotated, or
    another index's: a flip undone by a later one) is not a changed element: with no node moved nothing
    is checked; a real flip among them is (the triangles of the other diagonal)."""
    model = unit_square_linear()
    P = np.array([[0.4, 0.0], [0.6, 0.5], [0.4, 1.0], [0.2, 0.5], [0.9, 0.9]])
    T_old = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 2]])
    reg = np.zeros(3, np.int64)
    inf = np.full(1, np.inf)
    T_same = np.array([[2, 3, 0], [1, 2, 0], [4, 2, 1]])  # the old triangles, rotated and at other rows
    _, T1, st = lattice_guard(model, P, P, T_old, T_same, reg, alpha=0.01, lipschitz=inf)
    assert st["checked"] == 0 and st["sampled"] == 0 and not st["undone"] and np.array_equal(T1, T_same)
    T_flip = np.array([[0, 1, 3], [1, 2, 3], [4, 2, 1]])  # diagonal BD: two new triangles, the third rotated
    _, _, st2 = lattice_guard(model, P, P, T_old, T_flip, reg, alpha=0.6, lipschitz=inf)
    assert st2["checked"] == 2 and st2["sampled"] == 2


def test_guard_evaluations_do_not_depend_on_the_clock(monkeypatch):
    """The guard evaluates the lattice points directly (no timed switch: the former evaluator's probe
    turned the deduplication on from a measured cost a point): with a clock that makes every call look
    slow, it evaluates the same points in the same calls, with the same result."""
    import meshing.pointmemo as pm

    model = disk_in_square()
    tri = _mesh(model, 5, 0.2)
    rng = np.random.default_rng(4)
    Pn = tri.points.copy()
    free = np.flatnonzero(~tri.fixed)
    Pn[free] += rng.normal(0.0, 1e-3, (len(free), 2))
    T, reg = tri.triangles, tri.tri_region
    seen: list[tuple[int, bytes]] = []
    comp = model.compositions

    def recording(pts, rg):
        seen.append((len(pts), np.asarray(pts).tobytes() + np.asarray(rg).tobytes()))
        return comp(pts, rg)

    monkeypatch.setattr(model, "compositions", recording)
    kw = dict(alpha=0.05, lipschitz=np.full(model.n_regions, np.inf))
    out0 = lattice_guard(model, tri.points, Pn, T, T, reg, **kw)
    calls0, seen[:] = list(seen), []
    ticks = iter(range(0, 10**9, 1000))  # 1000 s between two readings: every probe finds a slow model
    monkeypatch.setattr(pm.time, "perf_counter", lambda: float(next(ticks)))  # (the time module's)
    out1 = lattice_guard(model, tri.points, Pn, T, T, reg, **kw)
    assert sum(n for n, _ in calls0) > 4000 and seen == calls0
    assert out1[0].tobytes() == out0[0].tobytes() and out1[1].tobytes() == out0[1].tobytes()
    assert out1[2] == out0[2] and out0[2]["sampled"] > 100
