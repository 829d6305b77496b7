"""One part modelled twice, with build123d and with cadquery: the results must agree.

A plate 80 x 50 with its top-right corner filleted (radius 8) and a hole of radius 10 at (50, 25),
graded between two materials from the hole's edge (material ``Cu``, composition (0, 1)) to the outer
left edge (material ``Steel``, (1, 0)) with a linear law. The hole edge is named ``hole`` and the left
edge ``left``. ``build123d_model()`` and ``cadquery_model()`` build it (cadquery is optional);
``model = build123d_model()``. ``tests/test_hft.py`` checks that both give the same compositions
and areas.
"""

from __future__ import annotations

from typing import Any

import build123d as bd

from features.functions import Graded
from features.hft import Feature, Model
from features.laws import Linear
from features.materials import Material
from features.sources import Source

W, H, FILLET = 80.0, 50.0, 8.0
HOLE_CENTRE, HOLE_R = (50.0, 25.0), 10.0

materials = [
    Material("Steel", E=210e3, nu=0.30, density=7.85e-9, color="#707880"),
    Material("Cu", E=120e3, nu=0.34, density=8.96e-9, color="#c87533"),
]

mesh_options = {"resolution": 6, "alpha": 0.1}


def _model(face: Any, hole_edge: Any, left_edge: Any, name: str):
    function = Graded([Source(hole_edge, (0.0, 1.0), name="hole"), Source(left_edge, (1.0, 0.0), name="left")],
                      law=Linear(), name="hole-to-left")
    part = Feature(face, function, "plate", edges={"hole": hole_edge, "left": left_edge})
    return Model(part, materials, name=name)


def build123d_model():
    """The part built with build123d."""
    with bd.BuildSketch() as sk:
        bd.Rectangle(W, H, align=bd.Align.MIN)
        bd.fillet(sk.vertices().sort_by(bd.Axis.X)[-2:].sort_by(bd.Axis.Y)[-1], FILLET)
        with bd.Locations(HOLE_CENTRE):
            bd.Circle(HOLE_R, mode=bd.Mode.SUBTRACT)
    face = sk.sketch.faces()[0]
    hole = face.inner_wires()[0].edges()[0]
    left = [e for e in face.edges() if abs(e.center().X) < 1e-9][0]
    return _model(face, hole, left, "twin_build123d")


def cadquery_model():
    """The same part built with cadquery (ImportError without cadquery)."""
    import cadquery as cq

    sk = (
        cq.Sketch()
        .push([(W / 2, H / 2)])
        .rect(W, H)
        .reset()
        .vertices(">X and >Y")
        .fillet(FILLET)
        .reset()
        .push([HOLE_CENTRE])
        .circle(HOLE_R, mode="s")
        .reset()
    )
    face = sk._faces.Faces()[0]
    hole = face.innerWires()[0].Edges()[0]
    left = [e for e in face.Edges() if abs(e.Center().x) < 1e-9][0]
    return _model(face, hole, left, "twin_cadquery")


model = build123d_model()


def main() -> None:
    print(model.summary())


if __name__ == "__main__":
    main()
