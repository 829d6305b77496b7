"""A tiny, fast run of the benchmark code paths (benchmarks/), so that they cannot rot.

Small sizes only; the figures themselves are produced by the benchmark scripts, not asserted here.
"""

from __future__ import annotations

import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gmsh")
ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import bench_scaling, bench_vs_gmsh  # noqa: E402
from benchmarks.common import (  # noqa: E402
    boundary_deviation, boundary_edge_lengths, fit_exponent, guarantee, measure, mesh_from_triangles,
    load_example, replace_sections,
)
from benchmarks.gmsh_peer import (  # noqa: E402
    GradientSizeField, constant_for_count, gmsh_mesh, tuned_gmsh_mesh, uniform_gmsh_mesh, write_brep,
)


@pytest.fixture(scope="module")
def plate():
    return bench_vs_gmsh.graded_unit_plate(conductivity=True)


@pytest.fixture(scope="module")
def brep(plate, tmp_path_factory):
    model, _ = plate
    return write_brep(model.regions, tmp_path_factory.mktemp("brep") / "plate.brep")


def test_graded_plate_is_the_exact_grading(plate):
    model, (a, b) = plate
    p = np.random.default_rng(1).random((500, 2))
    c = model.compositions(p)
    assert np.abs(c[:, 1] - np.expm1(bench_vs_gmsh.BETA * p[:, 0]) / 7.0).max() < 1e-12
    assert b.conductivity / a.conductivity == pytest.approx(8.0)


def test_replace_sections_keeps_other_sections(tmp_path):
    f = tmp_path / "R.md"
    f.write_text("# title\n\n## Other\n\nkeep me\n\n## Scaling\n\nold\n\n## Tail\n\nlast\n")
    replace_sections({"## Scaling": "new body", "## FEA error": "fea"}, f)
    text = f.read_text()
    assert "keep me" in text and "last" in text and "new body" in text and "old" not in text
    assert text.index("## Other") < text.index("## Scaling") < text.index("## Tail") < text.index("## FEA")
    replace_sections({"## Scaling": "newer"}, f)
    assert f.read_text().count("## Scaling") == 1 and "newer" in f.read_text()


def test_fit_exponent_and_measure():
    x = np.array([10.0, 100.0, 1000.0])
    assert fit_exponent(x, 3 * x**2) == pytest.approx(2.0)
    assert math.isnan(fit_exponent([1.0], [1.0]))
    with measure(trace=True) as m:
        _ = np.ones(2_000_000)
    assert m.seconds > 0 and m.tracemalloc_mib is not None and m.tracemalloc_mib >= 15.0
    assert m.rss_delta_mib is None or m.rss_delta_mib >= 0


def test_mesh_from_triangles_structured(plate):
    model, _ = plate
    n = 4
    g = np.linspace(0, 1, n + 1)
    X, Y = np.meshgrid(g, g)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    tri = []
    for j in range(n):
        for i in range(n):
            a, b, c, d = j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 1, (j + 1) * (n + 1) + i
            tri += [[a, c, b], [a, d, c]]  # clockwise on purpose
    mesh = mesh_from_triangles(model, pts, np.array(tri))
    assert (mesh.areas() > 0).all() and mesh.area() == pytest.approx(1.0)
    assert sorted(mesh.node_sets) == ["bottom", "left", "right", "top"]
    assert len(mesh.node_sets["left"]) == n + 1 and len(mesh.edge_sets["top"]) == n
    assert np.allclose(mesh.points[mesh.node_sets["right"], 0], 1.0)
    np.testing.assert_allclose(mesh.node_composition.sum(axis=1), 1.0)
    assert boundary_edge_lengths(mesh).max() == pytest.approx(1 / n)


def test_gmsh_tuned_and_uniform_meet_the_guarantee(plate, brep):
    model, _ = plate
    alpha, hb = 0.3, 1 / 8
    tune = tuned_gmsh_mesh(model, brep, alpha, hb, grid=32, steps=1)
    assert tune.run is not None and tune.guarantee.ok
    g = guarantee(tune.run.mesh, model, alpha, hb)  # independent re-check
    assert g.max_variation <= alpha + 1e-12 and g.max_boundary_edge <= hb * (1 + 1e-6)
    # every failing attempt used a larger factor than the chosen one
    assert all(p > tune.parameter for p, _n, gg in tune.attempts if not gg.ok)
    uni = uniform_gmsh_mesh(model, brep, alpha, hb, steps=1)
    assert uni.run is not None and uni.guarantee.ok and uni.parameter <= hb
    fld = GradientSizeField(model, alpha, hb, n=32)
    assert fld.sizes(1.0).min() > 0 and fld.estimated_elements(0.5) > fld.estimated_elements(1.0)
    run = constant_for_count(model, brep, 300)
    assert 200 < run.mesh.n_elements < 450


