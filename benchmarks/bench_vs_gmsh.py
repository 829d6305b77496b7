"""hetcad vs Gmsh vs uniform meshes, at the same guarantee, on the shipped example models; and the FEA
error of each against exact solutions (VM305 and a graded heat-conduction plate), solved by ccx.

Run (from the repository root)::

    /work/venv/bin/python benchmarks/bench_vs_gmsh.py            # full run, writes RESULTS.md sections
    /work/venv/bin/python benchmarks/bench_vs_gmsh.py --quick    # a fast subset (coarser, fewer models)

The guarantee (what the material quadtree gives by construction): every element's composition
variation (``meshing.verify.element_variation``, a 28-point lattice in each triangle, each point with the
element's region) is at most alpha, and no material-boundary edge (outer boundary, holes, interfaces)
is longer than the quadtree's finest size ``h_b = size / 2**resolution``. For Gmsh the factor of the
gradient size field (benchmarks/gmsh_peer.py) is bisected to the largest that passes; for the uniform
mesh a constant Gmsh size is bisected likewise. hetcad's own mesh is measured with the same check and
reported as it is.

Times (wall, ``time.perf_counter``): "mesh" is model -> hetcad Mesh (with compositions); "deck" adds
writing the CalculiX .inp (materials per element, the analysis step when the model has one). For Gmsh
"mesh" is size field + one Gmsh run at the tuned parameter + conversion into a hetcad Mesh; the
tuning search (several runs, each checked) is reported separately. Memory: see benchmarks/common.py.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import (  # noqa: E402
    Guarantee, boundary_deviation, guarantee, load_example, machine_markdown, measure, quality_figures,
    replace_sections, table,
)
from benchmarks.gmsh_peer import (  # noqa: E402
    GradientSizeField, constant_for_count, gmsh_mesh, tuned_gmsh_mesh, uniform_gmsh_mesh, write_brep,
)

# (example, label, settings or None for the example's own mesh_options). VM305's own options are
# per material mode with alpha 0.0025 at resolution 3, which the depth limit (resolution + 4) cannot
# reach; resolution 5, alpha 0.05 is used here instead. Models listed in PEERLESS (name -> reason) are
# meshed by hetcad only (e.g. a composition that jumps inside a region: no mesh can meet alpha there).
PEERLESS: dict[str, str] = {}
# more hetcad rows per model: (mesher label, options). None now: the turbine blade's default depth limit
# (resolution + 4) stops leaves of its thin coating above alpha, and both modes refine their elements past
# it (the templates needed max_level 9 and 18336 elements before meshing.triangulate.ZONE_PAST_DEPTH).
EXTRA_HETCAD: dict[str, list[tuple[str, dict[str, Any]]]] = {}
MODELS = [
    ("vm305_plate", "VM305 plate", {"resolution": 5, "alpha": 0.05}),
    ("plate_holes_build123d", "graded plate with holes", None),
    ("paper_h2", "paper example H2", {"resolution": 7, "alpha": 0.1}),
    ("turbine_blade", "turbine-blade section", None),
]

# VM305 (ANSYS verification manual): 1 x 1 plate, E = exp(beta x), nu = 0.3, plane strain, eps_yy = 0.2
VM305_X = (0.0, 0.5, 1.0)
VM305_EXACT = (0.2198, 0.6216, 1.7582)
BETA = math.log(8.0)
HEAT_T0, HEAT_TW, HEAT_W = 0.0, 100.0, 1.0


def heat_exact(x: np.ndarray) -> np.ndarray:
    """T(x) = T0 + (TW - T0)(1 - exp(-beta x)) / (1 - exp(-beta W)) for k = k0 exp(beta x)."""
    return HEAT_T0 + (HEAT_TW - HEAT_T0) * (-np.expm1(-BETA * x)) / (-math.expm1(-BETA * HEAT_W))


# ---------------------------------------------------------------------------------------------------
# models of the FEA checks
# ---------------------------------------------------------------------------------------------------
def graded_unit_plate(conductivity: bool) -> tuple[Any, tuple[Any, Any]]:
    """The unit plate [0, 1]^2 with composition c_B(x) = (exp(beta x) - 1) / 7 (two materials A, B with
    Voigt mixing: E = exp(beta x) for VM305, k = exp(beta x) for the heat plate), named edges left,
    right, top, bottom. Built with features (H1/H2) the way VM305 is specified: source A on x = 0 with
    Exponential(beta), source B on x = 1 with SaturatingExponential(beta, 8), model scale 1."""
    from build123d import Pos, Rectangle

    from features.functions import Graded
    from features.hft import Feature, Model
    from features.laws import Exponential, SaturatingExponential
    from features.materials import Material
    from features.sources import Source

    face = (Pos(0.5, 0.5) * Rectangle(1.0, 1.0)).faces()[0]
    edges = face.edges()

    def edge_at(x: float | None = None, y: float | None = None) -> Any:
        for e in edges:
            c = e.center()
            if (x is not None and abs(c.X - x) < 1e-9) or (y is not None and abs(c.Y - y) < 1e-9):
                return e
        raise LookupError((x, y))

    left, right, bottom, top = edge_at(x=0.0), edge_at(x=1.0), edge_at(y=0.0), edge_at(y=1.0)
    fn = Graded([Source(left, (1.0, 0.0), law=Exponential(BETA), name="A"),
                 Source(right, (0.0, 1.0), law=SaturatingExponential(BETA, 8.0), name="B")])
    a = Material("A", E=1.0, nu=0.3, conductivity=1.0 if conductivity else 0.0)
    b = Material("B", E=8.0, nu=0.3, conductivity=8.0 if conductivity else 0.0)
    feat = Feature(face, fn, "plate", edges={"left": left, "right": right, "top": top, "bottom": bottom})
    return Model(feat, [a, b], name="heat_plate" if conductivity else "vm305"), (a, b)


def _corner_node(mesh: Any, xy: tuple[float, float]) -> int:
    return int(np.argmin(np.linalg.norm(mesh.points - np.asarray(xy), axis=1)))


def _interp_nodal(mesh: Any, values: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Linear interpolation of nodal ``values`` (n,) at ``pts`` (p, 2) over the mesh's corner triangles."""
    import matplotlib.tri as mtri

    tri = np.vstack([b.corners[:, :3] for b in mesh.blocks if b.corners.shape[1] == 3] +
                    [b.corners[:, [0, 1, 2]] for b in mesh.blocks if b.corners.shape[1] == 4] +
                    [b.corners[:, [0, 2, 3]] for b in mesh.blocks if b.corners.shape[1] == 4])
    T = mtri.Triangulation(mesh.points[:, 0], mesh.points[:, 1], tri)
    f = mtri.LinearTriInterpolator(T, values)
    return np.asarray(f(pts[:, 0], pts[:, 1]).filled(np.nan))


