"""The vectorised fast paths give the same numbers, bit for bit, as the plain computations they replace:
d_max from the samples' bounding box against every pair, quadrant samples against plain broadcasting,
chunked compositions against one call per region over all points."""

from __future__ import annotations

import math

import numpy as np
import pytest

from meshing.sampling import _dmax_block, grid_unit, quadrant_samples


def _all_pairs(v: np.ndarray) -> np.ndarray:
    """max over i < j of ||v_i - v_j|| through one (g, pairs, k) einsum (the former implementation)."""
    g, s, k = v.shape
    if s < 2:
        return np.zeros(g)
    iu, ju = np.triu_indices(s, 1)
    d = v[:, iu, :] - v[:, ju, :]
    return np.sqrt(np.einsum("gpk,gpk->gp", d, d).max(axis=1))


@pytest.mark.parametrize("k", [1, 2, 3, 4, 6])
@pytest.mark.parametrize("s", [1, 2, 5, 25, 33])
def test_dmax_block_equals_all_pairs(k: int, s: int) -> None:
    rng = np.random.default_rng(10 * k + s)
    g = 400
    cases = [
        rng.random((g, s, k)) * rng.choice([1e-9, 1e-3, 1.0, 1e4], size=(g, 1, 1)),  # generic: pair path
        np.round(rng.random((g, s, k)), 1),  # many ties
    ]
    x = rng.random((g, s, 1))
    cases.append(np.concatenate([x, 1.0 - x] + [0.0 * x] * (k - 2), axis=2)[:, :, :k])  # on a line
    nan = rng.random((g, s, k))
    nan[::5, 0, 0] = np.nan
    cases.append(nan)
    for v in cases:
        got = _dmax_block(v)
        want = _all_pairs(v)
        assert got.shape == (g,)
        assert np.array_equal(got, want, equal_nan=True)


def test_dmax_fast_path_is_taken_on_two_materials(monkeypatch: pytest.MonkeyPatch) -> None:
    """Two fractions summing to one lie on a line: the extreme pair attains the bounding-box diagonal and
    no group goes pair by pair; generic 3-material samples do (and still agree with every pair)."""
    import meshing.sampling as sampling

    rows: list[int] = []
    real = sampling._dmax_sq_pairs
    monkeypatch.setattr(sampling, "_dmax_sq_pairs", lambda v: (rows.append(v.shape[0]), real(v))[1])
    rng = np.random.default_rng(0)
    x = rng.random((1000, 25, 1))
    v = np.concatenate([x, 1.0 - x], axis=2)
    assert np.array_equal(sampling._dmax_block(v), _all_pairs(v))
    assert rows == []
    w = rng.random((1000, 25, 3))
    assert np.array_equal(sampling._dmax_block(w), _all_pairs(w))
    assert sum(rows) > 0


@pytest.mark.parametrize("n", [2, 3, 5])
def test_quadrant_samples_equal_broadcast(n: int) -> None:
    rng = np.random.default_rng(n)
    lo = rng.random((300, 2)) * 1e3 - 500.0
    side = rng.random(300) * 10.0
    want = lo[:, None, :] + side[:, None, None] * grid_unit(n)[None, :, :]
    got = quadrant_samples(lo, side, n)
    assert got.shape == (300, n * n, 2)
    assert np.array_equal(got, want)
    assert quadrant_samples(np.zeros((0, 2)), np.zeros(0), n).shape == (0, n * n, 2)


def test_chunked_compositions_equal_one_call_per_region() -> None:
    """A graded plate with a uniform inclusion, more points than three chunks, some outside."""
    bd = pytest.importorskip("build123d")
    import features.model as fm
    from features.functions import Graded, Uniform
    from features.hft import Feature, Model
    from features.laws import Exponential
    from features.materials import Material
    from features.sources import Source

    plate = bd.Rectangle(2.0, 1.0, align=bd.Align.MIN).face()
    left = plate.edges().sort_by(bd.Axis.X)[0]
    graded = Graded([Source(left, [1.0, 0.0], law=Exponential(rate=2.0)),
                     Source((1.8, 0.8), [0.0, 1.0])])
    disc = bd.Pos(0.5, 0.5) * bd.Circle(0.2)
    model = Model(Feature(plate, graded, "plate") | Feature(disc, Uniform([0.3, 0.7]), "disc"),
                  [Material("A", E=1.0, nu=0.3), Material("B", E=2.0, nu=0.3)])
    rng = np.random.default_rng(5)
    n = 3 * fm._COMPOSITION_CHUNK + 123
    pts = rng.random((n, 2)) * [2.4, 1.4] - [0.2, 0.2]
    reg = model.regions_of(pts)
    assert (reg < 0).any() and set(np.unique(reg[reg >= 0]).tolist()) == set(range(model.n_regions))
    got = model.compositions(pts, reg)
    want = np.full((n, model.n_materials), np.nan)
    size = model.tolerances.size
    for r in range(model.n_regions):
        m = reg == r
        want[m] = model.region_functions[r].compositions(pts[m], scale=size)
    assert np.array_equal(got, want, equal_nan=True)
    assert np.isnan(got[reg < 0]).all() and np.isfinite(got[reg >= 0]).all()
    # one region for every point: the unmasked path
    one = np.zeros(n, dtype=np.int64)
    assert np.array_equal(model.compositions(pts, one),
                          model.region_functions[0].compositions(pts, scale=size))


