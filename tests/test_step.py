"""STEP with per-face names and colours + JSON sidecar; hetcad.load round trip (features.step,
features.sidecar, hetcad.io.step, hetcad.load)."""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np
import pytest

import hetcad as hc
from hetcad.errors import ExportError

build123d = pytest.importorskip("build123d")


def _model():
    import build123d as bd

    from features.functions import Graded, Uniform
    from features.hft import Feature, Union
    from features.laws import Exponential, Quadratic
    from features.materials import Material
    from features.sources import Source

    sq = bd.Rectangle(4, 3, align=(bd.Align.MIN, bd.Align.MIN))
    disk = bd.Pos(1.3, 1.4) * bd.Circle(0.7)
    face = sq.faces()[0]
    left = [e for e in face.edges() if abs(e.center().X) < 1e-9][0]
    right = [e for e in face.edges() if abs(e.center().X - 4) < 1e-9][0]
    mats = [
        Material("steel", E=210e3, nu=0.3, color=(0.6, 0.6, 0.7)),
        Material("ceramic", E=380e3, nu=0.25, color=(0.9, 0.8, 0.2)),
    ]
    graded = Graded([Source(left, (1, 0), law=Exponential(1.7)), Source(right, (0, 1))], law=Quadratic())
    plate = Feature(sq, graded, "plate", edges={"left": left, "right": right})
    inclusion = Feature(disk, Uniform((0.2, 0.8)), "inclusion", edges={"rim": disk.edges()[0]})
    return Union(plate, inclusion).evaluate(mats, name="plate_with_inclusion")


@pytest.fixture(scope="module")
def model():
    return _model()


@pytest.fixture(scope="module")
def written(model, tmp_path_factory):
    d = tmp_path_factory.mktemp("step")
    path = d / "part.step"
    hc.write_step(model, path)
    return path


def test_writes_the_pair(written: Path) -> None:
    side = Path(str(written) + ".json")
    assert written.read_bytes().startswith(b"ISO-10303-21;")
    doc = json.loads(side.read_text())
    assert doc["format"] == "hetcad-sidecar" and doc["version"] == 1
    assert doc["step_file"] == "part.step"
    assert doc["step_sha256"] == hashlib.sha256(written.read_bytes()).hexdigest()
    assert [r["name"] for r in doc["regions"]] == ["plate", "inclusion"]
    assert [e["name"] for e in doc["named_edges"]] == ["left", "right", "rim"]


def test_ocp_reader_finds_one_named_coloured_face_per_region(model, written: Path) -> None:
    from features.step import read_step_faces

    faces = read_step_faces(written)
    assert [f.name for f in faces] == list(model.region_names)
    c0 = np.array(model.materials[0].color)
    c1 = np.array(model.materials[1].color)
    # the inclusion is uniform (0.2, 0.8): its colour is exactly that mix of the material colours
    np.testing.assert_allclose(faces[1].color, 0.2 * c0 + 0.8 * c1, atol=1e-6)
    # the plate's colour is the mix by its mean composition: on the segment c0-c1, at t = mean c_1
    col = np.array(faces[0].color)
    t = (col - c0) @ (c1 - c0) / ((c1 - c0) @ (c1 - c0))
    np.testing.assert_allclose(col, c0 + t * (c1 - c0), atol=1e-6)
    rng = np.random.default_rng(1)
    pts = rng.uniform((0, 0), (4, 3), (40000, 2))
    inside = model.regions_of(pts) == 0
    mc = model.compositions(pts[inside], np.zeros(int(inside.sum()), dtype=np.int64))[:, 1].mean()
    assert abs(t - mc) < 0.01


