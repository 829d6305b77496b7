"""Small snaps (0, 1e-3, 0.05 of the local leaf side) give conforming meshes.

Below the default snap the grid points next to the boundary are not all moved onto it, and a boundary that
grazes a Homo leaf's corner or side (below the quadtree's resolution) put crossing points on that template
leaf's sides: hanging nodes. The template leaves whose sides get such points are now clipped
(``n_grazed_leaves`` of the triangulation info). ``CASES``: the fuzz cases (tests/test_fuzz.py's strategies)
that had hanging nodes at snap 0 before that fix; then a small derandomized fuzz run at small snaps.

generate_mesh checks the meshes of a snap below the default and raises MeshingError on a non-conforming one
(``SNAP_CHECKED``): here that error fails the test. Not covered (known limits at snap 0, 3 of the 366 cases
of tests/test_fuzz.py's strategies at snap 0 and 1e-3, the same 3 with and without the fix): the boundary
and area checks. One circle: an unsnapped grid corner of two cut leaves and a Homo leaf whose fourth
quadrant is a Void leaf holding a corner of material below the quadtree's resolution is a boundary node
6.3e-5 off the circle (checked tolerance 5.45e-5); two straight models: mesh area 1.2e-9 and 1.5e-9
(relative) below the model's (checked 1e-9), cause not investigated.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("build123d")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from meshcheck import check_conforming, check_regions  # noqa: E402
from strategies import build, model_specs  # noqa: E402

from hetcad.errors import HetcadError  # noqa: E402
from meshing.balance import balanced  # noqa: E402
from meshing.generate import generate_mesh  # noqa: E402
from meshing.quadtree import build_quadtree  # noqa: E402

CASES = [
    ({'scale': 1.0, 'offset': (0.0, 1.5), 'op': 'difference', 'overlap': 'override', 'shapes': [{'kind': 'polygon', 'pts': ((0.430518861411, 1.039364474075), (-0.225529349628, 0.715287713061), (-0.619653038359, -0.081578870138), (-0.239177145228, -0.57742470782), (1.159663237993, -0.738786961477), (0.991444861374, 0.13052619222)), 'hole': (0.0, 0.0, 0.363485082227)}, {'kind': 'polygon', 'pts': ((0.930518861411, 0.914364474075), (0.274470650372, 0.590287713061), (-0.119653038359, -0.206578870138), (0.260822854772, -0.70242470782), (1.659663237993, -0.863786961477), (1.491444861374, 0.00552619222)), 'hole': None}], 'materials': [{'kind': 'uniform', 'comp': (0.0, 0.6666666666666666, 0.33333333333333337)}, {'kind': 'uniform', 'comp': (0.0, 0.25, 0.75)}], 'n_materials': 3},
     {'resolution': 4, 'alpha': 0.15, 'element': 'triangle', 'smooth': True}),
    ({'scale': 1.0, 'offset': (0.0, 1.5), 'op': 'difference', 'overlap': 'override', 'shapes': [{'kind': 'polygon', 'pts': ((0.430518861411, 1.039364474075), (-0.225529349628, 0.715287713061), (-0.619653038359, -0.081578870138), (-0.239177145228, -0.57742470782), (1.159663237993, -0.738786961477), (0.991444861374, 0.13052619222)), 'hole': (0.0, 0.0, 0.363485082227)}, {'kind': 'polygon', 'pts': ((0.930518861411, 0.914364474075), (0.274470650372, 0.590287713061), (-0.119653038359, -0.206578870138), (0.260822854772, -0.70242470782), (1.659663237993, -0.863786961477), (1.491444861374, 0.00552619222)), 'hole': None}], 'materials': [{'kind': 'uniform', 'comp': (0.0, 0.75, 0.25)}, {'kind': 'uniform', 'comp': (0.0, 0.25, 0.75)}], 'n_materials': 3},
     {'resolution': 4, 'alpha': 0.15, 'element': 'triangle', 'smooth': True}),
    ({'scale': 10.0, 'offset': (0.0, 17.0), 'op': 'union', 'overlap': 'override', 'shapes': [{'kind': 'circle', 'c': (0.0, 0.0), 'r': 0.5, 'hole': (-0.1, 0.0, 0.3)}, {'kind': 'polygon', 'pts': ((0.0, -1.25), (-0.875, -0.816987298108), (-1.0, -1.899519052838)), 'hole': None}], 'materials': [{'kind': 'graded', 'law': ('linear',), 'sources': [(('point', 0.3535533905932737, -0.35355339059327384), (1.0, 0.0), ('smoothstep',))]}, {'kind': 'uniform', 'comp': (0.4, 0.6)}], 'n_materials': 2},
     {'smooth': False, 'element': 'triangle', 'alpha': 0.5, 'resolution': 8}),
    ({'scale': 250.0, 'offset': (3.0, 17.0), 'op': 'union', 'overlap': 'blend', 'shapes': [{'kind': 'polygon', 'pts': ((-1.039364474075, -0.430518861411), (-0.208062525681, -1.105592594678), (0.228834870758, -0.44456113407), (1.461399963948, 0.338097834024), (0.015500175921, 0.749839812591), (-0.597772438203, 0.801665835697)), 'hole': (0.0, 0.0, 0.149387857711)}, {'kind': 'circle', 'c': (1.25, -0.5), 'r': 1.0, 'hole': None}], 'materials': [{'kind': 'graded', 'law': ('callable',), 'sources': [(('point', 1.461399963948, 0.338097834024), (0.3333333333333333, 0.5, 0.16666666666666674), ('quadratic',)), (('segment', -0.597772438203, 0.801665835697, -1.039364474075, -0.430518861411), (0.3333333333333333, 0.3333333333333333, 0.33333333333333337), None)]}, {'kind': 'graded', 'law': ('saturating_exponential', 0.5, 0.5), 'sources': [(('point', 1.2499999999999998, -1.5), (0.5714285714285714, 0.0, 0.4285714285714286), ('callable',)), (('point', 0.5428932188134525, 0.20710678118654757), (0.0, 0.0, 1.0), ('smoothstep',))]}], 'n_materials': 3},
     {'alpha': 0.3, 'element': 'triangle', 'resolution': 7, 'smooth': False}),
    ({'scale': 1.0, 'offset': (3.0, 17.0), 'op': 'union', 'overlap': 'override', 'shapes': [{'kind': 'circle', 'c': (0.0, 0.0), 'r': 1.0, 'hole': None}, {'kind': 'polygon', 'pts': ((-0.603553390593, -1.478553390593), (1.198888739434, -1.513228567654), (-0.54117142574, -0.038333445425)), 'hole': None}], 'materials': [{'kind': 'graded', 'law': ('quadratic',), 'sources': [(('point', 6.123233995736766e-17, 1.0), (0.5, 0.5), None), (('point', 0.7071067811865476, 0.7071067811865475), (1.0, 0.0), None)]}, {'kind': 'graded', 'law': ('smoothstep',), 'sources': [(('segment', -0.54117142574, -0.038333445425, -0.603553390593, -1.478553390593), (0.42857142857142855, 0.5714285714285714), None), (('segment', -0.603553390593, -1.478553390593, 1.198888739434, -1.513228567654), (1.0, 0.0), None), (('point', 1.198888739434, -1.513228567654), (1.0, 0.0), ('linear',))]}], 'n_materials': 2},
     {'element': 'triangle', 'alpha': 0.2, 'smooth': True, 'triangulation': 'delaunay', 'resolution': 5}),
    ({'scale': 1.0, 'offset': (-40.0, 1.5), 'op': 'single', 'overlap': 'override', 'shapes': [{'kind': 'polygon', 'pts': ((-0.461939766256, 0.191341716183), (0.146841966248, -1.115375469046), (1.013756338114, -0.928936535472), (0.495845837682, 0.38047589313)), 'hole': None}], 'materials': [{'kind': 'graded', 'law': ('linear',), 'sources': [(('point', 1.013756338114, -0.928936535472), (0.5, 0.25, 0.25), ('quadratic',)), (('point', 0.146841966248, -1.115375469046), (0.0, 0.3333333333333333, 0.6666666666666667), None)]}], 'n_materials': 3},
     {'alpha': 0.05, 'resolution': 3, 'element': 'triangle', 'smooth': False, 'triangulation': 'delaunay'}),
]


def _mesh(spec: dict[str, Any], opts: dict[str, Any], snap: float):
    model, _, _ = build(spec)
    tree = balanced(build_quadtree(model, opts["resolution"], opts["alpha"]), model)
    mesh = generate_mesh(model, tree, element=opts["element"], smooth=opts["smooth"],
                         triangulation=opts.get("triangulation", "templates"), snap=snap)
    return model, mesh


@pytest.mark.parametrize("case", range(len(CASES)))
def test_former_snap0_hanging_node_cases_conform(case: int) -> None:
    spec, opts = CASES[case]
    model, mesh = _mesh(spec, opts, 0.0)
    assert check_conforming(mesh) == []
    btol = 1.01 * mesh.info["chord_tolerance"] + 1e-7 * model.tolerances.size
    assert check_regions(mesh, model, margin=btol) == []


def test_fuzz_small_snaps_conform() -> None:
    opts_st = st.fixed_dictionaries({
        "resolution": st.integers(3, 5), "alpha": st.sampled_from([0.05, 0.15, 0.3, 0.5]),
        "element": st.sampled_from(["triangle", "quad"]), "smooth": st.booleans(),
        "triangulation": st.sampled_from(["templates", "delaunay"]),
        "snap": st.sampled_from([0.0, 1e-3, 0.05])})

    @settings(max_examples=30, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much])
    @given(model_specs(), opts_st)
    def one(spec: dict[str, Any], opts: dict[str, Any]) -> None:
        try:
            model, mesh = _mesh(spec, opts, opts["snap"])
        except HetcadError as exc:
            # a clear error is fine, except the small-snap conformity check's (the bug this file pins)
            assert "non-conforming" not in str(exc), f"spec={spec!r} opts={opts!r}: {exc}"
            return
        btol = 1.01 * mesh.info["chord_tolerance"] + 1e-7 * model.tolerances.size
        problems = check_conforming(mesh) + check_regions(mesh, model, margin=btol)
        assert not problems, f"spec={spec!r} opts={opts!r}: " + "; ".join(problems)

    one()
