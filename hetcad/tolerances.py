"""Every tolerance of hetcad, in one place, scaled by the model size.

``Tolerances(size)`` turns relative factors into lengths. The model computes ``size`` (the side of its
bounding square) and hands the object to the mesher through the protocol, so the two layers agree.
This module imports only the standard library.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Tolerances"]


@dataclass(frozen=True)
class Tolerances:
    """Lengths derived from the model size.

    Attributes are relative factors; the properties give lengths in model units.
    """

    size: float
    rel_merge: float = 1e-9
    """Points closer than ``merge`` are one point (mesh node deduplication)."""
    rel_geometry: float = 1e-7
    """Geometric confusion for OCCT (fuzzy value of Booleans, on-boundary tests)."""
    rel_distance: float = 1e-7
    """Accuracy of distances to curved material sources (deflection of their discretisation)."""
    rel_area: float = 1e-9
    """Relative area below which a cell is treated as empty."""

    def __post_init__(self) -> None:
        if not (self.size > 0.0) or self.size != self.size or self.size == float("inf"):
            raise ValueError(f"Tolerances: model size must be positive and finite, got {self.size!r}")

    @property
    def merge(self) -> float:
        return self.size * self.rel_merge

    @property
    def geometry(self) -> float:
        return self.size * self.rel_geometry

    @property
    def distance(self) -> float:
        return self.size * self.rel_distance

    @property
    def area(self) -> float:
        return self.size * self.size * self.rel_area
