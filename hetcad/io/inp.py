"""CalculiX / Abaqus ``.inp`` decks: nodes, typed elements, sets, materials from compositions, a step.

Our own writer (meshio's writes no materials, types triangles as R3D3 and prints coordinates ccx rejects).

Element types by analysis kind and element kind:

================  ========  =========  ======
kind              triangle  triangle6  quad
================  ========  =========  ======
plane_stress      CPS3      CPS6       CPS4
plane_strain      CPE3      CPE6       CPE4
axisymmetric      CAX3      CAX6       CAX4
heat (ccx)        CPS3      CPS6       CPS4
heat (abaqus)     DC2D3     DC2D6      DC2D4
================  ========  =========  ======

CalculiX 2.20 rejects the DC2D* types ("unknown element type", checked), and runs 2D conduction on plane
elements in a ``*HEAT TRANSFER`` step; ``heat_elements="abaqus"`` writes DC2D* for Abaqus.

Material modes (``material_mode=``), properties from the compositions through a mixing rule
(:func:`features.materials.mix_properties`):

- ``"element"``: one property set per element from its mean composition; elements with identical
  property sets share one ``*MATERIAL`` / ``*SOLID SECTION`` (ELSET ``M<i>``).
- ``"bins"``: compositions binned on a grid of per-component width ``bin_width / sqrt(k)`` (so that two
  compositions in one bin differ by at most ``bin_width`` in the Euclidean norm of eq. 2 of the paper);
  one material per non-empty bin, at the mean composition of its elements (ELSET ``BIN<i>``).
  ``bin_width`` defaults to ``mesh.info["alpha"]`` or 0.05.
- ``"graded"`` (two-material gradings, mechanical analyses): the nodal composition of the second
  material is carried as the nodal TEMPERATURE (``*INITIAL CONDITIONS, TYPE=TEMPERATURE``) and one
  material has ``*ELASTIC`` tabulated over temperature, so that the modulus varies inside elements.
  ccx 2.20 rejects ``*INITIAL CONDITIONS, TYPE=FIELD`` ("unknown type", checked); without ``*EXPANSION``
  the carrier temperature causes no thermal strain, and without a ``*TEMPERATURE`` card the step keeps the
  initial temperatures. Not possible for heat analyses (temperature is the unknown there).
  Measured in ccx 2.20: for 6-node triangles the modulus varies between integration points; for the
  linear CPE3/CPS3/CPE4/... elements ccx evaluates the table once per element, at the mean of its nodal
  temperatures, so there the graded mode is an element mode with nodal-average compositions. Use
  ``triangle6`` meshes to profit from it (VM305: 16 six-node triangles reach 1 %).
  Nodes on an interface where the composition jumps get one value (``mesh.node_composition``).

Sets: ``NSET`` per ``mesh.node_sets`` name, ``*SURFACE, TYPE=ELEMENT`` (faces ``S1..S4``) per
``mesh.edge_sets`` name, ``ELSET`` per region, ``ELSET=EALL`` with every element. Names are upper-cased
(ccx is case-insensitive) and reduced to letters, digits and ``_``; the mapping is in the deck's header.

Numbers are written with Python's shortest round-trip repr (``0.1``, ``1e-05``): exact, and read by ccx.
"""

from __future__ import annotations

import logging
import math
import os
import re
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from hetcad.analysis import Analysis, Fixed, Flux, Pressure, Temperature, Traction
from hetcad.errors import ExportError, MeshingError
from hetcad.io import register
from hetcad.io._atomic import atomic_open

__all__ = ["write_inp", "run_ccx", "CcxResults", "element_type", "deck_materials"]

log = logging.getLogger("hetcad")

_TYPES = {
    "plane_stress": {"triangle": "CPS3", "triangle6": "CPS6", "quad": "CPS4"},
    "plane_strain": {"triangle": "CPE3", "triangle6": "CPE6", "quad": "CPE4"},
    "axisymmetric": {"triangle": "CAX3", "triangle6": "CAX6", "quad": "CAX4"},
    "heat": {"triangle": "CPS3", "triangle6": "CPS6", "quad": "CPS4"},
    "heat_abaqus": {"triangle": "DC2D3", "triangle6": "DC2D6", "quad": "DC2D4"},
}
MODES = ("element", "bins", "graded")


