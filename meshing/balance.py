"""2:1 balancing of a material quadtree (paper section 3.3) and a violation counter.

Neighbours are found without scanning: every leaf is a contiguous range of Morton codes on the finest grid
(``[code(anchor), code(anchor) + 4**(max_level - level))``); the leaf that covers the finest cell just
across a side (or corner) of a leaf is found with one ``searchsorted`` on the sorted range starts. A coarse
leaf that touches a side of a leaf covers that whole side, so one finest cell per direction suffices.
"""

from __future__ import annotations

import logging
import time

import numpy as np
from numpy.typing import NDArray

from hetcad.errors import MeshingError
from meshing.protocol import BoxState, Cell, MeshableModel
from meshing.quadtree import Options, _children, _evaluate, _Geometry, _pack_flat, _Stats, _above_alpha_info
from meshing.tree import MaterialQuadtree, QuadrantType

__all__ = ["balanced", "count_violations", "morton"]

log = logging.getLogger("hetcad")

_EDGE_DIRS = ((1, 0), (-1, 0), (0, 1), (0, -1))
_CORNER_DIRS = ((1, 1), (-1, 1), (1, -1), (-1, -1))


def _spread(v: NDArray[np.uint64]) -> NDArray[np.uint64]:
    x = v.astype(np.uint64) & np.uint64(0xFFFFFFFF)
    x = (x | (x << np.uint64(16))) & np.uint64(0x0000FFFF0000FFFF)
    x = (x | (x << np.uint64(8))) & np.uint64(0x00FF00FF00FF00FF)
    x = (x | (x << np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    x = (x | (x << np.uint64(2))) & np.uint64(0x3333333333333333)
    x = (x | (x << np.uint64(1))) & np.uint64(0x5555555555555555)
    return x


def morton(ij: NDArray[np.int64]) -> NDArray[np.uint64]:
    """Morton (Z-order) codes ``(n,)`` uint64 of non-negative integer points ``(n, 2)`` (< 2**32)."""
    ij = np.asarray(ij, dtype=np.int64).reshape(-1, 2)
    return _spread(ij[:, 0].astype(np.uint64)) | (_spread(ij[:, 1].astype(np.uint64)) << np.uint64(1))


def _pairs(level: NDArray[np.int8], anchor: NDArray[np.int64], max_level: int, corners: bool) -> tuple[NDArray, NDArray]:
    """All (fine leaf, coarse leaf) index pairs of neighbours whose levels differ by more than one."""
    n = level.shape[0]
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    lvl = level.astype(np.int64)
    start = morton(anchor)
    length = np.uint64(1) << (np.uint64(2) * (np.uint64(max_level) - lvl.astype(np.uint64)))
    order = np.argsort(start, kind="stable")
    s_sorted = start[order]
    e_sorted = s_sorted + length[order]
    side = np.int64(1) << (max_level - lvl)
    limit = np.int64(1) << max_level
    fine_all, coarse_all = [], []
    dirs = _EDGE_DIRS + (_CORNER_DIRS if corners else ())
    for dx, dy in dirs:
        qx = np.where(dx > 0, anchor[:, 0] + side, anchor[:, 0] - 1) if dx else anchor[:, 0]
        qy = np.where(dy > 0, anchor[:, 1] + side, anchor[:, 1] - 1) if dy else anchor[:, 1]
        ok = (qx >= 0) & (qy >= 0) & (qx < limit) & (qy < limit) & (lvl >= 2)
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            continue
        code = morton(np.stack([qx[idx], qy[idx]], axis=1))
        pos = np.searchsorted(s_sorted, code, side="right") - 1
        valid = pos >= 0
        pos = np.where(valid, pos, 0)
        valid &= code < e_sorted[pos]
        other = order[pos]
        bad = valid & (lvl[other] < lvl[idx] - 1)
        fine_all.append(idx[bad])
        coarse_all.append(other[bad])
    if not fine_all:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # the distinct pairs sorted by (fine, coarse), as np.unique(axis=0) of the pairs sorts them, by one
    # integer key per pair (turbine blade, 2046 leaves: 0.91 -> 0.67 ms a call; one lookup for all the
    # directions instead of one each was slower on the fibre cell's 61351 leaves, 16 -> 18 ms)
    key = np.unique(np.concatenate(fine_all) * np.int64(n) + np.concatenate(coarse_all))
    return key // n, key % n


def count_violations(tree: MaterialQuadtree, corners: bool = False) -> int:
    """Number of distinct pairs of neighbouring leaves (across an edge; also across a corner when
    ``corners``) whose levels differ by more than one."""
    f, _ = _pairs(tree.level, tree.anchor, tree.max_level, corners)
    return int(f.size)


def balanced(tree: MaterialQuadtree, model: MeshableModel, *, corners: bool = False) -> MaterialQuadtree:
    """A 2:1-balanced copy of ``tree``: coarse leaves with a neighbour more than one level finer are split,
    repeatedly, until no violation is left (edge neighbours; also corner neighbours when ``corners``).

    A Homo leaf splits into four Homo children of its region (their d_max re-sampled with the tree's
    ``samples_per_side`` / ``certified``); a Het-Bound leaf's children are classified with
    ``model.classify_boxes`` (Void children dropped, Inside ones Homo) and cut children get their cells from
    ``model.box_cells``. A child whose d_max exceeds alpha is kept and flagged ``above_alpha`` (balancing
    never re-runs the subdivision rules). Never coarsens; the leaves keep tiling the same area.
    """
    t0 = time.perf_counter()
    opts = Options(
        resolution=tree.resolution,
        alpha=tree.alpha,
        max_level=tree.max_level,
        samples_per_side=int(tree.info.get("samples_per_side", 5)),
        certified=bool(tree.info.get("certified", False)),
    )
    g = _Geometry.__new__(_Geometry)
    g.origin, g.size, g.max_level = np.asarray(tree.origin, dtype=np.float64), float(tree.size), tree.max_level
    g.fine = g.size / 2**tree.max_level
    st = _Stats()
    level = tree.level.astype(np.int8).copy()
    anchor = tree.anchor.copy()
    typ = tree.type.copy()
    region = tree.region.copy()
    dmax = tree.dmax.copy()
    above = tree.above_alpha.copy()
    # the leaves' cells: cell_key[i] >= 0 indexes cells / cdmax (the new leaves'), -2 - j the cells of the
    # tree's leaf j (kept in the tree's arrays, never copied into Cell objects), -1 none
    cells: list[list[Cell]] = []
    cdmax: list[NDArray[np.float64]] = []
    cell_key = np.full(tree.n_leaves, -1, dtype=np.int64)
    has = np.flatnonzero(np.diff(tree.cell_offsets) > 0)
    cell_key[has] = -2 - has
    n_split = 0
    iterations = 0
    while True:
        _, coarse = _pairs(level, anchor, tree.max_level, corners)
        if coarse.size == 0:
            break
        iterations += 1
        if iterations > 64:
            raise MeshingError("balanced: no convergence after 64 rounds (internal error)")
        split = np.unique(coarse)
        if (level[split] >= tree.max_level).any():
            raise MeshingError("balanced: a leaf at max_level would have to be split (internal error)")
        n_split += int(split.size)
        parts: list[tuple[NDArray, ...]] = []
        # every level of the round in one evaluation (one classify_boxes, one box_cells_many, one
        # compositions call): the children of each level as one call per level made them, in level order
        groups = []
        for lv in np.unique(level[split]):
            par = split[level[split] == lv]
            cl = int(lv) + 1
            kids = _children(anchor[par], 1 << (tree.max_level - cl))
            groups.append((cl, par, kids, g.boxes(kids, cl)))
        kids_all = np.vstack([k for _cl, _p, k, _b in groups])
        boxes = np.vstack([b for _cl, _p, _k, b in groups])
        # each level's quadrants sampled with its first box's side (as one call per level)
        sides = np.concatenate([np.full(len(b), b[0, 2] - b[0, 0]) for _cl, _p, _k, b in groups])
        ptype = np.concatenate([np.repeat(typ[p_], 4) for _cl, p_, _k, _b in groups])
        creg = np.concatenate([np.repeat(region[p_], 4) for _cl, p_, _k, _b in groups])
        is_homo = ptype == QuadrantType.HOMO
        state = np.full(kids_all.shape[0], int(BoxState.INSIDE), dtype=np.int8)
        hb = np.flatnonzero(~is_homo)
        if hb.size:
            s2, r2 = model.classify_boxes(boxes[hb])
            st.classify_calls += 1
            state[hb] = np.asarray(s2, dtype=np.int8)
            creg[hb] = np.asarray(r2, dtype=np.int64)
        ev = _evaluate(model, boxes, groups[0][0], True, opts, st, known=(state, creg), sides=sides)
        # kids in order: Inside ones become Homo leaves, cut ones with cells Het-Bound leaves
        with_cells = np.array([i for i, cs in ev.cells.items() if cs and state[i] == BoxState.CUT],
                              dtype=np.int64)
        keep_kid = state == BoxState.INSIDE
        keep_kid[with_cells] = True
        start = 0
        for cl, _par, kids, _b in groups:
            stop = start + kids.shape[0]
            ki = start + np.flatnonzero(keep_kid[start:stop])
            inside = state[ki] == BoxState.INSIDE
            k_typ = np.where(inside, int(QuadrantType.HOMO), int(QuadrantType.HET_BOUND)).astype(np.int8)
            k_reg = np.where(inside, creg[ki], -1).astype(np.int64)
            k_dmax = ev.qdmax[ki].astype(np.float64)
            k_above = k_dmax > opts.alpha
            k_key = np.full(ki.size, -1, dtype=np.int64)
            for j in np.flatnonzero(~inside).tolist():
                i = int(ki[j])
                cd = ev.cdmax[i]
                k_dmax[j] = float(cd.max())
                k_above[j] = bool((cd > opts.alpha).any())
                k_key[j] = len(cells)
                cells.append(ev.cells[i])
                cdmax.append(cd)
            parts.append((np.full(ki.size, cl, dtype=np.int8), kids_all[ki], k_typ, k_reg, k_dmax, k_above, k_key))
            start = stop
        keep = np.ones(level.shape[0], dtype=bool)
        keep[split] = False
        kidx = np.flatnonzero(keep)
        level = np.concatenate([level[kidx]] + [p[0] for p in parts])
        anchor = np.vstack([anchor[kidx]] + [p[1].reshape(-1, 2) for p in parts])
        typ = np.concatenate([typ[kidx]] + [p[2] for p in parts])
        region = np.concatenate([region[kidx]] + [p[3] for p in parts])
        dmax = np.concatenate([dmax[kidx]] + [p[4] for p in parts])
        above = np.concatenate([above[kidx]] + [p[5] for p in parts])
        cell_key = np.concatenate([cell_key[kidx]] + [p[6] for p in parts])
    order = np.lexsort((anchor[:, 1], anchor[:, 0], level)) if level.size else np.zeros(0, np.int64)
    info = dict(tree.info)
    info["balance"] = {
        "corners": bool(corners),
        "splits": n_split,
        "iterations": iterations,
        "n_box_cells_calls": st.box_cells_calls,
        "n_classify_calls": st.classify_calls,
        "n_composition_calls": st.composition_calls,
        "seconds": time.perf_counter() - t0,
    }
    # the cells in leaf order, gathered from a pool: the tree's cells, then the new leaves' (the same
    # values as packing Cell objects of both)
    key = cell_key[order]
    t_off = np.asarray(tree.cell_offsets, dtype=np.int64)
    n_tree = int(t_off[-1]) if t_off.size else 0
    new_flat = [c for cs in cells for c in cs]
    n_cnt = np.array([len(cs) for cs in cells] + [0], dtype=np.int64)  # (padded: no new cells)
    n_start = np.cumsum(n_cnt) - n_cnt
    old_leaf = np.where(key <= -2, -2 - key, 0)
    new_key = np.where(key >= 0, key, 0)
    start = np.where(key >= 0, n_tree + n_start[new_key], np.where(key <= -2, t_off[old_leaf], 0))
    count = np.where(key >= 0, n_cnt[new_key], np.where(key <= -2, t_off[old_leaf + 1] - t_off[old_leaf], 0))
    offsets = np.concatenate([[0], np.cumsum(count)]).astype(np.int64)
    idx = np.repeat(start - offsets[:-1], count) + np.arange(int(offsets[-1]))
    pool_region = np.concatenate([np.asarray(tree.cell_region, dtype=np.int64),
                                  np.array([c.region for c in new_flat], dtype=np.int64)])
    pool_area = np.concatenate([np.asarray(tree.cell_area, dtype=np.float64),
                                np.array([c.area for c in new_flat], dtype=np.float64)])
    pool_dmax = np.concatenate([np.asarray(tree.cell_dmax, dtype=np.float64).reshape(-1)]
                               + [np.asarray(d, dtype=np.float64).reshape(-1) for d in cdmax])
    if pool_dmax.size != pool_area.size:
        raise MeshingError("internal: cell d_max and cells disagree")
    pool_rings = list(tree.cell_rings) + [c.rings for c in new_flat]
    out = _pack_flat(
        g.origin, g.size, opts, level[order], anchor[order], typ[order], region[order], dmax[order],
        above[order], offsets, pool_region.take(idx), pool_area.take(idx), pool_dmax.take(idx),
        [pool_rings[j] for j in idx.tolist()], dict(tree.counts), info,
    )
    _above_alpha_info(out)
    log.debug("balanced: %d splits in %d rounds", n_split, iterations)
    return out
