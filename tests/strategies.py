"""Hypothesis strategies for random heterogeneous models (used by tests/test_fuzz.py and the regressions).

A strategy draws a *spec*: plain data (dicts, tuples, floats) that says how to build a model, so that a
failing case prints as data and can be pasted into ``tests/regressions/`` as a regular test.
:func:`build` turns a spec into ``(model, reference)`` where ``reference`` is an independent shapely
geometry of the same part (exact for straight edges, circles as 1024-gons) for the area check.

Spec layout::

    {"scale": s, "offset": (ox, oy), "op": "single" | "union" | "difference", "overlap": "override" | "blend",
     "shapes": [shape, ...] (1 or 2), "materials": [function, ...] (one per shape), "n_materials": k}
    shape    = {"kind": "polygon", "pts": ((x, y), ...), "hole": None | (cx, cy, r)}
             | {"kind": "circle", "c": (x, y), "r": r, "hole": None | (cx, cy, r)}
    function = {"kind": "uniform", "comp": (...)}
             | {"kind": "graded", "law": law, "sources": [(("point", x, y) | ("segment", x0, y0, x1, y1),
                                                          comp, law | None), ...]}
    law      = ("linear",) | ("quadratic",) | ("power", p) | ("exponential", r)
             | ("saturating_exponential", r, g) | ("smoothstep",) | ("callable",)

Coordinates in a spec are in unit-ish model space; ``scale`` and ``offset`` are applied by :func:`build`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import shapely
from hypothesis import strategies as st

__all__ = ["model_specs", "mesh_options", "build", "law_of", "callable_law_fn"]


# ------------------------------------------------------------------------------------------ pieces
def _star_polygon(draw: Any, cx: float, cy: float) -> tuple[tuple[float, float], ...]:
    """A simple (star-shaped around (cx, cy)) polygon of 3..7 vertices, counter-clockwise."""
    n = draw(st.integers(3, 7))
    gaps = draw(st.lists(st.integers(1, 4), min_size=n, max_size=n))
    radii = draw(st.lists(st.integers(4, 12), min_size=n, max_size=n))
    rot = draw(st.integers(0, 15)) * (2 * math.pi / 16)
    total = float(sum(gaps))
    # largest angular gap must stay < pi, else the centre leaves the polygon's kernel
    if max(gaps) / total >= 0.5:
        gaps = [1] * n
        total = float(n)
    pts, acc = [], 0.0
    for g, r in zip(gaps, radii):
        a = rot + 2 * math.pi * acc / total
        pts.append((round(cx + r / 8.0 * math.cos(a), 12), round(cy + r / 8.0 * math.sin(a), 12)))
        acc += g
    return tuple(pts)


def _inscribed(pts: tuple[tuple[float, float], ...], cx: float, cy: float) -> float:
    """Distance from (cx, cy) to the polygon's boundary."""
    return float(shapely.Polygon(pts).exterior.distance(shapely.Point(cx, cy)))


@st.composite
def shape_specs(draw: Any, cx: float = 0.0, cy: float = 0.0, holes: bool = True) -> dict[str, Any]:
    kind = draw(st.sampled_from(["polygon", "polygon", "circle"]))
    hole = None
    if kind == "polygon":
        pts = _star_polygon(draw, cx, cy)
        inner = _inscribed(pts, cx, cy)
        if holes and inner > 0.05 and draw(st.booleans()):
            frac = draw(st.integers(2, 7)) / 10.0
            hole = (cx, cy, round(frac * inner, 12))
        return {"kind": "polygon", "pts": pts, "hole": hole}
    r = draw(st.integers(4, 12)) / 8.0
    if holes and draw(st.booleans()):
        frac = draw(st.integers(2, 6)) / 10.0
        off = draw(st.integers(-2, 2)) / 10.0 * r
        hole = (cx + off, cy, round(frac * r, 12))
    return {"kind": "circle", "c": (cx, cy), "r": r, "hole": hole}


LAWS = ["linear", "quadratic", "power", "exponential", "saturating_exponential", "smoothstep", "callable"]


