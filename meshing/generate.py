"""``generate_mesh``: the balanced material quadtree -> a finished :class:`meshing.mesh.Mesh`.

Stages: :func:`meshing.triangulate.triangulate` (conforming triangles, optionally quads), then
:func:`meshing.smooth.smooth` (quality-driven relocation that keeps fidelity), then element kinds,
compositions and named node/edge sets.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from hetcad.errors import MeshingError
from meshing.mesh import ElementBlock, Mesh
from meshing.protocol import MeshableModel
from meshing.smooth import flip_edges, lattice_guard, region_lipschitz, smooth as _smooth
from meshing.tree import MaterialQuadtree
from meshing.triangulate import triangulate
from meshing.verify import weighted_points

__all__ = ["generate_mesh", "DUNAVANT7"]

log = logging.getLogger("hetcad")

# 7-point Dunavant rule (degree 5): barycentric coordinates (7, 3) and weights (7,) summing to 1
_a1, _b1 = 0.059715871789770, 0.470142064105115
_a2, _b2 = 0.797426985353087, 0.101286507323456
DUNAVANT7 = (
    np.array([[1 / 3, 1 / 3, 1 / 3],
              [_a1, _b1, _b1], [_b1, _a1, _b1], [_b1, _b1, _a1],
              [_a2, _b2, _b2], [_b2, _a2, _b2], [_b2, _b2, _a2]]),
    np.array([0.225] + [0.132394152788506] * 3 + [0.125939180544827] * 3),
)
_g = np.array([-np.sqrt(3 / 5), 0.0, np.sqrt(3 / 5)])
_gw = np.array([5 / 9, 8 / 9, 5 / 9])
_GU, _GV = [a.ravel() for a in np.meshgrid(_g, _g)]
_GW = np.outer(_gw, _gw).ravel()

KINDS = ("triangle", "triangle6", "quad")
TRIANGULATIONS = ("templates", "delaunay")
SMOOTHINGS = ("full", "poorest")
"""The smoothing scopes (``generate_mesh(smooth=...)``): ``"full"`` relocates every node of the quality zone
(with edge flips before and after, then the lattice guard of :func:`meshing.smooth.lattice_guard`), the
templates mode's default; ``"poorest"`` only the nodes of the elements whose smallest angle is below the
quality bound + :data:`meshing.delaunay.DELAUNAY_SMOOTH_MARGIN`, no flips, then a check on the 28-point
lattice (:func:`meshing.delaunay.smooth_delaunay`), the delaunay mode's default. Measured on the turbine
blade (4, 0.5), templates, 8970 elements, idle machine, stage best of 5, three runs each on the session-10
code with this branch added (the session-11 speed-ups make "full" ~4 % faster): full 154-164 ms, poorest
22-25 ms; smallest angle 26.55 / 26.16, mean smallest angle 45.76 / 43.28, 5th percentile 32.60 / 29.11 degrees.
"poorest" makes no flips: with ``min_angle=0`` (the plain CDT pieces) a sliver between fixed nodes stays
(plate with holes (6, 0.1): smallest angle 0.12 degrees, against 11.77 with "full")."""


def _element_composition(model: MeshableModel, P: NDArray[np.float64], E: NDArray[np.int64],
                         reg: NDArray[np.int64]) -> NDArray[np.float64]:
    """Mean composition over each element: 7-point Dunavant on triangles, 3x3 Gauss (Jacobian-weighted)
    on bilinear quads; each point evaluated with the element's region (the Dunavant and Gauss points are
    all inside the element: no point is shared with a neighbour). The points and the Jacobians'
    derivatives by :func:`meshing.verify.weighted_points`, ``np.einsum("pc,mcd->mpd", ...)`` bit for bit
    (turbine blade (4, 0.5), 8970 triangles: 2.9 -> 0.55 ms of the 12 ms here)."""
    k = model.n_materials
    if len(E) == 0:
        return np.zeros((0, k))
    X = P[E]
    if E.shape[1] == 3:
        bary, w = DUNAVANT7
        pts = weighted_points(bary, X)
        wts = np.broadcast_to(w, (len(E), len(w)))
    else:
        u, v = (_GU + 1) / 2, (_GV + 1) / 2
        N = np.column_stack([(1 - u) * (1 - v), u * (1 - v), u * v, (1 - u) * v])
        dNu = np.column_stack([-(1 - v), 1 - v, v, -v])
        dNv = np.column_stack([-(1 - u), -u, u, 1 - u])
        pts = weighted_points(N, X)
        xu = weighted_points(dNu, X)
        xv = weighted_points(dNv, X)
        J = xu[..., 0] * xv[..., 1] - xu[..., 1] * xv[..., 0]
        wts = _GW[None, :] * J
        wts = wts / wts.sum(axis=1, keepdims=True)
    p = pts.shape[1]
    comp = model.compositions(pts.reshape(-1, 2), np.repeat(reg, p)).reshape(len(E), p, k)
    return np.einsum("mp,mpk->mk", wts, comp)


SNAP_CHECKED = 0.2
"""Snap values below this (the default) are covered by a small fuzz run only (tests/test_snap_small.py;
tests/test_fuzz.py runs the default): their meshes are checked for conformity
(:func:`meshing.verify.conformity_problems`) before they are returned."""


def generate_mesh(
    model: MeshableModel,
    tree: MaterialQuadtree,
    *,
    element: str = "triangle",
    chord_tolerance: float | None = None,
    snap: float = 0.2,
    smooth: bool | str = True,
    smoothing_iterations: int = 2,
    min_angle: float = 26.0,
    progress: Callable[[str, int, int], None] | None = None,
    smooth_templates: bool = False,
    triangulation: str = "templates",
    past_depth: int | None = None,
) -> Mesh:
    """Mesh a BALANCED material quadtree of ``model``.

    element : ``"triangle"`` (3-node), ``"triangle6"`` (6-node; mid-side nodes of boundary edges on the
        true curves via ``model.project``, interior ones at the chord midpoints) or ``"quad"``
        (quad-dominant: undeformed Homo quadrants without hanging midpoints become one 4-node quad, the
        rest triangles).
    chord_tolerance : largest chord-to-curve distance; default ``min(1e-2 * h, 5e-5 * model size)``
        (``h`` the finest Het-Bound leaf side, see :data:`meshing.triangulate.CHORD_REL`). The largest
        chord is ``tree.finest_size``.
    snap : grid points closer than ``snap`` x local leaf side to the boundary move onto it (0 disables).
        Only the leaf pieces snap: ``element="quad"``, ``min_angle=0`` and a zone run that Triangle's
        result rejects; the default triangle meshes of both triangulations run over the region pieces
        (:data:`meshing.triangulate.TEMPLATES_WITHOUT_PIECES`, ``DELAUNAY_WITHOUT_PIECES``) and snap nothing.
        Below the default 0.2 the mesh is checked for conformity and a :class:`MeshingError` raised if it
        has hanging nodes (a safety net, see :data:`SNAP_CHECKED`; the known cause, template leaves grazed
        by the boundary, is fixed in :func:`meshing.triangulate.triangulate`).
    min_angle : quality bound (degrees, 0..34, 0 disables) of the Triangle run over the cut leaves
        and the template leaves around them (:func:`meshing.triangulate.triangulate`, step 4).
    smooth / smoothing_iterations : quality-driven relocation (:func:`meshing.smooth.smooth`) with the
        tree's ``alpha`` as fidelity limit. ``True``: the triangulation's own scope (``"full"`` with the
        templates, ``"poorest"`` with ``"delaunay"``); ``"full"`` / ``"poorest"`` choose it
        (:data:`SMOOTHINGS`: every zone node with flips and the lattice guard, or only the nodes of the
        elements below the quality bound + a margin, about 6x cheaper on the turbine blade for ~2.5
        degrees less mean smallest angle); ``False`` none. With ``element="quad"``, ``"poorest"`` moves no
        quad node. Two iterations by default: measured on the plate with holes,
        the paper example and the twin part, a third and fourth raise the mean smallest angle by 0.05
        degrees (43.02 -> 43.07 on the plate) and leave the smallest angle as it is, for twice the time.
    progress : optional callback ``progress(stage, done, total)`` (stages triangulate, smooth,
        compositions, done).
    smooth_templates : also move the nodes that only template elements use (default False: those are
        already at least 26.57 degrees; moving them cost 24 s of 30 on a 1.4-million-element mesh).
    triangulation : ``"templates"`` (default, the paper's): template triangles in the Homo quadrants, one
        quality Delaunay run (Triangle) over the cut leaves and two layers of leaves around them.
        ``"delaunay"`` (beyond the paper): every leaf in that one Triangle run, with no element size
        limit from the leaves; elements are refined until each meets alpha (sampled on the 28-point
        lattice of :func:`meshing.verify.element_variation` unless it lies inside one leaf, whose d_max
        already bounds it) and the quality bound, so sizes grade continuously instead of by powers of 2
        (fewer elements for the same guarantee; unstructured everywhere; triangles only, no ``"quad"``).
    past_depth : levels past the depth limit down to which the elements in leaves it left above alpha are
        refined by alpha (default 2, :data:`meshing.delaunay.DELAUNAY_PAST_DEPTH`; 0: not past it, the
        templates keep their template elements there; see :func:`meshing.triangulate.triangulate`).

    Returns a :class:`Mesh` with node/element compositions, node_sets and edge_sets for every named
    curve (edge sets list all elements along the curve, both sides on an interface), and ``info``
    (options, counts, timings in seconds).
    """
    if element not in KINDS:
        raise MeshingError(f"generate_mesh: element must be one of {KINDS}, got {element!r}")
    if triangulation not in TRIANGULATIONS:
        raise MeshingError(f"generate_mesh: triangulation must be one of {TRIANGULATIONS}, got {triangulation!r}")
    if triangulation == "delaunay" and element == "quad":
        raise MeshingError('generate_mesh: element "quad" needs triangulation "templates" (the quads are '
                           'template quadrants; "delaunay" makes triangles only)')
    if not (isinstance(smooth, bool) or smooth in SMOOTHINGS):
        raise MeshingError(f"generate_mesh: smooth must be True, False or one of {SMOOTHINGS}, got {smooth!r}")
    if triangulation == "delaunay" and not min_angle > 0:
        raise MeshingError('generate_mesh: triangulation "delaunay" needs min_angle > 0 (it is one Triangle '
                           'quality run; min_angle 0 is the paper\'s plain CDT with templates)')
    t0 = time.perf_counter()
    timings: dict[str, float] = {}

    stages = {"triangulate": 0, "smooth": 1, "compositions": 2, "done": 3}

    def report(stage: str, f: float) -> None:
        if progress is not None:
            progress(stage, stages[stage], 3)

    report("triangulate", 0.0)
    zone_opts: dict[str, Any] = {"ring_layers": None, "zone_area": math.inf} if triangulation == "delaunay" else {}
    tri = triangulate(model, tree, chord_tolerance=chord_tolerance, snap=snap, quads=(element == "quad"),
                      min_angle=min_angle, past_depth=past_depth, **zone_opts)
    timings["triangulate"] = time.perf_counter() - t0
    ctol = tri.info["chord_tolerance"]
    P = tri.points
    smooth_stats: dict[str, Any] = {}
    scope = smooth if isinstance(smooth, str) else ("poorest" if triangulation == "delaunay" else "full")
    if smooth and smoothing_iterations > 0 and scope == "poorest":
        # the poorest elements' nodes only, no flips, checked on the 28-point lattice afterwards; with the
        # templates the nodes of template elements only (and of quads) stay put, as in the full scope
        from meshing.delaunay import DELAUNAY_SMOOTH_MARGIN, smooth_delaunay
        from meshing.triangulate import ZONE_MAX_ANGLE

        report("smooth", 0.4)
        t1 = time.perf_counter()
        keep = tri.fixed if tri.structured is None or smooth_templates else (tri.fixed | tri.structured)
        # the elements below the quality bound; without one (min_angle 0: the templates' plain CDT pieces,
        # whose angles go down to a few degrees) below the default bound, 26 degrees: a bound of 0 would
        # smooth next to nothing (plate with holes (6, 0.1), min_angle 0: mean smallest angle 38.58
        # unsmoothed, 38.58 with the bound 0 (elements below 0 + 1 degree), 38.70 with 26; its
        # 0.12-degree sliver between fixed nodes stays either way: only the full scope's flips mend it,
        # to 11.77)
        bound = min(float(min_angle), ZONE_MAX_ANGLE) if min_angle > 0 else 26.0
        if len(tri.quads):
            keep = keep.copy()
            keep[tri.quads.ravel()] = True
        P, smooth_stats = smooth_delaunay(model, P, tri.triangles, tri.tri_region, tri.curve_nodes, keep,
                                          alpha=float(tree.alpha), chord_tolerance=ctol,
                                          iterations=smoothing_iterations,
                                          below=bound + DELAUNAY_SMOOTH_MARGIN)
        timings["smooth"] = time.perf_counter() - t1
    elif smooth and smoothing_iterations > 0:
        report("smooth", 0.4)
        t1 = time.perf_counter()
        cons = np.vstack([np.column_stack([cn[:-1], cn[1:]]) for cn in tri.curve_nodes if len(cn) >= 2]
                         or [np.zeros((0, 2), np.int64)])
        # by default only the elements that touch a node some zone/CDT triangle uses take part (the nodes
        # of template elements only stay put, so the rest would be work without effect)
        if smooth_templates or tri.structured is None:
            act_t = np.ones(len(tri.triangles), bool)
            act_q = np.ones(len(tri.quads), bool)
        else:
            act_t = ~tri.structured[tri.triangles].all(axis=1)
            act_q = ~tri.structured[tri.quads].all(axis=1) if len(tri.quads) else np.zeros(0, bool)
        fixed = tri.fixed if (smooth_templates or tri.structured is None) else (tri.fixed | tri.structured)
        T_ = tri.triangles[act_t]
        treg_a = tri.tri_region[act_t]
        Q_a, qreg_a = tri.quads[act_q], tri.quad_region[act_q]
        fstats = []
        # the elements' variations (exact, NaN where stale) and upper bounds where stale (inf: none),
        # passed from stage to stage
        V: Any = None
        U: Any = None
        A: Any = None  # the triangles' smallest angles, kept up to date by each stage
        nt = len(T_)
        lips = region_lipschitz(model)  # once for the three stages
        P_in, T_in = P, T_.copy()
        for rnd in range(2):
            T_, fs_ = flip_edges(model, P, T_, treg_a, cons, alpha=float(tree.alpha),
                                 variation=None if V is None else V[:nt],
                                 variation_bound=None if U is None else U[:nt], angles=A, lipschitz=lips)
            Vt, Ut, A = fs_.pop("variation"), fs_.pop("variation_bound"), fs_.pop("angles")
            V = Vt if V is None else np.concatenate([Vt, V[nt:]])
            U = Ut if U is None else np.concatenate([Ut, U[nt:]])
            fstats.append(fs_)
            if rnd == 1:
                break
            whole = len(V) == nt + len(Q_a)
            P, smooth_stats = _smooth(model, P, T_, treg_a, tri.curve_nodes, fixed,
                                      alpha=float(tree.alpha), chord_tolerance=ctol, quads=Q_a,
                                      quad_region=qreg_a, iterations=smoothing_iterations,
                                      variation=V if whole else None,
                                      variation_bound=U if whole else np.full(nt + len(Q_a), np.inf),
                                      tri_angles=A, lipschitz=lips)
            V, U, A = smooth_stats.pop("variation"), smooth_stats.pop("variation_bound"), smooth_stats.pop("tri_angles")
        # the flips and moves tested fidelity on 10 points a triangle: the changed elements on the
        # guarantee's 28-point lattice, moves put back where they broke it
        P, T_, gstats = lattice_guard(model, P_in, P, T_in, T_, treg_a, alpha=float(tree.alpha), quads=Q_a,
                                      quad_region=qreg_a, lipschitz=lips, variation=V, variation_bound=U)
        T_full = tri.triangles.copy()
        T_full[act_t] = T_
        tri.triangles = T_full
        smooth_stats = dict(smooth_stats, flips=[f["flips"] for f in fstats], lattice_guard=gstats)
        timings["smooth"] = time.perf_counter() - t1
    report("compositions", 0.8)
    t2 = time.perf_counter()
    T, Q = tri.triangles, tri.quads
    treg, qreg = tri.tri_region, tri.quad_region
    # curve edges (consecutive nodes along each curve)
    n_curves = len(tri.curve_nodes)
    cedges = [np.column_stack([cn[:-1], cn[1:]]) if len(cn) >= 2 else np.zeros((0, 2), np.int64)
              for cn in tri.curve_nodes]
    blocks: list[ElementBlock] = []
    if element == "triangle6":
        e = np.vstack([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
        key = np.sort(e, axis=1)
        uk, inv = np.unique(key, axis=0, return_inverse=True)
        inv = inv.ravel()
        mids = 0.5 * (P[uk[:, 0]] + P[uk[:, 1]])
        # boundary/interface edges on a curve: mid-side node on the true curve
        if n_curves:
            ce = np.vstack(cedges)
            cid = np.concatenate([np.full(len(c), i) for i, c in enumerate(cedges)]).astype(np.int64)
            ck = np.sort(ce, axis=1)
            W = max(len(P), 1)
            ukey = uk[:, 0] * W + uk[:, 1]
            ckey = ck[:, 0] * W + ck[:, 1]
            pos = np.searchsorted(ukey, ckey)
            ok = (pos < len(ukey))
            ok[ok] = ukey[pos[ok]] == ckey[ok]
            if ok.any():
                mids[pos[ok]] = model.project(mids[pos[ok]], cid[ok])
        mid_id = len(P) + inv.reshape(3, -1).T
        nodes6 = np.column_stack([T, mid_id])
        P = np.vstack([P, mids])
        blocks.append(ElementBlock("triangle6", nodes6))
        block_regs = [treg]
    else:
        block_regs = []
        if len(T):
            blocks.append(ElementBlock("triangle", T))
            block_regs.append(treg)
        if len(Q):
            blocks.append(ElementBlock("quad", Q))
            block_regs.append(qreg)
    reg = np.concatenate(block_regs).astype(np.int64) if block_regs else np.zeros(0, np.int64)
    n_nodes = len(P)
    # element compositions (corner geometry)
    ec = [_element_composition(model, P, b.corners, r) for b, r in zip(blocks, block_regs)]
    element_composition = np.vstack(ec) if ec else np.zeros((0, model.n_materials))
    # node composition: region of the node's first element in block order
    first = np.full(n_nodes, np.iinfo(np.int64).max, dtype=np.int64)
    off = 0
    for b in blocks:
        m = b.n_elements
        np.minimum.at(first, b.nodes.ravel(), np.repeat(off + np.arange(m), b.nodes.shape[1]))
        off += m
    if (first == np.iinfo(np.int64).max).any():
        raise MeshingError("generate_mesh: a mesh node belongs to no element (internal error)")
    node_composition = model.compositions(P, reg[first])
    # named sets
    edges, owner = [], []
    off = 0
    for b in blocks:
        c = b.corners
        nc = c.shape[1]
        for j in range(nc):
            edges.append(np.sort(np.column_stack([c[:, j], c[:, (j + 1) % nc]]), axis=1))
            owner.append(np.column_stack([off + np.arange(b.n_elements), np.full(b.n_elements, j)]))
        off += b.n_elements
    edges_a = np.vstack(edges)
    owner_a = np.vstack(owner)
    W = max(n_nodes, 1)
    ekey = edges_a[:, 0] * W + edges_a[:, 1]
    eorder = np.argsort(ekey, kind="stable")
    ekey_s = ekey[eorder]
    node_sets: dict[str, list[NDArray[np.int64]]] = {}
    edge_sets: dict[str, list[NDArray[np.int64]]] = {}
    for ci, curve in enumerate(tri.disc.curves):
        if not curve.names or len(cedges[ci]) == 0:
            continue
        ce = np.sort(cedges[ci], axis=1)
        ck = ce[:, 0] * W + ce[:, 1]
        lo = np.searchsorted(ekey_s, ck, side="left")
        hi = np.searchsorted(ekey_s, ck, side="right")
        # eorder[lo:hi] of every curve edge, concatenated in order (one gather)
        cnt = hi - lo
        rows = eorder[np.repeat(lo - (np.cumsum(cnt) - cnt), cnt) + np.arange(int(cnt.sum()))]
        es = owner_a[rows]
        nodes = [tri.curve_nodes[ci]]
        if element == "triangle6" and len(es):
            bl = blocks[0].nodes
            j = es[:, 1]
            nodes.append(bl[es[:, 0], 3 + j])
        for name in curve.names:
            node_sets.setdefault(name, []).extend(nodes)
            edge_sets.setdefault(name, []).append(es)
    node_sets_f = {k: np.unique(np.concatenate(v)).astype(np.int64) for k, v in sorted(node_sets.items())}
    edge_sets_f = {}
    for k, v in sorted(edge_sets.items()):
        rows = np.vstack(v)
        if len(rows):
            # np.unique(rows, axis=0) through one integer key per (element, side) row (sides < 4)
            ku = np.unique(rows[:, 0] * 4 + rows[:, 1])
            edge_sets_f[k] = np.column_stack([ku // 4, ku % 4]).astype(rows.dtype)
        else:
            edge_sets_f[k] = rows.reshape(0, 2)
    timings["assemble"] = time.perf_counter() - t2
    timings["total"] = time.perf_counter() - t0
    info: dict[str, Any] = {
        "element": element,
        "triangulation": triangulation,
        "chord_tolerance": float(ctol),
        "max_segment": float(tri.info["max_segment"]),
        "snap": float(snap),
        "smooth": bool(smooth),
        "smooth_scope": scope if smooth and smoothing_iterations > 0 else None,
        "smoothing_iterations": int(smoothing_iterations),
        "smooth_templates": bool(smooth_templates),
        "alpha": float(tree.alpha),
        "n_nodes": int(n_nodes),
        "n_elements": int(sum(b.n_elements for b in blocks)),
        "n_snapped": int(tri.info["n_snapped"]),
        "n_template_leaves": int(tri.info["n_template_leaves"]),
        "n_cdt_pieces": int(tri.info["n_cdt_pieces"]),
        "seconds": {k: float(v) for k, v in timings.items()},
        "smoothing": {k: (v if not isinstance(v, (np.integer, np.floating)) else v.item())
                      for k, v in smooth_stats.items()},
    }
    mesh = Mesh(
        points=P,
        blocks=tuple(blocks),
        element_region=reg,
        node_composition=node_composition,
        element_composition=element_composition,
        region_names=tuple(model.region_names),
        material_names=tuple(model.material_names),
        node_sets=node_sets_f,
        edge_sets=edge_sets_f,
        info=info,
    )
    if snap < SNAP_CHECKED:
        # below the default the snapping does not clear every near-boundary grid point; the template leaves
        # that the boundary grazes there (hanging nodes on their sides, e.g. a union of a circle and a
        # triangle at snap 0) are clipped by triangulate now, but the main fuzz suite covers the default
        # only, so such meshes are still checked here instead of returned broken
        from meshing.verify import conformity_problems

        problems = conformity_problems(mesh, limit=3)
        if problems:
            raise MeshingError(
                f"generate_mesh: snap={snap!r} (below the default {SNAP_CHECKED}) gave a non-conforming mesh: "
                f"{problems[0]}; use snap >= {SNAP_CHECKED}"
            )
    report("done", 1.0)
    return mesh
