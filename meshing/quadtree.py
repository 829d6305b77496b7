"""Building the material quadtree (Chiu, Kou & Tan 2011, sections 3.1-3.2), level by level, as arrays.

How we read the paper
---------------------
- Root: the bounding square of ``model.bounds``: lower-left corner at ``(xmin, ymin)``, side
  ``max(width, height)``; a narrower object is *not* centred (it touches the left and bottom sides of the
  root; the extra strip is Void and costs one classification per level at most).
- Quadrant types (3.1.3): ``classify_boxes`` says OUTSIDE -> **Void**; INSIDE one region -> **Homo** if
  ``d_max <= alpha`` else **Het-In**; CUT (a material boundary passes through the open quadrant) ->
  **Het-Bound**, whatever its d_max: a cut quadrant cannot be triangulated by the Homo templates, so the
  paper's "d_max > alpha and part of the material boundary is inside" is read as "a material boundary is
  inside". Its cells come from ``model.box_cells`` (one OCCT Common); a cell is **Homo-C** if its
  ``d_max <= alpha`` else **Het-C``; Void-C cells (the part of the box outside every region) are not
  returned by the model and are never stored (``counts["void_c"]`` counts Het-Bound quadrants with a
  void part, i.e. whose cells' area is less than the box's).
- Rules (3.2): 1 Void omitted; 2 Homo kept; 3 Het-In subdivided; 4a Het-Bound at level >= resolution with
  only Homo-C cells kept; 4b Het-Bound below the resolution subdivided *without* computing its cells (they
  are not needed to decide); 4c a Het-C cell -> subdivide. Below ``max_level`` and past the resolution,
  a cut quadrant that surely has a Het-C cell is subdivided without computing its cells: a lower bound
  of one cell's sampled d_max exceeds alpha, from the cell's ring vertices on the quadrant's perimeter
  (``model.cell_vertex_arcs``, optional; :func:`_sure_by_arcs`) or from the grid samples the model
  proves lie in one cell (``model.cell_clearance``, optional; :func:`_sure_split`). The tree is the
  same; such quadrants are counted in ``counts["sure_split"]`` and their cells are in none of
  ``homo_c``, ``het_c``, ``void_c`` (turbine blade (4, 0.5): 690 of the 737 quadrants split at levels
  4-7, all of those past the resolution but 11).
- Depth limit (beyond the paper): nothing is subdivided past ``max_level``; a Het-In quadrant stopped
  there is kept as a Homo leaf and a Het-Bound quadrant with Het-C cells is kept with its cells, both
  flagged ``above_alpha``; their number and area are in ``info``.
- d_max (eq. 2-3): the largest Euclidean distance between the compositions of the samples of
  :mod:`meshing.sampling` (``samples_per_side**2`` grid points per quadrant; for a cell the grid points
  in the closed cell plus its ring vertices). Each sample of a cell is evaluated with the cell's region.
- Certified mode (beyond the paper): with ``L = model.lipschitz(region)``, every point of a quadrant is
  within ``r = h / sqrt(2)`` of a sample (``h`` the grid spacing), so the true d_max is at most
  ``sampled d_max + 2 L r``; cells add the ring/grid-line crossings to their samples and use
  ``r = h * sqrt(2)``. A quadrant or cell is Homo(-C) only when that bound is ``<= alpha``; the stored
  ``dmax`` is then the bound.

Work is level by level: all boxes of a level whose state is not known in one ``classify_boxes`` call (the
children of a Het-In quadrant are known to lie inside its region and are not classified again), all samples of a level (of
quadrants and of cells) in one ``compositions`` call, one ``box_cells`` call per cut quadrant at level >=
resolution. No Python object per quadrant.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from hetcad.errors import MeshingError
from meshing.protocol import BoxState, Cell, MeshableModel
from meshing.sampling import (
    _dmax_block,
    cell_cover_radius,
    grid_unit,
    cell_samples,
    cells_samples_flat,
    quadrant_cover_radius,
    quadrant_samples,
    segment_dmax,
)
from meshing.tree import CellType, MaterialQuadtree, QuadrantType
from meshing.variation import variation_values

__all__ = ["build_quadtree", "reference_quadtree", "tree_statistics", "Options"]

log = logging.getLogger("hetcad")

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class Options:
    """Validated build options (shared with balancing)."""

    resolution: int
    alpha: float
    max_level: int
    samples_per_side: int
    certified: bool
    refine_contact: bool = True


CONTACT_GAP = 1e-3
"""With ``refine_contact``, a boundary closer than this fraction of a quadrant's side to the quadrant
(lying on its side, through its corner, or just outside) counts as touching it."""


def _touching(model: MeshableModel, boxes: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``(m,)`` True where a material boundary touches the closed box (the box grown by CONTACT_GAP of
    its side is no longer INSIDE one region). A model with ``inside_boxes(boxes) -> (m,) bool`` (the
    same answers as ``classify_boxes(boxes)[0] == INSIDE``, e.g. ``features.HetObject``'s, which settles
    a grown box with a side in the void without an overlay) is asked that instead."""
    if boxes.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    gap = CONTACT_GAP * (boxes[:, 2] - boxes[:, 0])
    grown = boxes + np.column_stack([-gap, -gap, gap, gap])
    inside = getattr(model, "inside_boxes", None)
    if inside is not None:
        return ~np.asarray(inside(grown), dtype=bool)
    state, _ = model.classify_boxes(grown)
    return np.asarray(state) != BoxState.INSIDE


