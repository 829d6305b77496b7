"""Every shipped example (examples/*.py) imports, defines a valid model and meshing options, and runs.

Parametrised over the files found in examples/ (including the ones other modules contribute). Examples
that import cadquery at module level are skipped cleanly when cadquery is not installed.

Independent references: analytic areas and compositions for the examples whose geometry is known in
closed form (the lug plates, the fibre cell, VM305), a densely sampled profile polygon for the turbine
blade, and for every example the area of a fine polygonal image of its regions (``model.discretise`` +
shapely), which does not go through OCCT's surface integration.
"""

from __future__ import annotations

import importlib.util
import inspect
import math
import re
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest
import shapely

import hetcad as hc
from meshing.protocol import MeshableModel

EXAMPLES_DIR = Path(__file__).resolve().parents[1] / "examples"
EXAMPLES = sorted(p for p in EXAMPLES_DIR.glob("*.py") if not p.name.startswith("_"))
OWN = {"plate_holes_build123d", "plate_holes_cadquery", "turbine_blade", "fibre_cell"}
# examples whose main() another test file runs (and that are too slow to run twice)
MAIN_ELSEWHERE = {"vm305_plate": "tests/test_vm305.py meshes this example and solves it with ccx"}

_MODULES: dict[Path, ModuleType] = {}
_MESHES: dict[str, Any] = {}  # stem -> the mesh its main() made (with the example's own options)
_TOP_LEVEL_CADQUERY = re.compile(r"^(import cadquery|from cadquery\b)", re.MULTILINE)


def _load(path: Path) -> ModuleType:
    """Import an example from its file (once per session); skip if it needs cadquery and there is none."""
    if _TOP_LEVEL_CADQUERY.search(path.read_text(encoding="utf-8")):
        pytest.importorskip("cadquery")
    if path not in _MODULES:
        name = f"hetcad_example_{path.stem}"
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise
        _MODULES[path] = module
    return _MODULES[path]


@pytest.fixture(params=EXAMPLES, ids=[p.stem for p in EXAMPLES])
def example(request: pytest.FixtureRequest) -> ModuleType:
    return _load(request.param)


def _by_name(stem: str) -> ModuleType:
    path = EXAMPLES_DIR / f"{stem}.py"
    if not path.exists():
        pytest.skip(f"examples/{stem}.py is not there")
    return _load(path)


def _stem(example: ModuleType) -> str:
    return Path(example.__file__).stem


def _option_sets(example: ModuleType) -> dict[str, dict[str, Any]]:
    """The example's ``mesh_options``, and (vm305_plate) one set per deck mode (``MESH_MODES``)."""
    modes = getattr(example, "MESH_MODES", None)
    if modes:
        return {str(k): v for k, v in modes.items()}
    opts = example.mesh_options
    assert isinstance(opts, dict) and opts
    if all(isinstance(v, dict) for v in opts.values()):
        return {str(k): v for k, v in opts.items()}
    return {"default": opts}


def test_examples_are_found() -> None:
    assert OWN <= {p.stem for p in EXAMPLES}


# -------------------------------------------------------------------------------------- every example


def test_model_is_a_heterogeneous_object(example: ModuleType) -> None:
    model = example.model
    for attr in ("bounds", "compositions", "regions_of", "area", "summary"):
        assert hasattr(model, attr), f"{example.__name__}.model has no {attr}"
    assert isinstance(model, MeshableModel)
    xmin, ymin, xmax, ymax = model.bounds
    assert xmin < xmax and ymin < ymax
    assert model.n_regions >= 1 and len(model.region_names) == model.n_regions
    assert len(set(model.region_names)) == model.n_regions
    assert model.n_materials >= 1 and len(model.material_names) == model.n_materials
    summary = model.summary()
    assert isinstance(summary, str)
    for name in model.material_names:
        assert name in summary


