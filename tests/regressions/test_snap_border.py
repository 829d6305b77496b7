"""Shrunk fuzz case (tests/test_fuzz.py): a boundary node of the mesh lies off the true curve by more
than the chord tolerance.

Model: a star hexagon with a circular hole (r = 0.2221, centred at the origin) united with a big circle
(centre (-0.875, 1), r = 1.375); resolution 3, alpha 0.05 (smoothing on or off). The finest-grid corner
(86, 26) (at (-0.06963, -0.21102)) lies 6.97e-5 outside the hole's circle (chord tolerance 2.54e-5, snap
radius 0.2 x 0.02535). It is on the border of the kept leaves (one of its four quadrants is Void) and
its snapping target is a polyline vertex 2.7e-3 away (step 1 of the snapping in meshing/triangulate.py
prefers a vertex within the snap radius to the nearest point on a chord); the sweep check refuses that
move (it would lose material), the point stays put, and the mesh boundary runs through it, 2.75x the
chord tolerance off the curve. Owner: meshing/triangulate.py (H4).

Root cause: the Void quadrant next to the corner holds a sliver of material below the area tolerance;
a border point may only move if its border sides sweep no material, and the check counted material on
both sides of the side, so even the move onto the nearest chord point (into the void, gaining the
sliver) would have been refused, and it was never tried after the vertex target was refused. Fixed:
the sweep check counts only the material the side loses (inside its own leaf), and a refused vertex
target (by the sweep check or by a shared target) falls back to the nearest chord point.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

pytest.importorskip("build123d")
sys.path.insert(0, str(Path(__file__).parent.parent))

from meshcheck import check_area, check_boundary, check_conforming  # noqa: E402
from strategies import build  # noqa: E402

SPEC = {
    "scale": 1.0, "offset": (0.0, 0.0), "op": "union", "overlap": "override",
    "shapes": [
        {"kind": "polygon", "pts": ((0.625, 0.0), (0.799352275437, 0.355894562691),
                                    (0.836413257949, 0.928931031847), (-0.052264231634, 0.497260947684),
                                    (-0.611342250459, 0.129944806761), (-0.091462405359, -0.870206658447)),
         "hole": (0.0, 0.0, 0.222144203664)},
        {"kind": "circle", "c": (-0.875, 1.0), "r": 1.375, "hole": None},
    ],
    "materials": [
        {"kind": "graded", "law": ("linear",),
         "sources": [(("point", 0.625, 0.0), (1.0, 0.0), None),
                     (("point", -0.052264231634, 0.497260947684), (0.0, 1.0), None)]},
        {"kind": "uniform", "comp": (1.0, 0.0)},
    ],
    "n_materials": 2,
}


@pytest.fixture(scope="module")
def case():
    import hetcad as hc

    model, _, _ = build(SPEC)
    # the chord tolerance of the run that found the bug (1e-3 x the finest side; the default is looser
    # now and would hide the 6.97e-5 offset)
    return model, hc.mesh(model, 3, 0.05, smooth=False, chord_tolerance=2.535e-5)


def test_mesh_is_conforming_and_tiles(case) -> None:
    model, mesh = case
    assert not check_conforming(mesh)
    assert not check_area(mesh, model, 1e-3)


def test_boundary_within_snap_radius(case) -> None:
    """What holds today: every boundary point is within the snap radius (0.2 x finest side) of a curve."""
    model, mesh = case
    assert not check_boundary(mesh, model, 0.2 * mesh.info["max_segment"])


def test_boundary_within_chord_tolerance(case) -> None:
    model, mesh = case
    tol = 1.01 * mesh.info["chord_tolerance"] + 1e-7 * model.tolerances.size
    assert not check_boundary(mesh, model, tol)
