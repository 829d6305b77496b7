"""VTK ``.vtu`` through meshio, for ParaView.

Point data: ``composition`` ``(n, k)`` and one scalar ``composition_<material>`` per material.
Cell data: ``region`` (index), ``material_id`` (the deck material of each element when ``materials`` are
given, as in the ``.inp`` writer's ``material_mode``; otherwise the composition bin of
:func:`composition_bins`), ``dominant_material`` (index of the largest fraction), ``min_angle``
(degrees, of the corner polygon) and the element ``composition``.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hetcad.errors import ExportError
from hetcad.io import register
from hetcad.io._atomic import atomic_path

__all__ = ["write_vtu", "min_angles", "composition_bins"]


def min_angles(mesh: Any) -> NDArray[np.float64]:
    """``(m,)`` smallest interior angle (degrees) of each element's corner polygon."""
    out = []
    for b in mesh.blocks:
        c = mesh.points[b.corners]  # (e, nc, 2)
        a = np.roll(c, 1, axis=1) - c
        d = np.roll(c, -1, axis=1) - c
        na = np.linalg.norm(a, axis=2)
        nd = np.linalg.norm(d, axis=2)
        with np.errstate(invalid="ignore", divide="ignore"):
            cos = np.einsum("ijk,ijk->ij", a, d) / (na * nd)
        ang = np.degrees(np.arccos(np.clip(np.nan_to_num(cos, nan=1.0), -1.0, 1.0)))
        out.append(ang.min(axis=1))
    return np.concatenate(out) if out else np.zeros(0)


def composition_bins(compositions: NDArray[np.float64], width: float) -> NDArray[np.int64]:
    """``(m,)`` bin id of each composition row on a grid of per-component width ``width / sqrt(k)``
    (ids number the non-empty bins in lexicographic order of their grid cells, from 0)."""
    if not (width > 0.0 and math.isfinite(width)):
        raise ExportError(f"bin width must be positive and finite, got {width!r}")
    k = compositions.shape[1]
    idx = np.floor(np.clip(compositions, 0.0, 1.0) / (width / math.sqrt(max(k, 1)))).astype(np.int64)
    _, inverse = np.unique(idx, axis=0, return_inverse=True)
    return inverse.ravel().astype(np.int64)


def write_vtu(mesh: Any, path: str | os.PathLike[str], *, materials: Any = None, analysis: Any = None,
              material_mode: str = "element", rule: Any = None, bin_width: float | None = None,
              compression: str | None = "zlib", **options: Any) -> None:
    """Write ``mesh`` as VTK XML unstructured grid (binary, ``compression`` ``"zlib"`` or None)."""
    import meshio

    if options:
        raise ExportError(f"vtu: unknown options {', '.join(sorted(options))}")
    if mesh.n_nodes == 0 or mesh.n_elements == 0:
        raise ExportError("vtu: the mesh is empty")
    m = mesh.n_elements
    if materials is not None:
        from hetcad.io.inp import deck_materials

        kind = analysis.kind if analysis is not None else "plane_stress"
        mode = material_mode if not (kind == "heat" and material_mode == "graded") else "element"
        dmats, _ = deck_materials(mesh, materials, kind, mode, rule=rule, bin_width=bin_width)
        mat_id = np.zeros(m, dtype=np.int64)
        for i, d in enumerate(dmats):
            mat_id[d.elements] = i
    else:
        width = bin_width if bin_width is not None else float(mesh.info.get("alpha", 0.05))
        mat_id = composition_bins(mesh.element_composition, width) if mesh.n_materials else np.zeros(m, np.int64)
    offs = mesh.block_offsets
    split = lambda a: [np.ascontiguousarray(a[offs[i] : offs[i + 1]]) for i in range(len(mesh.blocks))]  # noqa: E731
    angles = min_angles(mesh)
    dominant = (np.argmax(mesh.element_composition, axis=1).astype(np.int64) if mesh.n_materials
                else np.zeros(m, np.int64))
    point_data: dict[str, NDArray[Any]] = {}
    if mesh.n_materials:
        point_data["composition"] = np.ascontiguousarray(mesh.node_composition)
        for j, name in enumerate(mesh.material_names):
            point_data[f"composition_{name}"] = np.ascontiguousarray(mesh.node_composition[:, j])
    cell_data: dict[str, list[NDArray[Any]]] = {
        "region": split(mesh.element_region),
        "material_id": split(mat_id),
        "dominant_material": split(dominant),
        "min_angle": split(angles),
    }
    if mesh.n_materials:
        cell_data["composition"] = split(mesh.element_composition)
    pts3 = np.column_stack([mesh.points, np.zeros(mesh.n_nodes)])
    cells = [(b.kind, b.nodes) for b in mesh.blocks if b.n_elements]
    if len(cells) != len(mesh.blocks):  # drop empty blocks consistently
        keep = [i for i, b in enumerate(mesh.blocks) if b.n_elements]
        cell_data = {k: [v[i] for i in keep] for k, v in cell_data.items()}
    mm = meshio.Mesh(pts3, cells, point_data=point_data, cell_data=cell_data)
    with atomic_path(path) as tmp:
        try:
            meshio.vtu.write(str(tmp), mm, binary=True, compression=compression)
        except (ValueError, KeyError, TypeError) as exc:
            raise ExportError(f"vtu: meshio could not write {str(path)!r}: {exc}") from exc


register(".vtu", write_vtu, "VTK unstructured grid (compositions, region, material id, quality)")
