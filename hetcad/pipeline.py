"""One call from a model to a mesh: quadtree -> balancing -> triangulation -> smoothing.

The options are named as the paper names them: ``resolution`` (the quadtree resolution, i.e. the level
every material boundary is refined to) and ``alpha`` (the material composition variation threshold).
``variation`` chooses what alpha bounds: the composition (the paper, default) or the logarithm of the
mixed material properties (:func:`property_variation`, ``variation="log-properties"``): then no element's
properties vary by more than a factor ``exp(alpha)``, which is what drives the FEA error of decks with
one property set per element (benchmarks/RESULTS.md, "FEA error").
"""

from __future__ import annotations

import contextlib
import gc
import logging
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from hetcad.errors import MeshingError
from meshing.mesh import Mesh
from meshing.protocol import MeshableModel
from meshing.tree import MaterialQuadtree
from meshing.variation import VariationMetric, with_variation

__all__ = ["MeshingResult", "mesh", "mesh_model", "DEFAULT_RESOLUTION", "DEFAULT_ALPHA",
           "property_variation", "resolve_variation", "LOG_PROPERTIES", "VARIATIONS"]

log = logging.getLogger("hetcad")

DEFAULT_RESOLUTION = 6
DEFAULT_ALPHA = 0.1

Progress = Callable[[str, int, int], None]


@dataclass
class MeshingResult:
    """Everything one meshing run produced.

    ``seconds`` has the stages ``quadtree``, ``balance``, ``triangulate`` (which includes the global
    discretisation and snapping), ``smooth`` and ``total`` (wall time, ``time.perf_counter``).
    """

    mesh: Mesh
    quadtree: MaterialQuadtree
    balanced: MaterialQuadtree
    options: dict[str, Any]
    seconds: dict[str, float] = field(default_factory=dict)
    variation: VariationMetric | None = None
    """What alpha bounded (``None``: the composition). ``meshing.variation.with_variation(model,
    result.variation)`` is the model to pass to :func:`meshing.verify.element_variation` to check it."""


LOG_PROPERTIES: tuple[str, ...] = ("E", "conductivity")
"""The properties ``variation="log-properties"`` uses (those that are positive in every material)."""

VARIATIONS = ("composition", "log-properties")
"""The named ``variation`` choices (also ``"log:NAME,NAME"`` for chosen properties)."""


def property_variation(materials: Sequence[Any], properties: Sequence[str] | None = None, *,
                       rule: Any = "voigt") -> VariationMetric:
    """The variation metric "logarithm of the mixed properties": values ``(n, q)`` =
    ``log P_j(c)`` for each listed property ``P_j`` of the mixture (``features.materials.mix_properties``
    with ``rule``, the rule the deck writer uses), so that alpha bounds the Euclidean norm of the
    vector of ``ln(P_j(p) / P_j(q))`` over two points p, q of an element: no listed property varies by
    more than a factor ``exp(alpha)`` inside an element.

    ``materials``: the model's base materials (``model.materials``). ``properties``: names among
    ``features.materials.PROPERTY_NAMES``; default :data:`LOG_PROPERTIES` restricted to those positive
    in every material (a property that is zero somewhere, e.g. no conductivity given, has no logarithm).
    Properties equal in every material contribute nothing. Raises :class:`~hetcad.errors.MeshingError`
    when a listed property is not positive in every material, or when none is left.

    The metric's Lipschitz bound (certified mode) is stated for the Voigt rule (properties linear in
    the composition): ``|d log P| <= |P_vec - mean| / min P * |dc|``; for other rules it is unknown.
    """
    from features.materials import PROPERTY_NAMES, MixingRule, mix_properties

    mats = list(materials or ())
    if not mats:
        raise MeshingError("variation 'log-properties': the model has no materials")
    explicit = properties is not None
    names = list(properties) if explicit else list(LOG_PROPERTIES)
    for n in names:
        if n not in PROPERTY_NAMES:
            raise MeshingError(f"variation: unknown property {n!r} (choose from {list(PROPERTY_NAMES)})")
    table = {n: np.array([float(getattr(m, n)) for m in mats]) for n in names}
    bad = [n for n in names if not (table[n] > 0).all()]
    if explicit and bad:
        n = bad[0]
        which = [str(getattr(m, "name", m)) for m, v in zip(mats, table[n]) if not v > 0]
        raise MeshingError(f"variation 'log:{','.join(names)}': property {n!r} is not positive in "
                           f"material(s) {which} (its logarithm is undefined)")
    names = [n for n in names if n not in bad]
    if not names:
        raise MeshingError(f"variation 'log-properties': none of {list(LOG_PROPERTIES)} is positive in "
                           "every material; name the properties with 'log:NAME,...'")
    rule_v = MixingRule(rule)
    lip = None
    if rule_v is MixingRule.VOIGT:
        lip = float(np.sqrt(sum((np.linalg.norm(table[n] - table[n].mean()) / table[n].min()) ** 2
                                for n in names)))

    def transform(c: np.ndarray) -> np.ndarray:
        p = mix_properties(np.clip(c, 0.0, 1.0), mats, rule_v) if len(c) else {n: np.zeros(0) for n in names}
        return np.log(np.column_stack([p[n] for n in names]))

    return VariationMetric(transform, name="log:" + ",".join(names), lipschitz=lip)