def test_shared_edge_survives(written: Path) -> None:
    from features.step import read_step_faces, unique_edges

    faces = [f.face for f in read_step_faces(written)]
    per_face = [len(unique_edges([f])) for f in faces]
    assert per_face == [5, 1]  # plate: 4 sides + the hole; inclusion: its rim
    assert len(unique_edges(faces)) == 5  # the rim is ONE edge shared by both faces
    rim = unique_edges([faces[1]])[0]
    assert any(rim.IsSame(e) for e in unique_edges([faces[0]]))


def test_gmsh_imports_the_same_number_of_surfaces(written: Path) -> None:
    gmsh = pytest.importorskip("gmsh")
    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("step")
        gmsh.model.occ.importShapes(str(written))
        gmsh.model.occ.synchronize()
        assert len(gmsh.model.getEntities(2)) == 2
        assert len(gmsh.model.getEntities(1)) == 5
    finally:
        gmsh.finalize()


def test_load_round_trip(model, written: Path) -> None:
    m2 = hc.load(written)
    assert m2.region_names == model.region_names
    assert m2.material_names == model.material_names
    assert tuple(m.to_dict() for m in m2.materials) == tuple(m.to_dict() for m in model.materials)
    np.testing.assert_allclose(m2.area(), model.area(), rtol=1e-9)
    np.testing.assert_allclose(m2.region_areas, model.region_areas, rtol=1e-9)
    rng = np.random.default_rng(7)
    pts = rng.uniform((0, 0), (4, 3), (20000, 2))
    reg = model.regions_of(pts)
    assert np.array_equal(m2.regions_of(pts), reg)
    c1 = model.compositions(pts, reg)
    c2 = m2.compositions(pts, reg)
    assert np.max(np.abs(c1 - c2)) <= 1e-12
    # the sidecar path loads the same model
    m3 = hc.load(str(written) + ".json")
    assert np.max(np.abs(m3.compositions(pts, reg) - c1)) <= 1e-12


def _curve_points(m, name: str) -> list[np.ndarray]:
    disc = m.discretise(1e-4 * m.tolerances.size, m.tolerances.size / 8)
    return [disc.curves[c].points for c in m.named_edges[name]]


def test_load_keeps_named_edges(model, written: Path) -> None:
    m2 = hc.load(written)
    assert sorted(m2.named_edges) == sorted(model.named_edges) == ["left", "right", "rim"]
    for name in model.named_edges:
        a = _curve_points(model, name)
        b = _curve_points(m2, name)
        assert len(a) == len(b) == 1
        pa, pb = a[0], b[0]
        # the same curve: every point of one lies on the other (projection distance)
        ids = np.full(len(pa), m2.named_edges[name][0], dtype=np.int64)
        assert np.max(np.linalg.norm(m2.project(pa, ids) - pa, axis=1)) < 1e-9
        ids = np.full(len(pb), model.named_edges[name][0], dtype=np.int64)
        assert np.max(np.linalg.norm(model.project(pb, ids) - pb, axis=1)) < 1e-9
        # same regions on either side (as a set: the edge direction may differ)
        ea = model.edge_regions[model.named_edges[name][0]]
        eb = m2.edge_regions[m2.named_edges[name][0]]
        assert sorted(ea) == sorted(eb)


def test_same_model_gives_byte_identical_files(model, written: Path, tmp_path: Path) -> None:
    time.sleep(1.1)  # the header time stamp must not depend on the clock
    again = tmp_path / "part.step"
    hc.write_step(_model(), again)
    assert again.read_bytes() == written.read_bytes()
    assert Path(str(again) + ".json").read_bytes() == Path(str(written) + ".json").read_bytes()


def test_registry_writes_step_and_stp(model, tmp_path: Path) -> None:
    p = tmp_path / "Part.STP"
    hc.write(model, p)
    assert p.is_file() and Path(str(p) + ".json").is_file()
    assert hc.load(p).region_names == model.region_names


def test_metadata_on_ocp8(written: Path) -> None:
    from OCP.STEPCAFControl import STEPCAFControl_Writer

    text = written.read_text()
    if hasattr(STEPCAFControl_Writer(), "SetMetadataMode"):
        assert "'hetcad_sidecar','part.step.json'" in text.replace(" ", "")
    else:
        assert "hetcad_sidecar" not in text


