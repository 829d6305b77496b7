"""VM305 (ANSYS verification manual): graded plate in plane strain, sigma_yy within 1 % of exact.

Exact: sigma_yy(x) = E(x) 0.2 / (1 - nu^2), E(x) = exp(ln 8 x): 0.2198, 0.6216, 1.7582 at x = 0, 0.5, 1.
Per material mode, the structured meshes below are the coarsest (in steps tried) that reach 1 %
(measured: graded 8 x 1 columns of 6-node triangles = 16 elements, max error 0.54 %; element mode 120 x 1
cells of 3-node triangles = 240 elements, 0.73 %; bins of width 0.002, same mesh, 0.73 %).
``test_vm305_real_mesh`` solves the example ``examples/vm305_plate.py``: the build123d plate meshed by the
material quadtree (graded: 1240 six-node triangles, element / bins: 16384 quads).
"""

from __future__ import annotations

import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _io_meshes import rectangle_mesh  # noqa: E402

import hetcad as hc  # noqa: E402

pytestmark = [pytest.mark.ccx,
              pytest.mark.skipif(shutil.which("ccx") is None, reason="ccx (CalculiX) not on PATH")]

Material = pytest.importorskip("features.materials").Material
MATS = [Material("A", E=1.0, nu=0.3), Material("B", E=8.0, nu=0.3)]
X = (0.0, 0.5, 1.0)
EXACT = np.array([0.2 / (1 - 0.09) * math.exp(math.log(8.0) * x) for x in X])
ANALYSIS = hc.Analysis("plane_strain", loads=[hc.Fixed("bottom", uy=0.0), hc.Fixed("top", uy=0.2),
                                              hc.Fixed("left", ux=0.0)])


def _sigma_yy(mesh, stress, x):
    sel = np.flatnonzero(np.abs(mesh.points[:, 0] - x) < 1e-9)
    assert sel.size
    return float(np.mean(stress[sel, 1]))


def test_exact_values() -> None:
    assert np.allclose(EXACT, [0.2198, 0.6216, 1.7582], atol=6e-5)


@pytest.mark.parametrize("mode,kind,nx,opts,n_elements", [
    ("graded", "triangle6", 8, {}, 16),
    ("element", "triangle", 120, {}, 240),
    ("bins", "triangle", 120, {"bin_width": 0.002}, 240),
])
def test_vm305_structured(tmp_path: Path, mode: str, kind: str, nx: int, opts: dict, n_elements: int) -> None:
    mesh = rectangle_mesh(nx=nx, ny=1, kind=kind)
    assert mesh.n_elements == n_elements
    deck = tmp_path / f"vm305_{mode}.inp"
    hc.write(mesh, deck, materials=MATS, analysis=ANALYSIS, material_mode=mode, **opts)
    res = hc.run_ccx(deck, n_nodes=mesh.n_nodes)
    s = np.array([_sigma_yy(mesh, res.stress, x) for x in X])
    assert np.all(np.abs(s / EXACT - 1.0) < 0.01), (mode, s, EXACT)
    # uniaxial state: sigma_xx ~ 0 everywhere, u_x = -nu/(1-nu) 0.2 x
    assert np.abs(res.stress[:, 0]).max() < 0.01 * EXACT.max()
    assert np.allclose(res.displacement[:, 0], -0.3 / 0.7 * 0.2 * mesh.points[:, 0], atol=2e-3)


def test_graded_beats_element_mode_on_the_same_mesh(tmp_path: Path) -> None:
    mesh = rectangle_mesh(nx=8, ny=1, kind="triangle6")
    err = {}
    for mode in ("graded", "element"):
        deck = tmp_path / f"{mode}.inp"
        hc.write(mesh, deck, materials=MATS, analysis=ANALYSIS, material_mode=mode)
        res = hc.run_ccx(deck, n_nodes=mesh.n_nodes)
        s = np.array([_sigma_yy(mesh, res.stress, x) for x in X])
        err[mode] = np.abs(s / EXACT - 1.0).max()
    assert err["graded"] < 0.01 < err["element"]


@pytest.mark.parametrize("mode", [
    "graded",
    pytest.param("element", marks=pytest.mark.slow),  # 16384 quads: ~13 s
    pytest.param("bins", marks=pytest.mark.slow),
])
def test_vm305_real_mesh(tmp_path: Path, mode: str) -> None:
    """The example: the plate modelled with build123d, meshed by the material quadtree, solved by ccx."""
    pytest.importorskip("hetcad.pipeline")
    pytest.importorskip("build123d")
    sys.path.insert(0, str(Path(__file__).parents[1] / "examples"))
    import vm305_plate

    mesh, s = vm305_plate.solve(mode, tmp_path)
    err = np.abs(np.array(s) / EXACT - 1.0)
    assert np.all(err < 0.01), (mode, mesh.n_elements, s)
