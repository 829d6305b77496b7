"""meshing.smooth tests its full and half steps together (one pass of mean ratio, angle and chord tests,
two projection calls per colour set): the same bits as trying them one after the other (the frozen
form of main 6f45e45, tests/smooth_reference.py), on randomly perturbed meshes of the synthetic models
with triangles and quads, tight and loose alpha (fidelity and chord refusals), and the caches passed in."""

from __future__ import annotations

import numpy as np
import pytest

import meshing.smooth as sm
from smooth_reference import smooth_reference
from synthetic import disk_in_square, lone_disk, tangent_circle, unit_square_linear
from meshing.balance import balanced
from meshing.quadtree import build_quadtree
from meshing.smooth import element_variations, smooth
from meshing.triangulate import triangulate


def _perturbed(model, res, alpha, quads, seed, scale):
    """A triangulation of ``model`` whose free interior nodes are moved at random by up to ``scale`` of
    their shortest edge (no element inverted), so that the smoothing has much to do."""
    tree = balanced(build_quadtree(model, res, alpha, max_level=res + 2), model)
    tri = triangulate(model, tree, quads=quads)
    P = tri.points.copy()
    T, Q = tri.triangles, tri.quads
    E = np.vstack([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]] + ([Q[:, [0, 1]], Q[:, [1, 2]], Q[:, [2, 3]], Q[:, [3, 0]]]
                                                               if len(Q) else []))
    ln = np.hypot(*(P[E[:, 0]] - P[E[:, 1]]).T)
    short = np.full(len(P), np.inf)
    np.minimum.at(short, E.ravel(), np.repeat(ln, 2))
    on_curve = np.zeros(len(P), bool)
    for cn in tri.curve_nodes:
        on_curve[cn] = True
    free = np.flatnonzero(~tri.fixed & ~on_curve & np.isfinite(short))
    rng = np.random.default_rng(seed)
    d = rng.uniform(-1, 1, (len(free), 2)) * (scale * short[free])[:, None]
    for _ in range(8):  # halve the moves until no triangle (nor quad corner triangle) is inverted
        Pn = P.copy()
        Pn[free] += d
        ct = np.vstack([T] + ([Q[:, [0, 1, 2]], Q[:, [1, 2, 3]], Q[:, [2, 3, 0]], Q[:, [3, 0, 1]]] if len(Q) else []))
        a, b, c = Pn[ct[:, 0]], Pn[ct[:, 1]], Pn[ct[:, 2]]
        if ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]) > 0).all():
            P = Pn
            break
        d *= 0.5
    return tri, P, dict(alpha=float(alpha), chord_tolerance=tri.info["chord_tolerance"])


def _same(a, b):
    Pa, sa = a
    Pb, sb = b
    assert Pa.tobytes() == Pb.tobytes()
    for k in ("variation", "variation_bound", "tri_angles"):
        assert (k in sa) == (k in sb)
        if k in sa:
            assert np.asarray(sa[k]).tobytes() == np.asarray(sb[k]).tobytes(), k
    for k in ("accepted", "refused_fidelity", "refused_chord", "n_movable", "n_sliding", "n_colours"):
        assert sa[k] == sb[k], k


CASES = [  # model, res, alpha, quads, seed, perturbation
    (disk_in_square, 5, 0.2, False, 0, 0.3),
    (disk_in_square, 5, 0.05, False, 1, 0.3),
    (disk_in_square, 5, 0.1, True, 2, 0.25),
    (tangent_circle, 5, 0.15, False, 3, 0.3),
    (lone_disk, 5, 0.1, True, 4, 0.3),
    (unit_square_linear, 4, 0.1, False, 5, 0.35),
]


