"""What alpha bounds: the variation of the composition (the paper) or of a transform of it.

The paper's threshold alpha bounds d_max of the composition (eq. 2-3) inside every leaf and element.
For FEA with one property set per element, the discretisation error follows the *relative* variation of
the properties inside an element (dE / E, dk / k), not the composition's: an exponential grading
E = exp(beta x) has the same relative variation everywhere, while its composition varies fastest where E
is largest. A :class:`VariationMetric` maps compositions ``(n, k)`` to values ``(n, q)`` on which d_max is
measured instead (e.g. ``log E`` and ``log k`` of the mixed properties: then alpha bounds
``ln(E_max / E_min)`` in every element, i.e. no property varies by more than a factor ``exp(alpha)``).

:func:`with_variation` wraps a model so that every d_max of the mesher (quadtree and balancing
``_evaluate``, the zone's fidelity check, smoothing's refusal test and :func:`meshing.verify.
element_variation`) is measured on the metric's values, while ``compositions()`` (and so the mesh's
compositions and the decks) stay the model's. The mesher finds the metric through the optional model
method ``variation_values(compositions) -> values`` (:func:`variation_values`); models without it are
measured on their compositions, as in the paper.

This module knows no materials (layering): the hetcad layer builds the transform
(:func:`hetcad.pipeline.property_variation`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from hetcad.errors import MeshingError

__all__ = ["VariationMetric", "MetricModel", "with_variation", "variation_values"]


@dataclass(frozen=True)
class VariationMetric:
    """A transform of compositions on which alpha bounds d_max.

    ``transform(compositions (n, k)) -> (n, q)`` float values, vectorised, finite for every valid
    composition (rows outside every region are NaN and are not passed to it). ``lipschitz``: an upper
    bound of ``|transform(a) - transform(b)| / |a - b|`` (Euclidean norms) over valid compositions, used
    by the certified mode (``None``: unknown; certified meshing then refuses the model, naming the region).
    ``name`` is recorded in the mesh's ``info["variation"]``.
    """

    transform: Callable[[NDArray[np.float64]], NDArray[np.float64]]
    name: str = "custom"
    lipschitz: float | None = None

    def values(self, compositions: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(n, q)`` the metric's values of ``compositions`` ``(n, k)``; NaN rows stay NaN."""
        c = np.asarray(compositions, dtype=np.float64)
        if c.ndim != 2:
            raise MeshingError(f"variation {self.name!r}: compositions must be (n, k), got {c.shape}")
        ok = np.isfinite(c).all(axis=1)
        v = np.asarray(self.transform(c[ok]), dtype=np.float64)
        if v.ndim == 1:
            v = v[:, None]
        if v.ndim != 2 or v.shape[0] != int(ok.sum()):
            raise MeshingError(
                f"variation {self.name!r}: transform returned shape {v.shape} for {int(ok.sum())} compositions "
                "(expected (n, q))"
            )
        if not np.isfinite(v).all():
            bad = int(np.flatnonzero(~np.isfinite(v).all(axis=1))[0])
            raise MeshingError(
                f"variation {self.name!r}: non-finite value {v[bad].tolist()} for composition "
                f"{c[ok][bad].tolist()}"
            )
        if ok.all():
            return v
        out = np.full((c.shape[0], v.shape[1]), np.nan)
        out[ok] = v
        return out


class MetricModel:
    """A :class:`~meshing.protocol.MeshableModel` that is ``model`` in everything (compositions included)
    except that the mesher measures d_max on ``metric.values(compositions)``. Every other attribute is
    ``model``'s (``model.materials``, ``box_cells_many``, ...)."""

    def __init__(self, model: Any, metric: VariationMetric) -> None:
        if not isinstance(metric, VariationMetric):
            raise MeshingError(f"with_variation: expected a VariationMetric, got {type(metric).__name__}")
        self._model = model
        self._metric = metric

    @property
    def model(self) -> Any:
        """The wrapped model."""
        return self._model

    @property
    def metric(self) -> VariationMetric:
        return self._metric

    def variation_values(self, compositions: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(n, q)`` the values d_max is measured on (the wrapped model's own metric applied first)."""
        return self._metric.values(variation_values(self._model, compositions))

    def lipschitz(self, region: int) -> float | None:
        """The wrapped model's bound times the metric's (``None`` when either is unknown)."""
        base = self._model.lipschitz(region)
        if base is None or self._metric.lipschitz is None:
            return None
        return float(base) * float(self._metric.lipschitz)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name in ("_model", "_metric"):
            raise AttributeError(name)
        return getattr(self._model, name)

    def __repr__(self) -> str:
        return f"MetricModel({self._model!r}, variation={self._metric.name!r})"


def with_variation(model: Any, metric: VariationMetric | None) -> Any:
    """``model`` measured on ``metric`` (a :class:`MetricModel`), or ``model`` itself for ``None``."""
    return model if metric is None else MetricModel(model, metric)


def variation_values(model: Any, compositions: NDArray[np.float64]) -> NDArray[np.float64]:
    """What d_max is measured on: ``model.variation_values(compositions)`` if the model has that method
    (a :class:`MetricModel`), else ``compositions`` unchanged (the paper's eq. 2-3)."""
    f = getattr(model, "variation_values", None)
    return compositions if f is None else f(compositions)
