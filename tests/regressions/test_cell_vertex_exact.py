"""Fuzz cases (tests/test_fuzz.py at ``HETCAD_FUZZ_SCALE=4``) that the assembled cells (features/cells.py,
``cells="assembled"``) failed and the Splitter's passed: an element varying more than alpha next to a model
vertex that carries material sources.

Each model has sources at a polygon vertex: two point sources with different compositions there, or a
point source and a segment source ending there. The composition at the vertex itself is then the blend of
the coincident sources, and a few ulp away it is the nearer law's: it jumps at that one point. The vertex
lies within the merge tolerance of a quadrant corner or side; the assembled cells snapped their piece ends
onto the box sides (for the walk, and so that two boxes share a crossing bit for bit) and so sampled the
cell 1 ulp off the vertex, saw no jump, and kept the quadrant; the mesh's node at the vertex (from the
model's discretisation, exact) then gave the element its jump (measured: 0.2439 > 0.2, 0.1825 > 0.05,
0.7069 > 0.3). The Splitter's faces keep their vertices. Fixed: a cell ring point within the merge
tolerance of a model vertex is that vertex, bit for bit.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("build123d")
sys.path.insert(0, str(Path(__file__).parent.parent))

from strategies import build  # noqa: E402
from test_fuzz import check_case  # noqa: E402

CASES = [
    ({'scale': 0.01, 'offset': (0.0, 0.0), 'op': 'difference', 'overlap': 'override', 'shapes': [{'kind': 'polygon', 'pts': ((0.430518861411, 1.039364474075), (-0.815560868959, 0.57867129618), (-0.478354290456, -1.154849415639), (1.223341303439, -0.86800694427), (1.355572650463, -0.230321057044), (0.466026353052, 0.41646661122)), 'hole': (0.0, 0.0, 0.1875)}, {'kind': 'polygon', 'pts': ((0.645334357203, 0.223810280498), (-0.379372694458, 1.185508009998), (-1.366461559156, 0.862848377456), (-1.653141133503, -0.342211430814), (-0.994231317777, -0.57449735144), (0.175266050578, -0.21024697255)), 'hole': None}], 'materials': [{'kind': 'graded', 'law': ('smoothstep',), 'sources': [(('point', 0.430518861411, 1.039364474075), (0.2222222222222222, 0.3333333333333333, 0.4444444444444444), None), (('segment', 0.430518861411, 1.039364474075, -0.815560868959, 0.57867129618), (0.2, 0.0, 0.8), ('quadratic',)), (('segment', -0.815560868959, 0.57867129618, -0.478354290456, -1.154849415639), (0.6, 0.2, 0.19999999999999996), None)]}, {'kind': 'graded', 'law': ('linear',), 'sources': [(('point', -0.379372694458, 1.185508009998), (0.25, 0.5, 0.25), ('quadratic',)), (('segment', -1.653141133503, -0.342211430814, -0.994231317777, -0.57449735144), (0.0, 0.25, 0.75), ('exponential', 2.0))]}], 'n_materials': 3},
     {'resolution': 4, 'alpha': 0.2, 'element': 'triangle', 'smooth': True}),
    ({'scale': 1.0, 'offset': (0.0, 1.5), 'op': 'union', 'overlap': 'override', 'shapes': [{'kind': 'polygon', 'pts': ((0.0, 0.5), (-0.594410322684, -0.193135621484), (0.594410322684, -0.193135621484), (0.661258408829, 0.910144118672)), 'hole': None}, {'kind': 'polygon', 'pts': ((-0.5, 1.25), (0.469846310393, 1.078989928337), (-0.670288887729, 1.812439158476)), 'hole': None}], 'materials': [{'kind': 'uniform', 'comp': (0.0, 1.0)}, {'kind': 'graded', 'law': ('smoothstep',), 'sources': [(('point', -0.670288887729, 1.812439158476), (0.3333333333333333, 0.6666666666666667), None), (('point', -0.670288887729, 1.812439158476), (0.6, 0.4), ('power', 1.0))]}], 'n_materials': 2},
     {'smooth': False, 'resolution': 3, 'element': 'triangle', 'alpha': 0.05, 'triangulation': 'delaunay'}),
    ({'scale': 1.0, 'offset': (0.0, 1.5), 'op': 'single', 'overlap': 'override', 'shapes': [{'kind': 'polygon', 'pts': ((-0.707106781187, 0.707106781187), (0.21509738943, -1.358071468318), (0.864227298021, -0.13688015691), (0.22699524987, 0.445503262094)), 'hole': None}], 'materials': [{'kind': 'graded', 'law': ('power', 1.0), 'sources': [(('point', -0.707106781187, 0.707106781187), (1.0, 0.0), ('power', 3.0)), (('point', 0.21509738943, -1.358071468318), (0.0, 1.0), None), (('point', -0.707106781187, 0.707106781187), (0.0, 1.0), None)]}], 'n_materials': 2},
     {'resolution': 3, 'alpha': 0.3, 'element': 'triangle', 'smooth': False}),
]


@pytest.mark.parametrize("k", range(len(CASES)))
def test_vertex_sources_near_a_corner(k: int) -> None:
    spec, opts = CASES[k]
    assert check_case(spec, opts) == "meshed"


def test_cell_rings_keep_the_vertex() -> None:
    """The cut box whose corner is within the merge tolerance of the vertex (-0.7071, 2.2071) of the third
    model: both cell paths give a ring holding that vertex's exact coordinates."""
    spec, opts = CASES[2]
    model, _, _ = build(spec)
    vx, vy = -0.707106781187, 0.707106781187 + 1.5
    ends = [tuple(map(float, p)) for e in model._ends for p in e]
    v = min(ends, key=lambda p: abs(p[0] - vx) + abs(p[1] - vy))
    box = np.array([v[0], v[1] - 0.12907, v[0] + 0.12907, v[1] + 4e-16])  # the corner 2 ulp above it
    assert abs(box[3] - v[1]) <= model.tolerances.merge
    for path in ("assembled", "splitter"):
        model.cells = path
        cells = model.box_cells_many(np.vstack([box, box + [0.12907, 0, 0.12907, 0]]))[0]
        pts = np.vstack([r for c in cells for r in c.rings])
        assert np.any(np.all(pts == np.array(v), axis=1)), path