def resolve_variation(model: Any, variation: Any) -> VariationMetric | None:
    """The :class:`~meshing.variation.VariationMetric` of a ``variation`` option: ``None`` or
    ``"composition"`` -> ``None`` (the paper); ``"log-properties"`` -> :func:`property_variation` of
    ``model.materials``; ``"log:E,conductivity"`` -> those properties; a ``VariationMetric`` as it is;
    a callable ``f(compositions (n, k)) -> (n, q)`` -> a metric named ``"custom"``."""
    if variation is None or variation == "composition":
        return None
    if isinstance(variation, VariationMetric):
        return variation
    if isinstance(variation, str):
        if variation == "log-properties":
            return property_variation(getattr(model, "materials", None))
        if variation.startswith("log:"):
            names = [n.strip() for n in variation[4:].split(",") if n.strip()]
            if not names:
                raise MeshingError(f"variation {variation!r}: no property named after 'log:'")
            return property_variation(getattr(model, "materials", None), names)
        raise MeshingError(f"variation {variation!r} is unknown (choose from {list(VARIATIONS)} "
                           "or 'log:NAME,NAME')")
    if callable(variation):
        return VariationMetric(variation)
    raise MeshingError(f"variation: expected a name, a VariationMetric or a callable, got "
                       f"{type(variation).__name__}")


@contextlib.contextmanager
def collector_paused() -> Any:
    """Keep Python's cyclic garbage collector from running while meshing.

    Importing build123d / OCP leaves ~370k tracked Python objects; every full collection traverses them
    all (0.12-0.16 s on this project's machine), and a mesh of some 10^4 elements allocates enough to
    trigger one or more: ~0.1 s of the turbine blade's 0.8 s (measured by process time, 5 interleaved
    runs each). Meshing makes almost no reference cycles (numpy arrays and plain containers, freed by
    reference counting), so nothing piles up meanwhile; the collector runs again afterwards. Left alone
    when the collector is already off (the caller's choice, or an enclosing ``collector_paused``).

    (``gc.freeze()`` would keep the collector on for the new objects, but telling whether the caller had
    frozen objects of its own takes ``gc.get_freeze_count()``, which walks the frozen list: ~18 ms a
    call with the imports frozen, measured.)"""
    if not gc.isenabled():
        yield
        return
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


