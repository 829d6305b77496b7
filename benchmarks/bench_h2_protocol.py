"""Cost of the model side of the protocol on the paper's H2 model (examples/paper_h2.py).

``python benchmarks/bench_h2_protocol.py`` prints: classify_boxes on 10^4 random level-7 boxes (root square
[0, 100]^2, where the plate's straight sides lie on grid lines, and the same boxes shifted so that no side
does), box_cells per call and box_cells_many per box on cut boxes of levels 7 and 3, by both cell paths of the
model (``cells="assembled"``, the default, and ``cells="splitter"``, OCCT), regions_of and compositions on
10^5 points.
Each figure is the best of ``REPEAT`` runs (the machine is shared; the best run is the least disturbed).
"""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

REPEAT = 5
ROOT = Path(__file__).resolve().parent.parent


def _model():
    spec = importlib.util.spec_from_file_location("paper_h2", ROOT / "examples" / "paper_h2.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.model


def grid(level: int, size: float = 100.0) -> np.ndarray:
    n = 2**level
    h = size / n
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    x0, y0 = i.ravel() * h, j.ravel() * h
    return np.stack([x0, y0, x0 + h, y0 + h], axis=1)


def best(fn, repeat: int = REPEAT) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    model = _model()
    model.classify_boxes(grid(1))  # builds the fine discretisation and the STRtree once
    rng = np.random.default_rng(0)
    b7 = grid(7)
    aligned = b7[rng.choice(len(b7), 10_000, replace=False)]
    shifted = aligned - [0.3, 0.2, 0.3, 0.2]
    for label, boxes in (("grid-aligned", aligned), ("shifted", shifted)):
        s, _ = model.classify_boxes(boxes)
        t = best(lambda: model.classify_boxes(boxes))
        print(f"classify_boxes, 10^4 level-7 boxes, {label}: {t * 1e3:.1f} ms "
              f"(OUTSIDE/INSIDE/CUT = {np.bincount(s, minlength=3).tolist()})")
    for level in (7, 3):
        boxes = grid(level) - [0.3, 0.2, 0.3, 0.2]
        s, _ = model.classify_boxes(boxes)
        cut = boxes[s == 2][:100]
        # the model's two cell paths (cells=...), the same cells: "splitter" is OCCT (one Common per region
        # for one box, one Splitter for many)
        for path in ("assembled", "splitter"):
            model.cells = path
            t = best(lambda: [model.box_cells(b) for b in cut], repeat=3)
            print(f"box_cells ({path}), level {level}: {t / len(cut) * 1e3:.2f} ms per call ({len(cut)} cut boxes)")
            t = best(lambda: model.box_cells_many(cut), repeat=3)
            print(f"box_cells_many ({path}), level {level}: {t / len(cut) * 1e3:.3f} ms per box ({len(cut)} cut boxes "
                  "in one call)")
        model.cells = "assembled"
    pts = rng.uniform([-5, -5], [105, 80], size=(100_000, 2))
    t = best(lambda: model.regions_of(pts), repeat=3)
    print(f"regions_of, 10^5 points: {t * 1e3:.1f} ms")
    t = best(lambda: model.compositions(pts), repeat=3)
    print(f"compositions (with regions_of), 10^5 points: {t * 1e3:.1f} ms")


if __name__ == "__main__":
    sys.exit(main())