def element_type(analysis_kind: str, element_kind: str, heat_elements: str = "ccx") -> str:
    """The CalculiX / Abaqus element type name for an analysis kind and a mesh element kind."""
    key = analysis_kind
    if analysis_kind == "heat" and heat_elements == "abaqus":
        key = "heat_abaqus"
    try:
        return _TYPES[key][element_kind]
    except KeyError:
        raise ExportError(
            f"inp: no element type for analysis {analysis_kind!r} and element kind {element_kind!r}"
        ) from None


def _num(x: float) -> str:
    v = float(x)
    if not math.isfinite(v):
        raise ExportError(f"inp: non-finite number {v!r}")
    if v == 0.0:
        return "0"  # also turns -0.0 into 0
    text = repr(v)  # shortest exact form ...
    # ... unless it is longer than the 20 characters ccx reads in a field: then 13 significant digits,
    # which never need more than 20 ("-1.234567890123e-100")
    return text if len(text) <= 20 else f"{v:.13g}"


# -- names --------------------------------------------------------------------------------------------
class _Names:
    """Unique ccx names (upper case, [A-Z0-9_], <= 70 characters) within one namespace."""

    def __init__(self, reserved: Sequence[str] = ()) -> None:
        self.used: set[str] = set(reserved)
        self.map: dict[str, str] = {}

    def get(self, name: str, prefix: str = "") -> str:
        if name in self.map:
            return self.map[name]
        base = re.sub(r"[^A-Za-z0-9_]", "_", prefix + name).upper()[:70] or "SET"
        if not base[0].isalpha():
            base = "S_" + base
        out, i = base, 2
        while out in self.used:
            out = f"{base[:64]}_{i}"
            i += 1
        self.used.add(out)
        self.map[name] = out
        return out


def _write_ids(fh: IO[str], ids: NDArray[np.int64], per_line: int = 8) -> None:
    ids = np.asarray(ids, dtype=np.int64).ravel()
    for i in range(0, ids.size, per_line):
        fh.write(", ".join(str(int(v)) for v in ids[i : i + per_line]) + "\n")


# -- materials -----------------------------------------------------------------------------------------
def _base_materials(mesh: Any, materials: Any, needed_for: str) -> list[Any]:
    names = list(mesh.material_names)
    if materials is None:
        raise ExportError(
            f"inp: {needed_for} needs materials, but none were given: pass materials=[Material, ...], one "
            f"per mesh material ({', '.join(names) or 'the mesh has none'})"
        )
    if not names:
        raise ExportError(f"inp: {needed_for} needs materials, but the mesh has no composition axes")
    if isinstance(materials, Mapping):
        missing = [n for n in names if n not in materials]
        if missing:
            raise ExportError(
                f"inp: materials lack {', '.join(map(repr, missing))} (mesh materials: {', '.join(names)}; "
                f"given: {', '.join(map(str, materials))})"
            )
        return [materials[n] for n in names]
    mats = list(materials)
    if len(mats) != len(names):
        raise ExportError(
            f"inp: {len(mats)} materials given for {len(names)} mesh materials ({', '.join(names)})"
        )
    given = [getattr(m, "name", None) for m in mats]
    if given != names and sorted(map(str, given)) == sorted(names):
        by = {m.name: m for m in mats}
        mats = [by[n] for n in names]
    elif given != names:
        raise ExportError(
            f"inp: material names {given} do not match the mesh materials {names} (give them in that order "
            "or as a mapping name -> Material)"
        )
    return mats


def _mix(comps: NDArray[np.float64], mats: list[Any], rule: Any) -> dict[str, NDArray[np.float64]]:
    from features.materials import MixingRule, mix_properties  # features layer: imported when used

    try:
        rule_ = MixingRule(rule) if rule is not None else MixingRule.VOIGT
        return mix_properties(np.asarray(comps, dtype=np.float64), mats, rule_)
    except ExportError:
        raise
    except Exception as exc:  # ModelError and friends: re-raise as an export problem, keeping the cause
        raise ExportError(f"inp: mixing material properties failed: {exc}") from exc


