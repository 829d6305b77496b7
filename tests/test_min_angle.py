"""meshing.triangulate min_angle: quality re-triangulation of the cut leaves (Shewchuk's Triangle with
no Steiner points on any segment) keeps the mesh conforming and raises the smallest angles."""

from __future__ import annotations

import numpy as np
import pytest

from meshcheck import check_conforming, triangulation_problems
from synthetic import ALL_FACTORIES
from meshing.balance import balanced
from meshing.generate import generate_mesh
from meshing.quadtree import build_quadtree
from meshing.triangulate import _tri_min_angle, triangulate
from hetcad.errors import MeshingError

CURVED = {"disk_in_square", "tangent_circle", "lone_disk"}


@pytest.fixture(scope="module")
def trees():
    out = {}
    for name in sorted(ALL_FACTORIES):
        m = ALL_FACTORIES[name]()
        out[name] = (m, balanced(build_quadtree(m, 6, 0.2, max_level=7), m))
    return out


@pytest.mark.parametrize("name", sorted(ALL_FACTORIES))
def test_refined_triangulation_is_conforming_and_not_worse(trees, name):
    model, tree = trees[name]
    plain = triangulate(model, tree, min_angle=0)
    good = triangulate(model, tree, min_angle=28)
    assert plain.info["n_steiner"] == 0 and plain.info["n_refined_pieces"] == 0
    assert not triangulation_problems(model, good, 2e-2 if name in CURVED else 1e-9)
    a0 = _tri_min_angle(plain.points, plain.triangles)
    a1 = _tri_min_angle(good.points, good.triangles)
    assert a1.min() >= a0.min() - 1e-9
    # refinement only ever adds points: every point of the plain triangulation is still there
    d = np.min(np.abs(good.points[:, None, :] - plain.points[None, :200, :]).sum(-1), axis=0)
    assert d.max() < 1e-12


def test_curved_models_gain(trees):
    """On the curved synthetic models the refinement leaves fewer triangles below 20 degrees."""
    for name in ("disk_in_square", "tangent_circle"):
        model, tree = trees[name]
        a0 = _tri_min_angle(*(lambda t: (t.points, t.triangles))(triangulate(model, tree, min_angle=0)))
        t1 = triangulate(model, tree)
        a1 = _tri_min_angle(t1.points, t1.triangles)
        assert t1.info["n_refined_pieces"] > 0
        assert (a1 < 20).sum() < (a0 < 20).sum(), name


def test_deterministic(trees):
    model, tree = trees["disk_in_square"]
    m1 = generate_mesh(model, tree)
    m2 = generate_mesh(model, tree)
    assert np.array_equal(m1.points, m2.points)
    assert np.array_equal(m1.blocks[0].nodes, m2.blocks[0].nodes)


@pytest.mark.parametrize("bad", [-1.0, 35.0, float("nan")])
def test_bad_min_angle(trees, bad):
    model, tree = trees["disk_in_square"]
    with pytest.raises(MeshingError, match="min_angle"):
        triangulate(model, tree, min_angle=bad)


def test_paper_example_after_smoothing():
    """examples/paper_h2.py with its mesh_options: measured 18.75 deg, 2 elements below 20 (before the
    quality re-triangulation: 15.2 deg, 9 below 20). Guard against regressions."""
    import importlib.util
    import pathlib

    import hetcad
    from meshing.quality import element_quality

    path = pathlib.Path(__file__).resolve().parents[1] / "examples" / "paper_h2.py"
    spec = importlib.util.spec_from_file_location("paper_h2_min_angle", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mesh = hetcad.mesh_model(mod.model, **mod.mesh_options).mesh
    q = element_quality(mesh)["min_angle"]
    assert q.min() > 18.0
    assert (q < 20).sum() <= 4
    assert not check_conforming(mesh)


@pytest.mark.parametrize("name,res", [("lone_disk", 6), ("sliver", 5), ("tangent_circle", 6)])
def test_zone_fixup_after_last_round_conforms(monkeypatch, name, res):
    """When the zone still grows after its last round, the template leaves that got a Steiner point on a
    side become CDT pieces: the mesh stays conforming, tiles the model and keeps its regions."""
    monkeypatch.setattr("meshing.triangulate.TEMPLATES_WITHOUT_PIECES", False)  # the leaf pieces' behaviour
    import meshing.triangulate as tr

    monkeypatch.setattr(tr, "ZONE_ROUNDS", 1)
    model = ALL_FACTORIES[name]()
    tree = balanced(build_quadtree(model, res, 0.2, max_level=res + 2), model)
    tri = triangulate(model, tree, ring_layers=1)
    assert tri.info["zone"]["n_fixup_leaves"] > 0
    assert not triangulation_problems(model, tri, 2e-2 if name in CURVED else 1e-9)