def _polygon_area(model: Any, rel_chord: float = 1e-6) -> tuple[float, float]:
    """Area of the regions' polygonal image (shapely) and a bound on its error (2 x perimeter x chord)."""
    size = model.tolerances.size
    chord = rel_chord * size
    disc = model.discretise(chord, 0.01 * size)
    total = 0.0
    for rings in disc.region_rings:
        poly = shapely.Polygon(rings[0], list(rings[1:]))
        assert poly.is_valid, shapely.is_valid_reason(poly)
        total += poly.area
    perimeter = sum(float(np.linalg.norm(np.diff(c.points, axis=0), axis=1).sum()) for c in disc.curves)
    return total, 2.0 * perimeter * chord


def test_area_matches_polygonal_image(example: ModuleType) -> None:
    model = example.model
    area = model.area()
    assert area > 0.0
    reference, bound = _polygon_area(model)
    assert abs(area - reference) <= bound + 1e-12 * area, (area, reference, bound)
    assert sum(model.region_areas) == pytest.approx(area, rel=1e-9)


def test_compositions_sum_to_one_inside(example: ModuleType) -> None:
    model = example.model
    xmin, ymin, xmax, ymax = model.bounds
    rng = np.random.default_rng(20110101)
    pts = rng.uniform((xmin, ymin), (xmax, ymax), size=(2000, 2))
    regions = model.regions_of(pts)
    assert regions.shape == (len(pts),)
    assert regions.min() >= -1 and regions.max() < model.n_regions
    inside = regions >= 0
    assert inside.sum() >= 100, "too few random points inside the object"
    comp = model.compositions(pts[inside])
    assert comp.shape == (int(inside.sum()), model.n_materials)
    assert np.all(np.isfinite(comp))
    assert np.all(comp >= -1e-12) and np.all(comp <= 1 + 1e-12)
    np.testing.assert_allclose(comp.sum(axis=1), 1.0, atol=1e-9)
    # the explicit-region path gives the same rows; points outside every region give NaN rows
    np.testing.assert_array_equal(model.compositions(pts[inside], regions[inside]), comp)
    if (~inside).any():
        assert np.isnan(model.compositions(pts[~inside][:10])).all()


def test_mesh_options_are_valid(example: ModuleType) -> None:
    for label, opts in _option_sets(example).items():
        assert {"resolution", "alpha"} <= set(opts), label
        assert isinstance(opts["resolution"], int) and 1 <= opts["resolution"] <= 12, label
        assert isinstance(opts["alpha"], float) and 0.0 < opts["alpha"] <= 1.0, label
        if hasattr(hc, "mesh"):
            params = inspect.signature(hc.mesh).parameters
            if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
                assert set(opts) <= set(params), label


def test_analysis_refers_to_named_edges(example: ModuleType) -> None:
    analysis = getattr(example, "analysis", None)
    if analysis is None:
        pytest.skip(f"{_stem(example)} defines no analysis")
    assert isinstance(analysis, hc.Analysis)
    names = set(example.model.named_edges)
    for step in analysis.steps:
        for load in step.loads:
            if isinstance(load.edge, str):
                assert load.edge in names, (load, sorted(names))


def test_main_runs(example: ModuleType, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                   capsys: pytest.CaptureFixture[str]) -> None:
    """main() prints the model summary and, when the mesher exists, writes its files into argv[1]."""
    stem = _stem(example)
    assert callable(getattr(example, "main", None))
    if stem in MAIN_ELSEWHERE:
        pytest.skip(MAIN_ELSEWHERE[stem])
    out = tmp_path / "results"
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [example.__file__, str(out)])
    if hasattr(hc, "mesh"):
        real_mesh = hc.mesh

        def recording_mesh(model: Any, *args: Any, **kwargs: Any) -> Any:
            """The real hetcad.mesh; keeps the mesh so that test_example_meshes need not mesh again."""
            mesh = real_mesh(model, *args, **kwargs)
            if model is example.model and not args and kwargs == example.mesh_options:
                _MESHES[stem] = mesh
            return mesh

        monkeypatch.setattr(hc, "mesh", recording_mesh)
    rc = example.main([str(out)]) if inspect.signature(example.main).parameters else example.main()
    assert rc in (None, 0)
    printed = capsys.readouterr().out
    assert example.model.summary() in printed
    if stem == "paper_h2":  # figure 14 of the paper: a smaller alpha gives the finer mesh
        assert (out / "paper_h2_alpha.png").read_bytes()[:4] == b"\x89PNG"
        rows = [line.split() for line in printed.splitlines() if line.strip().startswith(("0.1 ", "0.2 "))]
        counts = {float(r[0]): int(r[1]) for r in rows}
        assert counts[0.1] > counts[0.2] > 0
    if stem in OWN:
        if hasattr(hc, "mesh") and hasattr(hc, "write"):
            assert sorted(p.name for p in out.iterdir()) == [f"{stem}{e}" for e in (".inp", ".msh", ".vtu")]
        else:
            assert not out.exists()