@st.composite
def law_specs(draw: Any) -> tuple:
    name = draw(st.sampled_from(LAWS))
    if name == "power":
        return ("power", draw(st.sampled_from([1.0, 1.5, 2.0, 3.0])))
    if name == "exponential":
        return ("exponential", draw(st.sampled_from([0.5, 1.0, 2.0, 3.0])))
    if name == "saturating_exponential":
        return ("saturating_exponential", draw(st.sampled_from([0.5, 1.0, 2.0])),
                draw(st.sampled_from([0.5, 1.0, 2.0])))
    return (name,)


@st.composite
def compositions(draw: Any, k: int) -> tuple[float, ...]:
    w = draw(st.lists(st.integers(0, 4), min_size=k, max_size=k))
    if sum(w) == 0:
        w[0] = 1
    s = float(sum(w))
    c = [x / s for x in w]
    c[-1] = 1.0 - sum(c[:-1])
    return tuple(max(0.0, x) for x in c)


@st.composite
def function_specs(draw: Any, shape: dict[str, Any], k: int) -> dict[str, Any]:
    if draw(st.integers(0, 3)) == 0:
        return {"kind": "uniform", "comp": draw(compositions(k))}
    n = draw(st.integers(1, 3))
    if shape["kind"] == "polygon":
        verts = shape["pts"]
    else:
        (cx, cy), r = shape["c"], shape["r"]
        verts = tuple((cx + r * math.cos(a), cy + r * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 8, endpoint=False))
    sources = []
    for _ in range(n):
        i = draw(st.integers(0, len(verts) - 1))
        if shape["kind"] == "polygon" and draw(st.booleans()):
            (x0, y0), (x1, y1) = verts[i], verts[(i + 1) % len(verts)]
            geo: tuple = ("segment", x0, y0, x1, y1)
        else:
            x, y = verts[i]
            geo = ("point", x, y)
        law = draw(st.one_of(st.none(), law_specs()))
        sources.append((geo, draw(compositions(k)), law))
    return {"kind": "graded", "law": draw(law_specs()), "sources": sources}


@st.composite
def model_specs(draw: Any, ops: tuple[str, ...] = ("single", "union", "difference")) -> dict[str, Any]:
    """A random model spec (see the module docstring)."""
    op = draw(st.sampled_from(ops))
    k = draw(st.sampled_from([2, 2, 3]))
    shapes = [draw(shape_specs(0.0, 0.0))]
    if op != "single":
        dx = draw(st.integers(-10, 10)) / 8.0
        dy = draw(st.integers(-10, 10)) / 8.0
        shapes.append(draw(shape_specs(dx, dy, holes=False)))
    mats = [draw(function_specs(s, k)) for s in shapes]
    scale = draw(st.sampled_from([1.0, 1.0, 1.0, 10.0, 0.01, 250.0]))
    offset = (draw(st.sampled_from([0.0, 0.0, 3.0, -40.0])), draw(st.sampled_from([0.0, 0.0, 1.5, 17.0])))
    return {"scale": scale, "offset": offset, "op": op, "overlap": draw(st.sampled_from(["override", "blend"])),
            "shapes": shapes, "materials": mats, "n_materials": k}


@st.composite
def mesh_options(draw: Any, max_resolution: int = 5) -> dict[str, Any]:
    """resolution 3..max_resolution, alpha 0.05..0.5, element kind, smoothing on/off."""
    res = draw(st.integers(3, max_resolution))
    alpha = draw(st.sampled_from([0.05, 0.1, 0.15, 0.2, 0.3, 0.5]))
    element = draw(st.sampled_from(["triangle", "triangle", "quad"]))
    smooth = draw(st.sampled_from([True, True, False]))
    return {"resolution": res, "alpha": alpha, "element": element, "smooth": smooth}


# ------------------------------------------------------------------------------------------ build
def callable_law_fn(t: np.ndarray) -> np.ndarray:
    """The deterministic user law the fuzz models use for ``("callable",)``."""
    return t + 0.5 * t * t


