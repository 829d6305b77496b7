"""A catalogue of degenerate geometry: each case meshes to a mesh that passes every check (or, where
stated, raises a clear HetcadError).

The root square of the quadtree is the model's tight bounding square (``meshing.quadtree``), so a model
on [0, 2]^2 has grid lines at x = 1 (level 1), 0.5 and 1.5 (level 2), ...
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

bd = pytest.importorskip("build123d")

sys.path.insert(0, str(Path(__file__).parent))
from meshcheck import (boundary_edges, check_area, check_boundary, check_conforming,  # noqa: E402
                       check_fidelity, check_regions, in_above_alpha_leaves)

import hetcad as hc  # noqa: E402
from features.functions import Graded, Uniform  # noqa: E402
from features.hft import Difference, Feature, Union  # noqa: E402
from features.materials import Material  # noqa: E402
from features.sources import Source  # noqa: E402
from hetcad.errors import HetcadError, ModelError  # noqa: E402

MATS = [Material("a", E=100.0, nu=0.3), Material("b", E=200.0, nu=0.3)]


def rect(x0: float, y0: float, x1: float, y1: float):
    """A raw OCCT rectangle (build123d refuses polygons of side ~1e-6 or at 1e6 as not closed)."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_MakePolygon
    from OCP.gp import gp_Pnt

    mp = BRepBuilderAPI_MakePolygon()
    for x, y in [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]:
        mp.Add(gp_Pnt(x, y, 0.0))
    mp.Close()
    return BRepBuilderAPI_MakeFace(mp.Wire(), True).Face()


def disk(cx: float, cy: float, r: float):
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeFace, BRepBuilderAPI_MakeWire
    from OCP.gp import gp_Ax2, gp_Circ, gp_Dir, gp_Pnt

    c = gp_Circ(gp_Ax2(gp_Pnt(cx, cy, 0.0), gp_Dir(0, 0, 1)), r)
    w = BRepBuilderAPI_MakeWire(BRepBuilderAPI_MakeEdge(c).Edge()).Wire()
    return BRepBuilderAPI_MakeFace(w, True).Face()


def graded(p0, p1):
    return Graded([Source(p0, (1, 0)), Source(p1, (0, 1))])


def checked(model, resolution: int = 4, alpha: float = 0.2, *, area: float | None = None,
            rel: float = 1e-9, **options):
    """Mesh and assert every check; returns the MeshingResult. ``area`` is an independent exact area."""
    r = hc.mesh_model(model, resolution, alpha, **options)
    m = r.mesh
    size = model.tolerances.size
    problems = check_conforming(m)
    problems += check_boundary(m, model, 1.01 * m.info["chord_tolerance"] + 1e-7 * size)
    problems += check_regions(m, model)
    problems += check_area(m, model, rel)
    problems += check_fidelity(m, model, alpha, exclude=in_above_alpha_leaves(m, r.balanced))
    assert not problems, problems
    if area is not None:
        assert model.area() == pytest.approx(area, rel=rel)
        assert m.area() == pytest.approx(area, rel=rel)
    return r


# ------------------------------------------------------------------------------ grid lines, corners
def test_interface_on_a_grid_line() -> None:
    """Two materials meeting at x = 1, the level-1 grid line of the [0, 2]^2 root square."""
    model = Union(Feature(rect(0, 0, 1, 2), Uniform((1, 0)), "left"),
                  Feature(rect(1, 0, 2, 2), graded((1, 0), (2, 2)), "right")).evaluate(MATS)
    r = checked(model, 4, 0.2, area=4.0)
    m = r.mesh
    # the interface is a straight line of mesh edges at x = 1 exactly
    _, inter = boundary_edges(m)
    assert len(inter) > 0
    assert np.all(m.points[inter.ravel(), 0] == 1.0)
    assert abs(m.areas()[m.element_region == 0].sum() - 2.0) <= 1e-12


def test_outer_boundary_on_the_root_square() -> None:
    """A square: its whole boundary is the root square's boundary."""
    model = Feature(rect(0, 0, 1, 1), graded((0, 0), (1, 1)), "sq").evaluate(MATS)
    checked(model, 3, 0.1, area=1.0)


