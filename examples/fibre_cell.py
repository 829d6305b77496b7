"""A transverse unit cell of a SiC-monofilament / epoxy composite with graded interphases (build123d).

Geometry (mm): a 0.42 x 0.42 mm square of epoxy with four SCS-6-type silicon carbide monofilaments
(diameter 0.142 mm) in a slightly irregular arrangement (fibre volume fraction 0.36). Each fibre is
surrounded by a 0.02 mm interphase ring whose composition grades from pure fibre at the fibre surface
to pure matrix at the ring's outer circle (linear transfinite blend of the distances to the two
circles). Composition axes: (epoxy, SiC): the matrix is material 0, the inclusion material 1, as the
Mori-Tanaka mixing rule expects.

Regions: "matrix" (the square with four holes), "interphase_1..4" (rings) and "fibre_1..4" (disks).
The faces are built from shared circle edges, so fibre, ring and matrix meet on common edges (a
non-manifold face set). Named edges: "left", "right", "top", "bottom" (cell sides), "fibre" (the fibre
surfaces).

Analysis: plane strain transverse tension, 1 % strain: u_x = 0 on "left", u_y = 0 on "bottom",
u_x = 0.0042 mm on "right".

Units: mm, N, MPa, tonne/mm^3, W/(m K), 1/K.

Run: ``python examples/fibre_cell.py [output_dir]`` (default ``./out``).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from build123d import Edge, Face, Plane, Vector, Wire

import hetcad as hc

# ---------------------------------------------------------------------------------------------- dimensions
CELL = 0.42  # mm, side of the square cell (lower-left corner at the origin)
FIBRE_RADIUS = 0.071  # SCS-6: 142 um diameter
INTERPHASE = 0.02  # mm, thickness of the graded ring
FIBRE_CENTRES = ((0.10, 0.10), (0.30, 0.12), (0.11, 0.30), (0.30, 0.31))

# ---------------------------------------------------------------------------------------------- materials
EPOXY = hc.Material(
    "epoxy", E=3.5e3, nu=0.35, density=1.2e-9, conductivity=0.2, expansion=60.0e-6, color="#d9c27a"
)
SIC = hc.Material(
    "SiC (SCS-6)", E=380.0e3, nu=0.21, density=3.0e-9, conductivity=16.0, expansion=4.1e-6,
    color="#3a3d40",
)
MATERIALS = (EPOXY, SIC)

FIBRE_AREA = math.pi * FIBRE_RADIUS**2
RING_AREA = math.pi * ((FIBRE_RADIUS + INTERPHASE) ** 2 - FIBRE_RADIUS**2)
MATRIX_AREA = CELL**2 - len(FIBRE_CENTRES) * (FIBRE_AREA + RING_AREA)


def _circle(centre: tuple[float, float], radius: float) -> Wire:
    return Wire([Edge.make_circle(radius, Plane(origin=(*centre, 0.0), z_dir=(0.0, 0.0, 1.0)))])


def _square() -> Wire:
    c = [Vector(0, 0), Vector(CELL, 0), Vector(CELL, CELL), Vector(0, CELL)]
    return Wire([Edge.make_line(c[i], c[(i + 1) % 4]) for i in range(4)])


def build_model():
    square = _square()
    fibres = [_circle(c, FIBRE_RADIUS) for c in FIBRE_CENTRES]
    rings = [_circle(c, FIBRE_RADIUS + INTERPHASE) for c in FIBRE_CENTRES]
    sides = square.edges()
    named = {
        "left": [e for e in sides if abs(e.center().X) < 1e-12],
        "right": [e for e in sides if abs(e.center().X - CELL) < 1e-12],
        "bottom": [e for e in sides if abs(e.center().Y) < 1e-12],
        "top": [e for e in sides if abs(e.center().Y - CELL) < 1e-12],
    }
    features = [hc.Feature(Face(square, inner_wires=rings), hc.Uniform((1.0, 0.0)), "matrix", edges=named)]
    for i, (fibre, ring) in enumerate(zip(fibres, rings), start=1):
        grading = hc.Graded(
            [
                hc.Source(fibre, (0.0, 1.0), name=f"fibre {i} surface"),
                hc.Source(ring, (1.0, 0.0), name=f"interphase {i} outer"),
            ],
            law=hc.Linear(),
        )
        features.append(hc.Feature(Face(ring, inner_wires=[fibre]), grading, f"interphase_{i}"))
        features.append(
            hc.Feature(Face(fibre), hc.Uniform((0.0, 1.0)), f"fibre_{i}", edges={"fibre": fibre.edges()})
        )
    tree = features[0]
    for f in features[1:]:
        tree = tree | f
    return hc.Model(tree, MATERIALS, name="sic_epoxy_unit_cell")


model = build_model()
# max_level caps the refinement by alpha (default resolution + 4): the 0.02 mm rings stay at 1/64 of the
# cell (measured: 8110 triangles in 1.3 s, 89 of them above alpha; with triangulation="delaunay", which
# refines past the cap, 7704 in 1.1 s, none above)
mesh_options = {"resolution": 5, "alpha": 0.5, "max_level": 6}

analysis = hc.Analysis(
    "plane_strain",
    thickness=1.0,
    loads=[hc.Fixed("left", ux=0.0), hc.Fixed("bottom", uy=0.0), hc.Fixed("right", ux=0.01 * CELL)],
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