# ----------------------------------------------------------------------------- analytic references


def _seg_distance(p: np.ndarray, a: tuple[float, float], b: tuple[float, float]) -> np.ndarray:
    a_, b_ = np.asarray(a, float), np.asarray(b, float)
    ab = b_ - a_
    t = np.clip(((p - a_) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a_ + t[:, None] * ab), axis=1)


@pytest.mark.parametrize("stem", ["plate_holes_build123d", "plate_holes_cadquery"])
def test_plate_area_and_grading_are_exact(stem: str) -> None:
    model = _by_name(stem).model
    exact = 120.0 * 60.0 - (4.0 - math.pi) * 8.0**2 - math.pi * (12.0**2 + 6.0**2)
    assert model.area() == pytest.approx(exact, rel=1e-9)
    assert model.bounds == pytest.approx((-60.0, -30.0, 60.0, 30.0), abs=1e-6)
    assert tuple(model.material_names) == ("Ti-6Al-4V", "ZrO2")
    assert {"left", "right", "hole"} <= set(model.named_edges)
    # the linear transfinite blend of two sources: c_ZrO2 = d_left / (d_left + d_hole)
    pts = np.random.default_rng(7).uniform((-60, -30), (60, 30), size=(1500, 2))
    pts = pts[model.regions_of(pts) >= 0]
    d_left = _seg_distance(pts, (-60.0, -22.0), (-60.0, 22.0))
    d_hole = np.linalg.norm(pts - (25.0, 0.0), axis=1) - 12.0
    np.testing.assert_allclose(model.compositions(pts)[:, 1], d_left / (d_left + d_hole), atol=1e-6)
    # on the sources themselves
    ang = np.linspace(0.0, 2 * math.pi, 17)[:-1]
    on_hole = np.c_[25.0 + 12.0 * np.cos(ang), 12.0 * np.sin(ang)]
    np.testing.assert_allclose(model.compositions(on_hole, np.zeros(16, np.int64)), [[0.0, 1.0]] * 16,
                               atol=1e-6)
    on_left = np.c_[np.full(5, -60.0), np.linspace(-20, 20, 5)]
    np.testing.assert_allclose(model.compositions(on_left, np.zeros(5, np.int64)), [[1.0, 0.0]] * 5,
                               atol=1e-9)


def test_plate_front_ends_agree() -> None:
    pytest.importorskip("cadquery")
    a, b = _by_name("plate_holes_build123d").model, _by_name("plate_holes_cadquery").model
    assert a.area() == pytest.approx(b.area(), rel=1e-12)
    assert a.bounds == pytest.approx(b.bounds, abs=1e-9)
    assert a.named_edges.keys() == b.named_edges.keys()
    pts = np.random.default_rng(3).uniform((-60, -30), (60, 30), size=(2000, 2))
    np.testing.assert_array_equal(a.regions_of(pts), b.regions_of(pts))
    np.testing.assert_allclose(a.compositions(pts), b.compositions(pts), atol=1e-9, equal_nan=True)