def test_size_field_boundary_distance_and_regions() -> None:
    """The size field's boundary term against the exact distances (shapely, to the same polylines): near
    the boundaries never larger than the exact formula and smaller by at most grading x a quarter cell
    (the k-d tree's lower bound); farther, within grading x half a cell diagonal of it either way (the
    distance transform); the grid's regions agree with the model's exact ``regions_of`` away from the
    boundaries."""
    import shapely

    ex = load_example("plate_holes_build123d")
    model = ex.model
    x0, y0, x1, y1 = model.bounds
    size = max(x1 - x0, y1 - y0)
    hb, grading = size / 64, 0.5
    fld = GradientSizeField(model, 0.1, hb, n=64, grading=grading)
    cx = x0 + fld.cell * (np.arange(fld.nx) + 0.5)
    cy = y0 + fld.cell * (np.arange(fld.ny) + 0.5)
    CX, CY = np.meshgrid(cx, cy)
    disc = model.discretise(1e-4 * size, size / 64.0)
    bnd = shapely.union_all([shapely.LineString(c.points) for c in disc.curves])
    D = shapely.distance(bnd, shapely.points(np.column_stack([CX.ravel(), CY.ravel()]))).reshape(CX.shape)
    half = fld.cell * math.sqrt(0.5)
    exact = np.minimum(fld.h_max, hb + grading * np.maximum(0.0, D - half))
    near = D <= GradientSizeField.NEAR * fld.cell
    assert np.all(fld.h_geom[near] <= exact[near] * (1 + 1e-12))
    assert np.all(exact[near] - fld.h_geom[near] <= grading * 0.125 * fld.cell + 1e-12)
    assert np.all(np.abs(exact - fld.h_geom) <= grading * half + 1e-12)
    reg = np.asarray(model.regions_of(np.column_stack([CX.ravel(), CY.ravel()]))).reshape(CX.shape)
    far = D > 1e-3 * size
    assert np.array_equal(fld.inside[far], reg[far] >= 0)


@pytest.mark.ccx
@pytest.mark.skipif(shutil.which("ccx") is None, reason="ccx not on PATH")
def test_fea_errors_on_a_coarse_gmsh_mesh(plate, brep, tmp_path):
    model, mats = plate
    mesh = gmsh_mesh(model, brep, constant=0.1).mesh
    heat = bench_vs_gmsh.fea_errors("heat", mesh, mats, tmp_path / "heat")
    assert heat["max_rel_error"] < 0.02
    vm_model, vm_mats = bench_vs_gmsh.graded_unit_plate(conductivity=False)
    vm_mesh = gmsh_mesh(vm_model, write_brep(vm_model.regions, tmp_path / "vm.brep"), constant=0.1).mesh
    vm = bench_vs_gmsh.fea_errors("vm305", vm_mesh, vm_mats, tmp_path / "vm")
    assert len(vm["sigma_yy"]) == 3 and vm["max_rel_error"] < 0.15
    assert vm["sigma_yy"][0] < vm["sigma_yy"][1] < vm["sigma_yy"][2]


def test_boundary_deviation_is_the_sagitta_of_the_chords(plate):
    """A fan of a regular k-gon inscribed in a disk: every boundary chord is R (1 - cos(pi / k)) from the
    circle at its midpoint; on the unit plate (straight edges) the deviation is zero."""
    from build123d import Circle

    from features.functions import Uniform
    from features.hft import Feature, Model
    from features.materials import Material

    R, k = 2.0, 24
    disk = Model(Feature(Circle(R).faces()[0], Uniform((1.0,)), "disk"), [Material("A", E=1.0, nu=0.3)])
    t = 2 * np.pi * np.arange(k) / k
    pts = np.vstack([[0.0, 0.0], R * np.column_stack([np.cos(t), np.sin(t)])])
    tri = np.column_stack([np.zeros(k, np.int64), 1 + np.arange(k), 1 + (np.arange(k) + 1) % k])
    mesh = mesh_from_triangles(disk, pts, tri)
    assert boundary_deviation(mesh, disk) == pytest.approx(R * (1 - math.cos(math.pi / k)), rel=1e-4)
    model, _ = plate
    g = np.linspace(0.0, 1.0, 5)
    X, Y = np.meshgrid(g, g)
    P = np.column_stack([X.ravel(), Y.ravel()])
    q = np.array([[i * 5 + j, i * 5 + j + 1, (i + 1) * 5 + j + 1] for i in range(4) for j in range(4)]
                 + [[i * 5 + j, (i + 1) * 5 + j + 1, (i + 1) * 5 + j] for i in range(4) for j in range(4)])
    assert boundary_deviation(mesh_from_triangles(model, P, q), model) < 1e-12


