"""The material quadtree builder (meshing/quadtree.py) on the analytic models of tests/synthetic.py."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import pathlib
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))

import synthetic  # noqa: E402
from synthetic import ALL_FACTORIES, Segment, SyntheticModel  # noqa: E402

from hetcad.errors import MeshingError  # noqa: E402
from meshing.protocol import BoxState  # noqa: E402
from meshing.quadtree import build_quadtree, reference_quadtree, tree_statistics  # noqa: E402
from meshing.sampling import (  # noqa: E402
    _dmax_block,
    cell_cover_radius,
    cell_samples,
    quadrant_cover_radius,
    quadrant_samples,
    segment_dmax,
)
from meshing.tree import CellType, MaterialQuadtree, QuadrantType  # noqa: E402

EXAMPLE = pathlib.Path(__file__).resolve().parent.parent / "examples" / "paper_h2.py"


def tree_area(tree: MaterialQuadtree) -> float:
    homo = tree.type == QuadrantType.HOMO
    return float((tree.sides()[homo] ** 2).sum() + tree.cell_area.sum())


def dense_dmax(model, tree: MaterialQuadtree, n: int) -> np.ndarray:
    """Independent check: d_max of every leaf (max over its cells) on an ``n x n`` grid (+ cell rings)."""
    boxes = tree.boxes()
    out = np.zeros(tree.n_leaves)
    homo = np.flatnonzero(tree.type == QuadrantType.HOMO)
    if homo.size:
        pts = quadrant_samples(boxes[homo, :2], tree.sides()[homo], n)
        c = model.compositions(pts.reshape(-1, 2), np.repeat(tree.region[homo], n * n))
        out[homo] = _dmax_block(c.reshape(homo.size, n * n, -1))
    for i in np.flatnonzero(tree.type == QuadrantType.HET_BOUND):
        for j in range(tree.cell_offsets[i], tree.cell_offsets[i + 1]):
            p = cell_samples(tree.cell_rings[j], boxes[i], n)
            c = model.compositions(p, np.full(p.shape[0], tree.cell_region[j]))
            out[i] = max(out[i], _dmax_block(c[None])[0])
    return out


CASES = [(name, res, alpha) for name in ALL_FACTORIES for res, alpha in ((3, 0.1), (5, 0.1))]


@pytest.fixture(scope="module")
def trees():
    cache: dict = {}

    def get(name: str, res: int, alpha: float, **kw):
        key = (name, res, alpha, tuple(sorted(kw.items())))
        if key not in cache:
            m = ALL_FACTORIES[name]()
            cache[key] = (m, build_quadtree(m, res, alpha, **kw))
        return cache[key]

    return get


@pytest.mark.parametrize("name,res,alpha", CASES)
def test_leaves_tile_the_object(trees, name, res, alpha):
    model, tree = trees(name, res, alpha)
    assert tree_area(tree) == pytest.approx(model.area(), rel=1e-9)
    # only the two kept types; Homo leaves own no cells; no Void-C cell stored
    assert set(np.unique(tree.type)) <= {QuadrantType.HOMO, QuadrantType.HET_BOUND}
    homo = tree.type == QuadrantType.HOMO
    assert (np.diff(tree.cell_offsets)[homo] == 0).all()
    assert (np.diff(tree.cell_offsets)[~homo] >= 1).all()
    assert (tree.region[homo] >= 0).all() and (tree.region[~homo] == -1).all()
    assert set(np.unique(tree.cell_type)) <= {CellType.HOMO_C, CellType.HET_C}
    # no above-alpha here: every cell is Homo-C, and the sum of Homo + Homo-C areas is the object
    assert not tree.above_alpha.any()
    assert (tree.cell_type == CellType.HOMO_C).all()
    # anchors are aligned to their level, leaves lie inside the root and cut leaves are at >= resolution
    step = 1 << (tree.max_level - tree.level.astype(np.int64))
    assert (tree.anchor % step[:, None] == 0).all()
    assert (tree.anchor >= 0).all() and (tree.anchor + step[:, None] <= 1 << tree.max_level).all()
    assert (tree.level[~homo] >= tree.resolution).all()
    # leaves are disjoint: the union of their boxes has the sum of their areas
    import shapely

    union = shapely.union_all([shapely.box(*b) for b in tree.boxes()])
    assert union.area == pytest.approx((tree.sides() ** 2).sum(), rel=1e-12)


@pytest.mark.parametrize("name,res,alpha", CASES)
def test_every_leaf_within_alpha_on_4x_denser_samples(trees, name, res, alpha):
    # 4x the samples: twice as many per side (spacing halved), 9 x 9 for the default 5 x 5
    model, tree = trees(name, res, alpha)
    n = 2 * (tree.info["samples_per_side"] - 1) + 1
    d = dense_dmax(model, tree, n)
    assert (d[~tree.above_alpha] <= alpha + 1e-12).all(), d.max()


@pytest.mark.parametrize("name", list(ALL_FACTORIES))
def test_reference_equals_fast(trees, name):
    model, fast = trees(name, 4, 0.2)
    ref = reference_quadtree(model, 4, 0.2)
    for attr in ("level", "anchor", "type", "region", "above_alpha", "cell_offsets", "cell_region", "cell_type"):
        np.testing.assert_array_equal(getattr(fast, attr), getattr(ref, attr), err_msg=attr)
    np.testing.assert_allclose(fast.dmax, ref.dmax, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.cell_area, ref.cell_area, rtol=0, atol=0)


def test_reference_equals_fast_certified_and_depth_limited():
    model = synthetic.disk_in_square()
    kw = dict(max_level=4, certified=True)
    fast = build_quadtree(model, 3, 0.05, **kw)
    ref = reference_quadtree(model, 3, 0.05, **kw)
    assert fast.above_alpha.any()
    for attr in ("level", "anchor", "type", "region", "above_alpha", "cell_offsets", "cell_type"):
        np.testing.assert_array_equal(getattr(fast, attr), getattr(ref, attr), err_msg=attr)
    np.testing.assert_allclose(fast.dmax, ref.dmax, rtol=0, atol=1e-12)


def test_build_is_deterministic():
    m = synthetic.disk_in_square()
    a, b = build_quadtree(m, 4, 0.1), build_quadtree(m, 4, 0.1)
    for attr in ("level", "anchor", "type", "region", "dmax", "cell_area", "cell_dmax"):
        assert getattr(a, attr).tobytes() == getattr(b, attr).tobytes()
    assert all(np.array_equal(x[0], y[0]) for x, y in zip(a.cell_rings, b.cell_rings))


def test_call_pattern_one_classify_and_one_compositions_per_level():
    m = synthetic.disk_in_square()
    seen = []
    tree = build_quadtree(m, 4, 0.1, refine_contact=False,  # (refine_contact adds one classify call a level)
                          progress=lambda stage, lvl, n: seen.append((stage, lvl, n)))
    levels = int(tree.level.max()) + 1
    assert [s[1] for s in seen] == list(range(levels))
    assert seen[0] == ("level", 0, 1)
    # at most one classify_boxes call per level (children of Het-In quadrants are not re-classified)
    assert tree.info["n_classify_calls"] <= levels
    assert tree.info["n_composition_calls"] <= levels
    assert m.n_classify_calls == tree.info["n_classify_calls"]
    # box_cells only at level >= resolution, once per cut quadrant there
    assert m.n_box_cells_calls == tree.info["n_box_cells_calls"]
    cut_at_or_below_res = tree.counts["het_bound"]
    assert tree.info["n_box_cells_calls"] < cut_at_or_below_res


def test_dyadic_boundaries_on_grid_lines_need_no_cells():
    m = synthetic.dyadic_rectangle()
    tree = build_quadtree(m, 4, 0.1, refine_contact=False)  # the paper's rule
    assert tree.info["n_box_cells_calls"] == 0
    assert (tree.type == QuadrantType.HOMO).all()
    rect = tree.region == 1
    assert (tree.sides()[rect] ** 2).sum() == pytest.approx(0.125, rel=1e-15)
    # uniform rectangle: coarse (level 2 = the grid of its sides), graded part finer
    assert tree.level[rect].min() == 2
    # beyond the paper (default): quadrants the boundary touches are refined to the resolution, still
    # without a single Boolean (this rectangle is two finest quadrants thick: all of it is touched)
    touched = build_quadtree(m, 4, 0.1)
    assert touched.info["n_box_cells_calls"] == 0
    assert (touched.type == QuadrantType.HOMO).all()
    rect = touched.region == 1
    assert (touched.sides()[rect] ** 2).sum() == pytest.approx(0.125, rel=1e-15)
    assert (touched.level[rect] == 4).all()
    assert tree_area(touched) == pytest.approx(m.area(), rel=1e-12)


def test_tangent_circle_and_tiny_feature_and_sliver_keep_their_area():
    for fac, region, area in (
        (synthetic.tangent_circle, 1, math.pi * 0.125**2),
        (synthetic.tiny_feature, 1, 1e-8),
        (synthetic.sliver, 1, 0.8 * 1e-3),
    ):
        m = fac()
        tree = build_quadtree(m, 5, 0.1)
        got = float((tree.sides()[tree.region == region] ** 2).sum() + tree.cell_area[tree.cell_region == region].sum())
        assert got == pytest.approx(area, rel=1e-9), fac.__name__
        assert tree_area(tree) == pytest.approx(m.area(), rel=1e-12)


def test_tiny_feature_smaller_than_finest_quadrant():
    m = synthetic.tiny_feature()
    tree = build_quadtree(m, 3, 0.2, max_level=6)
    assert tree.finest_size > 1e-4 * 100
    # the tiny square is one cell of one Het-Bound leaf at the resolution
    tiny = np.flatnonzero(tree.cell_region == 1)
    assert tiny.size == 1
    assert tree.cell_area[tiny[0]] == pytest.approx(1e-8, rel=1e-9)


def test_tangent_circle_not_cut_by_tangent_lines():
    m = synthetic.tangent_circle()
    # the boxes on the far side of the tangent lines x = 0.5 and y = 0.5 are not cut
    boxes = np.array([[0.5, 0.5, 0.75, 0.75], [0.25, 0.25, 0.5, 0.5], [0.25, 0.5, 0.5, 0.75]])
    state, region = m.classify_boxes(boxes)
    assert state.tolist() == [BoxState.INSIDE, BoxState.INSIDE, BoxState.CUT]
    assert region.tolist() == [0, 0, -1]


def test_circle_tangent_to_root_square():
    m = synthetic.lone_disk()
    tree = build_quadtree(m, 5, 0.1)
    assert tree.size == pytest.approx(1.0)
    np.testing.assert_allclose(tree.origin, [-0.2, -0.7])
    assert tree_area(tree) == pytest.approx(math.pi * 0.25, rel=1e-12)
    assert tree.counts["void"] > 0


def test_depth_limit_reports_above_alpha():
    m = synthetic.unit_square_linear()
    tree = build_quadtree(m, 2, 0.01, max_level=4)
    assert tree.above_alpha.all() and (tree.level == 4).all()
    stats = tree_statistics(tree)
    assert stats["above_alpha"]["n"] == 256
    assert stats["above_alpha"]["area"] == pytest.approx(1.0)
    assert tree.info["n_above_alpha"] == 256
    # d_max of (x, 1 - x) on a square of side s: sqrt(2) * s (attained at opposite sides)
    np.testing.assert_allclose(tree.dmax, math.sqrt(2) / 16, rtol=1e-12)


def test_linear_field_exact_levels():
    # d_max = sqrt(2) * s <= alpha  <=>  s <= alpha / sqrt(2): the level is determined exactly
    m = synthetic.unit_square_linear()
    for alpha in (0.3, 0.1, 0.05):
        tree = build_quadtree(m, 1, alpha)
        level = math.ceil(math.log2(math.sqrt(2) / alpha))
        assert (tree.level == level).all() and tree.n_leaves == 4**level


# -------------------------------------------------------------------------------- sampling


def test_quadrant_sample_density():
    lo = np.array([[0.0, 0.0], [1.0, 2.0]])
    side = np.array([1.0, 0.5])
    p = quadrant_samples(lo, side, 5)
    assert p.shape == (2, 25, 2)
    for q, (l, s) in zip(p, zip(lo, side)):
        corners = l + s * np.array([[0, 0], [1, 0], [0, 1], [1, 1]])
        for c in corners:
            assert np.isclose(q, c).all(axis=1).any()
        xs = np.unique(q[:, 0])
        assert xs.size == 5 and np.allclose(np.diff(xs), s / 4)
    # covering radius: random points of the quadrant are within h / sqrt(2) of a sample
    rng = np.random.default_rng(1)
    x = rng.random((4000, 2))
    d = np.min(np.linalg.norm(x[:, None, :] - p[0][None], axis=2), axis=1)
    assert d.max() <= quadrant_cover_radius(1.0, 5) + 1e-15
    assert d.max() > 0.9 * quadrant_cover_radius(1.0, 5)


def test_cell_sample_density():
    m = synthetic.disk_in_square()
    box = np.array([0.75, 0.375, 0.875, 0.5])
    cells = m.box_cells(box)
    assert len(cells) == 2 and {c.region for c in cells} == {0, 1}
    import shapely

    rng = np.random.default_rng(2)
    for c in cells:
        poly = shapely.Polygon(c.rings[0])
        p = cell_samples(c.rings, box, 5)
        # grid points of the closed cell + every ring vertex
        grid = box[:2] + 0.125 * np.stack(np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 5)), -1).reshape(-1, 2)
        n_grid = int(shapely.intersects_xy(poly, grid[:, 0], grid[:, 1]).sum())
        assert p.shape[0] == n_grid + c.rings[0].shape[0]
        # certified samples cover the cell within h * sqrt(2)
        pc = cell_samples(c.rings, box, 5, crossings=True)
        x = rng.uniform(box[:2], box[2:], (3000, 2))
        x = x[shapely.contains_xy(poly, x[:, 0], x[:, 1])]
        d = np.min(np.linalg.norm(x[:, None, :] - pc[None], axis=2), axis=1)
        assert d.max() <= cell_cover_radius(0.125, 5)


def test_segment_dmax_matches_pdist():
    from scipy.spatial.distance import pdist

    rng = np.random.default_rng(3)
    sizes = rng.integers(0, 9, 40)
    offs = np.concatenate([[0], np.cumsum(sizes)])
    v = rng.random((offs[-1], 3))
    d = segment_dmax(v, offs)
    for i in range(40):
        w = v[offs[i] : offs[i + 1]]
        assert d[i] == pytest.approx(pdist(w).max() if len(w) > 1 else 0.0, abs=1e-14)


# -------------------------------------------------------------------------------- certified mode


def _bump_model(x0: float, sigma: float = 0.02, amp: float = 0.5) -> SyntheticModel:
    """Unit square, composition (g, 1 - g) with a narrow Gaussian bump g = amp exp(-|p - x0|^2 / s^2).

    |grad g| <= amp sqrt(2) exp(-1/2) / s, so the Lipschitz constant of (g, 1 - g) is 2 amp e^-1/2 / s."""
    c = np.array(x0)

    def fn(p):
        g = amp * np.exp(-((p - c) ** 2).sum(axis=1) / sigma**2)
        return np.stack([g, 1 - g], axis=1)

    ring = [(Segment(a, b), True) for a, b in [((0.0, 0.0), (1.0, 0.0)), ((1.0, 0.0), (1.0, 1.0)),
                                              ((1.0, 1.0), (0.0, 1.0)), ((0.0, 1.0), (0.0, 0.0))]]
    lip = 2 * amp * math.exp(-0.5) / sigma
    return SyntheticModel([[ring]], [fn], [lip], name="bump")


def test_certified_mode_finds_variation_hidden_between_samples():
    peak = (0.28125, 0.28125)  # the centre of a grid square of every level's samples
    m = _bump_model(peak)
    plain = build_quadtree(m, 1, 0.3, refine_contact=False)  # the paper's rule: the root stays one leaf
    # the plain sampler never sees the bump: the root (inside, never cut) is one Homo leaf
    assert plain.n_leaves == 1
    leaf = np.flatnonzero(((plain.boxes()[:, :2] <= peak) & (plain.boxes()[:, 2:] >= peak)).all(axis=1))[0]
    base = m.compositions(plain.boxes()[leaf, :2][None], np.array([0]))
    top = m.compositions(np.array([peak]), np.array([0]))
    assert np.linalg.norm(top - base) > 0.4  # a variation of ~0.5 hides inside one "Homo" leaf
    cert = build_quadtree(m, 1, 0.3, certified=True, max_level=10, refine_contact=False)
    assert cert.info["certified"] and cert.n_leaves > plain.n_leaves
    assert not cert.above_alpha.any()
    # every certified leaf: dense samples plus the peak stay within alpha
    d = dense_dmax(m, cert, 9)
    assert d.max() <= 0.3
    boxes = cert.boxes()
    inside = ((boxes[:, :2] <= peak) & (boxes[:, 2:] >= peak)).all(axis=1)
    for i in np.flatnonzero(inside):
        pts = np.vstack([quadrant_samples(boxes[i : i + 1, :2], cert.sides()[i : i + 1], 9)[0], [peak]])
        c = m.compositions(pts, np.zeros(len(pts), np.int64))
        assert _dmax_block(c[None])[0] <= 0.3
    # the stored d_max is the certified bound, and it bounds the dense estimate
    assert (cert.dmax + 1e-12 >= d).all()


def test_certified_needs_lipschitz():
    base = synthetic.disk_in_square()
    m = SyntheticModel(base._regions, base._functions, [None, 0.0], region_names=["ring", "disk"])
    with pytest.raises(MeshingError, match=r"region 0 \('ring'\).*Lipschitz"):
        build_quadtree(m, 2, 0.1, certified=True)


# -------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "kw,match",
    [
        (dict(resolution=4, alpha=0.0), "alpha"),
        (dict(resolution=4, alpha=-0.1), "alpha"),
        (dict(resolution=4, alpha=float("nan")), "alpha"),
        (dict(resolution=4, alpha=float("inf")), "alpha"),
        (dict(resolution=4, alpha="x"), "alpha"),
        (dict(resolution=0, alpha=0.1), "resolution"),
        (dict(resolution=17, alpha=0.1), "resolution"),
        (dict(resolution=2.5, alpha=0.1), "resolution"),
        (dict(resolution=4, alpha=0.1, max_level=3), "max_level"),
        (dict(resolution=4, alpha=0.1, max_level=21), "max_level"),
        (dict(resolution=4, alpha=0.1, samples_per_side=1), "samples_per_side"),
    ],
)
def test_bad_options(kw, match):
    with pytest.raises(MeshingError, match=match):
        build_quadtree(synthetic.unit_square_linear(), **kw)
    with pytest.raises(MeshingError, match=match):
        reference_quadtree(synthetic.unit_square_linear(), **kw)


def test_default_max_level_is_capped_at_20():
    tree = build_quadtree(synthetic.unit_square_linear(), 16, 10.0, refine_contact=False)
    assert tree.max_level == 20 and tree.n_leaves == 1  # the root square is the object


def test_empty_object():
    class Empty(SyntheticModel):
        def area(self) -> float:
            return 0.0

    m = synthetic.unit_square_linear()
    e = Empty(m._regions, m._functions, [1.0])
    with pytest.raises(MeshingError, match="empty"):
        build_quadtree(e, 3, 0.1)

    class NoRegion(SyntheticModel):
        @property
        def n_regions(self) -> int:
            return 0

    with pytest.raises(MeshingError, match="no region"):
        build_quadtree(NoRegion(m._regions, m._functions, [1.0]), 3, 0.1)


# -------------------------------------------------------------------------------- statistics, picture


def test_statistics(trees):
    model, tree = trees("disk_in_square", 5, 0.1)
    s = tree_statistics(tree)
    json.dumps(s)
    assert set(s["n_quadrants"]) == {"void", "homo", "het_in", "het_bound"}
    assert set(s["n_cells"]) >= {"homo_c", "het_c"}
    assert s["n_leaves"] == tree.n_leaves
    assert s["leaves"]["homo"] + s["leaves"]["het_bound"] == tree.n_leaves
    assert s["n_quadrants"]["homo"] == s["leaves"]["homo"]
    # counts are of everything classified (cells of quadrants later split by rule 4c included)
    assert s["n_cells"]["homo_c"] >= int((tree.cell_type == CellType.HOMO_C).sum())
    assert s["leaves"]["cells"] == tree.cell_area.size
    assert s["area"]["total"] == pytest.approx(model.area(), rel=1e-9)
    assert sum(v["area"] for v in s["per_level"].values()) == pytest.approx(model.area(), rel=1e-9)
    assert sum(s["dmax"]["histogram"]["counts"]) == s["leaves"]["homo"] + s["leaves"]["cells"]
    assert s["dmax"]["min"] <= s["dmax"]["median"] <= s["dmax"]["max"] <= 0.1
    assert s["above_alpha"] == {"n": 0, "area": 0.0}


def test_plot_writes_png_atomically(tmp_path, trees):
    from meshing.plot_tree import plot_quadtree

    model, tree = trees("disk_in_square", 3, 0.1)
    out = tmp_path / "tree.png"
    ax = plot_quadtree(tree, out, discretisation=model.discretise(1e-3, 0.05))
    assert ax is not None
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tree.png"]
    a = out.read_bytes()
    plot_quadtree(tree, out, discretisation=model.discretise(1e-3, 0.05))
    assert out.read_bytes() == a  # deterministic picture


# -------------------------------------------------------------------------------- the paper example (H2)


def _paper_model():
    if not EXAMPLE.exists():
        pytest.skip("examples/paper_h2.py not there yet")
    spec = importlib.util.spec_from_file_location("paper_h2", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod.model


def test_paper_example_tiles_and_matches_reference():
    model = _paper_model()
    tree = build_quadtree(model, 4, 0.1)
    # OCCT (GProp) cell areas sum to the GProp area of the object within ~1.5e-9 relative (measured),
    # not 1e-12 as the analytic models: compared at 1e-8
    assert tree_area(tree) == pytest.approx(model.area(), rel=1e-8)
    # the blend of the sources is steep near e3 / the corners: some leaves stay above alpha at max_level
    assert tree.info["n_above_alpha"] == int(tree.above_alpha.sum())
    assert (tree.level[tree.above_alpha] == tree.max_level).all()
    n = 2 * (tree.info["samples_per_side"] - 1) + 1
    d = dense_dmax(model, tree, n)
    assert (d[~tree.above_alpha] <= 0.1 + 1e-12).all()
    ref = reference_quadtree(model, 4, 0.1)
    for attr in ("level", "anchor", "type", "region", "above_alpha", "cell_offsets", "cell_region", "cell_type"):
        np.testing.assert_array_equal(getattr(tree, attr), getattr(ref, attr), err_msg=attr)
    np.testing.assert_allclose(tree.dmax, ref.dmax, rtol=0, atol=1e-12)


def test_box_cells_never_called_below_the_resolution():
    class Recording(SyntheticModel):
        sides: list = []

        def box_cells(self, box):
            self.sides.append(float(box[2] - box[0]))
            return super().box_cells(box)

    base = synthetic.disk_in_square()
    m = Recording(base._regions, base._functions, base._lipschitz)
    tree = build_quadtree(m, 4, 0.1)
    assert m.sides and max(m.sides) <= tree.size / 2**4 * (1 + 1e-12)
    assert len(m.sides) == tree.info["n_box_cells_calls"]