def fea_errors(kind: str, mesh: Any, materials: Any, workdir: Path, *,
               material_mode: str = "element") -> dict[str, Any]:
    """Solve ``mesh`` (of the unit plate) with ccx and compare with the exact solution (deck
    ``material_mode``: "element" one material per element, "graded" the modulus interpolated inside
    elements, VM305 only).

    ``kind`` "vm305": sigma_yy (ccx nodal stresses, linearly interpolated at (x0, y) for y = 0.1 .. 0.9,
    averaged; x0 nudged 1e-9 inside) at x0 = 0, 0.5, 1 vs 0.2198, 0.6216, 1.7582; returns the three
    values and the largest relative error. "heat": nodal temperatures vs T(x): largest error relative
    to TW - T0.
    """
    import hetcad.io as hio
    from hetcad.analysis import Analysis, Fixed, Temperature
    from hetcad.io.inp import run_ccx

    workdir.mkdir(parents=True, exist_ok=True)
    inp = workdir / f"{kind}.inp"
    if kind == "vm305":
        an = Analysis("plane_strain", loads=[Fixed("bottom", uy=0.0), Fixed("top", uy=0.2),
                                             Fixed(_corner_node(mesh, (0.0, 0.0)), ux=0.0)])
    else:
        an = Analysis("heat", loads=[Temperature("left", HEAT_T0), Temperature("right", HEAT_TW)])
    t = time.perf_counter()
    hio.write(mesh, inp, materials=materials, analysis=an, material_mode=material_mode)
    res = run_ccx(inp, workdir, n_nodes=mesh.n_nodes)
    seconds = time.perf_counter() - t
    if kind == "vm305":
        ys = np.linspace(0.1, 0.9, 9)
        vals = []
        for x0 in VM305_X:
            xs = np.full_like(ys, min(max(x0, 1e-9), 1 - 1e-9))
            vals.append(float(np.nanmean(_interp_nodal(mesh, res.stress[:, 1], np.column_stack([xs, ys])))))
        rel = [abs(v - e) / e for v, e in zip(vals, VM305_EXACT)]
        return {"sigma_yy": vals, "max_rel_error": max(rel), "ccx_seconds": seconds}
    T = res.temperature
    err = np.abs(T - heat_exact(mesh.points[:, 0])) / (HEAT_TW - HEAT_T0)
    return {"max_rel_error": float(np.nanmax(err)), "rms_rel_error": float(np.sqrt(np.nanmean(err**2))),
            "ccx_seconds": seconds}


def quadratic_mesh(mesh: Any, model: Any) -> Any:
    """``mesh`` of straight-sided 3-node triangles as 6-node triangles (mid-side nodes at the edge
    midpoints: exact for the unit plate, whose edges are straight); node sets gain the mid-side nodes of
    their edges; compositions of the new nodes from ``model``."""
    from meshing.mesh import ElementBlock, Mesh

    if len(mesh.blocks) != 1 or mesh.blocks[0].kind != "triangle":
        raise ValueError("quadratic_mesh: expected one block of 3-node triangles")
    T = mesh.blocks[0].nodes
    e = np.sort(np.vstack([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]), axis=1)
    uniq, inv = np.unique(e, axis=0, return_inverse=True)
    mid = mesh.n_nodes + inv.ravel().reshape(3, -1).T  # (m, 3): edges (0,1), (1,2), (2,0)
    P = np.vstack([mesh.points, 0.5 * (mesh.points[uniq[:, 0]] + mesh.points[uniq[:, 1]])])
    reg_of_mid = np.empty(len(uniq), dtype=np.int64)
    reg_of_mid[mid.ravel() - mesh.n_nodes] = np.repeat(mesh.element_region, 3)
    nc = np.vstack([mesh.node_composition, model.compositions(P[mesh.n_nodes:], reg_of_mid)])
    node_sets = {name: np.unique(np.concatenate([mesh.node_sets.get(name, np.zeros(0, np.int64)),
                                                 mid[rows[:, 0], rows[:, 1]]]))
                 for name, rows in mesh.edge_sets.items()}
    for name, nodes in mesh.node_sets.items():
        node_sets.setdefault(name, nodes)
    return Mesh(points=P, blocks=(ElementBlock("triangle6", np.column_stack([T, mid])),),
                element_region=mesh.element_region, node_composition=nc,
                element_composition=mesh.element_composition, region_names=mesh.region_names,
                material_names=mesh.material_names, node_sets=node_sets, edge_sets=dict(mesh.edge_sets),
                info=dict(mesh.info, element="triangle6"))


