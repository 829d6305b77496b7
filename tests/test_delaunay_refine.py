"""meshing/delaunay.py: the refinement run and the smoothing of triangulation="delaunay".

- the gaps the pieces leave where slivers were dropped get hole points (from a plain CDT);
- one region seed per area between segments gives every element its region;
- carrying unchanged elements over between refinement passes gives the same mesh as evaluating every
  pass afresh;
- the area requests aimed above the bound need fewer elements than the templates for the same guarantee
  (VM305, resolution 5, alpha 0.05: measured 3954 against 4724; before them the delaunay mode needed 5930);
- the smoothing's check on the 28-point lattice puts back the nodes of elements a move broke.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

import hetcad as hc
from meshing import delaunay as dl
from meshing import triangulate as triangulate_mod
from meshing.balance import balanced
from meshing.quadtree import build_quadtree
from meshing.quality import quality_summary
from meshing.triangulate import _tri_min_angle, triangulate
from meshing.verify import element_variation

sys.path.insert(0, str(Path(__file__).resolve().parent))
import meshcheck  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
_EX: dict[str, object] = {}


def _example(name: str):
    if name not in _EX:
        spec = importlib.util.spec_from_file_location(f"hetcad_dlr_{name}", ROOT / "examples" / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        _EX[name] = mod
    return _EX[name]


def _tree(name: str, res: int, alpha: float):
    model = _example(name).model
    return model, balanced(build_quadtree(model, res, alpha), model)


def _delaunay(model, tree):
    return triangulate(model, tree, ring_layers=None, zone_area=math.inf)


def test_the_gaps_between_pieces_get_hole_points(monkeypatch: pytest.MonkeyPatch) -> None:
    """Where a sliver was dropped the pieces leave gaps inside the object (measured on the turbine blade:
    40 triangles of the plain CDT at resolution 3, max_level 4, besides its 4 cooling holes): each gets
    a hole point from the plain CDT, so Triangle does not refine them (a version that took the holes of
    the region polygons only made 478000 triangles, 449000 of them degenerate, at resolution 4)."""
    import shapely
    import triangle

    model = _example("turbine_blade").model
    tree = balanced(build_quadtree(model, 3, 0.5, max_level=4), model)
    plain = []
    real = triangle.triangulate

    def spy(inp, opts):
        out = real(inp, opts)
        if opts == "pYYAQ":
            plain.append(out)
        return out

    monkeypatch.setattr(triangle, "triangulate", spy)
    tri = _delaunay(model, tree)
    att = np.asarray(plain[-1]["triangle_attributes"]).ravel().round()
    void_c = plain[-1]["vertices"][plain[-1]["triangles"][att == 0]].mean(axis=1)
    obj = shapely.union_all([shapely.Polygon(rr[0], list(rr[1:]))
                             for rr in model.discretise(0.01, 1.0).region_rings if len(rr)])
    gaps = shapely.contains_xy(obj, void_c[:, 0], void_c[:, 1])
    assert gaps.sum() >= 10
    z = tri.info["zone"]
    assert z["n_holes"] == len(void_c)
    assert tri.info["n_degenerate_dropped"] == 0
    # about as many elements as the templates mode's for the same tree (measured 1745 against 1737; the
    # delaunay run also refines the leaves the depth limit left above alpha, DELAUNAY_PAST_DEPTH; 1718
    # without that), not the hundreds of thousands of an unseeded gap
    assert len(tri.triangles) < 1.1 * len(triangulate(model, tree).triangles)


def _canonical(tri) -> np.ndarray:
    rows = np.column_stack([np.sort(tri.triangles, axis=1), tri.tri_region])
    return rows[np.lexsort(rows.T[::-1])]


@pytest.mark.parametrize("name, res, n_seeds", [("vm305_plate", 4, 1), ("plate_holes_build123d", 4, 1),
                                                ("twin_part", 4, None)])
def test_one_region_seed_per_area(name: str, res: int, n_seeds: int | None) -> None:
    """One Triangle region seed per set of pieces joined by dropped leaf sides (not one per piece): a
    one-region model has one, a model with n regions at least n; the elements get their regions right."""
    model, tree = _tree(name, res, 0.2)
    tri = _delaunay(model, tree)
    z = tri.info["zone"]
    assert z["rounds"] == 1 and tri.info["n_template_leaves"] == 0
    if n_seeds is not None:
        assert z["n_region_seeds"] == n_seeds
    else:
        assert model.n_regions <= z["n_region_seeds"] < tree.n_leaves // 4
    c = tri.points[tri.triangles].mean(axis=1)
    assert np.array_equal(model.regions_of(c), tri.tri_region)
    assert set(np.unique(tri.tri_region).tolist()) == set(range(model.n_regions))


def test_pass_cache_gives_the_same_mesh(monkeypatch: pytest.MonkeyPatch) -> None:
    model, tree = _tree("paper_h2", 6, 0.1)
    cached = _delaunay(model, tree)
    monkeypatch.setattr(dl, "DELAUNAY_PASS_CACHE", False)
    fresh = _delaunay(model, tree)
    zc, zf = cached.info["zone"], fresh.info["zone"]
    assert zc["passes"] == zf["passes"] >= 2
    assert zf["n_variation_cached"] == 0 < zc["n_variation_cached"]
    assert zc["n_variation_evaluated"] < zf["n_variation_evaluated"]
    assert np.array_equal(cached.points, fresh.points)
    assert np.array_equal(cached.triangles, fresh.triangles)


def test_vm305_needs_fewer_elements_than_the_templates_for_the_same_guarantee() -> None:
    ex = _example("vm305_plate")
    tpl = hc.mesh_model(ex.model, 5, 0.05)
    r = hc.mesh_model(ex.model, 5, 0.05, triangulation="delaunay")
    m = r.mesh
    assert m.n_elements < 0.9 * tpl.mesh.n_elements, (m.n_elements, tpl.mesh.n_elements)
    assert meshcheck.check_conforming(m) == []
    assert meshcheck.check_area(m, ex.model, rel=1e-9) == []
    var = element_variation(m, ex.model)
    assert var.max() <= 0.05 + 1e-12
    # the elements sit close to the bound (what saves them): half of them above 0.6 alpha
    assert np.median(var) > 0.6 * 0.05
    assert quality_summary(m)["min_angle"]["min"] >= 26.0
    # boundary edges no longer than the leaf side at the boundary (1/32)
    assert meshcheck.check_boundary(m, ex.model, 1.01 * m.info["chord_tolerance"] + 1e-12) == []


def _areas(m) -> np.ndarray:
    P = m.points[m.blocks[0].corners]
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def test_elements_are_refined_by_alpha_past_the_depth_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    """VM305 at resolution 3, alpha 0.2 with max_level 3: the depth limit leaves 24 leaves above alpha
    (near x = 1, where the composition varies fastest). The delaunay run refines its elements past the
    depth limit until every one meets alpha (measured: 252 elements, largest variation 0.198), and so do
    the templates: those leaves join the zone (ZONE_PAST_DEPTH; the model has no cut leaf, so the zone runs
    for them alone). With ZONE_PAST_DEPTH off the templates keep elements above alpha there; with
    DELAUNAY_PAST_DEPTH = 0 (the floor at the finest leaf's half square) the delaunay run stops where the
    templates do and leaves elements above alpha."""
    model = _example("vm305_plate").model
    tpl = hc.mesh_model(model, 3, 0.2, max_level=3)
    assert int(tpl.quadtree.above_alpha.sum()) > 0
    assert element_variation(tpl.mesh, model).max() <= 0.2 + 1e-12
    assert meshcheck.check_conforming(tpl.mesh) == []
    assert meshcheck.check_area(tpl.mesh, model, rel=1e-9) == []
    with monkeypatch.context() as mp:
        mp.setattr(triangulate_mod, "ZONE_PAST_DEPTH", False)
        tpl0 = hc.mesh_model(model, 3, 0.2, max_level=3)
    assert element_variation(tpl0.mesh, model).max() > 0.2
    assert tpl0.mesh.n_elements < tpl.mesh.n_elements
    # a quad-dominant mesh keeps its quads in those leaves (the zone's elements would be triangles)
    q = hc.mesh_model(model, 3, 0.2, max_level=3, element="quad")
    assert {b.kind for b in q.mesh.blocks} == {"quad"}
    assert element_variation(q.mesh, model).max() > 0.2
    r = hc.mesh_model(model, 3, 0.2, max_level=3, triangulation="delaunay")
    assert int(r.quadtree.above_alpha.sum()) > 0
    var = element_variation(r.mesh, model)
    assert var.max() <= 0.2 + 1e-12, var.max()
    assert meshcheck.check_conforming(r.mesh) == []
    assert meshcheck.check_area(r.mesh, model, rel=1e-9) == []
    monkeypatch.setattr(dl, "DELAUNAY_PAST_DEPTH", 0)
    r0 = hc.mesh_model(model, 3, 0.2, max_level=3, triangulation="delaunay")
    assert element_variation(r0.mesh, model).max() > 0.2
    assert r0.mesh.n_elements < r.mesh.n_elements


def test_refinement_past_the_depth_limit_stops_at_the_area_floor() -> None:
    """alpha 0.03 with max_level 3 needs elements smaller than two levels past the limit allow: the run
    ends (as it would at a composition jump inside a region), every element still above alpha has reached
    the floor (half a square of a quarter of the finest leaf's side; measured 1658 of 2637 elements, at
    most 1.0x the floor), and none is below a third of it."""
    model = _example("vm305_plate").model
    r = hc.mesh_model(model, 3, 0.03, max_level=3, triangulation="delaunay")
    m = r.mesh
    var = element_variation(m, model)
    floor = 0.5 * (r.quadtree.finest_size / 2.0**dl.DELAUNAY_PAST_DEPTH) ** 2
    area = _areas(m)
    bad = var > 0.03 + 1e-12
    assert bad.any()
    assert area[bad].max() <= floor * (1 + 1e-6), area[bad].max() / floor
    assert area.min() >= 0.25 * floor, area.min() / floor
    assert meshcheck.check_conforming(m) == []


def test_smoothing_check_puts_back_what_a_move_broke(monkeypatch: pytest.MonkeyPatch) -> None:
    """A mover that pushes every movable node far (inverting elements and raising variations) is undone
    by the 28-point check: the result is within alpha and not inverted, and the nodes it kept moved are
    the ones whose elements stayed good."""
    import meshing.smooth as sm

    model, tree = _tree("paper_h2", 5, 0.1)
    tri = _delaunay(model, tree)
    P0, T = tri.points, tri.triangles
    alpha = float(tree.alpha)
    v0 = element_variation_of(model, P0, T, tri.tri_region)

    def wild(model_, P, T_, reg, curves, fixed, **kw):
        Q = np.array(P, copy=True)
        free = ~fixed
        Q[free] += np.array([0.37, -0.21]) * np.ptp(P, axis=0).max() / 40
        return Q, {"accepted": [int(free.sum())]}

    monkeypatch.setattr(sm, "smooth", wild)
    P, st = dl.smooth_delaunay(model, P0, T, tri.tri_region, tri.curve_nodes, tri.fixed, alpha=alpha,
                               chord_tolerance=tri.info["chord_tolerance"], below=0.0)
    assert st["reverted_nodes"] > 0
    e1, e2 = P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]]
    assert np.all(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] > 0)
    v = element_variation_of(model, P, T, tri.tri_region)
    assert np.all(v <= np.maximum(alpha, v0) + 1e-12)
    assert np.all(_tri_min_angle(P, T) >= np.minimum(_tri_min_angle(P0, T), 26.0) - 1e-9)


def element_variation_of(model, P, T, reg):
    return dl._lattice_variation(model, P, T, reg)


def test_delaunay_smoothing_touches_only_the_poorest_elements_and_keeps_the_guarantee() -> None:
    ex = _example("paper_h2")
    r = hc.mesh_model(ex.model, 6, 0.1, triangulation="delaunay")
    st = r.mesh.info["smoothing"]
    assert 0 < st["active_elements"] < r.mesh.n_elements
    assert sum(st["accepted"]) > 0
    var = element_variation(r.mesh, ex.model)
    assert var.max() <= 0.1 + 1e-12
    assert quality_summary(r.mesh)["min_angle"]["min"] >= 26.0


def test_lipschitz_certified_elements_are_within_the_bound() -> None:
    """Elements that ``L x longest edge <= alpha`` certifies are not sampled; on the plate with holes
    (L = 0.0775 per mm) some are, and every one of them is within alpha on the 28-point lattice."""
    model, tree = _tree("plate_holes_build123d", 5, 0.1)
    tri = _delaunay(model, tree)
    assert tri.info["zone"]["n_variation_certified"] > 0
    lips = dl._lipschitz(model)
    assert lips.shape == (model.n_regions,) and np.all(np.isfinite(lips))
    ok, ub = dl._certified(lips, tri.points, tri.triangles, tri.tri_region, 0.1)
    assert 0 < ok.sum() < len(ok)
    v = dl._lattice_variation(model, tri.points, tri.triangles[ok], tri.tri_region[ok])
    assert np.all(v <= ub + 1e-12) and np.all(ub <= 0.1)
    # the chunked 28-point variation is the independent verify.element_variation's
    m = hc.mesh_model(model, 5, 0.1, triangulation="delaunay", smooth=False).mesh
    ref = element_variation(m, model)
    mine = dl._lattice_variation(model, m.points, m.blocks[0].nodes, m.element_region)
    assert np.allclose(mine, ref, rtol=0, atol=1e-12)


def test_range_bound_is_an_upper_bound_that_decides_like_the_pairwise_distances() -> None:
    """``_lattice_variation(..., bound)``: where the ranges certify an element it reports their bound (>=
    its d_max, <= bound); elsewhere its d_max; so ``value > bound`` exactly when ``d_max > bound``. Paper
    example (three materials, the bound is not tight there) and VM305 (two: tight)."""
    for name, res, alpha in (("paper_h2", 5, 0.1), ("vm305_plate", 4, 0.05)):
        model, tree = _tree(name, res, alpha)
        tri = _delaunay(model, tree)
        exact = dl._lattice_variation(model, tri.points, tri.triangles, tri.tri_region)
        for b in (0.5 * alpha, alpha):
            fast = dl._lattice_variation(model, tri.points, tri.triangles, tri.tri_region, b)
            assert np.all(fast >= exact - 1e-12)
            assert np.array_equal(fast > b, exact > b)
            assert np.all((fast == exact) | (fast <= b))
        if name == "vm305_plate":
            assert np.allclose(dl._lattice_variation(model, tri.points, tri.triangles, tri.tri_region, 1.0), exact,
                               rtol=1e-9, atol=1e-12)


def test_a_rejected_delaunay_run_falls_back_to_the_per_leaf_refinement(monkeypatch: pytest.MonkeyPatch) -> None:
    """triangulation="delaunay" makes the pieces' plain CDT only when its Triangle run is rejected (the
    fallback refines that CDT leaf by leaf): the result then still tiles the object and conforms, and
    is the triangulation without a zone run (``zone=False``)."""
    model, tree = _tree("paper_h2", 4, 0.1)
    monkeypatch.setattr(dl, "refine_delaunay", lambda *a, **k: None)
    tri = _delaunay(model, tree)
    assert tri.info["zone"] == {} and tri.info["n_refined_pieces"] > 0
    assert tri.info["n_template_leaves"] > 0  # the leaves that are no piece keep their templates
    assert meshcheck.triangulation_problems(model, tri, 1e-4) == []  # chords of the curves: 1e-5
    ref = triangulate(model, tree, ring_layers=None, zone_area=math.inf, zone=False)
    assert np.array_equal(_canonical(tri), _canonical(ref))


def test_templates_refine_thin_layers_past_the_depth_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    """The fibre cell example at its own options (5, 0.5, max_level 6): the depth limit leaves leaves of
    the thin interphases above alpha, all of them in the templates' zone. Their elements exceeded alpha
    before the zone used meshing.delaunay's refinement (measured 92 elements, up to 0.62); refined past the
    limit (DELAUNAY_PAST_DEPTH), none does (largest variation 0.4998), and the mesh stays conforming,
    area-exact and of quality. With the floor at the finest leaf (DELAUNAY_PAST_DEPTH = 0) elements stay
    above alpha there."""
    ex = _example("fibre_cell")
    opts = dict(ex.mesh_options)
    alpha = float(opts["alpha"])
    r = hc.mesh_model(ex.model, **opts)
    assert int(r.balanced.above_alpha.sum()) > 0
    var = element_variation(r.mesh, ex.model)
    assert var.max() <= alpha + 1e-12, var.max()
    assert meshcheck.check_conforming(r.mesh) == []
    assert meshcheck.check_area(r.mesh, ex.model, rel=1e-9) == []
    assert quality_summary(r.mesh)["min_angle"]["min"] >= 26.0 - 1e-9
    monkeypatch.setattr(dl, "DELAUNAY_PAST_DEPTH", 0)
    r0 = hc.mesh_model(ex.model, **opts)
    assert element_variation(r0.mesh, ex.model).max() > alpha


def test_past_depth_option() -> None:
    """``mesh_model(past_depth=...)``: the default (None) is the module constant's 2 levels; 0 keeps the
    elements at the depth limit in both modes (the templates keep their templates there, as with
    ZONE_PAST_DEPTH off: elements above alpha, counted); a deeper floor lets the delaunay run refine
    further (VM305 (3, 0.03), max_level 3: the floor binds). Bad values are refused before any work."""
    model = _example("vm305_plate").model
    base = hc.mesh_model(model, 3, 0.2, max_level=3)
    two = hc.mesh_model(model, 3, 0.2, max_level=3, past_depth=2)
    assert base.mesh.points.tobytes() == two.mesh.points.tobytes()
    assert base.options["past_depth"] is None and two.options["past_depth"] == 2
    t0 = hc.mesh_model(model, 3, 0.2, max_level=3, past_depth=0)
    assert element_variation(t0.mesh, model).max() > 0.2
    assert t0.mesh.n_elements < base.mesh.n_elements
    assert meshcheck.check_conforming(t0.mesh) == []
    d0 = hc.mesh_model(model, 3, 0.2, max_level=3, past_depth=0, triangulation="delaunay")
    assert element_variation(d0.mesh, model).max() > 0.2
    # the area floor follows the option: nothing above alpha is larger than the floor (depth 0 and 1;
    # measured 1658 of 2637 elements at the floor with the default 2), and a deeper floor leaves a smaller
    # share above alpha (measured 0.85 at depth 1, 0.52 at depth 3, where the pass limit DELAUNAY_PASSES
    # ends the run before every element reaches the floor)
    share = {}
    for depth in (0, 1, 3):
        r = hc.mesh_model(model, 3, 0.03, max_level=3, triangulation="delaunay", past_depth=depth)
        var = element_variation(r.mesh, model)
        floor = 0.5 * (r.quadtree.finest_size / 2.0**depth) ** 2
        bad = var > 0.03 + 1e-12
        assert bad.any()
        if depth < 3:
            assert _areas(r.mesh)[bad].max() <= floor * (1 + 1e-6)
        share[depth] = int(bad.sum()) / r.mesh.n_elements
    assert share[3] < share[1] < share[0]
    for bad_value in (-1, 9, 1.5, True, "2"):
        with pytest.raises(hc.MeshingError, match="past_depth"):
            hc.mesh_model(model, 3, 0.2, past_depth=bad_value)
