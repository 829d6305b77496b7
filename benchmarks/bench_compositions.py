"""Speed of material-function evaluation (features/functions.py, features/sources.py).

    /work/venv/bin/python benchmarks/bench_compositions.py            # measure, write "## Compositions"
    /work/venv/bin/python benchmarks/bench_compositions.py --no-results

Points are uniform in the unit square (fixed seed); each figure is the best of 3 runs of one call of
``Graded.compositions`` (or of ``Graded.lipschitz`` for 1000 boxes).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import build123d as bd
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from common import machine_markdown, replace_sections, table  # noqa: E402

from features.functions import Graded  # noqa: E402
from features.laws import Exponential, Quadratic, SaturatingExponential  # noqa: E402
from features.sources import Source  # noqa: E402


def _best(fn, repeats: int = 3) -> float:
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def cases() -> dict[str, Graded]:
    beta = math.log(8.0)
    return {
        "3 sources: point, straight edge, circular arc (analytic distance)": Graded(
            [
                Source((0.0, 0.0), [1, 0, 0]),
                Source(bd.Line((1, 0), (1, 1)), [0, 1, 0]),
                Source(bd.CenterArc((0, 1), 0.5, -90, 90), [0, 0, 1]),
            ]
        ),
        "3 sources: point, straight edge, B-spline (polyline + k-d tree)": Graded(
            [
                Source((0.0, 0.0), [1, 0, 0]),
                Source(bd.Line((1, 0), (1, 1)), [0, 1, 0]),
                Source(bd.Spline((0, 0.6), (0.4, 0.9), (0.8, 0.7)), [0, 0, 1]),
            ],
            law=Quadratic(),
        ),
        "VM305: 2 straight edges, exponential laws": Graded(
            [
                Source(bd.Line((0, 0), (0, 1)), [1, 0], law=Exponential(beta)),
                Source(bd.Line((1, 0), (1, 1)), [0, 1], law=SaturatingExponential(beta, math.exp(beta))),
            ]
        ),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--no-results", action="store_true", help="do not edit benchmarks/RESULTS.md")
    ap.add_argument("--points", type=int, default=1_000_000)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    pts = rng.uniform(0.0, 1.0, (args.points, 2))
    rows = []
    for name, f in cases().items():
        f.compositions(pts[:10], 1.0)  # build lazy indexes outside the timing
        sec = _best(lambda: f.compositions(pts, 1.0))
        rows.append((name, args.points, f"{sec:.3f}"))
        print(f"{name}: {args.points} points in {sec:.3f} s", flush=True)
    f = next(iter(cases().values()))
    lo = rng.uniform(0.0, 0.9, (1000, 2))
    boxes = [(x, y, x + 0.1, y + 0.1) for x, y in lo.tolist()]
    sec = _best(lambda: [f.lipschitz(1.0, b) for b in boxes])
    rows.append(("Lipschitz bound, 3 sources (point, edge, arc), 1000 boxes of side 0.1", 1000, f"{sec:.3f}"))
    print(f"lipschitz: 1000 boxes in {sec:.3f} s")
    body = (
        "`/work/venv/bin/python benchmarks/bench_compositions.py` -- one `Graded.compositions` call on "
        "points uniform in the unit square, best of 3 (the last row: 1000 `Graded.lipschitz` calls).\n"
        + machine_markdown()
        + "\n\n"
        + table(["case", "points", "seconds"], rows)
    )
    if not args.no_results:
        replace_sections({"## Compositions": body})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
