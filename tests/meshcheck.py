"""Reusable checkers for meshes (conformity, boundary, regions, area, fidelity) and a tiny hand-made
balanced quadtree builder (geometric refinement only) so mesher tests do not depend on the real builder.

Every checker returns a list of problem strings (empty = fine), so tests can ``assert not problems``
and see what went wrong.
"""

from __future__ import annotations

import numpy as np
import shapely
from numpy.typing import NDArray

from meshing.mesh import ElementBlock, Mesh
from meshing.protocol import BoxState, MeshableModel
from meshing.tree import MaterialQuadtree, QuadrantType
from meshing.verify import conformity_problems, element_edges, element_variation

__all__ = [
    "check_conforming", "check_boundary", "check_regions", "check_area", "check_fidelity",
    "boundary_edges", "grid_tree", "tree_from_leaves", "in_above_alpha_leaves", "exact_project",
]


# ------------------------------------------------------------------------------------------- checks
def boundary_edges(mesh: Mesh) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Edges ``(e, 2)`` used by exactly one element, and interface edges (two elements of different
    regions) ``(f, 2)``."""
    edges, owner = element_edges(mesh)
    key = np.sort(edges, axis=1)
    uniq, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    outer = uniq[cnt == 1]
    reg = mesh.element_region[owner[:, 0]]
    rmin = np.full(len(uniq), np.iinfo(np.int64).max)
    rmax = np.full(len(uniq), -1)
    np.minimum.at(rmin, inv, reg)
    np.maximum.at(rmax, inv, reg)
    inter = uniq[(cnt == 2) & (rmin != rmax)]
    return outer, inter


def check_conforming(mesh: Mesh, tol: float | None = None) -> list[str]:
    """Conformity: every edge used by one or two elements (opposite directions), no node strictly
    inside another element's edge, all elements CCW with positive area, no duplicate nodes
    (``meshing.verify.conformity_problems``), plus: every node is used by an element and the boundary
    edges form closed loops (every boundary node has an even number of boundary edges)."""
    problems = conformity_problems(mesh, tol)
    used = np.zeros(mesh.n_nodes, bool)
    for b in mesh.blocks:
        used[b.nodes.ravel()] = True
    if not used.all():
        problems.append(f"{int((~used).sum())} nodes are not used by any element")
    outer, _ = boundary_edges(mesh)
    deg = np.bincount(outer.ravel(), minlength=mesh.n_nodes)
    odd = np.flatnonzero(deg % 2)
    if len(odd):
        problems.append(f"boundary is not closed at nodes {odd[:10].tolist()}")
    return problems


def _curve_distance(model: MeshableModel, pts: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance of each point to the nearest TRUE boundary curve (model.project over every curve)."""
    size = model.tolerances.size
    disc = model.discretise(1e-3 * size, 0.1 * size)
    best = np.full(len(pts), np.inf)
    for c in range(len(disc.curves)):
        q = model.project(pts, np.full(len(pts), c, dtype=np.int64))
        best = np.minimum(best, np.hypot(*(q - pts).T))
    return best


def check_boundary(mesh: Mesh, model: MeshableModel, tol: float) -> list[str]:
    """Every boundary edge (outer and interface) lies on the model boundary: its end points and midpoint
    are within ``tol`` of a true curve (``model.project``)."""
    outer, inter = boundary_edges(mesh)
    e = np.vstack([outer, inter])
    if len(e) == 0:
        return ["mesh has no boundary edges"]
    P = mesh.points
    pts = np.vstack([P[e[:, 0]], P[e[:, 1]], 0.5 * (P[e[:, 0]] + P[e[:, 1]])])
    d = _curve_distance(model, pts)
    bad = np.flatnonzero(d > tol)
    if len(bad):
        return [f"{len(bad)} boundary edge points farther than {tol:.3g} from the model boundary "
                f"(max {d.max():.3g}, e.g. at {pts[bad[0]].tolist()})"]
    return []


