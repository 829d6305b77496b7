"""meshing.smooth's exact shortcuts: the variation bounds (a move whose bound stays <= alpha is not
sampled), the locally-Delaunay edges skipped by flip_edges, the angles passed between the stages, the
two steps' projections done together, and the smoothing's deduplication threshold.
Each is checked against the computation it replaces (the same bits, the same decisions)."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

import meshing.generate as generate
import meshing.pointmemo as pm
import meshing.smooth as sm
from smooth_reference import smooth_reference
from synthetic import disk_in_square, lone_disk, tangent_circle, unit_square_linear
from meshing.balance import balanced
from meshing.generate import generate_mesh
from meshing.quadtree import build_quadtree
from meshing.smooth import element_variations, flip_edges, smooth
from meshing.triangulate import triangulate
from meshing.verify import weighted_points


def _tree(model, res=5, alpha=0.2):
    return balanced(build_quadtree(model, res, alpha, max_level=res + 2), model)


def _smooth_args(model, res=5, alpha=0.2):
    tree = _tree(model, res, alpha)
    tri = triangulate(model, tree)
    return tri, dict(alpha=float(alpha), chord_tolerance=tri.info["chord_tolerance"])


def test_move_growth_bounds_a_corner_move():
    """One corner moving by d raises the sampled variation (10 triangle / 16 quad points) of an
    L-Lipschitz map by at most 5/3 L d (the two largest weights of a corner, 1 and 2/3)."""
    assert sm._MOVE_GROWTH == pytest.approx(5.0 / 3.0, abs=1e-15)
    rng = np.random.default_rng(7)
    worst = 0.0
    for W, c in ((sm._BARY, 3), (sm._BIL, 4)):
        for _ in range(300):
            om = rng.uniform(1.0, 40.0)
            u1, u2 = rng.normal(size=2), rng.normal(size=2)
            u1, u2 = u1 / np.linalg.norm(u1), u2 / np.linalg.norm(u2)
            L = math.sqrt(2.0) * om  # (sin(om u1.p), cos(om u2.p)): each component om-Lipschitz

            def f(p):
                return np.stack([np.sin(om * p @ u1), np.cos(om * p @ u2)], axis=-1)

            X = rng.uniform(0, 1, size=(1, c, 2))
            k = rng.integers(c)
            d = rng.normal(size=2) * rng.uniform(1e-3, 0.3)
            Xn = X.copy()
            Xn[0, k] += d
            v0 = sm._comp_variation(f(weighted_points(W, X)))[0]
            v1 = sm._comp_variation(f(weighted_points(W, Xn)))[0]
            dd = float(np.hypot(*d))
            assert v1 <= v0 + sm._MOVE_GROWTH * L * dd + 1e-12
            worst = max(worst, (v1 - v0) / (L * dd))
    assert worst > 0.3  # the bound is not vacuous: moves do raise the variation by a fair part of it


@pytest.mark.parametrize("factory,alpha", [(disk_in_square, 0.2), (disk_in_square, 0.02), (unit_square_linear, 0.1)])
def test_bounds_change_no_decision(factory, alpha, monkeypatch):
    """smooth with the displacement bound (and the old values sampled only where needed) moves every node
    to the same bits, with the same counts, as with only the diameter certificate, and samples fewer
    points; the bounds it returns bound the exact variations."""
    model = factory()
    tri, kw = _smooth_args(model, 5, 0.3 if alpha < 0.05 else alpha)
    kw["alpha"] = alpha
    n_pts = [0]
    comp = model.compositions

    def counting(pts, reg):
        n_pts[0] += len(pts)
        return comp(pts, reg)

    # (the smoothing evaluates its points directly: no timed switch makes the counts of the two runs differ)
    monkeypatch.setattr(model, "compositions", counting)
    args = (model, tri.points, tri.triangles, tri.tri_region, tri.curve_nodes, tri.fixed)
    P1, s1 = smooth(*args, variation_bound=np.full(len(tri.triangles), np.inf), **kw)
    n1 = n_pts[0]
    monkeypatch.setattr(sm, "_MOVE_GROWTH", math.inf)  # no displacement bound: inf x L d never <= alpha
    n_pts[0] = 0
    P0, s0 = smooth(*args, variation_bound=np.full(len(tri.triangles), np.inf), **kw)
    n0 = n_pts[0]
    assert P1.tobytes() == P0.tobytes()
    for key in ("accepted", "refused_fidelity", "refused_chord"):
        assert s1[key] == s0[key]
    assert sum(s1["accepted"]) > 0
    assert n1 <= n0
    if factory is disk_in_square and alpha < 0.05:
        assert s1["refused_fidelity"] > 0  # (the bound, near alpha everywhere, spares nothing here)
    elif factory is disk_in_square:
        assert n1 < 0.9 * n0  # the bound spares samples where the model has a Lipschitz bound
    exact = element_variations(model, P1, tri.triangles, tri.tri_region)
    V, U = s1["variation"], s1["variation_bound"]
    known = ~np.isnan(V)
    np.testing.assert_allclose(V[known], exact[known], atol=1e-12)
    fin = np.isnan(V) & np.isfinite(U)
    assert fin.any()
    assert (exact[fin] <= U[fin] + 1e-12).all()


def test_flip_edges_bounds_and_angles():
    """flip_edges with the bounds and angles given flips the same edges as without, returns the angles
    of its result (the same bits as recomputed) and bounds that hold."""
    model = lone_disk()
    tree = _tree(model, 5)
    tri = triangulate(model, tree, min_angle=0)  # plain CDT pieces: edges to flip
    cons = np.vstack([np.column_stack([c[:-1], c[1:]]) for c in tri.curve_nodes])
    P, T, R = tri.points, tri.triangles, tri.tri_region
    T0, st0 = flip_edges(model, P, T, R, cons, alpha=tree.alpha)
    assert sum(st0["flips"]) > 0
    ang = sm._min_angle(P, T)
    T1, st1 = flip_edges(model, P, T, R, cons, alpha=tree.alpha, angles=ang,
                         variation_bound=np.full(len(T), np.inf))
    assert np.array_equal(T0, T1) and st0["flips"] == st1["flips"]
    assert st1["angles"].tobytes() == sm._min_angle(P, T1).tobytes()
    exact = element_variations(model, P, T1, R)
    U = st1["variation_bound"]
    fin = np.isfinite(U)
    assert (exact[fin] <= U[fin] + 1e-12).all()


def test_flip_edges_samples_both_new_triangles_in_one_call(monkeypatch):
    """The new triangles of the flips in doubt are sampled in one call of the model per pass (both of
    each pair; the old ones' values only where a new one exceeds alpha, none here), with the variations
    of sampling each triangle alone."""
    model = lone_disk()
    tree = _tree(model, 5)
    tri = triangulate(model, tree, min_angle=0)
    cons = np.vstack([np.column_stack([c[:-1], c[1:]]) for c in tri.curve_nodes])
    P, T, R = tri.points, tri.triangles, tri.tri_region
    calls = []
    comp = model.compositions

    def counting(pts, reg):
        calls.append(len(pts))
        return comp(pts, reg)

    monkeypatch.setattr(model, "compositions", counting)
    inf = np.full(model.n_regions, np.inf)  # no Lipschitz bound: every flip is sampled
    T1, st = flip_edges(model, P, T, R, cons, alpha=10.0, lipschitz=inf)
    flipping = [f for f in st["flips"] if f > 0]
    assert len(flipping) >= 1 and len(calls) == len(flipping)
    assert calls[0] == 2 * 10 * st["flips"][0]  # (every candidate of the first pass flips at alpha 10)
    V = st["variation"]
    known = np.flatnonzero(~np.isnan(V))
    assert len(known) > 0
    monkeypatch.setattr(model, "compositions", comp)
    assert V[known].tobytes() == sm._variation(model, P, T1[known], R[known]).tobytes()


def _gain(P, a, b, c, d):
    old = np.minimum(sm._min_angle(P, np.column_stack([a, b, c])), sm._min_angle(P, np.column_stack([b, a, d])))
    new = np.minimum(sm._min_angle(P, np.column_stack([a, d, c])), sm._min_angle(P, np.column_stack([d, b, c])))
    return new - old


def test_locally_delaunay_edges_never_gain():
    """Wherever the incircle test calls an edge between two counter-clockwise triangles locally Delaunay,
    its flip's gain (the smaller minimum angle, new minus old) is at most 0 up to rounding, on random,
    near-cocircular and non-convex quadrilaterals; and it misses no edge that gains."""
    rng = np.random.default_rng(3)
    m = 20000
    C = rng.uniform(-1, 2, size=(m, 2))
    C[:, 1] = np.abs(C[:, 1]) + 1e-3  # above AB: (A, B, C) counter-clockwise
    D = rng.uniform(-1, 2, size=(m, 2))
    D[:, 1] = -np.abs(D[:, 1]) - 1e-3  # below: (B, A, D) counter-clockwise
    # near-cocircular: C and D on a circle through A and B (centre (0.5, h)), D moved by 1e-14..1e-6
    k = m // 4
    h = rng.uniform(-1, 1, k)
    r = np.hypot(0.5, h)
    tc = rng.uniform(0.1, 0.9, k) * np.pi  # C's and D's angles about the centre
    td = -rng.uniform(0.1, 0.9, k) * np.pi
    C[:k] = np.column_stack([0.5 + r * np.cos(tc), h + r * np.sin(tc)])
    D[:k] = np.column_stack([0.5 + r * np.cos(td), h + r * np.sin(td)])
    D[:k] += rng.normal(size=(k, 2)) * 10.0 ** rng.uniform(-14, -6, (k, 1))
    keep = (C[:, 1] > 1e-3) & (D[:, 1] < -1e-3)  # both triangles counter-clockwise
    C, D = C[keep], D[keep]
    m = len(C)
    P = np.vstack([[0.0, 0.0], [1.0, 0.0], C, D])
    ia, ib = np.zeros(m, np.int64), np.ones(m, np.int64)
    ic, id_ = 2 + np.arange(m), 2 + m + np.arange(m)
    dl = sm._locally_delaunay(P[ia], P[ib], P[ic], P[id_])
    g = _gain(P, ia, ib, ic, id_)
    assert dl.sum() > m // 4 and (~dl).sum() > m // 10
    assert (g[dl] <= 1e-12).all()
    assert (g > 1e-9).any() and not dl[g > 1e-9].any()


def test_flip_edges_same_as_without_the_delaunay_skip(monkeypatch):
    model = tangent_circle()
    tree = _tree(model, 5)
    tri = triangulate(model, tree, min_angle=0)
    cons = np.vstack([np.column_stack([c[:-1], c[1:]]) for c in tri.curve_nodes if len(c) >= 2])
    T1, s1 = flip_edges(model, tri.points, tri.triangles, tri.tri_region, cons, alpha=tree.alpha)
    monkeypatch.setattr(sm, "_locally_delaunay", lambda A, B, C, D: np.zeros(len(A), bool))
    T0, s0 = flip_edges(model, tri.points, tri.triangles, tri.tri_region, cons, alpha=tree.alpha)
    assert sum(s0["flips"]) > 0
    assert np.array_equal(T0, T1) and s0["flips"] == s1["flips"]


@pytest.mark.parametrize("factory", [disk_in_square, tangent_circle])
def test_half_step_projection_with_the_chords(factory, monkeypatch):
    """The full and half steps' candidates projected in one call, and their chords in one more: the same
    points as the steps one after the other (tests/smooth_reference.py, with the half step's candidates
    projected in the full step's chord call or in a call of their own), in fewer model.project calls."""
    monkeypatch.setattr("meshing.triangulate.TEMPLATES_WITHOUT_PIECES", False)  # the leaf pieces' mesh has such sets
    model = factory()
    tri, kw = _smooth_args(model, 5, 0.2)
    calls = [0]
    proj = model.project

    def counting(p, ids):
        calls[0] += 1
        return proj(p, ids)

    monkeypatch.setattr(model, "project", counting)
    args = (model, tri.points, tri.triangles, tri.tri_region, tri.curve_nodes, tri.fixed)
    P1, s1 = smooth(*args, **kw)
    c1 = calls[0]
    counts = []
    for pre in (True, False):
        calls[0] = 0
        P0, s0 = smooth_reference(*args, **kw, pre_project=pre)
        counts.append(calls[0])
        assert s0["n_sliding"] > 0 and sum(s0["accepted"]) > 0
        assert P1.tobytes() == P0.tobytes() and s1["accepted"] == s0["accepted"]
    assert c1 <= counts[0] <= counts[1]
    if factory is disk_in_square:
        assert c1 < counts[0] < counts[1]


def test_smooth_evaluations_do_not_depend_on_the_clock(monkeypatch):
    """The smoothing evaluates its sample points directly (no timed switch: the former per-element memo
    and deduplication turned on by a probe's measured cost a point): with a clock that makes every call
    look slow, it evaluates the same points in the same calls and moves the nodes to the same bits."""
    model = disk_in_square()
    tri, kw = _smooth_args(model, 5, 0.3)
    kw["alpha"] = 0.02  # below the mesh's variations: most elements are sampled
    args = (model, tri.points, tri.triangles, tri.tri_region, tri.curve_nodes, tri.fixed)
    seen: list[tuple[int, bytes]] = []
    comp = model.compositions

    def recording(pts, reg):
        seen.append((len(pts), np.asarray(pts).tobytes() + np.asarray(reg).tobytes()))
        return comp(pts, reg)

    monkeypatch.setattr(model, "compositions", recording)
    P0 = smooth(*args, **kw)[0]
    calls0, seen[:] = list(seen), []
    ticks = iter(range(0, 10**9, 1000))  # 1000 s between two readings: every probe finds a slow model
    monkeypatch.setattr(pm.time, "perf_counter", lambda: float(next(ticks)))  # (the time module's)
    P1 = smooth(*args, **kw)[0]
    assert len(calls0) > 3 and sum(n for n, _ in calls0) > 4000  # (well past a 2000-point probe)
    assert seen == calls0
    assert P1.tobytes() == P0.tobytes()


def test_sample_variations_one_call_same_bits():
    """:func:`meshing.smooth._sample_variations`: the variations of triangles and quads (and of an empty
    request) from one call of the model, the bits of :func:`_variation` request by request."""
    model = unit_square_linear()
    rng = np.random.default_rng(5)
    P = rng.random((40, 2)) * 0.8 + 0.1
    T = np.array([rng.choice(40, 3, replace=False) for _ in range(30)])
    Qd = np.array([rng.choice(40, 4, replace=False) for _ in range(20)])
    n_calls = [0]
    comp = model.compositions

    def counting(pts, reg):
        n_calls[0] += 1
        return comp(pts, reg)

    reqs = [(0, P[T[:12]], np.zeros(12, np.int64)), (1, P[Qd], np.zeros(20, np.int64)),
            (0, P[T[:0]], np.zeros(0, np.int64)), (0, P[T[12:]], np.zeros(18, np.int64))]
    model.compositions = counting
    try:
        got = sm._sample_variations(model, reqs)
    finally:
        del model.compositions
    assert n_calls[0] == 1
    assert [len(g) for g in got] == [12, 20, 0, 18]
    for g, E in zip(got, (T[:12], Qd, T[:0], T[12:])):
        assert g.tobytes() == sm._variation(model, P, E, np.zeros(len(E), np.int64)).tobytes()
    assert (got[0] > 0).all()
    assert sm._sample_variations(model, []) == []


def test_point_evaluator_threshold_same_bits():
    """:class:`meshing.pointmemo.PointEvaluator` with ``min_cost`` inf (never deduplicates) and 0 (always):
    the same bits."""
    model = disk_in_square()
    ev = pm.PointEvaluator(model, probe=10, min_cost=math.inf)
    pts = np.repeat(np.random.default_rng(0).uniform(0, 1, (20, 2)), 3, axis=0)
    reg = np.zeros(len(pts), np.int64)
    a = ev(pts, reg)
    a = ev(pts, reg)  # after the probe: direct (min_cost inf)
    b = pm.PointEvaluator(model, probe=10, min_cost=0.0)
    b(pts, reg)
    assert ev.min_cost == math.inf and b.min_cost == 0.0
    assert a.tobytes() == b(pts, reg).tobytes()


def test_in_sorted_is_isin():
    rng = np.random.default_rng(1)
    keys = np.unique(rng.integers(0, 1000, 300))
    x = rng.integers(-5, 1005, 5000)
    assert np.array_equal(sm._in_sorted(x, keys), np.isin(x, keys))
    assert not sm._in_sorted(x, np.zeros(0, np.int64)).any()


def test_generate_templates_stage_unchanged_by_shortcuts(monkeypatch):
    """The whole templates smoothing stage (flip, smooth, flip with the bounds and angles passed along)
    gives the same mesh with every shortcut off."""
    model = disk_in_square()
    tree = _tree(model, 5, 0.15)
    m1 = generate_mesh(model, tree, smooth=True)
    monkeypatch.setattr(sm, "_MOVE_GROWTH", math.inf)
    monkeypatch.setattr(generate, "_smooth", functools.partial(smooth_reference, pre_project=False))
    monkeypatch.setattr(sm, "_locally_delaunay", lambda A, B, C, D: np.zeros(len(A), bool))
    m0 = generate_mesh(model, tree, smooth=True)
    assert m1.points.tobytes() == m0.points.tobytes()
    assert m1.blocks[0].nodes.tobytes() == m0.blocks[0].nodes.tobytes()
    assert m1.info["smoothing"]["accepted"] == m0.info["smoothing"]["accepted"]
