"""The mesh type: plain numpy arrays, checked on construction (after meshio and scikit-fem).

Elements come in blocks of one kind each (``"triangle"``, ``"triangle6"``, ``"quad"``); per-element arrays
run over all blocks in block order. Node numbering of ``triangle6`` follows meshio/VTK/Abaqus: three
corners counter-clockwise, then the mid-side nodes of edges (0,1), (1,2), (2,0).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from hetcad.errors import MeshingError

__all__ = ["ElementBlock", "Mesh", "NODES_PER_ELEMENT", "CORNERS_PER_ELEMENT"]

NODES_PER_ELEMENT = {"triangle": 3, "triangle6": 6, "quad": 4}
CORNERS_PER_ELEMENT = {"triangle": 3, "triangle6": 3, "quad": 4}


@dataclass(frozen=True)
class ElementBlock:
    """Elements of one kind: ``nodes`` ``(m, nodes_per_element)`` int64, counter-clockwise."""

    kind: str
    nodes: NDArray[np.int64]

    def __post_init__(self) -> None:
        if self.kind not in NODES_PER_ELEMENT:
            raise MeshingError(f"ElementBlock: unknown element kind {self.kind!r}")
        nodes = np.asarray(self.nodes, dtype=np.int64)
        if nodes.ndim != 2 or nodes.shape[1] != NODES_PER_ELEMENT[self.kind]:
            raise MeshingError(
                f"ElementBlock {self.kind}: nodes must be (m, {NODES_PER_ELEMENT[self.kind]}), "
                f"got {nodes.shape}"
            )
        object.__setattr__(self, "nodes", nodes)

    @property
    def n_elements(self) -> int:
        return int(self.nodes.shape[0])

    @property
    def corners(self) -> NDArray[np.int64]:
        """``(m, 3 or 4)`` corner nodes."""
        return self.nodes[:, : CORNERS_PER_ELEMENT[self.kind]]


@dataclass(frozen=True)
class Mesh:
    """A conforming 2D finite-element mesh of a heterogeneous object.

    Attributes
    ----------
    points : (n, 2) float64
    blocks : element blocks, in order
    element_region : (m,) int64, region index of each element (over all blocks)
    node_composition : (n, k) float64, composition at each node (the region of the node's first element
        in block order decides on interfaces where the composition jumps)
    element_composition : (m, k) float64, mean composition over each element (quadrature with the
        element's own region)
    region_names : one per region; material_names : one per base material (composition axis)
    node_sets : name -> (p,) int64 node indices (named model edges)
    edge_sets : name -> (q, 2) int64 rows (element index, local edge index); local edge j of an element
        joins corners j and j+1 (mod corners): Abaqus faces S1, S2, S3(, S4)
    info : free-form metadata (options, statistics), JSON-serialisable
    """

    points: NDArray[np.float64]
    blocks: tuple[ElementBlock, ...]
    element_region: NDArray[np.int64]
    node_composition: NDArray[np.float64]
    element_composition: NDArray[np.float64]
    region_names: tuple[str, ...]
    material_names: tuple[str, ...]
    node_sets: Mapping[str, NDArray[np.int64]] = field(default_factory=dict)
    edge_sets: Mapping[str, NDArray[np.int64]] = field(default_factory=dict)
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        pts = np.ascontiguousarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise MeshingError(f"Mesh: points must be (n, 2), got {pts.shape}")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "blocks", tuple(self.blocks))
        n, m = pts.shape[0], self.n_elements
        for b in self.blocks:
            if b.nodes.size and (b.nodes.min() < 0 or b.nodes.max() >= n):
                raise MeshingError(f"Mesh: block {b.kind} refers to nodes outside 0..{n - 1}")
        reg = np.asarray(self.element_region, dtype=np.int64)
        if reg.shape != (m,):
            raise MeshingError(f"Mesh: element_region must be ({m},), got {reg.shape}")
        object.__setattr__(self, "element_region", reg)
        k = len(self.material_names)
        nc = np.asarray(self.node_composition, dtype=np.float64)
        ec = np.asarray(self.element_composition, dtype=np.float64)
        if nc.shape != (n, k):
            raise MeshingError(f"Mesh: node_composition must be ({n}, {k}), got {nc.shape}")
        if ec.shape != (m, k):
            raise MeshingError(f"Mesh: element_composition must be ({m}, {k}), got {ec.shape}")
        object.__setattr__(self, "node_composition", nc)
        object.__setattr__(self, "element_composition", ec)
        object.__setattr__(self, "region_names", tuple(self.region_names))
        object.__setattr__(self, "material_names", tuple(self.material_names))
        if reg.size and (reg.min() < 0 or reg.max() >= len(self.region_names)):
            raise MeshingError("Mesh: element_region refers to an unknown region")
        object.__setattr__(
            self, "node_sets", {str(k_): np.asarray(v, dtype=np.int64) for k_, v in self.node_sets.items()}
        )
        es = {}
        for name, rows in self.edge_sets.items():
            rows = np.asarray(rows, dtype=np.int64).reshape(-1, 2)
            if rows.size and (rows[:, 0].min() < 0 or rows[:, 0].max() >= m):
                raise MeshingError(f"Mesh: edge set {name!r} refers to unknown elements")
            es[str(name)] = rows
        object.__setattr__(self, "edge_sets", es)

    # -- sizes -------------------------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_elements(self) -> int:
        return int(sum(b.n_elements for b in self.blocks))

    @property
    def n_materials(self) -> int:
        return len(self.material_names)

    @property
    def block_offsets(self) -> NDArray[np.int64]:
        """``(n_blocks + 1,)`` first global element index of each block."""
        return np.concatenate([[0], np.cumsum([b.n_elements for b in self.blocks])]).astype(np.int64)

    def element_nodes(self, element: int) -> NDArray[np.int64]:
        """Node indices of one element (by global index)."""
        offs = self.block_offsets
        b = int(np.searchsorted(offs, element, side="right") - 1)
        return self.blocks[b].nodes[element - offs[b]]

    def edge_nodes(self, rows: NDArray[np.int64]) -> NDArray[np.int64]:
        """Nodes ``(q, 3)`` of element edges given as rows ``(q, 2)`` (element, local edge): the two
        corners in the element's direction and the mid-side node (``-1`` for linear elements).
        Local edge ``j`` joins corners ``j`` and ``j + 1`` (mod corners), as in :attr:`edge_sets`."""
        rows = np.asarray(rows, dtype=np.int64).reshape(-1, 2)
        out = np.full((rows.shape[0], 3), -1, dtype=np.int64)
        if rows.shape[0] == 0:
            return out
        offs = self.block_offsets
        if rows[:, 0].min() < 0 or rows[:, 0].max() >= self.n_elements:
            raise MeshingError(f"Mesh.edge_nodes: element index outside 0..{self.n_elements - 1}")
        blk = np.searchsorted(offs, rows[:, 0], side="right") - 1
        for bi, b in enumerate(self.blocks):
            sel = np.flatnonzero(blk == bi)
            if not sel.size:
                continue
            nc = CORNERS_PER_ELEMENT[b.kind]
            loc = rows[sel, 1]
            if loc.min() < 0 or loc.max() >= nc:
                raise MeshingError(f"Mesh.edge_nodes: local edge {int(loc.max())} of a {b.kind}")
            el = b.nodes[rows[sel, 0] - offs[bi]]
            r = np.arange(sel.size)
            out[sel, 0] = el[r, loc]
            out[sel, 1] = el[r, (loc + 1) % nc]
            if b.kind == "triangle6":
                out[sel, 2] = el[r, 3 + loc]
        return out

    def element_kind(self) -> NDArray[np.str_]:
        """``(m,)`` kind of each element."""
        return np.concatenate([np.full(b.n_elements, b.kind) for b in self.blocks]) if self.blocks else np.zeros(0, str)

    def areas(self) -> NDArray[np.float64]:
        """``(m,)`` signed area of each element's corner polygon (positive = counter-clockwise)."""
        out = []
        for b in self.blocks:
            c = self.points[b.corners]
            c = c - c[:, :1]  # relative to the first corner: no cancellation far from the origin
            x, y = c[..., 0], c[..., 1]
            out.append(0.5 * np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1))
        return np.concatenate(out) if out else np.zeros(0)

    def area(self) -> float:
        """Total area (corner polygons; curved 6-node sides are not integrated)."""
        return float(self.areas().sum())

    def to_meshio(self) -> "Any":
        """A :class:`meshio.Mesh` with z = 0, compositions as point data and region as cell data."""
        import meshio  # optional dependency, imported when used

        pts3 = np.column_stack([self.points, np.zeros(self.n_nodes)])
        offs = self.block_offsets
        cells = [(b.kind, b.nodes) for b in self.blocks]
        cell_data = {
            "region": [self.element_region[offs[i] : offs[i + 1]] for i in range(len(self.blocks))],
            "composition": [
                self.element_composition[offs[i] : offs[i + 1]] for i in range(len(self.blocks))
            ],
        }
        point_data = {"composition": self.node_composition}
        return meshio.Mesh(pts3, cells, point_data=point_data, cell_data=cell_data,
                           point_sets={k: v for k, v in self.node_sets.items()})
