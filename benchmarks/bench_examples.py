"""Every shipped example meshed with its own ``mesh_options``: elements, time, minimum angle, fidelity.

Run (from the repository root)::

    /work/venv/bin/python benchmarks/bench_examples.py

Each example's model is built once (its import is not timed), then ``hetcad.mesh_model(model,
**mesh_options)`` runs twice and the faster wall time is reported (the first run warms caches). Minimum
angle and the share of elements below 20 degrees come from :mod:`meshing.quality`; the largest element
variation is measured by dense sampling (:func:`meshing.verify.element_variation`, 28 points per
triangle), once over all elements and once without the elements that reach into leaves the depth limit
left above alpha (those cannot meet alpha: the example's ``max_level`` stopped them). Writes the "## Examples"
section of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import load_example, machine_markdown, replace_sections, table  # noqa: E402

EXAMPLES = ("paper_h2", "vm305_plate", "plate_holes_build123d", "plate_holes_cadquery", "twin_part",
            "fibre_cell", "turbine_blade")


def _above_alpha_elements(mesh: Any, tree: Any) -> Any:
    """(m,) bool: elements with a corner (or their centroid) in a leaf kept above alpha by the depth limit."""
    import numpy as np

    pts = [np.vstack([mesh.points[b.corners].mean(axis=1) for b in mesh.blocks])]
    nc = max(b.corners.shape[1] for b in mesh.blocks)
    for j in range(nc):
        pts.append(np.vstack([mesh.points[b.corners[:, min(j, b.corners.shape[1] - 1)]] for b in mesh.blocks]))
    out = np.zeros(len(pts[0]), bool)
    if not tree.above_alpha.any():
        return out
    eps = 1e-9 * float(tree.size)
    for b in tree.boxes()[tree.above_alpha]:
        for p in pts:
            out |= ((p[:, 0] >= b[0] - eps) & (p[:, 0] <= b[2] + eps) & (p[:, 1] >= b[1] - eps)
                    & (p[:, 1] <= b[3] + eps))
    return out


def run_example(name: str, triangulation: str = "templates") -> dict[str, Any] | None:
    import hetcad as hc
    from meshing.quality import quality_summary
    from meshing.verify import element_variation

    try:
        ex = load_example(name)
    except ImportError as exc:  # e.g. the cadquery twin without cadquery installed
        print(f"{name}: skipped ({exc})", flush=True)
        return None
    opts = dict(getattr(ex, "mesh_options", {}))
    if triangulation != "templates":
        opts["triangulation"] = triangulation
    best, r = float("inf"), None
    for _ in range(2):
        t0 = time.perf_counter()
        r = hc.mesh_model(ex.model, **opts)
        best = min(best, time.perf_counter() - t0)
    assert r is not None
    q = quality_summary(r.mesh)
    v = element_variation(r.mesh, ex.model)
    above = _above_alpha_elements(r.mesh, r.balanced)
    row = {
        "example": name, "triangulation": triangulation,
        "options": ", ".join(f"{k}={v_}" for k, v_ in sorted(opts.items()) if k != "triangulation"),
        "elements": r.mesh.n_elements, "nodes": r.mesh.n_nodes, "seconds": best,
        "min_angle": q["min_angle"]["min"], "below20": q["n_min_angle_below"]["20"],
        "max_var": float(v.max()), "max_var_ok": float(v[~above].max()) if (~above).any() else float("nan"),
        "alpha": float(r.balanced.alpha), "above": int(above.sum()),
    }
    print(row, flush=True)
    return row


def main() -> None:
    rows = [r for r in (run_example(n, t) for n in EXAMPLES for t in ("templates", "delaunay")) if r is not None]
    body = "\n".join([
        machine_markdown(),
        "",
        "Reproduce: `/work/venv/bin/python benchmarks/bench_examples.py`. Each example with its own "
        "`mesh_options` through `hetcad.mesh_model` (best of two runs, model built beforehand). "
        "'max variation' is the dense-sampling figure over all elements; 'outside depth-limited leaves' "
        "leaves out the elements in leaves that the example's `max_level` kept above alpha (their count "
        "in the last column). Each example twice: the default triangulation (templates) and "
        "`triangulation=\"delaunay\"`.",
        "",
        table(["example", "triangulation", "options", "elements", "nodes", "model to mesh s", "min angle (deg)",
               "elements < 20 deg", "max variation", "alpha", "max variation outside depth-limited leaves",
               "elements in depth-limited leaves"],
              [[r["example"], r["triangulation"], r["options"], r["elements"], r["nodes"], r["seconds"], r["min_angle"],
                r["below20"], r["max_var"], r["alpha"], r["max_var_ok"], r["above"]] for r in rows]),
    ])
    replace_sections({"## Examples": body})
    print("wrote the Examples section of benchmarks/RESULTS.md")


if __name__ == "__main__":
    main()
