"""The one place that smooths over differences between OCP versions and front ends.

Works on OCP 7.9 (cadquery 2.8 / build123d 0.12) and OCP 8.0 (build123d 0.13): OCP 8 moved the collection
classes (``TopTools_ListOfShape`` ...) to ``OCP.collections`` under new names.
Every other module of ``features`` takes OCP collection classes and shape unwrapping from here.
"""

from __future__ import annotations

from typing import Any

from OCP.TopoDS import TopoDS_Shape

try:  # OCP 7.x
    from OCP.TopTools import TopTools_ListOfShape as ListOfShape
    from OCP.TopTools import TopTools_IndexedMapOfShape as IndexedMapOfShape
except ImportError:  # OCP 8.x
    from OCP.collections import List_TopoDS_Shape as ListOfShape  # type: ignore[no-redef]
    try:  # the map type TopExp.MapShapes accepts on OCP 8.0
        from OCP.collections import (  # type: ignore[no-redef]
            IndexedMap_TopoDS_Shape_TopTools_ShapeMapHasher as IndexedMapOfShape,
        )
    except ImportError:
        from OCP.collections import IndexedMap_TopoDS_Shape as IndexedMapOfShape  # type: ignore[no-redef]

import OCP

__all__ = ["ListOfShape", "IndexedMapOfShape", "unwrap", "OCP_VERSION", "list_of_shapes", "shapes_of"]

OCP_VERSION: str = getattr(OCP, "__version__", "unknown")


def unwrap(obj: Any) -> TopoDS_Shape:
    """The ``TopoDS_Shape`` behind any front-end object.

    Accepts a raw ``TopoDS_Shape``; build123d objects (``.wrapped``: Face, Sketch, Edge, Wire, Vertex,
    and builder contexts such as ``BuildSketch`` through their ``.sketch``); cadquery ``Workplane``
    (``.val()``; several objects are combined by the caller), ``Sketch`` (``._faces``) and shapes
    (``.wrapped``). Raises ``TypeError`` for anything else; callers turn that into a ModelError that names
    the feature.
    """
    if isinstance(obj, TopoDS_Shape):
        return obj
    # build123d builders (BuildSketch, BuildLine): the built object
    for attr in ("sketch", "line"):
        if type(obj).__name__.startswith("Build") and hasattr(obj, attr):
            return unwrap(getattr(obj, attr))
    # cadquery Workplane: its objects on the stack
    if type(obj).__name__ == "Workplane" and hasattr(obj, "vals"):
        vals = [v for v in obj.vals() if hasattr(v, "wrapped")]
        if not vals:
            raise TypeError("cadquery Workplane holds no shapes")
        if len(vals) == 1:
            return unwrap(vals[0])
        return _compound([unwrap(v) for v in vals])
    # cadquery Sketch: its faces
    if type(obj).__name__ == "Sketch" and hasattr(obj, "_faces") and not hasattr(obj, "wrapped"):
        return unwrap(obj._faces)
    wrapped = getattr(obj, "wrapped", None)
    if isinstance(wrapped, TopoDS_Shape):
        return wrapped
    raise TypeError(f"not a shape: {type(obj).__module__}.{type(obj).__name__}")


def _compound(shapes: list[TopoDS_Shape]) -> TopoDS_Shape:
    from OCP.BRep import BRep_Builder
    from OCP.TopoDS import TopoDS_Compound

    comp = TopoDS_Compound()
    builder = BRep_Builder()
    builder.MakeCompound(comp)
    for s in shapes:
        builder.Add(comp, s)
    return comp


def list_of_shapes(shapes: list[TopoDS_Shape]) -> Any:
    """An OCCT list of shapes (``TopTools_ListOfShape`` / ``List_TopoDS_Shape``)."""
    lst = ListOfShape()
    for s in shapes:
        lst.Append(s)
    return lst


def shapes_of(lst: Any) -> list[TopoDS_Shape]:
    """The shapes of an OCCT list (``TopTools_ListOfShape`` / ``List_TopoDS_Shape``), in order.

    Python iteration over these lists costs about 0.2 ms per list on both OCP 7.9 and 8.0 (measured:
    210 one-face ``Modified`` lists of a batched Common, 45 ms iterated, 0.8 ms this way), so this reads a
    copy with ``First``/``RemoveFirst``; the list itself is left as it was."""
    n = lst.Size()
    if n == 0:
        return []
    if n == 1:
        return [lst.First()]
    work = type(lst)(lst)
    out = []
    while work.Size():
        out.append(work.First())
        work.RemoveFirst()
    return out
