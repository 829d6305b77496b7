"""Gmsh .msh 4.1 and VTK .vtu: read back by meshio and gmsh, byte-identical rewrites, registry."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _io_meshes import rectangle_mesh  # noqa: E402

import hetcad as hc  # noqa: E402
import hetcad.io as hio  # noqa: E402
from hetcad.errors import ExportError  # noqa: E402
from hetcad.io.vtu import min_angles  # noqa: E402

meshio = pytest.importorskip("meshio")

KINDS = ["triangle", "triangle6", "quad"]
LINE = {"triangle": "line", "triangle6": "line3", "quad": "line"}


@pytest.mark.parametrize("kind", KINDS)
def test_msh_meshio_read_back(tmp_path: Path, kind: str) -> None:
    m = rectangle_mesh(nx=5, ny=3, kind=kind, two_regions=True)
    p = tmp_path / "m.msh"
    hc.write(m, p)
    assert p.read_text().startswith("$MeshFormat\n4.1 0 8\n")
    r = meshio.read(p)
    assert r.points.shape == (m.n_nodes, 3)
    assert np.array_equal(r.points[:, :2], m.points)
    surf = [(c, d) for c, d in zip(r.cells, r.cell_data["gmsh:physical"]) if c.type == kind]
    assert sum(len(c.data) for c, _ in surf) == m.n_elements
    for r_i, name in enumerate(m.region_names):
        tag = r.field_data[name]
        assert tuple(tag) == (r_i + 1, 2)
        assert sum(int(np.sum(d == tag[0])) for _, d in surf) == int(np.sum(m.element_region == r_i))
    lines = [(c, d) for c, d in zip(r.cells, r.cell_data["gmsh:physical"]) if c.type == LINE[kind]]
    for name, rows in m.edge_sets.items():
        tag = r.field_data[name]
        assert tag[1] == 1
        assert sum(int(np.sum(d == tag[0])) for _, d in lines) == rows.shape[0]
    for j, mat in enumerate(m.material_names):
        assert np.array_equal(r.point_data[f"composition_{mat}"], m.node_composition[:, j])


@pytest.mark.parametrize("kind", ["triangle", "triangle6"])
def test_msh_gmsh_opens(tmp_path: Path, kind: str) -> None:
    gmsh = pytest.importorskip("gmsh")
    m = rectangle_mesh(nx=4, ny=2, kind=kind, two_regions=True)
    p = tmp_path / "m.msh"
    hc.write(m, p)
    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(str(p))
        groups = gmsh.model.getPhysicalGroups()
        names = {gmsh.model.getPhysicalName(d, t): d for d, t in groups}
        tags, _, _ = gmsh.model.mesh.getNodes()
        etypes, etags, _ = gmsh.model.mesh.getElements(2)
        views = gmsh.view.getTags()
    finally:
        gmsh.finalize()
    assert names == {"west": 2, "east": 2, "left": 1, "right": 1, "bottom": 1, "top": 1, "interface": 1}
    assert len(tags) == m.n_nodes
    assert sum(len(t) for t in etags) == m.n_elements
    assert len(views) == m.n_materials


@pytest.mark.parametrize("kind", KINDS)
def test_msh_interface_edges_once(tmp_path: Path, kind: str) -> None:
    """The interface edge set lists each edge from both sides; .msh has one line element per edge."""
    m = rectangle_mesh(nx=4, ny=3, kind=kind, two_regions=True)
    assert m.edge_sets["interface"].shape[0] == 6
    hc.write(m, tmp_path / "m.msh")
    r = meshio.read(tmp_path / "m.msh")
    tag = r.field_data["interface"][0]
    lines = [(c, d) for c, d in zip(r.cells, r.cell_data["gmsh:physical"]) if c.type == LINE[kind]]
    conn = np.concatenate([c.data[d == tag] for c, d in lines])
    assert conn.shape[0] == 3
    assert np.allclose(r.points[conn[:, :2].ravel(), 0], 0.5)


@pytest.mark.parametrize("kind", KINDS)
def test_vtu_read_back(tmp_path: Path, kind: str) -> None:
    m = rectangle_mesh(nx=5, ny=3, kind=kind, two_regions=True)
    p = tmp_path / "m.vtu"
    hc.write(m, p)
    r = meshio.read(p)
    assert np.array_equal(r.points[:, :2], m.points)
    assert sum(len(c.data) for c in r.cells) == m.n_elements and r.cells[0].type == kind
    assert np.array_equal(r.point_data["composition"], m.node_composition)
    assert np.array_equal(r.point_data["composition_B"], m.node_composition[:, 1])
    assert np.array_equal(np.concatenate(r.cell_data["region"]), m.element_region)
    ang = np.concatenate(r.cell_data["min_angle"])
    assert np.allclose(ang, 90.0 if kind == "quad" else np.degrees(np.arctan2(1 / 5, 1 / 3)))
    assert np.array_equal(np.concatenate(r.cell_data["dominant_material"]),
                          np.argmax(m.element_composition, axis=1))
    assert set(np.unique(np.concatenate(r.cell_data["material_id"]))) == set(
        range(len(np.unique(np.concatenate(r.cell_data["material_id"])))))


def test_vtu_material_id_matches_deck(tmp_path: Path) -> None:
    Material = pytest.importorskip("features.materials").Material
    from hetcad.io.inp import deck_materials

    mats = [Material("A", E=1.0, nu=0.3), Material("B", E=8.0, nu=0.3)]
    m = rectangle_mesh(nx=6, ny=2)
    hc.write(m, tmp_path / "m.vtu", materials=mats, material_mode="bins", bin_width=0.2)
    ids = np.concatenate(meshio.read(tmp_path / "m.vtu").cell_data["material_id"])
    dm, _ = deck_materials(m, mats, "plane_stress", "bins", bin_width=0.2)
    for i, d in enumerate(dm):
        assert np.all(ids[d.elements] == i)


def test_min_angles_reference() -> None:
    m = rectangle_mesh(W=2.0, H=1.0, nx=1, ny=1)
    assert np.allclose(min_angles(m), np.degrees(np.arctan(0.5)))


@pytest.mark.parametrize("ext", [".msh", ".vtu", ".inp"])
def test_deterministic_bytes(tmp_path: Path, ext: str) -> None:
    m = rectangle_mesh(nx=7, ny=3, kind="triangle6", two_regions=True)
    a, b = tmp_path / f"a{ext}", tmp_path / f"b{ext}"
    hc.write(m, a)
    hc.write(m, b)
    assert a.read_bytes() == b.read_bytes()


def test_registry(tmp_path: Path) -> None:
    exts = [f.extension for f in hc.formats()]
    assert {".inp", ".msh", ".vtu"} <= set(exts) and exts == sorted(exts)
    calls = []

    def writer(mesh, path, *, materials=None, analysis=None, **options):
        with hio.atomic_open(path) as fh:
            fh.write(f"{mesh.n_nodes} {options}\n")
        calls.append(path)

    hio.register("TXT", writer, "node count")
    m = rectangle_mesh(nx=2, ny=2)
    out = hc.write(m, tmp_path / "Mesh.TxT", flag=1)
    assert out.read_text() == "9 {'flag': 1}\n" and len(calls) == 1
    assert ".txt" in [f.extension for f in hc.formats()]
    # a failing writer leaves no file behind, and an existing file untouched
    def failing(mesh, path, **kw):
        with hio.atomic_open(path) as fh:
            fh.write("partial")
            raise ExportError("boom")

    hio.register(".bad", failing, "always fails")
    (tmp_path / "x.bad").write_text("keep")
    with pytest.raises(ExportError, match="boom"):
        hc.write(m, tmp_path / "x.bad")
    with pytest.raises(ExportError, match="boom"):
        hc.write(m, tmp_path / "y.bad")
    assert (tmp_path / "x.bad").read_text() == "keep" and not (tmp_path / "y.bad").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["Mesh.TxT", "x.bad"]
    with pytest.raises(ExportError, match="unknown options"):
        hc.write(m, tmp_path / "z.msh", colour="red")
    assert not (tmp_path / "z.msh").exists()


def test_write_all_checks_every_extension_first(tmp_path: Path) -> None:
    """write_all writes each format in order, and an unknown extension is refused before any file is
    written (nothing half done)."""
    m = rectangle_mesh(nx=3, ny=2)
    paths = hc.write_all(m, tmp_path / "new", "part", (".vtu", ".msh"))
    assert [p.name for p in paths] == ["part.vtu", "part.msh"]
    assert all(p.stat().st_size > 0 for p in paths)
    with pytest.raises(ExportError, match=".xyz"):
        hc.write_all(m, tmp_path / "other", "part", (".vtu", ".xyz"))
    assert not (tmp_path / "other").exists()
