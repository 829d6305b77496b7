"""features.cells / features.model: the batched steps of the assembled cells equal the per-box (per-ring)
reference they replaced, bit for bit: the rings' merge, vertex snapping and orientation for all rings of a
call (``CellAssembler._finish_rings``) against ``_finish_one`` on each ring's merged points; the arcs'
Green integrals against :func:`features.geometry.edge_green`; the edges near each box
(``_near_edges``) against one comparison per box; the vectorised polygon check (``_checked_many``)
against one ``clip_by_rect`` per box."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import shapely

sys.path.insert(0, str(Path(__file__).resolve().parent))
import exload  # noqa: E402

pytest.importorskip("build123d")

from features.cells import _CIRCLE  # noqa: E402
from features.geometry import edge_green  # noqa: E402

NAMES = ["fibre_cell", "plate_holes_build123d", "paper_h2"]


def _model(name: str):
    return exload.example(name, "cells_batched").model


def _boxes(model, level: int) -> list[tuple[float, ...]]:
    return [tuple(float(v) for v in b) for b in exload.cut_boxes(model, level)]


def _merged(pts: list[tuple[float, float]], merge: float) -> np.ndarray:
    """The pre-batching merge of consecutive ring points (Python, point by point)."""
    kept = [pts[0]] + [p for o, p in zip(pts, pts[1:]) if abs(p[0] - o[0]) > merge or abs(p[1] - o[1]) > merge]
    if len(kept) > 1 and abs(kept[-1][0] - kept[0][0]) <= merge and abs(kept[-1][1] - kept[0][1]) <= merge:
        kept.pop()
    return np.array(kept, dtype=float)


@pytest.mark.parametrize("name", NAMES)
def test_finish_rings_equals_per_ring(name: str) -> None:
    model = _model(name)
    asm = model._assembler_for()
    calls = []
    orig = asm._finish_rings

    def spy():
        raw = list(asm._raw)
        out = orig()
        calls.append((raw, out))
        return out

    asm._finish_rings = spy
    try:
        B = _boxes(model, 5)
        got = model._assembled(B, [model._candidates(b) for b in B])
    finally:
        del asm._finish_rings
    assert all(g is not None for g in got)
    raw, arrays = calls[-1]  # (the earlier calls: classify_boxes, areas only)
    assert len(raw) > 50 and len(arrays) == len(raw)
    n_near = 0
    for (pts, bx, outer), arr in zip(raw, arrays):
        ref = asm._finish_one(_merged(pts, asm._merge), bx, outer)
        assert arr.dtype == ref.dtype and arr.shape == ref.shape
        assert arr.tobytes() == ref.tobytes()
        V = asm._verts
        n_near += bool(np.any(np.all(np.abs(arr[:, None, :] - V[None, :, :]) == 0, axis=2)))
    # some rings do have a model vertex (the slow path is exercised)
    assert n_near > 0


@pytest.mark.parametrize("name", NAMES)
def test_arc_green_equals_edge_green(name: str) -> None:
    model = _model(name)
    asm = model._assembler_for()
    rng = np.random.default_rng(3)
    arcs = [E for E in asm._E if E.kind == _CIRCLE]
    assert arcs
    for E in arcs:
        for _ in range(50):
            lo, hi = sorted(rng.uniform(E.u0, E.u1, 2).tolist())
            ox, oy = rng.uniform(-50.0, 50.0, 2).tolist()
            ref = edge_green(model._edges[E.k], model._adaptors[E.k], _CIRCLE, lo, hi, 0, 0, 0, 0, ox, oy, None)
            for rev in (False, True):
                got, terms = asm._green_parts([("edge", [E.k, lo, hi, rev, (0.0, 0.0), (0.0, 0.0)])], ox, oy)
                assert not terms
                assert got == (-ref if rev else ref)


@pytest.mark.parametrize("name", NAMES)
def test_near_edges_equals_per_box(name: str) -> None:
    model = _model(name)
    asm = model._assembler_for()
    B = _boxes(model, 4) + _boxes(model, 6)
    eb = asm._eb
    got = list(asm._near_edges(B, chunk=37))
    assert len(got) == len(B)
    for (x0, y0, x1, y1), near in zip(B, got):
        tol = max(1e-9 * max(x1 - x0, y1 - y0), asm._merge)
        ref = np.flatnonzero((eb[:, 0] <= x1 + tol) & (eb[:, 2] >= x0 - tol)
                             & (eb[:, 1] <= y1 + tol) & (eb[:, 3] >= y0 - tol)).tolist()
        assert near == ref


def test_checked_many_equals_clip_per_box() -> None:
    model = _model("plate_holes_build123d")
    B = _boxes(model, 5)
    items = []
    for b, cells in zip(B, model._assembled(B, [model._candidates(b) for b in B], rings=False)):
        by_r: dict[int, list] = {}
        for c in cells:
            by_r.setdefault(c.region, []).append(c)
        items.extend((b, r, cs) for r, cs in by_r.items())
    assert len(items) > 20
    before = len(model.kernel_fallbacks)
    out = model._checked_many(items)
    assert len(model.kernel_fallbacks) == before  # every assembled cell passes the check
    for (b, r, cs), o in zip(items, out):
        assert o is cs
        e = shapely.clip_by_rect(model._check_piece(r, b), *b)
        side = max(b[2] - b[0], b[3] - b[1])
        bound = 4.0 * model._check_chord * (e.length + 4.0 * side) + model._tol.area
        assert abs(sum(c.area for c in cs) - e.area) <= bound
