"""Element quality measures (vectorised) and a summary of a mesh.

Definitions (corner polygons; the mid-side nodes of 6-node triangles are ignored):

- angles: interior angles in degrees; ``min_angle``/``max_angle`` per element.
- aspect ratio of a triangle: ``longest edge / (2 sqrt(3) inradius)`` (1 for the equilateral triangle,
  grows without bound for slivers). For a quad: the worst aspect ratio of its four corner triangles.
- mean ratio of a triangle: ``4 sqrt(3) A / (l0^2 + l1^2 + l2^2)`` in (0, 1] (1 equilateral; negative for an
  inverted triangle). For a quad: the smallest mean ratio of its four corner triangles.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from meshing.mesh import Mesh

__all__ = [
    "triangle_angles", "triangle_aspect_ratio", "triangle_mean_ratio", "element_quality",
    "quality_summary",
]

_S3 = float(np.sqrt(3.0))


def _tri_parts(p0: NDArray[np.float64], p1: NDArray[np.float64], p2: NDArray[np.float64]):
    e0, e1, e2 = p2 - p1, p0 - p2, p1 - p0  # opposite corners 0, 1, 2
    l2 = np.stack([np.einsum("ij,ij->i", e, e) for e in (e0, e1, e2)], axis=1)
    area = 0.5 * (e2[:, 0] * (-e1[:, 1]) - e2[:, 1] * (-e1[:, 0]))
    return l2, area


def triangle_mean_ratio(p0: NDArray[np.float64], p1: NDArray[np.float64], p2: NDArray[np.float64]) -> NDArray[np.float64]:
    """Mean ratio ``(m,)`` of triangles with corners ``(m, 2)`` each (signed: negative when clockwise)."""
    l2, area = _tri_parts(p0, p1, p2)
    return 4.0 * _S3 * area / np.maximum(l2.sum(axis=1), 1e-300)


def triangle_aspect_ratio(p0: NDArray[np.float64], p1: NDArray[np.float64], p2: NDArray[np.float64]) -> NDArray[np.float64]:
    """Aspect ratio ``(m,)``: longest edge / (2 sqrt(3) inradius); ``inf`` for degenerate triangles."""
    l2, area = _tri_parts(p0, p1, p2)
    lens = np.sqrt(l2)
    s = 0.5 * lens.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.abs(area) / s
        ar = lens.max(axis=1) / (2.0 * _S3 * r)
    return np.where(np.abs(area) > 0, ar, np.inf)


def triangle_angles(p0: NDArray[np.float64], p1: NDArray[np.float64], p2: NDArray[np.float64]) -> NDArray[np.float64]:
    """Interior angles ``(m, 3)`` in degrees at corners 0, 1, 2."""
    out = []
    for a, b, c in ((p0, p1, p2), (p1, p2, p0), (p2, p0, p1)):
        u, v = b - a, c - a
        cross = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
        dot = np.einsum("ij,ij->i", u, v)
        out.append(np.degrees(np.arctan2(np.abs(cross), dot)))
    return np.stack(out, axis=1)


def _poly_angles(c: NDArray[np.float64]) -> NDArray[np.float64]:
    """Interior angles ``(m, n)`` of polygons ``(m, n, 2)`` (CCW), degrees."""
    prev = np.roll(c, 1, axis=1) - c
    nxt = np.roll(c, -1, axis=1) - c
    cross = nxt[..., 0] * prev[..., 1] - nxt[..., 1] * prev[..., 0]
    dot = (nxt * prev).sum(-1)
    ang = np.degrees(np.arctan2(cross, dot))
    return np.where(ang < 0, ang + 360.0, ang)


def element_quality(mesh: Mesh) -> dict[str, NDArray[np.float64]]:
    """Per element (over all blocks): ``min_angle``, ``max_angle`` (degrees), ``aspect_ratio``,
    ``mean_ratio``, each ``(m,)``."""
    res: dict[str, list[NDArray[np.float64]]] = {k: [] for k in ("min_angle", "max_angle", "aspect_ratio", "mean_ratio")}
    for b in mesh.blocks:
        c = mesh.points[b.corners]
        if c.shape[1] == 3:
            ang = triangle_angles(c[:, 0], c[:, 1], c[:, 2])
            ar = triangle_aspect_ratio(c[:, 0], c[:, 1], c[:, 2])
            mr = triangle_mean_ratio(c[:, 0], c[:, 1], c[:, 2])
        else:
            ang = _poly_angles(c)
            idx = [(0, 1, 2), (1, 2, 3), (2, 3, 0), (3, 0, 1)]
            ar = np.max([triangle_aspect_ratio(c[:, i], c[:, j], c[:, k]) for i, j, k in idx], axis=0)
            mr = np.min([triangle_mean_ratio(c[:, i], c[:, j], c[:, k]) for i, j, k in idx], axis=0)
        res["min_angle"].append(ang.min(axis=1))
        res["max_angle"].append(ang.max(axis=1))
        res["aspect_ratio"].append(ar)
        res["mean_ratio"].append(mr)
    return {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in res.items()}


def quality_summary(mesh: Mesh) -> dict[str, Any]:
    """A JSON-serialisable summary: counts, min/mean/percentiles of each measure, and the number of
    elements with a minimum angle below 10, 20 and 30 degrees."""
    q = element_quality(mesh)
    out: dict[str, Any] = {"n_nodes": mesh.n_nodes, "n_elements": mesh.n_elements,
                           "kinds": {b.kind: b.n_elements for b in mesh.blocks}}
    for k, v in q.items():
        if len(v) == 0:
            continue
        out[k] = {"min": float(v.min()), "max": float(v.max()), "mean": float(v.mean()),
                  "p01": float(np.percentile(v, 1)), "p50": float(np.percentile(v, 50)),
                  "p99": float(np.percentile(v, 99))}
    ma = q["min_angle"]
    out["n_min_angle_below"] = {str(a): int((ma < a).sum()) for a in (10, 20, 30)}
    return out


def quality_histograms(mesh: Mesh, bins: int = 30) -> dict[str, tuple[NDArray[np.int64], NDArray[np.float64]]]:
    """Histograms (counts, bin edges) of min angle (0-60 deg), max angle (60-180 deg), mean ratio (0-1)."""
    q = element_quality(mesh)
    ranges = {"min_angle": (0.0, 60.0), "max_angle": (60.0, 180.0), "mean_ratio": (0.0, 1.0)}
    return {k: np.histogram(np.clip(q[k], *r), bins=bins, range=r) for k, r in ranges.items()}
