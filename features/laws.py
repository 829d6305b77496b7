"""Gradation laws g(d): how a material source's influence grows with the distance to it.

A law is evaluated on ``t = d / scale`` (``scale`` a length given at evaluation, the model size), so laws
are unit-free. Every law satisfies g(0) = 0, g non-decreasing and g > 0 for t > 0. Vectorised:
``weight(d, scale)`` takes distances ``(n,)`` and returns weights ``(n,)``.

For the Lipschitz bound of a graded material function (see :mod:`features.functions`) a law also gives
``derivative_max(t_lo, t_hi)``: an upper bound of dg/dt on ``[t_lo, t_hi]`` (``inf`` if unbounded there,
``None`` if unknown, e.g. a user's callable).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, Callable as _CallableT, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hetcad.errors import ModelError

__all__ = [
    "Law",
    "Linear",
    "Quadratic",
    "Power",
    "Exponential",
    "SaturatingExponential",
    "Smoothstep",
    "Callable",
    "law_from_dict",
]


def _positive(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ModelError(f"{what} = {value!r} is not a number")
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ModelError(f"{what} = {value!r} must be positive and finite")
    return v


class Law(ABC):
    """A gradation law g(t), t = d / scale >= 0."""

    name: str = "law"

    def weight(self, d: ArrayLike, scale: float = 1.0, where: str = "") -> NDArray[np.float64]:
        """Weights ``(n,)`` of distances ``d`` ``(n,)`` (>= 0) divided by ``scale`` (> 0)."""
        if not (scale > 0.0 and math.isfinite(scale)):
            raise ModelError(f"law {self.name!r}{_at(where)}: scale {scale!r} must be positive and finite")
        t = np.asarray(d, dtype=np.float64) / scale
        return self._g(t, where)

    @abstractmethod
    def _g(self, t: NDArray[np.float64], where: str) -> NDArray[np.float64]:
        """g at ``t`` ``(n,)``."""

    @abstractmethod
    def derivative_max(self, t_lo: float, t_hi: float) -> float | None:
        """An upper bound of g'(t) on ``[t_lo, t_hi]`` (``inf`` if unbounded, ``None`` if unknown)."""

    @abstractmethod
    def to_dict(self) -> dict[str, Any]:
        """JSON-safe description; :func:`law_from_dict` rebuilds the law."""

    def describe(self) -> str:
        """One line, e.g. ``power(p=0.5)``."""
        d = self.to_dict()
        args = ", ".join(f"{k}={v:g}" for k, v in d.items() if k != "law")
        return f"{d['law']}({args})" if args else d["law"]

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return self.to_dict() == other.to_dict()  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash(tuple(sorted(self.to_dict().items())))

    def __repr__(self) -> str:
        return self.describe()


def _at(where: str) -> str:
    return f" (at {where})" if where else ""


class Linear(Law):
    """g(t) = t."""

    name = "linear"

    def _g(self, t: NDArray[np.float64], where: str) -> NDArray[np.float64]:
        return t.copy()

    def derivative_max(self, t_lo: float, t_hi: float) -> float:
        return 1.0

    def to_dict(self) -> dict[str, Any]:
        return {"law": "linear"}


class Quadratic(Law):
    """g(t) = t^2."""

    name = "quadratic"

    def _g(self, t: NDArray[np.float64], where: str) -> NDArray[np.float64]:
        return t * t

    def derivative_max(self, t_lo: float, t_hi: float) -> float:
        return 2.0 * t_hi

    def to_dict(self) -> dict[str, Any]:
        return {"law": "quadratic"}


class Power(Law):
    """g(t) = t^p, p > 0 (p < 1: g' is unbounded at t = 0)."""

    name = "power"

    def __init__(self, p: float) -> None:
        self.p = _positive(p, "Power law: exponent p")

    def _g(self, t: NDArray[np.float64], where: str) -> NDArray[np.float64]:
        return np.power(t, self.p)

    def derivative_max(self, t_lo: float, t_hi: float) -> float:
        p = self.p
        if p == 1.0:
            return 1.0
        if p > 1.0:
            return p * t_hi ** (p - 1.0)
        return math.inf if t_lo <= 0.0 else p * t_lo ** (p - 1.0)

    def to_dict(self) -> dict[str, Any]:
        return {"law": "power", "p": self.p}


class Exponential(Law):
    """g(t) = exp(rate t) - 1, rate > 0."""

    name = "exponential"

    def __init__(self, rate: float) -> None:
        self.rate = _positive(rate, "Exponential law: rate")

    def _g(self, t: NDArray[np.float64], where: str) -> NDArray[np.float64]:
        return np.expm1(self.rate * t)

    def derivative_max(self, t_lo: float, t_hi: float) -> float:
        return self.rate * math.exp(self.rate * t_hi)

    def to_dict(self) -> dict[str, Any]:
        return {"law": "exponential", "rate": self.rate}


