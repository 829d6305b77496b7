"""meshing.triangulate / meshing.generate: conformity, area, regions, boundary, fidelity, templates."""

from __future__ import annotations

import importlib.util
import pathlib

import numpy as np
import pytest

from meshcheck import (boundary_edges, check_area, check_boundary, check_conforming, check_fidelity, check_regions, grid_tree, in_above_alpha_leaves, raw_mesh, tree_from_leaves, triangulation_problems)
from synthetic import ALL_FACTORIES, disk_in_square, dyadic_rectangle, unit_square_linear
from meshing.balance import balanced
from meshing.generate import generate_mesh
from meshing.mesh import ElementBlock, Mesh
from meshing.quadtree import build_quadtree
from meshing.triangulate import TEMPLATES, triangulate
from hetcad.errors import MeshingError

CURVED = {"disk_in_square", "tangent_circle", "lone_disk"}


def _cross(u, v):
    return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]


def _all_checks(mesh, model, alpha=None, rel_area=1e-9):
    ctol = mesh.info.get("chord_tolerance", 1e-9) if mesh.info else 1e-9
    pr = check_conforming(mesh) + check_regions(mesh, model) + check_area(mesh, model, rel_area)
    pr += check_boundary(mesh, model, max(1.01 * ctol, 1e-9))
    if alpha is not None:
        pr += check_fidelity(mesh, model, alpha)
    return pr


# ------------------------------------------------------------------------------------------ templates
@pytest.mark.parametrize("mask", range(16))
def test_template_geometry(mask):
    """Each template tiles the unit square with CCW triangles and uses exactly its midpoints."""
    loc = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0], [1, 0.5], [0.5, 1], [0, 0.5], [0.5, 0.5]])
    T = TEMPLATES[mask]
    p = loc[T]
    a = 0.5 * ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))
    assert np.all(a > 0)
    assert a.sum() == pytest.approx(1.0, abs=1e-15)
    mids = {4 + s for s in range(4) if mask >> s & 1}
    assert set(np.unique(T)) & {4, 5, 6, 7} == mids


@pytest.mark.parametrize("mask", range(16))
def test_template_in_tree(mask):
    """A level-2 Homo leaf whose neighbours across the sides in ``mask`` are split: the leaf gets the
    template of configuration ``mask`` and the whole mesh is conforming."""
    model = unit_square_linear()
    # 4 x 4 leaves of level 2 (anchors in units of 1/8); the centre leaf C is at anchor (2, 2)
    leaves = {(2 * i, 2 * j): 2 for i in range(4) for j in range(4)}
    nb = [(2, 0), (4, 2), (2, 4), (0, 2)]  # bottom, right, top, left neighbours of C
    for s in range(4):
        if mask >> s & 1:
            x, y = nb[s]
            del leaves[(x, y)]
            for dx in (0, 1):
                for dy in (0, 1):
                    leaves[(x + dx, y + dy)] = 3
    tree = tree_from_leaves(model, (0.0, 0.0), 1.0, 3, sorted((l, x, y) for (x, y), l in leaves.items()))
    tri = triangulate(model, tree)
    mesh = raw_mesh(model, tri)
    assert not check_conforming(mesh)
    assert not check_area(mesh, model, 1e-12)
    c = tri.points[tri.triangles].mean(axis=1)
    inC = (c[:, 0] > 0.25) & (c[:, 0] < 0.5) & (c[:, 1] > 0.25) & (c[:, 1] < 0.5)
    assert inC.sum() == len(TEMPLATES[mask])
    # every triangle of the template has the expected area (in units of the leaf area)
    q = tri.points[tri.triangles[inC]]
    loc_area = np.sort(np.abs(_cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])) / 2 / 0.0625)
    loc = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0], [1, 0.5], [0.5, 1], [0, 0.5], [0.5, 0.5]])
    p = loc[TEMPLATES[mask]]
    ref = np.sort(np.abs(_cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])) / 2)
    np.testing.assert_allclose(loc_area, ref, atol=1e-12)


# ------------------------------------------------------------------------------ synthetic models
@pytest.mark.parametrize("name", sorted(ALL_FACTORIES))
@pytest.mark.parametrize("resolution", [4, 6])
def test_synthetic_models_builder(name, resolution):
    model = ALL_FACTORIES[name]()
    alpha = 0.2
    tree = balanced(build_quadtree(model, resolution, alpha, max_level=resolution + 2), model)
    for smooth in (False, True):
        mesh = generate_mesh(model, tree, smooth=smooth)
        rel = 2e-2 if name in CURVED else 1e-9
        problems = _all_checks(mesh, model, alpha, rel)
        assert not problems, (name, resolution, smooth, problems)


