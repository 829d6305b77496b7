"""features.model.HetObject._face_cell: the area and the rings of a cell face from one walk of its wires
agree with the separate references: the area with features.geometry.face_area (Green's theorem over the
face's edges in explorer order, GProp for other curves) to rounding, the rings with a plain re-walk
(BRepTools_WireExplorer, numpy) bit for bit, on the Splitter cells of two examples (lines, arcs, holes)
and on faces bounded by an ellipse (GProp) and a periodic B-spline (quadrature)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from OCP.BRep import BRep_Tool
from OCP.BRepAdaptor import BRepAdaptor_Curve
from OCP.BRepAlgoAPI import BRepAlgoAPI_Common
from OCP.BRepGProp import BRepGProp
from OCP.BRepTools import BRepTools, BRepTools_WireExplorer
from OCP.GeomAbs import GeomAbs_Line
from OCP.GProp import GProp_GProps
from OCP.TopAbs import TopAbs_FACE, TopAbs_REVERSED
from OCP.TopExp import TopExp_Explorer

from features.geometry import AREA_EPS, as_face, face_area, face_wires, to_face
from features.model import _box_face, _curve_params, _eval

sys.path.insert(0, str(Path(__file__).resolve().parent))
import exload  # noqa: E402


def _example(name: str):
    return exload.example(name, "face_cell").model


def _reference_rings(model, face, deflection: float) -> tuple[np.ndarray, ...]:
    """The rings as the pre-merge code built them: numpy per edge, concatenated, deduplicated."""
    outer = BRepTools.OuterWire_s(face)
    merge = model.tolerances.merge
    rings = []
    for wi, w in enumerate([outer] + [w for w in face_wires(face) if not w.IsSame(outer)]):
        pts = []
        we = BRepTools_WireExplorer(w, face)
        while we.More():
            e = we.Current()
            we.Next()
            c = BRepAdaptor_Curve(e)
            u0, u1 = c.FirstParameter(), c.LastParameter()
            if c.GetType() == GeomAbs_Line:
                a = c.Value(u1 if e.Orientation() == TopAbs_REVERSED else u0)
                pts.append(np.array([[a.X(), a.Y()]]))
                continue
            p = _eval(c, _curve_params(c, u0, u1, deflection, BRep_Tool.IsClosed_s(e)))
            if e.Orientation() == TopAbs_REVERSED:
                p = p[::-1]
            pts.append(p[:-1])
        ring = np.concatenate(pts, axis=0)
        keep = np.ones(len(ring), dtype=bool)
        keep[1:] = np.any(np.abs(ring[1:] - ring[:-1]) > merge, axis=1)
        ring = ring[keep]
        if len(ring) > 1 and np.all(np.abs(ring[-1] - ring[0]) <= merge):
            ring = ring[:-1]
        x, y = ring[:, 0], ring[:, 1]
        sa = float(x[:-1] @ y[1:] - x[1:] @ y[:-1]) + float(x[-1] * y[0] - x[0] * y[-1])
        if (wi == 0 and sa < 0) or (wi > 0 and sa > 0):
            ring = ring[::-1].copy()
        rings.append(ring)
    return tuple(rings)


def _gprop(face) -> float:
    props = GProp_GProps()
    BRepGProp.SurfaceProperties_s(face, props, AREA_EPS)
    return float(props.Mass())


def _check(model, face, deflection: float) -> float:
    area, rings = model._face_cell(face, deflection)
    assert area == pytest.approx(face_area(face), rel=1e-14, abs=1e-300)
    ref = _reference_rings(model, face, deflection)
    assert len(rings) == len(ref)
    for a, b in zip(rings, ref):
        assert a.shape == b.shape and a.dtype == np.float64 and a.flags.c_contiguous
        assert a.tobytes() == b.tobytes()
    return area


@pytest.mark.parametrize("name, level", [("paper_h2", 4), ("fibre_cell", 3)])
def test_splitter_cells_match_the_references(name: str, level: int) -> None:
    """Every cell face of the level's cut boxes: same area (to rounding) and rings (bit for bit); the
    cells of a box add up to the box's part of the object (GProp of the Common)."""
    model = _example(name)
    x0, y0, x1, y1 = model.bounds
    n = 2**level
    side = max(x1 - x0, y1 - y0) / n
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    lo = np.column_stack([x0 + i.ravel() * side, y0 + j.ravel() * side])
    boxes = np.hstack([lo, lo + side])
    state, _ = model.classify_boxes(boxes)
    cut = [tuple(b) for b in boxes[np.asarray(state) == 2].tolist()]
    per = model._split_many(cut, [model._candidates(b) for b in cut])
    assert per is not None
    n_faces = 0
    for b, faces in zip(cut, per):
        total = 0.0
        for r, fs in faces.items():
            for f in fs:
                total += _check(model, f, 1e-3 * side)
                n_faces += 1
        common = BRepAlgoAPI_Common(_box_face(b), model.compound).Shape()
        assert total == pytest.approx(_gprop(common), rel=1e-9, abs=model.tolerances.area)
    assert n_faces > 20