# ---------------------------------------------------------------------------------------------------
# one model, three meshers
# ---------------------------------------------------------------------------------------------------
def _deck(mesh: Any, model: Any, path: Path, analysis: Any = None) -> None:
    import hetcad.io as hio

    hio.write(mesh, path, materials=getattr(model, "materials", None), analysis=analysis)


def _row(label: str, mesher: str, mesh: Any, g: Guarantee, mesh_s: float, deck_s: float,
         rss: float | None, trace: float | None, extra: dict[str, Any], model: Any = None) -> dict[str, Any]:
    q = quality_figures(mesh)
    if model is not None:
        extra = dict(extra, boundary_deviation=boundary_deviation(mesh, model))
    return {"model": label, "mesher": mesher, "elements": mesh.n_elements, "nodes": mesh.n_nodes,
            "load1": os.getloadavg()[0],
            "mesh_s": mesh_s, "deck_s": deck_s, "rss_mib": rss, "tracemalloc_mib": trace,
            "min_angle": q["min_angle"], "p01_min_angle": q["p01_min_angle"], "mean_min_angle": q["mean_min_angle"],
            "max_variation": g.max_variation, "max_boundary_edge": g.max_boundary_edge,
            "h_boundary": g.h_boundary, "alpha": g.alpha, "ok": g.ok, **extra}


def _analysis_for_deck(ex: Any, mesh: Any) -> Any:
    """The example's analysis if every set it names exists in ``mesh`` (else None: materials only)."""
    an = getattr(ex, "analysis", None)
    if an is None:
        return None
    names = set(mesh.node_sets) | set(mesh.edge_sets)
    for st in an.steps:
        for ld in st.loads:
            if isinstance(ld.edge, int) or ld.edge not in names:
                return None
    return an


def example_options(ex: Any) -> dict[str, Any]:
    """The example's ``mesh_options``; when they are given per material mode (VM305: ``{"element": {...},
    "bins": {...}, ...}``) the ``"element"`` entry (one material per element, as our decks use)."""
    opts = dict(getattr(ex, "mesh_options", {}) or {})
    if "resolution" not in opts:
        nested = [v for v in opts.values() if isinstance(v, dict) and "resolution" in v]
        opts = dict(opts.get("element", nested[0] if nested else {}))
    return opts


def hetcad_mesh(model: Any, resolution: int, alpha: float, **opts: Any) -> Any:
    from hetcad.pipeline import mesh_model

    return mesh_model(model, resolution, alpha, **opts).mesh


REPEATS = 5
"""Each mesher's measured run is the best of this many (one when a run takes over REPEAT_LIMIT s); 3
before session 7, when two runs of the benchmark differed by up to 40 % on rows of tens of ms."""
REPEAT_LIMIT = 5.0


def best_of(fn: Any, repeats: int = REPEATS) -> tuple[Any, float, float | None]:
    """``(result, best wall seconds of up to ``repeats`` runs, RSS delta of the first run)``: the first
    run is measured with :func:`benchmarks.common.measure`; the others only for their time, and are
    skipped when the first took over ``REPEAT_LIMIT`` s.

    Every run, of every mesher, happens with Python's cyclic collector paused
    (:func:`hetcad.pipeline.collector_paused`, which ``mesh_model`` applies to itself): a full
    collection of the ~370k objects left by the imports (0.12-0.16 s) then lands in no mesher's time,
    Gmsh's included."""
    from hetcad.pipeline import collector_paused

    with collector_paused(), measure() as m:
        out = fn()
    best = m.seconds
    for _ in range(repeats - 1):
        if m.seconds > REPEAT_LIMIT:
            break
        with collector_paused():
            t = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t)
    return out, best, m.rss_delta_mib


def measure_traced(fn: Any, seconds: float, limit: float) -> Any:
    """A second run of ``fn`` under tracemalloc (its Python allocation peak), unless the untraced run
    took longer than ``limit`` seconds (then the figure is left out: tracemalloc slows Python)."""
    from benchmarks.common import Measured

    if seconds > limit:
        return Measured()
    with measure(trace=True) as tr:
        fn()
    return tr