@pytest.mark.parametrize("name", sorted(ALL_FACTORIES))
def test_synthetic_models_margin_tree(monkeypatch, name):
    """A tree whose root square has a margin (boundary close to, not on, the grid lines): exercises the
    snapping of points on the border of the kept leaves (the leaf pieces snap; the region pieces do not)."""
    monkeypatch.setattr("meshing.triangulate.TEMPLATES_WITHOUT_PIECES", False)
    model = ALL_FACTORIES[name]()
    tree = grid_tree(model, 5)
    tri = triangulate(model, tree)
    assert not triangulation_problems(model, tri, 2e-2 if name in CURVED else 1e-9)
    if name not in CURVED and name != "sliver":
        assert tri.info["n_snapped"] > 0


@pytest.mark.parametrize("name", sorted(CURVED))
def test_curved_area_resolution7(name):
    model = ALL_FACTORIES[name]()
    tree = balanced(build_quadtree(model, 7, 0.2, max_level=8), model)
    mesh = generate_mesh(model, tree)
    assert not check_area(mesh, model, 1e-3)
    assert not check_conforming(mesh)
    assert not check_fidelity(mesh, model, 0.2)


def test_straight_area_exact_and_templates_used():
    model = dyadic_rectangle()
    tree = balanced(build_quadtree(model, 5, 0.1), model)
    mesh = generate_mesh(model, tree, smooth=False)
    assert abs(mesh.area() - model.area()) <= 1e-12 * model.area()
    # all boundaries lie on grid lines: every leaf is a template leaf, no CDT piece
    assert mesh.info["n_cdt_pieces"] == 0


# ---------------------------------------------------------------------------------- element kinds
def test_quad_dominant():
    model = disk_in_square()
    tree = balanced(build_quadtree(model, 5, 0.2), model)
    mesh = generate_mesh(model, tree, element="quad")
    kinds = {b.kind: b.n_elements for b in mesh.blocks}
    assert kinds.get("quad", 0) > 0 and kinds.get("triangle", 0) > 0
    assert not _all_checks(mesh, model, 0.2, 2e-2)


def test_triangle6_midside_nodes_on_curves():
    model = disk_in_square()
    tree = balanced(build_quadtree(model, 5, 0.2), model)
    mesh = generate_mesh(model, tree, element="triangle6")
    (blk,) = mesh.blocks
    assert blk.kind == "triangle6"
    # corner mesh is conforming
    corner = Mesh(mesh.points, (ElementBlock("triangle", blk.corners),), mesh.element_region,
                  mesh.node_composition, mesh.element_composition, mesh.region_names, mesh.material_names)
    used = np.unique(blk.corners)
    assert not check_conforming(_compact(corner))
    # mid-side nodes: shared by the two elements of an edge; on the true circle for interface edges
    P = mesh.points
    outer, inter = boundary_edges(_compact(corner))
    e = np.vstack([blk.nodes[:, [0, 1, 3]], blk.nodes[:, [1, 2, 4]], blk.nodes[:, [2, 0, 5]]])
    key = np.sort(e[:, :2], axis=1)
    uk, inv = np.unique(key, axis=0, return_inverse=True)
    mid_of = {}
    for (a, b), m in zip(map(tuple, key), e[:, 2]):
        assert mid_of.setdefault((a, b), m) == m
    r = np.hypot(P[:, 0] - 0.5, P[:, 1] - 0.5)
    circle_mids = []
    for a, b in map(tuple, key):
        if abs(r[a] - 0.3) < 1e-9 and abs(r[b] - 0.3) < 1e-9 and np.hypot(*(P[a] - P[b])) < 0.1:
            circle_mids.append(mid_of[(a, b)])
    assert circle_mids
    np.testing.assert_allclose(r[circle_mids], 0.3, atol=1e-12)
    assert len(used) < mesh.n_nodes


def _compact(mesh: Mesh) -> Mesh:
    used = np.zeros(mesh.n_nodes, bool)
    for b in mesh.blocks:
        used[b.nodes.ravel()] = True
    new = np.cumsum(used) - 1
    blocks = tuple(ElementBlock(b.kind, new[b.nodes]) for b in mesh.blocks)
    return Mesh(mesh.points[used], blocks, mesh.element_region, mesh.node_composition[used],
                mesh.element_composition, mesh.region_names, mesh.material_names)


