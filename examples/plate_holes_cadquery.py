"""The functionally graded lug plate of ``plate_holes_build123d.py``, modelled with cadquery.

Same part, same materials, same grading, same named edges ("left", "right", "hole"): a 120 x 60 mm
plate with R8 filleted corners, a pin hole of diameter 24 mm at (25, 0) and a bolt hole of diameter
12 mm at (-30, 0); ZrO2 at the pin hole edge graded linearly to Ti-6Al-4V at the left edge.
Needs cadquery (``pip install hetcad[cadquery]``).

Units: mm, N, MPa, tonne/mm^3, W/(m K), 1/K.

Run: ``python examples/plate_holes_cadquery.py [output_dir]`` (default ``./out``).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import cadquery as cq

import hetcad as hc

WIDTH = 120.0
HEIGHT = 60.0
CORNER_RADIUS = 8.0
PIN_CENTRE = (25.0, 0.0)
PIN_RADIUS = 12.0
BOLT_CENTRE = (-30.0, 0.0)
BOLT_RADIUS = 6.0
THICKNESS = 5.0

AREA = (
    WIDTH * HEIGHT
    - (4.0 - math.pi) * CORNER_RADIUS**2
    - math.pi * (PIN_RADIUS**2 + BOLT_RADIUS**2)
)
"""Exact area of the plate (mm^2)."""

TI64 = hc.Material(
    "Ti-6Al-4V", E=113.8e3, nu=0.342, density=4.43e-9, conductivity=6.7, expansion=8.6e-6,
    color="#8c8f99",
)
ZRO2 = hc.Material(
    "ZrO2", E=200.0e3, nu=0.30, density=6.05e-9, conductivity=2.2, expansion=10.5e-6,
    color="#f2eee0",
)
MATERIALS = (TI64, ZRO2)


def build_sketch() -> cq.Sketch:
    """The plate as a cadquery Sketch holding one face."""
    return (
        cq.Sketch()
        .rect(WIDTH, HEIGHT)
        .vertices()
        .fillet(CORNER_RADIUS)
        .reset()
        .push([PIN_CENTRE])
        .circle(PIN_RADIUS, mode="s")
        .reset()
        .push([BOLT_CENTRE])
        .circle(BOLT_RADIUS, mode="s")
        .reset()
    )


def named_edges(face: cq.Face) -> dict[str, cq.Edge]:
    """The cadquery edges named "left", "right", "hole" (selected geometrically)."""
    lines = [e for e in face.Edges() if e.geomType() == "LINE"]
    circles = [e for e in face.Edges() if e.geomType() == "CIRCLE"]
    left = [e for e in lines if abs(e.Center().x + WIDTH / 2) < 1e-9]
    right = [e for e in lines if abs(e.Center().x - WIDTH / 2) < 1e-9]
    hole = [
        e
        for e in circles
        if abs(e.radius() - PIN_RADIUS) < 1e-9
        and abs(e.arcCenter().x - PIN_CENTRE[0]) < 1e-9
        and abs(e.arcCenter().y - PIN_CENTRE[1]) < 1e-9
    ]
    assert len(left) == 1 and len(right) == 1 and len(hole) == 1, "plate edges not found"
    return {"left": left[0], "right": right[0], "hole": hole[0]}


def build_model():
    """The heterogeneous plate: ZrO2 at the pin hole edge, Ti-6Al-4V at the left edge."""
    sketch = build_sketch()
    (face,) = sketch._faces.Faces()
    edges = named_edges(face)
    grading = hc.Graded(
        [
            hc.Source(edges["hole"], (0.0, 1.0), name="pin hole (ZrO2)"),
            hc.Source(edges["left"], (1.0, 0.0), name="left edge (Ti-6Al-4V)"),
        ],
        law=hc.Linear(),
    )
    plate = hc.Feature(sketch, grading, "plate", edges=edges)
    return hc.Model(plate, MATERIALS, name="fgm_lug_plate")


model = build_model()
mesh_options = {"resolution": 6, "alpha": 0.1}

analysis = hc.Analysis(
    "plane_stress",
    thickness=THICKNESS,
    loads=[hc.Fixed("left", ux=0.0, uy=0.0), hc.Traction("right", tx=50.0, ty=0.0)],
)


def main(argv: list[str] | None = None) -> int:
    """Print the model summary; mesh it and write .vtu/.msh/.inp into argv[0] (default ./out)."""
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0]) if argv else Path.cwd() / "out"
    print(model.summary())
    mesh = hc.mesh(model, **mesh_options)
    print(f"mesh: {mesh.n_nodes} nodes, {mesh.n_elements} elements")
    for path in hc.write_all(mesh, out, Path(__file__).stem, materials=MATERIALS, analysis=analysis):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
