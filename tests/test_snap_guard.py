"""Snap values below the default are checked for conformity (meshing.generate.SNAP_CHECKED): a model on
which a small snap leaves hanging nodes raises a clear MeshingError instead of returning a broken mesh.

The model is a fuzz union (circle and triangle far from the origin) found by helper-18; at the default
snap it meshes conforming, at snap 0 both triangulations got hanging nodes on a grid line.
"""

from __future__ import annotations

import pytest

from hetcad.errors import MeshingError
from meshcheck import check_conforming
from meshing.balance import balanced
from meshing.generate import SNAP_CHECKED, generate_mesh
from meshing.quadtree import build_quadtree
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
def test_small_snap_with_hanging_nodes_raises(case, triangulation):
    model, tree = case
    with pytest.raises(MeshingError, match=r"snap=0\.0 .*non-conforming.*hanging node.*snap >= 0\.2"):
        generate_mesh(model, tree, triangulation=triangulation, snap=0.0, smooth=False)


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