# ------------------------------------------------------------------------- compositions and sets
def test_compositions_and_named_sets():
    model = disk_in_square()
    tree = balanced(build_quadtree(model, 5, 0.2), model)
    mesh = generate_mesh(model, tree)
    np.testing.assert_allclose(mesh.node_composition.sum(1), 1.0, atol=1e-12)
    np.testing.assert_allclose(mesh.element_composition.sum(1), 1.0, atol=1e-12)
    # disk elements are uniform (0, 0, 1)
    disk = mesh.element_region == 1
    np.testing.assert_allclose(mesh.element_composition[disk], [[0, 0, 1]] * int(disk.sum()), atol=1e-12)
    assert set(mesh.node_sets) >= {"bottom", "right", "top", "left", "interface"}
    P = mesh.points
    np.testing.assert_allclose(P[mesh.node_sets["bottom"], 1], 0.0, atol=1e-12)
    # nodes are on the discretised circle: within the chord tolerance of the true one
    r = np.hypot(*(P[mesh.node_sets["interface"]] - 0.5).T)
    assert np.all(np.abs(r - 0.3) <= mesh.info["chord_tolerance"] * 1.0001)
    # edge sets: (element, local edge) whose both nodes are in the node set
    for name, rows in mesh.edge_sets.items():
        ns = set(mesh.node_sets[name].tolist())
        for el, j in rows:
            n = mesh.element_nodes(el)
            assert n[j] in ns and n[(j + 1) % 3] in ns
    assert len(mesh.edge_sets["bottom"]) == len(mesh.node_sets["bottom"]) - 1
    # interface: both sides
    assert len(mesh.edge_sets["interface"]) == 2 * (len(mesh.node_sets["interface"]))


def test_deterministic():
    model = disk_in_square()
    tree = balanced(build_quadtree(model, 5, 0.2), model)
    a = generate_mesh(model, tree)
    b = generate_mesh(model, tree)
    assert a.points.tobytes() == b.points.tobytes()
    assert a.blocks[0].nodes.tobytes() == b.blocks[0].nodes.tobytes()
    assert a.element_composition.tobytes() == b.element_composition.tobytes()


def test_bad_options():
    model = unit_square_linear()
    tree = balanced(build_quadtree(model, 3, 0.2), model)
    with pytest.raises(MeshingError, match="element"):
        generate_mesh(model, tree, element="hex")
    with pytest.raises(MeshingError, match="snap"):
        generate_mesh(model, tree, snap=0.7)
    with pytest.raises(MeshingError, match="chord_tolerance"):
        generate_mesh(model, tree, chord_tolerance=-1.0)


# ---------------------------------------------------------------------------------- paper example
_PAPER = pathlib.Path(__file__).resolve().parents[1] / "examples" / "paper_h2.py"


@pytest.fixture(scope="module")
def paper_model():
    if not _PAPER.exists():
        pytest.skip("examples/paper_h2.py not there yet")
    spec = importlib.util.spec_from_file_location("paper_h2", _PAPER)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod.model


@pytest.fixture(scope="module")
def paper_trees(paper_model):
    cache = {}

    def get(resolution):
        if resolution not in cache:
            cache[resolution] = balanced(build_quadtree(paper_model, resolution, 0.1), paper_model)
        return cache[resolution]

    return get


@pytest.mark.slow
@pytest.mark.parametrize("resolution", [5, 7])
def test_paper_example(paper_model, paper_trees, resolution):
    model = paper_model
    tree = paper_trees(resolution)
    mesh = generate_mesh(model, tree)
    assert not check_conforming(mesh)
    assert not check_regions(mesh, model)
    assert not check_area(mesh, model, 1e-3)
    # elements in leaves that the depth limit kept above alpha are excluded; 1 % slack because the
    # builder's 5 x 5 sampling (not certified: the model states no Lipschitz bound) can under-estimate a
    # leaf (seen: 0.1008 at resolution 6 with an earlier version of the example, before smoothing)
    assert not check_fidelity(mesh, model, 0.101, exclude=in_above_alpha_leaves(mesh, tree))


@pytest.mark.slow
def test_paper_example_boundary(paper_model, paper_trees):
    """Every boundary edge within the chord tolerance of e1..e4 (this failed while the model's
    classify_boxes called a box holding ~4.5e-6 of material near e3 OUTSIDE)."""
    tree = paper_trees(7)
    mesh = generate_mesh(paper_model, tree, smooth=False)
    assert not check_boundary(mesh, paper_model, 1.01 * mesh.info["chord_tolerance"])
