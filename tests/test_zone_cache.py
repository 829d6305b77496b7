"""meshing.triangulate: the templates' zone is refined by meshing.delaunay's loop, whose pass cache
(DELAUNAY_PASS_CACHE: an element a refinement pass leaves unchanged keeps its leaf, region check and
sampled variation) evaluates fewer compositions and gives exactly the triangulation of the uncached run,
which stays conforming."""

from __future__ import annotations

import numpy as np
import pytest

import meshing.delaunay as dl
import meshing.triangulate as tr
from meshcheck import triangulation_problems
from synthetic import ALL_FACTORIES, Counting
from meshing.balance import balanced
from meshing.quadtree import build_quadtree


@pytest.mark.parametrize("name,res", [("disk_in_square", 5), ("tangent_circle", 6), ("lone_disk", 6)])
def test_cached_zone_equals_uncached(monkeypatch, name, res):
    monkeypatch.setattr("meshing.triangulate.TEMPLATES_WITHOUT_PIECES", False)  # the leaf pieces' behaviour
    model = ALL_FACTORIES[name]()
    tree = balanced(build_quadtree(model, res, 0.05, max_level=res + 2), model)
    runs = {}
    for cached in (True, False):
        monkeypatch.setattr(dl, "DELAUNAY_PASS_CACHE", cached)
        m = Counting(model)
        runs[cached] = (tr.triangulate(m, tree), m.points)
    (a, na), (b, nb) = runs[True], runs[False]
    assert np.array_equal(a.points, b.points)
    assert np.array_equal(a.triangles, b.triangles)
    assert np.array_equal(a.tri_region, b.tri_region)
    za, zb = a.info["zone"], b.info["zone"]
    assert za and zb and zb["n_variation_cached"] == 0
    assert za["passes"] == zb["passes"]
    # the zone re-creates elements in its refinement passes (2 on each of these models): the cache must
    # have served some of them
    assert za["passes"] >= 2
    assert za["n_variation_cached"] > 0
    assert za["n_variation_evaluated"] < zb["n_variation_evaluated"]
    assert na < nb
    assert not triangulation_problems(model, a, 2e-2)
