"""CalculiX / Abaqus decks: structure (meshio read-back), ccx runs, a graded heat plate, bad input."""

from __future__ import annotations

import math
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _io_meshes import rectangle_mesh, two_material  # noqa: E402

import hetcad as hc  # noqa: E402
from hetcad.analysis import Analysis, Fixed, Flux, Pressure, Temperature, Traction  # noqa: E402
from hetcad.errors import ExportError  # noqa: E402
from hetcad.io.inp import deck_materials, run_ccx  # noqa: E402

meshio = pytest.importorskip("meshio")
Material = pytest.importorskip("features.materials").Material

needs_ccx = pytest.mark.skipif(shutil.which("ccx") is None, reason="ccx (CalculiX) not on PATH")

MATS = [Material("A", E=1.0, nu=0.3, conductivity=1.0), Material("B", E=8.0, nu=0.3, conductivity=8.0)]
BETA = math.log(8.0)


def _clamped(kind: str = "plane_stress") -> Analysis:
    return Analysis(kind, thickness=0.5, loads=[Fixed("bottom", ux=0.0, uy=0.0), Pressure("top", 0.1)])


# -- structure ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["triangle", "triangle6", "quad"])
def test_meshio_reads_sets_back(tmp_path: Path, kind: str) -> None:
    m = rectangle_mesh(nx=6, ny=3, kind=kind, two_regions=True)
    p = tmp_path / "deck.inp"
    # meshio 5.3 knows CPE6 but not CPS6: plane strain for the quadratic triangles
    akind = "plane_strain" if kind == "triangle6" else "plane_stress"
    hc.write(m, p, materials=MATS, analysis=_clamped(akind), material_mode="bins", bin_width=0.2)
    r = meshio.read(p)
    assert sum(len(c.data) for c in r.cells) == m.n_elements
    assert r.points.shape[0] == m.n_nodes
    sets = {k: sum(len(x) for x in v) for k, v in r.cell_sets.items()}
    assert sets["WEST"] == int(np.sum(m.element_region == 0))
    assert sets["EAST"] == int(np.sum(m.element_region == 1))
    assert sets["EALL"] == m.n_elements
    bins = {k: v for k, v in sets.items() if k.startswith("BIN")}
    assert sum(bins.values()) == m.n_elements and len(bins) >= 2
    for name, ids in m.node_sets.items():
        assert len(r.point_sets[name.upper()]) == len(ids)
    text = p.read_text()
    for name, rows in m.edge_sets.items():
        block = text.split(f"*SURFACE, NAME={name.upper()}, TYPE=ELEMENT\n")[1].split("*")[0]
        assert len(block.strip().splitlines()) == rows.shape[0]


def test_names_never_collide(tmp_path: Path) -> None:
    """Regions named like material sets or like each other (after upper-casing) get distinct ELSETs."""
    import dataclasses

    m = rectangle_mesh(nx=4, ny=2, two_regions=True)
    m = dataclasses.replace(m, region_names=("M1", "m1"))
    p = tmp_path / "n.inp"
    hc.write(m, p, materials=MATS, kind="plane_stress")
    r = meshio.read(p)
    sets = {k: sum(len(x) for x in v) for k, v in r.cell_sets.items()}
    assert sets["M1_2"] == int(np.sum(m.element_region == 0))
    assert sets["M1_3"] == int(np.sum(m.element_region == 1))
    mats = [k for k in sets if k.startswith("M") and "_" not in k]
    assert sum(sets[k] for k in mats) == m.n_elements  # material sets partition the elements


def test_element_types_by_analysis(tmp_path: Path) -> None:
    expect = {
        ("plane_stress", "triangle"): "CPS3", ("plane_strain", "triangle6"): "CPE6",
        ("axisymmetric", "quad"): "CAX4", ("heat", "triangle"): "CPS3", ("plane_strain", "quad"): "CPE4",
        ("axisymmetric", "triangle6"): "CAX6",
    }
    for (akind, ekind), etype in expect.items():
        m = rectangle_mesh(nx=2, ny=2, kind=ekind)
        p = tmp_path / f"{akind}_{ekind}.inp"
        hc.write(m, p, materials=MATS, kind=akind)
        assert f"*ELEMENT, TYPE={etype}, ELSET=EALL" in p.read_text()
    m = rectangle_mesh(nx=2, ny=2, kind="triangle6")
    hc.write(m, tmp_path / "abq.inp", materials=MATS, kind="heat", heat_elements="abaqus")
    assert "TYPE=DC2D6" in (tmp_path / "abq.inp").read_text()


