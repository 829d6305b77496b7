"""Test helpers shared by the cell tests: examples loaded from examples/ and the CUT boxes of a grid."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import numpy as np

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def example(name: str, tag: str) -> ModuleType:
    """The module ``examples/<name>.py``, loaded once per ``tag`` (each test file its own copy, so that
    the model's caches do not carry over between files)."""
    key = f"hetcad_{tag}_{name}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, EXAMPLES / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[key] = mod
        spec.loader.exec_module(mod)
    return sys.modules[key]


def cut_boxes(model, level: int) -> np.ndarray:
    """The CUT boxes ``(m, 4)`` of the level-``level`` grid over the model's bounding square."""
    x0, y0, x1, y1 = model.bounds
    size = max(x1 - x0, y1 - y0)
    n = 2 ** level
    side = size / n
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    lo = np.column_stack([x0 + i.ravel() * side, y0 + j.ravel() * side])
    boxes = np.hstack([lo, lo + side])
    state, _ = model.classify_boxes(boxes)
    return boxes[np.asarray(state) == 2]