def test_step_needs_the_model(model, tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="needs the heterogeneous object"):
        hc.write_step(object(), tmp_path / "x.step")
    assert list(tmp_path.iterdir()) == []


def test_callable_law_cannot_be_stored_and_nothing_is_left(tmp_path: Path) -> None:
    import build123d as bd

    from features.functions import Graded
    from features.hft import Feature
    from features.laws import Callable
    from features.materials import Material
    from features.sources import Source

    mats = [Material("a", E=1.0, nu=0.3), Material("b", E=2.0, nu=0.3)]
    g = Graded([Source((0.0, 0.0), (1, 0)), Source((1.0, 1.0), (0, 1))], law=Callable(lambda t: t, "mine"))
    a = Feature(bd.Rectangle(1, 1, align=(bd.Align.MIN, bd.Align.MIN)), g, "a")
    b = Feature(bd.Pos(1, 0) * bd.Rectangle(1, 1, align=(bd.Align.MIN, bd.Align.MIN)), g, "b")
    m = (a | b).evaluate(mats)
    target = tmp_path / "c.step"
    with pytest.raises(ExportError, match="cannot be stored without code"):
        hc.write_step(m, target)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_byte_identical_across_processes(written: Path, tmp_path: Path) -> None:
    """No dependence on object ids, hashes or the clock: another interpreter writes the same bytes."""
    import subprocess
    import sys

    code = (
        "import sys; sys.path.insert(0, %r)\n"
        "import hetcad as hc, test_step\n"
        "hc.write_step(test_step._model(), %r)\n" % (str(Path(__file__).parent), str(tmp_path / "part.step"))
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, timeout=300)
    assert (tmp_path / "part.step").read_bytes() == written.read_bytes()
    assert (tmp_path / "part.step.json").read_bytes() == Path(str(written) + ".json").read_bytes()


def test_registry_with_a_mesh_and_model(model, tmp_path: Path) -> None:
    p = tmp_path / "m.step"
    hc.write(object(), p, model=model)  # the mesh is not needed: the STEP file describes the model
    assert hc.load(p).n_regions == model.n_regions


EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.mark.parametrize("name", ["paper_h2", "fibre_cell", "turbine_blade"])
def test_examples_round_trip(name: str, tmp_path: Path) -> None:
    """Curved edges, holes, many regions and interface edges survive STEP + sidecar exactly."""
    import importlib.util

    path = EXAMPLES / f"{name}.py"
    if not path.is_file():
        pytest.skip(f"{path} not present")
    spec = importlib.util.spec_from_file_location(f"_example_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    m = mod.model
    hc.write_step(m, tmp_path / f"{name}.step")
    m2 = hc.load(tmp_path / f"{name}.step")
    assert m2.region_names == m.region_names
    assert {k: len(v) for k, v in m2.named_edges.items()} == {k: len(v) for k, v in m.named_edges.items()}
    x0, y0, x1, y1 = m.bounds
    pts = np.random.default_rng(3).uniform((x0, y0), (x1, y1), (5000, 2))
    reg = m.regions_of(pts)
    assert np.array_equal(m2.regions_of(pts), reg)
    inside = reg >= 0
    diff = np.abs(m.compositions(pts[inside], reg[inside]) - m2.compositions(pts[inside], reg[inside]))
    assert diff.max() <= 1e-12


def test_loaded_model_meshes_like_the_original(model, written: Path) -> None:
    from hetcad.pipeline import mesh_model

    a = mesh_model(model, 5, 0.1).mesh
    b = mesh_model(hc.load(written), 5, 0.1).mesh
    assert a.points.shape == b.points.shape
    assert np.max(np.abs(a.points - b.points)) <= 1e-9 * model.tolerances.size
