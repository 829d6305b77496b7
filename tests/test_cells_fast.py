"""features.cells / features.model: the session-7 fast paths of the assembled cells equal the paths they
replaced, bit for bit: the batched point-in-region answers for the boxes a region has no piece in
(``HetObject._points_in`` against ``_point_in`` one point at a time, and ``CellAssembler.cells_many``
with and without it)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import exload  # noqa: E402

pytest.importorskip("build123d")

NAMES = ["fibre_cell", "plate_holes_build123d", "paper_h2", "turbine_blade"]


def _model(name: str):
    return exload.example(name, "cells_fast").model


def _grid(model, level: int) -> list[tuple[float, ...]]:
    """Every box of the level-``level`` grid that is not OUTSIDE (cut boxes and inside ones)."""
    x0, y0, x1, y1 = model.bounds
    side = max(x1 - x0, y1 - y0) / 2**level
    i, j = np.meshgrid(np.arange(2**level), np.arange(2**level), indexing="ij")
    lo = np.column_stack([x0 + i.ravel() * side, y0 + j.ravel() * side])
    boxes = np.hstack([lo, lo + side])
    state, _ = model.classify_boxes(boxes)
    return [tuple(float(v) for v in b) for b in boxes[np.asarray(state) != 0]]


def _same_cells(a, b) -> None:
    assert type(a) is type(b)
    if isinstance(a, str):
        assert a == b
        return
    assert list(a) == list(b)
    for r in a:
        assert len(a[r]) == len(b[r])
        for (aa, ra), (ab, rb) in zip(a[r], b[r]):
            assert aa == ab
            assert len(ra) == len(rb)
            for x, y in zip(ra, rb):
                assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()


@pytest.mark.parametrize("name", NAMES)
def test_points_in_equals_point_in(name: str) -> None:
    model = _model(name)
    rng = np.random.default_rng(7)
    x0, y0, x1, y1 = model.bounds
    pts = np.column_stack([rng.uniform(x0, x1, 300), rng.uniform(y0, y1, 300)])
    # and points on and next to the boundary (the fine discretisation's vertices, moved a little)
    delta = model._fine_data()[0]
    bnd = np.vstack([c.points for c in model.discretise(1e-3 * model._tol.size, np.inf).curves])
    bnd = bnd[rng.choice(len(bnd), min(200, len(bnd)), replace=False)]
    for eps in (0.0, 0.5 * delta, 3.0 * delta, 30.0 * delta):
        pts = np.vstack([pts, bnd + eps * rng.standard_normal(bnd.shape)])
    queries = [(r, float(x), float(y)) for r in range(model.n_regions) for x, y in pts.tolist()]
    got = model._points_in(queries)
    ref = [model._point_in(r, x, y) for r, x, y in queries]
    assert got == ref
    assert any(g is True for g in got) and any(g is False for g in got)


@pytest.mark.parametrize("name", NAMES)
def test_cells_many_with_batched_centres_equals_one_by_one(name: str) -> None:
    model = _model(name)
    asm = model._assembler_for()
    B = _grid(model, 4) + _grid(model, 6)
    cands = [model._candidates(b) for b in B]
    n_asked = []
    for rings in (True, False):
        defl = [max(1e-3 * max(b[2] - b[0], b[3] - b[1]), model._tol.geometry) if rings else None for b in B]
        got = asm.cells_many(B, cands, defl)
        saved = asm._inside_many
        calls = []
        one = asm._inside
        asm._inside_many = None
        asm._inside = lambda r, x, y: (calls.append(r), one(r, x, y))[1]
        try:
            ref = asm.cells_many(B, cands, defl)
        finally:
            asm._inside_many = saved
            asm._inside = one
        assert len(got) == len(ref) == len(B)
        for a, b in zip(got, ref):
            _same_cells(a, b)
        n_asked.append(len(calls))
    assert n_asked[0] > 0  # the boxes without a piece of a region were asked about


def _split_params_ref(asm, bx, cands, near):
    """``CellAssembler._split_params`` as it was before the roots on a side were found by bisection (every
    root compared with the side's range)."""
    from features.cells import Degenerate

    x0, y0, x1, y1 = bx
    tol = max(1e-9 * max(x1 - x0, y1 - y0), asm._merge)
    cset = set(cands)
    out = []
    for k in near:
        E = asm._E[k]
        left, right = asm._regions[k]
        if left not in cset and right not in cset:
            continue
        if not E.ok:
            raise Degenerate("curve type")
        ts = [(E.u0, E.a0[0], E.a0[1], False), (E.u1, E.a1[0], E.a1[1], False)]
        for axis, c, lo_o, hi_o in ((0, x0, y0, y1), (0, x1, y0, y1), (1, y0, x0, x1), (1, y1, x0, x1)):
            if E.bounds[axis] > c or E.bounds[axis + 2] < c:
                continue
            roots, tang, dropped = asm._crossings(E, axis, c, tol)
            for u, o in roots:
                if lo_o - tol <= o <= hi_o + tol:
                    ts.append((u, c, o, False) if axis == 0 else (u, o, c, False))
            if not tang:
                continue
            n_in = 0
            for u, o in tang:
                if lo_o - tol <= o <= hi_o + tol:
                    ts.append((u, c, o, True) if axis == 0 else (u, o, c, True))
                    n_in += 1
            if n_in < len(tang) and any(lo_o - tol <= o <= hi_o + tol for _u, o in dropped):
                raise Degenerate("tangency beyond a corner")
        ts.sort()
        out.append((k, ts, [0.5 * (a[0] + b[0]) for a, b in zip(ts, ts[1:])]))
    return out


@pytest.mark.parametrize("name", NAMES)
def test_split_params_equals_every_root_compared(name: str) -> None:
    from features.cells import Degenerate

    model = _model(name)
    asm = model._assembler_for()
    rng = np.random.default_rng(11)
    x0, y0, x1, y1 = model.bounds
    size = max(x1 - x0, y1 - y0)
    B = _grid(model, 5) + _grid(model, 7)
    # and boxes at random places and sizes
    for _ in range(300):
        s = size * 2.0 ** -rng.uniform(2, 8)
        a, b = rng.uniform(x0 - s, x1), rng.uniform(y0 - s, y1)
        B.append((a, b, a + s, b + s))
    n_roots = 0
    for bx, near in zip(B, asm._near_edges(B)):
        c = model._candidates(bx)
        try:
            ref = _split_params_ref(asm, bx, c, near)
        except Degenerate as exc:
            with pytest.raises(Degenerate, match=str(exc.args[0])):
                asm._split_params(bx, c, near)
            continue
        got = asm._split_params(bx, c, near)
        assert got == ref
        n_roots += sum(len(ts) - 2 for _k, ts, _um in got)
    assert n_roots > 100


@pytest.mark.parametrize("name", NAMES)
def test_one_piece_walk_equals_the_general_walk(name: str) -> None:
    model = _model(name)
    asm = model._assembler_for()
    B = _grid(model, 5) + _grid(model, 7)
    cands = [model._candidates(b) for b in B]
    defl = [max(1e-3 * max(b[2] - b[0], b[3] - b[1]), model._tol.geometry) for b in B]
    got = asm.cells_many(B, cands, defl)
    asm._one_piece = False
    try:
        ref = asm.cells_many(B, cands, defl)
    finally:
        del asm._one_piece
    assert sum(not isinstance(g, str) for g in got) > 50
    for a, b in zip(got, ref):
        _same_cells(a, b)