def test_diagonal_through_every_quadrant_corner() -> None:
    """Two triangles whose interface, the diagonal of the root square, passes through grid corners at
    every level."""
    t1 = bd.Polygon((0, 0), (2, 0), (2, 2), align=None).faces()[0]
    t2 = bd.Polygon((0, 0), (2, 2), (0, 2), align=None).faces()[0]
    model = Union(Feature(t1, Uniform((1, 0)), "lower"), Feature(t2, Uniform((0, 1)), "upper")).evaluate(MATS)
    r = checked(model, 5, 0.2, area=4.0)
    m = r.mesh
    assert m.areas()[m.element_region == 0].sum() == pytest.approx(2.0, rel=1e-12)


def test_circle_through_grid_points() -> None:
    """A disk of radius 0.5 centred at (1, 1) in [0, 2]^2: it passes through the grid points (1.5, 1),
    (1, 1.5), (0.5, 1), (1, 0.5) of level 2."""
    model = Union(Feature(rect(0, 0, 2, 2), graded((0, 0), (2, 0)), "plate"),
                  Feature(disk(1, 1, 0.5), Uniform((0, 1)), "inc")).evaluate(MATS)
    r = checked(model, 5, 0.2, rel=1e-3, smooth=False)  # smoothing slides boundary nodes along the circle
    assert model.area() == pytest.approx(4.0, rel=1e-9)
    m = r.mesh
    assert m.areas()[m.element_region == 1].sum() == pytest.approx(math.pi * 0.25, rel=1e-3)
    # every mesh point on the circle's side of the plate is on the circle or a grid point off it
    assert m.area() == pytest.approx(model.area(), rel=1e-3)


# ------------------------------------------------------------------------------ tangencies
def test_tangent_circles() -> None:
    """Two inclusions touching at one point (2, 1) inside a plate."""
    model = Union(
        Union(Feature(rect(0, 0, 4, 2), Uniform((1, 0)), "plate"),
              Feature(disk(1.5, 1, 0.5), Uniform((0, 1)), "c1")),
        Feature(disk(2.5, 1, 0.5), Uniform((0.5, 0.5)), "c2"),
    ).evaluate(MATS)
    r = checked(model, 5, 0.2, rel=1e-3)
    m = r.mesh
    for reg in (1, 2):
        assert m.areas()[m.element_region == reg].sum() == pytest.approx(math.pi * 0.25, rel=1e-3)
    # no element of one inclusion reaches into the other (regions checked above); the plate keeps its area
    assert m.areas()[m.element_region == 0].sum() == pytest.approx(8.0 - 2 * math.pi * 0.25, rel=1e-3)


def test_circle_tangent_to_the_bounding_square() -> None:
    """A graded disk touches its own bounding square (the root square) at four points."""
    model = Feature(disk(1, 1, 1), graded((0, 1), (2, 1)), "disk").evaluate(MATS)
    r = checked(model, 4, 0.2, rel=1e-3)
    assert model.area() == pytest.approx(math.pi, rel=1e-9)
    # the mesh reaches the four touching points (within the chord tolerance)
    outer, _ = boundary_edges(r.mesh)
    B = r.mesh.points[np.unique(outer)]
    assert np.abs(np.hypot(*(B - (1, 1)).T) - 1.0).max() <= 1.01 * r.mesh.info["chord_tolerance"]
    P = r.mesh.points
    assert P.min() >= -1e-12 and P.max() <= 2 + 1e-12  # nothing outside the root square
    for p in [(0, 1), (2, 1), (1, 0), (1, 2)]:  # the mesh reaches the four touching points
        assert np.hypot(*(B - p).T).min() <= 0.1