def _validate(
    model: MeshableModel, resolution: int, alpha: float, max_level: int | None, samples_per_side: int,
    certified: bool, refine_contact: bool = True,
) -> Options:
    if isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer)):
        raise MeshingError(f"build_quadtree: resolution must be an integer, got {resolution!r}")
    if not 1 <= int(resolution) <= 16:
        raise MeshingError(f"build_quadtree: resolution must be in 1..16, got {resolution}")
    try:
        a = float(alpha)
    except (TypeError, ValueError):
        raise MeshingError(f"build_quadtree: alpha must be a number, got {alpha!r}") from None
    if not math.isfinite(a) or a <= 0.0:
        raise MeshingError(f"build_quadtree: alpha must be positive and finite, got {alpha!r}")
    ml = min(int(resolution) + 4, 20) if max_level is None else max_level
    if isinstance(ml, bool) or not isinstance(ml, (int, np.integer)) or not int(resolution) <= int(ml) <= 20:
        raise MeshingError(
            f"build_quadtree: max_level must be an integer in resolution..20 = {resolution}..20, got {max_level!r}"
        )
    if isinstance(samples_per_side, bool) or not isinstance(samples_per_side, (int, np.integer)) or samples_per_side < 2:
        raise MeshingError(f"build_quadtree: samples_per_side must be an integer >= 2, got {samples_per_side!r}")
    if model.n_regions < 1:
        raise MeshingError("build_quadtree: the object has no region (empty object)")
    area = float(model.area())
    if not (area > 0.0) or not math.isfinite(area):
        raise MeshingError(f"build_quadtree: the object is empty (area {area!r})")
    xmin, ymin, xmax, ymax = (float(v) for v in model.bounds)
    if not all(math.isfinite(v) for v in (xmin, ymin, xmax, ymax)) or max(xmax - xmin, ymax - ymin) <= 0.0:
        raise MeshingError(f"build_quadtree: degenerate bounds {model.bounds!r}")
    return Options(int(resolution), a, int(ml), int(samples_per_side), bool(certified), bool(refine_contact))


class _Stats:
    def __init__(self) -> None:
        self.counts = {k: 0 for k in ("void", "homo", "het_in", "het_bound", "homo_c", "het_c", "void_c",
                                      "sure_split")}
        self.box_cells_calls = 0
        self.classify_calls = 0
        self.composition_calls = 0
        # model.lipschitz of each region asked so far (one build: the same value; ~0.1 ms a call on the
        # turbine blade, asked at every level)
        self.lipschitz: dict[int, Any] = {}

    def lip(self, model: MeshableModel, r: int) -> Any:
        if r not in self.lipschitz:
            self.lipschitz[r] = model.lipschitz(r)
        return self.lipschitz[r]


@dataclass
class _Level:
    """Evaluation of a batch of boxes of one level."""

    state: NDArray[np.int8]
    region: NDArray[np.int64]
    qdmax: NDArray[np.float64]  # (m,) decision d_max of INSIDE boxes (NaN elsewhere)
    cells: dict[int, list[Cell]]  # box index -> its cells (only CUT boxes whose cells were computed)
    cdmax: dict[int, NDArray[np.float64]]  # box index -> decision d_max of each of its cells
    sure: NDArray[np.bool_]  # (m,) CUT boxes split without their cells (:func:`_sure_split`)


class _Geometry:
    def __init__(self, model: MeshableModel, opts: Options) -> None:
        xmin, ymin, xmax, ymax = (float(v) for v in model.bounds)
        self.origin = np.array([xmin, ymin], dtype=np.float64)
        self.size = max(xmax - xmin, ymax - ymin)
        self.max_level = opts.max_level
        self.fine = self.size / 2**opts.max_level

    def boxes(self, anchor: NDArray[np.int64], level: int) -> NDArray[np.float64]:
        lo = self.origin + anchor * self.fine
        side = self.size / 2**level
        return np.hstack([lo, lo + side])

    def step(self, level: int) -> int:
        return 1 << (self.max_level - level)


def _lipschitz(model: MeshableModel, regions: NDArray[np.int64], st: _Stats | None = None) -> NDArray[np.float64]:
    out = np.zeros(regions.shape[0])
    for r in np.unique(regions):
        L = model.lipschitz(int(r)) if st is None else st.lip(model, int(r))
        if L is None:
            names = list(model.region_names)
            name = names[int(r)] if 0 <= int(r) < len(names) else str(int(r))
            raise MeshingError(
                f"build_quadtree(certified=True): region {int(r)} ({name!r}) has no Lipschitz constant; "
                "state one on its material law or build without certified"
            )
        out[regions == r] = float(L)
    return out


SURE_MARGIN = 1e-9
"""A cut box is split without its cells when a lower bound of one cell's sampled d_max exceeds alpha by
more than this fraction of alpha (the bound's pairs are computed in another order than the cells')."""