def mesh_model(
    model: MeshableModel,
    resolution: int = DEFAULT_RESOLUTION,
    alpha: float = DEFAULT_ALPHA,
    *,
    max_level: int | None = None,
    element: str = "triangle",
    smooth: bool | str = True,
    certified: bool = False,
    balance_corners: bool = False,
    chord_tolerance: float | None = None,
    refine_contact: bool = True,
    min_angle: float = 26.0,
    triangulation: str = "templates",
    variation: str | VariationMetric | Callable[..., Any] | None = None,
    past_depth: int | None = None,
    progress: Progress | None = None,
) -> MeshingResult:
    """Mesh ``model``: build the material quadtree, balance it 2:1, triangulate and smooth.

    Parameters
    ----------
    model : a heterogeneous object (``features.HetObject`` or any :class:`MeshableModel`)
    resolution : quadtree resolution (1..16): material boundaries are refined to this level
    alpha : material composition variation threshold (> 0): no element varies by more
    max_level : depth limit for refinement by alpha past the resolution (default resolution + 4); the
        elements in leaves it left above alpha are refined by alpha further, down to two levels past it
        (``meshing.delaunay.DELAUNAY_PAST_DEPTH``; with the templates those leaves join the quality
        Delaunay zone, ``meshing.triangulate.ZONE_PAST_DEPTH``, except with ``element="quad"``, whose
        leaves keep their quads and report their elements above alpha); ``past_depth`` sets how far
    element : ``"triangle"`` (3-node), ``"triangle6"`` (6-node, mid-side nodes on the true curves) or
        ``"quad"`` (quad-dominant: Homo quadrants without hanging nodes as one 4-node quad)
    smooth : relocate vertices to improve quality (refusing moves that break alpha): ``True`` the
        triangulation's own scope, ``"full"`` (the templates' default: every node of the quality zone, with
        edge flips and a lattice check) or ``"poorest"`` (the delaunay mode's default: the nodes of the
        elements below the quality bound only; on the turbine blade ~6x cheaper than "full" for ~2.5
        degrees less mean smallest angle, see :data:`meshing.generate.SMOOTHINGS`), ``False`` none
    certified : bound d_max with the laws' Lipschitz constants instead of trusting the samples
    balance_corners : also balance across corners
    chord_tolerance : largest distance of a boundary chord from the true curve (default: 1e-2 of the
        side of the smallest Het-Bound leaf, at most 5e-5 of the model size)
    min_angle : quality bound (degrees) of the Triangle run over the cut leaves and two layers of template
        leaves around them (at most 26.5 there; 0 turns Triangle off and keeps the plain CDT pieces;
        Triangle's licence terms: see the README)
    refine_contact : also refine quadrants that a boundary touches without cutting (a boundary on a
        quadrant side) to the resolution (default; ``False`` is the paper's rule)
    triangulation : ``"templates"`` (default, the paper's: template triangles in the Homo quadrants and a
        quality Delaunay zone around the cut ones) or ``"delaunay"`` (beyond the paper: one quality
        Delaunay triangulation of the whole object, refined until every element meets alpha (also past
        the depth limit, see ``max_level``), with sizes
        that grade continuously instead of by powers of 2: fewer elements for the same guarantee, no
        structured regions; see :func:`meshing.generate.generate_mesh`)
    variation : what alpha bounds (:func:`resolve_variation`): ``None`` / ``"composition"`` the
        composition (the paper); ``"log-properties"`` the logarithms of the mixed E and conductivity
        (those positive in every material; :func:`property_variation`), so that no element's properties
        vary by more than a factor ``exp(alpha)`` (better for FEA with one material per element when a
        property spans a large range); ``"log:E,density"`` chosen properties; or a
        :class:`~meshing.variation.VariationMetric` / callable. Applies to the quadtree, the balancing,
        the zone's fidelity check and smoothing; the mesh's compositions are unchanged.
    past_depth : how many levels past ``max_level`` the elements in leaves it left above alpha are refined
        by alpha (default ``None``: 2; 0 keeps them at the depth limit, with the elements there above alpha
        and counted in the report, as before session 8; each level quarters the smallest element allowed
        there, so a small alpha with a low ``max_level`` can cost many elements)
    progress : optional callback ``progress(stage, done, total)``
    """
    if not isinstance(model, MeshableModel):
        raise MeshingError(
            f"mesh: expected a heterogeneous object (features.HetObject), got {type(model).__name__}"
        )
    from meshing.triangulate import check_past_depth

    check_past_depth(past_depth, "mesh")
    from meshing.generate import SMOOTHINGS

    if not (isinstance(smooth, bool) or smooth in SMOOTHINGS):
        raise MeshingError(f"mesh: smooth must be True, False or one of {SMOOTHINGS}, got {smooth!r}")
    metric = resolve_variation(model, variation)
    options = dict(resolution=resolution, alpha=alpha, max_level=max_level, element=element,
                   smooth=smooth, certified=certified, balance_corners=balance_corners,
                   chord_tolerance=chord_tolerance, refine_contact=refine_contact, min_angle=min_angle,
                   triangulation=triangulation, variation=None if metric is None else metric.name,
                   past_depth=past_depth)
    model = with_variation(model, metric)
    with collector_paused():
        return _mesh_model(model, resolution, alpha, options=options, metric=metric, max_level=max_level,
                           element=element, smooth=smooth, certified=certified,
                           balance_corners=balance_corners, chord_tolerance=chord_tolerance,
                           refine_contact=refine_contact, min_angle=min_angle, triangulation=triangulation,
                           past_depth=past_depth, progress=progress)