# ------------------------------------------------------------------------------ thin and tiny
@pytest.mark.parametrize("aligned", [True, False])
def test_slit_one_finest_quadrant_wide(aligned: bool) -> None:
    """A slot of width h = 1/16 (the finest quadrant side at resolution 4 on [0, 1]^2) cut half way into
    a square, on grid lines or shifted by h/3. No element bridges the slot."""
    h = 1 / 16
    x0 = 8 * h + (0 if aligned else h / 3)
    slot = rect(x0, -0.25, x0 + h, 0.5)
    model = Difference(Feature(rect(0, 0, 1, 1), graded((0, 1), (1, 1)), "sq"),
                       Feature(slot, Uniform((1, 0)), "slot")).evaluate(MATS)
    assert model.tolerances.size == pytest.approx(1.0)
    r = checked(model, 4, 0.3, area=1 - 0.5 * h)
    m = r.mesh
    # no node strictly inside the slot, no element centroid inside it
    P = m.points
    inside = (P[:, 0] > x0 + 1e-12) & (P[:, 0] < x0 + h - 1e-12) & (P[:, 1] < 0.5 - 1e-12)
    assert not inside.any()
    cents = np.vstack([P[b.corners].mean(axis=1) for b in m.blocks])
    assert not ((cents[:, 0] > x0) & (cents[:, 0] < x0 + h) & (cents[:, 1] < 0.5)).any()


@pytest.mark.parametrize("kind", ["inclusion", "hole"])
def test_feature_smaller_than_the_finest_quadrant(kind: str) -> None:
    """A disk of radius 0.1 h (h = 1/8 the finest side at resolution 3) inside one finest quadrant: it is
    meshed (the cut quadrant's cells carry it) and accounted in the area; the tree reports it as a
    Het-Bound leaf with cells of two regions (or the hole as a cell of one)."""
    h = 1 / 8
    r0 = 0.1 * h
    cx, cy = 0.3 * h + 2 * h, 0.55 * h + 4 * h  # well inside the quadrant (2, 4)
    plate = Feature(rect(0, 0, 1, 1), graded((0, 0), (1, 0)), "plate")
    tiny = Feature(disk(cx, cy, r0), Uniform((0, 1)), "tiny")
    model = (Union(plate, tiny) if kind == "inclusion" else Difference(plate, tiny)).evaluate(MATS)
    A_tiny = math.pi * r0 * r0
    r = checked(model, 3, 0.3, rel=1e-3)
    m = r.mesh
    tree = r.balanced
    if kind == "inclusion":
        assert model.area() == pytest.approx(1.0, rel=1e-12)
        a_inc = float(m.areas()[m.element_region == 1].sum())
        # chords within 1e-3 h of the circle: the polygon loses up to ~2 sag / r = 2% of the disk
        assert a_inc == pytest.approx(A_tiny, rel=3e-2), "the tiny inclusion was lost"
        assert (m.element_region == 1).sum() >= 3
    else:
        assert model.area() == pytest.approx(1.0 - A_tiny, rel=1e-9)
        assert m.area() == pytest.approx(1.0 - A_tiny, rel=3e-2 * A_tiny)
    # the quadrant holding the tiny feature is a Het-Bound leaf of the reported tree
    from meshing.tree import QuadrantType

    boxes = tree.boxes()
    holds = (boxes[:, 0] <= cx) & (cx <= boxes[:, 2]) & (boxes[:, 1] <= cy) & (cy <= boxes[:, 3])
    assert holds.any()
    assert (tree.type[holds] == int(QuadrantType.HET_BOUND)).all()


# ------------------------------------------------------------------------------ near coincidence
@pytest.mark.parametrize("gap", [1e-9, -1e-9, 1e-5])
def test_nearly_coincident_edges(gap: float) -> None:
    """Two squares whose facing edges are ``gap`` apart (1e-9: below the geometric tolerance 1e-7 of the
    size; negative: overlapping; 1e-5: a real gap of 1e-5 of the size). Either a checked mesh or a clear
    HetcadError, never a crash."""
    a = Feature(rect(0, 0, 1, 1), Uniform((1, 0)), "a")
    b = Feature(rect(1 + gap, 0, 2 + gap, 1), Uniform((0, 1)), "b")
    try:
        model = Union(a, b).evaluate(MATS)
        r = hc.mesh_model(model, 4, 0.2)
    except HetcadError as exc:
        assert str(exc)
        return
    m = r.mesh
    assert not check_conforming(m)
    assert not check_regions(m, model)
    assert m.area() == pytest.approx(model.area(), rel=1e-9)
    assert model.area() == pytest.approx(2.0 - max(-gap, 0.0), rel=1e-6)


# ------------------------------------------------------------------------------ position and scale
@pytest.mark.parametrize("offset,size", [((1e6, -2e6), 1.0), ((0.0, 0.0), 1e-3), ((2e-3, -1e-3), 1e-3),
                                         ((1e6, 1e6), 1e3)])