def _sure_split(model: MeshableModel, boxes: NDArray[np.float64], n: int, opts: Options,
                st: _Stats) -> NDArray[np.bool_]:
    """``(m,)`` True where cut box ``boxes[i]`` ``(m, 4)`` certainly has a cell whose d_max exceeds alpha
    (so rule 4c splits it whatever its cells are), from its grid samples alone.

    The model's ``cell_clearance(boxes, points)`` (optional; ``features.HetObject`` has it) says which
    of each box's grid points (the cells' grid samples, the same floats as
    :func:`meshing.sampling.cells_samples_flat`) surely lie in a cell (if in a region) and how far
    around them no boundary passes: two such points whose discs overlap are in one cell, and so are
    the points of a connected group of them (transitive closure of the overlaps), whose region is its
    first point's (the model's ``clear_regions`` if it has it, else ``regions_of``; a group in the void
    is dropped). The bound: in a box with one group, the largest distance between the group's extreme
    points along each coordinate of the values; with several, the largest over every pair of a group. Every point of a group is a sample
    of that cell, evaluated with its region, so the largest composition distance
    within a group is at most the cell's sampled d_max (also in certified mode, which only adds to
    it). A box whose bound exceeds ``alpha (1 + SURE_MARGIN)`` must split; the others (and a box with
    a non-finite value among its grid samples, which the cells' evaluation reports) are left to their
    cells. Models without ``cell_clearance``: nothing is sure."""
    m = boxes.shape[0]
    sure = np.zeros(m, dtype=bool)
    fn = getattr(model, "cell_clearance", None)
    if fn is None or m == 0:
        return sure
    g = boxes[:, None, :2] + (boxes[:, 2] - boxes[:, 0])[:, None, None] * grid_unit(n)[None]  # (m, p, 2)
    side = boxes[:, 2] - boxes[:, 0]
    cn = np.asarray(fn(boxes, g), dtype=np.float64).reshape(m, -1) / side[:, None]  # in units of the side
    use = cn > 0
    cols = np.flatnonzero(use.any(axis=0))  # the grid points some box can use
    if cols.size < 2:
        return sure
    rows = np.flatnonzero(use[:, cols].sum(axis=1) >= 2)
    if rows.size == 0:
        return sure
    cn = np.where(use[rows][:, cols], cn[rows][:, cols], -np.inf)
    g = g[rows][:, cols]
    # overlapping discs (the unit grid's distances, with a relative safety of 1e-9 for the rounding)
    u = grid_unit(n)[cols]
    unit = np.sqrt(((u[:, None, :] - u[None, :, :]) ** 2).sum(axis=2)) * (1.0 + 1e-9)
    A = unit[None] < cn[:, :, None] + cn[:, None, :]
    q = cols.size
    off = ~np.eye(q, dtype=bool)
    cand = np.flatnonzero((A & off).any(axis=(1, 2)))
    if cand.size == 0:
        return sure
    A = A[cand]
    for _ in range(q):  # the transitive closure by squaring (log2 q rounds suffice)
        Af = A.astype(np.float32)
        B = np.matmul(Af, Af) > 0
        if np.array_equal(A, B):
            break
        A = B
    A &= off
    member = A.any(axis=2)  # points in a group of two or more
    # one region per group (a group crosses no boundary): its first point's
    first = np.argmax(A | ~off, axis=2)  # (c, q) the first point of each point's group
    bi, pj = np.nonzero(member & (first == np.arange(q)[None, :]))
    greg = np.full((cand.size, q), -1, dtype=np.int64)
    regions = getattr(model, "clear_regions", None) or model.regions_of
    greg[bi, pj] = np.asarray(regions(g[cand][bi, pj]), dtype=np.int64)
    reg = np.take_along_axis(greg, first, axis=1)
    A &= (reg >= 0)[:, :, None]  # (a group in the void has no cell)
    member &= reg >= 0
    bi, pj = np.nonzero(member)
    if bi.size == 0:  # (every group in the void)
        return sure
    comp = np.asarray(model.compositions(g[cand][bi, pj], reg[bi, pj]), dtype=np.float64)
    st.composition_calls += 1
    vals = np.asarray(variation_values(model, comp), dtype=np.float64).reshape(len(bi), -1)
    V = np.zeros((cand.size, q, vals.shape[1]))
    V[bi, pj] = vals
    bad = np.zeros(cand.size, dtype=bool)
    bad[bi[~np.isfinite(vals).all(axis=1)]] = True  # (the cells' evaluation reports it)
    lb = np.zeros(cand.size)
    # boxes with one group (most): the pairs of its extreme points along each coordinate (the largest
    # pair distance when the values lie on a line, as with two materials; a lower bound of it always)
    one = (member & (first == np.arange(q)[None, :])).sum(axis=1) == 1
    o = np.flatnonzero(one)
    if o.size:
        Vo, mo = V[o], member[o]
        ro = np.arange(o.size)
        for k in range(Vo.shape[2]):
            w = Vo[:, :, k]
            lo = np.argmin(np.where(mo, w, np.inf), axis=1)
            hi = np.argmax(np.where(mo, w, -np.inf), axis=1)
            d = Vo[ro, hi] - Vo[ro, lo]
            lb[o] = np.maximum(lb[o], np.sqrt(np.einsum("ij,ij->i", d, d)))
    # the others: every pair of each group (each once), the largest per box
    pb, pi, pk = np.nonzero(A[~one] & np.triu(off))
    if pb.size:  # (np.nonzero's rows come sorted)
        multi = np.flatnonzero(~one)
        Vm = V[multi]
        d = Vm[pb, pi] - Vm[pb, pk]
        starts = np.flatnonzero(np.r_[True, pb[1:] != pb[:-1]])
        lb[multi[pb[starts]]] = np.sqrt(np.maximum.reduceat(np.einsum("ij,ij->i", d, d), starts))
    good = ~bad
    cand = rows[cand]
    sure[cand] = good & (lb > opts.alpha * (1.0 + SURE_MARGIN))
    return sure


def _sure_by_arcs(model: MeshableModel, boxes: NDArray[np.float64], opts: Options,
                  st: _Stats, tested: NDArray[np.bool_] | None = None) -> NDArray[np.bool_]:
    """``(m,)`` True where a cell of cut box ``boxes[i]`` surely has a sampled d_max above alpha by its
    ring vertices on the box perimeter: the model's ``cell_vertex_arcs(boxes)`` (optional;
    ``features.HetObject`` has it) gives groups of points each within ``delta`` of a ring vertex of
    one cell (a cell's ring vertices are among its samples); with ``L = model.lipschitz(region)``
    (``None``: the group is not used) the cell's sampled d_max is at least the group's d_max less
    ``2 L delta``. ``tested`` ``(m,)`` (optional, set here): the boxes with an arc whose bound was
    computed (finite values and ``L``), sure or not."""
    m = boxes.shape[0]
    sure = np.zeros(m, dtype=bool)
    fn = getattr(model, "cell_vertex_arcs", None)
    if fn is None or m == 0:
        return sure
    bi, rg, pts, offs, delta = fn(boxes)
    if len(bi) == 0:
        return sure
    bi, rg = np.asarray(bi, dtype=np.int64), np.asarray(rg, dtype=np.int64)
    offs = np.asarray(offs, dtype=np.int64)
    L = np.full(len(rg), np.nan)
    for r in np.unique(rg).tolist():
        lr = st.lip(model, int(r))
        if lr is not None and math.isfinite(float(lr)):
            L[rg == r] = float(lr)
    comp = np.asarray(model.compositions(pts, np.repeat(rg, np.diff(offs))), dtype=np.float64)
    st.composition_calls += 1
    vals = np.asarray(variation_values(model, comp), dtype=np.float64).reshape(len(pts), -1)
    fin = np.isfinite(vals).all(axis=1)
    vals = np.where(fin[:, None], vals, 0.0)
    lb = segment_dmax(vals, offs) - 2.0 * L * float(delta)
    finite = np.add.reduceat(fin.astype(np.int64), offs[:-1]) == np.diff(offs)  # (arcs have >= 2 points)
    sure[bi[np.isfinite(lb) & finite & (lb > opts.alpha * (1.0 + SURE_MARGIN))]] = True
    sure[bi[~finite]] = False  # (a box with a non-finite value on an arc: left to its cells, which report it)
    if tested is not None:
        tested[bi[np.isfinite(lb) & finite]] = True
        tested[bi[~finite]] = False
    return sure


