"""A cooled turbine blade section with a graded thermal barrier coating (TBC), modelled with build123d.

Geometry (mm): a highly cambered NACA-like profile of chord 50 mm (NACA 4-digit formulas with 10 %
camber at 40 % chord and 20 % thickness, plus a linearly growing thickness that gives a 3 mm thick
trailing edge, rounded by a half circle), drawn as ONE periodic B-spline through 52 points. The coating
is a 0.5 mm layer on the whole profile; its inner boundary is a second periodic B-spline through 160
points of the outer profile offset by 0.5 mm along its inward normal (the layer's thickness is 0.5 mm
to within 2 %, the worst at the trailing edge). The metal core has four circular cooling channels on
the camber line.

Materials: the core is Inconel 718; the coating grades across its thickness from an APS 7YSZ top coat
(yttria-stabilised zirconia) at the hot outer surface to a NiCoCrAlY bond coat at the core interface
(linear transfinite blend of the distances to the two profile wires). Composition axes:
(YSZ, NiCoCrAlY, Inconel 718). Room-temperature handbook values.

Regions: "coating" (the ring face) and "core" (the core face with its cooling holes). The faces are
built from the same wires, so the interface is one shared edge. Named edges: "outer" (hot gas side),
"interface" (coating/core), "cooling" (the four channels).

Analysis: steady heat conduction, 1200 C on the outer surface, 650 C in the cooling channels.

Units: mm, N, MPa, tonne/mm^3, W/(m K), 1/K, C.

Run: ``python examples/turbine_blade.py [output_dir]`` (default ``./out``).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from build123d import Edge, Face, Plane, PositionMode, Vector, Wire

import hetcad as hc

# ---------------------------------------------------------------------------------------------- dimensions
CHORD = 50.0
MAX_CAMBER = 0.10  # fraction of chord
CAMBER_POSITION = 0.40
THICKNESS_RATIO = 0.20
TRAILING_EDGE = 0.06  # trailing-edge thickness, fraction of chord (3 mm)
COATING = 0.5  # mm, top coat + bond coat
N_PROFILE = 24  # points per surface (cosine spacing)
N_OFFSET = 160  # points of the inner (offset) spline
SOURCE_TOLERANCE = 1e-4  # mm: deflection of the sources' polylines (0.1 um; 1/5000 of the coating)
# cooling channels: (chord fraction on the camber line, radius in mm)
COOLING = ((0.15, 1.5), (0.35, 1.6), (0.58, 1.3), (0.78, 0.8))

# ---------------------------------------------------------------------------------------------- materials
YSZ = hc.Material(
    "YSZ", E=48.0e3, nu=0.22, density=5.6e-9, conductivity=1.2, expansion=10.7e-6, color="#f5f0dc"
)
BOND_COAT = hc.Material(
    "NiCoCrAlY", E=183.0e3, nu=0.30, density=7.3e-9, conductivity=9.0, expansion=13.6e-6,
    color="#b08d57",
)
INCONEL718 = hc.Material(
    "Inconel 718", E=200.0e3, nu=0.294, density=8.19e-9, conductivity=11.4, expansion=13.0e-6,
    color="#6e7378",
)
MATERIALS = (YSZ, BOND_COAT, INCONEL718)


def _camber(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """NACA 4-digit mean line y_c(x) and slope, x in [0, 1] (chord units)."""
    m, p = MAX_CAMBER, CAMBER_POSITION
    yc = np.where(x < p, m / p**2 * (2 * p * x - x**2), m / (1 - p) ** 2 * (1 - 2 * p + 2 * p * x - x**2))
    dy = np.where(x < p, 2 * m / p**2 * (p - x), 2 * m / (1 - p) ** 2 * (p - x))
    return yc, dy


def _half_thickness(x: np.ndarray) -> np.ndarray:
    """NACA 4-digit half thickness (closed trailing edge) plus a linear term for a blunt trailing edge."""
    t = THICKNESS_RATIO
    closed = 5 * t * (0.2969 * np.sqrt(x) - 0.1260 * x - 0.3516 * x**2 + 0.2843 * x**3 - 0.1036 * x**4)
    return closed + TRAILING_EDGE / 2 * x


def profile_points() -> np.ndarray:
    """``(p, 2)`` points around the profile (mm), counter-clockwise: leading edge, lower surface, a
    round trailing edge (a half circle of diameter TRAILING_EDGE on the end of the mean line), upper
    surface back towards the leading edge. Points cluster at the leading edge (half-cosine spacing)."""
    beta = np.linspace(0.0, math.pi / 2, N_PROFILE)
    x = (1 - np.cos(beta))[1:]
    yc, dy = _camber(x)
    yt = _half_thickness(x)
    th = np.arctan(dy)
    upper = np.c_[x - yt * np.sin(th), yc + yt * np.cos(th)]
    lower = np.c_[x + yt * np.sin(th), yc - yt * np.cos(th)]
    # at x = 1 the NACA thickness vanishes, so both surfaces end on the circle of radius TE/2 about the
    # end of the mean line; the trailing edge is that circle's rear half
    yc1, dy1 = _camber(np.array([1.0]))
    th1 = math.atan(dy1[0])
    ang = th1 - math.pi / 2 + math.pi * np.arange(1, 6) / 6
    tip = np.c_[1 + TRAILING_EDGE / 2 * np.cos(ang), yc1[0] + TRAILING_EDGE / 2 * np.sin(ang)]
    pts = np.vstack([[[0.0, 0.0]], lower, tip, upper[::-1]])
    return CHORD * pts


def _periodic_spline(points: np.ndarray) -> Edge:
    return Edge.make_spline([Vector(float(x), float(y), 0.0) for x, y in points], periodic=True)


def build_wires() -> tuple[Wire, Wire]:
    """The outer profile and the inner (coating/core interface) profile, each one periodic B-spline."""
    pts = profile_points()
    x, y = pts[:, 0], pts[:, 1]
    assert np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)) > 0.0, "profile must be counter-clockwise"
    outer = _periodic_spline(pts)
    s = np.linspace(0.0, 1.0, N_OFFSET, endpoint=False)
    p = np.array([tuple(outer.position_at(u, position_mode=PositionMode.PARAMETER))[:2] for u in s])
    t = np.array([tuple(outer.tangent_at(u, position_mode=PositionMode.PARAMETER))[:2] for u in s])
    inward = np.c_[-t[:, 1], t[:, 0]]  # left normal of a counter-clockwise profile
    inner = _periodic_spline(p + COATING * inward)
    return Wire([outer]), Wire([inner])


def cooling_holes() -> list[Wire]:
    """Circular cooling channels centred on the camber line."""
    holes = []
    for xc, r in COOLING:
        yc, _ = _camber(np.array([xc]))
        centre = Plane(origin=(CHORD * xc, CHORD * float(yc[0]), 0.0), z_dir=(0.0, 0.0, 1.0))
        holes.append(Wire([Edge.make_circle(r, centre)]))
    return holes


def build_model():
    outer, inner = build_wires()
    holes = cooling_holes()
    coating_face = Face(outer, inner_wires=[inner])
    core_face = Face(inner, inner_wires=holes)
    coating = hc.Feature(
        coating_face,
        hc.Graded(
            [
                hc.Source(outer, (1.0, 0.0, 0.0), name="hot surface (YSZ)", tolerance=SOURCE_TOLERANCE),
                hc.Source(inner, (0.0, 1.0, 0.0), name="bond coat", tolerance=SOURCE_TOLERANCE),
            ],
            law=hc.Linear(),
        ),
        "coating",
        edges={"outer": outer.edges(), "interface": inner.edges()},
    )
    core = hc.Feature(
        core_face,
        hc.Uniform((0.0, 0.0, 1.0)),
        "core",
        edges={"interface": inner.edges(), "cooling": [e for h in holes for e in h.edges()]},
    )
    return hc.Model(coating | core, MATERIALS, name="tbc_turbine_blade")


OUTER_PROFILE, INNER_PROFILE = build_wires()
"""The two profile wires (for reference computations; the model builds its own, identical ones)."""
COOLING_AREA = sum(math.pi * r * r for _, r in COOLING)

model = build_model()
# max_level caps the refinement by alpha (default resolution + 4) at quadrants of 0.8 mm, for a quick
# run; both triangulations refine the elements in the capped leaves two levels past it (measured: 6777
# triangles in 0.3 s, 830 of them still above alpha in the 0.5 mm coating; triangulation="delaunay" 6771,
# 1246 above, in 0.15 s). The default depth limit (max_level 8) meets alpha in both: 8970 triangles with
# the templates, 8725 with the delaunay run, in about 0.45 s and 0.3 s.
mesh_options = {"resolution": 4, "alpha": 0.5, "max_level": 6}

analysis = hc.Analysis(
    "heat",
    thickness=1.0,
    loads=[hc.Temperature("outer", 1200.0), hc.Temperature("cooling", 650.0)],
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