def _mesh_model(model: Any, resolution: int, alpha: float, *, options: dict[str, Any],
                metric: VariationMetric | None, max_level: int | None, element: str, smooth: bool | str,
                certified: bool, balance_corners: bool, chord_tolerance: float | None, refine_contact: bool,
                min_angle: float, triangulation: str, progress: Progress | None,
                past_depth: int | None = None) -> MeshingResult:
    from meshing.balance import balanced as balance_tree
    from meshing.generate import generate_mesh
    from meshing.quadtree import build_quadtree

    seconds: dict[str, float] = {}
    t_all = time.perf_counter()
    # a model that can reuse the faces of split boxes for their quadrants (features.HetObject.cell_cache)
    # does so for the quadtree and the balancing, and forgets them afterwards
    cells = getattr(model, "cell_cache", None)
    with cells() if callable(cells) else contextlib.nullcontext():
        t = time.perf_counter()
        tree = build_quadtree(model, resolution, alpha, max_level=max_level, certified=certified,
                              refine_contact=refine_contact, progress=progress)
        seconds["quadtree"] = time.perf_counter() - t
        t = time.perf_counter()
        btree = balance_tree(tree, model, corners=balance_corners)
        seconds["balance"] = time.perf_counter() - t
    mesh = generate_mesh(model, btree, element=element, chord_tolerance=chord_tolerance,
                         smooth=smooth, min_angle=min_angle, triangulation=triangulation, progress=progress,
                         past_depth=past_depth)
    gen_seconds = dict(mesh.info.get("seconds", {}))
    seconds["triangulate"] = float(gen_seconds.get("triangulate", 0.0))
    seconds["smooth"] = float(gen_seconds.get("smooth", 0.0))
    seconds["total"] = time.perf_counter() - t_all
    if metric is not None:
        mesh.info["variation"] = metric.name
    log.info("meshed %d elements, %d nodes in %.3f s", mesh.n_elements, mesh.n_nodes, seconds["total"])
    return MeshingResult(mesh=mesh, quadtree=tree, balanced=btree, options=options, seconds=seconds,
                         variation=metric)


def mesh(model: MeshableModel, resolution: int = DEFAULT_RESOLUTION, alpha: float = DEFAULT_ALPHA,
         **options: Any) -> Mesh:
    """Mesh ``model`` and return only the :class:`~meshing.mesh.Mesh` (see :func:`mesh_model`)."""
    return mesh_model(model, resolution, alpha, **options).mesh