def _evaluate(
    model: MeshableModel, boxes: NDArray[np.float64], level: int, need_cells: bool, opts: Options, st: _Stats,
    known: tuple[NDArray[np.int8], NDArray[np.int64]] | None = None, may_split: bool = False,
    sides: NDArray[np.float64] | None = None,
) -> _Level:
    """Classify ``boxes`` ``(m, 4)`` of one level and compute the d_max of their quadrants and cells.

    With ``may_split`` (a level whose cut boxes split when a cell is above alpha), the cut boxes that
    :func:`_sure_by_arcs` or :func:`_sure_split` prove must split get no cells (``sure`` True).

    The quadrants are sampled with the first box's side (``x1 - x0``) for all; ``sides`` ``(m,)``
    (boxes of several levels in one call, the balancing's) gives each box's instead: each level's first
    box's side, the same floats as one call per level."""
    m = boxes.shape[0]
    n = opts.samples_per_side
    if known is None:
        state, region = model.classify_boxes(boxes)
        st.classify_calls += 1
        state = np.asarray(state, dtype=np.int8)
        region = np.asarray(region, dtype=np.int64)
    else:
        state, region = known
    inside = np.flatnonzero(state == BoxState.INSIDE)
    cut = np.flatnonzero(state == BoxState.CUT)
    cells: dict[int, list[Cell]] = {}
    sure = np.zeros(m, dtype=bool)
    if need_cells and may_split and cut.size:
        # (the perimeter arcs first: ~3 us a box; the grid groups, ~30 us a box, only for the boxes
        # without a usable arc: on a box whose arcs were bounded and not enough, the grid groups never
        # decided (turbine blade (4, 0.5): 0 of 172, fibre cell (5, 0.1): 0 of 1608, while they decide
        # 41 of 61 and 70 of 312 of the others); the tree is the same whichever boxes are certified)
        tested = np.zeros(cut.size, dtype=bool)
        sure[cut] = _sure_by_arcs(model, boxes[cut], opts, st, tested)
        rest = cut[~sure[cut] & ~tested]
        if rest.size:
            sure[rest] = _sure_split(model, boxes[rest], n, opts, st)
        cut = cut[~sure[cut]]
    if need_cells:
        many = getattr(model, "box_cells_many", None)
        # (one call for the boxes of every level of a balancing round: box_cells_many takes boxes of
        # several levels, the cells one call per level gives; turbine blade (4, 0.5): ~2.5 ms of calls)
        if many is not None and len(cut) > 1:
            for i, c in zip(cut.tolist(), many(boxes[cut])):
                cells[i] = list(c)
        else:
            for i in cut.tolist():
                cells[i] = list(model.box_cells(boxes[i]))
        st.box_cells_calls += len(cut)
    if sides is None:
        side = boxes[0, 2] - boxes[0, 0] if m else 0.0
        q_side = np.full(inside.size, side)
    else:
        q_side = np.asarray(sides, dtype=np.float64)[inside]
    # all samples of the level: quadrants first, then cells
    qpts = quadrant_samples(boxes[inside, :2], q_side, n).reshape(-1, 2)
    qreg = np.repeat(region[inside], n * n)
    csizes = np.zeros(0, dtype=np.int64)
    flat = [(i, c) for i in cells for c in cells[i]]
    if flat:
        cpts, csizes = cells_samples_flat(
            [c.rings for _, c in flat], boxes[[i for i, _ in flat]], n, crossings=opts.certified
        )
        creg = np.repeat(np.array([c.region for _, c in flat], dtype=np.int64), csizes)
        pts = np.vstack([qpts, cpts])
        regs = np.concatenate([qreg, creg])
    else:
        pts, regs = qpts, qreg
    if pts.shape[0]:
        comp = np.asarray(model.compositions(pts, regs), dtype=np.float64)
        st.composition_calls += 1
        if comp.shape != (pts.shape[0], model.n_materials):
            raise MeshingError(
                f"build_quadtree: model.compositions returned shape {comp.shape}, "
                f"expected {(pts.shape[0], model.n_materials)}"
            )
        if not np.isfinite(comp).all():
            bad = int(np.flatnonzero(~np.isfinite(comp).all(axis=1))[0])
            raise MeshingError(
                f"build_quadtree: non-finite composition at sample {pts[bad].tolist()} (region {int(regs[bad])})"
            )
    else:
        comp = np.zeros((0, model.n_materials))
    comp = variation_values(model, comp)  # what alpha bounds (meshing.variation; the composition by default)
    nq = qpts.shape[0]
    qdmax = np.full(m, np.nan)
    if inside.size:
        d = _dmax_block(comp[:nq].reshape(inside.size, n * n, -1))
        if opts.certified:
            r_q = float(quadrant_cover_radius(side, n)) if sides is None else quadrant_cover_radius(q_side, n)
            d = d + 2.0 * _lipschitz(model, region[inside], st) * r_q
        qdmax[inside] = d
    cdmax: dict[int, NDArray[np.float64]] = {i: np.zeros(0) for i in cells}
    if len(csizes):
        offs = np.concatenate([[0], np.cumsum(csizes)]).astype(np.int64)
        d = segment_dmax(comp[nq:], offs)
        if opts.certified:
            cregs = np.array([c.region for i in cells for c in cells[i]], dtype=np.int64)
            if sides is None:
                r_c = float(cell_cover_radius(side, n))
            else:
                r_c = cell_cover_radius(np.asarray(sides, dtype=np.float64)[[i for i in cells for _c in cells[i]]], n)
            d = d + 2.0 * _lipschitz(model, cregs, st) * r_c
        k = 0
        for i in cells:
            nc = len(cells[i])
            cdmax[i] = d[k : k + nc]
            k += nc
    return _Level(state, region, qdmax, cells, cdmax, sure)


