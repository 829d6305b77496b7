"""triangulation="delaunay" (beyond the paper): every leaf in one quality Delaunay run refined by alpha.

The same invariants as the default (templates) mesh: conforming, every element in its own region, the
object tiled, boundary chords within the chord tolerance, every element's composition variation within
alpha (28-point lattice, :func:`meshing.verify.element_variation`) outside leaves the depth limit kept
above alpha, smallest angle >= 20 degrees; and what the option is for: fewer elements than the templates
for the same guarantee on the paper's example (measured: 1898 against 3048 at resolution 7, alpha 0.1).
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

import hetcad as hc
from hetcad.errors import MeshingError
from meshing.quality import quality_summary

sys.path.insert(0, str(Path(__file__).resolve().parent))
import meshcheck  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


_EXAMPLES: dict[str, object] = {}


def _example(name: str):
    if name in _EXAMPLES:
        return _EXAMPLES[name]
    spec = importlib.util.spec_from_file_location(f"hetcad_delaunay_{name}", ROOT / "examples" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    _EXAMPLES[name] = mod
    return mod


def _check(result, model, alpha: float) -> None:
    m = result.mesh
    assert m.n_elements > 0
    assert m.info["triangulation"] == "delaunay" and m.info["n_template_leaves"] == 0
    assert meshcheck.check_conforming(m) == []
    assert meshcheck.check_regions(m, model) == []
    assert meshcheck.check_area(m, model, rel=2e-3) == []
    assert meshcheck.check_boundary(m, model, 1.01 * m.info["chord_tolerance"] + 1e-12) == []
    assert meshcheck.check_fidelity(m, model, alpha, exclude=meshcheck.in_above_alpha_leaves(m, result.balanced)) == []
    assert quality_summary(m)["min_angle"]["min"] >= 20.0


@pytest.mark.parametrize("name, res, alpha, extra", [
    ("paper_h2", 6, 0.1, {}),
    ("plate_holes_build123d", 5, 0.1, {}),
    ("twin_part", 5, 0.1, {}),
    ("turbine_blade", 3, 0.5, {"max_level": 4}),
])
def test_delaunay_mesh_keeps_every_invariant(name: str, res: int, alpha: float, extra: dict) -> None:
    ex = _example(name)
    _check(hc.mesh_model(ex.model, res, alpha, triangulation="delaunay", **extra), ex.model, alpha)


def test_delaunay_without_cut_leaves() -> None:
    """The unit plate's boundaries lie on quadrant sides (no Het-Bound leaf, no CDT piece): the whole
    object is still one Triangle run."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from benchmarks.bench_vs_gmsh import graded_unit_plate

    model, _ = graded_unit_plate(conductivity=False)
    r = hc.mesh_model(model, 4, 0.1, triangulation="delaunay")
    assert r.mesh.info["n_cdt_pieces"] == 0
    _check(r, model, 0.1)


def test_delaunay_needs_fewer_elements_than_templates_for_the_same_guarantee() -> None:
    ex = _example("paper_h2")
    tpl = hc.mesh_model(ex.model, 7, 0.1)
    dl = hc.mesh_model(ex.model, 7, 0.1, triangulation="delaunay")
    _check(dl, ex.model, 0.1)
    assert dl.mesh.n_elements < 0.7 * tpl.mesh.n_elements, (dl.mesh.n_elements, tpl.mesh.n_elements)
    # deterministic: the same input gives the same mesh
    again = hc.mesh_model(ex.model, 7, 0.1, triangulation="delaunay").mesh
    assert np.array_equal(again.points, dl.mesh.points)
    assert np.array_equal(again.blocks[0].nodes, dl.mesh.blocks[0].nodes)


def test_delaunay_option_errors() -> None:
    ex = _example("paper_h2")
    with pytest.raises(MeshingError, match="triangulation must be one of"):
        hc.mesh_model(ex.model, 4, 0.3, triangulation="voronoi")
    with pytest.raises(MeshingError, match='element "quad" needs triangulation "templates"'):
        hc.mesh_model(ex.model, 4, 0.3, triangulation="delaunay", element="quad")
    with pytest.raises(MeshingError, match="needs min_angle > 0"):
        hc.mesh_model(ex.model, 4, 0.3, triangulation="delaunay", min_angle=0)


def test_cli_triangulation_flag(tmp_path: Path) -> None:
    from hetcad.cli import main
    import io

    out, err = io.StringIO(), io.StringIO()
    rep = tmp_path / "r.json"
    code = main(["mesh", str(ROOT / "examples" / "paper_h2.py"), "--resolution", "4", "--alpha", "0.3",
                 "--triangulation", "delaunay", "-o", str(tmp_path / "m.vtu"), "--report", str(rep), "--quiet"],
                stdout=out, stderr=err)
    assert code == 0, err.getvalue()
    assert json.loads(rep.read_text())["triangulation"] == "delaunay"
    out, err = io.StringIO(), io.StringIO()
    code = main(["mesh", str(ROOT / "examples" / "paper_h2.py"), "--triangulation", "delaunay", "--element",
                 "quad", "-o", str(tmp_path / "q.vtu"), "--quiet"], stdout=out, stderr=err)
    lines = err.getvalue().strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in err.getvalue() and "quad" in lines[0]
    assert not (tmp_path / "q.vtu").exists()
