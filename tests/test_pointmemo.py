"""meshing.pointmemo: exact row deduplication and memos (checked against numpy's unique and plain dicts,
with hash collisions forced), and point_values equal to the model's own values with fewer evaluations."""

from __future__ import annotations

import numpy as np
import pytest

import meshing.pointmemo as pm
from meshing.pointmemo import RowMemo, point_values, row_hashes, unique_rows
from meshing.variation import variation_values
from synthetic import ALL_FACTORIES, Counting


def _rows(seed: int = 0, n: int = 500) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.random((n // 4, 3))
    rows = base[rng.integers(0, len(base), n)]
    rows[::7, 0] = 0.0
    rows[::11, 0] = -0.0  # -0.0 and 0.0 differ in their bits: two keys
    return rows


def _reference(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """first occurrence and inverse by the rows' bytes, with a plain dict."""
    seen: dict[bytes, int] = {}
    first, inv = [], []
    for i, r in enumerate(rows):
        k = r.tobytes()
        if k not in seen:
            seen[k] = len(first)
            first.append(i)
        inv.append(seen[k])
    return np.asarray(first), np.asarray(inv)


@pytest.mark.parametrize("collide", [False, True])
def test_unique_rows_matches_dict_reference(monkeypatch, collide):
    rows = _rows()
    if collide:  # every row hashes alike: the verification must still separate them
        monkeypatch.setattr(pm, "row_hashes", lambda r: np.zeros(len(r), np.uint64))
    first, inv = unique_rows(rows)
    rf, ri = _reference(rows)
    if not collide:
        np.testing.assert_array_equal(first, rf)
        np.testing.assert_array_equal(inv, ri)
    # always: bit-exact reconstruction, increasing first occurrences
    assert np.array_equal(rows[first][inv].view(np.int64), rows.view(np.int64))
    assert np.all(np.diff(first) > 0)
    assert len(first) >= len(rf)
    z = 0.0 * np.ones((1, 3))
    assert len(unique_rows(np.vstack([z, -z]))[0]) == 2


def test_row_hashes_depend_on_every_column_and_order():
    a = np.array([[1.0, 2.0, 3.0], [2.0, 1.0, 3.0], [1.0, 2.0, 4.0], [1.0, 2.0, 3.0]])
    h = row_hashes(a)
    assert h.dtype == np.uint64 and h[0] == h[3]
    assert len({int(x) for x in h[:3]}) == 3


@pytest.mark.parametrize("collide", [False, True])
def test_row_memo_returns_only_exact_keys(monkeypatch, collide):
    if collide:
        monkeypatch.setattr(pm, "row_hashes", lambda r: np.zeros(len(r), np.uint64))
    rows = np.unique(_rows(1), axis=0)
    memo = RowMemo(3)
    assert np.all(memo.lookup(rows) == -1)
    half = rows[: len(rows) // 2]
    memo.add(half, half.sum(axis=1))
    slot = memo.lookup(rows)
    known = slot >= 0
    # a stored key comes back with its own value; never a value of another key
    np.testing.assert_array_equal(memo.values(slot[known])[:, 0], rows[known].sum(axis=1))
    if not collide:
        assert known[: len(half)].all() and not known[len(half):].any()
        assert len(memo) == len(half)
    else:  # all keys share one hash: only the last one added keeps it
        assert known.sum() == 1 and known[len(half) - 1]
    if collide:
        return
    # growth past the first capacity keeps earlier entries
    many = np.column_stack([np.arange(3000.0), np.zeros(3000), np.ones(3000)])
    memo2 = RowMemo(3)
    memo2.add(many[:1500], many[:1500, :1])
    memo2.add(many[1500:], many[1500:, :1])
    np.testing.assert_array_equal(memo2.values(memo2.lookup(many))[:, 0], many[:, 0])


def test_point_values_equal_model_values_with_fewer_evaluations():
    model = ALL_FACTORIES["disk_in_square"]()
    rng = np.random.default_rng(3)
    pts = rng.random((400, 2))
    pts = pts[rng.integers(0, 400, 1200)]
    reg = model.regions_of(pts)
    reg = np.where(reg < 0, 0, reg)
    m = Counting(model)
    got = point_values(m, pts, reg)
    want = variation_values(model, model.compositions(pts, reg))
    assert np.array_equal(got, want, equal_nan=True)
    assert m.points == len(np.unique(np.column_stack([pts, reg]), axis=0)) < len(pts)


@pytest.mark.parametrize("min_cost,deduplicates", [(0.0, True), (float("inf"), False)])
def test_point_evaluator_probes_then_chooses(monkeypatch, min_cost, deduplicates):
    """The first call of >= probe points is evaluated directly and timed; later calls deduplicate only when
    the model's cost per point reaches DEDUP_MIN_COST. The values are the model's in every case."""
    monkeypatch.setattr(pm, "DEDUP_MIN_COST", min_cost)
    model = ALL_FACTORIES["disk_in_square"]()
    rng = np.random.default_rng(5)
    pts = rng.random((300, 2))
    pts = pts[rng.integers(0, 300, 900)]
    reg = np.maximum(model.regions_of(pts), 0)
    want = variation_values(model, model.compositions(pts, reg))
    m = Counting(model)
    ev = pm.PointEvaluator(m, probe=100)
    small = ev(pts[:50], reg[:50])  # below the probe: direct, not timed
    assert ev.cost is None and m.points == 50
    first = ev(pts, reg)  # probe: the first 100 points directly, the rest by the chosen way
    assert ev.cost is not None and ev.cost > 0
    n_first = m.points - 50
    rest = pts[100:], reg[100:]
    n_rest_unique = len(np.unique(np.column_stack([rest[0], rest[1]]), axis=0))
    assert n_first == 100 + (n_rest_unique if deduplicates else 800)
    again = ev(pts, reg)
    assert m.points - 50 - n_first == (len(np.unique(np.column_stack([pts, reg]), axis=0)) if deduplicates else 900)
    for got, w in ((small, want[:50]), (first, want), (again, want)):
        assert np.array_equal(got, w, equal_nan=True)


@pytest.mark.parametrize("min_cost,deduplicates", [(0.0, True), (float("inf"), False)])
def test_element_values_first_call_probes_then_uses_the_topology(min_cost, deduplicates):
    """The first element_values call of >= probe points evaluates the points of its first elements
    directly (the probe, timed) and the other elements by the chosen way: by the topology
    (lattice_unique) when the model is slow enough, else directly. The values are the model's bits."""
    from scipy.spatial import Delaunay

    from meshing.verify import lattice_weights, weighted_points

    model = ALL_FACTORIES["disk_in_square"]()
    rng = np.random.default_rng(11)
    xy = rng.uniform(0.05, 0.95, (120, 2))
    E = Delaunay(xy).simplices.astype(np.int64)
    reg = np.maximum(model.regions_of(xy[E].mean(axis=1)), 0)
    W = lattice_weights(3)
    p = len(W)
    pts = weighted_points(W, xy[E])
    want = variation_values(model, model.compositions(pts.reshape(-1, 2), np.repeat(reg, p))).reshape(len(E), p, -1)
    m = Counting(model)
    ev = pm.PointEvaluator(m, probe=100, min_cost=min_cost)
    got = ev.element_values(pts, E, reg, W)
    assert ev.cost is not None and ev.cost > 0
    assert np.array_equal(got, want, equal_nan=True)
    k = -(-100 // p)  # the probe's elements
    rest = pm.lattice_unique(W, E[k:], reg[k:], pts[k:].reshape(-1, 2))[0]
    assert m.points == k * p + (len(rest) if deduplicates else (len(E) - k) * p)
    assert len(rest) < (len(E) - k) * p  # neighbours share lattice points
    # below the probe: direct, not timed
    ev2 = pm.PointEvaluator(Counting(model), probe=10**6, min_cost=0.0)
    assert np.array_equal(ev2.element_values(pts, E, reg, W), want, equal_nan=True) and ev2.cost is None