def check_regions(mesh: Mesh, model: MeshableModel, margin: float | None = None) -> list[str]:
    """No element spans two regions: the centroid of every element farther than ``margin`` from the
    boundary lies in the element's region (``model.regions_of``). ``margin`` defaults to the mesh's chord
    tolerance (the mesh boundary is only that close to the true curve: in a cusp between two tangent
    curves an element can lie between the two polylines and inside the true curve by up to that much),
    and at least 1e-6 of the model size."""
    P = mesh.points
    cents = np.vstack([P[b.corners].mean(axis=1) for b in mesh.blocks])
    if margin is None:
        margin = max(1e-6 * model.tolerances.size, 1.01 * float(mesh.info.get("chord_tolerance", 0.0)))
    reg = model.regions_of(cents)
    wrong = np.flatnonzero(reg != mesh.element_region)
    if len(wrong):
        d = _curve_distance(model, cents[wrong])
        wrong = wrong[d > margin]
    if len(wrong):
        return [f"{len(wrong)} elements lie in another region than element_region, e.g. element "
                f"{wrong[0]} (region {mesh.element_region[wrong[0]]}) centroid {cents[wrong[0]].tolist()} "
                f"in region {reg[wrong[0]]}"]
    return []


def check_area(mesh: Mesh, model: MeshableModel, rel: float) -> list[str]:
    """The elements tile the object: |mesh area - model area| <= rel * model area; no element area <= 0."""
    a, A = mesh.area(), model.area()
    out = []
    if abs(a - A) > rel * A:
        out.append(f"mesh area {a!r} differs from model area {A!r} by {abs(a - A) / A:.3g} (> {rel:g})")
    if (mesh.areas() <= 0).any():
        out.append(f"{int((mesh.areas() <= 0).sum())} elements have non-positive area")
    return out


def check_fidelity(mesh: Mesh, model: MeshableModel, alpha: float, order: int = 6,
                   exclude: NDArray[np.bool_] | None = None) -> list[str]:
    """Every element's composition variation d_max, measured on a dense lattice (order 6: 28 points on a
    triangle incl. corners, independent of the builder's samples) with the element's region, is
    <= alpha + 1e-12. ``exclude`` (m,) masks elements not to check (e.g. in above-alpha leaves)."""
    v = element_variation(mesh, model, order=order)
    if exclude is not None:
        v = np.where(exclude, 0.0, v)
    bad = np.flatnonzero(v > alpha + 1e-12)
    if len(bad):
        return [f"{len(bad)} elements vary more than alpha={alpha}: max {v.max():.4g} at element {int(np.argmax(v))}"]
    return []


def in_above_alpha_leaves(mesh: Mesh, tree: MaterialQuadtree) -> NDArray[np.bool_]:
    """(m,) elements that meet (touching counts) a leaf flagged ``above_alpha`` (kept only by the depth
    limit)."""
    P = mesh.points
    polys = np.concatenate([shapely.polygons(P[b.corners]) for b in mesh.blocks])
    bx = tree.boxes()[tree.above_alpha]
    out = np.zeros(len(polys), bool)
    if len(bx) == 0:
        return out
    t = shapely.STRtree(shapely.box(bx[:, 0], bx[:, 1], bx[:, 2], bx[:, 3]))
    hit, _ = t.query(polys, predicate="intersects")
    out[hit] = True
    return out


# ------------------------------------------------------------------------------------ test trees
def tree_from_leaves(model: MeshableModel, origin, size: float, max_level: int,
                     leaves: list[tuple[int, int, int]], alpha: float = 1.0) -> MaterialQuadtree:
    """A MaterialQuadtree from ``(level, ax, ay)`` leaves (anchors on the finest grid), classified with
    ``model.classify_boxes``; OUTSIDE leaves are dropped. Cells are not filled (the mesher does not read
    them)."""
    lv = np.array([l for l, _, _ in leaves], dtype=np.int8)
    an = np.array([(x, y) for _, x, y in leaves], dtype=np.int64).reshape(-1, 2)
    fs = size / 2**max_level
    lo = np.asarray(origin, float) + an * fs
    side = size / 2.0 ** lv.astype(float)
    state, reg = model.classify_boxes(np.column_stack([lo, lo + side[:, None]]))
    keep = state != int(BoxState.OUTSIDE)
    lv, an, state, reg = lv[keep], an[keep], state[keep], reg[keep]
    typ = np.where(state == int(BoxState.INSIDE), int(QuadrantType.HOMO), int(QuadrantType.HET_BOUND)).astype(np.int8)
    n = len(lv)
    return MaterialQuadtree(
        origin=np.asarray(origin, float), size=float(size), resolution=max_level, max_level=max_level,
        alpha=alpha, level=lv, anchor=an, type=typ, region=np.where(typ == int(QuadrantType.HOMO), reg, -1).astype(np.int64),
        dmax=np.zeros(n), above_alpha=np.zeros(n, bool), cell_offsets=np.zeros(n + 1, np.int64),
        cell_region=np.zeros(0, np.int64), cell_area=np.zeros(0), cell_type=np.zeros(0, np.int8),
        cell_dmax=np.zeros(0), cell_rings=[],
    )


