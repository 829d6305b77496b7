"""The session-8 fast paths of the small models' per-call overhead, against the general paths they skip."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from features.model import _box_areas_in


def _plain(geoms, poly):
    return shapely.area(shapely.intersection(geoms, poly))


def _rect_polygon(rng: np.random.Generator):
    """A rectilinear polygon with a hole, its vertices on the integer grid (box sides lie on its edges)."""
    cells = rng.random((8, 8)) < 0.55
    cells[3:5, 3:5] = True
    squares = [shapely.box(i, j, i + 1, j + 1) for i, j in zip(*np.nonzero(cells))]
    poly = shapely.union_all(squares)
    if poly.geom_type == "MultiPolygon":
        poly = max(poly.geoms, key=lambda g: g.area)
    hole = shapely.box(3.25, 3.25, 3.75, 3.75)
    return shapely.difference(poly, hole)


@pytest.mark.parametrize("seed", range(6))
def test_box_areas_in_matches_the_overlay(seed: int) -> None:
    rng = np.random.default_rng(seed)
    poly = _rect_polygon(rng) if seed % 2 == 0 else shapely.Point(4, 4).buffer(3.0, 64).difference(
        shapely.Point(4.5, 4).buffer(1.0, 32))
    shapely.prepare(poly)
    # grid-aligned boxes (sides on the polygon's edges: covered, touching from outside, cut) and random ones
    g = rng.integers(-1, 9, size=(150, 2)).astype(float)
    s = rng.choice([0.25, 0.5, 1.0, 2.0], size=150)
    xy = rng.uniform(-1, 9, size=(150, 2))
    w = rng.uniform(0.01, 2.0, size=150)
    b = np.vstack([np.column_stack([g, g + s[:, None]]), np.column_stack([xy, xy + w[:, None]])])
    geoms = shapely.box(b[:, 0], b[:, 1], b[:, 2], b[:, 3])
    full = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    got = _box_areas_in(geoms, full, poly)
    ref = _plain(geoms, poly)
    cov = shapely.covers(poly, geoms)
    meet = shapely.intersects(poly, geoms)
    assert cov.any() and (meet & ~cov).any() and (~meet).any()  # every branch is exercised
    # the overlay's own areas where it is computed, the box's where covered (the overlay's within rounding)
    assert np.array_equal(got[meet & ~cov], ref[meet & ~cov])
    assert np.array_equal(got[~meet], np.zeros(int((~meet).sum())))
    assert np.allclose(ref[cov], full[cov], rtol=1e-13, atol=0)
    # the states of HetObject._polygon_box_state's tests are the same
    tiny = 1e-9
    for a in (got, ref):
        assert a.shape == full.shape
    st = lambda a: np.where(a <= tiny, 0, np.where(np.abs(a - full) <= np.maximum(tiny, 1e-9 * full), 1, 2))
    assert np.array_equal(st(got), st(ref))


@pytest.mark.parametrize("name", ["plate_holes_build123d", "paper_h2"])
def test_classify_boxes_same_states_as_the_plain_overlay(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Grid boxes of several levels (sides on the plate's straight edges), grown and shrunk a little: the
    states and regions with the prefilter are those of the overlay for every box."""
    import features.model as fm
    from tests.exload import example

    model = example(name, "fastpaths_small").model
    x0, y0, x1, y1 = model.bounds
    size = max(x1 - x0, y1 - y0)
    rows = []
    for level in (3, 4, 5, 6):
        n = 2**level
        i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        lo = np.column_stack([x0 + i.ravel() * size / n, y0 + j.ravel() * size / n])
        for g in (0.0, 1e-3, -1e-3):
            d = g * size / n
            rows.append(np.column_stack([lo - d, lo + size / n + d]))
    boxes = np.vstack(rows)
    s_new, r_new = model.classify_boxes(boxes)
    monkeypatch.setattr(fm, "_box_areas_in", lambda geoms, full, poly: _plain(geoms, poly))
    s_ref, r_ref = model.classify_boxes(boxes)
    assert np.array_equal(s_new, s_ref) and np.array_equal(r_new, r_ref)
    assert len(np.unique(s_new)) == 3


@pytest.mark.parametrize("name", ["plate_holes_build123d", "paper_h2", "turbine_blade"])
def test_inside_boxes_is_classify_inside(name: str) -> None:
    """``inside_boxes`` (the contact test's question, with the void-side certificate) answers as
    ``classify_boxes(...)[0] == INSIDE`` on the grown grid boxes the quadtree asks about, on boxes grown
    more and on random boxes; the certificate settles some of them."""
    from meshing.protocol import BoxState
    from tests.exload import example

    model = example(name, "fastpaths_small").model
    x0, y0, x1, y1 = model.bounds
    size = max(x1 - x0, y1 - y0)
    rng = np.random.default_rng(7)
    rows = []
    for level in (3, 4, 5, 6, 7):
        n = 2**level
        i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        lo = np.column_stack([x0 + i.ravel() * size / n, y0 + j.ravel() * size / n])
        for g in (1e-3, 1e-2, 3e-2):
            d = g * size / n
            rows.append(np.column_stack([lo - d, lo + size / n + d]))
    c = rng.uniform([x0, y0], [x1, y1], size=(500, 2))
    w = rng.uniform(1e-3, 0.2, size=(500, 2)) * size
    rows.append(np.column_stack([c - w / 2, c + w / 2]))
    boxes = np.vstack(rows)
    calls = []
    orig = model._void_side

    def counted(*a):
        out = orig(*a)
        calls.append(int(out.sum()))
        return out

    model._void_side = counted
    try:
        got = model.inside_boxes(boxes)
    finally:
        del model._void_side
    want = np.asarray(model.classify_boxes(boxes)[0]) == BoxState.INSIDE
    assert np.array_equal(got, want)
    assert want.any() and (~want).any()
    assert sum(calls) > 0, calls  # the certificate answered for some boxes