def compare_model(name: str, label: str, resolution: int, alpha: float, work: Path, *,
                  steps: int = 3, grid: int = 256, uniform_cap: int = 1_000_000,
                  peers: bool = True, example: Any = None, trace_limit: float = 60.0,
                  log: Any = print) -> list[dict[str, Any]]:
    """hetcad, tuned Gmsh and uniform Gmsh on one example model; one result dict per mesher
    (``peers=False``: hetcad only). ``example``: an object with ``model`` (and optionally ``analysis``)
    to use instead of importing ``examples/<name>.py``."""
    ex = example if example is not None else load_example(name)
    model = ex.model
    x0, y0, x1, y1 = model.bounds
    hb = max(x1 - x0, y1 - y0) / 2**resolution
    rows = []
    work.mkdir(parents=True, exist_ok=True)

    # hetcad
    mesh, mesh_s, rss = best_of(lambda: hetcad_mesh(model, resolution, alpha))
    an = _analysis_for_deck(ex, mesh)
    with measure() as d:
        _deck(mesh, model, work / f"{name}_hetcad.inp", an)
    tr = measure_traced(lambda: hetcad_mesh(model, resolution, alpha), mesh_s, trace_limit)
    g = guarantee(mesh, model, alpha, hb)
    rows.append(_row(label, "hetcad", mesh, g, mesh_s, mesh_s + d.seconds, rss,
                     tr.tracemalloc_mib, {"chord_tolerance": mesh.info.get("chord_tolerance")}, model))
    log(f"  hetcad: {mesh.n_elements} elements, {mesh_s:.2f} s, variation {g.max_variation:.4f}, "
        f"boundary edge {g.max_boundary_edge:.4g} (h_b {hb:.4g})")

    def variant(mesher: str, tag: str, opts: dict[str, Any], extra: dict[str, Any] | None = None) -> None:
        """One more hetcad row with ``opts`` (timed best of REPEATS, deck, guarantee; no traced run)."""
        vm, v_s, v_rss = best_of(lambda: hetcad_mesh(model, resolution, alpha, **opts))
        with measure() as dv:
            _deck(vm, model, work / f"{name}_hetcad_{tag}.inp", _analysis_for_deck(ex, vm))
        gv = guarantee(vm, model, alpha, hb)
        rows.append(_row(label, mesher, vm, gv, v_s, v_s + dv.seconds, v_rss, None,
                         {"chord_tolerance": vm.info.get("chord_tolerance"), **(extra or {})}, model))
        log(f"  {mesher}: {vm.n_elements} elements, {v_s:.2f} s, variation {gv.max_variation:.4f}")

    # hetcad with triangulation="delaunay" (one quality Delaunay run refined by alpha, no templates)
    variant("hetcad (delaunay)", "delaunay", {"triangulation": "delaunay"})
    # the templates with the delaunay mode's smoothing scope (the nodes of the poorest elements only, no
    # flips): the full smoothing's share of the default's time, and what it buys (the min angle column)
    variant('hetcad (smooth="poorest")', "poorest", {"smooth": "poorest"})
    for lab, opts in EXTRA_HETCAD.get(name, []):
        variant(lab, "extra", opts, {"options": opts})
    if not peers:
        for r in rows:
            r.update(resolution=resolution, alpha=alpha)
        return rows

    # Gmsh with the gradient size field, tuned (to h_b; and to hetcad's own largest boundary edge when
    # hetcad's mesh has longer boundary edges than h_b: straight boundaries on quadrant sides are not
    # refined by the quadtree)
    brep = write_brep(model.regions, work / f"{name}.brep")
    variants = [("gmsh (size field)", hb, "gmsh")]
    h_het = g.max_boundary_edge
    if h_het > hb * (1 + 1e-6):
        variants.append(("gmsh (size field, h_b = hetcad's)", h_het, "gmsh_hb"))
    for mesher, hbv, tag in variants:
        tune = tuned_gmsh_mesh(model, brep, alpha, hbv, grid=grid, steps=steps, max_elements=uniform_cap)
        if tune.run is None:
            log(f"  {mesher}: no factor passed")
            rows.append({"model": label, "mesher": mesher, "ok": False,
                         "tuning_s": tune.seconds, "attempts": len(tune.attempts)})
            continue
        f, bf = tune.run.params["factor"], tune.run.params["boundary_factor"]
        run, gm_s, gm_rss = best_of(lambda: gmsh_mesh(model, brep, callback=GradientSizeField(
            model, alpha, hbv, n=grid).callback(f, bf)))
        an = _analysis_for_deck(ex, run.mesh)
        with measure() as d:
            _deck(run.mesh, model, work / f"{name}_{tag}.inp", an)
        tr = measure_traced(lambda: gmsh_mesh(model, brep, callback=GradientSizeField(
            model, alpha, hbv, n=grid).callback(f, bf)), gm_s, trace_limit)
        gg = guarantee(run.mesh, model, alpha, hbv)
        field_s = min(GradientSizeField(model, alpha, hbv, n=grid).seconds for _ in range(REPEATS))
        rows.append(_row(label, mesher, run.mesh, gg, gm_s, gm_s + d.seconds,
                         gm_rss, tr.tracemalloc_mib,
                         {"tuning_s": tune.seconds, "attempts": len(tune.attempts), "factor": f,
                          "field_s": field_s}, model))
        log(f"  {mesher}: {run.mesh.n_elements} elements, {gm_s:.2f} s (tuning {tune.seconds:.1f} s, "
            f"{len(tune.attempts)} runs, factor {f:.3g}), variation {gg.max_variation:.4f}")
        # hetcad at the boundary accuracy Gmsh reached (its largest chord-to-curve distance), when that is
        # looser than hetcad's default chord tolerance: the same guarantee AND the same geometric error
        dev = rows[-1]["boundary_deviation"]
        ctol = rows[0].get("chord_tolerance") or 0.0
        if tag == "gmsh" and dev > 1.5 * ctol:
            for tri, lab in (("templates", "hetcad (chord tolerance = Gmsh's deviation)"),
                             ("delaunay", "hetcad (delaunay, chord tolerance = Gmsh's deviation)")):
                variant(lab, f"dev_{tri}", {"chord_tolerance": dev, "triangulation": tri})

    # uniform (Gmsh, constant size)
    uni = uniform_gmsh_mesh(model, brep, alpha, hb, steps=steps, max_elements=uniform_cap)
    if uni.run is None:
        last = uni.attempts[-1] if uni.attempts else None
        log(f"  uniform: nothing passed within {uniform_cap} elements"
            + (f" (last: {last[1]} elements, variation {last[2].max_variation:.3f})" if last else ""))
        rows.append({"model": label, "mesher": "uniform", "ok": False, "tuning_s": uni.seconds,
                     "attempts": len(uni.attempts),
                     "note": f"no constant size passed with <= {uniform_cap} elements"})
    else:
        h = uni.parameter
        run, u_s, u_rss = best_of(lambda: gmsh_mesh(model, brep, constant=h))
        an = _analysis_for_deck(ex, run.mesh)
        with measure() as d:
            _deck(run.mesh, model, work / f"{name}_uniform.inp", an)
        tr = measure_traced(lambda: gmsh_mesh(model, brep, constant=h), u_s, trace_limit)
        g = guarantee(run.mesh, model, alpha, hb)
        rows.append(_row(label, "uniform", run.mesh, g, u_s, u_s + d.seconds,
                         u_rss, tr.tracemalloc_mib,
                         {"tuning_s": uni.seconds, "attempts": len(uni.attempts), "size": h}, model))
        log(f"  uniform: {run.mesh.n_elements} elements, size {h:.4g}, {u_s:.2f} s")
    for r in rows:
        r.update(resolution=resolution, alpha=alpha)
    return rows