def test_coordinates_exact_and_deterministic(tmp_path: Path) -> None:
    m = rectangle_mesh(W=math.pi, H=1e-3 * math.e, nx=5, ny=3, kind="triangle")
    a, b = tmp_path / "a.inp", tmp_path / "b.inp"
    hc.write(m, a, materials=MATS, analysis=_clamped())
    hc.write(m, b, materials=MATS, analysis=_clamped())
    assert a.read_bytes() == b.read_bytes()
    lines = a.read_text().split("*NODE, NSET=NALL\n")[1].split("*")[0].splitlines()
    fields = [[v.strip() for v in ln.split(",")[1:]] for ln in lines]
    assert max(len(v) for row in fields for v in row) <= 20  # ccx reads at most 20 characters a field
    back = np.array([[float(v) for v in row] for row in fields])
    short = np.vectorize(lambda x: len(repr(float(x))) <= 20)(m.points)
    assert np.array_equal(back[short], m.points[short])  # repr-exact where the shortest repr fits
    np.testing.assert_allclose(back, m.points, rtol=1e-12, atol=0)  # 13 significant digits elsewhere


def test_material_modes(tmp_path: Path) -> None:
    m = rectangle_mesh(nx=10, ny=2, kind="triangle")
    el, _ = deck_materials(m, MATS, "plane_strain", "element")
    # every column of the structured mesh has its own mean composition; the two triangles of a cell differ
    assert len(el) == len({tuple(r) for r in np.round(m.element_composition, 15)})
    for d in el:  # Voigt E of the group = E of the mean composition of its elements
        assert d.properties["E"] == pytest.approx(1.0 + 7.0 * m.element_composition[d.elements, 1].mean())
    bins, _ = deck_materials(m, MATS, "plane_strain", "bins", bin_width=0.1)
    w = 0.1 / math.sqrt(2)
    assert len(bins) == len(np.unique(np.floor(m.element_composition / w), axis=0))
    for d in bins:
        c = m.element_composition[d.elements]
        assert np.linalg.norm(c.max(axis=0) - c.min(axis=0)) <= 0.1 + 1e-12
    uni = rectangle_mesh(nx=3, ny=3, composition=lambda p: np.tile([0.25, 0.75], (len(p), 1)))
    one, _ = deck_materials(uni, MATS, "plane_stress", "element")
    assert len(one) == 1 and one[0].properties["E"] == pytest.approx(0.25 + 6.0)
    g, carrier = deck_materials(m, MATS, "plane_strain", "graded", table_points=5)
    assert len(g) == 1 and np.allclose(carrier, m.node_composition[:, 1])
    assert np.allclose(g[0].table[:, 0], 1.0 + 7.0 * np.linspace(0, 1, 5))
    p = tmp_path / "g.inp"
    hc.write(m, p, materials=MATS, analysis=_clamped("plane_strain"), material_mode="graded")
    assert "*INITIAL CONDITIONS, TYPE=TEMPERATURE" in p.read_text()
    # a mapping works as well as a sequence, and the order of a sequence may be permuted
    a, _ = deck_materials(m, {"B": MATS[1], "A": MATS[0]}, "plane_strain", "element")
    b, _ = deck_materials(m, MATS[::-1], "plane_strain", "element")
    assert [d.properties for d in a] == [d.properties for d in el] == [d.properties for d in b]


# -- bad input ------------------------------------------------------------------------------------------
def _no_leftovers(directory: Path, expected: set[str]) -> None:
    assert {p.name for p in directory.iterdir()} == expected


def test_unknown_extension(tmp_path: Path) -> None:
    m = rectangle_mesh(nx=2, ny=2)
    with pytest.raises(ExportError, match=r"unknown file extension '\.xyz'.*\.inp.*\.msh.*\.vtu"):
        hc.write(m, tmp_path / "mesh.xyz")
    _no_leftovers(tmp_path, set())


def test_unwritable_and_missing_directory(tmp_path: Path) -> None:
    m = rectangle_mesh(nx=2, ny=2)
    missing = tmp_path / "nope" / "deck.inp"
    with pytest.raises(ExportError, match="does not exist"):
        hc.write(m, missing, materials=MATS)
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ExportError, match="is not a directory"):
        hc.write(m, tmp_path / "afile" / "deck.inp", materials=MATS)
    (tmp_path / "dir.inp").mkdir()
    with pytest.raises(ExportError, match="is a directory"):
        hc.write(m, tmp_path / "dir.inp", materials=MATS)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):  # running as root: permissions are not enforced
            pytest.skip("directory permissions are not enforced for this user")
        with pytest.raises(ExportError, match=r"ro.*not writable"):
            hc.write(m, ro / "deck.inp", materials=MATS)
        _no_leftovers(ro, set())
    finally:
        ro.chmod(0o700)