class _Leaves:
    """Accumulates kept leaves (lists of arrays, concatenated once); cells only for the leaves that have
    them (``cell_leaf``: insertion index of each such leaf)."""

    def __init__(self) -> None:
        self.level: list[NDArray] = []
        self.anchor: list[NDArray] = []
        self.type: list[NDArray] = []
        self.region: list[NDArray] = []
        self.dmax: list[NDArray] = []
        self.above: list[NDArray] = []
        self.n = 0
        self.cell_leaf: list[int] = []
        self.cells: list[list[Cell]] = []  # one list per entry of cell_leaf
        self.cdmax: list[NDArray] = []
        self.alpha = 0.0

    def add(self, level: int, anchor: NDArray, typ: int, region: NDArray, dmax: NDArray, above: NDArray,
            cells: list[list[Cell]] | None = None, cdmax: list[NDArray] | None = None) -> None:
        k = anchor.shape[0]
        if k == 0:
            return
        self.level.append(np.full(k, level, dtype=np.int8))
        self.anchor.append(anchor.astype(np.int64).reshape(-1, 2))
        self.type.append(np.full(k, typ, dtype=np.int8))
        self.region.append(region.astype(np.int64))
        self.dmax.append(dmax.astype(np.float64))
        self.above.append(above.astype(bool))
        if cells is not None:
            cds = list(cdmax or [])
            for j, cs in enumerate(cells):
                if cs:
                    self.cell_leaf.append(self.n + j)
                    self.cells.append(cs)
                    self.cdmax.append(cds[j])
        self.n += k


def _assemble(g: _Geometry, opts: Options, lv: _Leaves, counts: dict[str, int], info: dict[str, Any]) -> MaterialQuadtree:
    if lv.level:
        level = np.concatenate(lv.level)
        anchor = np.vstack(lv.anchor)
        typ = np.concatenate(lv.type)
        region = np.concatenate(lv.region)
        dmax = np.concatenate(lv.dmax)
        above = np.concatenate(lv.above)
    else:
        level = np.zeros(0, np.int8)
        anchor = np.zeros((0, 2), np.int64)
        typ = np.zeros(0, np.int8)
        region = np.zeros(0, np.int64)
        dmax = np.zeros(0)
        above = np.zeros(0, bool)
    order = np.lexsort((anchor[:, 1], anchor[:, 0], level)) if level.size else np.zeros(0, np.int64)
    position = np.empty(order.size, dtype=np.int64)
    position[order] = np.arange(order.size)
    return _pack_tree(
        g.origin, g.size, opts, level[order], anchor[order], typ[order], region[order], dmax[order],
        above[order], position[np.asarray(lv.cell_leaf, dtype=np.int64)], lv.cells, lv.cdmax, counts, info,
    )


def make_tree(
    origin: NDArray[np.float64], size: float, opts: Options, level: NDArray, anchor: NDArray, typ: NDArray,
    region: NDArray, dmax: NDArray, above: NDArray, cells: list[list[Cell]], cdmax: list[NDArray],
    counts: dict[str, int], info: dict[str, Any],
) -> MaterialQuadtree:
    """Pack per-leaf cell lists into the flat cell arrays of :class:`MaterialQuadtree`."""
    if len(cdmax) != len(cells):
        raise MeshingError("internal: cell d_max and cells disagree")
    with_cells = [i for i, c in enumerate(cells) if c]
    return _pack_tree(origin, size, opts, level, anchor, typ, region, dmax, above,
                      np.array(with_cells, dtype=np.int64), [cells[i] for i in with_cells],
                      [cdmax[i] for i in with_cells], counts, info)


def _pack_tree(
    origin: NDArray[np.float64], size: float, opts: Options, level: NDArray, anchor: NDArray, typ: NDArray,
    region: NDArray, dmax: NDArray, above: NDArray, cell_leaf: NDArray[np.int64], cells: list[list[Cell]],
    cdmax: list[NDArray], counts: dict[str, int], info: dict[str, Any],
) -> MaterialQuadtree:
    """:func:`make_tree` from the leaves that have cells only: ``cell_leaf`` ``(h,)`` their positions
    in the leaf arrays (distinct), ``cells`` / ``cdmax`` one entry each, in the same order."""
    n = int(np.asarray(level).shape[0])
    cell_leaf = np.asarray(cell_leaf, dtype=np.int64).reshape(-1)
    sort = np.argsort(cell_leaf, kind="stable")
    ncell = np.zeros(n, dtype=np.int64)
    ncell[cell_leaf] = [len(c) for c in cells]
    offsets = np.concatenate([[0], np.cumsum(ncell)]).astype(np.int64)
    flat = [c for i in sort.tolist() for c in cells[i]]
    parts = [np.asarray(cdmax[i], dtype=np.float64).reshape(-1) for i in sort.tolist()]
    cd = np.concatenate(parts) if parts else np.zeros(0)
    if cd.size != len(flat):
        raise MeshingError("internal: cell d_max and cells disagree")
    return _pack_flat(origin, size, opts, level, anchor, typ, region, dmax, above, offsets,
                      np.array([c.region for c in flat], dtype=np.int64),
                      np.array([c.area for c in flat], dtype=np.float64), cd, [c.rings for c in flat], counts, info)