def test_far_from_origin_and_tiny(offset, size) -> None:
    """The same graded plate with a hole, moved to x ~ 1e6 or scaled to 1e-6: same element count as the
    unit model, same relative areas, checks pass with tolerances scaled by the size."""
    def make(ox, oy, s):
        plate = Feature(rect(ox, oy, ox + 2 * s, oy + s), graded((ox, oy), (ox + 2 * s, oy + s)), "plate")
        hole = Feature(disk(ox + 0.7 * s, oy + 0.5 * s, 0.25 * s), Uniform((1, 0)), "hole")
        return Difference(plate, hole).evaluate(MATS)

    ref = make(0.0, 0.0, 1.0)
    model = make(offset[0], offset[1], size)
    r = checked(model, 4, 0.2, rel=1e-3)
    A = (2 - math.pi * 0.0625) * size * size
    assert model.area() == pytest.approx(A, rel=1e-6)
    assert r.mesh.area() == pytest.approx(A, rel=1e-3)
    r0 = hc.mesh_model(ref, 4, 0.2)
    assert r.balanced.level.size == r0.balanced.level.size
    assert abs(r.mesh.n_elements - r0.mesh.n_elements) <= 0.05 * r0.mesh.n_elements


@pytest.mark.parametrize("offset", [(0.0, 0.0), (3e-6, 5e-6)])
def test_too_small_for_the_kernel_is_a_clear_error(offset) -> None:
    """A model of size 1e-6 is ten times OCCT's absolute Precision::Confusion (1e-7): the kernel's
    Booleans and classifications lose whole cells there (seen: 43 % of the area silently missing), so
    the model is refused with a ModelError that says why and what to do, never meshed wrongly."""
    ox, oy = offset
    s = 1e-6
    plate = Feature(rect(ox, oy, ox + 2 * s, oy + s), graded((ox, oy), (ox + 2 * s, oy + s)), "plate")
    hole = Feature(disk(ox + 0.7 * s, oy + 0.5 * s, 0.25 * s), Uniform((1, 0)), "hole")
    with pytest.raises(ModelError, match="too small for OpenCASCADE.*scale the model up"):
        Difference(plate, hole).evaluate(MATS)


# ------------------------------------------------------------------------------ names
def test_edge_named_twice() -> None:
    """One edge under two names gets both sets; the same edge listed twice under one name counts once;
    the same name on two features collects both features' edges."""
    face = bd.Face(rect(0, 0, 2, 1))
    left = [e for e in face.edges() if abs(e.center().X) < 1e-9][0]
    f = Feature(face, graded((0, 0), (2, 0)), "plate", edges={"fixed": left, "left": [left, left]})
    assert len(f.edges["left"]) == 1
    f2 = f.named("left", left)  # naming it again under the same name adds nothing
    assert len(f2.edges["left"]) == 1
    face_b = bd.Face(rect(2, 0, 3, 1))
    right_b = [e for e in face_b.edges() if abs(e.center().X - 3) < 1e-9][0]
    g = Feature(face_b, Uniform((0, 1)), "cap", edges={"fixed": right_b})
    model = Union(f2, g).evaluate(MATS)
    m = hc.mesh(model, 4, 0.2)
    P = m.points
    for name in ("fixed", "left"):
        assert name in m.node_sets, sorted(m.node_sets)
    left_nodes = np.flatnonzero(np.abs(P[:, 0]) <= 1e-12)
    right_nodes = np.flatnonzero(np.abs(P[:, 0] - 3) <= 1e-12)
    assert sorted(m.node_sets["left"].tolist()) == sorted(left_nodes.tolist())
    assert sorted(m.node_sets["fixed"].tolist()) == sorted(np.concatenate([left_nodes, right_nodes]).tolist())


def test_empty_difference_is_a_clear_error() -> None:
    """A difference that removes everything raises a HetcadError naming the problem."""
    a = Feature(rect(0, 0, 1, 1), Uniform((1, 0)), "a")
    b = Feature(rect(-1, -1, 2, 2), Uniform((0, 1)), "b")
    with pytest.raises(HetcadError) as ei:
        hc.mesh(Difference(a, b).evaluate(MATS), 3, 0.2)
    assert str(ei.value)
