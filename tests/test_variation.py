"""The ``variation`` option: alpha bounds a transform of the composition (meshing.variation,
hetcad.pipeline.property_variation) instead of the composition itself.

Exact references: scaling the composition by 2 must give the paper's mesh at alpha / 2 bit for bit (every
d_max of the mesher doubles exactly in floating point); the log of E = exp(beta x) has d_max = beta times the
x-extent, so at alpha 0.2 the quadtree interior is uniform at level 4 (beta / 16 = 0.13 <= 0.2 < beta / 8).
"""

from __future__ import annotations

import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import unit_square_linear  # noqa: E402

from hetcad.errors import MeshingError  # noqa: E402
from hetcad.pipeline import mesh_model  # noqa: E402
from meshing.variation import MetricModel, VariationMetric, variation_values, with_variation  # noqa: E402
from meshing.verify import conformity_problems, element_variation  # noqa: E402

BETA = math.log(8.0)


def test_metric_values_keep_nan_rows_and_check_shapes() -> None:
    m = VariationMetric(lambda c: 3.0 * c[:, :1], name="three")
    c = np.array([[0.25, 0.75], [np.nan, np.nan], [1.0, 0.0]])
    v = m.values(c)
    assert v.shape == (3, 1)
    assert np.array_equal(v[[0, 2], 0], [0.75, 3.0]) and np.isnan(v[1, 0])
    with pytest.raises(MeshingError, match="shape"):
        VariationMetric(lambda c: np.zeros((1, 1)), name="short").values(np.zeros((3, 2)))
    with pytest.raises(MeshingError, match="non-finite"), np.errstate(divide="ignore"):
        VariationMetric(lambda c: np.log(c), name="log").values(np.array([[0.0, 1.0]]))


def test_wrapper_delegates_and_plain_models_are_untouched() -> None:
    model = unit_square_linear()
    assert with_variation(model, None) is model
    w = with_variation(model, VariationMetric(lambda c: 2.0 * c, name="double"))
    assert isinstance(w, MetricModel)
    assert w.bounds == model.bounds and w.n_materials == model.n_materials
    pts = np.array([[0.1, 0.2], [0.9, 0.5]])
    assert np.array_equal(w.compositions(pts), model.compositions(pts))  # compositions unchanged
    c = model.compositions(pts)
    assert variation_values(model, c) is c
    assert np.array_equal(variation_values(w, c), 2.0 * c)


@pytest.mark.parametrize("element", ["triangle", "quad"])
def test_doubled_composition_is_the_paper_at_half_alpha(element: str) -> None:
    model = unit_square_linear()
    metric = VariationMetric(lambda c: 2.0 * c, name="double")
    a = mesh_model(model, 3, 0.2, variation=metric, element=element)
    b = mesh_model(model, 3, 0.1, element=element)
    assert a.mesh.n_elements == b.mesh.n_elements > mesh_model(model, 3, 0.2, element=element).mesh.n_elements
    assert np.array_equal(a.mesh.points, b.mesh.points)
    for x, y in zip(a.mesh.blocks, b.mesh.blocks):
        assert np.array_equal(x.nodes, y.nodes)
    assert np.array_equal(a.mesh.node_composition, b.mesh.node_composition)
    assert np.array_equal(a.quadtree.dmax, 2.0 * b.quadtree.dmax)
    assert a.mesh.info["variation"] == "double" and a.options["variation"] == "double"
    ev = element_variation(a.mesh, with_variation(model, a.variation))
    assert np.allclose(ev, 2.0 * element_variation(b.mesh, model), rtol=0, atol=1e-12)


def test_composition_names_the_default() -> None:
    model = unit_square_linear()
    a = mesh_model(model, 3, 0.2, variation="composition").mesh
    b = mesh_model(model, 3, 0.2).mesh
    assert np.array_equal(a.points, b.points) and "variation" not in b.info
    with pytest.raises(MeshingError, match="unknown"):
        mesh_model(model, 3, 0.2, variation="logarithm")
    with pytest.raises(MeshingError, match="no materials"):
        mesh_model(model, 3, 0.2, variation="log-properties")  # the synthetic model has no materials


# -- with features: the exponential plate of VM305 -------------------------------------------------
@pytest.fixture(scope="module")
def plate():
    pytest.importorskip("build123d")
    root = Path(__file__).resolve().parent.parent
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    from benchmarks.bench_vs_gmsh import graded_unit_plate

    return graded_unit_plate(conductivity=True)


