"""Material functions: compositions as functions of the position.

``compositions(points (n, 2), scale) -> (n, k)``: rows in [0, 1] summing to 1. ``scale`` is the length
by which gradation laws divide distances (the model size). ``lipschitz(scale, bounds)`` bounds
|M(p) - M(q)|_2 / |p - q| for p, q in a box.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hetcad.errors import ModelError

from features.laws import Law, Linear, law_from_dict
from features.materials import check_compositions
from features.sources import Source

__all__ = ["MaterialFunction", "Uniform", "Graded", "Blend", "function_from_dict"]


def _points(points: ArrayLike, who: str) -> NDArray[np.float64]:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ModelError(f"{who}: points must have shape (n, 2), got {p.shape}")
    return p


def _scale(scale: float, who: str) -> float:
    if not (isinstance(scale, (int, float, np.integer, np.floating)) and math.isfinite(scale) and scale > 0):
        raise ModelError(f"{who}: scale {scale!r} must be a positive finite length")
    return float(scale)


class MaterialFunction(ABC):
    """Composition as a function of the position (see module docstring)."""

    n_materials: int

    @abstractmethod
    def compositions(self, points: ArrayLike, scale: float) -> NDArray[np.float64]:
        """Compositions ``(n, k)`` at ``points`` ``(n, 2)``; rows in [0, 1], summing to 1."""

    @abstractmethod
    def lipschitz(self, scale: float, bounds: tuple[float, float, float, float]) -> float | None:
        """Upper bound of |M(p) - M(q)|_2 / |p - q| for p, q in ``bounds`` ``(x0, y0, x1, y1)``;
        ``None`` if no finite bound is known."""

    @abstractmethod
    def to_dict(self) -> dict[str, Any]:
        """JSON-safe description; :func:`function_from_dict` rebuilds an equivalent function."""

    @abstractmethod
    def describe(self) -> str:
        """One line for summaries."""

    def __repr__(self) -> str:
        return self.describe()


class Uniform(MaterialFunction):
    """The same composition ``(k,)`` everywhere. Lipschitz constant 0."""

    def __init__(self, composition: ArrayLike, name: str = "") -> None:
        self.name = name
        try:
            comp = np.asarray(composition, dtype=np.float64)
        except (TypeError, ValueError):
            raise ModelError(f"Uniform {name!r}: composition {composition!r} is not numeric") from None
        if comp.ndim != 1:
            raise ModelError(f"Uniform {name!r}: composition must be 1D, got shape {comp.shape}")
        label = f"Uniform {name!r}" if name else "Uniform"
        self.composition: NDArray[np.float64] = check_compositions(comp, comp.size, label)[0]
        self.n_materials = int(self.composition.size)

    def compositions(self, points: ArrayLike, scale: float = 1.0) -> NDArray[np.float64]:
        p = _points(points, "Uniform")
        return np.tile(self.composition, (len(p), 1))

    def lipschitz(self, scale: float, bounds: tuple[float, float, float, float]) -> float:
        return 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"type": "uniform", "composition": self.composition.tolist()}

    def describe(self) -> str:
        return f"uniform {np.round(self.composition, 6).tolist()}"


class Graded(MaterialFunction):
    """Transfinite blend of material sources (Biswas, Shapiro & Tsukanov 2004).

    With distances d_i to the sources and laws g_i (a source's own law, else ``law``), evaluated on
    t_i = d_i / scale: w_i = prod_{j!=i} g_j / sum_k prod_{j!=k} g_j, M(p) = sum_i w_i M_i.
    Computed stably as w_i proportional to g_min / g_i when no g is zero; at a point on a source (g_i = 0)
    the composition is that source's, on several sources at once their average. One source gives its
    composition everywhere. All sources must have compositions of the same length.

    **Lipschitz bound** (per box). With u_i = 1/g_i, w_i = u_i / S, h_i = g_i'/g_i, treating the d_i as
    independent variables, dM/dd_k = w_k h_k (M(p) - M_k) and M(p) - M_k = sum_{i!=k} w_i (M_i - M_k), so
    |dM/dd_k| <= sum_{i!=k} w_i w_k h_k D_ik with D_ik = |M_i - M_k|_2. Since S >= u_i + u_k,
    w_i w_k <= g_i g_k / (g_i + g_k)^2, hence w_i w_k h_k <= g_k' g_i / (g_i + g_k)^2. Each distance is
    1-Lipschitz in p and in a box B takes values in [lo_k, hi_k] (:meth:`Source.box_distance_range`); the
    segment between d(p) and d(q) stays in the product of these intervals, so
    |M(p) - M(q)| <= |p - q| sum_k sum_{i!=k} D_ik sup g_k' sup_x x / (x + g_k(lo_k))^2 / scale,
    with x over [g_i(lo_i), g_i(hi_i)] (g non-decreasing; max of x/(x+a)^2 is 1/(4a) at x = a).
    ``sup g_k'`` is the law's ``derivative_max`` on [lo_k, hi_k] / scale. Sources i, k at distance s_ik
    apart satisfy d_i + d_k >= s_ik everywhere (triangle inequality; a half-plane, so the segment in
    d-space keeps it): the sup is taken over the two cases d_k >= s_ik / 2 and d_i >= s_ik / 2, which
    keeps the bound finite on boxes touching several disjoint sources. No finite bound (-> None): touching
    sources of different compositions inside the box, a Callable law (unknown derivative), Power(p < 1)
    on a box touching its source.
    """

    def __init__(self, sources: Sequence[Source], law: Law | None = None, name: str = "") -> None:
        self.name = name
        label = f"Graded {name!r}" if name else "Graded"
        srcs = list(sources)
        if not srcs:
            raise ModelError(f"{label}: at least one material source is required")
        for s in srcs:
            if not isinstance(s, Source):
                raise ModelError(f"{label}: {s!r} is not a Source")
        k = srcs[0].n_materials
        for i, s in enumerate(srcs):
            if s.n_materials != k:
                raise ModelError(
                    f"{label}: source {i} {s.name!r} has {s.n_materials} fractions, source 0 "
                    f"{srcs[0].name!r} has {k}"
                )
        law = Linear() if law is None else law
        if not isinstance(law, Law):
            raise ModelError(f"{label}: law {law!r} is not a Law")
        self.sources: tuple[Source, ...] = tuple(srcs)
        self.law = law
        self.n_materials = k
        self._label = label
        self._C = np.stack([s.composition for s in srcs])  # (m, k)
        self._sep: NDArray[np.float64] | None = None

    def _law(self, s: Source) -> Law:
        return s.law if s.law is not None else self.law

    def _where(self, i: int) -> str:
        s = self.sources[i]
        return f"source {i} {s.name!r} of {self._label}" if s.name else f"source {i} of {self._label}"

    def _unnormalised(self, points: ArrayLike, scale: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``U`` ``(m, n)`` and ``S`` ``(n,)`` with weights ``W = U / S`` (columns of points)."""
        p = _points(points, self._label)
        scale = _scale(scale, self._label)
        m, n = len(self.sources), len(p)
        G = np.empty((m, n))
        for j, s in enumerate(self.sources):
            G[j] = self._law(s).weight(s.distances(p), scale, where=self._where(j))
        gmin = G.min(axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            U = gmin / G  # in (0, 1]; NaN / 0 only in rows with a zero weight, fixed below
        zrows = np.flatnonzero(gmin <= 0.0)
        if len(zrows):
            U[:, zrows] = (G[:, zrows] <= 0.0).astype(np.float64)
        return U, U.sum(axis=0)

    def weights(self, points: ArrayLike, scale: float) -> NDArray[np.float64]:
        """Blend weights ``(n, m)`` of the ``m`` sources at ``points`` ``(n, 2)``; rows sum to 1."""
        if len(self.sources) == 1:
            return np.ones((len(_points(points, self._label)), 1))
        U, S = self._unnormalised(points, scale)
        return np.ascontiguousarray((U / S).T)

    def compositions(self, points: ArrayLike, scale: float) -> NDArray[np.float64]:
        if len(self.sources) == 1:
            return np.tile(self._C[0], (len(_points(points, self._label)), 1))
        U, S = self._unnormalised(points, scale)
        M = self._C.T @ U  # (k, n)
        M /= S
        np.clip(M, 0.0, 1.0, out=M)
        return np.ascontiguousarray(M.T)

    def _separations(self) -> NDArray[np.float64]:
        """``(m, m)`` lower bounds of the distance between sources i and k (0 if they touch)."""
        if self._sep is None:
            import shapely

            m = len(self.sources)
            geoms = []
            for s in self.sources:
                parts = [shapely.Point(p[0]) if len(p) == 1 else shapely.LineString(p) for p in s._all_polylines()]
                geoms.append(shapely.GeometryCollection(parts) if len(parts) > 1 else parts[0])
            sep = np.zeros((m, m))
            for i in range(m):
                for k in range(i + 1, m):
                    gap = float(shapely.distance(geoms[i], geoms[k]))
                    gap -= self.sources[i].tolerance + self.sources[k].tolerance  # arcs: chords vs true curve
                    sep[i, k] = sep[k, i] = max(gap, 0.0)
            self._sep = sep
        return self._sep

    def lipschitz(self, scale: float, bounds: tuple[float, float, float, float]) -> float | None:
        scale = _scale(scale, self._label)
        m = len(self.sources)
        if m == 1:
            return 0.0
        C = self._C
        D = np.sqrt(((C[:, None, :] - C[None, :, :]) ** 2).sum(axis=2))  # (m, m)
        sep = self._separations()
        rng = [s.box_distance_range(bounds) for s in self.sources]
        laws = [self._law(s) for s in self.sources]

        def g(j: int, d: float) -> float:
            return float(laws[j].weight(np.array([d]), scale, where=self._where(j))[0])

        total = 0.0
        for k in range(m):
            lo_k, hi_k = rng[k]
            for i in range(m):
                if i == k or D[i, k] == 0.0:
                    continue
                lo_i, hi_i = rng[i]
                # every point has d_i + d_k >= sep, hence d_k >= sep/2 or d_i >= sep/2
                half = 0.5 * sep[i, k]
                cases = []
                if half <= 0.0:
                    cases.append((lo_k, hi_k, lo_i, hi_i))
                else:
                    if max(lo_k, half) <= hi_k:
                        cases.append((max(lo_k, half), hi_k, lo_i, hi_i))
                    if max(lo_i, half) <= hi_i:
                        cases.append((lo_k, hi_k, max(lo_i, half), hi_i))
                worst = 0.0
                for dk0, dk1, di0, di1 in cases:
                    dm = laws[k].derivative_max(dk0 / scale, dk1 / scale)
                    if dm is None:
                        return None
                    if dm == 0.0:
                        continue
                    f = _sup_fraction(g(i, di0), g(i, di1), g(k, dk0))
                    worst = max(worst, dm * f)
                total += D[i, k] * worst
        total /= scale
        return float(total) if math.isfinite(total) else None

    def to_dict(self) -> dict[str, Any]:
        return {
            "type": "graded",
            "law": self.law.to_dict(),
            "sources": [s.to_dict() for s in self.sources],
        }

    def describe(self) -> str:
        return f"graded ({self.law.describe()}) from {len(self.sources)} sources: " + "; ".join(
            s.describe() for s in self.sources
        )


def _sup_fraction(xlo: float, xhi: float, a: float) -> float:
    """max of x / (x + a)^2 over x in [xlo, xhi] (a >= 0); inf when a = xlo = 0."""
    if a <= 0.0:
        return math.inf if xlo <= 0.0 else 1.0 / xlo
    if xlo <= a <= xhi:
        return 0.25 / a
    if a < xlo:
        return xlo / (xlo + a) ** 2
    return xhi / (xhi + a) ** 2


class Blend(MaterialFunction):
    """Mean of two material functions (the "blend" rule where two features overlap)."""

    def __init__(self, f1: MaterialFunction, f2: MaterialFunction) -> None:
        for f in (f1, f2):
            if not isinstance(f, MaterialFunction):
                raise ModelError(f"Blend: {f!r} is not a MaterialFunction")
        if f1.n_materials != f2.n_materials:
            raise ModelError(
                f"Blend: the functions have {f1.n_materials} and {f2.n_materials} materials"
            )
        self.f1, self.f2 = f1, f2
        self.n_materials = f1.n_materials

    def compositions(self, points: ArrayLike, scale: float) -> NDArray[np.float64]:
        return 0.5 * (self.f1.compositions(points, scale) + self.f2.compositions(points, scale))

    def lipschitz(self, scale: float, bounds: tuple[float, float, float, float]) -> float | None:
        a = self.f1.lipschitz(scale, bounds)
        b = self.f2.lipschitz(scale, bounds)
        if a is None or b is None:
            return None
        return 0.5 * (a + b)

    def to_dict(self) -> dict[str, Any]:
        return {"type": "blend", "functions": [self.f1.to_dict(), self.f2.to_dict()]}

    def describe(self) -> str:
        return f"blend of ({self.f1.describe()}) and ({self.f2.describe()})"


def function_from_dict(d: Mapping[str, Any]) -> MaterialFunction:
    """Inverse of ``MaterialFunction.to_dict``. Unknown types or keys -> ModelError."""
    if not isinstance(d, Mapping) or "type" not in d:
        raise ModelError(f"material function: expected a mapping with a 'type' key, got {d!r}")
    kind = d["type"]
    keys = {"uniform": {"type", "composition"}, "graded": {"type", "law", "sources"}, "blend": {"type", "functions"}}
    if kind not in keys:
        raise ModelError(f"material function type {kind!r} is unknown (known: {sorted(keys)})")
    unknown = sorted(str(k) for k in d if k not in keys[kind])
    missing = sorted(k for k in keys[kind] if k not in d)
    if unknown or missing:
        raise ModelError(f"material function {kind!r}: unknown keys {unknown}, missing keys {missing}")
    if kind == "uniform":
        return Uniform(d["composition"])
    if kind == "graded":
        return Graded([Source.from_dict(s) for s in d["sources"]], law=law_from_dict(d["law"]))
    fs = d["functions"]
    if not isinstance(fs, (list, tuple)) or len(fs) != 2:
        raise ModelError("material function 'blend': 'functions' must hold exactly two functions")
    return Blend(function_from_dict(fs[0]), function_from_dict(fs[1]))