def test_fibre_cell_regions_are_exact() -> None:
    ex = _by_name("fibre_cell")
    model = ex.model
    assert model.area() == pytest.approx(0.42**2, rel=1e-9)
    rf, ri = 0.071, 0.091
    expected = {"matrix": 0.42**2 - 4 * math.pi * ri**2}
    for i in range(1, 5):
        expected[f"fibre_{i}"] = math.pi * rf**2
        expected[f"interphase_{i}"] = math.pi * (ri**2 - rf**2)
    areas = dict(zip(model.region_names, model.region_areas))
    assert set(areas) == set(expected)
    for name, value in expected.items():
        assert areas[name] == pytest.approx(value, rel=1e-9), name
    assert {"left", "right", "top", "bottom"} <= set(model.named_edges)
    # fibre, ring and matrix share their circles: 4 straight sides + 2 circles per fibre
    assert len(model.discretise(1e-4, 0.01).curves) == 4 + 2 * 4
    # each interphase grades linearly in the radius: c_SiC = (ri - r) / (ri - rf)
    rng = np.random.default_rng(11)
    for i, c in enumerate(ex.FIBRE_CENTRES, start=1):
        r = rng.uniform(rf + 1e-4, ri - 1e-4, 100)
        t = rng.uniform(0.0, 2 * math.pi, 100)
        pts = np.c_[c[0] + r * np.cos(t), c[1] + r * np.sin(t)]
        assert set(model.regions_of(pts).tolist()) == {model.region_names.index(f"interphase_{i}")}
        np.testing.assert_allclose(model.compositions(pts)[:, 1], (ri - r) / (ri - rf), atol=1e-6)
        np.testing.assert_array_equal(model.compositions(np.array([c], float)), [[0.0, 1.0]])


def _sample_edge(edge: Any, n: int, derivative: bool = False) -> np.ndarray:
    """``(n, 2)`` points (or first derivatives) of a closed edge at n uniform curve parameters."""
    from OCP.BRepAdaptor import BRepAdaptor_Curve
    from OCP.gp import gp_Pnt, gp_Vec

    c = BRepAdaptor_Curve(edge.wrapped)
    us = np.linspace(c.FirstParameter(), c.LastParameter(), n, endpoint=False)
    out = np.empty((n, 2))
    p, v = gp_Pnt(), gp_Vec()
    for i, u in enumerate(us):
        if derivative:
            c.D1(float(u), p, v)
            out[i] = v.X(), v.Y()
        else:
            q = c.Value(float(u))
            out[i] = q.X(), q.Y()
    return out


def test_turbine_blade_coating_and_area() -> None:
    ex = _by_name("turbine_blade")
    model = ex.model
    # the outer profile sampled densely: a polygon independent of the model's own discretisation
    outer = ex.OUTER_PROFILE.edges()[0]
    ring = _sample_edge(outer, 20000)
    exact = shapely.Polygon(ring).area - ex.COOLING_AREA
    assert model.area() == pytest.approx(exact, rel=1e-6)
    assert set(model.region_names) == {"coating", "core"}
    assert {"outer", "interface", "cooling"} <= set(model.named_edges)
    coating = model.region_names.index("coating")
    core = model.region_names.index("core")
    # hot surface: pure YSZ; interface, coating side: pure bond coat; core side: Inconel 718
    # (the sources are polylines within SOURCE_TOLERANCE of the true splines: a point on the true curve
    # is up to that far from its source, which in a 0.5 mm linear grading moves the composition by up
    # to 2 * SOURCE_TOLERANCE / 0.5)
    atol = 4.0 * ex.SOURCE_TOLERANCE / 0.5
    on_outer = ring[::500]
    n = len(on_outer)
    np.testing.assert_allclose(model.compositions(on_outer, np.full(n, coating, np.int64)),
                               [[1.0, 0.0, 0.0]] * n, atol=atol)
    on_inner = _sample_edge(ex.INNER_PROFILE.edges()[0], 40)
    np.testing.assert_allclose(model.compositions(on_inner, np.full(40, coating, np.int64)),
                               [[0.0, 1.0, 0.0]] * 40, atol=atol)
    np.testing.assert_array_equal(model.compositions(on_inner, np.full(40, core, np.int64)),
                                  [[0.0, 0.0, 1.0]] * 40)
    # half-way through the coating (COATING = 0.5 mm): about half YSZ, half bond coat, no Inconel
    t = _sample_edge(outer, 20000, derivative=True)[::500]
    t /= np.linalg.norm(t, axis=1)[:, None]
    mid = on_outer + 0.5 * ex.COATING * np.c_[-t[:, 1], t[:, 0]]
    assert (model.regions_of(mid) == coating).all()
    comp = model.compositions(mid)
    np.testing.assert_array_equal(comp[:, 2], 0.0)
    assert np.all(np.abs(comp[:, 0] - 0.5) < 0.02), comp[:, 0]


