"""numpy images of OCCT B-spline and Bezier curves, for exact areas without GProp.

A quadtree cell's face is bounded by box sides (lines) and by pieces of the model's edges: the same
``Geom_BSplineCurve`` (the Boolean keeps the curve handle and changes only the parameter range). This
module reads a curve's poles, weights and knots once (:class:`SplineImage`, cached per curve by the caller)
and integrates Green's theorem on any parameter range with a few numpy calls (``scipy.interpolate.BSpline``
on homogeneous coordinates), instead of OCCT's adaptive surface integration (~0.3 ms per cell face).

Quadrature: Gauss-Legendre per knot span. For a polynomial curve of degree p the integrand
``(x - ox) y' - (y - oy) x'`` has degree 2p - 1 in a span, so p points are exact; a rational curve gets
``p + _RATIONAL_EXTRA`` points per span (measured against GProp and against exact circle areas, see
tests/test_splines.py).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from OCP.Geom import Geom_BezierCurve, Geom_BSplineCurve, Geom_TrimmedCurve
from scipy.interpolate import BSpline, PPoly

__all__ = ["SplineImage", "spline_image"]

_RATIONAL_EXTRA = 12
"""Gauss points per knot span beyond the degree to start from for rational curves (measured on OCCT's
NURBS circles: the 120-degree spans of ``Convert_TgtThetaOver2`` reach 2e-16 relative with degree + 12
points, 5e-12 with degree + 8; ``Convert_QuasiAngular`` and ``Convert_RationalC1`` need degree + 8 and
+ 6). :class:`SplineImage` doubles the count until every whole span agrees with twice as many points to
``_RATIONAL_REL``."""

_RATIONAL_REL = 1e-14
"""Agreement asked of a rational curve's span integrals between n and 2n Gauss points (relative to the
sum of their magnitudes)."""

_RATIONAL_MAX = 256
"""Most Gauss points per span; a rational curve that has not converged by then is not imaged."""

_CHECK_REL = 1e-12
"""Largest distance (relative to the curve's size) between the numpy image and OCCT's own evaluation at
the check parameters; a curve whose image disagrees is not imaged (its faces keep GProp)."""


class SplineImage:
    """A B-spline or Bezier curve as a scipy ``BSpline`` of homogeneous coordinates ``(wx, wy, w)``.

    ``first``, ``last``: the curve's parameter range (a periodic curve's period is ``last - first`` and
    any parameter is accepted); ``breaks``: its distinct knots in ``[first, last]``."""

    __slots__ = ("handle", "spline", "deriv", "rational", "breaks", "first", "last", "period", "xi", "wi", "_pp", "_hn")

    def __init__(self, handle: Any, t: NDArray[np.float64], c: NDArray[np.float64], k: int,
                 rational: bool, first: float, last: float, periodic: bool) -> None:
        self.handle = handle  # keeps the OCCT curve (and so its Python wrapper's id) alive
        self.spline = BSpline(t, c, k, extrapolate="periodic" if periodic else True)
        self.deriv = self.spline.derivative()
        self.rational = rational
        self.first, self.last = first, last
        self.period = (last - first) if periodic else 0.0
        b = np.unique(t[(t >= first) & (t <= last)])
        self.breaks = np.unique(np.r_[b, b + self.period]) if periodic else b
        n = max(k, 1) + (_RATIONAL_EXTRA if rational else 0)
        self.xi, self.wi = np.polynomial.legendre.leggauss(n)
        self._pp: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._hn: Any = None
        if rational:  # more points until the whole spans agree with twice as many (once per curve)
            spans = np.unique(np.r_[first, b[(b > first) & (b < last)], last])
            ctr = c[:, :2].sum(axis=0) / c[:, 2].sum()
            v = self._spans(spans, float(ctr[0]), float(ctr[1]))
            while True:
                xi, wi = self.xi, self.wi
                self.xi, self.wi = np.polynomial.legendre.leggauss(2 * len(xi))
                v2 = self._spans(spans, float(ctr[0]), float(ctr[1]))
                if np.abs(v2 - v).max() <= _RATIONAL_REL * max(float(np.abs(v2).sum()), 1e-300):
                    self.xi, self.wi = xi, wi
                    break
                if len(self.xi) > _RATIONAL_MAX:
                    self.xi = self.wi = np.zeros(0)  # not converged: the caller drops the image
                    break
                v = v2

    def _spans(self, nodes: NDArray[np.float64], ox: float, oy: float) -> NDArray[np.float64]:
        """The integrals of ``(x - ox) dy - (y - oy) dx`` over the intervals between ``nodes`` ``(m,)``."""
        half = 0.5 * (nodes[1:] - nodes[:-1])
        mid = 0.5 * (nodes[1:] + nodes[:-1])
        u = (mid[:, None] + half[:, None] * self.xi).ravel()
        p, d = self._xy(u)
        f = ((p[:, 0] - ox) * d[:, 1] - (p[:, 1] - oy) * d[:, 0]).reshape(len(half), -1)
        return (f @ self.wi) * half

    def _xy(self, u: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Points ``(n, 2)`` and first derivatives ``(n, 2)`` at parameters ``u`` ``(n,)``."""
        h = self.spline(u)
        d = self.deriv(u)
        if not self.rational:
            return h[:, :2], d[:, :2]
        w = h[:, 2:3]
        p = h[:, :2] / w
        return p, (d[:, :2] - p * d[:, 2:3]) / w

    def points(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """Points ``(n, 2)`` at parameters ``u`` ``(n,)``."""
        h = self.spline(np.asarray(u, dtype=float))
        return h[:, :2] / h[:, 2:3] if self.rational else h[:, :2]

    def green(self, u0: float, u1: float, ox: float, oy: float) -> float:
        """The integral over ``[u0, u1]`` (``u0 <= u1``) of ``(x - ox) dy - (y - oy) dx``: twice the signed
        area swept about ``(ox, oy)``."""
        if self.period:
            s = math.floor((u0 - self.first) / self.period) * self.period
            u0, u1 = u0 - s, u1 - s
        b = self.breaks
        i0, i1 = int(np.searchsorted(b, u0, "right")), int(np.searchsorted(b, u1, "left"))
        nodes = np.empty(i1 - i0 + 2)
        nodes[0], nodes[-1] = u0, u1
        nodes[1:-1] = b[i0:i1]
        half = 0.5 * (nodes[1:] - nodes[:-1])
        mid = 0.5 * (nodes[1:] + nodes[:-1])
        u = (mid[:, None] + half[:, None] * self.xi).ravel()
        wq = (half[:, None] * self.wi).ravel()
        p, d = self._xy(u)
        f = (p[:, 0] - ox) * d[:, 1] - (p[:, 1] - oy) * d[:, 0]
        return float(wq @ f)


    def green_many(self, u0: NDArray[np.float64], u1: NDArray[np.float64], ox: NDArray[np.float64],
                   oy: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`green` of many ranges at once (``(n,)`` each, ``u0 <= u1``): one evaluation of the spline
        at every Gauss point of every range."""
        u0 = np.asarray(u0, dtype=float)
        u1 = np.asarray(u1, dtype=float)
        n = len(u0)
        if n == 0:
            return np.zeros(0)
        if self.period:
            s = np.floor((u0 - self.first) / self.period) * self.period
            u0, u1 = u0 - s, u1 - s
        b = self.breaks
        i0 = np.searchsorted(b, u0, "right")
        i1 = np.maximum(np.searchsorted(b, u1, "left"), i0)
        cnt = i1 - i0 + 1  # intervals of each range
        term = np.repeat(np.arange(n), cnt)
        k = np.arange(len(term)) - np.repeat(np.cumsum(cnt) - cnt, cnt)  # interval index within its range
        last = len(b) - 1
        start = np.where(k == 0, u0[term], b[np.clip(i0[term] + k - 1, 0, last)])
        end = np.where(k == cnt[term] - 1, u1[term], b[np.clip(i0[term] + k, 0, last)])
        half = 0.5 * (end - start)
        mid = 0.5 * (end + start)
        nq = len(self.xi)
        u = (mid[:, None] + half[:, None] * self.xi).ravel()
        p, d = self._xy(u)
        oxr = np.repeat(np.asarray(ox, dtype=float)[term], nq)
        oyr = np.repeat(np.asarray(oy, dtype=float)[term], nq)
        f = ((p[:, 0] - oxr) * d[:, 1] - (p[:, 1] - oyr) * d[:, 0]).reshape(-1, nq)
        vals = (f @ self.wi) * half
        out = np.zeros(n)
        np.add.at(out, term, vals)
        return out


    def _power(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """A polynomial curve's pieces in the local power basis (built once): the starts ``(m + 1,)`` of
        its ``m`` non-empty knot spans (and the end) and per span the coefficients ``(m, 10, 2)`` (degree
        ``k``: ``4k - 2``) of the point and its first three derivatives in ``d = u - start``, each lowest
        power first, one after the other (from ``scipy.interpolate.PPoly.from_spline``)."""
        if self._pp is None:
            sp = self.spline
            cs, x = [], None
            for axis in range(2):
                pp = PPoly.from_spline((sp.t, sp.c[:, axis], sp.k), extrapolate=False)
                x = pp.x
                cs.append(pp.c)
            assert x is not None
            keep = np.flatnonzero(x[1:] > x[:-1])
            starts = np.r_[x[keep], x[keep[-1] + 1]]
            a = np.stack([c[::-1, keep] for c in cs], axis=2).transpose(1, 0, 2)  # (m, k + 1, 2) ascending
            k = a.shape[1] - 1
            blocks = []
            for o in range(4):  # the o-th derivative: sum_i a[i + o] (i + o)! / i! d^i
                f = np.array([math.factorial(i + o) / math.factorial(i) for i in range(max(k + 1 - o, 0))])
                blocks.append(a[:, o:, :] * f[None, :, None] if len(f) else np.zeros((len(a), 1, 2)))
            self._pp = (np.ascontiguousarray(starts), np.ascontiguousarray(np.concatenate(blocks, axis=1)))
        return self._pp

    def _derivs(self, u: NDArray[np.float64], order: int = 3) -> list[NDArray[np.float64]]:
        """A polynomial curve's point and its first ``order`` (<= 3) derivatives, ``(n, 2)`` each, at ``u``
        ``(n,)`` (inside the spline's knot range; Horner in the local power basis, point by point: the
        values do not depend on the batch)."""
        x, w = self._power()
        i = np.searchsorted(x, u, "right") - 1
        np.clip(i, 0, len(x) - 2, out=i)
        d = (u - x[i])[:, None]
        g = w[i]  # (n, 10, 2)
        k = self.spline.k
        out = []
        lo = 0
        for o in range(order + 1):
            nc = max(k + 1 - o, 1)
            v = g[:, lo + nc - 1]
            for j in range(nc - 2, -1, -1):
                v = v * d + g[:, lo + j]
            out.append(v)
            lo += nc
        return out

    def _horner(self) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple[int, ...]]:
        """:meth:`_power`'s coefficients arranged for one Horner pass over the point and its first three
        derivatives together (built once): the span starts ``(m + 1,)``, ``(m, k + 1, 4, 2)`` with
        ``[:, s, o]`` the coefficient of derivative ``o`` used at Horner step ``s`` (0: the highest power),
        and per step ``s >= 1`` how many derivatives (a prefix, the lower orders) still take a step."""
        x, w = self._power()
        k = self.spline.k
        ncs = [max(k + 1 - o, 1) for o in range(4)]
        h = np.zeros((len(w), ncs[0], 4, 2))
        lo = 0
        for o, nc in enumerate(ncs):
            for s in range(nc):
                h[:, s, o] = w[:, lo + nc - 1 - s]
            lo += nc
        steps = tuple(sum(nc > s for nc in ncs) for s in range(1, ncs[0]))
        return x, h, steps

    def _derivs4(self, u: NDArray[np.float64], order: int = 3) -> NDArray[np.float64]:
        """:meth:`_derivs` as one array ``(n, order + 1, 2)`` (``order`` 0 or 3): the same operations
        point by point (Horner from the highest power, each derivative its own coefficients), so the same
        bits, in fewer numpy calls."""
        hit = self._hn
        if hit is None:
            hit = self._hn = self._horner()
        x, h, steps = hit
        i = np.searchsorted(x, u, "right") - 1
        np.minimum(np.maximum(i, 0, out=i), len(x) - 2, out=i)  # np.clip's values, without its overhead
        d = (u - x.take(i))[:, None, None]
        if order == 0:
            g = h.take(i, axis=0)[:, :, :1]  # (n, k + 1, 1, 2)
            v = g[:, 0].copy()
            for s in range(1, g.shape[1]):
                v = v * d + g[:, s]
            return v
        g = h.take(i, axis=0)  # (n, k + 1, 4, 2)
        v = g[:, 0].copy()
        for s, no in enumerate(steps, 1):
            v[:, :no] = v[:, :no] * d + g[:, s, :no]
        return v

    def project(self, pts: NDArray[np.float64], seed: NDArray[np.float64], u0: float, u1: float,
                closed: bool, iterations: int = 10) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """The closest points ``(n, 2)`` of ``pts`` ``(n, 2)`` on a POLYNOMIAL curve's range ``[u0, u1]``
        by Newton on ``f(u) = C'(u) . (C(u) - p) = 0`` from the parameters ``seed`` ``(n,)`` (clamped to
        the range, or wrapped for a ``closed`` range of a periodic curve), and which converged ``(n,)``:
        ``f' > 0`` (a minimum of the distance), the error estimate of the last step
        ``|f''| / (2 f') x step^2`` at most ``1e-14`` of the range, and no farther than the seed's point.
        The others' rows are meaningless (for the caller's fallback). Point by point: the same point gives
        the same bits in any batch. Each iteration evaluates only the points still iterating (and, for
        their final point, those that converged at the previous one): the same bits as iterating every
        point until all have converged (the previous form, the reference of tests/test_project_newton.py)."""
        if self.rational:
            raise ValueError("SplineImage.project: polynomial curves only")
        p = np.asarray(pts, dtype=float).reshape(-1, 2)
        n = len(p)
        u = np.clip(np.asarray(seed, dtype=float).reshape(-1), u0, u1)
        span = float(u1 - u0)
        wrap = closed and self.period > 0.0
        sp = self.spline
        a, b = float(sp.t[sp.k]), float(sp.t[len(sp.t) - sp.k - 1])
        canon = bool(self.period) and not (a <= u0 and u0 + span <= b)
        tol = 1e-14 * max(span, 1e-300)
        q = np.empty((n, 2))
        fail = np.zeros(n, bool)
        act = np.arange(n)  # still iterating
        pend = act[:0]  # converged at the last iteration: their point at the new parameter is pending
        d_seed = np.zeros(n)
        for it in range(iterations):
            na = len(act)
            ev = np.concatenate([act, pend]) if len(pend) else act
            ue = u[ev]
            V = self._derivs4(a + np.mod(ue - a, b - a) if canon else ue)
            if len(pend):
                q[pend] = V[na:, 0]
                V, ue = V[:na], ue[:na]
            r = V[:, 0] - p[act]
            if it == 0:
                d_seed = r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1]
            rd = V[:, 1:] * r[:, None, :]  # D1 r, D2 r, D3 r componentwise
            dr = rd[:, :, 0] + rd[:, :, 1]
            d11 = V[:, 1] * V[:, 1]
            d12 = V[:, 1] * V[:, 2]
            f = dr[:, 0]
            fp = dr[:, 1] + d11[:, 0] + d11[:, 1]
            fpp = dr[:, 2] + 3.0 * (d12[:, 0] + d12[:, 1])
            good = fp > 0.0
            allgood = bool(good.all())  # the usual case: the masks below are no-ops (the same values)
            fps = fp if allgood else np.where(good, fp, 1.0)
            step = f / fps if allgood else np.where(good, f / fps, 0.0)
            un = ue - step
            if wrap:
                un = u0 + np.mod(un - u0, span)
            else:
                np.clip(un, u0, u1, out=un)
            st = np.abs(step) if wrap else np.abs(un - ue)
            conv = (np.abs(fpp) / (2.0 * fps) * st * st <= tol) & (st <= 1e-6 * span)
            if allgood:
                u[act] = un
                pend = act[conv]
                act = act[~conv]
            else:  # frozen where it failed: its point is the one just evaluated
                bad = ~good
                fail[act[bad]] = True
                q[act[bad]] = V[bad, 0]
                u[act] = np.where(good, un, ue)
                conv &= good
                pend = act[conv]
                act = act[good & ~conv]
            if not len(act):
                break
        rest = np.concatenate([act, pend]) if len(act) else pend
        if len(rest):
            ur = u[rest]
            q[rest] = self._derivs4(a + np.mod(ur - a, b - a) if canon else ur, 0)[:, 0]
        rq = q - p
        ok = ~fail & (rq[:, 0] * rq[:, 0] + rq[:, 1] * rq[:, 1] <= d_seed * (1.0 + 1e-12))
        if len(act):
            ok[act] = False
        return q, ok

def _weights(curve: Any, n: int) -> NDArray[np.float64]:
    """The weights of a rational curve, one by one: ``Weights()`` returns OCCT's own array by pointer on OCP
    8, which Python then frees a second time (an abort at exit, seen here)."""
    return np.array([curve.Weight(i) for i in range(1, n + 1)], dtype=float)


def spline_image(curve: Any) -> SplineImage | None:
    """The :class:`SplineImage` of a ``Geom_BSplineCurve`` / ``Geom_BezierCurve`` (a ``Geom_TrimmedCurve``
    on one: its basis curve, same parameter), or ``None`` for any other curve or when the image disagrees
    with OCCT's evaluation by more than ``_CHECK_REL`` of the curve's size."""
    handle = curve
    while isinstance(curve, Geom_TrimmedCurve):
        curve = curve.BasisCurve()
    if isinstance(curve, Geom_BSplineCurve):
        k = curve.Degree()
        poles = np.array([(q.X(), q.Y()) for q in curve.Poles()], dtype=float)
        t = np.array(list(curve.KnotSequence()), dtype=float)
        rational = bool(curve.IsRational())
        w = _weights(curve, len(poles)) if rational else np.ones(len(poles))
        periodic = bool(curve.IsPeriodic())
        first, last = float(curve.FirstParameter()), float(curve.LastParameter())
        ncoef = len(t) - k - 1
        if periodic:  # OCCT's flat knots of a periodic curve: the poles wrap around
            idx = np.arange(ncoef) % len(poles)
            poles, w = poles[idx], w[idx]
        if ncoef != len(poles):
            return None
    elif isinstance(curve, Geom_BezierCurve):
        k = curve.Degree()
        poles = np.array([(q.X(), q.Y()) for q in curve.Poles()], dtype=float)
        rational = bool(curve.IsRational())
        w = _weights(curve, len(poles)) if rational else np.ones(len(poles))
        t = np.r_[np.zeros(k + 1), np.ones(k + 1)]
        periodic, first, last = False, 0.0, 1.0
    else:
        return None
    c = np.column_stack([poles * w[:, None], w])
    img = SplineImage(handle, t, c, k, rational, first, last, periodic)
    if not len(img.xi):
        return None
    # self-check against OCCT at the span midpoints and the ends (at most ~200 points, once per curve)
    b = img.breaks[img.breaks <= last]
    us = np.unique(np.r_[first, last, 0.5 * (b[1:] + b[:-1])])
    if len(us) > 200:
        us = us[np.linspace(0, len(us) - 1, 200).astype(int)]
    ref = np.array([(p.X(), p.Y()) for p in (curve.Value(float(u)) for u in us)])
    size = max(float(np.ptp(poles, axis=0).max()), 1e-300)
    if not np.all(np.isfinite(ref)) or np.abs(img.points(us) - ref).max() > _CHECK_REL * size:
        return None
    return img