@dataclass(frozen=True)
class DeckMaterial:
    """One ``*MATERIAL`` of a deck: its name, the elements (0-based) that use it and its properties.

    ``table`` is set in the graded mode: ``(t, 3)`` rows ``(E, nu, carrier)``.
    """

    name: str
    elements: NDArray[np.int64]
    properties: dict[str, float]
    composition: NDArray[np.float64] | None = None
    table: NDArray[np.float64] | None = None


def _prop_keys(kind: str) -> tuple[str, ...]:
    return ("conductivity",) if kind == "heat" else ("E", "nu", "density")


def deck_materials(mesh: Any, materials: Any, kind: str, mode: str = "element", *, rule: Any = None,
                   bin_width: float | None = None, table_points: int = 21,
                   ) -> tuple[list[DeckMaterial], NDArray[np.float64] | None]:
    """The deck's materials, and (graded mode) the nodal carrier values ``(n,)``.

    See the module docstring for the modes. Elements are 0-based global indices.
    """
    if mode not in MODES:
        raise ExportError(f"inp: material_mode must be one of {', '.join(MODES)}, got {mode!r}")
    mats = _base_materials(mesh, materials, f"a deck with material_mode={mode!r}")
    keys = _prop_keys(kind)
    m = mesh.n_elements
    k = mesh.n_materials
    if mode == "graded":
        if kind == "heat":
            raise ExportError(
                "inp: material_mode='graded' carries the composition as temperature and cannot be used "
                "for a heat analysis; use 'element' or 'bins'"
            )
        used = np.flatnonzero(np.any(mesh.node_composition > 0.0, axis=0))
        if k < 2 or used.size > 2:
            raise ExportError(
                f"inp: material_mode='graded' needs a two-material grading; the mesh uses "
                f"{used.size} of its materials ({', '.join(mesh.material_names)})"
            )
        a, b = (int(used[0]), int(used[1])) if used.size == 2 else ((0, 1) if int(used[0]) != 1 else (0, 1))
        if table_points < 2:
            raise ExportError(f"inp: table_points must be >= 2, got {table_points}")
        t = np.linspace(0.0, 1.0, int(table_points))
        comp = np.zeros((t.size, k))
        comp[:, a] = 1.0 - t
        comp[:, b] = t
        props = _mix(comp, mats, rule)
        table = np.column_stack([props["E"], props["nu"], t])
        carrier = np.clip(mesh.node_composition[:, b], 0.0, 1.0)
        return [DeckMaterial("GRADED", np.arange(m, dtype=np.int64), {}, None, table)], carrier

    if mode == "element":
        comps = mesh.element_composition
        props = _mix(comps, mats, rule)
        P = np.column_stack([props[key] for key in keys])
        uniq, inverse = np.unique(P, axis=0, return_inverse=True)
        inverse = inverse.ravel()
        out = []
        for i, row in enumerate(uniq):
            els = np.flatnonzero(inverse == i).astype(np.int64)
            out.append(DeckMaterial(f"M{i + 1}", els, dict(zip(keys, map(float, row))),
                                    comps[els].mean(axis=0)))
        return out, None

    # bins
    width = bin_width if bin_width is not None else float(mesh.info.get("alpha", 0.05))
    if not (width > 0.0 and math.isfinite(width)):
        raise ExportError(f"inp: bin_width must be positive and finite, got {width!r}")
    w = width / math.sqrt(k)
    comps = mesh.element_composition
    idx = np.floor(np.clip(comps, 0.0, 1.0) / w).astype(np.int64)
    keys_u, inverse = np.unique(idx, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    reps = np.zeros((keys_u.shape[0], k))
    np.add.at(reps, inverse, comps)
    counts = np.bincount(inverse, minlength=keys_u.shape[0])
    reps /= counts[:, None]
    reps /= reps.sum(axis=1, keepdims=True)
    props = _mix(reps, mats, rule)
    out = []
    for i in range(keys_u.shape[0]):
        els = np.flatnonzero(inverse == i).astype(np.int64)
        out.append(DeckMaterial(f"BIN{i + 1}", els, {key: float(props[key][i]) for key in keys}, reps[i]))
    return out, None


# -- edges --------------------------------------------------------------------------------------------
def _edge_nodes(mesh: Any, rows: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64] | None]:
    """Corner pairs ``(q, 2)`` and mid-side nodes ``(q,)`` (or None if no element is quadratic; -1 where
    an element is linear) of edge rows ``(q, 2)`` (element, local edge)."""
    try:
        nodes = mesh.edge_nodes(rows)
    except MeshingError as exc:
        raise ExportError(f"inp: {exc}") from exc
    mids = nodes[:, 2]
    return nodes[:, :2], (mids if np.any(mids >= 0) else None)


