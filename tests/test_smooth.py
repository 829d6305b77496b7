"""meshing.smooth: relocation improves quality, keeps conformity, boundary, fixed vertices and fidelity."""

from __future__ import annotations

import numpy as np
import pytest

from meshcheck import check_area, check_boundary, check_conforming, check_fidelity, check_regions
from synthetic import ALL_FACTORIES, disk_in_square, lone_disk, unit_square_linear
from meshing.balance import balanced
from meshing.generate import generate_mesh
from meshing.quadtree import build_quadtree
from meshing.quality import element_quality
from meshing.smooth import element_variations, flip_edges, independent_sets, smooth
from meshing.triangulate import triangulate


def _tree(model, res=6, alpha=0.2):
    return balanced(build_quadtree(model, res, alpha, max_level=res + 2), model)


def _tri_mean_ratio(P, T):
    q = P[T]
    u, v = q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]
    a = 0.5 * (u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
    l2 = (u * u).sum(1) + (v * v).sum(1) + ((q[:, 2] - q[:, 1]) ** 2).sum(1)
    return 4 * np.sqrt(3) * a / l2


def test_independent_sets():
    rng = np.random.default_rng(1)
    pts = rng.random((300, 2))
    from scipy.spatial import Delaunay

    T = Delaunay(pts).simplices
    E = np.unique(np.sort(np.vstack([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]), axis=1), axis=0)
    c = independent_sets(len(pts), E)
    assert (c >= 0).all()
    assert not np.any(c[E[:, 0]] == c[E[:, 1]])
    assert np.array_equal(c, independent_sets(len(pts), E))  # deterministic


@pytest.mark.parametrize("name", ["disk_in_square", "lone_disk", "tangent_circle", "sliver"])
def test_smooth_invariants(monkeypatch, name):
    # the leaf pieces' mesh (whose cache entries it compares; on the region pieces' lone_disk mesh a cached
    # value certifies a move that the on-demand run samples, so their caches differ there, not the moves)
    monkeypatch.setattr("meshing.triangulate.TEMPLATES_WITHOUT_PIECES", False)
    model = ALL_FACTORIES[name]()
    tree = _tree(model)
    tri = triangulate(model, tree)
    P0 = tri.points
    q0 = _tri_mean_ratio(P0, tri.triangles)
    P, stats = smooth(model, P0, tri.triangles, tri.tri_region, tri.curve_nodes, tri.fixed,
                      alpha=tree.alpha, chord_tolerance=tri.info["chord_tolerance"])
    q1 = _tri_mean_ratio(P, tri.triangles)
    assert (q1 > 0).all()  # nothing inverted
    assert q1.min() >= q0.min() - 1e-12  # the worst element never gets worse
    assert q1.mean() > q0.mean()
    assert sum(stats["accepted"]) > 0
    # fixed nodes (model vertices, curve ends) did not move
    assert np.array_equal(P[tri.fixed], P0[tri.fixed])
    # boundary nodes stay within the chord tolerance of their curve
    ctol = tri.info["chord_tolerance"]
    for ci, cn in enumerate(tri.curve_nodes):
        q = model.project(P[cn], np.full(len(cn), ci))
        assert np.hypot(*(q - P[cn]).T).max() <= ctol * 1.0001
    # the cache returned equals a fresh computation where it is not stale (NaN); without a cache given,
    # the entries are computed on demand: the same points as with the full cache given
    v = stats["variation"]
    ok = ~np.isnan(v)
    np.testing.assert_allclose(v[ok], element_variations(model, P, tri.triangles, tri.tri_region)[ok], atol=1e-12)
    v0 = element_variations(model, P0, tri.triangles, tri.tri_region)
    P2, stats2 = smooth(model, P0, tri.triangles, tri.tri_region, tri.curve_nodes, tri.fixed,
                        alpha=tree.alpha, chord_tolerance=tri.info["chord_tolerance"], variation=v0)
    assert P2.tobytes() == P.tobytes() and stats2["accepted"] == stats["accepted"]
    v2 = stats2["variation"]
    assert (~np.isnan(v2)).sum() > 0
    ok2 = ~np.isnan(v2)
    np.testing.assert_allclose(v2[ok2], element_variations(model, P, tri.triangles, tri.tri_region)[ok2], atol=1e-12)
    assert np.array_equal(v[ok], v2[ok])


@pytest.mark.parametrize("name", sorted(ALL_FACTORIES))
def test_generate_smoothed_checks(name):
    model = ALL_FACTORIES[name]()
    alpha = 0.15
    tree = _tree(model, 5, alpha)
    mesh = generate_mesh(model, tree, smooth=True)
    curved = name in {"disk_in_square", "tangent_circle", "lone_disk"}
    assert not check_conforming(mesh)
    assert not check_regions(mesh, model)
    assert not check_area(mesh, model, 2e-2 if curved else 1e-9)
    assert not check_boundary(mesh, model, 1.01 * mesh.info["chord_tolerance"])
    assert not check_fidelity(mesh, model, alpha)


def test_fidelity_guard_refuses_moves():
    """Tree built with alpha 0.3, meshed with a tight alpha 0.02: many elements already exceed it, so the
    guard must refuse moves, and the largest sampled variation never grows."""
    model = disk_in_square()  # Lipschitz sqrt(2)/0.4 in the ring
    tree = _tree(model, 5, 0.3)
    tree.alpha = 0.02
    mesh0 = generate_mesh(model, tree, smooth=False)
    mesh = generate_mesh(model, tree, smooth=True)
    assert mesh.info["smoothing"]["refused_fidelity"] > 0
    v0 = element_variations(model, mesh0.points, mesh0.blocks[0].nodes, mesh0.element_region)
    v1 = element_variations(model, mesh.points, mesh.blocks[0].nodes, mesh.element_region)
    assert v1.max() <= max(0.02, v0.max()) + 1e-12


def test_smoothing_keeps_alpha_on_dense_check():
    model = disk_in_square()
    alpha = 0.1
    tree = _tree(model, 4, alpha)
    assert not check_fidelity(generate_mesh(model, tree, smooth=False), model, alpha)
    assert not check_fidelity(generate_mesh(model, tree, smooth=True), model, alpha)


def test_flips_respect_constraints():
    model = lone_disk()
    tree = _tree(model, 5)
    tri = triangulate(model, tree, min_angle=0)  # the plain CDT pieces: the quality zone leaves no flips
    cons = np.vstack([np.column_stack([c[:-1], c[1:]]) for c in tri.curve_nodes])
    T, stats = flip_edges(model, tri.points, tri.triangles, tri.tri_region, cons, alpha=tree.alpha)
    assert sum(stats["flips"]) > 0
    E = np.sort(np.vstack([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]), axis=1)
    ek = set(map(tuple, E))
    # every constrained edge is still an edge
    assert all(tuple(sorted(e)) in ek for e in cons)
    assert (_tri_mean_ratio(tri.points, T) > 0).all()
    # the smallest angle did not decrease
    from meshing.smooth import _min_angle

    assert _min_angle(tri.points, T).min() >= _min_angle(tri.points, tri.triangles).min() - 1e-12


def test_min_angle_improves_on_curved_model():
    model = lone_disk()
    tree = _tree(model, 7)
    raw = generate_mesh(model, tree, smooth=False)
    sm = generate_mesh(model, tree, smooth=True)
    a0 = element_quality(raw)["min_angle"]
    a1 = element_quality(sm)["min_angle"]
    # the zone is already Triangle quality (>= 26 degrees) and the templates keep 26.57: smoothing may
    # not lower the smallest angle and raises the average one
    assert a1.min() >= a0.min() - 1e-9
    assert a1.mean() > a0.mean()
    # the nodes that only template elements use did not move (default smooth_templates=False)
    assert sm.info["smooth_templates"] is False


def test_straight_model_keeps_templates_quality():
    model = unit_square_linear()
    tree = _tree(model, 5)
    mesh = generate_mesh(model, tree)
    assert element_quality(mesh)["min_angle"].min() >= 26.5


def test_template_only_nodes_stay_put():
    """By default the smoothing moves only nodes that a zone (Triangle/CDT) element uses."""
    model = lone_disk()
    tree = _tree(model, 6)
    tri = triangulate(model, tree)
    sm = generate_mesh(model, tree, smooth=True)
    st = tri.structured
    assert st is not None and st.any() and (~st).any()
    np.testing.assert_array_equal(sm.points[st], tri.points[st])
    assert not np.array_equal(sm.points[~st], tri.points[~st])
    full = generate_mesh(model, tree, smooth=True, smooth_templates=True)
    assert full.info["smooth_templates"] is True
    assert len(full.points) == len(sm.points)


def test_sample_cache_same_bits_as_fresh_sampling():
    """The per-element memo of sampled values (points whose weighted corners kept their bits are not
    evaluated again; the smoothing's until session 10, now tests/smooth_reference.py's) gives the bits of
    a fresh :func:`_variation`, for triangles and quads, one corner moved at a time, a request twice in
    one batch, and with the memo off."""
    from smooth_reference import _SampleCache

    from meshing.pointmemo import PointEvaluator
    from meshing.smooth import _variation

    model = unit_square_linear()
    rng = np.random.default_rng(3)
    P = rng.random((40, 2)) * 0.8 + 0.1
    T = np.array([rng.choice(40, 3, replace=False) for _ in range(30)])
    Qd = np.array([rng.choice(40, 4, replace=False) for _ in range(20)])
    for min_cost in (0.0, 1.0):  # memo on from the start / turned off after the probe
        cache = _SampleCache(PointEvaluator(model), (len(T), len(Qd)))
        cache.MIN_COST = min_cost
        cache.PROBE = 50
        for step in range(6):
            for kind, E in ((0, T), (1, Qd)):
                ids = rng.choice(len(E), 8, replace=False)
                reg = np.zeros(len(ids), np.int64)
                Pm = P.copy()
                Pm[E[ids, step % E.shape[1]]] += rng.normal(0, 0.01, (len(ids), 2))  # one corner each
                got = cache.variations([(kind, ids, Pm[E[ids]], reg), (kind, ids, P[E[ids]], reg)])
                assert got[0].tobytes() == _variation(model, Pm, E[ids], reg).tobytes()
                assert got[1].tobytes() == _variation(model, P, E[ids], reg).tobytes()
            P[rng.choice(40, 5, replace=False)] += 0.005  # some nodes move for good
        assert cache.on is (min_cost == 0.0)


def test_candidate_corners_repeated_node():
    """The check triangles at the candidates: every corner that is the moving node takes the candidate
    (also in a degenerate triangle repeating it), the same as moving the node in a copy of the points."""
    from meshing.smooth import _at_candidates

    rng = np.random.default_rng(0)
    P = rng.random((6, 2))
    S = np.array([0, 5])
    CT = np.array([[0, 1, 2], [3, 0, 4], [0, 0, 1], [5, 2, 3], [4, 1, 5]])
    owner = np.array([0, 0, 0, 1, 1])
    cand = rng.random((2, 2))
    Pn = P.copy()
    Pn[S] = cand
    mc = (CT == S[owner, None]).T
    X0 = P[CT.T]
    for rows in (None, np.array([1, 2, 4])):
        got = _at_candidates(X0, mc, owner, cand, rows)
        want = Pn[CT.T] if rows is None else Pn[CT[rows].T]
        assert np.array_equal(got, want)
    single = np.array([0, 1, 0, 0, 2])
    keep = np.array([0, 1, 3, 4])
    got = _at_candidates(X0[:, keep], single[keep], owner[keep], cand, None)
    assert np.array_equal(got, Pn[CT[keep].T])
