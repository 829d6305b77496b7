"""meshing.triangulate, the templates mode's zone over the region pieces (TEMPLATES_WITHOUT_PIECES): the
zone's pieces are the regions minus the template leaves outside it (no leaf clipping, no snapping); the
mesh conforms, every template outside the zone keeps its template, and a rejected zone run falls back to
the leaf pieces (the same triangulation as with the flag off)."""

from __future__ import annotations

import numpy as np
import pytest

import meshing.delaunay as dl
import meshing.triangulate as tr
from meshcheck import triangulation_problems
from synthetic import ALL_FACTORIES
from meshing.balance import balanced
from meshing.quadtree import build_quadtree

CURVED = {"disk_in_square", "tangent_circle", "lone_disk"}


def _tree(name: str, res: int):
    model = ALL_FACTORIES[name]()
    return model, balanced(build_quadtree(model, res, 0.2, max_level=res + 2), model)


@pytest.fixture(autouse=True)
def _region_pieces(monkeypatch):
    """The region pieces on (off by default: see TEMPLATES_WITHOUT_PIECES)."""
    monkeypatch.setattr(tr, "TEMPLATES_WITHOUT_PIECES", True)


@pytest.mark.parametrize("name", sorted(ALL_FACTORIES))
@pytest.mark.parametrize("ring_layers", [1, 2])
def test_region_pieces_conform(name, ring_layers):
    model, tree = _tree(name, 5)
    tri = tr.triangulate(model, tree, ring_layers=ring_layers)
    assert not triangulation_problems(model, tri, 2e-2 if name in CURVED else 1e-9)
    assert tri.info["n_snapped"] == 0  # the region pieces are not snapped
    # every leaf is either a template (its 2 + midpoints triangles) or in the zone, whose elements are
    # Triangle's: the templates' triangles are the last ones, template leaves' corners only
    n_tpl = tri.info["n_template_leaves"]
    assert 0 <= n_tpl <= tree.n_leaves
    if tri.info["zone"] and ring_layers == 2:
        # (with one layer, the sliver's fix-up leaves keep a 22.8 deg triangle: Triangle cannot reach the
        # bound with the leaf sides' points fixed)
        assert tr._tri_min_angle(tri.points, tri.triangles).min() >= 26.0 - 1e-9


@pytest.mark.parametrize("name", ["disk_in_square", "tangent_circle", "lone_disk"])
def test_rejected_zone_falls_back_to_the_leaf_pieces(monkeypatch, name):
    model, tree = _tree(name, 5)
    monkeypatch.setattr(tr, "TEMPLATES_WITHOUT_PIECES", False)
    ref = tr.triangulate(model, tree)
    monkeypatch.setattr(tr, "TEMPLATES_WITHOUT_PIECES", True)
    real = dl.refine_delaunay
    calls = []

    def first_rejected(*a, **k):
        calls.append(k.get("locate"))
        return None if len(calls) == 1 else real(*a, **k)

    monkeypatch.setattr(dl, "refine_delaunay", first_rejected)
    got = tr.triangulate(model, tree)
    assert len(calls) == 2 and calls[0] is not None and calls[1] is None  # region pieces, then leaf pieces
    assert np.array_equal(got.points, ref.points) and np.array_equal(got.triangles, ref.triangles)
    assert np.array_equal(got.tri_region, ref.tri_region)


def test_fewer_pieces_than_the_leaf_pieces():
    """The region pieces of a curved model: one piece per region part (not per cut leaf)."""
    model, tree = _tree("disk_in_square", 6)
    on = tr.triangulate(model, tree)
    assert on.info["n_cdt_pieces"] <= 4
    assert not triangulation_problems(model, on, 2e-2)


# a fuzz case (HETCAD_FUZZ_SCALE=4, test_fuzz_unions): a tiny element spanning two leaves at a polygon
# corner next to an exponential point source varied 0.2115 > alpha 0.2 (templates over the region pieces,
# and the delaunay mode at resolution 3 and 4); the refinement samples every element that spans leaves,
# whatever its area (refine_delaunay's span_min_area 0; 0.02 before)
_SPEC = {
    "scale": 1.0, "offset": (0.0, 17.0), "op": "union", "overlap": "override",
    "shapes": [
        {"kind": "polygon", "pts": ((-1.0, 0.0), (-0.707889870078, -0.514312095756), (0.424898367266, -1.307702709906),
                                    (0.367365782683, -0.505635621484), (0.475528258148, -0.154508497187),
                                    (1.112398367266, 0.808204721902), (-0.270389870078, 0.832174451758)),
         "hole": (0.0, 0.0, 0.2)},
        {"kind": "polygon", "pts": ((1.537012574274, 1.817909649383), (0.429442050984, 2.067965880775),
                                    (0.475949753798, 1.533008843475), (0.52408244451, 0.936469624117),
                                    (1.146797449455, 0.63576668801), (2.444059997249, 0.755242345623)),
         "hole": None}],
    "materials": [
        {"kind": "graded", "law": ("exponential", 0.5), "sources": [
            (("point", -0.707889870078, -0.514312095756), (0.8, 0.2, 0.0), None),
            (("point", 0.424898367266, -1.307702709906), (0.75, 0.25, 0.0), ("exponential", 3.0)),
            (("point", 0.367365782683, -0.505635621484), (0.42857142857142855, 0.0, 0.5714285714285714), None)]},
        {"kind": "graded", "law": ("exponential", 0.5), "sources": [
            (("point", 0.429442050984, 2.067965880775), (0.8, 0.2, 0.0), None),
            (("point", 0.475949753798, 1.533008843475), (0.75, 0.25, 0.0), ("exponential", 3.0)),
            (("point", 0.52408244451, 0.936469624117), (0.42857142857142855, 0.0, 0.5714285714285714), None)]}],
    "n_materials": 3,
}


@pytest.mark.parametrize("triangulation", ["templates", "delaunay"])
def test_tiny_elements_spanning_leaves_meet_alpha(triangulation):
    pytest.importorskip("build123d")
    import hetcad as hc
    from meshcheck import check_conforming, check_fidelity
    from strategies import build

    model, _, _ = build(_SPEC)
    r = hc.mesh_model(model, 3, 0.2, smooth=False, triangulation=triangulation)
    assert not r.balanced.above_alpha.any()
    assert check_fidelity(r.mesh, model, 0.2) == []
    assert check_conforming(r.mesh) == []
