"""A functionally graded lug plate with two holes, modelled with build123d.

The part: a 120 x 60 mm plate with R8 filleted corners, a pin hole of diameter 24 mm centred at
(25, 0) and a bolt hole of diameter 12 mm centred at (-30, 0) (the plate is centred on the origin).
The pin hole sees wear and heat, so its edge is zirconia (3Y-TZP ZrO2); the plate grades to titanium
(Ti-6Al-4V) at the clamped outer left edge, linearly in the transfinite blend of the two distances
(paper eq. 1; hetcad's Graded). The bolt hole lies in the graded zone.

Named edges: "left" (the straight left side, x = -60), "right" (x = +60), "hole" (the pin hole).

Units: mm, N, MPa, tonne/mm^3, W/(m K) (= mW/(mm K)), 1/K.

The same part is built with cadquery in ``plate_holes_cadquery.py``; both give the same model.

Run: ``python examples/plate_holes_build123d.py [output_dir]`` (default ``./out``).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from build123d import BuildSketch, Circle, GeomType, Locations, Mode, RectangleRounded

import hetcad as hc

# ---------------------------------------------------------------------------------------------- dimensions
WIDTH = 120.0  # mm, along x
HEIGHT = 60.0  # mm, along y
CORNER_RADIUS = 8.0
PIN_CENTRE = (25.0, 0.0)
PIN_RADIUS = 12.0
BOLT_CENTRE = (-30.0, 0.0)
BOLT_RADIUS = 6.0
THICKNESS = 5.0  # plane-stress thickness of the analysis

AREA = (
    WIDTH * HEIGHT
    - (4.0 - math.pi) * CORNER_RADIUS**2
    - math.pi * (PIN_RADIUS**2 + BOLT_RADIUS**2)
)
"""Exact area of the plate (mm^2)."""

# ---------------------------------------------------------------------------------------------- materials
TI64 = hc.Material(
    "Ti-6Al-4V", E=113.8e3, nu=0.342, density=4.43e-9, conductivity=6.7, expansion=8.6e-6,
    color="#8c8f99",
)
ZRO2 = hc.Material(
    "ZrO2", E=200.0e3, nu=0.30, density=6.05e-9, conductivity=2.2, expansion=10.5e-6,
    color="#f2eee0",
)
MATERIALS = (TI64, ZRO2)  # composition axes: (Ti-6Al-4V, ZrO2)


def build_face():
    """The plate as a build123d Face (one face, two holes)."""
    with BuildSketch() as sketch:
        RectangleRounded(WIDTH, HEIGHT, CORNER_RADIUS)
        with Locations(PIN_CENTRE):
            Circle(PIN_RADIUS, mode=Mode.SUBTRACT)
        with Locations(BOLT_CENTRE):
            Circle(BOLT_RADIUS, mode=Mode.SUBTRACT)
    (face,) = sketch.sketch.faces()
    return face


def named_edges(face):
    """The build123d edges named "left", "right", "hole" (selected geometrically)."""
    lines = face.edges().filter_by(GeomType.LINE)
    left = [e for e in lines if abs(e.center().X + WIDTH / 2) < 1e-9]
    right = [e for e in lines if abs(e.center().X - WIDTH / 2) < 1e-9]
    hole = [
        e
        for e in face.edges().filter_by(GeomType.CIRCLE)
        if abs(e.radius - PIN_RADIUS) < 1e-9
        and abs(e.arc_center.X - PIN_CENTRE[0]) < 1e-9
        and abs(e.arc_center.Y - PIN_CENTRE[1]) < 1e-9
    ]
    assert len(left) == 1 and len(right) == 1 and len(hole) == 1, "plate edges not found"
    return {"left": left[0], "right": right[0], "hole": hole[0]}


def build_model():
    """The heterogeneous plate: ZrO2 at the pin hole edge, Ti-6Al-4V at the left edge."""
    face = build_face()
    edges = named_edges(face)
    grading = hc.Graded(
        [
            hc.Source(edges["hole"], (0.0, 1.0), name="pin hole (ZrO2)"),
            hc.Source(edges["left"], (1.0, 0.0), name="left edge (Ti-6Al-4V)"),
        ],
        law=hc.Linear(),
    )
    plate = hc.Feature(face, grading, "plate", edges=edges)
    return hc.Model(plate, MATERIALS, name="fgm_lug_plate")


model = build_model()
mesh_options = {"resolution": 6, "alpha": 0.1}

# Tension of the lug: clamped left edge, 50 MPa traction on the right edge.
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