# ---------------------------------------------------------------------------------------------------
# FEA error
# ---------------------------------------------------------------------------------------------------
def fea_study(resolution: int, alphas: list[float], work: Path, *, steps: int = 3,
              log: Any = print, extra: bool = True) -> list[dict[str, Any]]:
    """FEA errors of hetcad, tuned Gmsh, uniform-at-the-guarantee and uniform-at-hetcad's-element-count
    meshes of the VM305 plate and the heat plate, for each alpha.

    ``extra`` adds the options beyond the paper, each with its own 'uniform (same count)' row:
    ``variation="log-properties"`` (alpha bounds ln E and ln k: its guarantee and max variation columns
    are measured on that metric), and for VM305 6-node triangles with the deck's graded material mode
    (hetcad's ``element="triangle6"`` mesh, and Gmsh's uniform mesh of the same count made quadratic)."""
    from meshing.variation import with_variation

    out = []
    work.mkdir(parents=True, exist_ok=True)
    for kind in ("vm305", "heat"):
        model, mats = graded_unit_plate(conductivity=(kind == "heat"))
        hb = 1.0 / 2**resolution
        brep = write_brep(model.regions, work / f"fea_{kind}.brep")
        for alpha in alphas:
            # (label, mesh, deck material mode, model the guarantee is measured on, variation name)
            meshes: list[tuple[str, Any, str, Any, str]] = []
            hm = hetcad_mesh(model, resolution, alpha)
            meshes.append(("hetcad", hm, "element", model, "composition"))
            tune = tuned_gmsh_mesh(model, brep, alpha, hb, steps=steps)
            if tune.run is not None:
                meshes.append(("gmsh (size field)", tune.run.mesh, "element", model, "composition"))
            uni = uniform_gmsh_mesh(model, brep, alpha, hb, steps=steps)
            if uni.run is not None:
                meshes.append(("uniform (guarantee)", uni.run.mesh, "element", model, "composition"))
            meshes.append(("uniform (same count)", constant_for_count(model, brep, hm.n_elements).mesh,
                           "element", model, "composition"))
            if extra:
                from hetcad.pipeline import mesh_model

                lr = mesh_model(model, resolution, alpha, variation="log-properties")
                lm, lmodel = lr.mesh, with_variation(model, lr.variation)
                meshes.append(("hetcad, variation log-properties", lm, "element", lmodel, lr.variation.name))
                meshes.append(("uniform (same count as log-properties)",
                               constant_for_count(model, brep, lm.n_elements).mesh, "element", lmodel,
                               lr.variation.name))
                dm = hetcad_mesh(model, resolution, alpha, triangulation="delaunay")
                meshes.append(("hetcad, delaunay", dm, "element", model, "composition"))
                meshes.append(("uniform (same count as delaunay)",
                               constant_for_count(model, brep, dm.n_elements).mesh, "element", model,
                               "composition"))
                # both options with linear elements: close to uniform sizes (ln E and ln k are linear in x),
                # so its uniform row shows what the mesh's regularity alone is worth
                dr = mesh_model(model, resolution, alpha, triangulation="delaunay", variation="log-properties")
                dmodel = with_variation(model, dr.variation)
                meshes.append(("hetcad, delaunay, log-properties", dr.mesh, "element", dmodel, dr.variation.name))
                meshes.append(("uniform (same count as delaunay, log-properties)",
                               constant_for_count(model, brep, dr.mesh.n_elements).mesh, "element", dmodel,
                               dr.variation.name))
                if kind == "vm305":
                    qm = hetcad_mesh(model, resolution, alpha, element="triangle6")
                    meshes.append(("hetcad, triangle6, graded deck", qm, "graded", model, "composition"))
                    uq = quadratic_mesh(constant_for_count(model, brep, qm.n_elements).mesh, model)
                    meshes.append(("uniform triangle6, graded deck (same count)", uq, "graded", model,
                                   "composition"))
                    qr = mesh_model(model, resolution, alpha, element="triangle6", triangulation="delaunay",
                                    variation="log-properties")
                    qmodel = with_variation(model, qr.variation)
                    meshes.append(("hetcad, delaunay, log-properties, triangle6, graded deck", qr.mesh, "graded",
                                   qmodel, qr.variation.name))
                    uq2 = quadratic_mesh(constant_for_count(model, brep, qr.mesh.n_elements).mesh, model)
                    meshes.append(("uniform triangle6, graded deck (same count as the row above)", uq2, "graded",
                                   qmodel, qr.variation.name))
            for i, (mesher, mesh, mode, gmodel, var) in enumerate(meshes):
                e = fea_errors(kind, mesh, mats, work / f"fea_{kind}_{alpha}_{i}", material_mode=mode)
                g = guarantee(mesh, gmodel, alpha, hb)
                row = {"case": kind, "alpha": alpha, "resolution": resolution, "mesher": mesher,
                       "elements": mesh.n_elements, "nodes": mesh.n_nodes, "ok": g.ok,
                       "max_variation": g.max_variation, "max_boundary_edge": g.max_boundary_edge,
                       "h_boundary": hb, "variation": var, "material_mode": mode, **e}
                out.append(row)
                log(f"  {kind} alpha {alpha} {mesher}: {mesh.n_elements} el, error {e['max_rel_error']:.3e}")
    return out


