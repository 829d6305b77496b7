"""Shrunk fuzz case (tests/test_fuzz.py::test_fuzz_fine_resolutions): smoothing moves a boundary node
off a concave corner of a union.

Model: two star polygons (scale 250, offset (3, 17)) united; the first polygon's edge
(285.4, -179.0)-(72.9, 156.7) and the second's (-28.8, -35.0)-(132.9, 229.1) cross near (81, 143.5), a
concave corner of the union. Resolution 8, alpha 0.5: without smoothing every boundary edge is on the
model boundary; with smoothing the outer boundary edge (80.600, 143.693)-(81.697, 142.882) cuts the
corner (its midpoint is 0.246 from the boundary, chord tolerance 1.5e-4). Without smoothing an interface
edge near the corner, (80.887, 144.152), is already 5.5e-3 off. Owners: meshing/triangulate.py and
meshing/smooth.py (H4): the crossing of the two curves should be a fixed mesh node.

Root cause: the crossing (80.8865, 144.1621) lies 0.0104 above the leaf side y = 144.1517; the tip of the
wedge between the two curves above that side is a piece of area 6.8e-5, below the area tolerance
(1e-9 x size^2 = 2.5e-4), and the clip step dropped every piece that small. The mesh got a hole there
whose bottom edge (a leaf side between the two crossing nodes) is 5.5e-3 off the boundary, and the
smoothing then slid its two end nodes along their curves, widening the hole (0.246). Fixed: only thin
pieces (mean width below the geometric tolerance) are dropped, so the crossing is a mesh node (a model
vertex, fixed); and smoothing fixes the nodes of any outer or interface edge that is not a curve chord.
The chord tolerance is pinned to the run that found the bug (1e-3 x the finest side).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

pytest.importorskip("build123d")
sys.path.insert(0, str(Path(__file__).parent.parent))

from meshcheck import check_boundary, check_conforming  # noqa: E402
from strategies import build  # noqa: E402

SPEC = {'scale': 250.0, 'offset': (3.0, 17.0), 'op': 'union', 'overlap': 'override', 'shapes': [{'kind': 'polygon', 'pts': ((0.287012574274, -0.692909649383), (1.129453565791, -0.784193625786), (0.279760756289, 0.558890793662), (-1.186032396047, 0.394749484519), (-0.936949666942, -1.006354968)), 'hole': (0.0, 0.0, 0.104857172978)}, {'kind': 'polygon', 'pts': ((-0.691341716183, 0.586939766256), (-1.245642164883, 0.791346577952), (-1.340802656702, 0.367231072497), (-0.983718887105, -0.750223421909), (-0.308658283817, -0.336939766256), (-0.127178917558, -0.208173288976), (0.519451086199, 0.848339120225)), 'hole': None}], 'materials': [{'kind': 'graded', 'law': ('exponential', 0.5), 'sources': [(('segment', -1.186032396047, 0.394749484519, -0.936949666942, -1.006354968), (0.5, 0.5), ('linear',))]}, {'kind': 'graded', 'law': ('linear',), 'sources': [(('point', -0.691341716183, 0.586939766256), (0.6666666666666666, 0.33333333333333337), ('callable',)), (('segment', -1.340802656702, 0.367231072497, -0.983718887105, -0.750223421909), (1.0, 0.0), ('linear',)), (('segment', -0.983718887105, -0.750223421909, -0.308658283817, -0.336939766256), (0.25, 0.75), None)]}], 'n_materials': 2}
OPTS = {"resolution": 8, "alpha": 0.5, "element": "triangle"}
CHORD = 1.50772474517395e-4  # 1e-3 x the finest side (the default is 10x looser now)


def _tol(mesh, model) -> float:
    return 1.01 * mesh.info["chord_tolerance"] + 1e-7 * model.tolerances.size


@pytest.fixture(scope="module")
def model():
    return build(SPEC)[0]


def test_unsmoothed_mesh_is_conforming_and_near_the_boundary(model) -> None:
    """What holds today without smoothing: conforming, boundary within 0.05 of the finest side."""
    import hetcad as hc

    mesh = hc.mesh(model, OPTS["resolution"], OPTS["alpha"], smooth=False)
    assert not check_conforming(mesh)
    assert not check_boundary(mesh, model, 0.05 * mesh.info["max_segment"])


def test_unsmoothed_mesh_is_on_the_boundary(model) -> None:
    import hetcad as hc

    mesh = hc.mesh(model, OPTS["resolution"], OPTS["alpha"], smooth=False, chord_tolerance=CHORD)
    assert not check_boundary(mesh, model, _tol(mesh, model))


def test_smoothed_mesh_is_on_the_boundary(model) -> None:
    import hetcad as hc

    mesh = hc.mesh(model, OPTS["resolution"], OPTS["alpha"], smooth=True, chord_tolerance=CHORD)
    assert not check_boundary(mesh, model, _tol(mesh, model))