# -- writer --------------------------------------------------------------------------------------------
def write_inp(mesh: Any, path: str | os.PathLike[str], *, materials: Any = None,
              analysis: Analysis | None = None, material_mode: str = "element", rule: Any = None,
              bin_width: float | None = None, table_points: int = 21, kind: str | None = None,
              heat_elements: str = "ccx", ip_output: bool = False, **options: Any) -> None:
    """Write a CalculiX / Abaqus deck.

    ``analysis`` adds a step with its loads and outputs (the deck then runs in ccx unedited) and decides
    the element types; without it ``kind`` (default ``"plane_stress"``) does, and the deck holds the mesh,
    sets and (if ``materials`` are given) materials and sections. ``ip_output`` adds ``*EL PRINT`` of
    integration-point stresses / fluxes to the ``.dat`` file.
    """
    if options:
        raise ExportError(f"inp: unknown options {', '.join(sorted(options))}")
    if heat_elements not in ("ccx", "abaqus"):
        raise ExportError(f"inp: heat_elements must be 'ccx' or 'abaqus', got {heat_elements!r}")
    if analysis is not None and not isinstance(analysis, Analysis):
        raise ExportError(f"inp: analysis must be a hetcad.Analysis, got {type(analysis).__name__}")
    akind = analysis.kind if analysis is not None else (kind or "plane_stress")
    if akind not in _TYPES:
        raise ExportError(f"inp: unknown analysis kind {akind!r}")
    thickness = analysis.thickness if analysis is not None else 1.0

    # everything that can fail is computed before the file is opened
    need = analysis is not None or materials is not None
    dmats, carrier = (
        deck_materials(mesh, materials, akind, material_mode, rule=rule, bin_width=bin_width,
                       table_points=table_points)
        if need else ([], None)
    )
    if dmats and akind == "heat":
        bad = [d.name for d in dmats if not d.properties.get("conductivity", 0.0) > 0.0]
        if bad:
            raise ExportError(f"inp: heat analysis needs conductivity > 0; zero in material(s) {bad[:5]}")
    types = [element_type(akind, b.kind, heat_elements) for b in mesh.blocks]

    # material names (M<i>, BIN<i>, GRADED) double as their ELSET names: reserved before the regions'
    nsets, elsets, surfs = _Names(["EALL", "NALL"]), _Names(["EALL"] + [d.name for d in dmats]), _Names()
    region_elsets = [(elsets.get(r), i) for i, r in enumerate(mesh.region_names)]
    nset_names = {name: nsets.get(name) for name in sorted(mesh.node_sets)}
    surf_names = {name: surfs.get(name) for name in sorted(mesh.edge_sets)}
    # edge sets without a node set of the same name get one (for *BOUNDARY on an edge set)
    edge_nsets = {name: nsets.get(name) for name in sorted(mesh.edge_sets)
                  if name not in mesh.node_sets and mesh.edge_sets[name].size}
    all_nsets = {**nset_names, **edge_nsets}

    steps_text = _steps(mesh, analysis, all_nsets, ip_output) if analysis is not None else ""

    with atomic_open(path, "w") as fh:
        fh.write("** hetcad CalculiX/Abaqus deck\n")
        fh.write(f"** nodes {mesh.n_nodes}, elements {mesh.n_elements}, analysis {akind}, "
                 f"material mode {material_mode if need else 'none'}\n")
        for name, ccx in nset_names.items():
            fh.write(f"** node set {name!r} -> {ccx}\n")
        for name, ccx in surf_names.items():
            fh.write(f"** edge set {name!r} -> NSET/SURFACE {ccx}\n")
        for (ccx, i) in region_elsets:
            fh.write(f"** region {mesh.region_names[i]!r} -> ELSET {ccx}\n")
        fh.write("*NODE, NSET=NALL\n")
        for i, (x, y) in enumerate(mesh.points):
            fh.write(f"{i + 1}, {_num(x)}, {_num(y)}\n")
        offs = mesh.block_offsets
        for bi, (b, t) in enumerate(zip(mesh.blocks, types)):
            if not b.n_elements:
                continue
            fh.write(f"*ELEMENT, TYPE={t}, ELSET=EALL\n")
            ids = np.arange(offs[bi], offs[bi + 1]) + 1
            for eid, row in zip(ids, b.nodes + 1):
                fh.write(f"{int(eid)}, " + ", ".join(str(int(v)) for v in row) + "\n")
        for ccx, i in region_elsets:
            els = np.flatnonzero(mesh.element_region == i)
            if els.size:
                fh.write(f"*ELSET, ELSET={ccx}\n")
                _write_ids(fh, els + 1)
        for name, ccx in nset_names.items():
            ids = np.unique(mesh.node_sets[name])
            if ids.size:
                fh.write(f"*NSET, NSET={ccx}\n")
                _write_ids(fh, ids + 1)
        for name, ccx in surf_names.items():
            rows = mesh.edge_sets[name]
            if not rows.size:
                continue
            if name in edge_nsets:  # the nodes of the edge, for *BOUNDARY on an edge set
                pairs, mids = _edge_nodes(mesh, rows)
                ids = np.unique(np.concatenate([pairs.ravel()] + ([mids[mids >= 0]] if mids is not None else [])))
                fh.write(f"*NSET, NSET={edge_nsets[name]}\n")
                _write_ids(fh, ids + 1)
            fh.write(f"*SURFACE, NAME={ccx}, TYPE=ELEMENT\n")
            order = np.lexsort((rows[:, 1], rows[:, 0]))
            for e, j in rows[order]:
                fh.write(f"{int(e) + 1}, S{int(j) + 1}\n")
        for d in dmats:
            fh.write(f"*ELSET, ELSET={d.name}\n")
            _write_ids(fh, d.elements + 1)
        for d in dmats:
            fh.write(f"*MATERIAL, NAME={d.name}\n")
            if d.composition is not None:
                fh.write("** composition " + ", ".join(
                    f"{n}={_num(c)}" for n, c in zip(mesh.material_names, d.composition)) + "\n")
            if d.table is not None:
                fh.write("** E, nu tabulated over the composition of the second material, carried as "
                         "TEMPERATURE\n*ELASTIC\n")
                for E, nu, t in d.table:
                    fh.write(f"{_num(E)}, {_num(nu)}, {_num(t)}\n")
            elif akind == "heat":
                fh.write(f"*CONDUCTIVITY\n{_num(d.properties['conductivity'])}\n")
            else:
                fh.write(f"*ELASTIC\n{_num(d.properties['E'])}, {_num(d.properties['nu'])}\n")
                if d.properties.get("density", 0.0) > 0.0:
                    fh.write(f"*DENSITY\n{_num(d.properties['density'])}\n")
            fh.write(f"*SOLID SECTION, ELSET={d.name}, MATERIAL={d.name}\n")
            if akind != "axisymmetric":
                fh.write(f"{_num(thickness)}\n")
        if carrier is not None:
            fh.write("** nodal composition of the graded material, carried as temperature\n")
            fh.write("*INITIAL CONDITIONS, TYPE=TEMPERATURE\n")
            for i, c in enumerate(carrier):
                fh.write(f"{i + 1}, {_num(c)}\n")
        fh.write(steps_text)