def test_grid_unit_is_shared_and_read_only():
    """grid_unit(n) is built once per n and cannot be changed through the returned array."""
    a, b = grid_unit(5), grid_unit(5)
    assert a is b and a.shape == (25, 2) and not a.flags.writeable
    assert a[0].tolist() == [0.0, 0.0] and a[4].tolist() == [1.0, 0.0] and a[-1].tolist() == [1.0, 1.0]
    with pytest.raises(ValueError):
        a[0, 0] = 1.0


def test_dmax_pairs_only_of_the_reaching_points(monkeypatch: pytest.MonkeyPatch) -> None:
    """Smooth 3-material compositions on quadrant grids (the quadtree's case): the groups that go pair by
    pair do so on the few points whose reach (distance bound to the bounding box's far corner) attains the
    extreme pair's value, and give every pair's maximum bit for bit; plateaus (ties) too."""
    import meshing.sampling as sampling

    widths: list[int] = []
    real = sampling._dmax_sq_pairs
    monkeypatch.setattr(sampling, "_dmax_sq_pairs", lambda v: (widths.append(v.shape[1]), real(v))[1])
    rng = np.random.default_rng(3)
    lo = rng.random((2000, 2)) * 10.0
    p = quadrant_samples(lo, rng.random(2000) * 0.5 + 0.01, 5)  # (2000, 25, 2)
    a = 0.5 + 0.4 * np.sin(p[..., 0]) * np.cos(0.7 * p[..., 1])
    b = (1.0 - a) * (0.5 + 0.5 * np.tanh(p[..., 0] - p[..., 1]))
    v = np.stack([a, b, 1.0 - a - b], axis=2)
    assert np.array_equal(sampling._dmax_block(v), _all_pairs(v))
    assert widths and max(widths) < 25 and min(widths) == 2
    flat = np.round(v, 2)  # plateaus: many points share the extreme values
    assert np.array_equal(sampling._dmax_block(flat), _all_pairs(flat))


@pytest.mark.parametrize("crossings", [False, True])
def test_cells_samples_equal_cell_samples(crossings: bool) -> None:
    """Many cells at once (hole-free polygons made in one shapely call, cells with holes one by one)
    give cell_samples' arrays bit for bit: random convex cells in random boxes, grid points on their
    sides included, and cells with a square hole."""
    from meshing.sampling import cell_samples, cells_samples

    rng = np.random.default_rng(7)
    rings, boxes = [], []
    for k in range(300):
        lo = rng.random(2) * 100.0
        s = rng.random() * 3.0 + 0.1
        box = np.array([lo[0], lo[1], lo[0] + s, lo[1] + s])
        if k % 3 == 0:  # the box minus a corner triangle: grid points on the cut and on the sides
            r = (np.array([[0, 0], [1, 0], [1, 0.5], [0.5, 1], [0, 1]]) * s + lo,)
        elif k % 3 == 1:  # a random convex polygon
            a = np.sort(rng.random(rng.integers(3, 9)) * 2 * np.pi)
            r = ((0.5 + 0.45 * np.column_stack([np.cos(a), np.sin(a)])) * s + lo,)
        else:  # the box with a hole
            outer = np.array([[0, 0], [1, 0], [1, 1], [0, 1]]) * s + lo
            hole = np.array([[0.25, 0.25], [0.25, 0.75], [0.75, 0.75], [0.75, 0.25]]) * s + lo
            r = (outer, hole)
        rings.append(r)
        boxes.append(box)
    got = cells_samples(rings, np.array(boxes), 5, crossings=crossings)
    assert len(got) == 300
    for r, b, g in zip(rings, boxes, got):
        want = cell_samples(r, b, 5, crossings=crossings)
        assert g.shape == want.shape and g.tobytes() == want.tobytes()
    assert cells_samples([], np.zeros((0, 4)), 5) == []


