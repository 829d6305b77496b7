"""STEP export of a heterogeneous object: ``PART.step`` (one named, coloured face per region, in one
shell) plus ``PART.step.json`` (the sidecar: materials, material functions, named edges, tolerances and
the STEP file's SHA-256), from which :func:`hetcad.load` rebuilds the model without executing code.

Registers ``.step`` and ``.stp`` in the writer registry of :mod:`hetcad.io`. The OCCT work is in
:mod:`features.step`, the JSON schema in :mod:`features.sidecar`.

Face colours: each region's mean composition (over a grid of points inside the region) mixed linearly
from the material colours. Sample points: a point deep inside each region (shapely's pole of
inaccessibility of the region's polygon, checked with ``model.regions_of``); on every curve of a named
edge up to :data:`EDGE_SAMPLES` interior points projected onto the true curve.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hetcad.errors import ExportError, ModelError
from hetcad.io import register
from hetcad.io._atomic import atomic_path, check_target

__all__ = ["write_step", "EDGE_SAMPLES", "COLOR_GRID"]

EDGE_SAMPLES = 3
"""Sample points stored per named curve."""
COLOR_GRID = 48
"""Grid points per side of a region's bounding box used for its mean composition."""


def _is_model(obj: Any) -> bool:
    return all(hasattr(obj, a) for a in ("regions", "region_functions", "materials", "discretise"))


def _polygons(model: Any) -> tuple[Any, list[Any]]:
    import shapely

    size = model.tolerances.size
    disc = model.discretise(1e-4 * size, size / 16.0)
    polys = []
    for rings in disc.region_rings:
        poly = shapely.Polygon(rings[0], holes=list(rings[1:]))
        if not poly.is_valid:
            poly = shapely.make_valid(poly)
        polys.append(poly)
    return disc, polys


def _sample_point(model: Any, r: int, poly: Any) -> tuple[float, float]:
    import shapely

    size = model.tolerances.size
    candidates = []
    try:
        candidates.append(shapely.polylabel(poly, tolerance=1e-6 * size))
    except Exception:  # noqa: BLE001 - polylabel refuses some multi-polygons; fall back below
        pass
    candidates.append(poly.representative_point())
    for c in candidates:
        pt = np.array([[c.x, c.y]], dtype=np.float64)
        if int(model.regions_of(pt)[0]) == r:
            return (float(c.x), float(c.y))
    raise ExportError(f"STEP export: found no interior sample point for region {r} ({model.region_names[r]!r})")


def _mean_composition(model: Any, r: int, poly: Any, fallback: tuple[float, float]) -> NDArray[np.float64]:
    import shapely

    x0, y0, x1, y1 = poly.bounds
    n = COLOR_GRID
    xs = x0 + (np.arange(n) + 0.5) * (x1 - x0) / n
    ys = y0 + (np.arange(n) + 0.5) * (y1 - y0) / n
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    pts = pts[shapely.contains_xy(poly, pts[:, 0], pts[:, 1])]
    if len(pts) == 0:
        pts = np.array([fallback], dtype=np.float64)
    comp = model.compositions(pts, np.full(len(pts), r, dtype=np.int64))
    return np.asarray(comp, dtype=np.float64).mean(axis=0)


def _edge_samples(model: Any, disc: Any, cid: int) -> NDArray[np.float64]:
    pts = np.asarray(disc.curves[cid].points, dtype=np.float64)
    if len(pts) >= 3:
        idx = np.unique(np.linspace(1, len(pts) - 2, min(EDGE_SAMPLES, len(pts) - 2)).round().astype(int))
        cand = pts[idx]
    else:
        t = np.arange(1, EDGE_SAMPLES + 1) / (EDGE_SAMPLES + 1)
        cand = pts[0] + t[:, None] * (pts[-1] - pts[0])
    return np.asarray(model.project(cand, np.full(len(cand), cid, dtype=np.int64)), dtype=np.float64)


def write_step(mesh_or_model: Any, path: str | os.PathLike[str], *, model: Any = None, materials: Any = None,
               analysis: Any = None, **options: Any) -> None:
    """Write the model's regions to ``path`` (``.step``/``.stp``) and its sidecar to ``path + ".json"``.

    ``mesh_or_model``: the model (``features.HetObject``), or a mesh together with ``model=`` (the STEP
    file describes the model, not the mesh). ``materials`` and ``analysis`` (registry arguments) are not
    used: the model's own materials are written. Both files are written atomically; on an error neither
    is left behind. Raises ExportError naming the path and the problem.
    """
    from features.sidecar import EdgeRecord, RegionRecord, Sidecar, check_step_file_name, dump_sidecar
    from features.step import write_step_faces

    if options:
        raise ExportError(f"STEP export: unknown options {sorted(options)}")
    m = model if model is not None else mesh_or_model
    if not _is_model(m):
        raise ExportError(
            f"cannot write {os.fspath(path)!r}: STEP export needs the heterogeneous object (pass model=...), "
            f"got {type(m).__name__}"
        )
    p = check_target(path)
    reason = check_step_file_name(p.name)
    if reason:
        raise ExportError(f"cannot write {str(p)!r}: file name {reason}")
    json_path = Path(str(p) + ".json")
    check_target(json_path)

    try:
        disc, polys = _polygons(m)
        samples = [_sample_point(m, r, polys[r]) for r in range(m.n_regions)]
        colors_k = np.array([mat.color for mat in m.materials], dtype=np.float64)  # (k, 3)
        colors = []
        for r in range(m.n_regions):
            mean = _mean_composition(m, r, polys[r], samples[r])
            colors.append(tuple(float(c) for c in np.clip(mean @ colors_k, 0.0, 1.0)))
        edges = []
        for ename in sorted(m.named_edges):
            curves = tuple(_edge_samples(m, disc, int(cid)) for cid in m.named_edges[ename])
            if curves:
                edges.append(EdgeRecord(str(ename), curves))
        regions = tuple(
            RegionRecord(str(m.region_names[r]), r, m.region_functions[r], samples[r]) for r in range(m.n_regions)
        )
        name = str(getattr(m, "name", "") or "hetcad")
        with atomic_path(p) as tmp_step, atomic_path(json_path) as tmp_json:
            write_step_faces(
                tmp_step,
                list(m.regions),
                [str(n) for n in m.region_names],
                colors,
                part_name=name,
                metadata={"hetcad_format": "hetcad-sidecar 1", "hetcad_sidecar": json_path.name},
            )
            sha = hashlib.sha256(tmp_step.read_bytes()).hexdigest()
            side = Sidecar(
                name=name,
                units="mm",
                step_file=p.name,
                step_sha256=sha,
                materials=tuple(m.materials),
                regions=regions,
                named_edges=tuple(edges),
                tolerances=m.tolerances,
            )
            tmp_json.write_text(dump_sidecar(side), encoding="utf-8", newline="\n")
    except ModelError as exc:
        raise ExportError(f"cannot write {str(p)!r}: {exc}") from exc
    except OSError as exc:
        raise ExportError(f"cannot write {str(p)!r}: {exc}") from exc


register(".step", write_step, "STEP with per-face names and colours plus a JSON sidecar (PART.step.json)")
register(".stp", write_step, "STEP with per-face names and colours plus a JSON sidecar (PART.stp.json)")
