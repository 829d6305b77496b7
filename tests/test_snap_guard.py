"""Snap values below the default (meshing.generate.SNAP_CHECKED) on a model where they used to leave hanging
nodes: a fuzz union (circle and triangle far from the origin) found by helper-18. At snap 0 the boundary
grazes the corner of a Homo leaf (below the quadtree's resolution), which was triangulated by a template
while its cut neighbours' pieces had the crossing points on the shared sides: hanging nodes on a grid line
in both triangulations. Such leaves are now clipped too (``n_grazed_leaves``); generate_mesh still checks
meshes below the default snap and raises MeshingError on a non-conforming one.
"""

from __future__ import annotations

import pytest

from meshcheck import check_area, check_boundary, check_conforming, check_regions, triangulation_problems
from meshing.balance import balanced
from meshing.generate import SNAP_CHECKED, generate_mesh
from meshing.quadtree import build_quadtree
from meshing.triangulate import triangulate
from strategies import build

SPEC = {
    "scale": 1.0, "offset": (3.0, 17.0), "op": "union", "overlap": "override",
    "shapes": [
        {"kind": "circle", "c": (0.0, 0.0), "r": 1.0, "hole": None},
        {"kind": "polygon", "pts": ((-0.603553390593, -1.478553390593), (1.198888739434, -1.513228567654),
                                    (-0.54117142574, -0.038333445425)), "hole": None},
    ],
    "materials": [
        {"kind": "graded", "law": ("quadratic",),
         "sources": [(("point", 6.123233995736766e-17, 1.0), (0.5, 0.5), None),
                     (("point", 0.7071067811865476, 0.7071067811865475), (1.0, 0.0), None)]},
        {"kind": "graded", "law": ("smoothstep",),
         "sources": [(("segment", -0.54117142574, -0.038333445425, -0.603553390593, -1.478553390593),
                      (0.42857142857142855, 0.5714285714285714), None),
                     (("segment", -0.603553390593, -1.478553390593, 1.198888739434, -1.513228567654),
                      (1.0, 0.0), None),
                     (("point", 1.198888739434, -1.513228567654), (1.0, 0.0), ("linear",))]},
    ],
    "n_materials": 2,
}


@pytest.fixture(scope="module")
def case():
    model, _, _ = build(SPEC)
    return model, balanced(build_quadtree(model, 5, 0.2), model)


@pytest.mark.parametrize("triangulation", ["templates", "delaunay"])
def test_default_snap_is_conforming(case, triangulation):
    model, tree = case
    mesh = generate_mesh(model, tree, triangulation=triangulation, smooth=False)
    assert mesh.info["snap"] == SNAP_CHECKED
    assert check_conforming(mesh) == []


@pytest.mark.parametrize("triangulation", ["templates", "delaunay"])
@pytest.mark.parametrize("snap", [0.0, 1e-3, 0.05])
def test_small_snap_is_conforming(case, triangulation, snap):
    model, tree = case
    mesh = generate_mesh(model, tree, triangulation=triangulation, snap=snap, smooth=False)
    assert mesh.info["snap"] == snap
    assert check_conforming(mesh) == []
    size = model.tolerances.size
    btol = 1.01 * mesh.info["chord_tolerance"] + 1e-7 * size
    assert check_boundary(mesh, model, btol) == []
    assert check_regions(mesh, model, margin=btol) == []
    assert check_area(mesh, model, 1e-3) == []


@pytest.mark.parametrize("ring_layers", [2, None])
def test_grazed_homo_leaves_are_clipped(monkeypatch, case, ring_layers):
    """At snap 0 the circle grazes template leaves: they are clipped (their sides get the crossings)."""
    monkeypatch.setattr("meshing.triangulate.TEMPLATES_WITHOUT_PIECES", False)  # the leaf pieces' behaviour
    model, tree = case
    tri = triangulate(model, tree, snap=0.0, ring_layers=ring_layers)
    assert tri.info["n_snapped"] == 0 and tri.info["n_grazed_leaves"] > 0
    assert triangulation_problems(model, tri, 1e-3) == []
    # at the default snap the grid points near the boundary are snapped onto it: nothing to clip there
    assert triangulate(model, tree, ring_layers=ring_layers).info["n_grazed_leaves"] == 0


def test_small_snap_on_a_model_it_suits_returns_the_mesh():
    """The check passes a conforming mesh through: a graded square at snap 0."""
    spec = {"scale": 1.0, "offset": (0.0, 0.0), "op": "single", "overlap": "override",
            "shapes": [{"kind": "polygon", "pts": ((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)),
                        "hole": None}],
            "materials": [{"kind": "graded", "law": ("quadratic",),
                           "sources": [(("point", 0.0, 0.0), (1.0, 0.0), None),
                                       (("point", 1.0, 1.0), (0.0, 1.0), None)]}],
            "n_materials": 2}
    model, _, _ = build(spec)
    tree = balanced(build_quadtree(model, 4, 0.3), model)
    mesh = generate_mesh(model, tree, snap=0.0, smooth=False)
    assert mesh.info["snap"] == 0.0 and check_conforming(mesh) == []