class SaturatingExponential(Law):
    """g(t) = gain (1 - exp(-rate t)), rate > 0, gain > 0."""

    name = "saturating_exponential"

    def __init__(self, rate: float, gain: float = 1.0) -> None:
        self.rate = _positive(rate, "SaturatingExponential law: rate")
        self.gain = _positive(gain, "SaturatingExponential law: gain")

    def _g(self, t: NDArray[np.float64], where: str) -> NDArray[np.float64]:
        return -self.gain * np.expm1(-self.rate * t)

    def derivative_max(self, t_lo: float, t_hi: float) -> float:
        return self.gain * self.rate * math.exp(-self.rate * max(t_lo, 0.0))

    def to_dict(self) -> dict[str, Any]:
        return {"law": "saturating_exponential", "rate": self.rate, "gain": self.gain}


class Smoothstep(Law):
    """g(t) = 3 s^2 - 2 s^3 + eps t with s = min(t, 1) and eps = 1e-6.

    The tiny linear term keeps g strictly increasing beyond t = 1 (the plain smoothstep is flat there,
    which would make every source beyond one scale length weigh the same).
    """

    name = "smoothstep"
    eps: float = 1e-6

    def _g(self, t: NDArray[np.float64], where: str) -> NDArray[np.float64]:
        s = np.minimum(t, 1.0)
        return s * s * (3.0 - 2.0 * s) + self.eps * t

    def derivative_max(self, t_lo: float, t_hi: float) -> float:
        def dg(t: float) -> float:
            return 6.0 * t * (1.0 - t) if t < 1.0 else 0.0

        if t_lo <= 0.5 <= t_hi:
            m = 1.5
        else:
            m = max(dg(t_lo), dg(t_hi))
        return m + self.eps

    def to_dict(self) -> dict[str, Any]:
        return {"law": "smoothstep"}


class Callable(Law):
    """A user's vectorised law: ``fn(t)`` with ``t = d / scale`` ``(n,)`` returning weights ``(n,)``.

    The result is checked at every call: an exception, a wrong shape, NaN/inf or a negative weight raise
    ModelError naming the law and ``where`` (the source / feature). A zero weight at t > 0 is treated like
    being on the source. Its derivative is unknown, so graded functions using it have no Lipschitz bound;
    it cannot be stored in a sidecar (``to_dict`` raises).
    """

    def __init__(self, fn: _CallableT[[NDArray[np.float64]], ArrayLike], name: str = "") -> None:
        if not callable(fn):
            raise ModelError(f"Callable law {name!r}: {fn!r} is not callable")
        self.fn = fn
        self.name = name or getattr(fn, "__name__", "callable")

    def _g(self, t: NDArray[np.float64], where: str) -> NDArray[np.float64]:
        label = f"callable law {self.name!r}{_at(where)}"
        try:
            w = self.fn(t)
        except Exception as exc:  # noqa: BLE001 - a user's function may raise anything
            raise ModelError(f"{label} raised {type(exc).__name__}: {exc}") from exc
        try:
            w = np.asarray(w, dtype=np.float64)
        except (TypeError, ValueError):
            raise ModelError(f"{label} returned {type(w).__name__}, not an array of numbers") from None
        if w.shape != t.shape:
            raise ModelError(f"{label} returned shape {w.shape} for input shape {t.shape}")
        finite = np.isfinite(w)
        if not finite.all():
            i = int(np.argmin(finite))
            raise ModelError(f"{label} returned {w[i]!r} (not finite) at d/scale = {t.flat[i]!r}")
        neg = w < 0.0
        if neg.any():
            i = int(np.argmax(neg))
            raise ModelError(f"{label} returned a negative weight {w[i]!r} at d/scale = {t.flat[i]!r}")
        return w

    def derivative_max(self, t_lo: float, t_hi: float) -> None:
        return None

    def to_dict(self) -> dict[str, Any]:
        raise ModelError(f"callable law {self.name!r} cannot be stored without code")

    def describe(self) -> str:
        return f"callable({self.name})"

    def __eq__(self, other: object) -> bool:
        return self is other

    def __hash__(self) -> int:
        return id(self)


_LAWS: dict[str, tuple[type[Law], tuple[str, ...]]] = {
    "linear": (Linear, ()),
    "quadratic": (Quadratic, ()),
    "power": (Power, ("p",)),
    "exponential": (Exponential, ("rate",)),
    "saturating_exponential": (SaturatingExponential, ("rate", "gain")),
    "smoothstep": (Smoothstep, ()),
}


def law_from_dict(d: Mapping[str, Any]) -> Law:
    """Inverse of ``Law.to_dict``. Unknown law names, unknown or missing parameters -> ModelError."""
    if not isinstance(d, Mapping) or "law" not in d:
        raise ModelError(f"law: expected a mapping with a 'law' key, got {d!r}")
    name = d["law"]
    if name not in _LAWS:
        raise ModelError(f"law {name!r} is unknown (known laws: {sorted(_LAWS)})")
    cls, params = _LAWS[name]
    extra = sorted(str(k) for k in d if k != "law" and k not in params)
    missing = [p for p in params if p not in d]
    if extra or missing:
        raise ModelError(f"law {name!r}: unknown keys {extra}, missing keys {missing} (expects {list(params)})")
    return cls(**{p: d[p] for p in params})