def test_weighted_points_equal_einsum() -> None:
    """meshing.verify.weighted_points is np.einsum("pc,mcd->mpd") bit for bit for every weight table
    the mesher samples with (28-point lattice, smoothing's 10 points and bilinear 16, Dunavant 7)."""
    from meshing.generate import DUNAVANT7
    from meshing.smooth import _BARY, _BIL
    from meshing.verify import lattice_barycentric, weighted_points

    rng = np.random.default_rng(7)
    for W in (lattice_barycentric(6), lattice_barycentric(3), _BARY, _BIL, DUNAVANT7[0]):
        for m in (0, 1, 5, 1200):
            X = (rng.random((m, W.shape[1], 2)) - 0.3) * 10.0 ** rng.uniform(-4, 4)
            X[::7, 0] = -0.0
            want = np.einsum("pc,mcd->mpd", W, X)
            got = weighted_points(W, X)
            assert got.shape == want.shape == (m, len(W), 2)
            assert got.tobytes() == want.tobytes()
            assert got.flags.c_contiguous


class _Graded:
    """Three materials graded nonlinearly in x and y, region 1 shifted (a jump across the interface)."""

    n_materials = 3

    def compositions(self, points: np.ndarray, regions: np.ndarray) -> np.ndarray:
        x, y = points[:, 0], points[:, 1]
        a = 0.5 + 0.4 * np.sin(3.0 * x + 0.3 * regions) * np.cos(2.0 * y)
        b = (1.0 - a) * (0.5 + 0.5 * np.tanh(4.0 * (y - 0.5)))
        return np.stack([a, b, 1.0 - a - b], axis=1)