def test_unknown_edge_and_missing_materials_leave_no_file(tmp_path: Path) -> None:
    m = rectangle_mesh(nx=2, ny=2)
    p = tmp_path / "deck.inp"
    p.write_text("old content\n")
    bad = Analysis("plane_stress", loads=[Fixed("bottom", uy=0.0), Pressure("lid", 1.0)])
    with pytest.raises(ExportError, match=r"Pressure\('lid'\).*known: bottom, left, right, top"):
        hc.write(m, p, materials=MATS, analysis=bad)
    with pytest.raises(ExportError, match=r"Fixed\('hole'\).*no edge or node set 'hole'"):
        hc.write(m, p, materials=MATS, analysis=Analysis(loads=[Fixed("hole", ux=0.0)]))
    with pytest.raises(ExportError, match="needs materials.*A, B"):
        hc.write(m, p, analysis=_clamped())
    with pytest.raises(ExportError, match="cannot be used for a heat analysis"):
        hc.write(m, p, materials=MATS, material_mode="graded",
                 analysis=Analysis("heat", loads=[Temperature("left", 0.0)]))
    with pytest.raises(ExportError, match="material names"):
        hc.write(m, p, materials=[MATS[0], Material("C", E=2.0, nu=0.2)], analysis=_clamped())
    assert p.read_text() == "old content\n"
    _no_leftovers(tmp_path, {"deck.inp"})


def test_analysis_validation() -> None:
    with pytest.raises(ExportError, match="kind must be one of"):
        Analysis("dynamic")
    with pytest.raises(ExportError, match="Temperature is not a load of a mechanical"):
        Analysis("plane_stress", loads=[Temperature("left", 1.0)])
    with pytest.raises(ExportError, match="neither ux nor uy"):
        Fixed("left")
    with pytest.raises(ExportError, match="finite"):
        Pressure("top", float("nan"))
    with pytest.raises(ExportError, match="use Pressure"):
        Analysis("axisymmetric", loads=[Traction("top", 0.0, 1.0)])


# -- ccx --------------------------------------------------------------------------------------------------
@pytest.mark.ccx
@needs_ccx
@pytest.mark.parametrize("akind,ekind", [("plane_stress", "triangle"), ("plane_strain", "triangle6"),
                                         ("axisymmetric", "quad"), ("plane_stress", "quad")])
def test_ccx_runs_mechanical(tmp_path: Path, akind: str, ekind: str) -> None:
    m = rectangle_mesh(W=2.0, H=1.0, nx=6, ny=3, kind=ekind, two_regions=True)
    p = tmp_path / "mech.inp"
    hc.write(m, p, materials=MATS, analysis=_clamped(akind), ip_output=True)
    r = run_ccx(p, tmp_path / "run", n_nodes=m.n_nodes)
    assert np.isfinite(r.displacement).all() and np.isfinite(r.stress).all()
    assert np.abs(r.displacement[:, 1]).max() > 0.0
    assert np.all(r.displacement[m.node_sets["top"], 1] < 0.0)  # pushed down by the pressure
    assert np.allclose(r.displacement[m.node_sets["bottom"]], 0.0)
    assert np.allclose(r.coordinates[:, :2], m.points, rtol=1e-5, atol=1e-9)  # ccx read the coordinates
    assert r.ip_stress is not None and set(np.unique(r.ip_element)) == set(range(m.n_elements))


@pytest.mark.ccx
@needs_ccx
@pytest.mark.parametrize("ekind", ["triangle", "triangle6"])
def test_ccx_traction_equals_pressure(tmp_path: Path, ekind: str) -> None:
    m = rectangle_mesh(W=2.0, H=1.0, nx=4, ny=2, kind=ekind)
    fix = Fixed("bottom", ux=0.0, uy=0.0)
    for name, load in (("p", Pressure("top", 0.3)), ("t", Traction("top", 0.0, -0.3))):
        hc.write(m, tmp_path / f"{name}.inp", materials=MATS,
                 analysis=Analysis("plane_stress", thickness=0.25, loads=[fix, load]))
    up = run_ccx(tmp_path / "p.inp", n_nodes=m.n_nodes).displacement
    ut = run_ccx(tmp_path / "t.inp", n_nodes=m.n_nodes).displacement
    assert np.allclose(up, ut, rtol=1e-6, atol=1e-12 * np.abs(up).max())


def test_traction_on_interface_counted_once(tmp_path: Path) -> None:
    """Equivalent nodal forces of a traction sum to t * length * thickness, also on an edge set that lists
    its edges from both sides (an interface)."""
    for kind in ("triangle", "triangle6"):
        m = rectangle_mesh(W=2.0, H=1.5, nx=4, ny=3, kind=kind, two_regions=True)
        an = Analysis("plane_stress", thickness=0.5, loads=[Fixed("bottom", ux=0.0, uy=0.0),
                                                            Traction("interface", 0.2, -0.4),
                                                            Traction("top", 1.0, 0.0)])
        p = tmp_path / f"{kind}.inp"
        hc.write(m, p, materials=MATS, analysis=an)
        block = p.read_text().split("*CLOAD\n")[1].split("*")[0].splitlines()
        f = np.zeros(2)
        for ln in block:
            node, dof, val = ln.split(",")
            f[int(dof) - 1] += float(val)
        assert f == pytest.approx([0.2 * 1.5 * 0.5 + 1.0 * 2.0 * 0.5, -0.4 * 1.5 * 0.5])


