"""hetcad: adaptive FEA meshes of 2D heterogeneous objects (the material quadtree).

``import hetcad as hc`` gives the whole user-facing API. Names are imported lazily (PEP 562), so that
``hetcad.errors`` and ``hetcad.tolerances`` stay importable by the lower layers without a cycle, and so
that ``hetcad --help`` does not pay for loading OpenCASCADE.
"""

from __future__ import annotations

import importlib
import logging
from typing import TYPE_CHECKING, Any

from hetcad.errors import ExportError, HetcadError, LoadError, MeshingError, ModelError
from hetcad.tolerances import Tolerances

__version__ = "0.1.0"

# a library logs; the application decides what is shown
logging.getLogger("hetcad").addHandler(logging.NullHandler())

# public name -> module that defines it
_LAZY: dict[str, str] = {
    # modelling (features)
    "Material": "features.materials",
    "MixingRule": "features.materials",
    "mix_properties": "features.materials",
    "check_compositions": "features.materials",
    "Uniform": "features.functions",
    "Graded": "features.functions",
    "Blend": "features.functions",
    "MaterialFunction": "features.functions",
    "function_from_dict": "features.functions",
    "Source": "features.sources",
    "Law": "features.laws",
    "Linear": "features.laws",
    "Quadratic": "features.laws",
    "Power": "features.laws",
    "Exponential": "features.laws",
    "SaturatingExponential": "features.laws",
    "Smoothstep": "features.laws",
    "Callable": "features.laws",
    "law_from_dict": "features.laws",
    "Feature": "features.hft",
    "Union": "features.hft",
    "Difference": "features.hft",
    "Intersection": "features.hft",
    "union": "features.hft",
    "intersection": "features.hft",
    "Model": "features.hft",
    "HetObject": "features.model",
    "as_face": "features.geometry",
    # the pipeline: one call from a model to a mesh
    "mesh": "hetcad.pipeline",
    "mesh_model": "hetcad.pipeline",
    "MeshingResult": "hetcad.pipeline",
    "property_variation": "hetcad.pipeline",
    "VariationMetric": "meshing.variation",
    "with_variation": "meshing.variation",
    "plot_result": "hetcad.plots",
    # meshing
    "Mesh": "meshing.mesh",
    "ElementBlock": "meshing.mesh",
    "MaterialQuadtree": "meshing.tree",
    "QuadrantType": "meshing.tree",
    "CellType": "meshing.tree",
    "build_quadtree": "meshing.quadtree",
    "tree_statistics": "meshing.quadtree",
    "balanced": "meshing.balance",
    "plot_quadtree": "meshing.plot_tree",
    "generate_mesh": "meshing.generate",
    "quality_summary": "meshing.quality",
    "plot_mesh": "meshing.plot_mesh",
    "plot_quality": "meshing.plot_mesh",
    # export (hetcad.io) and analysis definitions
    "write": "hetcad.io",
    "write_all": "hetcad.io",
    "formats": "hetcad.io",
    "run_ccx": "hetcad.io.inp",
    "Analysis": "hetcad.analysis",
    "Fixed": "hetcad.analysis",
    "Pressure": "hetcad.analysis",
    "Traction": "hetcad.analysis",
    "Temperature": "hetcad.analysis",
    "Flux": "hetcad.analysis",
    # STEP + sidecar, and loading a model from them
    "write_step": "hetcad.io.step",
    "load": "hetcad.loading",
}

__all__ = sorted(
    ["HetcadError", "ModelError", "MeshingError", "ExportError", "LoadError", "Tolerances", "__version__"]
    + list(_LAZY)
)


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'hetcad' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__


if TYPE_CHECKING:  # pragma: no cover
    from meshing.mesh import ElementBlock, Mesh