def _elements(rng: np.random.Generator, m: int, nc: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    P = rng.random((3 * m + 4, 2))
    E = np.stack([rng.choice(len(P), nc, replace=False) for _ in range(m)]) if m else np.zeros((0, nc), np.int64)
    return P, E.astype(np.int64), rng.integers(0, 2, m)


def _pairs_reference(model, P, E, reg) -> np.ndarray:
    """Every pair's explicit difference (the former verify._max_pairwise)."""
    from meshing.verify import lattice_weights, weighted_points

    W = lattice_weights(E.shape[1])
    pts = weighted_points(W, P[E])
    c = model.compositions(pts.reshape(-1, 2), np.repeat(reg, len(W))).reshape(len(E), len(W), -1)
    diff = c[:, :, None, :] - c[:, None, :, :]
    return np.sqrt(np.max(np.einsum("mijk,mijk->mij", diff, diff), axis=(1, 2)))


@pytest.mark.parametrize("nc", [3, 4])
def test_lattice_variation_is_the_pairwise_d_max(nc: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """meshing.verify.lattice_variation (the zone's, the delaunay run's and element_variation's one
    measure): the pairwise d_max within rounding of the explicit differences; the same bits in any
    blocking, with the zone's deduplicating evaluator, and per element of element_variation; with a
    bound it reports more than the bound exactly when d_max does."""
    import meshing.pointmemo as pm
    import meshing.verify as vf
    from meshing.mesh import ElementBlock, Mesh

    rng = np.random.default_rng(nc)
    model = _Graded()
    P, E, reg = _elements(rng, 700, nc)
    got = vf.lattice_variation(model, P, E, reg)
    assert got.shape == (700,) and np.all(got > 0)
    np.testing.assert_allclose(got, _pairs_reference(model, P, E, reg), rtol=0, atol=1e-10)
    assert vf.lattice_variation(model, P, E[:0], reg[:0]).shape == (0,)
    # blocking of the values and of the pairs
    monkeypatch.setattr(vf, "LATTICE_CHUNK", 7)
    assert vf.lattice_variation(model, P, E, reg, points_chunk=33).tobytes() == got.tobytes()
    monkeypatch.undo()
    # the deduplicating evaluator (neighbours share lattice points: here the shared corners)
    monkeypatch.setattr(pm, "DEDUP_MIN_COST", 0.0)
    ev = pm.PointEvaluator(model, probe=10)
    assert vf.lattice_variation(model, P, E, reg, values=ev).tobytes() == got.tobytes()
    assert ev.cost is not None
    monkeypatch.undo()
    # the bound: above it exactly where d_max is, the range bound (>= d_max) below it otherwise
    for b in (np.median(got), np.full(700, 0.5 * np.median(got))):
        fast = vf.lattice_variation(model, P, E, reg, bound=b)
        assert np.array_equal(fast > b, got > b)
        assert np.all(fast >= got - 1e-12)
        assert np.array_equal(fast[got > b], got[got > b])
    # element_variation is this measure per block
    kind = "triangle" if nc == 3 else "quad"
    mesh = Mesh(P, (ElementBlock(kind, E),), reg, np.zeros((len(P), 3)), np.zeros((len(E), 3)),
                ("a", "b"), ("m0", "m1", "m2"))
    assert vf.element_variation(mesh, model).tobytes() == got.tobytes()


def test_point_ids_by_sort_equal_the_tree_query() -> None:
    """triangulate._Points.ids_of (exact rows by a sort, the rest by the tree) gives the tree's nearest
    point within tol for table rows, -0.0 variants, near and far points; with equal rows in the table the
    tree decides alone."""
    from meshing.triangulate import _Points

    rng = np.random.default_rng(3)
    tol = 1e-6
    Pt = _Points(tol)
    Pt.add(rng.random((3000, 2)) * 100.0 - 50.0)
    Pt.add(np.array([[0.0, 1.0], [2.0, 0.0]]))
    q = np.vstack([Pt.xy[rng.integers(0, len(Pt.xy), 5000)], [[-0.0, 1.0], [2.0, -0.0]],
                   Pt.xy[:50] + 0.3 * tol, Pt.xy[50:60] + [0.0, 0.9 * tol]])
    d, want = Pt.tree.query(q, distance_upper_bound=tol)
    assert np.all(np.isfinite(d))
    got = Pt.ids_of(q, tol)
    assert got is not None and got.dtype == np.int64 and np.array_equal(got, want)
    assert Pt.ids_of(np.vstack([q, [[1e3, 1e3]]]), tol) is None
    dup = _Points(tol)
    dup.xy = np.vstack([Pt.xy, Pt.xy[:3]])
    d2, want2 = dup.tree.query(q, distance_upper_bound=tol)
    assert np.array_equal(dup.ids_of(q, tol), want2)


@pytest.mark.parametrize("k", [1, 2, 3, 5, 7, 8, 11])
def test_smoothing_variation_equals_the_pairwise_sums(k: int) -> None:
    """smooth._variation (explicit sums of the k squares for k < 8, numpy's sum over the last axis
    otherwise) equals max over pairs of ((v_j - v_i)**2).sum(-1) bit for bit, triangles and quads."""
    import meshing.smooth as sm

    rng = np.random.default_rng(k)
    for nc, W in ((3, sm._BARY), (4, sm._BIL)):
        P, E, reg = _elements(rng, 900, nc)
        vals = rng.random((900 * len(W), k)) * rng.choice([1e-6, 1.0, 1e3])
        vals[5] = np.nan

        def ev(pts: np.ndarray, rg: np.ndarray) -> np.ndarray:
            assert pts.shape == (900 * len(W), 2)
            return vals

        got = sm._variation(None, P, E, reg, ev)
        c = vals.reshape(900, len(W), k)
        iu, ju = np.triu_indices(len(W), 1)
        d = c[:, ju] - c[:, iu]
        want = np.sqrt(np.maximum(0.0, (d * d).sum(-1).max(axis=1)))
        assert got.tobytes() == want.tobytes()
        assert np.isnan(got[0]) and np.isfinite(got[1:]).all()


class _NearlyUniform:
    """Two materials, a = 0.3 + eps x: the variation of an element is sqrt(2) eps (its x-range), far below
    the rounding of |a|^2 + |b|^2 - 2 a.b (~1e-8 in the root); eps = 0 is a uniform composition."""

    n_materials = 2

    def __init__(self, eps: float) -> None:
        self.eps = eps

    def compositions(self, points: np.ndarray, regions: np.ndarray) -> np.ndarray:
        a = 0.3 + self.eps * points[:, 0]
        return np.stack([a, 1.0 - a], axis=1)


@pytest.mark.parametrize("eps", [0.0, 1e-9, 1e-6])
def test_lattice_variation_of_tiny_variations(eps: float) -> None:
    """Tiny variations are measured to rounding of the differences, not of the squared norms: the exact
    sqrt(2) eps x-range (the lattice holds the corners), 0 for a uniform composition."""
    import meshing.verify as vf

    rng = np.random.default_rng(5)
    P, E, reg = _elements(rng, 300, 3)
    got = vf.lattice_variation(_NearlyUniform(eps), P, E, reg)
    X = P[E][:, :, 0]
    want = math.sqrt(2.0) * eps * (X.max(axis=1) - X.min(axis=1))
    if eps == 0.0:
        assert np.all(got == 0.0)
    else:
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-15)