def _steps(mesh: Any, analysis: Analysis, nset_names: dict[str, str], ip_output: bool) -> str:
    known_nodes = sorted(set(mesh.node_sets) | set(mesh.edge_sets))
    known_edges = sorted(mesh.edge_sets)
    heat = analysis.is_heat

    def node_target(ld: Any) -> str:
        if isinstance(ld.edge, int):
            if ld.edge >= mesh.n_nodes:
                raise ExportError(f"{type(ld).__name__}: node index {ld.edge} outside 0..{mesh.n_nodes - 1}")
            return str(ld.edge + 1)
        if ld.edge in mesh.node_sets and not mesh.node_sets[ld.edge].size:
            raise ExportError(f"{type(ld).__name__}({ld.edge!r}): the node set is empty")
        if ld.edge in nset_names:
            return nset_names[ld.edge]
        raise ExportError(
            f"{type(ld).__name__}({ld.edge!r}): the mesh has no edge or node set {ld.edge!r}; "
            f"known: {', '.join(known_nodes) or 'none'}"
        )

    def edge_rows(ld: Any) -> NDArray[np.int64]:
        if ld.edge not in mesh.edge_sets:
            raise ExportError(
                f"{type(ld).__name__}({ld.edge!r}): the mesh has no edge set {ld.edge!r}; "
                f"known: {', '.join(known_edges) or 'none'}"
            )
        rows = mesh.edge_sets[ld.edge]
        if not rows.size:
            raise ExportError(f"{type(ld).__name__}({ld.edge!r}): the edge set is empty")
        return rows[np.lexsort((rows[:, 1], rows[:, 0]))]

    out: list[str] = []
    for st in analysis.steps:
        out.append("*STEP\n")
        out.append("*HEAT TRANSFER, STEADY STATE\n1.0, 1.0\n" if heat else "*STATIC\n")
        bnd: list[str] = []
        dl: list[str] = []
        df: list[str] = []
        forces = np.zeros((mesh.n_nodes, 2))
        has_force = False
        for ld in st.loads:
            if isinstance(ld, Fixed):
                tgt = node_target(ld)
                for dof, v in ((1, ld.ux), (2, ld.uy)):
                    if v is not None:
                        bnd.append(f"{tgt}, {dof}, {dof}, {_num(v)}\n")
            elif isinstance(ld, Temperature):
                bnd.append(f"{node_target(ld)}, 11, 11, {_num(ld.T)}\n")
            elif isinstance(ld, Pressure):
                for e, j in edge_rows(ld):
                    dl.append(f"{int(e) + 1}, P{int(j) + 1}, {_num(ld.p)}\n")
            elif isinstance(ld, Flux):
                for e, j in edge_rows(ld):
                    df.append(f"{int(e) + 1}, S{int(j) + 1}, {_num(ld.q)}\n")
            elif isinstance(ld, Traction):
                rows = edge_rows(ld)
                pairs, mids = _edge_nodes(mesh, rows)
                # an edge set on an interface lists the edge from both sides: load each edge once
                _, first = np.unique(np.sort(pairs, axis=1), axis=0, return_index=True)
                first = np.sort(first)
                pairs = pairs[first]
                mids = mids[first] if mids is not None else None
                rows = rows[first]
                L = np.linalg.norm(mesh.points[pairs[:, 1]] - mesh.points[pairs[:, 0]], axis=1)
                f = L * analysis.thickness
                t = np.array([ld.tx, ld.ty])
                quad = mids >= 0 if mids is not None else np.zeros(rows.shape[0], bool)
                wc = np.where(quad, 1.0 / 6.0, 0.5)
                for c in (0, 1):
                    np.add.at(forces, pairs[:, c], (wc * f)[:, None] * t)
                if quad.any():
                    np.add.at(forces, mids[quad], (2.0 / 3.0 * f[quad])[:, None] * t)
                has_force = True
        if bnd:
            out.append("*BOUNDARY\n" + "".join(bnd))
        if dl:
            out.append("*DLOAD\n" + "".join(dl))
        if df:
            out.append("*DFLUX\n" + "".join(df))
        if has_force:
            cl = []
            for n in np.flatnonzero(np.any(forces != 0.0, axis=1)):
                for dof in (0, 1):
                    if forces[n, dof] != 0.0:
                        cl.append(f"{int(n) + 1}, {dof + 1}, {_num(forces[n, dof])}\n")
            if cl:
                out.append("*CLOAD\n" + "".join(cl))
        nout = st.node_outputs or (("NT",) if heat else ("U",))
        eout = st.element_outputs or (("HFL",) if heat else ("S",))
        out.append("*NODE FILE\n" + ", ".join(nout) + "\n")
        out.append("*EL FILE\n" + ", ".join(eout) + "\n")
        if ip_output:
            out.append("*EL PRINT, ELSET=EALL\n" + ", ".join(eout) + "\n")
        out.append("*END STEP\n")
    return "".join(out)


