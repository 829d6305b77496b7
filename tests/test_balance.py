"""2:1 balancing (meshing/balance.py)."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))

import synthetic  # noqa: E402
from synthetic import ALL_FACTORIES  # noqa: E402

from meshing.balance import balanced, count_violations, morton  # noqa: E402
from meshing.quadtree import build_quadtree  # noqa: E402
from meshing.tree import MaterialQuadtree, QuadrantType  # noqa: E402


def brute_violations(tree: MaterialQuadtree, corners: bool) -> int:
    """O(n^2) reference: pairs of leaves whose closed boxes share a segment (or a point, with corners)
    and whose levels differ by more than one. Integer geometry on the finest grid."""
    lo = tree.anchor
    side = (1 << (tree.max_level - tree.level.astype(np.int64)))[:, None]
    hi = lo + side
    lv = tree.level.astype(np.int64)
    count = 0
    for i0 in range(0, tree.n_leaves, 256):
        sl = slice(i0, i0 + 256)
        ox = np.minimum(hi[sl, None, 0], hi[None, :, 0]) - np.maximum(lo[sl, None, 0], lo[None, :, 0])
        oy = np.minimum(hi[sl, None, 1], hi[None, :, 1]) - np.maximum(lo[sl, None, 1], lo[None, :, 1])
        touch = (ox >= 0) & (oy >= 0) & ~((ox > 0) & (oy > 0))
        if not corners:
            touch &= (ox > 0) | (oy > 0)
        count += int((touch & (lv[None, :] > lv[sl, None] + 1)).sum())
    return count


def area(tree: MaterialQuadtree) -> float:
    homo = tree.type == QuadrantType.HOMO
    return float((tree.sides()[homo] ** 2).sum() + tree.cell_area.sum())


CASES = [("disk_in_square", 2, 0.1), ("dyadic_rectangle", 3, 0.05), ("tangent_circle", 3, 0.04), ("lone_disk", 3, 0.04)]


@pytest.mark.parametrize("name,res,alpha", CASES)
@pytest.mark.parametrize("corners", [False, True])
def test_balancing_removes_every_violation(name, res, alpha, corners):
    model = ALL_FACTORIES[name]()
    tree = build_quadtree(model, res, alpha)
    before = count_violations(tree, corners=corners)
    assert before > 0
    assert before == brute_violations(tree, corners)
    out = balanced(tree, model, corners=corners)
    assert count_violations(out, corners=corners) == 0
    assert brute_violations(out, corners) == 0
    if corners:
        assert count_violations(out, corners=False) == 0
    # area preserved
    assert area(out) == pytest.approx(model.area(), rel=1e-12)
    # never coarser: every new leaf lies inside one old leaf of lower or equal level
    start = morton(tree.anchor)
    length = np.uint64(1) << (np.uint64(2) * (np.uint64(tree.max_level) - tree.level.astype(np.uint64)))
    order = np.argsort(start)
    code = morton(out.anchor)
    pos = order[np.searchsorted(start[order], code, side="right") - 1]
    assert (code >= start[pos]).all() and (code < start[pos] + length[pos]).all()
    assert (out.level >= tree.level[pos]).all()
    # split leaves keep their kind of content: a Homo parent gives Homo children of its region
    homo_parent = tree.type[pos] == QuadrantType.HOMO
    assert (out.type[homo_parent] == QuadrantType.HOMO).all()
    assert (out.region[homo_parent] == tree.region[pos][homo_parent]).all()
    assert out.info["balance"]["splits"] > 0
    # idempotent
    again = balanced(out, model, corners=corners)
    np.testing.assert_array_equal(again.level, out.level)
    np.testing.assert_array_equal(again.anchor, out.anchor)


def test_het_bound_leaves_are_split_with_cells():
    model = synthetic.disk_in_square()
    tree = build_quadtree(model, 2, 0.1)
    out = balanced(tree, model)
    assert out.info["balance"]["n_box_cells_calls"] > 0
    assert (out.type == QuadrantType.HET_BOUND).sum() > (tree.type == QuadrantType.HET_BOUND).sum()
    # every cell still inside its leaf's box, each region's area preserved
    boxes = out.boxes()
    for i in np.flatnonzero(out.type == QuadrantType.HET_BOUND):
        for j in range(out.cell_offsets[i], out.cell_offsets[i + 1]):
            ring = out.cell_rings[j][0]
            assert (ring >= boxes[i, :2] - 1e-12).all() and (ring <= boxes[i, 2:] + 1e-12).all()
    for r in range(model.n_regions):
        a0 = (tree.sides()[tree.region == r] ** 2).sum() + tree.cell_area[tree.cell_region == r].sum()
        a1 = (out.sides()[out.region == r] ** 2).sum() + out.cell_area[out.cell_region == r].sum()
        assert a1 == pytest.approx(a0, rel=1e-12)


def test_constructed_unbalanced_tree():
    """A hand-made tree: one coarse Homo leaf next to a corner refined three levels deeper."""
    model = synthetic.unit_square_linear()
    tree = build_quadtree(model, 1, 10.0, max_level=4, refine_contact=False)  # the root as one leaf
    assert tree.n_leaves == 1
    # replace it by: three level-1 leaves + the SW level-1 quadrant refined down to level 4 at its NE corner
    levels, anchors = [], []
    for a in ([8, 0], [0, 8], [8, 8]):
        levels.append(1); anchors.append(a)
    for lvl, base in ((2, 0), (3, 4), (4, 6)):
        step = 1 << (4 - lvl)
        for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
            a = [base + dx * step, base + dy * step]
            if lvl < 4 and dx == 1 and dy == 1:
                continue  # refined further
            levels.append(lvl); anchors.append(a)
    levels = np.array(levels, np.int8)
    anchors = np.array(anchors, np.int64)
    n = levels.size
    t = MaterialQuadtree(
        origin=tree.origin, size=tree.size, resolution=1, max_level=4, alpha=10.0, level=levels, anchor=anchors,
        type=np.full(n, QuadrantType.HOMO, np.int8), region=np.zeros(n, np.int64), dmax=np.zeros(n),
        above_alpha=np.zeros(n, bool), cell_offsets=np.zeros(n + 1, np.int64), cell_region=np.zeros(0, np.int64),
        cell_area=np.zeros(0), cell_type=np.zeros(0, np.int8), cell_dmax=np.zeros(0), cell_rings=[],
        info={"samples_per_side": 5},
    )
    assert (t.sides() ** 2).sum() == pytest.approx(1.0)
    v = count_violations(t)
    assert v == brute_violations(t, False) > 0
    out = balanced(t, model)
    assert count_violations(out) == 0 and brute_violations(out, True) >= 0
    assert (out.sides() ** 2).sum() == pytest.approx(1.0, rel=1e-15)
    assert out.n_leaves > n
    # re-sampled d_max of the new Homo children of the linear field: sqrt(2) * side
    old = {(int(l), int(a[0]), int(a[1])) for l, a in zip(t.level, t.anchor)}
    new = np.array([(int(l), int(a[0]), int(a[1])) not in old for l, a in zip(out.level, out.anchor)])
    assert new.any()
    np.testing.assert_allclose(out.dmax[new], np.sqrt(2) * out.sides()[new], rtol=1e-12)


def test_balanced_tree_of_the_paper_example():
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parent.parent / "examples" / "paper_h2.py"
    if not path.exists():
        pytest.skip("examples/paper_h2.py not there yet")
    spec = importlib.util.spec_from_file_location("paper_h2", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    model = mod.model
    tree = build_quadtree(model, 4, 0.1)
    out = balanced(tree, model)
    assert count_violations(out) == 0 and count_violations(tree) > 0
    assert area(out) == pytest.approx(area(tree), rel=1e-12)


def _pairs_reference(level, anchor, max_level, corners):
    """The neighbour pairs as ``meshing.balance._pairs`` found them before (one lookup per direction,
    ``np.unique(axis=0)`` of the pairs)."""
    from meshing.balance import _CORNER_DIRS, _EDGE_DIRS

    n = level.shape[0]
    lvl = level.astype(np.int64)
    start = morton(anchor)
    length = np.uint64(1) << (np.uint64(2) * (np.uint64(max_level) - lvl.astype(np.uint64)))
    order = np.argsort(start, kind="stable")
    s_sorted = start[order]
    e_sorted = s_sorted + length[order]
    side = np.int64(1) << (max_level - lvl)
    limit = np.int64(1) << max_level
    fine_all, coarse_all = [], []
    for dx, dy in _EDGE_DIRS + (_CORNER_DIRS if corners else ()):
        qx = np.where(dx > 0, anchor[:, 0] + side, anchor[:, 0] - 1) if dx else anchor[:, 0]
        qy = np.where(dy > 0, anchor[:, 1] + side, anchor[:, 1] - 1) if dy else anchor[:, 1]
        idx = np.flatnonzero((qx >= 0) & (qy >= 0) & (qx < limit) & (qy < limit) & (lvl >= 2))
        code = morton(np.stack([qx[idx], qy[idx]], axis=1))
        pos = np.searchsorted(s_sorted, code, side="right") - 1
        valid = pos >= 0
        pos = np.where(valid, pos, 0)
        valid &= code < e_sorted[pos]
        other = order[pos]
        bad = valid & (lvl[other] < lvl[idx] - 1)
        fine_all.append(idx[bad])
        coarse_all.append(other[bad])
    f, c = np.concatenate(fine_all), np.concatenate(coarse_all)
    key = np.unique(np.stack([f, c], axis=1), axis=0) if f.size else np.zeros((0, 2), np.int64)
    assert n >= 0
    return key[:, 0], key[:, 1]


def _random_tree(rng, max_level):
    """Leaves ``(level, anchor)`` of a random quadtree (each quadrant split with probability 0.55 down to
    ``max_level``), shuffled."""
    out, stack = [], [(0, 0, 0)]
    while stack:
        lv, x, y = stack.pop()
        if lv < max_level and (lv < 1 or rng.random() < 0.55):
            h = 1 << (max_level - lv - 1)
            stack.extend([(lv + 1, x, y), (lv + 1, x + h, y), (lv + 1, x, y + h), (lv + 1, x + h, y + h)])
        else:
            out.append((lv, x, y))
    a = np.array(out, dtype=np.int64)[rng.permutation(len(out))]
    return a[:, 0].astype(np.int8), a[:, 1:].copy()


@pytest.mark.parametrize("corners", [False, True])
def test_pairs_equal_one_lookup_per_direction(corners):
    """``_pairs`` (all directions in one lookup, one integer key per pair) gives the pairs of one lookup
    per direction with ``np.unique(axis=0)``: the same arrays, in the same order, on random trees."""
    from meshing.balance import _pairs

    rng = np.random.default_rng(3)
    n_pairs = 0
    for max_level in (2, 4, 6, 9):
        for _ in range(6):
            level, anchor = _random_tree(rng, max_level)
            f, c = _pairs(level, anchor, max_level, corners)
            rf, rc = _pairs_reference(level, anchor, max_level, corners)
            assert f.dtype == rf.dtype == np.int64 and c.dtype == rc.dtype == np.int64
            assert np.array_equal(f, rf) and np.array_equal(c, rc)
            n_pairs += f.size
    assert n_pairs > 100