def test_delaunay_size_test_kept_for_unchanged_elements(monkeypatch: pytest.MonkeyPatch) -> None:
    """The delaunay run tests the size of the new elements of a pass only (the unchanged ones keep their
    result): the same mesh as testing every element of every pass (``DELAUNAY_PASS_CACHE = False``)."""
    from meshing import delaunay as dl
    from meshing.balance import balanced
    from meshing.quadtree import build_quadtree
    from meshing.triangulate import triangulate
    from tests.exload import example

    model = example("plate_holes_build123d", "fastpaths_small").model
    tree = balanced(build_quadtree(model, 5, 0.1), model)
    sizes: list[tuple[int, int]] = []
    orig = dl._size_and_span

    def counted(tv, tt, *a, **k):
        sizes.append((len(tt), len(a[0])))
        return orig(tv, tt, *a, **k)

    monkeypatch.setattr(dl, "_size_and_span", counted)
    run = dict(ring_layers=None, zone_area=float("inf"))
    cached = triangulate(model, tree, **run)
    n_cached = list(sizes)
    sizes.clear()
    monkeypatch.setattr(dl, "DELAUNAY_PASS_CACHE", False)
    fresh = triangulate(model, tree, **run)
    assert cached.info["zone"]["passes"] == fresh.info["zone"]["passes"] >= 2
    assert len(n_cached) == len(sizes) >= 2
    # later passes: fewer elements tested than the pass has; afresh: all of them
    assert any(a < b for a, b in zip([n for n, _ in n_cached[1:]], [n for n, _ in sizes[1:]]))
    assert np.array_equal(cached.points, fresh.points)
    assert np.array_equal(cached.triangles, fresh.triangles)
    assert np.array_equal(cached.tri_region, fresh.tri_region)


def test_random_models_same_quadtree_without_the_fast_paths(monkeypatch: pytest.MonkeyPatch) -> None:
    """Random models (tests/strategies.py: star polygons and circles, unions, differences, offsets and
    sizes): the quadtree built with the contact test's void-side certificate and the covered / disjoint
    prefilter of the exact polygons equals the one built through classify_boxes and the plain overlay."""
    pytest.importorskip("build123d")
    import sys
    from pathlib import Path

    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    import features.model as fm
    from hetcad.errors import HetcadError
    from meshing.quadtree import build_quadtree

    sys.path.insert(0, str(Path(__file__).parent))
    from strategies import build, function_specs, model_specs

    def plain_areas(geoms, full, poly):
        return _plain(geoms, poly)

    def same(a, b) -> bool:
        return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in
                   ("level", "anchor", "type", "region", "dmax", "above_alpha", "cell_offsets", "cell_area"))

    @st.composite
    def on_grid(draw):
        """A rectilinear polygon on a 16 x 16 grid over its square bounds (a histogram: columns of random
        heights, one full), so its edges lie on quadrant sides (the contact test's touching boxes), maybe
        with a circular hole in the middle."""
        h = draw(st.lists(st.integers(1, 16), min_size=16, max_size=16))
        h[draw(st.integers(0, 15))] = 16
        hole = None
        if draw(st.booleans()):
            for i in range(5, 11):
                h[i] = max(h[i], 12)
            hole = (0.0, 0.0, 0.25)
        poly = shapely.union_all([shapely.box(i, 0, i + 1, hi) for i, hi in enumerate(h)])
        pts = tuple((round(x / 8.0 - 1.0, 12), round(y / 8.0 - 1.0, 12)) for x, y in
                    shapely.get_coordinates(shapely.simplify(poly, 0).exterior)[:-1])
        spec = draw(model_specs(ops=("single",)))
        sh = {"kind": "polygon", "pts": pts, "hole": hole}
        return {**spec, "shapes": [sh], "materials": [draw(function_specs(sh, spec["n_materials"]))]}

    @settings(max_examples=20, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    # (the grid-aligned models at resolution 6: a grown box of level >= 5 crosses a side by less than
    # classify_boxes' margin, so it is doubtful, where the certificate answers)
    @given(st.one_of(st.tuples(model_specs(), st.integers(3, 5)), st.tuples(on_grid(), st.just(6))),
           st.sampled_from([0.1, 0.3]))
    def one(case, alpha):
        spec, res = case
        try:
            model, _ref, _straight = build(spec)
            fast = build_quadtree(model, res, alpha)
        except HetcadError:
            return
        cls = type(model)
        saved = (cls.inside_boxes, fm._box_areas_in)
        try:
            del cls.inside_boxes  # _touching falls back to classify_boxes
            fm._box_areas_in = plain_areas
            ref = build_quadtree(model, res, alpha)
        finally:
            cls.inside_boxes, fm._box_areas_in = saved
        assert same(fast, ref), spec

    certified = [0]
    void_side = fm.HetObject._void_side

    def counted(self, *a):
        out = void_side(self, *a)
        certified[0] += int(out.sum())
        return out

    monkeypatch.setattr(fm.HetObject, "_void_side", counted)
    one()
    assert certified[0] > 0  # the certificate answered (on the grid-aligned models)