def law_of(spec: tuple | None):
    from features.laws import (Callable, Exponential, Linear, Power, Quadratic, SaturatingExponential,
                               Smoothstep)

    if spec is None:
        return None
    name = spec[0]
    if name == "linear":
        return Linear()
    if name == "quadratic":
        return Quadratic()
    if name == "power":
        return Power(spec[1])
    if name == "exponential":
        return Exponential(spec[1])
    if name == "saturating_exponential":
        return SaturatingExponential(spec[1], spec[2])
    if name == "smoothstep":
        return Smoothstep()
    if name == "callable":
        return Callable(callable_law_fn, name="t+t^2/2")
    raise ValueError(name)


def _tx(spec: dict[str, Any]):
    s, (ox, oy) = float(spec["scale"]), spec["offset"]
    return lambda x, y: (ox + s * x, oy + s * y)


def _shape(spec: dict[str, Any], sh: dict[str, Any]):
    """(build123d face, shapely polygon, straight?) of one shape spec."""
    import build123d as bd

    tx, s = _tx(spec), float(spec["scale"])
    if sh["kind"] == "polygon":
        pts = [tx(*p) for p in sh["pts"]]
        face = bd.Polygon(*pts, align=None).faces()[0]
        ref = shapely.Polygon(pts)
        straight = True
    else:
        c = tx(*sh["c"])
        r = s * sh["r"]
        face = (bd.Pos(*c) * bd.Circle(r)).faces()[0]
        ref = shapely.Point(c).buffer(r, quad_segs=256)
        straight = False
    if sh.get("hole") is not None:
        hx, hy, hr = sh["hole"]
        hc = tx(hx, hy)
        face = (face - bd.Pos(*hc) * bd.Circle(s * hr)).faces()[0]
        ref = ref.difference(shapely.Point(hc).buffer(s * hr, quad_segs=256))
        straight = False
    return face, ref, straight


def _function(spec: dict[str, Any], f: dict[str, Any]):
    import build123d as bd

    from features.functions import Graded, Uniform
    from features.sources import Source

    if f["kind"] == "uniform":
        return Uniform(tuple(f["comp"]))
    tx = _tx(spec)
    sources = []
    for i, (geo, comp, law) in enumerate(f["sources"]):
        if geo[0] == "point":
            g: Any = tx(geo[1], geo[2])
        else:
            a, b = tx(geo[1], geo[2]), tx(geo[3], geo[4])
            g = bd.Edge.make_line(bd.Vector(*a, 0), bd.Vector(*b, 0))
        sources.append(Source(g, tuple(comp), law=law_of(law), name=f"s{i}"))
    return Graded(sources, law=law_of(f["law"]))


def build(spec: dict[str, Any]):
    """``(model, reference, straight)``: the evaluated ``HetObject``, an independent shapely geometry of
    the part, and whether every boundary is straight (then the reference area is exact)."""
    from features.hft import Difference, Feature, Union
    from features.materials import Material

    k = int(spec["n_materials"])
    mats = [Material(f"m{i}", E=100.0 * (i + 1), nu=0.3) for i in range(k)]
    feats, refs, straight = [], [], True
    for i, (sh, f) in enumerate(zip(spec["shapes"], spec["materials"])):
        face, ref, st_ = _shape(spec, sh)
        feats.append(Feature(face, _function(spec, f), f"f{i}"))
        refs.append(ref)
        straight &= st_
    if spec["op"] == "single":
        tree, ref = feats[0], refs[0]
    elif spec["op"] == "union":
        tree, ref = Union(feats[0], feats[1], overlap=spec["overlap"]), refs[0].union(refs[1])
    else:
        tree, ref = Difference(feats[0], feats[1]), refs[0].difference(refs[1])
        # the cut shape's boundary is the second shape's: curved if that is a circle
        straight = straight and spec["shapes"][1]["kind"] == "polygon"
    return tree.evaluate(mats, name="fuzz"), ref, straight