# ---------------------------------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------------------------------
def _mib(v: Any) -> Any:
    return None if v is None else float(v)


def _verdict(r: dict[str, Any]) -> str:
    var_ok = r["max_variation"] <= r["alpha"] * (1 + 1e-9) + 1e-12
    bnd_ok = r["max_boundary_edge"] <= r["h_boundary"] * (1 + 1e-6)
    if var_ok and bnd_ok:
        return "met"
    return "NOT met: " + " and ".join(w for w, ok in (("variation", var_ok), ("boundary edges", bnd_ok))
                                      if not ok)


def report_compare(rows: list[dict[str, Any]], command: str, seconds: float) -> str:
    head = ["model", "res", "alpha", "mesher", "elements", "nodes", "mesh s", "mesh+deck s",
            "RSS delta MiB", "tracemalloc MiB", "min angle", "mean min angle", "max variation", "max bnd edge / h_b",
            "bnd deviation / h_b", "guarantee", "tuning s (runs)", "load avg"]
    body = []
    for r in rows:
        if "elements" not in r:
            body.append([r["model"], r.get("resolution"), r.get("alpha"), r["mesher"], "-", "-", "-", "-",
                         "-", "-", "-", "-", "-", "-", "-", "not met: " + r.get("note", "no passing parameter"),
                         f"{r.get('tuning_s', float('nan')):.1f} ({r.get('attempts', 0)})", "-"])
            continue
        body.append([r["model"], r["resolution"], r["alpha"], r["mesher"], r["elements"], r["nodes"],
                     float(r["mesh_s"]), float(r["deck_s"]), _mib(r["rss_mib"]), _mib(r["tracemalloc_mib"]),
                     float(r["min_angle"]), float(r["mean_min_angle"]) if "mean_min_angle" in r else "-",
                     float(r["max_variation"]),
                     float(r["max_boundary_edge"] / r["h_boundary"]),
                     float(r["boundary_deviation"] / r["h_boundary"]) if "boundary_deviation" in r else "-",
                     _verdict(r),
                     f"{r['tuning_s']:.1f} ({r['attempts']})" if "tuning_s" in r else "-",
                     f"{r.get('load1', float('nan')):.1f}"])
    ratios = []
    by_model: dict[str, dict[str, dict[str, Any]]] = {}
    for r in rows:
        by_model.setdefault(r["model"], {})[r["mesher"]] = r
    for model, d in by_model.items():
        for hk in ["hetcad", "hetcad (delaunay)", 'hetcad (smooth="poorest")',
                   "hetcad (chord tolerance = Gmsh's deviation)",
                   "hetcad (delaunay, chord tolerance = Gmsh's deviation)"] + [
                       k for k in d if k.startswith(("hetcad (max_level", "hetcad (delaunay, max_level"))]:
            h = d.get(hk)
            for key in ("gmsh (size field)", "gmsh (size field, h_b = hetcad's)"):
                gm = d.get(key)
                if h and gm and "elements" in gm and "elements" in h:
                    ratios.append([model, hk, key, h["elements"] / gm["elements"], h["mesh_s"] / gm["mesh_s"],
                                   h["deck_s"] / gm["deck_s"],
                                   h["mesh_s"] / (gm["mesh_s"] + gm["tuning_s"])])
    text = [
        machine_markdown(),
        "",
        f"Reproduce: `{command}` (this run: {seconds:.0f} s wall in total).",
        "",
        "Guarantee: every element's composition variation (meshing.verify.element_variation: 28-point "
        "lattice per triangle, each point with the element's region) <= alpha, and no material-boundary "
        "edge (outer boundary, holes, interfaces) longer than the quadtree's finest size "
        "h_b = size / 2^resolution. Gmsh: size field h = factor * alpha / |grad M| (finite differences on "
        "a 256-cell background grid, 3x3 max filter), capped by h_b + 0.5 * distance to the boundaries, "
        "boundary curves <= h_b; the factor is bisected to the largest passing value (tuning runs listed). "
        "Where hetcad's own mesh has boundary edges longer than h_b (straight boundaries lying on "
        "quadrant sides are not refined by the quadtree), a second Gmsh row is tuned to hetcad's largest "
        "boundary edge instead of h_b (same variation bound). "
        "Uniform: Gmsh with a constant size, bisected to the largest passing size (<= h_b). hetcad is "
        "measured with the same check and shown as it comes out (not tuned). "
        + " ".join(f"{k}: hetcad only ({v})." for k, v in PEERLESS.items()),
        "",
        "'bnd deviation' = largest distance from the midpoint of a boundary or interface edge to the true "
        "curve (benchmarks.common.boundary_deviation, the same for all meshers): hetcad's chords follow "
        "its chord tolerance, Gmsh's are as long as the size field allows. Where Gmsh's deviation is "
        "larger, a second hetcad row uses it as the chord tolerance (the same guarantee and the same "
        "geometric error). "
        "Times are wall seconds, the best of " + str(REPEATS) + " runs (one run when it takes over "
        + f"{REPEAT_LIMIT:g} s), every run of every mesher with Python's cyclic collector paused "
        "(hetcad.pipeline.collector_paused: a full collection of the imports' ~370k objects lands in no "
        "one's time); 'mesh' = model -> Mesh with compositions (Gmsh: size field + "
        "one Gmsh run at the tuned value + conversion), 'mesh+deck' adds writing the CalculiX .inp. "
        "'RSS delta' = process peak RSS during the mesh call minus RSS before it (peak reset through "
        "/proc/self/clear_refs; includes C/C++ memory of OCCT and Gmsh; all meshers run in one process, "
        "so memory freed by an earlier run and kept by the allocator is reused and not counted: 0 means "
        "no growth; bench_scaling.py runs each point in a fresh process); 'tracemalloc' = peak of "
        "Python allocations in a second, traced run (does not see OCCT/Gmsh C++ memory). Min angle in "
        "degrees (meshing.quality); 'mean min angle' = the mean over the elements of each one's smallest "
        "angle. 'hetcad (smooth=\"poorest\")' = the default templates with the delaunay mode's smoothing "
        "scope (the nodes of the elements below the quality bound only, no flips). 'load avg' = 1-minute "
        "load average after the run (2 CPUs here).",
        "",
        table(head, body),
    ]
    fields = [(r["model"], r["mesher"], r["field_s"], r["mesh_s"]) for r in rows if "field_s" in r]
    if fields:
        text += ["", "Of Gmsh's 'mesh s', its size field (the composition gradient on the 256-cell grid, best of "
                 f"{REPEATS}): " + "; ".join(f"{m} ({me}) {fs:.3f} of {ms:.3f} s" for m, me, fs, ms in fields)
                 + "."]
    if ratios:
        text += ["", "Ratios hetcad / Gmsh (size field) at the same settings (< 1: hetcad smaller/faster):", "",
                 table(["model", "hetcad", "vs", "elements", "mesh time", "mesh+deck time",
                        "mesh time vs Gmsh incl. tuning"],
                       ratios)]
    return "\n".join(text)


