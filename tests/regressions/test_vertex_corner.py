"""Shrunk fuzz case (tests/test_fuzz.py::test_fuzz_differences): a boundary node 3.7e-5 off a straight
boundary near a polygon vertex, and the straight model's mesh area off by 1.5e-9 (unsmoothed) / 7.9e-8
(smoothed) relative.

Model: a star heptagon minus a star hexagon (offset (0, 17), scale 1, three materials); resolution 3,
alpha 0.2. Two boundary edge points near the heptagon's vertex (-0.25106, 17.57236) are 3.7e-5 from the
boundary (chord tolerance 1.9e-5), with or without smoothing; the same class as test_snap_border.py
(a grid point within the snap radius of the boundary that is neither snapped nor off the boundary).
Owner: meshing/triangulate.py (H4).

Root cause: the grid corner (-0.24927, 17.57268) is 3.7e-5 inside the heptagon, below its edge from the
vertex (-0.25106, 17.57236); the quadrant above-left of it is Void although it holds a 3.2e-9 sliver of
material (below the area tolerance, 5.8e-9), so the corner is on the border of the kept leaves. Its
snap target, the heptagon vertex 1.8e-3 away, was refused by the sweep check (and the chord target never
tried), so the mesh boundary ran along the two leaf sides through the corner and the sliver was lost
(1.5e-9 of the area). Fixed with the snapping of test_snap_border.py: the corner moves onto the chord.
The chord tolerance is pinned to the run that found the bug (1e-3 x the finest side).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

pytest.importorskip("build123d")
sys.path.insert(0, str(Path(__file__).parent.parent))

from meshcheck import check_area, check_boundary, check_conforming, check_regions  # noqa: E402
from strategies import build  # noqa: E402

SPEC = {'scale': 1.0, 'offset': (0.0, 17.0), 'op': 'difference', 'overlap': 'override', 'shapes': [{'kind': 'polygon', 'pts': ((0.875, 0.0), (1.08506820042, 0.844542479948), (-0.251059640408, 0.572358329159), (-0.338640785813, 0.367861955337), (-1.356246792179, -0.226317561636), (-0.072256927288, -0.872011431381), (0.945817241701, -0.324699469205)), 'hole': None}, {'kind': 'polygon', 'pts': ((1.537012574274, 1.817909649383), (0.429442050984, 2.067965880775), (0.475949753798, 1.533008843475), (0.52408244451, 0.936469624117), (1.146797449455, 0.63576668801), (2.444059997249, 0.755242345623)), 'hole': None}], 'materials': [{'kind': 'graded', 'law': ('exponential', 0.5), 'sources': [(('point', 1.08506820042, 0.844542479948), (0.8, 0.2, 0.0), None), (('point', -0.251059640408, 0.572358329159), (0.75, 0.25, 0.0), ('exponential', 3.0)), (('point', -0.338640785813, 0.367861955337), (0.42857142857142855, 0.0, 0.5714285714285714), None)]}, {'kind': 'graded', 'law': ('exponential', 0.5), 'sources': [(('point', 0.429442050984, 2.067965880775), (0.8, 0.2, 0.0), None), (('point', 0.475949753798, 1.533008843475), (0.75, 0.25, 0.0), ('exponential', 3.0)), (('point', 0.52408244451, 0.936469624117), (0.42857142857142855, 0.0, 0.5714285714285714), None)]}], 'n_materials': 3}

CHORD = 1.8762288029437243e-05  # 1e-3 x the finest side (the default is looser now: 1.2e-4)


@pytest.fixture(scope="module")
def model():
    return build(SPEC)[0]


@pytest.mark.parametrize("smooth", [False, True])
def test_conforming_and_within_snap_radius(model, smooth: bool) -> None:
    import hetcad as hc

    mesh = hc.mesh(model, 3, 0.2, smooth=smooth)
    assert not check_conforming(mesh)
    assert not check_regions(mesh, model)
    assert not check_boundary(mesh, model, 0.2 * mesh.info["max_segment"])
    assert not check_area(mesh, model, 1e-6)


@pytest.mark.parametrize("smooth", [False, True])
def test_boundary_and_area_exact(model, smooth: bool) -> None:
    import hetcad as hc

    mesh = hc.mesh(model, 3, 0.2, smooth=smooth, chord_tolerance=CHORD)
    tol = 1.01 * mesh.info["chord_tolerance"] + 1e-7 * model.tolerances.size
    assert not check_boundary(mesh, model, tol) + check_area(mesh, model, 1e-9)
