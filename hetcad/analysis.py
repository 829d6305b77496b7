"""Analysis definitions for solver decks: the kind of analysis, loads and boundary conditions, outputs.

>>> Analysis("plane_strain", loads=[Fixed("bottom", uy=0.0), Fixed("top", uy=0.2), Fixed("left", ux=0.0)])

Loads name the mesh's edge / node sets (``mesh.node_sets`` for prescribed values, ``mesh.edge_sets`` for
distributed loads); :class:`Fixed` and :class:`Temperature` also accept a node index (int, 0-based).
Sign conventions are those of CalculiX / Abaqus: :class:`Pressure` ``p > 0`` pushes into the body
(against the outward normal); :class:`Flux` ``q > 0`` flows into the body.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence, Union

from hetcad.errors import ExportError

__all__ = ["Analysis", "Step", "Fixed", "Pressure", "Traction", "Temperature", "Flux", "Load", "KINDS"]

KINDS = ("plane_stress", "plane_strain", "axisymmetric", "heat")
MECHANICAL = ("plane_stress", "plane_strain", "axisymmetric")


def _finite(owner: str, name: str, value: float | None, allow_none: bool = False) -> float | None:
    if value is None:
        if allow_none:
            return None
        raise ExportError(f"{owner}: {name} must be a number, got None")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ExportError(f"{owner}: {name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ExportError(f"{owner}: {name} must be finite, got {value!r}")
    return v


def _target(owner: str, edge: object) -> str | int:
    if isinstance(edge, bool) or not isinstance(edge, (str, int)):
        raise ExportError(f"{owner}: edge must be a set name (str) or a node index (int), got {edge!r}")
    if isinstance(edge, int) and edge < 0:
        raise ExportError(f"{owner}: node index must be >= 0, got {edge}")
    if isinstance(edge, str) and not edge:
        raise ExportError(f"{owner}: empty edge name")
    return edge


@dataclass(frozen=True)
class Fixed:
    """Prescribed displacement on a node set (``None`` = that component is free)."""

    edge: str | int
    ux: float | None = None
    uy: float | None = None

    def __post_init__(self) -> None:
        o = f"Fixed({self.edge!r})"
        object.__setattr__(self, "edge", _target(o, self.edge))
        object.__setattr__(self, "ux", _finite(o, "ux", self.ux, True))
        object.__setattr__(self, "uy", _finite(o, "uy", self.uy, True))
        if self.ux is None and self.uy is None:
            raise ExportError(f"{o}: neither ux nor uy is prescribed")


@dataclass(frozen=True)
class Pressure:
    """Pressure ``p`` (force per area, > 0 into the element) on an edge set.

    Applied to every element face of the set: on an interface edge listed from both sides the two
    pressures cancel (name an outer edge).
    """

    edge: str
    p: float

    def __post_init__(self) -> None:
        o = f"Pressure({self.edge!r})"
        if not isinstance(self.edge, str) or not self.edge:
            raise ExportError(f"{o}: edge must be an edge-set name")
        object.__setattr__(self, "p", _finite(o, "p", self.p))


@dataclass(frozen=True)
class Traction:
    """Distributed traction ``(tx, ty)`` (force per area) on an edge set.

    Written as consistent equivalent nodal forces (*CLOAD), exact for straight element edges: ccx 2.20
    has no 2D traction load. The forces include the thickness (plane stress / strain). Not available for
    axisymmetric analyses (the circumferential weighting of ccx concentrated loads is not verified
    here): use :class:`Pressure` there.
    """

    edge: str
    tx: float = 0.0
    ty: float = 0.0

    def __post_init__(self) -> None:
        o = f"Traction({self.edge!r})"
        if not isinstance(self.edge, str) or not self.edge:
            raise ExportError(f"{o}: edge must be an edge-set name")
        object.__setattr__(self, "tx", _finite(o, "tx", self.tx))
        object.__setattr__(self, "ty", _finite(o, "ty", self.ty))


@dataclass(frozen=True)
class Temperature:
    """Prescribed temperature on a node set (heat analysis)."""

    edge: str | int
    T: float

    def __post_init__(self) -> None:
        o = f"Temperature({self.edge!r})"
        object.__setattr__(self, "edge", _target(o, self.edge))
        object.__setattr__(self, "T", _finite(o, "T", self.T))


@dataclass(frozen=True)
class Flux:
    """Heat flux ``q`` (power per area, > 0 into the body) on an edge set (heat analysis)."""

    edge: str
    q: float

    def __post_init__(self) -> None:
        o = f"Flux({self.edge!r})"
        if not isinstance(self.edge, str) or not self.edge:
            raise ExportError(f"{o}: edge must be an edge-set name")
        object.__setattr__(self, "q", _finite(o, "q", self.q))


Load = Union[Fixed, Pressure, Traction, Temperature, Flux]
_MECH_LOADS = (Fixed, Pressure, Traction)
_HEAT_LOADS = (Temperature, Flux)


@dataclass(frozen=True)
class Step:
    """One analysis step: its loads and the requested outputs (``None`` = the defaults of the kind:
    U and S for mechanical steps, NT and HFL for heat)."""

    loads: tuple[Load, ...] = ()
    node_outputs: tuple[str, ...] | None = None
    element_outputs: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "loads", tuple(self.loads))
        for ld in self.loads:
            if not isinstance(ld, _MECH_LOADS + _HEAT_LOADS):
                raise ExportError(f"Step: unknown load {ld!r}")
        for nm in ("node_outputs", "element_outputs"):
            v = getattr(self, nm)
            if v is not None:
                object.__setattr__(self, nm, tuple(str(x).upper() for x in v))


@dataclass(frozen=True)
class Analysis:
    """What the deck asks the solver to do.

    ``kind``: ``"plane_stress"``, ``"plane_strain"``, ``"axisymmetric"`` (x = radius, y = axis) or
    ``"heat"`` (steady-state conduction). ``thickness`` applies to plane stress / strain (and heat).
    ``loads`` is a shorthand for one step; ``steps`` gives several (ccx keeps boundary conditions from
    one step to the next). Give one or the other.
    """

    kind: str = "plane_stress"
    thickness: float = 1.0
    loads: Sequence[Load] = ()
    steps: Sequence[Step] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ExportError(f"Analysis: kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        t = _finite("Analysis", "thickness", self.thickness)
        if not t > 0:
            raise ExportError(f"Analysis: thickness must be > 0, got {self.thickness!r}")
        object.__setattr__(self, "thickness", t)
        loads = tuple(self.loads)
        steps = tuple(self.steps)
        if loads and steps:
            raise ExportError("Analysis: give either loads (one step) or steps, not both")
        if not steps:
            steps = (Step(loads),)
        object.__setattr__(self, "loads", loads)
        object.__setattr__(self, "steps", steps)
        allowed = _HEAT_LOADS if self.kind == "heat" else _MECH_LOADS
        for i, st in enumerate(steps):
            if not isinstance(st, Step):
                raise ExportError(f"Analysis: steps[{i}] must be a Step, got {st!r}")
            for ld in st.loads:
                if not isinstance(ld, allowed):
                    raise ExportError(
                        f"Analysis({self.kind}): step {i + 1}: {type(ld).__name__} is not a load of a "
                        f"{'heat' if self.kind == 'heat' else 'mechanical'} analysis "
                        f"(allowed: {', '.join(c.__name__ for c in allowed)})"
                    )
                if isinstance(ld, Traction) and self.kind == "axisymmetric":
                    raise ExportError(
                        f"Analysis(axisymmetric): step {i + 1}: Traction({ld.edge!r}) is not supported "
                        "for axisymmetric analyses; use Pressure"
                    )

    @property
    def is_heat(self) -> bool:
        return self.kind == "heat"