def _pack_flat(
    origin: NDArray[np.float64], size: float, opts: Options, level: NDArray, anchor: NDArray, typ: NDArray,
    region: NDArray, dmax: NDArray, above: NDArray, offsets: NDArray[np.int64], cell_region: NDArray[np.int64],
    cell_area: NDArray[np.float64], cell_dmax: NDArray[np.float64], cell_rings: list[Any],
    counts: dict[str, int], info: dict[str, Any],
) -> MaterialQuadtree:
    """The tree of :func:`_pack_tree` from its flat cell arrays (the cell types from their d_max)."""
    cd = np.asarray(cell_dmax, dtype=np.float64)
    ctype = np.where(cd <= opts.alpha, int(CellType.HOMO_C), int(CellType.HET_C)).astype(np.int8)
    return MaterialQuadtree(
        origin=np.asarray(origin, dtype=np.float64),
        size=float(size),
        resolution=opts.resolution,
        max_level=opts.max_level,
        alpha=opts.alpha,
        level=np.asarray(level, dtype=np.int8),
        anchor=np.asarray(anchor, dtype=np.int64).reshape(-1, 2),
        type=np.asarray(typ, dtype=np.int8),
        region=np.asarray(region, dtype=np.int64),
        dmax=np.asarray(dmax, dtype=np.float64),
        above_alpha=np.asarray(above, dtype=bool),
        cell_offsets=np.asarray(offsets, dtype=np.int64),
        cell_region=np.asarray(cell_region, dtype=np.int64),
        cell_area=np.asarray(cell_area, dtype=np.float64),
        cell_type=ctype,
        cell_dmax=cd,
        cell_rings=list(cell_rings),
        counts=dict(counts),
        info=dict(info),
    )


def _children(anchor: NDArray[np.int64], step: int) -> NDArray[np.int64]:
    """``(m, 2)`` parents -> ``(4m, 2)`` children (half step ``step``), parent-major, order SW SE NW NE."""
    off = np.array([[0, 0], [step, 0], [0, step], [step, step]], dtype=np.int64)
    return (anchor[:, None, :] + off[None, :, :]).reshape(-1, 2)


def _finish_info(model: MeshableModel, opts: Options, st: _Stats, tree_leaves: _Leaves, g: _Geometry, t0: float,
                 builder: str) -> dict[str, Any]:
    return {
        "builder": builder,
        "samples_per_side": opts.samples_per_side,
        "certified": opts.certified,
        "n_box_cells_calls": st.box_cells_calls,
        "n_classify_calls": st.classify_calls,
        "n_composition_calls": st.composition_calls,
        "seconds": time.perf_counter() - t0,
    }


def _above_alpha_info(tree: MaterialQuadtree) -> None:
    above = np.flatnonzero(tree.above_alpha)
    contrib = np.zeros(above.size)
    homo = tree.type[above] == QuadrantType.HOMO
    contrib[homo] = tree.sides()[above[homo]] ** 2
    # a leaf's cell area sum as numpy sums its slice: one or two cells (most) in numpy, term by term (the
    # same floats: a + b, a; numpy's sum of three or more is not sequential), the others one by one
    hb = np.flatnonzero(~homo)
    lo, hi = tree.cell_offsets[above[hb]], tree.cell_offsets[above[hb] + 1]
    n = hi - lo
    area = np.asarray(tree.cell_area, dtype=np.float64)
    few = n <= 2
    a0 = np.where(n >= 1, area.take(np.minimum(lo, max(area.size - 1, 0))) if area.size else 0.0, 0.0)
    a1 = np.where(n == 2, area.take(np.minimum(lo + 1, max(area.size - 1, 0))) if area.size else 0.0, 0.0)
    contrib[hb[few]] = np.where(n[few] == 2, a0[few] + a1[few], a0[few])
    for j in hb[~few].tolist():
        i = int(above[j])
        contrib[j] = float(tree.cell_area[tree.cell_offsets[i] : tree.cell_offsets[i + 1]].sum())
    # the running sum in leaf order (cumsum adds left to right: the same float as a plain loop)
    area = float(np.cumsum(contrib)[-1]) if contrib.size else 0.0
    tree.info["n_above_alpha"] = int(above.size)
    tree.info["area_above_alpha"] = area
    tree.counts["above_alpha"] = int(above.size)


