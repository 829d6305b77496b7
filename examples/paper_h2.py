"""The example H2 of Chiu, Kou & Tan (2011), section 4 (its figure 10 is lost; this is our reconstruction).

What the paper states: three materials; edge e4 has composition (0, 1, 0), vertex v1 (1, 0, 0) and vertex
v2 (0, 0, 1); quadratic and exponential distance functions are used in node H2 and in e3; meshed with
quadtree resolution 7 and variation threshold 0.1.

What we chose (the paper does not say):

* the shape: a plate 100 x 60 whose right edge is a circular arc bulging out through (115, 30) (a
  curved material boundary); e1 is the bottom edge, e2 the top edge, e3 the right arc and e4 the left
  edge; v1 = (100, 0) and v2 = (100, 60) are the two ends of e3 (so that the compositions given on e4 and
  at v1, v2 do not contradict each other anywhere: the three sources are disjoint and the composition
  is continuous over the whole plate);
* the node law: Quadratic on the object node (the Graded function's law, applies to every source);
* "exponential in e3": the distance functions of the sources that lie on e3, v1 and v2, use the law
  ``Exponential(rate=4)`` (per-source laws override the node's; distances in units of the model size,
  115), so that the composition along e3 and near it varies exponentially between v1's and v2's;
* the materials: a titanium alloy, zirconia and alumina (isotropic, MPa / t mm^-3 / W mm^-1 K^-1).

``model`` is built at import; ``mesh_options`` are the paper's meshing parameters.
``python examples/paper_h2.py`` prints the model summary.
"""

from __future__ import annotations

import build123d as bd

from features.functions import Graded
from features.hft import Feature, Model
from features.laws import Exponential, Quadratic
from features.materials import Material
from features.sources import Source

WIDTH, HEIGHT, RISE = 100.0, 60.0, 15.0

materials = [
    Material("Ti6Al4V", E=110e3, nu=0.34, density=4.43e-9, conductivity=6.7e-3, expansion=8.6e-6, color="#8c8c9c"),
    Material("ZrO2", E=200e3, nu=0.30, density=5.68e-9, conductivity=2.0e-3, expansion=10.5e-6, color="#e0d090"),
    Material("Al2O3", E=380e3, nu=0.22, density=3.95e-9, conductivity=30.0e-3, expansion=8.1e-6, color="#c05040"),
]

mesh_options = {"resolution": 7, "alpha": 0.1}


def build_shape() -> tuple[bd.Face, dict[str, bd.Edge], dict[str, tuple[float, float]]]:
    """The plate face, its edges e1..e4 and its vertices v1, v2."""
    p0, p1, p2, p3 = (0.0, 0.0), (WIDTH, 0.0), (WIDTH, HEIGHT), (0.0, HEIGHT)
    e1 = bd.Edge.make_line(p0, p1)
    e3 = bd.Edge.make_three_point_arc(p1, (WIDTH + RISE, HEIGHT / 2), p2)
    e2 = bd.Edge.make_line(p2, p3)
    e4 = bd.Edge.make_line(p3, p0)
    face = bd.Face(bd.Wire([e1, e3, e2, e4]))
    return face, {"e1": e1, "e2": e2, "e3": e3, "e4": e4}, {"v1": p1, "v2": p2}


def build_model():
    face, edges, vertices = build_shape()
    function = Graded(
        [
            Source(edges["e4"], (0.0, 1.0, 0.0), name="e4"),
            Source(vertices["v1"], (1.0, 0.0, 0.0), law=Exponential(rate=4.0), name="v1"),
            Source(vertices["v2"], (0.0, 0.0, 1.0), law=Exponential(rate=4.0), name="v2"),
        ],
        law=Quadratic(),
        name="H2",
    )
    plate = Feature(face, function, "H2", edges=edges)
    return Model(plate, materials, name="paper_H2")


model = build_model()


PAPER = {"resolution": 7, "alpha": 0.1, "elements": 14919, "seconds": 250.0}
"""The paper's reported run (section 4: Windows 7 32-bit, 2.66 GHz, UGS NX4.0)."""


def main(argv: list[str] | None = None) -> int:
    """Print the model, mesh it at resolution 7 with alpha 0.1 and 0.2 (the paper's figure 14), report
    element counts and times next to the paper's, and draw both meshes side by side into
    ``OUT/paper_h2_alpha.png`` (OUT = argv[0], default ./out)."""
    import sys
    import time
    from pathlib import Path

    from matplotlib.figure import Figure

    from hetcad.pipeline import mesh_model
    from meshing.plot_mesh import plot_mesh
    from meshing.png import save_png

    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0]) if argv else Path.cwd() / "out"
    print(model.summary())
    fig = Figure(figsize=(13, 4.6))
    print(f"{'alpha':>6} {'elements':>9} {'nodes':>7} {'seconds':>8}   (paper: {PAPER['elements']} elements "
          f"in {PAPER['seconds']:.0f} s at resolution 7, alpha 0.1)")
    for i, alpha in enumerate((0.1, 0.2)):
        t = time.perf_counter()
        result = mesh_model(model, resolution=7, alpha=alpha)
        seconds = time.perf_counter() - t
        mesh = result.mesh
        print(f"{alpha:>6} {mesh.n_elements:>9} {mesh.n_nodes:>7} {seconds:>8.2f}")
        ax = fig.add_subplot(1, 2, i + 1)
        plot_mesh(mesh, ax=ax, colors=[m.color for m in materials],
                  title=f"resolution 7, alpha {alpha}: {mesh.n_elements} elements")
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    save_png(fig, out / "paper_h2_alpha.png", 130)
    print(f"wrote {out / 'paper_h2_alpha.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
