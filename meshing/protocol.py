"""The small protocol through which the mesher sees a model (DESIGN.md, "The protocol").

``features.HetObject`` implements it on OCCT faces; ``tests/synthetic.py`` implements it on analytic
shapes without any OCCT, which is how the quadtree is tested in isolation.

Conventions: points are rows, ``(n, 2)`` float64; compositions are ``(n, k)`` float64 with ``k`` the number
of materials; regions are indexed ``0 .. n_regions - 1`` and ``-1`` means "outside every region".
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Protocol, Sequence, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from hetcad.tolerances import Tolerances

__all__ = ["BoxState", "Cell", "Curve", "Discretisation", "MeshableModel"]


class BoxState(IntEnum):
    """Where an axis-aligned box lies relative to the object."""

    OUTSIDE = 0
    """The open box meets no region."""
    INSIDE = 1
    """The open box lies in exactly one region and no material boundary passes through it."""
    CUT = 2
    """A material boundary passes through the open box."""


@dataclass(frozen=True)
class Cell:
    """One piece of a cut box: the intersection of the box with one region (an OCCT Boolean result).

    ``rings[0]`` is the exterior ring, counter-clockwise, ``(p, 2)`` without the closing point; further
    rings are holes, clockwise. The rings are a discretisation fine enough to sample the cell; ``area`` is
    OCCT's exact area of the cell face.
    """

    region: int
    area: float
    rings: tuple[NDArray[np.float64], ...]


@dataclass(frozen=True)
class Curve:
    """One material-boundary edge of the evaluated object, discretised once for the whole mesh.

    ``points`` is ``(p, 2)``, from the edge's first vertex to its last; consecutive points are joined by
    straight chords. ``regions`` is ``(left, right)`` with ``-1`` for outside (left with respect to the
    direction of ``points``). ``names`` are the user's names for this edge (possibly empty).
    ``straight`` tells that the true edge is a line segment (chords are exact).
    """

    points: NDArray[np.float64]
    regions: tuple[int, int]
    names: tuple[str, ...] = ()
    straight: bool = False


@dataclass(frozen=True)
class Discretisation:
    """A consistent polygonal image of the object: every boundary edge discretised once.

    ``region_rings[r]`` lists the rings of region ``r`` (exterior first, counter-clockwise; holes
    clockwise), each ``(p, 2)`` without the closing point, assembled from the points of ``curves`` so that
    two regions sharing an edge share exactly the same coordinates along it. ``chord_tolerance`` is the
    largest distance between a chord and its true edge; ``max_segment`` the largest chord length.
    """

    curves: tuple[Curve, ...]
    region_rings: tuple[tuple[NDArray[np.float64], ...], ...]
    chord_tolerance: float
    max_segment: float
    vertices: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    """``(v, 2)`` the model's vertices (corners that smoothing must keep fixed)."""


@runtime_checkable
class MeshableModel(Protocol):
    """What the mesher needs from a heterogeneous object."""

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the object."""

    @property
    def tolerances(self) -> Tolerances:
        """The model's tolerances (scaled by its size)."""

    @property
    def n_materials(self) -> int:
        """Number of base materials (composition axes)."""

    @property
    def n_regions(self) -> int:
        """Number of regions."""

    @property
    def region_names(self) -> Sequence[str]:
        """One name per region."""

    @property
    def material_names(self) -> Sequence[str]:
        """One name per base material."""

    def area(self) -> float:
        """Exact (OCCT) area of the whole object."""

    def compositions(
        self, points: NDArray[np.float64], regions: NDArray[np.int64] | None = None
    ) -> NDArray[np.float64]:
        """Compositions ``(n, k)`` at ``points`` ``(n, 2)``.

        With ``regions`` ``(n,)`` each point is evaluated with that region's material function (needed
        on interfaces, where the composition may jump). Without it the region is found with
        :meth:`regions_of`; rows of points outside every region are NaN.
        """

    def regions_of(self, points: NDArray[np.float64]) -> NDArray[np.int64]:
        """Region index ``(n,)`` of each point, ``-1`` outside. On an interface: the lowest index."""

    def classify_boxes(
        self, boxes: NDArray[np.float64]
    ) -> tuple[NDArray[np.int8], NDArray[np.int64]]:
        """Classify boxes ``(m, 4)`` as ``[x0, y0, x1, y1]``.

        Returns ``state`` ``(m,)`` (:class:`BoxState` values) and ``region`` ``(m,)`` (the region of
        INSIDE boxes, ``-1`` otherwise). Exact: a conservative vectorised test settles boxes far from
        every boundary; only the doubtful ones pay for an exact OCCT test.

        Optional companion: ``inside_boxes(boxes (m, 4)) -> (m,) bool``, the same answers as
        ``classify_boxes(boxes)[0] == INSIDE`` (the quadtree's contact test asks only this, of grown
        boxes, and uses it when the model has it).
        """

    def box_cells(self, box: NDArray[np.float64]) -> list[Cell]:
        """The cells of a cut box ``[x0, y0, x1, y1]``: OCCT Common of the box with each region.

        Optional companion: ``box_cells_many(boxes (m, 4)) -> list of m cell lists`` (the same cells for
        many boxes with disjoint interiors at once, of one level or of several: the balancing asks for
        the children of every level of a round in one call); the quadtree uses it when the model has it.

        Optional certificates that let the quadtree split a cut box without its cells (the tree stays the
        same; see :func:`meshing.quadtree._sure_by_arcs` and :func:`meshing.quadtree._sure_split`):
        ``cell_vertex_arcs(boxes (m, 4))``, groups of points that are (within a ``delta``) ring vertices
        of one cell; ``cell_clearance(boxes (m, 4), points (m, p, 2)) -> (m, p)``, radii of discs about
        the points that meet no boundary (overlapping discs: one cell), with ``clear_regions(points)``
        their regions. ``features.HetObject`` documents what each returns exactly."""

    def lipschitz(self, region: int) -> float | None:
        """An upper bound of |M(p) - M(q)| / |p - q| (Euclidean norm of eq. 2) inside ``region``.

        ``None`` when no bound is known (e.g. a user's callable law without a stated constant).
        """

    def discretise(self, chord_tolerance: float, max_segment: float) -> Discretisation:
        """Discretise every boundary edge once (see :class:`Discretisation`)."""

    def project(
        self, points: NDArray[np.float64], curve_ids: NDArray[np.int64]
    ) -> NDArray[np.float64]:
        """Project ``points`` ``(n, 2)`` onto the true curves ``curve_ids`` ``(n,)`` (indices into
        ``discretise(...).curves``, stable for a given model). Returns ``(n, 2)``."""