@pytest.mark.parametrize("case", range(len(CASES)))
def test_merged_steps_same_bits_as_sequential(case):
    factory, res, alpha, quads, seed, scale = CASES[case]
    model = factory()
    tri, P, kw = _perturbed(model, res, alpha, quads, seed, scale)
    args = (model, P, tri.triangles, tri.tri_region, tri.curve_nodes, tri.fixed)
    kw.update(quads=tri.quads, quad_region=tri.quad_region, iterations=3)
    a = smooth(*args, **kw)
    _same(a, smooth_reference(*args, **kw))
    _same(a, smooth_reference(*args, **kw, pre_project=False))
    assert sum(a[1]["accepted"]) > 0
    # with the caches given (exact values of some elements, bounds, angles), as generate_mesh passes them
    m = len(tri.triangles) + len(tri.quads)
    V = element_variations(model, P, tri.triangles, tri.tri_region, tri.quads, tri.quad_region)
    rng = np.random.default_rng(seed)
    V[rng.random(m) < 0.5] = np.nan
    Ub = np.where(np.isnan(V), np.where(rng.random(m) < 0.5, np.inf, alpha * rng.uniform(0.5, 1.5, m)), np.nan)
    kw.update(variation=V, variation_bound=Ub, tri_angles=sm._min_angle(P, tri.triangles))
    _same(smooth(*args, **kw), smooth_reference(*args, **kw))


def test_cases_reach_every_branch():
    """The cases above refuse moves for fidelity (a full step refused for fidelity, then its half step
    sampled after it) and for the chords, and take half steps."""
    fid = chord = half = after = 0
    for factory, res, alpha, quads, seed, scale in CASES:
        model = factory()
        tri, P, kw = _perturbed(model, res, alpha, quads, seed, scale)
        P1, st = smooth(model, P, tri.triangles, tri.tri_region, tri.curve_nodes, tri.fixed, quads=tri.quads,
                        quad_region=tri.quad_region, iterations=3, **kw)
        fid += st["refused_fidelity"]
        chord += st["refused_chord"]
        half += st["half_steps"]
        after += st["half_after_fidelity"]
    assert fid > 0 and chord > 0 and half > 0 and after > 0


def test_lipschitz_given_once():
    """generate_mesh asks the regions' Lipschitz bounds once for its flips and smoothing: flip_edges and
    smooth given them (region_lipschitz) do what they do asking the model themselves."""
    model = disk_in_square()
    tri, P, kw = _perturbed(model, 5, 0.1, False, 6, 0.3)
    L = sm.region_lipschitz(model)
    assert L.shape == (model.n_regions,) and np.isfinite(L).all()
    cons = np.vstack([np.column_stack([c[:-1], c[1:]]) for c in tri.curve_nodes if len(c) >= 2])
    T1, f1 = sm.flip_edges(model, P, tri.triangles, tri.tri_region, cons, alpha=kw["alpha"], lipschitz=L)
    T0, f0 = sm.flip_edges(model, P, tri.triangles, tri.tri_region, cons, alpha=kw["alpha"])
    assert sum(f0["flips"]) > 0 and np.array_equal(T0, T1) and f0["flips"] == f1["flips"]
    assert f0["variation"].tobytes() == f1["variation"].tobytes()
    args = (model, P, T1, tri.tri_region, tri.curve_nodes, tri.fixed)
    _same(smooth(*args, **kw, lipschitz=L), smooth(*args, **kw))


def test_quality_column_sums_same_bits():
    """_mean_ratio_xy and _min_angle_xy add the two coordinates' products column by column: the bits of
    numpy's (a * b).sum(1), signed zeros, degenerate and inverted triangles included."""
    rng = np.random.default_rng(11)
    n = 20000
    P = [rng.normal(size=(n, 2)) * np.exp(rng.normal(size=(n, 1)) * 3) for _ in range(3)]
    P[0][:500] = -0.0
    P[1][:500] = 0.0
    P[2][500:1000] = P[0][500:1000]  # degenerate: two corners equal
    P[1][1000:1500, 0] = -0.0
    P[2][1500:2000] = 2 * P[1][1500:2000] - P[0][1500:2000]  # collinear

    def mean_ratio_ref(p0, p1, p2):
        u, v, w = p1 - p0, p2 - p1, p0 - p2
        area = 0.5 * (u[:, 0] * (-w[:, 1]) - u[:, 1] * (-w[:, 0]))
        l2 = (u * u).sum(1) + (v * v).sum(1) + (w * w).sum(1)
        return 4.0 * sm._S3 * area / np.maximum(l2, 1e-300)

    def min_angle_ref(A, B, C):
        out = np.full(len(A), np.inf)
        area = None
        for p, q, r in ((A, B, C), (B, C, A), (C, A, B)):
            u, v = q - p, r - p
            cross = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
            if area is None:
                area = cross
            out = np.minimum(out, np.arctan2(np.abs(cross), (u * v).sum(1)))
        return np.where(area > 0, out, -1.0)

    assert sm._mean_ratio_xy(*P).tobytes() == mean_ratio_ref(*P).tobytes()
    assert sm._min_angle_xy(*P).tobytes() == min_angle_ref(*P).tobytes()
    assert (sm._min_angle_xy(*P) == -1.0).any() and (sm._min_angle_xy(*P) > 0).any()