def test_property_variation_choices(plate) -> None:
    from features.materials import Material
    from hetcad.pipeline import property_variation

    model, mats = plate
    m = property_variation(mats)
    assert m.name == "log:E,conductivity"
    c = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])
    assert np.allclose(m.values(c), np.log([[1.0, 1.0], [8.0, 8.0], [4.5, 4.5]]))
    no_k = [Material("A", E=1.0, nu=0.3), Material("B", E=8.0, nu=0.3)]
    assert property_variation(no_k).name == "log:E"  # conductivity 0: skipped by default ...
    with pytest.raises(MeshingError, match="not positive"):
        property_variation(no_k, ["conductivity"])  # ... refused when asked for
    with pytest.raises(MeshingError, match="unknown property"):
        property_variation(mats, ["stiffness"])
    # Lipschitz bound of the Voigt log: |d log E| <= |E - mean| / min E |dc|, checked on samples
    rng = np.random.default_rng(0)
    t = rng.random((200, 2))
    ca, cb = np.column_stack([1 - t[:, 0], t[:, 0]]), np.column_stack([1 - t[:, 1], t[:, 1]])
    ratio = np.linalg.norm(m.values(ca) - m.values(cb), axis=1) / np.linalg.norm(ca - cb, axis=1)
    assert ratio.max() <= m.lipschitz


def test_log_properties_bound_and_uniform_interior(plate) -> None:
    model, _ = plate
    alpha = 0.2
    r = mesh_model(model, 4, alpha, variation="log:E")
    mesh = r.mesh
    assert not conformity_problems(mesh)
    ev = element_variation(mesh, with_variation(model, r.variation))
    assert ev.max() <= alpha + 1e-9
    # compositions stay the model's
    assert np.allclose(mesh.node_composition, model.compositions(mesh.points), atol=1e-12)
    # log E = beta x: every Homo leaf has side 1/16 (beta/16 <= alpha < beta/8) -> 16 x 16 quadrants, 512
    # triangles (no leaf finer: the boundary level is 4 too)
    assert BETA / 16 <= alpha < BETA / 8
    assert mesh.n_elements == 512
    # the paper's metric leaves the composition's slow end (x = 0) coarse: larger elements there
    paper = mesh_model(model, 4, alpha).mesh
    left = paper.points[paper.blocks[0].corners].mean(axis=1)[:, 0] < 0.25
    assert paper.areas()[left].max() > 2 * mesh.areas().max()


@pytest.mark.skipif(shutil.which("ccx") is None, reason="ccx (CalculiX) not on PATH")
def test_log_properties_lowers_the_heat_plate_error(plate, tmp_path: Path) -> None:
    """Heat plate k = exp(beta x) solved by ccx with one conductivity per element: measured at resolution 4,
    alpha 0.2: composition metric 388 elements, max nodal error 2.7e-3 of the range; log-properties 512
    elements, 5e-7 (uniform structured mesh, where this law's element-averaging error cancels)."""
    from benchmarks.bench_vs_gmsh import fea_errors

    model, mats = plate
    err = {}
    for v in ("composition", "log-properties"):
        mesh = mesh_model(model, 4, 0.2, variation=v).mesh
        err[v] = fea_errors("heat", mesh, mats, tmp_path / v)["max_rel_error"]
    assert err["log-properties"] < 1e-4 < 1e-3 < err["composition"]


def test_cli_variation(plate, tmp_path: Path) -> None:
    from hetcad.cli import main

    src = Path(__file__).resolve().parent.parent / "examples" / "vm305_plate.py"
    rep = tmp_path / "r.json"
    code = main(["mesh", str(src), "--resolution", "4", "--alpha", "0.2", "--variation", "log-properties",
                 "--report", str(rep), "--quiet"])
    assert code == 0
    data = json.loads(rep.read_text())
    assert data["max_element_variation"] <= 0.2 + 1e-9 and data["n_elements_above_alpha"] == 0
    assert main(["mesh", str(src), "--variation", "bogus", "--quiet"]) == 2


@pytest.mark.skipif(shutil.which("ccx") is None, reason="ccx (CalculiX) not on PATH")
def test_bench_quadratic_mesh_of_a_gmsh_mesh(tmp_path: Path) -> None:
    """The FEA study's 'uniform triangle6, graded deck' row: a Gmsh mesh made quadratic is conforming,
    its named node sets hold the mid-side nodes, and VM305 on it (graded deck) is within 0.5 %."""
    pytest.importorskip("gmsh")
    pytest.importorskip("build123d")
    from benchmarks.bench_vs_gmsh import fea_errors, graded_unit_plate, quadratic_mesh
    from benchmarks.gmsh_peer import constant_for_count, write_brep

    model, mats = graded_unit_plate(conductivity=False)
    lin = constant_for_count(model, write_brep(model.regions, tmp_path / "p.brep"), 200).mesh
    q = quadratic_mesh(lin, model)
    assert q.blocks[0].kind == "triangle6" and q.n_elements == lin.n_elements
    assert not conformity_problems(q)
    left = q.node_sets["left"]
    assert np.allclose(q.points[left, 0], 0.0) and left.size == 2 * lin.node_sets["left"].size - 1
    e = fea_errors("vm305", q, mats, tmp_path / "vm", material_mode="graded")
    assert e["max_rel_error"] < 5e-3
