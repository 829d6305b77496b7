"""Structured meshes of rectangles for the exporter tests (no mesher needed).

``rectangle_mesh(W, H, nx, ny, kind, composition)`` builds a conforming mesh of [0, W] x [0, H] with
``kind`` "triangle", "triangle6" or "quad", compositions from ``composition(points (n, 2)) -> (n, k)``
(nodal values exact, element means by 5 x 5 Gauss quadrature, collapsed for triangles), named edges
"left", "right", "bottom", "top" as node sets and edge sets, and optionally two regions split at x = W/2.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from meshing.mesh import ElementBlock, Mesh

_G, _W = np.polynomial.legendre.leggauss(5)
_G = 0.5 * (_G + 1.0)
_W = 0.5 * _W


def two_material(fn: Callable[[np.ndarray], np.ndarray]) -> Callable[[np.ndarray], np.ndarray]:
    """Composition (1 - c, c) from a scalar ``c(x, y)``."""

    def comp(p: np.ndarray) -> np.ndarray:
        c = np.clip(fn(p), 0.0, 1.0)
        return np.column_stack([1.0 - c, c])

    return comp


def vm305_composition(p: np.ndarray) -> np.ndarray:
    """c_B(x) = (exp(ln 8 x) - 1) / 7: Voigt E = 1 (1 - c) + 8 c = exp(ln 8 x)."""
    return two_material(lambda q: (np.exp(np.log(8.0) * q[:, 0]) - 1.0) / 7.0)(p)


def _element_means(points, corners, kind, composition):
    c = points[corners]  # (m, nc, 2)
    if kind == "quad":
        xi, eta = np.meshgrid(_G, _G, indexing="ij")
        w = np.outer(_W, _W).ravel()
        xi, eta = xi.ravel(), eta.ravel()
        N = np.stack([(1 - xi) * (1 - eta), xi * (1 - eta), xi * eta, (1 - xi) * eta], axis=1)
        wj = w  # parallelogram elements: constant Jacobian
    else:
        xi, eta = np.meshgrid(_G, _G, indexing="ij")
        s, t = xi.ravel(), (eta * (1 - xi)).ravel()
        N = np.stack([1 - s - t, s, t], axis=1)
        wj = np.outer(_W, _W).ravel() * (1 - xi.ravel())
    q = np.einsum("qc,mcd->mqd", N, c)  # (m, q, 2)
    vals = composition(q.reshape(-1, 2)).reshape(q.shape[0], q.shape[1], -1)
    return np.einsum("q,mqk->mk", wj, vals) / wj.sum()


def rectangle_mesh(W: float = 1.0, H: float = 1.0, nx: int = 8, ny: int = 8, kind: str = "triangle",
                   composition: Callable[[np.ndarray], np.ndarray] = vm305_composition,
                   two_regions: bool = False, material_names=("A", "B")) -> Mesh:
    xs = np.linspace(0.0, W, nx + 1)
    ys = np.linspace(0.0, H, ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="xy")
    pts = np.column_stack([X.ravel(), Y.ravel()])
    nid = lambda i, j: j * (nx + 1) + i  # noqa: E731
    quads = np.array([[nid(i, j), nid(i + 1, j), nid(i + 1, j + 1), nid(i, j + 1)]
                      for j in range(ny) for i in range(nx)], dtype=np.int64)
    cell_ij = np.array([(i, j) for j in range(ny) for i in range(nx)])
    # edge rows (cell, side) with sides 0 bottom, 1 right, 2 top, 3 left of each quad cell
    sides = {
        "bottom": [(c, 0) for c, (i, j) in enumerate(cell_ij) if j == 0],
        "right": [(c, 1) for c, (i, j) in enumerate(cell_ij) if i == nx - 1],
        "top": [(c, 2) for c, (i, j) in enumerate(cell_ij) if j == ny - 1],
        "left": [(c, 3) for c, (i, j) in enumerate(cell_ij) if i == 0],
    }
    if two_regions and nx % 2 == 0:  # the line x = W/2 between the regions, listed from both sides
        sides["interface"] = ([(c, 1) for c, (i, j) in enumerate(cell_ij) if i == nx // 2 - 1]
                              + [(c, 3) for c, (i, j) in enumerate(cell_ij) if i == nx // 2])
    if kind == "quad":
        elems = quads
        edge_sets = {k: np.array(v, dtype=np.int64) for k, v in sides.items()}
        cell_of = np.arange(len(quads))
    else:
        # two triangles per cell: (0,1,2) holds sides bottom (edge 0) and right (edge 1);
        # (0,2,3) holds top (edge 1) and left (edge 2)
        t1 = quads[:, [0, 1, 2]]
        t2 = quads[:, [0, 2, 3]]
        elems = np.empty((2 * len(quads), 3), dtype=np.int64)
        elems[0::2], elems[1::2] = t1, t2
        cell_of = np.repeat(np.arange(len(quads)), 2)
        tri_side = {0: (0, 0), 1: (0, 1), 2: (1, 1), 3: (1, 2)}  # quad side -> (which triangle, local edge)
        edge_sets = {k: np.array([(2 * c + tri_side[s][0], tri_side[s][1]) for c, s in v], dtype=np.int64)
                     for k, v in sides.items()}
        if kind == "triangle6":
            edges = np.concatenate([elems[:, [0, 1]], elems[:, [1, 2]], elems[:, [2, 0]]])
            key = np.sort(edges, axis=1)
            uniq, inv = np.unique(key, axis=0, return_inverse=True)
            mids = 0.5 * (pts[uniq[:, 0]] + pts[uniq[:, 1]])
            mid_id = inv.ravel().reshape(3, -1).T + len(pts)
            pts = np.concatenate([pts, mids])
            elems = np.concatenate([elems, mid_id], axis=1)
    n = len(pts)
    corners = elems[:, :4] if kind == "quad" else elems[:, :3]
    node_comp = composition(pts)
    elem_comp = _element_means(pts, corners, "quad" if kind == "quad" else "triangle", composition)
    centroid_x = pts[corners].mean(axis=1)[:, 0]
    region = (centroid_x > W / 2).astype(np.int64) if two_regions else np.zeros(len(elems), np.int64)
    region_names = ("west", "east") if two_regions else ("plate",)
    node_sets = {}
    tol = 1e-12 * max(W, H)
    node_sets["left"] = np.flatnonzero(np.abs(pts[:, 0]) < tol)
    node_sets["right"] = np.flatnonzero(np.abs(pts[:, 0] - W) < tol)
    node_sets["bottom"] = np.flatnonzero(np.abs(pts[:, 1]) < tol)
    node_sets["top"] = np.flatnonzero(np.abs(pts[:, 1] - H) < tol)
    if "interface" in edge_sets:
        node_sets["interface"] = np.flatnonzero(np.abs(pts[:, 0] - W / 2) < tol)
    del n, cell_of
    return Mesh(
        points=pts,
        blocks=(ElementBlock(kind, elems),),
        element_region=region,
        node_composition=node_comp,
        element_composition=elem_comp,
        region_names=region_names,
        material_names=tuple(material_names),
        node_sets=node_sets,
        edge_sets=edge_sets,
        info={"alpha": 0.05},
    )