def report_fea(rows: list[dict[str, Any]], command: str) -> str:
    head = ["case", "alpha", "res", "mesher", "elements", "nodes", "guarantee", "max variation",
            "result", "max rel. error"]
    body = []
    for r in rows:
        if r["case"] == "vm305":
            res = "sigma_yy = " + ", ".join(f"{v:.4f}" for v in r["sigma_yy"])
        else:
            res = f"rms rel. error {r['rms_rel_error']:.2e}"
        body.append([r["case"], r["alpha"], r["resolution"], r["mesher"], r["elements"], r["nodes"],
                     _verdict(r), float(r["max_variation"]), res,
                     f"{r['max_rel_error']:.2e}"])
    return "\n".join([
        f"Reproduce: `{command}`. Solver: ccx 2.20 through hetcad's deck writer (one material per element "
        "from its mean composition, Voigt) for every mesh; Gmsh meshes are converted into hetcad Mesh "
        "objects with compositions from the model.",
        "",
        "- vm305: ANSYS VM305, unit plate, E = exp(beta x) (beta = ln 8), nu = 0.3, plane strain, "
        "u_y = 0 bottom, u_y = 0.2 top, u_x = 0 at (0, 0). sigma_yy: ccx nodal stresses interpolated "
        "linearly at x = 0, 0.5, 1 (y = 0.1 .. 0.9, averaged) vs exact 0.2198, 0.6216, 1.7582; error = "
        "largest relative error of the three.",
        "- heat: unit plate, k = exp(beta x), T = 0 at x = 0, T = 100 at x = 1, insulated sides; exact "
        "T(x) = 100 (1 - exp(-beta x)) / (1 - exp(-beta)); error = largest nodal |T - T_exact| / 100.",
        "- 'uniform (same count)': Gmsh constant size chosen for about hetcad's element count; "
        "'uniform (same count as log-properties)': for the element count of the row above it.",
        "- 'hetcad, variation log-properties': `mesh_model(..., variation=\"log-properties\")`, alpha bounds "
        "ln E and ln k (Euclidean norm over the properties) instead of the composition: no element's "
        "properties vary by more than a factor exp(alpha). Its rows and the uniform row after it measure "
        "'guarantee' and 'max variation' on that metric.",
        "- 'triangle6, graded deck' (VM305): 6-node triangles, deck `material_mode=\"graded\"` (the "
        "composition carried as nodal temperature, E tabulated over it, so E varies inside elements); the "
        "uniform row is Gmsh's mesh of the same count with mid-side nodes added.",
        "- 'hetcad, delaunay': `triangulation=\"delaunay\"`; 'hetcad, delaunay, log-properties': both options, "
        "linear triangles (on these plates ln E and ln k are linear in x, so its sizes are close to uniform: "
        "against its uniform row it measures the mesh's regularity, not where it refines); 'hetcad, "
        "delaunay, log-properties, triangle6, graded deck' (VM305): both options and 6-node triangles with "
        "the graded deck; each is followed by its uniform mesh of the same count.",
        "- heat on a uniform structured mesh (equal squares split in two, e.g. a quadtree of one level) is "
        "nodally exact to ccx's precision for this law, whatever the element count (measured 5e-7 from 64 "
        "to 8192 elements; graded columns x -> x^1.3, 512 elements: 3.2e-4): with k = exp(beta x) every "
        "column's element-averaging error is the same factor, which cancels in T. Rows near 5e-7 show "
        "that cancellation, not a general accuracy.",
        "",
        table(head, body),
        "",
        "Error against the uniform mesh of the same element count (the next 'uniform ... same count' row "
        "of the same case, alpha and resolution): below 1 where hetcad is more accurate.",
        "",
        table(["case", "alpha", "res", "hetcad mesher", "elements", "uniform elements", "error ratio"],
              [p[:7] for p in fea_pairs(rows)]),
        "",
        fea_reading(rows),
    ])


