"""meshing.triangulate: the zone runs once (ZONE_ROUNDS = 1); the template leaves Triangle put a side point
on are re-triangulated leaf by leaf with the quality bound (ZONE_FIXUP_QUALITY), so the smallest angle is
the zone's (26 deg by default) where the plain CDT fix-up leaves an 18.43 deg triangle, and the mesh stays
conforming; the multi-round zone is still available and meets the same bound."""

from __future__ import annotations

import numpy as np
import pytest

import meshing.triangulate as tr
from meshcheck import triangulation_problems
from synthetic import ALL_FACTORIES
from meshing.balance import balanced
from meshing.quadtree import build_quadtree

# measured cases where the one-round zone leaves template leaves with side points whose CDT is poor
CASES = [("tangent_circle", 5, 2e-2), ("sliver", 6, 1e-9)]


def test_default_is_one_round_with_quality_fixup():
    assert tr.ZONE_ROUNDS == 1 and tr.ZONE_FIXUP_QUALITY is True


@pytest.mark.parametrize("name,res,tol", CASES)
def test_quality_fixup_meets_the_bound(monkeypatch, name, res, tol):
    monkeypatch.setattr("meshing.triangulate.TEMPLATES_WITHOUT_PIECES", False)  # the leaf pieces' behaviour
    model = ALL_FACTORIES[name]()
    tree = balanced(build_quadtree(model, res, 0.2, max_level=res + 2), model)
    out = {}
    for fq in (False, True):
        monkeypatch.setattr(tr, "ZONE_FIXUP_QUALITY", fq)
        tri = tr.triangulate(model, tree, ring_layers=1)
        out[fq] = tri
        assert not triangulation_problems(model, tri, tol)
        assert tri.info["zone"]["rounds"] == 1 and tri.info["zone"]["n_fixup_leaves"] > 0
    cdt, q = out[False], out[True]
    a_cdt = tr._tri_min_angle(cdt.points, cdt.triangles).min()
    a_q = tr._tri_min_angle(q.points, q.triangles).min()
    assert a_cdt == pytest.approx(18.43494882292201, abs=1e-6)  # a CDT triangle of a leaf with a side point
    assert a_q >= 26.0 - 1e-9
    assert q.info["zone"]["n_fixup_refined"] >= 1
    # the fix-up only re-triangulates inside those leaves: same region areas
    for t in (cdt, q):
        e1 = t.points[t.triangles[:, 1]] - t.points[t.triangles[:, 0]]
        e2 = t.points[t.triangles[:, 2]] - t.points[t.triangles[:, 0]]
        t.info["area"] = np.bincount(t.tri_region, weights=0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]))
    np.testing.assert_allclose(q.info["area"], cdt.info["area"], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name,res,tol", CASES)
def test_multi_round_zone_meets_the_same_bound(monkeypatch, name, res, tol):
    monkeypatch.setattr("meshing.triangulate.TEMPLATES_WITHOUT_PIECES", False)  # the leaf pieces' behaviour
    monkeypatch.setattr(tr, "ZONE_ROUNDS", 4)
    model = ALL_FACTORIES[name]()
    tree = balanced(build_quadtree(model, res, 0.2, max_level=res + 2), model)
    tri = tr.triangulate(model, tree, ring_layers=1)
    assert tri.info["zone"]["rounds"] > 1
    assert tr._tri_min_angle(tri.points, tri.triangles).min() >= 26.0 - 1e-9
    assert not triangulation_problems(model, tri, tol)