def test_compare_and_scaling_code_paths(plate, tmp_path):
    from types import SimpleNamespace

    model, _ = plate
    rows = bench_vs_gmsh.compare_model("vm305_plate", "VM305", 3, 0.3, tmp_path, steps=1, grid=32,
                                       uniform_cap=20_000, example=SimpleNamespace(model=model),
                                       log=lambda *_: None)
    assert [r["mesher"] for r in rows][:4] == ["hetcad", "hetcad (delaunay)", 'hetcad (smooth="poorest")',
                                               "gmsh (size field)"] and rows[-1]["mesher"] == "uniform"
    assert all(r["mean_min_angle"] >= r["min_angle"] for r in rows)
    for r in rows:
        assert r["elements"] > 0 and r["mesh_s"] > 0 and r["deck_s"] >= r["mesh_s"]
        assert r["boundary_deviation"] < 1e-9  # the unit plate has straight boundaries only
    assert all(r["ok"] for r in rows[1:])
    assert (tmp_path / "vm305_plate_hetcad.inp").exists() and (tmp_path / "vm305_plate_gmsh.inp").exists()
    text = bench_vs_gmsh.report_compare(rows, "cmd", 1.0)
    assert "| VM305 |" in text and "Ratios" in text and "| mean min angle |" in text
    pt = bench_scaling.run_point("heat_plate", 3, 0.3, trace_limit=60, model_object=model)
    assert pt["elements"] > 0 and pt["tracemalloc_mib"] is not None
    rep = bench_scaling.report([pt, {**pt, "elements": 2 * pt["elements"], "seconds": 2 * pt["seconds"]}],
                               "cmd", 1.0)
    assert "time exponent" in rep and "| 1.00 |" in rep
    png = tmp_path / "s.png"
    bench_scaling.plot([pt], png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_examples_row() -> None:
    """benchmarks/bench_examples.py measures one example: counts, a positive time, angles, fidelity."""
    from benchmarks import bench_examples

    for tri in ("templates", "delaunay"):
        row = bench_examples.run_example("vm305_plate", tri)
        assert row is not None and row["triangulation"] == tri
        assert row["elements"] > 0 and row["nodes"] > 0 and row["seconds"] > 0
        assert 20.0 <= row["min_angle"] <= 60.0 and row["below20"] == 0
        assert row["max_var_ok"] <= row["alpha"] + 1e-12


@pytest.mark.ccx
@pytest.mark.skipif(shutil.which("ccx") is None, reason="ccx not on PATH")
def test_heat_averaging_rules(plate, brep, tmp_path):
    """bench_heat_averaging on one coarse mesh: the four conductivity rules give nearly the same error,
    the laminate's k_x (harmonic) is at most its k_y (arithmetic), the interpolation error is small and
    positive, and the reading is computed from the rows."""
    from benchmarks import bench_heat_averaging as H

    model, mats = plate
    mesh = gmsh_mesh(model, brep, constant=0.1).mesh
    errs = {r: H.heat_error(mesh, mats, r, tmp_path / r) for r in H.RULES}
    assert all(0.0 < e < 0.02 for e in errs.values()), errs
    assert max(errs.values()) / min(errs.values()) < 1.5, errs
    k = H._conductivities(mesh.points, mesh.blocks[0].nodes, "laminate")
    assert k.shape == (mesh.n_elements, 2) and np.all(k[:, 0] <= k[:, 1] * (1 + 1e-12))
    assert 0.0 < H.interpolation_error(mesh) < 0.05
    dx, xc = H.x_extent(mesh)
    assert 0.05 < dx < 0.3 and 0.0 < xc < 1.0
    assert H.model_error(0.125) == pytest.approx((math.log(8.0) * 0.125) ** 2)
    rows = [[5, 0.1, "hetcad", 10, 2e-3, 2e-3, 1.9e-3, 1.9e-3, 6e-3, 0.125, 2.5e-3, 0.04],
            [5, 0.1, "uniform (same count)", 10, 2e-4, 2e-4, 2e-4, 2e-4, 1e-3, 0.05, 4e-4, 0.5]]
    text = H.reading(rows)
    assert "at most 5 %" in text and "10.0-10.0x" in text and "6.0-6.0x" in text
    assert "0.800-0.800x (beta dx_max)^2 on hetcad's" in text and "0.500-0.500x on the uniform" in text
    assert "x-extent 0.125) lie at x = 0.04-0.04" in text


def test_bench_quadtree_times_the_cells() -> None:
    """bench_quadtree's model timer sees the cells the quadtree asks for many at once (box_cells_many),
    counted per cut box, and their time is part of the time inside the model."""
    from benchmarks import bench_quadtree

    model = bench_quadtree.Timed(bench_quadtree.load_model())
    row = bench_quadtree.run(model, 4, 0.1)
    assert row["box_cells"] > 1 and row["box_cells"] == model.calls["box_cells"] - row["box_cells_balance"]
    assert 0.0 < row["box_cells_s"] <= row["model_s"] <= row["build_s"] + row["balance_s"]


def test_heat_oracle_metric_grades_towards_x0(plate):
    """bench_heat_averaging's oracle metric g(x) = int |T''|^(1/2), normalised: 0 at x = 0, 1 at x = 1,
    increasing, slope ratio g'(0) / g'(1) = sqrt(8); a hetcad mesh bounded on it is finer at x = 0 than at
    x = 1 (the composition's own grading is the other way), and the report's reading comes from the rows."""
    from benchmarks import bench_heat_averaging as H
    from hetcad.pipeline import mesh_model

    model, _ = plate
    metric = H.oracle_metric()
    x = np.linspace(0.0, 1.0, 101)
    c = np.column_stack([1.0 - np.expm1(H.BETA * x) / 7.0, np.expm1(H.BETA * x) / 7.0])
    g = metric.values(c)[:, 0]
    assert g[0] == pytest.approx(0.0, abs=1e-12) and g[-1] == pytest.approx(1.0)
    assert np.all(np.diff(g) > 0)
    slope = np.diff(g) / np.diff(x)
    assert slope[0] / slope[-1] == pytest.approx(math.sqrt(8.0), rel=0.05)
    m = mesh_model(model, 3, 0.1, variation=metric).mesh
    P, T = m.points, m.blocks[0].nodes[:, :3]
    xc = P[T, 0].mean(axis=1)
    e1, e2 = P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    assert area[xc < 0.25].mean() < 0.5 * area[xc > 0.75].mean()
    rows = [[5, 0.1, "templates", 100, 102, 2e-3, 1e-3, 1e-3, 2e-3, 0.125, 0.06],
            [5, 0.1, "delaunay", 90, 92, 3e-3, 1e-3, 3e-3, 2e-3, 0.125, 0.06]]
    text = H.oracle_report(rows)
    assert "0.50-1.50x the uniform mesh's (below it in 1 of 2 rows)" in text
    assert "nodal error stays 2.0-3.0x" in text and "0.50-0.50 of the interpolation error, on hetcad's 1.00-2.00" in text


def test_fea_pairs_and_reading():
    """bench_vs_gmsh.fea_pairs pairs each hetcad row with the next uniform 'same count' row of its case,
    alpha and resolution (skipping Gmsh and the guarantee-uniform rows), and the reading counts the wins,
    flagging the structured-mesh cancellation."""
    def row(case, mesher, err, n=100):
        return {"case": case, "alpha": 0.1, "resolution": 5, "mesher": mesher, "elements": n,
                "max_rel_error": err}
    rows = [row("vm305", "hetcad", 2e-2), row("vm305", "gmsh (size field)", 1e-2),
            row("vm305", "uniform (guarantee)", 1e-3, 900), row("vm305", "uniform (same count)", 4e-2, 104),
            row("vm305", "hetcad, delaunay", 3e-2), row("vm305", "uniform (same count as delaunay)", 1e-2),
            row("heat", "hetcad, variation log-properties", 5e-7),
            row("heat", "uniform (same count as log-properties)", 1e-4),
            row("heat", "hetcad", 1e-3)]  # no partner: left out
    pairs = bench_vs_gmsh.fea_pairs(rows)
    assert [p[3] for p in pairs] == ["hetcad", "hetcad, delaunay", "hetcad, variation log-properties"]
    assert pairs[0][5] == 104 and pairs[0][6] == 0.5 and pairs[1][6] == 3.0 and pairs[2][6] == 0.005
    text = bench_vs_gmsh.fea_reading(rows)
    assert "- vm305, hetcad: below the uniform mesh in 1 of 1 (ratios 0.50-0.50)" in text
    assert "- vm305, hetcad, delaunay: below the uniform mesh in 0 of 1" in text
    assert "1 of them at the structured mesh's cancellation" in text