def build_quadtree(
    model: MeshableModel,
    resolution: int,
    alpha: float,
    *,
    max_level: int | None = None,
    samples_per_side: int = 5,
    certified: bool = False,
    refine_contact: bool = True,
    progress: Progress | None = None,
) -> MaterialQuadtree:
    """The material quadtree of ``model`` (see the module docstring for the rules and our reading).

    Parameters
    ----------
    model : a :class:`meshing.protocol.MeshableModel`
    resolution : the quadtree resolution (geometric level), 1..16; cut quadrants are refined to it
    alpha : the variation threshold on d_max (> 0)
    max_level : depth limit, resolution..20 (default ``min(resolution + 4, 20)``)
    samples_per_side : ``n``; a quadrant is sampled on an ``n x n`` grid with corners (``n >= 2``)
    certified : use the Lipschitz bound ``d_max + 2 L r`` (needs ``model.lipschitz`` for every region met)
    refine_contact : beyond the paper (default): a quadrant *touched* by a material boundary (a boundary
        lying on its side or through its corner, which does not cut it) is also refined to the resolution,
        so that no boundary edge of the mesh is longer than the finest quadrant; ``False`` is the paper's
        rule (only cut quadrants are refined), which leaves large elements along boundaries that happen
        to lie on quadrant sides
    progress : called as ``progress("level", level, n_boxes)`` before each level

    Returns the kept leaves (Homo quadrants and Het-Bound quadrants with their Homo-C cells) sorted by
    (level, anchor x, anchor y). ``info`` holds the call counts (``n_box_cells_calls``...) and timing.
    Raises :class:`MeshingError` for bad options or an empty object.
    """
    t0 = time.perf_counter()
    opts = _validate(model, resolution, alpha, max_level, samples_per_side, certified, refine_contact)
    g = _Geometry(model, opts)
    st = _Stats()
    lv = _Leaves()
    active = np.zeros((1, 2), dtype=np.int64)
    known_region = np.full(1, -1, dtype=np.int64)  # children of a Het-In quadrant lie inside its region
    for level in range(0, opts.max_level + 1):
        if active.shape[0] == 0:
            break
        if progress is not None:
            progress("level", level, int(active.shape[0]))
        boxes = g.boxes(active, level)
        state = np.full(active.shape[0], int(BoxState.INSIDE), dtype=np.int8)
        region = known_region.copy()
        unknown = np.flatnonzero(known_region < 0)
        if unknown.size:
            s_u, r_u = model.classify_boxes(boxes[unknown])
            st.classify_calls += 1
            state[unknown] = np.asarray(s_u, dtype=np.int8)
            region[unknown] = np.asarray(r_u, dtype=np.int64)
        # (the certificate below max_level, and only past the resolution: the cut boxes there are the
        # children of boxes split for a cell above alpha, likely to split again; at the resolution most
        # models keep their cut boxes: paper example and plate with holes, none split)
        ev = _evaluate(model, boxes, level, level >= opts.resolution, opts, st, known=(state, region),
                       may_split=opts.resolution < level < opts.max_level)
        state = ev.state
        st.counts["void"] += int((state == BoxState.OUTSIDE).sum())
        # Homo / Het-In
        ins = state == BoxState.INSIDE
        contact = np.zeros(state.shape[0], dtype=bool)
        if opts.refine_contact and level < opts.resolution:
            # only the quadrants that would be Homo need the contact test: a Het-In one is split anyway
            # (plate with holes (6, 0.1): 102 of the 522 INSIDE quadrants above the resolution skipped, one
            # classify call of three; paper example (7, 0.1): 181 of 873)
            cand = np.flatnonzero(ins & (ev.qdmax <= opts.alpha))
            if cand.size:
                contact[cand] = _touching(model, boxes[cand])
            st.counts["contact"] = st.counts.get("contact", 0) + int(contact.sum())
        homo = ins & (ev.qdmax <= opts.alpha) & ~contact
        het_in = ins & ~homo  # split: d_max > alpha (Het-In), or Homo but touched by a boundary
        st.counts["homo"] += int(homo.sum())
        st.counts["het_in"] += int((ins & ~(ev.qdmax <= opts.alpha)).sum())
        last = level == opts.max_level
        lv.add(level, active[homo], QuadrantType.HOMO, ev.region[homo], ev.qdmax[homo], np.zeros(int(homo.sum()), bool))
        if last:
            lv.add(level, active[het_in], QuadrantType.HOMO, ev.region[het_in], ev.qdmax[het_in],
                   np.ones(int(het_in.sum()), bool))
        # Het-Bound
        cut_idx = np.flatnonzero(state == BoxState.CUT)
        st.counts["het_bound"] += int(cut_idx.size)
        split = [het_in] if not last else []
        split_cut = np.zeros(state.shape[0], dtype=bool)
        if level < opts.resolution:
            split_cut[cut_idx] = True  # rule 4b
        else:
            keep, keep_above = [], []
            box_area = (boxes[0, 2] - boxes[0, 0]) ** 2 if boxes.shape[0] else 0.0
            for i in cut_idx:
                if ev.sure[i]:
                    st.counts["sure_split"] += 1  # rule 4c, its cells not built (not in homo_c / het_c)
                    split_cut[i] = True
                    continue
                cd = ev.cdmax[i]
                if not ev.cells[i]:
                    st.counts["void"] += 1
                    continue
                n_het = int((cd > opts.alpha).sum())
                st.counts["het_c"] += n_het
                st.counts["homo_c"] += len(ev.cells[i]) - n_het
                if box_area - sum(c.area for c in ev.cells[i]) > model.tolerances.area:
                    st.counts["void_c"] += 1
                if n_het == 0:
                    keep.append(i)  # rule 4a
                elif last:
                    keep_above.append(i)
                else:
                    split_cut[i] = True  # rule 4c
            for idx, above in ((keep, False), (keep_above, True)):
                if idx:
                    ia = np.array(idx, dtype=np.int64)
                    lv.add(level, active[ia], QuadrantType.HET_BOUND, np.full(ia.size, -1),
                           np.array([ev.cdmax[i].max() for i in idx]), np.full(ia.size, above),
                           [ev.cells[i] for i in idx], [ev.cdmax[i] for i in idx])
        if last:
            break
        split.append(split_cut)
        mask = np.logical_or.reduce(split)
        active = _children(active[mask], g.step(level + 1))
        known_region = np.repeat(np.where(het_in[mask], ev.region[mask], -1), 4)
    info = _finish_info(model, opts, st, lv, g, t0, "build_quadtree")
    tree = _assemble(g, opts, lv, st.counts, info)
    _above_alpha_info(tree)
    log.debug("build_quadtree: %d leaves, %d box_cells calls", tree.n_leaves, st.box_cells_calls)
    return tree


# ------------------------------------------------------------------------------------------------------
# the naive reference
# ------------------------------------------------------------------------------------------------------


