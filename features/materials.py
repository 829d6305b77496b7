"""Base materials, composition checks and mixing rules.

A model's materials are its composition axes, in order. A *composition* is a row of fractions of the base
materials, each in [0, 1], summing to 1 (paper eq. 1). Arrays are rows of points: compositions are
``(n, k)`` float64 with ``k`` the number of materials.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from enum import Enum
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hetcad.errors import ModelError

__all__ = ["Material", "MixingRule", "check_compositions", "mix_properties", "PROPERTY_NAMES"]

PROPERTY_NAMES: tuple[str, ...] = ("E", "nu", "density", "conductivity", "expansion")
"""Keys of the dictionary returned by :func:`mix_properties`, in order."""

_HEX = re.compile(r"^#([0-9a-fA-F]{6})$")
_FIELDS: tuple[str, ...] = ("name", "E", "nu", "density", "conductivity", "expansion", "color")


def _parse_color(value: Any, name: str) -> tuple[float, float, float]:
    if isinstance(value, str):
        m = _HEX.match(value.strip())
        if not m:
            raise ModelError(f"material {name!r}: color {value!r} is not a '#rrggbb' string")
        h = m.group(1)
        return (int(h[0:2], 16) / 255.0, int(h[2:4], 16) / 255.0, int(h[4:6], 16) / 255.0)
    try:
        seq = tuple(value)
    except TypeError:
        raise ModelError(f"material {name!r}: color {value!r} is neither an RGB triple nor '#rrggbb'") from None
    if len(seq) != 3:
        raise ModelError(f"material {name!r}: color {value!r} must have 3 components (RGB in [0, 1])")
    out = []
    for c in seq:
        if isinstance(c, bool) or not isinstance(c, (int, float, np.integer, np.floating)):
            raise ModelError(f"material {name!r}: color component {c!r} is not a number")
        c = float(c)
        if not (0.0 <= c <= 1.0):
            raise ModelError(f"material {name!r}: color component {c!r} is outside [0, 1]")
        out.append(c)
    return (out[0], out[1], out[2])


@dataclass(frozen=True)
class Material:
    """A named isotropic base material.

    ``E`` Young's modulus (> 0), ``nu`` Poisson's ratio (-1 < nu < 0.5), ``density``, ``conductivity``
    (>= 0), ``expansion`` (thermal expansion coefficient, any finite value), ``color`` RGB in [0, 1]
    (a ``"#rrggbb"`` string is accepted and normalised to a tuple). Units are the user's, consistent.
    """

    name: str
    E: float
    nu: float
    density: float = 0.0
    conductivity: float = 0.0
    expansion: float = 0.0
    color: tuple[float, float, float] = (0.5, 0.5, 0.5)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ModelError(f"material name must be a non-empty string, got {self.name!r}")
        for field in ("E", "nu", "density", "conductivity", "expansion"):
            v = getattr(self, field)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ModelError(f"material {self.name!r}: {field} = {v!r} is not a number")
            v = float(v)
            if not math.isfinite(v):
                raise ModelError(f"material {self.name!r}: {field} = {v!r} is not finite")
            object.__setattr__(self, field, v)
        if not self.E > 0.0:
            raise ModelError(f"material {self.name!r}: E = {self.E!r} must be > 0")
        if not (-1.0 < self.nu < 0.5):
            raise ModelError(f"material {self.name!r}: nu = {self.nu!r} must lie in (-1, 0.5)")
        for field in ("density", "conductivity"):
            if getattr(self, field) < 0.0:
                raise ModelError(f"material {self.name!r}: {field} = {getattr(self, field)!r} must be >= 0")
        object.__setattr__(self, "color", _parse_color(self.color, self.name))

    @property
    def bulk_modulus(self) -> float:
        """3D isotropic bulk modulus K = E / (3 (1 - 2 nu))."""
        return self.E / (3.0 * (1.0 - 2.0 * self.nu))

    @property
    def shear_modulus(self) -> float:
        """Shear modulus G = E / (2 (1 + nu))."""
        return self.E / (2.0 * (1.0 + self.nu))

    @property
    def hex_color(self) -> str:
        """The colour as ``"#rrggbb"``."""
        return "#" + "".join(f"{int(round(c * 255)):02x}" for c in self.color)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-safe dictionary; :meth:`from_dict` rebuilds an equal material."""
        return {
            "name": self.name,
            "E": self.E,
            "nu": self.nu,
            "density": self.density,
            "conductivity": self.conductivity,
            "expansion": self.expansion,
            "color": list(self.color),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Material":
        """Strict inverse of :meth:`to_dict`: unknown keys, missing name/E/nu or wrong types -> ModelError."""
        if not isinstance(d, Mapping):
            raise ModelError(f"material: expected a mapping, got {type(d).__name__}")
        where = d.get("name", "?")
        unknown = sorted(str(k) for k in d if k not in _FIELDS)
        if unknown:
            raise ModelError(f"material {where!r}: unknown keys {unknown} (allowed: {list(_FIELDS)})")
        for req in ("name", "E", "nu"):
            if req not in d:
                raise ModelError(f"material {where!r}: missing key {req!r}")
        if not isinstance(d["name"], str):
            raise ModelError(f"material: name must be a string, got {d['name']!r}")
        color = d.get("color", (0.5, 0.5, 0.5))
        if not isinstance(color, (str, list, tuple)):
            raise ModelError(f"material {where!r}: color {color!r} must be a list of 3 numbers or '#rrggbb'")
        kwargs = {k: d[k] for k in _FIELDS if k in d and k != "color"}
        for k, v in kwargs.items():
            if k != "name" and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise ModelError(f"material {where!r}: {k} = {v!r} is not a number")
        return cls(color=tuple(color) if not isinstance(color, str) else color, **kwargs)  # type: ignore[arg-type]


def check_compositions(c: ArrayLike, n_materials: int, where: str) -> NDArray[np.float64]:
    """Validate and normalise compositions.

    ``c`` is one composition ``(k,)`` or rows ``(n, k)``; returns ``(n, k)`` float64 (a 1D input gives
    ``n = 1``). Each entry must lie in [0, 1] within 1e-12 (then clipped), each row must sum to 1 within
    1e-9 (then renormalised). NaN, a wrong shape, a negative entry or a row not summing to one raise
    ModelError naming ``where`` and the first offending row and its values.
    """
    try:
        a = np.array(c, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{where}: composition {c!r} is not an array of numbers ({exc})") from None
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != n_materials:
        raise ModelError(
            f"{where}: compositions must have shape (n, {n_materials}) (one fraction per material), "
            f"got shape {np.shape(c)}"
        )
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise ModelError(f"{where}: composition row {i} = {a[i].tolist()} is not finite")
    bad = ((a < -1e-12) | (a > 1.0 + 1e-12)).any(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise ModelError(f"{where}: composition row {i} = {a[i].tolist()} has an entry outside [0, 1]")
    a = np.clip(a, 0.0, 1.0)
    s = a.sum(axis=1)
    bad = np.abs(s - 1.0) > 1e-9
    if bad.any():
        i = int(np.argmax(bad))
        raise ModelError(
            f"{where}: composition row {i} = {a[i].tolist()} sums to {float(s[i])!r}, not 1"
        )
    return a / s[:, None]


class MixingRule(str, Enum):
    """How moduli of a mixture follow from its composition (scalars always mix linearly)."""

    VOIGT = "voigt"
    """Arithmetic mean of E and nu (rule of mixtures, upper bound)."""
    REUSS = "reuss"
    """Harmonic mean of E, arithmetic mean of nu (lower bound)."""
    MORI_TANAKA = "mori_tanaka"
    """Mori-Tanaka estimate for two phases: matrix = material 0, inclusion = material 1."""


def mix_properties(
    compositions: ArrayLike,
    materials: Sequence[Material],
    rule: MixingRule | str = MixingRule.VOIGT,
) -> dict[str, NDArray[np.float64]]:
    """Effective properties of mixtures.

    ``compositions`` ``(n, k)`` (checked with :func:`check_compositions`), ``materials`` ``k`` base
    materials. Returns ``{"E", "nu", "density", "conductivity", "expansion"}`` each ``(n,)`` float64.
    Density, conductivity and expansion are the linear rule of mixtures under every rule.

    Mori-Tanaka needs two phases: ``k == 2``, or exactly two columns that are non-zero somewhere (the
    lower-indexed one is the matrix). With bulk and shear moduli K, G of the phases (3D isotropic) and
    inclusion fraction f:
    K* = Km + f (Ki - Km) / (1 + (1 - f)(Ki - Km)/(Km + 4/3 Gm)),
    G* = Gm + f (Gi - Gm) / (1 + (1 - f)(Gi - Gm)/(Gm + fm)), fm = Gm (9 Km + 8 Gm) / (6 (Km + 2 Gm)),
    then E = 9 K G / (3 K + G), nu = (3 K - 2 G) / (2 (3 K + G)).
    """
    try:
        rule = MixingRule(rule)
    except ValueError:
        raise ModelError(
            f"mixing rule {rule!r} is unknown (choose from {[r.value for r in MixingRule]})"
        ) from None
    mats = list(materials)
    if not mats:
        raise ModelError("mix_properties: no materials given")
    for m in mats:
        if not isinstance(m, Material):
            raise ModelError(f"mix_properties: {m!r} is not a Material")
    c = check_compositions(compositions, len(mats), "mix_properties")
    prop = {name: np.array([getattr(m, name) for m in mats], dtype=np.float64) for name in PROPERTY_NAMES}
    out: dict[str, NDArray[np.float64]] = {}
    for name in ("density", "conductivity", "expansion"):
        out[name] = c @ prop[name]
    if rule is MixingRule.VOIGT:
        out["E"] = c @ prop["E"]
        out["nu"] = c @ prop["nu"]
    elif rule is MixingRule.REUSS:
        out["E"] = 1.0 / (c @ (1.0 / prop["E"]))
        out["nu"] = c @ prop["nu"]
    else:
        if len(mats) == 2:
            cols = [0, 1]
        else:
            cols = [j for j in range(len(mats)) if (c[:, j] > 0.0).any()]
            if len(cols) != 2:
                raise ModelError(
                    f"mix_properties: Mori-Tanaka needs exactly two phases, the compositions use "
                    f"{len(cols)} materials {[mats[j].name for j in cols]}"
                )
        m, i = mats[cols[0]], mats[cols[1]]
        f = c[:, cols[1]]
        km, gm, ki, gi = m.bulk_modulus, m.shear_modulus, i.bulk_modulus, i.shear_modulus
        fm = gm * (9.0 * km + 8.0 * gm) / (6.0 * (km + 2.0 * gm))
        k = km + f * (ki - km) / (1.0 + (1.0 - f) * (ki - km) / (km + 4.0 / 3.0 * gm))
        g = gm + f * (gi - gm) / (1.0 + (1.0 - f) * (gi - gm) / (gm + fm))
        out["E"] = 9.0 * k * g / (3.0 * k + g)
        out["nu"] = (3.0 * k - 2.0 * g) / (2.0 * (3.0 * k + g))
    return {name: out[name] for name in PROPERTY_NAMES}