# -- running ccx ---------------------------------------------------------------------------------------
@dataclass
class CcxResults:
    """Results of a ccx run, in mesh order (node ``i`` of the mesh is ccx node ``i + 1``).

    ``displacement`` (n, 2) or None; ``stress`` (n, 6) nodal stresses extrapolated and averaged by ccx,
    columns ``sxx, syy, szz, sxy, syz, szx``; ``temperature`` (n,); ``heat_flux`` (n, 3); ``ip_stress``
    (q, 6) and ``ip_element`` (q,) 0-based, ``ip_point`` (q,) 1-based from the ``.dat`` file (with
    ``ip_output=True``); ``coordinates`` (n, 3) as ccx read them. Rows of nodes ccx did not report are NaN.
    """

    frd_path: Path
    dat_path: Path
    coordinates: NDArray[np.float64] | None = None
    displacement: NDArray[np.float64] | None = None
    stress: NDArray[np.float64] | None = None
    temperature: NDArray[np.float64] | None = None
    heat_flux: NDArray[np.float64] | None = None
    ip_stress: NDArray[np.float64] | None = None
    ip_element: NDArray[np.int64] | None = None
    ip_point: NDArray[np.int64] | None = None
    blocks: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    log: str = ""


def _parse_frd(text: str) -> dict[str, tuple[NDArray[np.int64], NDArray[np.float64]]]:
    """Nodal blocks of an ASCII .frd: name -> (node ids, values (p, c)); the last block of each name wins."""
    out: dict[str, tuple[NDArray[np.int64], NDArray[np.float64]]] = {}
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        ln = lines[i]
        name = None
        if ln.startswith("    2C"):
            name = "COORD"
        elif ln.startswith(" -4"):
            name = ln[3:].split()[0]
        if name is None:
            i += 1
            continue
        i += 1
        ids: list[int] = []
        vals: list[list[float]] = []
        while i < len(lines) and not lines[i].startswith(" -3"):
            row = lines[i]
            if row.startswith(" -1"):
                ids.append(int(row[3:13]))
                body = row[13:]
                vals.append([float(body[j : j + 12]) for j in range(0, len(body.rstrip()), 12)])
            elif row.startswith(" -2") and vals:
                body = row[13:]
                vals[-1].extend(float(body[j : j + 12]) for j in range(0, len(body.rstrip()), 12))
            i += 1
        if ids:
            width = max(len(v) for v in vals)
            arr = np.full((len(ids), width), np.nan)
            for r, v in enumerate(vals):
                arr[r, : len(v)] = v
            out[name] = (np.asarray(ids, dtype=np.int64), arr)
        i += 1
    return out


