"""The heterogeneous feature tree (HFT): leaves are features, inner nodes are Booleans.

A :class:`Feature` is a planar face (see :func:`features.geometry.as_face`), a material function and a
name, with optional named edges. Inner nodes :class:`Union`, :class:`Difference` and
:class:`Intersection` combine two subtrees; where the operands of a union or an intersection overlap, the
rule ``overlap="override"`` takes the later operand's function and ``overlap="blend"`` takes
``Blend(f_earlier, f_later)``. Operators: ``a | b`` (union, override), ``a - b``, ``a & b``.

Evaluation (:meth:`Node.evaluate` or :func:`Model`) is done on OCCT:

1. general fuse of all leaf faces with ``BOPAlgo_Builder`` (not build123d's ``fuse``, which merges
   coplanar faces) gives the *atoms*; the builder history (``Modified`` / ``IsDeleted``) says which
   leaves contain each atom;
2. the Boolean tree decides, per atom, whether it belongs to the object and which function applies;
3. atoms that end up with the same function from the same leaf are merged back into region faces
   (``ShapeUpgrade_UnifySameDomain``); a group that is not connected gives several regions
   (``name``, ``name#2``, ...);
4. the region faces are fused once more with ``BOPAlgo_Builder`` so that neighbours share their common
   edges; the result is one compound (:class:`features.model.HetObject`).

Named edges reach the evaluated object wherever (a piece of) the named edge survives; the final edges are
matched to the named source edges by geometry (every final edge that lies on a named edge gets its name;
an edge named twice keeps both names).
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any, Iterable, Mapping, Sequence

import numpy as np
from OCP.BOPAlgo import BOPAlgo_Builder
from OCP.BRepAdaptor import BRepAdaptor_Curve
from OCP.BRepGProp import BRepGProp
from OCP.Extrema import Extrema_ExtPC
from OCP.GProp import GProp_GProps
from OCP.gp import gp_Pnt
from OCP.ShapeUpgrade import ShapeUpgrade_UnifySameDomain
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE
from OCP.TopExp import TopExp
from OCP.TopoDS import TopoDS_Edge, TopoDS_Face, TopoDS_Shape

from features.geometry import AREA_EPS, as_face, face_area, face_edges, face_normal_z, shape_bounds, to_edge, to_face
from features.occ import IndexedMapOfShape, ListOfShape, _compound, shapes_of, unwrap
from hetcad.errors import ModelError

if TYPE_CHECKING:  # pragma: no cover
    from features.model import HetObject

__all__ = [
    "Node",
    "Feature",
    "Union",
    "Difference",
    "Intersection",
    "union",
    "intersection",
    "Model",
    "OVERLAP_RULES",
]

log = logging.getLogger("hetcad")

OVERLAP_RULES = ("override", "blend")
_REL_TOL = 1e-7  # geometric confusion relative to the size of the object


# ----------------------------------------------------------------------------------------------------
# edge matching helpers


def _edge_samples(edge: TopoDS_Edge, n: int = 5) -> np.ndarray:
    """``(n, 3)`` points of an edge at evenly spaced parameters (interior and ends)."""
    c = BRepAdaptor_Curve(edge)
    u0, u1 = c.FirstParameter(), c.LastParameter()
    out = np.empty((n, 3))
    for i, u in enumerate(np.linspace(u0, u1, n)):
        p = c.Value(float(u))
        out[i] = (p.X(), p.Y(), p.Z())
    return out


def _dist_to_edge(points: np.ndarray, edge: TopoDS_Edge) -> float:
    """Largest distance of ``points`` ``(n, 3)`` to ``edge`` (its parameter range, ends included)."""
    c = BRepAdaptor_Curve(edge)
    u0, u1 = c.FirstParameter(), c.LastParameter()
    p0, p1 = c.Value(u0), c.Value(u1)
    worst = 0.0
    for x, y, z in points:
        g = gp_Pnt(float(x), float(y), float(z))
        best = min(g.Distance(p0), g.Distance(p1))
        ext = Extrema_ExtPC(g, c, u0, u1)
        if ext.IsDone():
            for i in range(1, ext.NbExt() + 1):
                best = min(best, float(np.sqrt(ext.SquareDistance(i))))
        worst = max(worst, best)
    return worst


def edge_lies_on(edge: TopoDS_Edge, other: TopoDS_Edge, tol: float) -> bool:
    """True when every sample of ``edge`` lies within ``tol`` of ``other`` (``edge`` is a piece of it)."""
    return _dist_to_edge(_edge_samples(edge), other) <= tol


def _as_edges(obj: Any, where: str) -> list[TopoDS_Edge]:
    """The TopoDS edges of an edge-like object (Edge, Wire, a list of them, a ShapeList)."""
    if isinstance(obj, (list, tuple)) or type(obj).__name__ == "ShapeList":
        out: list[TopoDS_Edge] = []
        for item in obj:
            out.extend(_as_edges(item, where))
        return out
    try:
        shape = unwrap(obj)
    except TypeError as exc:
        raise ModelError(f"{where}: expected an edge, got {exc}") from None
    m = IndexedMapOfShape()
    TopExp.MapShapes_s(shape, TopAbs_EDGE, m)
    if m.Extent() == 0:
        raise ModelError(f"{where}: expected an edge, got a shape without edges ({shape.ShapeType().name})")
    return [to_edge(m.FindKey(i)) for i in range(1, m.Extent() + 1)]


# ----------------------------------------------------------------------------------------------------
# the tree


class Node:
    """A node of the heterogeneous feature tree."""

    def __or__(self, other: "Node") -> "Union":
        return Union(self, other)

    def __sub__(self, other: "Node") -> "Difference":
        return Difference(self, other)

    def __and__(self, other: "Node") -> "Intersection":
        return Intersection(self, other)

    def leaves(self) -> list["Feature"]:
        """The distinct leaves, in tree order (first occurrence)."""
        out: list[Feature] = []
        seen: set[int] = set()
        for leaf in self._iter_leaves():
            if id(leaf) not in seen:
                seen.add(id(leaf))
                out.append(leaf)
        return out

    def _iter_leaves(self) -> Iterable["Feature"]:  # pragma: no cover - overridden
        raise NotImplementedError

    def _select(self, inside: frozenset[int], index: Mapping[int, int]) -> tuple[Any, tuple, str] | None:
        """For an atom inside the leaves ``inside`` (leaf indices): ``(function, key, name)`` or None."""
        raise NotImplementedError  # pragma: no cover

    def describe(self) -> str:  # pragma: no cover - overridden
        raise NotImplementedError

    def __repr__(self) -> str:
        return self.describe()

    def evaluate(self, materials: Sequence[Any], name: str = "model") -> "HetObject":
        """Evaluate the tree on OCCT into a :class:`features.model.HetObject`."""
        return _evaluate(self, materials, name)


class Feature(Node):
    """A heterogeneous feature: one planar face, a material function and a name.

    ``edges`` maps names to edges of the face (build123d / cadquery edges or raw ``TopoDS_Edge``, one
    edge or a list). An edge that is not an edge of the face (by identity or by geometry within
    tolerance) raises :class:`ModelError` naming the feature and the edge name.
    """

    def __init__(
        self,
        shape: Any,
        material: Any,
        name: str,
        edges: Mapping[str, Any] | None = None,
    ) -> None:
        if not isinstance(name, str) or not name:
            raise ModelError(f"feature name must be a non-empty string, got {name!r}")
        self.name = name
        self.face: TopoDS_Face = as_face(shape, f"feature {name!r}")
        if not hasattr(material, "compositions"):
            raise ModelError(
                f"feature {name!r}: material must be a material function (Uniform, Graded, ...), "
                f"got {type(material).__name__}"
            )
        self.material = material
        b = shape_bounds(self.face)
        self._tol = _REL_TOL * max(b[2] - b[0], b[3] - b[1])
        self._face_edges = face_edges(self.face)
        self.edges: dict[str, tuple[TopoDS_Edge, ...]] = {}
        for ename, obj in (edges or {}).items():
            self.edges[ename] = self._resolve(ename, obj)

    def _resolve(self, ename: str, obj: Any) -> tuple[TopoDS_Edge, ...]:
        if not isinstance(ename, str) or not ename:
            raise ModelError(f"feature {self.name!r}: edge names must be non-empty strings, got {ename!r}")
        where = f"feature {self.name!r}, edge {ename!r}"
        out: list[TopoDS_Edge] = []
        for e in _as_edges(obj, where):
            match = next((fe for fe in self._face_edges if fe.IsSame(e)), None)
            if match is None:
                tol = max(self._tol, 1e-9) * 10
                samples = _edge_samples(e)
                for fe in self._face_edges:
                    if _dist_to_edge(samples, fe) <= tol and _dist_to_edge(_edge_samples(fe), e) <= tol:
                        match = fe
                        break
            if match is None:
                raise ModelError(f"{where}: the edge is not an edge of the feature's face")
            if not any(m.IsSame(match) for m in out):
                out.append(match)
        return tuple(out)

    def named(self, name: str, edge_or_edges: Any) -> "Feature":
        """A new feature with one more named edge (adds to an existing name's edges)."""
        new = Feature.__new__(Feature)
        new.__dict__.update(self.__dict__)
        new.edges = dict(self.edges)
        extra = self._resolve(name, edge_or_edges)
        old = new.edges.get(name, ())
        new.edges[name] = old + tuple(e for e in extra if not any(o.IsSame(e) for o in old))
        return new

    @property
    def edge_names(self) -> tuple[str, ...]:
        return tuple(self.edges)

    def area(self) -> float:
        return face_area(self.face)

    def _iter_leaves(self) -> Iterable["Feature"]:
        yield self

    def _select(self, inside: frozenset[int], index: Mapping[int, int]) -> tuple[Any, tuple, str] | None:
        i = index[id(self)]
        if i in inside:
            return (self.material, (i,), self.name)
        return None

    def describe(self) -> str:
        return f"Feature({self.name!r})"


def _check_overlap(overlap: str, what: str) -> str:
    if overlap not in OVERLAP_RULES:
        raise ModelError(f"{what}: overlap must be one of {OVERLAP_RULES}, got {overlap!r}")
    return overlap


def _check_node(node: Any, what: str) -> Node:
    if not isinstance(node, Node):
        raise ModelError(f"{what}: operands must be features or tree nodes, got {type(node).__name__}")
    return node


class _Binary(Node):
    op = "?"

    def __init__(self, a: Node, b: Node) -> None:
        self.a = _check_node(a, type(self).__name__)
        self.b = _check_node(b, type(self).__name__)

    def _iter_leaves(self) -> Iterable[Feature]:
        yield from self.a._iter_leaves()
        yield from self.b._iter_leaves()

    def _both(self, ra: tuple, rb: tuple) -> tuple[Any, tuple, str]:
        if self.overlap == "override":  # type: ignore[attr-defined]
            return rb
        from features.functions import Blend  # H1's module; imported when a blend is needed

        return (Blend(ra[0], rb[0]), ("blend", ra[1], rb[1]), f"{ra[2]}+{rb[2]}")


class Union(_Binary):
    """``a`` union ``b``; in the overlap ``b`` overrides ``a`` or the two are blended."""

    op = "|"

    def __init__(self, a: Node, b: Node, overlap: str = "override") -> None:
        super().__init__(a, b)
        self.overlap = _check_overlap(overlap, "Union")

    def _select(self, inside, index):
        ra, rb = self.a._select(inside, index), self.b._select(inside, index)
        if ra is not None and rb is not None:
            return self._both(ra, rb)
        return ra if ra is not None else rb

    def describe(self) -> str:
        return f"Union({self.a.describe()}, {self.b.describe()}, overlap={self.overlap!r})"


class Difference(_Binary):
    """``a`` minus ``b`` (``a``'s function applies)."""

    op = "-"

    def _select(self, inside, index):
        ra = self.a._select(inside, index)
        if ra is None or self.b._select(inside, index) is not None:
            return None
        return ra

    def describe(self) -> str:
        return f"Difference({self.a.describe()}, {self.b.describe()})"


class Intersection(_Binary):
    """``a`` intersected with ``b``; the function is ``b``'s (override) or a blend of both."""

    op = "&"

    def __init__(self, a: Node, b: Node, overlap: str = "override") -> None:
        super().__init__(a, b)
        self.overlap = _check_overlap(overlap, "Intersection")

    def _select(self, inside, index):
        ra, rb = self.a._select(inside, index), self.b._select(inside, index)
        if ra is None or rb is None:
            return None
        return self._both(ra, rb)

    def describe(self) -> str:
        return f"Intersection({self.a.describe()}, {self.b.describe()}, overlap={self.overlap!r})"


def union(*nodes: Node, overlap: str = "override") -> Node:
    """Left-to-right union of several nodes (later ones override, or blend)."""
    if not nodes:
        raise ModelError("union: needs at least one operand")
    out = nodes[0]
    for n in nodes[1:]:
        out = Union(out, n, overlap=overlap)
    return _check_node(out, "union")


def intersection(*nodes: Node, overlap: str = "override") -> Node:
    """Left-to-right intersection of several nodes."""
    if not nodes:
        raise ModelError("intersection: needs at least one operand")
    out = nodes[0]
    for n in nodes[1:]:
        out = Intersection(out, n, overlap=overlap)
    return _check_node(out, "intersection")


def Model(tree: Node, materials: Sequence[Any], name: str = "model") -> "HetObject":
    """Evaluate ``tree`` with the base ``materials`` (the composition axes, in order)."""
    _check_node(tree, "Model")
    return tree.evaluate(materials, name)


# ----------------------------------------------------------------------------------------------------
# evaluation


def _general_fuse(shapes: list[TopoDS_Shape], fuzzy: float) -> BOPAlgo_Builder:
    builder = BOPAlgo_Builder()
    for s in shapes:
        builder.AddArgument(s)
    builder.SetNonDestructive(True)
    builder.SetRunParallel(False)
    if fuzzy > 0:
        builder.SetFuzzyValue(fuzzy)
    builder.Perform()
    if builder.HasErrors():
        raise ModelError("general fuse of the feature faces failed in OpenCASCADE (BOPAlgo_Builder)")
    return builder


class _NoFuse:
    """Stand-in for a general fuse of a single shape (BOPAlgo_Builder refuses one argument)."""

    def __init__(self, shape: TopoDS_Shape) -> None:
        self._shape = shape

    def Shape(self) -> TopoDS_Shape:
        return self._shape

    def Modified(self, shape: TopoDS_Shape) -> Any:
        return ListOfShape()

    def IsDeleted(self, shape: TopoDS_Shape) -> bool:
        return False


def _images(builder: Any, shape: TopoDS_Shape) -> list[TopoDS_Shape]:
    mod = shapes_of(builder.Modified(shape))
    if mod:
        return mod
    if builder.IsDeleted(shape):
        return []
    return [shape]


def _faces_of(shape: TopoDS_Shape) -> list[TopoDS_Face]:
    m = IndexedMapOfShape()
    TopExp.MapShapes_s(shape, TopAbs_FACE, m)
    return [to_face(m.FindKey(i)) for i in range(1, m.Extent() + 1)]


def _merge(faces: list[TopoDS_Face]) -> list[TopoDS_Face]:
    """Merge faces that share edges into as few faces as possible."""
    if len(faces) == 1:
        return faces
    usd = ShapeUpgrade_UnifySameDomain(_compound(list(faces)), True, True, False)
    usd.Build()
    return _faces_of(usd.Shape())


def _centroid(face: TopoDS_Shape) -> tuple[float, float]:
    props = GProp_GProps()
    BRepGProp.SurfaceProperties_s(face, props, AREA_EPS)
    c = props.CentreOfMass()
    return (c.X(), c.Y())


def _flatten_key(key: tuple) -> tuple[int, ...]:
    out: list[int] = []
    for k in key:
        if isinstance(k, tuple):
            out.extend(_flatten_key(k))
        elif isinstance(k, int):
            out.append(k)
    return tuple(out)


def _evaluate(tree: Node, materials: Sequence[Any], name: str) -> "HetObject":
    from features.model import HetObject

    materials = tuple(materials)
    if not materials:
        raise ModelError(f"model {name!r}: needs at least one material")
    n_mat = len(materials)
    mat_names = []
    for i, m in enumerate(materials):
        mname = getattr(m, "name", None)
        if not isinstance(mname, str) or not mname:
            raise ModelError(f"model {name!r}: material {i} ({m!r}) is not a Material with a name")
        mat_names.append(mname)
    dup_m = sorted({n for n in mat_names if mat_names.count(n) > 1})
    if dup_m:
        raise ModelError(f"model {name!r}: several materials are named {dup_m}; names must be unique")
    leaves = tree.leaves()
    names = [leaf.name for leaf in leaves]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ModelError(f"model {name!r}: several different features are named {dup}; names must be unique")

    # every function must give n_materials columns
    for leaf in leaves:
        pt = np.array([_centroid(leaf.face)], dtype=float)
        b = shape_bounds(leaf.face)
        try:
            comp = np.asarray(leaf.material.compositions(pt, scale=max(b[2] - b[0], b[3] - b[1])))
        except ModelError:
            raise
        except Exception as exc:  # a user's function failing is a modelling error
            raise ModelError(f"feature {leaf.name!r}: its material function failed: {exc}") from exc
        if comp.ndim != 2 or comp.shape[1] != n_mat:
            raise ModelError(
                f"feature {leaf.name!r}: its material function gives {comp.shape[-1] if comp.ndim else 0} "
                f"composition columns, but the model has {n_mat} materials"
            )

    bounds = [shape_bounds(leaf.face) for leaf in leaves]
    size = max(max(b[2] for b in bounds) - min(b[0] for b in bounds),
               max(b[3] for b in bounds) - min(b[1] for b in bounds))
    tol = _REL_TOL * size

    # 1. atoms
    gf: Any = _general_fuse([leaf.face for leaf in leaves], 0.0) if len(leaves) > 1 else _NoFuse(leaves[0].face)
    atom_map = IndexedMapOfShape()
    TopExp.MapShapes_s(gf.Shape(), TopAbs_FACE, atom_map)
    inside: list[set[int]] = [set() for _ in range(atom_map.Extent())]
    for i, leaf in enumerate(leaves):
        for img in _images(gf, leaf.face):
            for f in _faces_of(img):
                k = atom_map.FindIndex(f)
                if k > 0:
                    inside[k - 1].add(i)
    index = {id(leaf): i for i, leaf in enumerate(leaves)}

    # 2. which atoms belong, with which function
    groups: dict[tuple, list[int]] = {}
    group_info: dict[tuple, tuple[Any, str]] = {}
    for a in range(atom_map.Extent()):
        sel = tree._select(frozenset(inside[a]), index)
        if sel is None:
            continue
        fn, key, rname = sel
        groups.setdefault(key, []).append(a)
        group_info.setdefault(key, (fn, rname))
    if not groups:
        raise ModelError(f"model {name!r}: the object {tree.describe()} is empty")

    # 3. merge atoms per group; deterministic order by the leaves involved
    order = sorted(groups, key=lambda k: (_flatten_key(k), repr(k)))
    region_faces: list[TopoDS_Face] = []
    region_fns: list[Any] = []
    region_names: list[str] = []
    for key in order:
        atoms = [to_face(atom_map.FindKey(a + 1)) for a in groups[key]]
        merged = _merge(atoms)
        merged = [f for f in merged if face_area(f) > tol * tol]
        # stable order of the pieces of one group: by centroid (x, then y)
        merged.sort(key=lambda f: tuple(round(c, 9) for c in _centroid(f)))
        fn, rname = group_info[key]
        for j, f in enumerate(merged):
            region_faces.append(f)
            region_fns.append(fn)
            region_names.append(rname if j == 0 else f"{rname}#{j + 1}")
    if not region_faces:
        raise ModelError(f"model {name!r}: the object {tree.describe()} is empty")

    # 4. fuse the regions so that they share their common edges
    if len(region_faces) > 1:
        gf2 = _general_fuse(region_faces, 0.0)
        final: list[TopoDS_Face] = []
        for r, f in enumerate(region_faces):
            imgs = [g for img in _images(gf2, f) for g in _faces_of(img)]
            if len(imgs) != 1:
                raise ModelError(
                    f"model {name!r}: region {region_names[r]!r} was split into {len(imgs)} faces when "
                    "sharing edges with its neighbours (overlapping regions?)"
                )
            final.append(imgs[0])
    else:
        final = list(region_faces)
    final = [f if face_normal_z(f) > 0 else to_face(f.Reversed()) for f in final]

    named: dict[str, list[TopoDS_Edge]] = {}
    for leaf in leaves:
        for ename, edges in leaf.edges.items():
            named.setdefault(ename, []).extend(edges)
    return HetObject(
        regions=final,
        functions=region_fns,
        region_names=region_names,
        materials=materials,
        named_source_edges=named,
        name=name,
        description=tree.describe(),
    )