@pytest.mark.ccx
@needs_ccx
def test_ccx_graded_heat_plate(tmp_path: Path) -> None:
    """k(x) = exp(beta x) (Voigt mix of k = 1 and 8 with c_B = (e^{beta x} - 1)/7), T(0) = 10, T(W) = 50."""
    W, T0, TW = 1.0, 10.0, 50.0
    m = rectangle_mesh(W=W, H=0.2, nx=40, ny=2, kind="triangle")
    an = Analysis("heat", loads=[Temperature("left", T0), Temperature("right", TW)])
    p = tmp_path / "heat.inp"
    hc.write(m, p, materials=MATS, analysis=an, material_mode="element")
    r = run_ccx(p, n_nodes=m.n_nodes)
    x = m.points[:, 0]
    exact = T0 + (TW - T0) * (1.0 - np.exp(-BETA * x)) / (1.0 - np.exp(-BETA * W))
    assert np.isfinite(r.temperature).all()
    assert np.max(np.abs(r.temperature - exact) / exact) < 0.01
    assert np.isfinite(r.heat_flux).all()
    # the flux is uniform: q = -k dT/dx = -(TW - T0) beta / (1 - exp(-beta W))
    q = -(TW - T0) * BETA / (1.0 - math.exp(-BETA * W))
    assert np.median(r.heat_flux[:, 0]) == pytest.approx(q, rel=0.02)


@pytest.mark.ccx
@needs_ccx
def test_ccx_heat_flux_load(tmp_path: Path) -> None:
    """Uniform k = 2, T = 0 on the left, flux q = 3 into the right edge: T(x) = q x / k."""
    m = rectangle_mesh(W=1.0, H=0.5, nx=4, ny=2, kind="quad",
                       composition=two_material(lambda p: np.full(len(p), 1.0 / 7.0)))
    an = Analysis("heat", thickness=2.0, loads=[Temperature("left", 0.0), Flux("right", 3.0)])
    p = tmp_path / "flux.inp"
    hc.write(m, p, materials=MATS, analysis=an)
    r = run_ccx(p, n_nodes=m.n_nodes)
    assert np.allclose(r.temperature, 3.0 * m.points[:, 0] / 2.0, rtol=1e-6, atol=1e-9)


@pytest.mark.ccx
@needs_ccx
def test_run_ccx_reports_errors(tmp_path: Path) -> None:
    p = tmp_path / "broken.inp"
    p.write_text("*NODE\n1, 0, 0\n*ELEMENT, TYPE=NOPE\n1, 1\n*STEP\n*STATIC\n*END STEP\n")
    with pytest.raises(ExportError, match="ccx failed"):
        run_ccx(p)


@pytest.mark.ccx
@needs_ccx
@pytest.mark.parametrize("akind,ekind,factor", [
    ("plane_stress", "triangle", 1.0),          # sigma_yy = E eps
    ("plane_stress", "quad", 1.0),
    ("plane_strain", "quad", 1.0 / (1 - 0.09)),  # sigma_xx = 0, eps_zz = 0
    ("axisymmetric", "triangle6", 1.0),        # free radial surface: uniaxial bar
    ("axisymmetric", "quad", 1.0),
])
def test_ccx_uniaxial_exact(tmp_path: Path, akind: str, ekind: str, factor: float) -> None:
    """Uniform material (c_B = 3/7, Voigt E = 4): stretch eps = 0.01, lateral faces free."""
    m = rectangle_mesh(W=1.0, H=2.0, nx=3, ny=4, kind=ekind,
                       composition=two_material(lambda p: np.full(len(p), 3.0 / 7.0)))
    an = Analysis(akind, thickness=0.3, loads=[Fixed("bottom", uy=0.0), Fixed("top", uy=0.02),
                                               Fixed("left", ux=0.0)])
    p = tmp_path / "bar.inp"
    hc.write(m, p, materials=MATS, analysis=an)
    r = run_ccx(p, n_nodes=m.n_nodes)
    # ccx solves the 2D elements as expanded 3D ones: exact to ~4e-5 (measured), not to round-off
    assert np.allclose(r.stress[:, 1], 4.0 * 0.01 * factor, rtol=2e-4)
    assert np.abs(r.stress[:, 0]).max() < 1e-5
    nu_eff = 0.3 / 0.7 if akind == "plane_strain" else 0.3
    assert np.allclose(r.displacement[:, 0], -nu_eff * 0.01 * m.points[:, 0], atol=1e-6)
