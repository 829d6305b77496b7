"""features.splines.SplineImage.project / features.model.HetObject.project: the numpy Newton projection on
polynomial B-spline edges, certified against OCCT's (``Extrema_LocateExtPC`` from the same seeds, the
``numpy_projection = False`` path, and the full search ``Extrema_ExtPC``)."""

from __future__ import annotations

import numpy as np
import pytest
from build123d import Edge
from OCP.BRep import BRep_Tool
from OCP.Extrema import Extrema_ExtPC
from OCP.GeomAdaptor import GeomAdaptor_Curve
from OCP.gp import gp_Pnt
from OCP.TopLoc import TopLoc_Location

import exload
from features.splines import spline_image
from meshcheck import exact_project


def _blade():
    return exload.example("turbine_blade", "project_spline").model


def _spline_curves(model) -> list[int]:
    return [k for k in range(len(model.edges)) if model._projection_image(k)[0] is not None]


def _points(model, k: int, rng: np.random.Generator, n_near: int, n_far: int) -> np.ndarray:
    pts = model.discretise(1e-3, 0.5).curves[k].points
    lo, hi = np.array(model.bounds[:2]), np.array(model.bounds[2:])
    near = pts[rng.integers(0, len(pts), n_near)] + rng.normal(0.0, 0.05, (n_near, 2))
    closer = pts[rng.integers(0, len(pts), n_near)] + rng.normal(0.0, 1e-4, (n_near, 2))
    return np.vstack([near, closer, rng.uniform(lo, hi, (n_far, 2)), pts[[0, -1]]])


def test_numpy_projection_equals_occt_on_the_blade_splines() -> None:
    model = _blade()
    size = model.tolerances.size
    rng = np.random.default_rng(11)
    ks = _spline_curves(model)
    assert len(ks) == 2  # the outer profile and the interface, periodic polynomial B-splines
    for k in ks:
        x = _points(model, k, rng, 500, 200)
        ids = np.full(len(x), k)
        fast = model.project(x, ids)
        model.numpy_projection = False
        try:
            occt = model.project(x, ids)
        finally:
            model.numpy_projection = True
        full = exact_project(model, x, ids)
        d_fast, d_occt, d_full = (np.hypot(*(x - q).T) for q in (fast, occt, full))
        # the same local minimum as OCCT's Newton from the same seed: equal distances, nearly equal points
        np.testing.assert_allclose(d_fast, d_occt, rtol=0, atol=1e-12 * size)
        np.testing.assert_allclose(fast, occt, rtol=0, atol=1e-9 * size)
        assert (d_fast <= d_full + 1e-12 * size).all()
        # the results lie on the curve: projecting them again moves them by rounding only
        again = model.project(fast, ids)
        np.testing.assert_allclose(again, fast, rtol=0, atol=1e-12 * size)


def test_newton_converges_for_points_near_the_curve() -> None:
    model = _blade()
    rng = np.random.default_rng(3)
    for k in _spline_curves(model):
        img, wrap = model._projection_image(k)
        assert wrap  # whole periodic curves: the parameters wrap around
        c = model._adaptors[k]
        x = _points(model, k, rng, 400, 0)
        seeds = model._projection_seeds(k, x)
        q, ok = img.project(x, seeds, c.FirstParameter(), c.LastParameter(), wrap)
        assert ok.all()  # no OCCT fallback for points within 0.05 mm (0.1 % of the blade) of the curve


def test_projection_does_not_depend_on_the_batch() -> None:
    model = _blade()
    rng = np.random.default_rng(7)
    for k in _spline_curves(model):
        x = _points(model, k, rng, 60, 20)
        ids = np.full(len(x), k)
        whole = model.project(x, ids)
        one_by_one = np.vstack([model.project(x[i:i + 1], ids[i:i + 1]) for i in range(len(x))])
        halves = np.vstack([model.project(x[:37], ids[:37]), model.project(x[37:], ids[37:])])
        assert np.array_equal(whole, one_by_one)
        assert np.array_equal(whole, halves)


def _full_search(curve, u0: float, u1: float, p: np.ndarray) -> np.ndarray:
    """The closest point of ``p`` on ``curve`` over ``[u0, u1]``, ends included (Extrema_ExtPC)."""
    a = GeomAdaptor_Curve(curve, u0, u1)
    ends = [curve.Value(u0), curve.Value(u1)]
    best = min(((q.X(), q.Y()) for q in ends), key=lambda q: (q[0] - p[0]) ** 2 + (q[1] - p[1]) ** 2)
    bd = (best[0] - p[0]) ** 2 + (best[1] - p[1]) ** 2
    ext = Extrema_ExtPC(gp_Pnt(float(p[0]), float(p[1]), 0.0), a, u0, u1)
    if ext.IsDone():
        for j in range(1, ext.NbExt() + 1):
            if ext.SquareDistance(j) < bd:
                bd = ext.SquareDistance(j)
                q = ext.Point(j).Value()
                best = (q.X(), q.Y())
    return np.array(best)


def test_open_spline_clamps_to_the_range_and_matches_the_full_search() -> None:
    e = Edge.make_spline([(0, 0), (3, 2), (6, -1), (9, 3), (12, 0)])
    curve = BRep_Tool.Curve_s(e.wrapped, TopLoc_Location(), 0.0, 0.0)
    img = spline_image(curve)
    assert img is not None and not img.rational and img.period == 0.0
    u0, u1 = img.first, img.last
    rng = np.random.default_rng(2)
    us = rng.uniform(u0, u1, 300)
    x = np.vstack([img.points(us) + rng.normal(0.0, 0.2, (300, 2)),
                   [[-2.0, -1.0], [14.0, 1.0], [0.0, 0.5], [12.0, -0.5]]])  # beyond the ends
    # seeds: the nearest of 200 points on the curve (the model uses a fine polyline's foot)
    grid = np.linspace(u0, u1, 200)
    gp = img.points(grid)
    seeds = grid[np.argmin(((x[:, None, :] - gp[None]) ** 2).sum(-1), axis=1)]
    q, ok = img.project(x, seeds, u0, u1, False)
    assert ok.mean() > 0.95
    ref = np.array([_full_search(curve, u0, u1, p) for p in x])
    dq, dr = np.hypot(*(q - x).T), np.hypot(*(ref - x).T)
    np.testing.assert_allclose(dq[ok], dr[ok], rtol=0, atol=1e-12 * 12.0)
    # the points beyond the ends: clamped onto the end points
    np.testing.assert_allclose(q[-4:][ok[-4:]], ref[-4:][ok[-4:]], atol=1e-12)
    # a sub-range: the results stay on it
    a, b = u0 + 0.3 * (u1 - u0), u0 + 0.6 * (u1 - u0)
    qs, oks = img.project(x, np.clip(seeds, a, b), a, b, False)
    refs = np.array([_full_search(curve, a, b, p) for p in x])
    np.testing.assert_allclose(np.hypot(*(qs - x).T)[oks], np.hypot(*(refs - x).T)[oks], rtol=0, atol=1e-11)


def test_rational_curves_are_refused() -> None:
    circle = Edge.make_circle(2.0)
    from OCP.GeomConvert import GeomConvert

    bs = GeomConvert.CurveToBSplineCurve_s(BRep_Tool.Curve_s(circle.wrapped, TopLoc_Location(), 0.0, 0.0))
    img = spline_image(bs)
    assert img is not None and img.rational
    with pytest.raises(ValueError, match="polynomial"):
        img.project(np.zeros((1, 2)), np.zeros(1), img.first, img.last, False)