def test_gprop_fallback_and_spline_quadrature() -> None:
    """An ellipse face (no closed form: GProp) and a periodic B-spline face with a square hole
    (quadrature; two rings: CCW exterior, CW hole) keep face_area's areas."""
    import build123d as bd

    model = _example("paper_h2")
    ell = as_face(bd.Face(bd.Wire([bd.Edge.make_ellipse(2.0, 1.0)])), "ellipse")
    assert _check(model, ell, 1e-3) == pytest.approx(math.pi * 2.0, rel=1e-9)
    assert _check(model, ell, 1e-3) == _gprop(ell)
    t = np.linspace(0, 2 * math.pi, 23)[:-1]
    pts = [bd.Vector(3 + 2.0 * math.cos(a) + 0.3 * math.cos(3 * a), -1 + 1.2 * math.sin(a), 0) for a in t]
    blob = bd.Face(bd.Wire([bd.Edge.make_spline(pts, periodic=True)]))
    holed = as_face(blob - bd.Pos(3, -1) * bd.Rectangle(0.5, 0.5), "holed spline")
    exp = TopExp_Explorer(holed, TopAbs_FACE)
    face = to_face(exp.Current())
    area, rings = model._face_cell(face, 1e-4)
    assert len(rings) == 2
    sa = [0.5 * float(np.dot(r[:, 0], np.roll(r[:, 1], -1)) - np.dot(np.roll(r[:, 0], -1), r[:, 1])) for r in rings]
    assert sa[0] > 0 > sa[1]
    assert _check(model, face, 1e-4) == pytest.approx(_gprop(face), rel=1e-10)


def test_loops_close_chained_fast_path_agrees() -> None:
    """loops_close with the wires' chain starts (the O(n) check of consecutive edges first) answers as
    the all-pairs comparison: closed chains, chains with gaps at or above the limit, edges out of
    connection order (the fast check fails, all pairs decide) and two wires."""
    from features.geometry import loops_close

    rng = np.random.default_rng(5)
    n_true = n_false = 0
    for k in range(400):
        sizes = [int(rng.integers(1, 7)) for _ in range(1 + k % 2)]
        sx, sy, ex, ey, chains = [], [], [], [], []
        for n in sizes:
            chains.append(len(sx))
            p = rng.random((n, 2)) * 10.0
            q = np.roll(p, -1, axis=0)
            for a, b in zip(p, q):
                sx.append(float(a[0]))
                sy.append(float(a[1]))
                ex.append(float(b[0]))
                ey.append(float(b[1]))
        lim = 1e-9 * max(max(sx) - min(sx), max(sy) - min(sy))
        j = int(rng.integers(0, len(ex)))
        if k % 4 == 1:
            ex[j] += lim * rng.choice([0.5, 1.0, 2.0, 1e3])
        if k % 4 == 2:  # out of connection order: the pairs still close, the chain check does not
            o = rng.permutation(len(sx))
            sx, sy = [sx[i] for i in o], [sy[i] for i in o]
            ex, ey = [ex[i] for i in o], [ey[i] for i in o]
        want = loops_close(sx, sy, ex, ey)
        assert loops_close(sx, sy, ex, ey, chains) == want
        n_true += want
        n_false += not want
    assert n_true > 100 and n_false > 20