FEA_CANCELLATION = 1e-5
"""An error below this is the heat plate's structured-mesh cancellation (nodally exact, see the FEA
section's notes), not an accuracy a graded mesh can be credited with."""


def fea_pairs(rows: list[dict[str, Any]]) -> list[list[Any]]:
    """``[case, alpha, res, hetcad mesher, elements, uniform elements, error ratio, hetcad's error]`` for
    every hetcad row
    of ``rows``, against the first later row of the same case, alpha and resolution whose mesher is a
    uniform mesh "same count"."""
    out = []
    for i, r in enumerate(rows):
        if not r["mesher"].startswith("hetcad"):
            continue
        for u in rows[i + 1:]:
            if (u["case"], u["alpha"], u["resolution"]) != (r["case"], r["alpha"], r["resolution"]):
                break
            if u["mesher"].startswith("uniform") and "same count" in u["mesher"]:
                out.append([r["case"], r["alpha"], r["resolution"], r["mesher"], r["elements"], u["elements"],
                            round(float(r["max_rel_error"]) / float(u["max_rel_error"]), 3),
                            float(r["max_rel_error"])])
                break
    return out


def fea_reading(rows: list[dict[str, Any]]) -> str:
    """How many hetcad variants beat their uniform mesh of the same count, per case and variant."""
    pairs = fea_pairs(rows)
    lines = ["Reading (from the ratios):"]
    for case in ("vm305", "heat"):
        for mesher in dict.fromkeys(p[3] for p in pairs if p[0] == case):
            sel = [p for p in pairs if p[0] == case and p[3] == mesher]
            rs = [p[6] for p in sel]
            exact = sum(p[7] < FEA_CANCELLATION for p in sel)
            lines.append(f"- {case}, {mesher}: below the uniform mesh in {sum(v < 1 for v in rs)} of {len(rs)} "
                         f"(ratios {min(rs):.2f}-{max(rs):.2f})"
                         + (f"; {exact} of them at the structured mesh's cancellation (error below "
                            f"{FEA_CANCELLATION:g})" if exact else ""))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a fast subset (coarser, two models)")
    ap.add_argument("--no-results", action="store_true", help="do not edit benchmarks/RESULTS.md")
    ap.add_argument("--out", default=None, help="work directory for decks (default: a temp dir)")
    ap.add_argument("--models", default=None, help="comma-separated example names")
    ap.add_argument("--json", default=None, help="also write all rows to this JSON file")
    ap.add_argument("--no-fea", action="store_true", help="skip the FEA error study")
    ap.add_argument("--merge", default=None,
                    help="JSON of an earlier run (--json): keep its rows for the models (and, with "
                         "--no-fea, the FEA rows) not measured in this run")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    work = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="hetcad_bench_"))
    names = [m for m in MODELS if args.models is None or m[0] in args.models.split(",")]
    if args.quick:
        names = [m for m in names if m[0] in ("paper_h2", "vm305_plate")] or names[:2]
    steps = 2 if args.quick else 3
    cmd = "/work/venv/bin/python benchmarks/bench_vs_gmsh.py" + (" --quick" if args.quick else "")
    if args.merge:
        cmd += (" --models " + ",".join(n for n, _l, _f in names) + (" --no-fea" if args.no_fea else "")
                + " --merge EARLIER_RUN.json")
    rows: list[dict[str, Any]] = []
    fea: list[dict[str, Any]] = []
    if args.merge:
        old = json.loads(Path(args.merge).read_text())
        labels = {label for _n, label, _f in names}
        rows = [r for r in old.get("compare", []) if r["model"] not in labels]
        if args.no_fea:
            fea = list(old.get("fea", []))

    def save(final: bool) -> None:
        # written after every step, so an interrupted run still leaves what it measured
        seconds = time.perf_counter() - t0
        if args.json:
            Path(args.json).write_text(json.dumps({"compare": rows, "fea": fea}, indent=1, default=float))
        if not args.no_results:
            secs = {}
            if rows:
                secs["## hetcad vs Gmsh vs uniform"] = report_compare(rows, cmd, seconds) + (
                    "" if final else "\n\n(Run interrupted or still running: models not listed were not measured.)")
            if fea:
                secs["## FEA error"] = report_fea(fea, cmd)
            if secs:
                replace_sections(secs)

    if not args.no_fea:
        # resolution 5 with every alpha; resolution 6 too (hetcad's VM305 error is bound by the size of
        # its elements along x = 0, which the resolution sets, whatever alpha)
        for fea_res, alphas in ([(4, [0.1])] if args.quick else [(5, [0.2, 0.1, 0.05]), (6, [0.2, 0.1])]):
            print(f"FEA errors (resolution {fea_res}, alpha {alphas})")
            fea += fea_study(fea_res, alphas, work / f"fea{fea_res}", steps=steps)
            save(False)
    for name, label, fixed in names:
        try:
            ex = load_example(name)
        except FileNotFoundError as exc:
            print(f"{name}: skipped ({exc})")
            continue
        opts = dict(fixed) if fixed else example_options(ex)
        res, alpha = int(opts.get("resolution", 7)), float(opts.get("alpha", 0.1))
        if args.quick:
            res = min(res, 6)
        print(f"{label} ({name}): resolution {res}, alpha {alpha}", flush=True)
        rows += compare_model(name, label, res, alpha, work / name, steps=steps,
                              uniform_cap=100_000 if args.quick else 200_000,
                              peers=name not in PEERLESS)
        save(name == names[-1][0])
    print(f"done in {time.perf_counter() - t0:.0f} s; decks in {work}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