def grid_tree(model: MeshableModel, level: int, coarse: int | None = None) -> MaterialQuadtree:
    """A balanced tree refined to ``level`` at every cut box, ``coarse`` (default level - 2) elsewhere,
    then 2:1 balanced (edge and corner neighbours). Purely geometric (alpha is ignored)."""
    xmin, ymin, xmax, ymax = model.bounds
    ext = max(xmax - xmin, ymax - ymin)
    size = ext * (1 + 2e-3)
    origin = np.array([xmin, ymin]) - 1e-3 * ext
    coarse = max(1, level - 2) if coarse is None else coarse
    M = 2**level
    fs = size / M
    leaves: dict[tuple[int, int], int] = {}  # anchor -> level (anchor unique per leaf)
    active = [(0, 0, 0)]
    while active:
        lv = np.array([a[0] for a in active]); an = np.array([(a[1], a[2]) for a in active])
        lo = origin + an * fs
        side = size / 2.0**lv
        st, _ = model.classify_boxes(np.column_stack([lo, lo + side[:, None]]))
        nxt = []
        for (l, x, y), s in zip(active, st):
            if s == BoxState.OUTSIDE and l >= 1:
                continue
            if (s == BoxState.INSIDE and l >= coarse) or (s == BoxState.CUT and l >= level):
                leaves[(x, y)] = l
                continue
            h = 2 ** (level - l - 1)
            nxt += [(l + 1, x, y), (l + 1, x + h, y), (l + 1, x, y + h), (l + 1, x + h, y + h)]
        active = nxt
    # 2:1 balance (including corner neighbours); splitting creates children of the same class
    changed = True
    while changed:
        changed = False
        # point location on the finest grid: the leaf covering cell (i, j)
        owner = {}
        for (x, y), l in leaves.items():
            owner[(x, y)] = l
        def find(i: int, j: int):
            for l in range(level, -1, -1):
                s = 2 ** (level - l)
                k = (i - i % s, j - j % s)
                if owner.get(k) == l:
                    return k, l
            return None
        split = set()
        for (x, y), l in leaves.items():
            s = 2 ** (level - l)
            for dx, dy in [(-1, 0), (s, 0), (0, -1), (0, s), (-1, -1), (s, -1), (-1, s), (s, s)]:
                i, j = x + dx, y + dy
                if not (0 <= i < M and 0 <= j < M):
                    continue
                f = find(i, j)
                if f is not None and f[1] < l - 1:
                    split.add(f[0])
        for (x, y) in sorted(split):
            l = leaves.pop((x, y))
            h = 2 ** (level - l - 1)
            for c in [(x, y), (x + h, y), (x, y + h), (x + h, y + h)]:
                leaves[c] = l + 1
            changed = True
    items = sorted((l, x, y) for (x, y), l in leaves.items())
    return tree_from_leaves(model, origin, size, level, items)


def raw_mesh(model: MeshableModel, tri) -> Mesh:
    """The bare :class:`meshing.triangulate.Triangulation` ``tri`` as a linear-triangle Mesh (zero
    compositions), for the geometric checks."""
    k = model.n_materials
    return Mesh(tri.points, (ElementBlock("triangle", tri.triangles),), tri.tri_region,
                np.zeros((len(tri.points), k)), np.zeros((len(tri.triangles), k)),
                model.region_names, model.material_names)


def triangulation_problems(model: MeshableModel, tri, rel: float) -> list[str]:
    """Conformity, regions, area (``rel``) and boundary (the triangulation's own chord tolerance) of a
    bare triangulation: an empty list when all hold."""
    mesh = raw_mesh(model, tri)
    return (check_conforming(mesh) + check_regions(mesh, model) + check_area(mesh, model, rel)
            + check_boundary(mesh, model, 1.01 * tri.info["chord_tolerance"]))


def exact_project(model: MeshableModel, points: NDArray[np.float64], ids: NDArray[np.int64]) -> NDArray[np.float64]:
    """``model.project`` through the full OCCT search (the reference the fast paths are checked against):
    the model's ``_exact_projection`` switch on for this call only."""
    model._exact_projection = True  # type: ignore[attr-defined]
    try:
        return model.project(points, ids)
    finally:
        model._exact_projection = False  # type: ignore[attr-defined]