def reference_quadtree(
    model: MeshableModel,
    resolution: int,
    alpha: float,
    *,
    max_level: int | None = None,
    samples_per_side: int = 5,
    certified: bool = False,
    refine_contact: bool = True,
) -> MaterialQuadtree:
    """Naive recursive builder for tests: one quadrant at a time, plain recursion, d_max by
    ``scipy.spatial.distance.pdist``. Same rules and primitives as :func:`build_quadtree`, so its leaves
    must be identical."""
    from scipy.spatial.distance import pdist

    t0 = time.perf_counter()
    opts = _validate(model, resolution, alpha, max_level, samples_per_side, certified, refine_contact)
    g = _Geometry(model, opts)
    n = opts.samples_per_side
    out: list[tuple[int, int, int, int, int, float, bool, list[Cell], NDArray]] = []

    def dmax(points: NDArray, regions: NDArray) -> float:
        c = variation_values(model, model.compositions(points, regions))
        return float(pdist(c).max()) if c.shape[0] > 1 else 0.0

    def lip(r: int) -> float:
        return float(_lipschitz(model, np.array([r]))[0])

    def visit(level: int, ax: int, ay: int) -> None:
        box = g.boxes(np.array([[ax, ay]], dtype=np.int64), level)[0]
        side = box[2] - box[0]
        state, region = model.classify_boxes(box[None, :])
        s, r = int(state[0]), int(region[0])
        last = level == opts.max_level
        half = g.step(level + 1) if not last else 0
        kids = [(ax, ay), (ax + half, ay), (ax, ay + half), (ax + half, ay + half)]
        if s == BoxState.OUTSIDE:
            return
        if s == BoxState.INSIDE:
            pts = box[:2] + side * np.stack(np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n)), -1).reshape(-1, 2)
            d = dmax(pts, np.full(pts.shape[0], r))
            if opts.certified:
                d += 2.0 * lip(r) * side / (n - 1) / math.sqrt(2.0)
            touching = opts.refine_contact and level < opts.resolution and bool(_touching(model, box[None, :])[0])
            if (d <= opts.alpha and not touching) or last:
                out.append((level, ax, ay, int(QuadrantType.HOMO), r, d, d > opts.alpha, [], np.zeros(0)))
                return
            for k in kids:
                visit(level + 1, *k)
            return
        if level < opts.resolution:
            for k in kids:
                visit(level + 1, *k)
            return
        cells = list(model.box_cells(box))
        if not cells:
            return
        cd = []
        for c in cells:
            p = cell_samples(c.rings, box, n, crossings=opts.certified)
            d = dmax(p, np.full(p.shape[0], c.region))
            if opts.certified:
                d += 2.0 * lip(c.region) * side / (n - 1) * math.sqrt(2.0)
            cd.append(d)
        cda = np.array(cd)
        if (cda <= opts.alpha).all() or last:
            out.append((level, ax, ay, int(QuadrantType.HET_BOUND), -1, float(cda.max()),
                        bool((cda > opts.alpha).any()), cells, cda))
            return
        for k in kids:
            visit(level + 1, *k)

    visit(0, 0, 0)
    out.sort(key=lambda t: (t[0], t[1], t[2]))
    info = {"builder": "reference_quadtree", "samples_per_side": n, "certified": opts.certified,
            "seconds": time.perf_counter() - t0}
    tree = make_tree(
        g.origin, g.size, opts,
        np.array([t[0] for t in out], dtype=np.int8),
        np.array([[t[1], t[2]] for t in out], dtype=np.int64).reshape(-1, 2),
        np.array([t[3] for t in out], dtype=np.int8),
        np.array([t[4] for t in out], dtype=np.int64),
        np.array([t[5] for t in out]),
        np.array([t[6] for t in out], dtype=bool),
        [t[7] for t in out], [t[8] for t in out], {}, info,
    )
    _above_alpha_info(tree)
    return tree


# ------------------------------------------------------------------------------------------------------
# statistics
# ------------------------------------------------------------------------------------------------------


def tree_statistics(tree: MaterialQuadtree, *, bins: int = 10) -> dict[str, Any]:
    """Counts and areas of a tree, JSON-serialisable (plain ints, floats, lists, dicts).

    Keys: ``n_leaves``; ``n_quadrants`` {void, homo, het_in, het_bound} (everything the build classified,
    inner quadrants included); ``n_cells`` {homo_c, het_c, void_c}; ``leaves`` {homo, het_bound} kept
    leaves; ``area`` {homo, homo_c, het_c, total}; ``per_level`` {level: {homo, het_bound, area}};
    ``dmax`` {min, median, max, histogram: {edges, counts}} over kept leaves (HOMO leaves and cells);
    ``above_alpha`` {n, area}; ``alpha``, ``resolution``, ``max_level``; ``sure_split``: the cut
    quadrants split without their cells (:func:`_sure_split`; their cells are not in ``n_cells``).
    """
    c = tree.counts
    sides = tree.sides()
    homo = tree.type == QuadrantType.HOMO
    hb = tree.type == QuadrantType.HET_BOUND
    homo_c = tree.cell_type == CellType.HOMO_C
    per_level: dict[str, dict[str, Any]] = {}
    cell_leaf = np.repeat(np.arange(tree.n_leaves), np.diff(tree.cell_offsets))
    cell_level = tree.level[cell_leaf] if cell_leaf.size else np.zeros(0, np.int8)
    for lvl in np.unique(tree.level):
        sel = tree.level == lvl
        per_level[str(int(lvl))] = {
            "homo": int((sel & homo).sum()),
            "het_bound": int((sel & hb).sum()),
            "area": float((sides[sel & homo] ** 2).sum() + tree.cell_area[cell_level == lvl].sum()),
        }
    d = np.concatenate([tree.dmax[homo], tree.cell_dmax])
    if d.size:
        hi = float(max(d.max(), tree.alpha))
        counts, edges = np.histogram(d, bins=bins, range=(0.0, hi))
        dstat = {"min": float(d.min()), "median": float(np.median(d)), "max": float(d.max()),
                 "histogram": {"edges": [float(e) for e in edges], "counts": [int(x) for x in counts]}}
    else:
        dstat = {"min": 0.0, "median": 0.0, "max": 0.0, "histogram": {"edges": [], "counts": []}}
    a_homo = float((sides[homo] ** 2).sum())
    a_hc = float(tree.cell_area[homo_c].sum())
    a_het = float(tree.cell_area[~homo_c].sum())
    return {
        "n_leaves": int(tree.n_leaves),
        "n_quadrants": {k: int(c.get(k, 0)) for k in ("void", "homo", "het_in", "het_bound")},
        "n_cells": {k: int(c.get(k, 0)) for k in ("homo_c", "het_c", "void_c")},
        "leaves": {"homo": int(homo.sum()), "het_bound": int(hb.sum()), "cells": int(tree.cell_area.size)},
        "area": {"homo": a_homo, "homo_c": a_hc, "het_c": a_het, "total": a_homo + a_hc + a_het},
        "per_level": per_level,
        "dmax": dstat,
        "above_alpha": {"n": int(tree.above_alpha.sum()), "area": float(tree.info.get("area_above_alpha", 0.0))},
        "alpha": float(tree.alpha),
        "resolution": int(tree.resolution),
        "max_level": int(tree.max_level),
        "n_box_cells_calls": int(tree.info.get("n_box_cells_calls", 0)),
        "sure_split": int(c.get("sure_split", 0)),
    }