def _parse_dat_ip(text: str) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]] | None:
    """Integration-point stresses of the last ``stresses (elem, integ.pnt.,...)`` blocks of a .dat file."""
    blocks = re.split(r"^\s*stresses \(elem, integ\.pnt\.,sxx,syy,szz,sxy,sxz,syz\).*$", text, flags=re.M)
    if len(blocks) < 2:
        return None
    # a step prints one block per element set; keep those of the last time printed
    rows = []
    for blk in blocks[1:]:
        for ln in blk.splitlines():
            parts = ln.split()
            if len(parts) == 8:
                try:
                    rows.append([float(p) for p in parts])
                except ValueError:
                    break
            elif parts:
                break
    if not rows:
        return None
    a = np.asarray(rows)
    # keep the last occurrence of each (element, point)
    key = a[:, 0].astype(np.int64) * 1000 + a[:, 1].astype(np.int64)
    _, last = np.unique(key[::-1], return_index=True)
    a = a[::-1][np.sort(last)]
    a = a[np.lexsort((a[:, 1], a[:, 0]))]
    return a[:, 0].astype(np.int64) - 1, a[:, 1].astype(np.int64), a[:, 2:8]


def run_ccx(inp_path: str | os.PathLike[str], workdir: str | os.PathLike[str] | None = None, *,
            n_nodes: int | None = None, timeout: float = 600.0, threads: int = 1) -> CcxResults:
    """Run CalculiX on a deck and parse its results (see :class:`CcxResults`).

    The deck is copied into ``workdir`` (default: its own directory) and solved there. ``n_nodes`` sizes
    the nodal arrays (default: the largest node id in the results). Raises :class:`ExportError` if
    ``ccx`` is not on PATH, fails, or reports an ``*ERROR``.
    """
    exe = shutil.which("ccx")
    if exe is None:
        raise ExportError("run_ccx: the CalculiX executable 'ccx' is not on PATH")
    src = Path(inp_path)
    if not src.is_file():
        raise ExportError(f"run_ccx: deck {str(src)!r} does not exist")
    wd = Path(workdir) if workdir is not None else src.parent
    wd.mkdir(parents=True, exist_ok=True)
    job = src.stem
    dst = wd / src.name
    if dst.resolve() != src.resolve():
        shutil.copyfile(src, dst)
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), CCX_NPROC_STIFFNESS=str(threads),
               CCX_NPROC_EQUATION_SOLVER=str(threads))
    try:
        proc = subprocess.run([exe, "-i", job], cwd=wd, env=env, capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        raise ExportError(f"run_ccx: ccx did not finish {job!r} within {timeout} s") from exc
    logtext = proc.stdout + proc.stderr
    errors = [ln.strip() for ln in logtext.splitlines() if "*ERROR" in ln]
    frd, dat = wd / f"{job}.frd", wd / f"{job}.dat"
    if proc.returncode != 0 or errors or not frd.is_file():
        detail = "; ".join(errors[:5]) or logtext.strip().splitlines()[-1:] or ["no output"]
        raise ExportError(f"run_ccx: ccx failed on {str(dst)!r} (exit {proc.returncode}): {detail}")
    blocks = _parse_frd(frd.read_text(errors="replace"))
    n = n_nodes if n_nodes is not None else max((int(ids.max()) for ids, _ in blocks.values()), default=0)

    def nodal(name: str, cols: int) -> NDArray[np.float64] | None:
        if name not in blocks:
            return None
        ids, vals = blocks[name]
        arr = np.full((n, cols), np.nan)
        keep = (ids >= 1) & (ids <= n)
        arr[ids[keep] - 1, : min(cols, vals.shape[1])] = vals[keep, :cols]
        return arr

    res = CcxResults(frd, dat, log=logtext)
    res.blocks = {k: v[1] for k, v in blocks.items()}
    res.coordinates = nodal("COORD", 3)
    d = nodal("DISP", 3)
    res.displacement = d[:, :2] if d is not None else None
    res.stress = nodal("STRESS", 6)
    t = nodal("NDTEMP", 1)
    res.temperature = t[:, 0] if t is not None else None
    res.heat_flux = nodal("FLUX", 3)
    if dat.is_file():
        ip = _parse_dat_ip(dat.read_text(errors="replace"))
        if ip is not None:
            res.ip_element, res.ip_point, res.ip_stress = ip
    return res


register(".inp", write_inp, "CalculiX / Abaqus input deck (materials, sets, optional analysis step)")