def test_vm305_plate_is_the_unit_square() -> None:
    model = _by_name("vm305_plate").model
    assert model.area() == pytest.approx(1.0, rel=1e-12)
    assert model.bounds == pytest.approx((0.0, 0.0, 1.0, 1.0), abs=1e-9)


# --------------------------------------------------------------------------------------------- meshing


def test_example_meshes(example: ModuleType) -> None:
    """Each example meshes with its own options into a conforming mesh that tiles the object."""
    if not hasattr(hc, "mesh"):
        pytest.skip("hetcad.mesh is not available yet")
    meshcheck = pytest.importorskip("meshcheck")
    model = example.model
    # tests/meshcheck.py checks linear elements: take the first option set without 6-node triangles
    label, opts = next((k, v) for k, v in _option_sets(example).items() if v.get("element") != "triangle6")
    mesh = _MESHES.get(_stem(example)) if label == "default" else None
    if mesh is None:
        mesh = hc.mesh(model, **opts)
    assert mesh.n_elements > 0
    assert meshcheck.check_conforming(mesh) == [], label
    assert meshcheck.check_regions(mesh, model) == [], label
    assert meshcheck.check_area(mesh, model, rel=2e-3) == [], label
    # issue #4: minimum angle >= 20 degrees on every shipped example after smoothing
    from meshing.quality import quality_summary

    q = quality_summary(mesh)
    assert q["min_angle"]["min"] >= 20.0, (label, q["min_angle"]["min"])


@pytest.mark.ccx
def test_plate_deck_runs_in_ccx(tmp_path: Path) -> None:
    """The lug plate's deck (realistic mm-tonne-s data: densities ~4e-9) is accepted by ccx unedited."""
    import shutil
    import subprocess

    if shutil.which("ccx") is None:
        pytest.skip("ccx is not on PATH")
    if not (hasattr(hc, "mesh") and hasattr(hc, "write")):
        pytest.skip("hetcad.mesh / hetcad.write are not available yet")
    ex = _by_name("plate_holes_build123d")
    mesh = _MESHES.get("plate_holes_build123d") or hc.mesh(ex.model, **ex.mesh_options)
    deck = hc.write(mesh, tmp_path / "plate.inp", materials=ex.MATERIALS, analysis=ex.analysis)
    run = subprocess.run(["ccx", "-i", deck.stem], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    errors = [line.strip() for line in run.stdout.splitlines() if "ERROR" in line]
    assert run.returncode == 0 and not errors, errors[:5]
    assert (tmp_path / "plate.frd").stat().st_size > 0


def test_quadtree_leaves_tile_every_example(example: ModuleType) -> None:
    """Issue 3: the areas of the Homo quadrants and Homo-C cells sum to the object's (OCCT) area within
    1e-9 relative, before and after balancing, on every shipped example with its own options."""
    from meshing.balance import balanced
    from meshing.quadtree import build_quadtree
    from meshing.tree import QuadrantType

    for name, opts in _option_sets(example).items():
        o = {k: v for k, v in opts.items() if k in ("max_level",)}
        tree = build_quadtree(example.model, opts["resolution"], opts["alpha"], **o)
        for t in (tree, balanced(tree, example.model)):
            homo = t.type == QuadrantType.HOMO
            area = float((t.sides()[homo] ** 2).sum() + t.cell_area.sum())
            assert area == pytest.approx(example.model.area(), rel=1e-9), (_stem(example), name)
