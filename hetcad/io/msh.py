"""Gmsh ``.msh`` 4.1 (ASCII), written by hand.

meshio 5.3's 4.1 writer refuses meshes with more than one cell type unless every node carries
``gmsh:dim_tags`` entity information, and writes no ``$Entities``: this writer emits the full structure.

- one surface entity per region (``$PhysicalNames`` dimension 2, tag = region index + 1, the region name);
- one curve entity per edge set (``$PhysicalNames`` dimension 1, tag = position in sorted names + 1),
  holding line elements (2-node, or 3-node for edges of ``triangle6`` elements) of the set's edges;
- every node in one block on the first surface entity;
- element tags: surface elements ``1..m`` in mesh order (as in the ``.inp`` deck), then line elements;
- compositions as ``$NodeData``: one scalar view per material, ``composition_<material>``.
"""

from __future__ import annotations

import os
from typing import IO, Any

import numpy as np

from hetcad.errors import ExportError, MeshingError
from hetcad.io import register
from hetcad.io._atomic import atomic_open

__all__ = ["write_msh"]

_GMSH_TYPE = {"triangle": 2, "triangle6": 9, "quad": 3}


def _num(x: float) -> str:
    v = float(x)
    if v != v or v in (float("inf"), float("-inf")):
        raise ExportError(f"msh: non-finite number {v!r}")
    return "0" if v == 0.0 else repr(v)


def _quote(name: str) -> str:
    if '"' in name or "\n" in name:
        raise ExportError(f"msh: name {name!r} contains a quote or a line break")
    return f'"{name}"'


def _edge_lines(mesh: Any, rows: np.ndarray) -> tuple[np.ndarray, int]:
    """Line connectivity ``(q, 2 or 3)`` of edge rows and its gmsh type (1 or 8)."""
    try:
        nodes = mesh.edge_nodes(rows)
    except MeshingError as exc:
        raise ExportError(f"msh: {exc}") from exc
    quadratic = bool(np.any(nodes[:, 2] >= 0))
    if quadratic and np.any(nodes[:, 2] < 0):
        raise ExportError("msh: an edge set mixes edges of linear and quadratic elements")
    return (nodes if quadratic else nodes[:, :2]), (8 if quadratic else 1)


def write_msh(mesh: Any, path: str | os.PathLike[str], *, materials: Any = None, analysis: Any = None,
              **options: Any) -> None:
    """Write ``mesh`` as Gmsh 4.1 ASCII (``materials`` and ``analysis`` are ignored)."""
    if options:
        raise ExportError(f"msh: unknown options {', '.join(sorted(options))}")
    n, m = mesh.n_nodes, mesh.n_elements
    if n == 0 or m == 0:
        raise ExportError("msh: the mesh is empty")
    pts = mesh.points
    offs = mesh.block_offsets
    regions = [r for r in range(len(mesh.region_names)) if np.any(mesh.element_region == r)]
    edge_names = sorted(k for k, v in mesh.edge_sets.items() if v.size)
    lines = {}
    for name in edge_names:
        conn, gtype = _edge_lines(mesh, mesh.edge_sets[name])
        # an edge set on an interface lists the edge from both sides: one line element per edge
        _, first = np.unique(np.sort(conn[:, :2], axis=1), axis=0, return_index=True)
        lines[name] = (conn[np.sort(first)], gtype)
    # surface element blocks: (region, kind) in region order then block order
    sblocks = []
    for r in regions:
        for bi, b in enumerate(mesh.blocks):
            sel = np.flatnonzero(mesh.element_region[offs[bi] : offs[bi + 1]] == r)
            if sel.size:
                sblocks.append((r, b.kind, sel + offs[bi], b.nodes[sel]))

    def bbox(nodes: np.ndarray) -> str:
        p = pts[np.unique(nodes)]
        lo, hi = p.min(axis=0), p.max(axis=0)
        return f"{_num(lo[0])} {_num(lo[1])} 0 {_num(hi[0])} {_num(hi[1])} 0"

    with atomic_open(path, "w") as fh:
        w = fh.write
        w("$MeshFormat\n4.1 0 8\n$EndMeshFormat\n")
        w("$PhysicalNames\n")
        w(f"{len(edge_names) + len(regions)}\n")
        for i, name in enumerate(edge_names):
            w(f"1 {i + 1} {_quote(name)}\n")
        for r in regions:
            w(f"2 {r + 1} {_quote(mesh.region_names[r])}\n")
        w("$EndPhysicalNames\n")
        w("$Entities\n")
        w(f"0 {len(edge_names)} {len(regions)} 0\n")
        for i, name in enumerate(edge_names):
            w(f"{i + 1} {bbox(lines[name][0])} 1 {i + 1} 0\n")
        for r in regions:
            region_nodes = np.concatenate([sb[3].ravel() for sb in sblocks if sb[0] == r])
            w(f"{r + 1} {bbox(region_nodes)} 1 {r + 1} 0\n")
        w("$EndEntities\n")
        w("$Nodes\n")
        w(f"1 {n} 1 {n}\n")
        w(f"2 {regions[0] + 1} 0 {n}\n")
        for i in range(n):
            w(f"{i + 1}\n")
        for x, y in pts:
            w(f"{_num(x)} {_num(y)} 0\n")
        w("$EndNodes\n")
        n_lines = sum(v[0].shape[0] for v in lines.values())
        w("$Elements\n")
        w(f"{len(edge_names) + len(sblocks)} {m + n_lines} 1 {m + n_lines}\n")
        for r, kind, ids, nodes in sblocks:
            w(f"2 {r + 1} {_GMSH_TYPE[kind]} {ids.size}\n")
            for e, row in zip(ids, nodes + 1):
                w(f"{int(e) + 1} " + " ".join(str(int(v)) for v in row) + "\n")
        tag = m
        for i, name in enumerate(edge_names):
            conn, gtype = lines[name]
            w(f"1 {i + 1} {gtype} {conn.shape[0]}\n")
            for row in conn + 1:
                tag += 1
                w(f"{tag} " + " ".join(str(int(v)) for v in row) + "\n")
        w("$EndElements\n")
        for j, mat in enumerate(mesh.material_names):
            _node_data(fh, f"composition_{mat}", mesh.node_composition[:, j])


def _node_data(fh: IO[str], name: str, values: np.ndarray) -> None:
    fh.write("$NodeData\n1\n" + _quote(name) + "\n1\n0\n3\n0\n1\n" + f"{values.shape[0]}\n")
    for i, v in enumerate(values):
        fh.write(f"{i + 1} {_num(v)}\n")
    fh.write("$EndNodeData\n")


register(".msh", write_msh, "Gmsh mesh 4.1 (physical groups, compositions as $NodeData)")
