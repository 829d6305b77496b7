"""triangulation="delaunay" (beyond the paper): one quality Delaunay run over the regions (or every leaf),
refined by alpha.

The same invariants as the default (templates) mesh: conforming, every element in its own region, the
object tiled, boundary chords within the chord tolerance, every element's composition variation within
alpha (28-point lattice, :func:`meshing.verify.element_variation`) outside leaves the depth limit kept
above alpha, smallest angle >= 20 degrees; and what the option is for: fewer elements than the templates
for the same guarantee on the paper's example (measured: 1871 against 3048 at resolution 7, alpha 0.1).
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
    # the pieces are the regions (DELAUNAY_WITHOUT_PIECES): the plate's one; with the leaf pieces, none
    # (every leaf is whole)
    assert r.mesh.info["n_cdt_pieces"] == 1
    _check(r, model, 0.1)
    import meshing.triangulate as tri

    old = tri.DELAUNAY_WITHOUT_PIECES
    try:
        tri.DELAUNAY_WITHOUT_PIECES = False
        r0 = hc.mesh_model(model, 4, 0.1, triangulation="delaunay")
    finally:
        tri.DELAUNAY_WITHOUT_PIECES = old
    assert r0.mesh.info["n_cdt_pieces"] == 0
    _check(r0, model, 0.1)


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


def test_leaf_locator_finds_the_leaf_box_of_every_point() -> None:
    """meshing.delaunay.leaf_locator (Morton codes of the leaves' finest-grid cells) against a direct box
    test: leaf centres, random points (inside and outside the kept leaves), points on leaf sides (the
    leaf above / right of them)."""
    from meshing.delaunay import leaf_locator

    ex = _example("turbine_blade")
    t = hc.mesh_model(ex.model, 3, 0.5, max_level=5, triangulation="delaunay").balanced
    b = t.boxes()
    loc = leaf_locator(t)
    assert np.array_equal(loc(0.5 * (b[:, :2] + b[:, 2:])), np.arange(t.n_leaves))
    rng = np.random.default_rng(2)
    lo, hi = b[:, :2].min(axis=0), b[:, 2:].max(axis=0)
    p = rng.uniform(lo - 1.0, hi + 1.0, (3000, 2))
    inside = ((p[:, None, 0] >= b[None, :, 0]) & (p[:, None, 0] < b[None, :, 2])
              & (p[:, None, 1] >= b[None, :, 1]) & (p[:, None, 1] < b[None, :, 3]))
    want = np.where(inside.any(axis=1), inside.argmax(axis=1), -1)
    got = loc(p)
    assert np.array_equal(got, want)
    assert 0 < (got >= 0).sum() < len(p)
    # on leaf sides and corners: a leaf whose closed box holds the point
    q = np.vstack([b[:, :2], np.column_stack([b[:, 0], 0.5 * (b[:, 1] + b[:, 3])])])
    g = loc(q)
    assert np.all(g >= 0)
    bb = b[g]
    assert np.all((q[:, 0] >= bb[:, 0]) & (q[:, 0] <= bb[:, 2]) & (q[:, 1] >= bb[:, 1]) & (q[:, 1] <= bb[:, 3]))


@pytest.mark.parametrize("name, res, alpha, extra", [
    ("paper_h2", 6, 0.1, {}),
    ("turbine_blade", 3, 0.5, {"max_level": 5}),
])
def test_delaunay_over_the_regions_keeps_the_invariants_of_the_leaf_pieces(name, res, alpha, extra,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """DELAUNAY_WITHOUT_PIECES: the Triangle run over the region polygons (one piece per region part) keeps
    every invariant of the run over the leaf pieces, with about as many elements (measured within 1 %),
    and a rejected run is made again with the leaf pieces: the mesh of DELAUNAY_WITHOUT_PIECES = False."""
    import meshing.delaunay as dl
    import meshing.triangulate as tri

    ex = _example(name)
    monkeypatch.setattr(tri, "DELAUNAY_WITHOUT_PIECES", True)
    new = hc.mesh_model(ex.model, res, alpha, triangulation="delaunay", **extra)
    _check(new, ex.model, alpha)
    assert new.mesh.info["n_cdt_pieces"] <= ex.model.n_regions + 4  # region parts, not leaf pieces
    monkeypatch.setattr(tri, "DELAUNAY_WITHOUT_PIECES", False)
    old = hc.mesh_model(ex.model, res, alpha, triangulation="delaunay", **extra)
    assert old.mesh.info["n_cdt_pieces"] > 10 * new.mesh.info["n_cdt_pieces"]
    # (within 5 %: since every element spanning leaves outside the depth limit's leaves is sampled whatever
    # its area, the turbine blade's (3, 0.5, max_level 5) run over the regions refines 53 tiny elements
    # more, 3067 against the leaf pieces' 2945)
    assert abs(new.mesh.n_elements - old.mesh.n_elements) <= 0.05 * old.mesh.n_elements
    # the run over the regions rejected: the leaf pieces' mesh
    real = dl.refine_delaunay
    calls = []

    def reject_regions(*a, **k):
        calls.append(k.get("locate") is not None)
        return None if k.get("locate") is not None else real(*a, **k)

    monkeypatch.setattr(dl, "refine_delaunay", reject_regions)
    monkeypatch.setattr(tri, "DELAUNAY_WITHOUT_PIECES", True)
    again = hc.mesh_model(ex.model, res, alpha, triangulation="delaunay", **extra)
    assert calls == [True, False]
    assert np.array_equal(again.mesh.points, old.mesh.points)
    assert np.array_equal(again.mesh.blocks[0].nodes, old.mesh.blocks[0].nodes)


def test_region_pieces_let_no_crossing_go() -> None:
    """meshing.delaunay._pslg on region pieces (leaf -1): an unprotected point on a straight side is kept
    (there is no dropped leaf side it could have served); on a leaf piece of a larger side the same point
    goes, the two chord halves merged (the leaf pieces' rule)."""
    import shapely

    from meshing.delaunay import _pslg
    from meshing.triangulate import _Points

    tol = 1e-9
    ring = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    Pt = _Points(tol)
    Pt.add(ring)
    polys = np.array([shapely.Polygon(ring)])
    preg = np.zeros(1, np.int64)
    sides = np.array([4.0])
    protected = np.zeros(len(ring), bool)
    S, _, counts = _pslg(polys, preg, np.array([-1]), sides, Pt, tol, protected)
    assert counts["n_crossings_removed"] == 0 and len(S) == 5
    S2, _, counts2 = _pslg(polys, preg, np.array([0]), sides, Pt, tol, protected)
    assert counts2["n_crossings_removed"] == 1 and len(S2) == 4
