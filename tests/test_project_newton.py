"""features.splines.SplineImage.project: Newton on the points still iterating only gives the bits of the
previous form (every point evaluated at every iteration until all have converged, kept below verbatim as
the reference), on the blade's periodic splines and on open B-splines / Bezier curves of degrees 1-5, for
random points near and far (many iterations, non-convergence, failures f' <= 0, clamping at the ends)."""

from __future__ import annotations

import numpy as np
import pytest
from build123d import Bezier
from OCP.BRep import BRep_Tool
from OCP.TopLoc import TopLoc_Location

import exload
from features.splines import SplineImage, spline_image


def _reference(self: SplineImage, pts, seed, u0, u1, closed, iterations=10):
    """SplineImage.project before it iterated only the unconverged points (verbatim)."""
    p = np.asarray(pts, dtype=float).reshape(-1, 2)
    n = len(p)
    u = np.clip(np.asarray(seed, dtype=float).reshape(-1), u0, u1)
    span = float(u1 - u0)
    wrap = closed and self.period > 0.0
    sp = self.spline
    a, b = float(sp.t[sp.k]), float(sp.t[len(sp.t) - sp.k - 1])
    canon = bool(self.period) and not (a <= u0 and u0 + span <= b)
    tol = 1e-14 * max(span, 1e-300)
    done = np.zeros(n, bool)
    fail = np.zeros(n, bool)
    d_seed = np.zeros(n)
    for it in range(iterations):
        C, D1, D2, D3 = self._derivs(a + np.mod(u - a, b - a) if canon else u)
        r = C - p
        if it == 0:
            d_seed = r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1]
        f = D1[:, 0] * r[:, 0] + D1[:, 1] * r[:, 1]
        fp = D2[:, 0] * r[:, 0] + D2[:, 1] * r[:, 1] + D1[:, 0] * D1[:, 0] + D1[:, 1] * D1[:, 1]
        fpp = (D3[:, 0] * r[:, 0] + D3[:, 1] * r[:, 1]
               + 3.0 * (D1[:, 0] * D2[:, 0] + D1[:, 1] * D2[:, 1]))
        good = fp > 0.0
        fps = np.where(good, fp, 1.0)
        step = np.where(good, f / fps, 0.0)
        un = u - step
        if wrap:
            un = u0 + np.mod(un - u0, span)
        else:
            np.clip(un, u0, u1, out=un)
        st = np.abs(step) if wrap else np.abs(un - u)
        conv = good & (np.abs(fpp) / (2.0 * fps) * st * st <= tol) & (st <= 1e-6 * span)
        new = ~done
        fail |= new & ~good
        u = np.where(new & good, un, u)
        done |= new & (conv | ~good)
        if done.all():
            break
    q = self._derivs(a + np.mod(u - a, b - a) if canon else u, 0)[0]
    rq = q - p
    ok = done & ~fail & (rq[:, 0] * rq[:, 0] + rq[:, 1] * rq[:, 1] <= d_seed * (1.0 + 1e-12))
    return q, ok


def _same(img: SplineImage, x, seeds, u0, u1, closed, iterations=10) -> np.ndarray:
    q, ok = img.project(x, seeds, u0, u1, closed, iterations)
    qr, okr = _reference(img, x, seeds, u0, u1, closed, iterations)
    assert np.array_equal(ok, okr)
    assert q.tobytes() == qr.tobytes()  # every row, the meaningless ones too, bit for bit (signed zeros)
    return ok


def _bspline(poles, k: int, rng) -> SplineImage:
    """An open clamped polynomial B-spline of degree ``k`` on ``[-1, 2]`` with random interior knots (one
    of them double for k > 1), built directly (no OCCT curve behind it)."""
    n = len(poles)
    inner = np.sort(rng.uniform(0.0, 1.0, n - k - 1))
    if k > 1 and len(inner) > 2:
        inner[1] = inner[2]  # a double knot (C^(k-2))
    t = np.r_[np.zeros(k + 1), inner, np.ones(k + 1)] * 3.0 - 1.0
    img = SplineImage(None, t, np.column_stack([poles, np.ones(n)]), k, False, -1.0, 2.0, False)
    assert not img.rational and img.period == 0.0
    return img


@pytest.mark.parametrize("k", [1, 2, 3, 4, 5])
def test_open_bsplines_every_degree(k: int) -> None:
    rng = np.random.default_rng(100 + k)
    poles = np.cumsum(rng.normal(0.0, 1.0, (k + 7, 2)), axis=0)
    img = _bspline(poles, k, rng)
    u0, u1 = img.first, img.last
    lo, hi = poles.min(axis=0) - 2.0, poles.max(axis=0) + 2.0
    us = rng.uniform(u0, u1, 400)
    x = np.vstack([img.points(us) + rng.normal(0.0, 0.05, (400, 2)), img.points(us[:50]),
                   rng.uniform(lo, hi, (300, 2))])
    for seeds, (a, b) in [(rng.uniform(u0, u1, len(x)), (u0, u1)),  # far seeds: many iterations, failures
                          (np.r_[us, us[:50], rng.uniform(u0, u1, 300)], (u0, u1)),
                          (rng.uniform(u0, u1, len(x)), (u0 + 0.2 * (u1 - u0), u0 + 0.7 * (u1 - u0)))]:
        ok = _same(img, x, seeds, a, b, False)
        assert ok.any() and not ok.all()
        for it in (0, 1, 2, 3):  # cut short: points still iterating at the end
            _same(img, x, seeds, a, b, False, it)
    _same(img, x[:0], np.zeros(0), u0, u1, False)
    _same(img, x[:1], np.array([u0]), u0, u1, False)


def test_bezier() -> None:
    rng = np.random.default_rng(9)
    e = Bezier((0, 0), (1, 3), (4, -2), (6, 2), (7, 0))
    img = spline_image(BRep_Tool.Curve_s(e.wrapped, TopLoc_Location(), 0.0, 0.0))
    assert img is not None and not img.rational
    x = rng.uniform((-1, -3), (8, 4), (500, 2))
    _same(img, x, rng.uniform(0.0, 1.0, 500), 0.0, 1.0, False)


def test_blade_periodic_splines_wrapped_and_sub_ranges() -> None:
    model = exload.example("turbine_blade", "project_newton").model
    rng = np.random.default_rng(4)
    lo, hi = np.array(model.bounds[:2]), np.array(model.bounds[2:])
    ks = [k for k in range(len(model.edges)) if model._projection_image(k)[0] is not None]
    assert len(ks) == 2
    for k in ks:
        img, wrap = model._projection_image(k)
        c = model._adaptors[k]
        u0, u1 = c.FirstParameter(), c.LastParameter()
        pts = model.discretise(1e-3, 0.5).curves[k].points
        x = np.vstack([pts[rng.integers(0, len(pts), 300)] + rng.normal(0.0, 0.05, (300, 2)),
                       pts[rng.integers(0, len(pts), 100)] + rng.normal(0.0, 1e-6, (100, 2)),
                       rng.uniform(lo, hi, (300, 2))])
        seeds = model._projection_seeds(k, x)
        assert _same(img, x, seeds, u0, u1, wrap)[:400].all()
        span = u1 - u0
        _same(img, x, rng.uniform(u0 - span, u1 + span, len(x)), u0, u1, wrap)  # far seeds, wrapped
        _same(img, x, rng.uniform(u0, u1, len(x)), u0 + 0.25 * span, u0 + 1.1 * span, False)  # past the period
        _same(img, x, rng.uniform(u0, u1, len(x)), u0 + 0.1 * span, u0 + 0.4 * span, False)