def test_at_candidates_flat_writes():
    """_at_candidates' take and flat writes: the corners of X0[:, rows] with X[mc, arange] = cand[owner]."""
    rng = np.random.default_rng(12)
    t, s = 3000, 400
    X0 = rng.normal(size=(3, t, 2))
    mc = rng.integers(0, 3, t)
    owner = rng.integers(0, s, t)
    cand = rng.normal(size=(s, 2))
    rows = np.sort(rng.choice(t, 1100, replace=False))
    ref = X0.copy()
    ref[mc, np.arange(t)] = cand[owner]
    assert sm._at_candidates(X0, mc, owner, cand, None).tobytes() == ref.tobytes()
    ref = X0[:, rows]
    ref[mc[rows], np.arange(len(rows))] = cand[owner[rows]]
    got = sm._at_candidates(X0, mc, owner, cand, rows)
    assert got.tobytes() == ref.tobytes()
    assert (X0 == np.asarray(X0)).all() and not np.shares_memory(got, X0)


def _comp_variation_gathered(comp):
    """The gathered-pairs form of _comp_variation (main 6f45e45), the reference of its point-by-point one."""
    m, p, k = comp.shape
    iu, ju = sm._PAIRS[p]
    best = np.zeros(m)
    if k < 8:
        ct = np.ascontiguousarray(comp.transpose(2, 0, 1))
        for lo in range(0, m, 512):
            d = ct[:, lo:lo + 512, ju] - ct[:, lo:lo + 512, iu]
            d *= d
            s = d[0] + 0.0
            for j in range(1, k):
                s += d[j]
            best[lo:lo + 512] = np.maximum(0.0, s.max(axis=1))
        return np.sqrt(best)
    for lo in range(0, m, 512):
        d = comp[lo:lo + 512, ju, :] - comp[lo:lo + 512, iu, :]
        best[lo:lo + 512] = np.maximum(0.0, (d * d).sum(-1).max(axis=1))
    return np.sqrt(best)


@pytest.mark.parametrize("p", [10, 16])
def test_comp_variation_same_bits(p):
    """_comp_variation point by point (from 512 elements, chunks of 4096) gives the gathered pairs' bits:
    signed zeros, equal values, NaN rows, 1-3 and 9 values, every size around the thresholds."""
    rng = np.random.default_rng(p)
    for m in (0, 1, 511, 512, 1500, 4096, 4097, 9000):
        for k in (1, 2, 3, 9):
            comp = rng.normal(size=(m, p, k)) * np.exp(rng.normal(size=(m, 1, 1)))
            comp[:7] = -0.0
            comp[7:9] = 1.0
            comp[9:11, 3] = np.nan
            got = sm._comp_variation(comp)
            assert got.tobytes() == _comp_variation_gathered(comp).tobytes(), (m, k)
    # the value itself: the largest distance between two sampled values
    comp = rng.normal(size=(600, p, 2))
    ref = np.sqrt(((comp[:, :, None, :] - comp[:, None, :, :]) ** 2).sum(-1)).reshape(600, -1).max(axis=1)
    assert np.allclose(sm._comp_variation(comp), ref, rtol=1e-14, atol=0)
