"""ANSYS verification manual VM305: a functionally graded plate under a fixed grip (plane strain).

1 x 1 plate, E(x) = E1 exp(beta x) with E1 = 1, E(1) = 8 (beta = ln 8), nu = 0.3. Bottom u_y = 0, top
u_y = 0.2, left edge on rollers (u_x = 0): with free right edge the exact field is uniaxial,
eps_yy = 0.2, sigma_xx = 0, u_x = -nu/(1-nu) eps_yy x (compatible with the rollers), and
sigma_yy(x) = E(x) eps_yy / (1 - nu^2) = 0.21978 E(x): 0.2198, 0.6216, 1.7582 at x = 0, 0.5, 1.

Two base materials A (E = 1) and B (E = 8), Voigt mixing, c_B(x) = (exp(beta x) - 1) / 7: a Graded function
with source A on the left edge, law Exponential(rate=beta), and source B on the right edge, law
SaturatingExponential(rate=beta, gain=8) (scale 1), which gives that c_B exactly. Then E = exp(beta x).

Run ``python examples/vm305_plate.py`` (needs ccx on PATH): meshes the plate, writes one deck per
material mode, solves each with ccx and prints the comparison table.
"""

from __future__ import annotations

import math
import sys
import tempfile
from pathlib import Path

import numpy as np

import hetcad as hc
from build123d import Align, Axis, Rectangle
from features.functions import Graded
from features.hft import Feature, Model
from features.laws import Exponential, SaturatingExponential
from features.materials import Material
from features.sources import Source

BETA = math.log(8.0)
NU = 0.3
EPS = 0.2
X_CHECK = (0.0, 0.5, 1.0)
EXACT = tuple(EPS / (1.0 - NU**2) * math.exp(BETA * x) for x in X_CHECK)
MAPDL = (0.226, 0.625, 1.728)

materials = [Material("A", E=1.0, nu=NU), Material("B", E=8.0, nu=NU)]

_face = Rectangle(1.0, 1.0, align=(Align.MIN, Align.MIN)).face()
_edges = {
    "left": _face.edges().sort_by(Axis.X)[0],
    "right": _face.edges().sort_by(Axis.X)[-1],
    "bottom": _face.edges().sort_by(Axis.Y)[0],
    "top": _face.edges().sort_by(Axis.Y)[-1],
}
grading = Graded([
    Source(_edges["left"], [1.0, 0.0], law=Exponential(rate=BETA), name="A"),
    Source(_edges["right"], [0.0, 1.0], law=SaturatingExponential(rate=BETA, gain=8.0), name="B"),
])
model = Model(Feature(_face, grading, "plate", edges=_edges), materials, name="vm305")

analysis = hc.Analysis(
    "plane_strain",
    loads=[hc.Fixed("bottom", uy=0.0), hc.Fixed("top", uy=EPS), hc.Fixed("left", ux=0.0)],
)

# per material mode: mesh options and deck options that reach 1 % at the three check lines (measured:
# graded 1240 six-node triangles, max error 0.64 %; element and bins 16384 quads (the depth limit,
# uniform 128 x 128), 0.81 %: element-constant moduli need cells of width < 0.01 at x = 0 and x = 1)
MESH_MODES = {
    "graded": dict(resolution=3, alpha=0.1, element="triangle6"),
    "element": dict(resolution=3, alpha=0.005, element="quad"),
    "bins": dict(resolution=3, alpha=0.005, element="quad"),
}
DECK_MODES = {
    "graded": dict(material_mode="graded"),
    "element": dict(material_mode="element"),
    "bins": dict(material_mode="bins", bin_width=0.002),
}
# what `hetcad mesh examples/vm305_plate.py -o plate.inp` uses: the graded mode
mesh_options = MESH_MODES["graded"]
deck_options = DECK_MODES["graded"]


def sigma_yy_at(mesh: "hc.Mesh", stress: np.ndarray, x: float, band: float = 0.05) -> float:
    """Nodal sigma_yy (ccx's extrapolated, averaged values) on the line x = const: the mean over the
    nodes on it, or, if none lies on it (smoothed meshes), the value at x of a straight-line fit to the
    nodes within ``band`` of it."""
    dx = mesh.points[:, 0] - x
    sel = np.flatnonzero(np.abs(dx) < 1e-9)
    if sel.size:
        return float(np.mean(stress[sel, 1]))
    sel = np.flatnonzero(np.abs(dx) < band)
    A = np.column_stack([np.ones(sel.size), dx[sel]])
    coef, *_ = np.linalg.lstsq(A, stress[sel, 1], rcond=None)
    return float(coef[0])


def _mesher():
    fn = getattr(hc, "mesh", None)
    if fn is None:  # the facade name may not be registered yet
        from hetcad.pipeline import mesh as fn
    return fn


def solve(mode: str, workdir: Path, mesh: "hc.Mesh | None" = None) -> tuple["hc.Mesh", list[float]]:
    """Mesh (unless given), write the deck of ``mode``, run ccx; sigma_yy at X_CHECK."""
    if mesh is None:
        mesh = _mesher()(model, **MESH_MODES[mode])
    deck = workdir / f"vm305_{mode}.inp"
    hc.write(mesh, deck, materials=materials, analysis=analysis, **DECK_MODES[mode])
    res = hc.run_ccx(deck, workdir, n_nodes=mesh.n_nodes)
    return mesh, [sigma_yy_at(mesh, res.stress, x) for x in X_CHECK]


def main(argv: list[str] | None = None) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        rows = []
        for mode in ("graded", "element", "bins"):
            mesh, s = solve(mode, Path(tmp))
            rows.append((mode, mesh.n_elements, s))
    print(f"{'mode':8s} {'elements':>8s}   " + "   ".join(f"x={x:<4} (err)   " for x in X_CHECK))
    print(f"{'exact':8s} {'':8s}   " + "   ".join(f"{e:.4f}          " for e in EXACT))
    print(f"{'MAPDL':8s} {'':8s}   " + "   ".join(f"{e:.4f}          " for e in MAPDL))
    for mode, n, s in rows:
        print(f"{mode:8s} {n:8d}   " + "   ".join(
            f"{v:.4f} ({100 * (v / e - 1):+.2f}%)" for v, e in zip(s, EXACT)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
