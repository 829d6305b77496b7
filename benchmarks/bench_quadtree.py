"""Benchmark of the material quadtree on the paper example (examples/paper_h2.py ``model``).

    /work/venv/bin/python benchmarks/bench_quadtree.py [--max-res 10] [--no-write]

Measures build_quadtree + balanced (best of 3) at resolution 7, alpha 0.1 (the paper's setting), then a
table for resolutions 6..max-res: leaves, the cut boxes whose cells were computed, seconds of the build, of
balancing, and of the time spent inside the model's methods (OCCT and its numpy), with fitted growth
exponents (leaves ~ 2**(a * res), seconds ~ leaves**b); then the cells' seconds by the model's two paths
(``cells="assembled"``, the default, and ``cells="splitter"``, OCCT's Splitter) side by side. Appends (or
replaces) a "## Quadtree" section of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import importlib.util
import os
import pathlib
import platform
import sys
import tempfile
import time
from typing import Any

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from meshing.balance import balanced, count_violations  # noqa: E402
from meshing.quadtree import build_quadtree  # noqa: E402


class Timed:
    """Wraps a model and adds up the time spent in its methods (to separate OCCT from the mesher).

    ``box_cells`` counts the boxes whose cells were asked for, one at a time or many at once
    (``box_cells_many``, what the quadtree calls for two or more cut boxes), and their time."""

    METHODS = ("classify_boxes", "box_cells", "box_cells_many", "compositions", "regions_of", "area", "lipschitz")

    def __init__(self, model: Any) -> None:
        self._model = model
        self.seconds = {m: 0.0 for m in self.METHODS}
        self.calls = {m: 0 for m in self.METHODS}

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._model, name)
        if name not in self.METHODS:
            return attr

        def wrapped(*a: Any, **k: Any) -> Any:
            t = time.perf_counter()
            try:
                return attr(*a, **k)
            finally:
                key = "box_cells" if name == "box_cells_many" else name
                self.seconds[key] += time.perf_counter() - t
                self.calls[key] += len(a[0]) if name == "box_cells_many" else 1

        return wrapped

    def reset(self) -> None:
        for m in self.METHODS:
            self.seconds[m] = 0.0
            self.calls[m] = 0


def load_model() -> Any:
    spec = importlib.util.spec_from_file_location("paper_h2", ROOT / "examples" / "paper_h2.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod.model


def run(model: Timed, res: int, alpha: float) -> dict[str, Any]:
    """One quadtree + balancing as the pipeline runs them (inside the model's ``cell_cache``: the faces
    of split boxes reused for their quadrants)."""
    model.reset()
    cache = getattr(model, "cell_cache", None)
    with cache() if callable(cache) else contextlib.nullcontext():
        t0 = time.perf_counter()
        tree = build_quadtree(model, res, alpha)
        t1 = time.perf_counter()
        occ_build = sum(model.seconds.values())
        cells_build = model.calls["box_cells"]
        out = balanced(tree, model)
        t2 = time.perf_counter()
    assert count_violations(out) == 0
    return {
        "res": res,
        "leaves": tree.n_leaves,
        "balanced_leaves": out.n_leaves,
        "box_cells": cells_build,
        "box_cells_balance": model.calls["box_cells"] - cells_build,
        "above_alpha": int(tree.above_alpha.sum()),
        "build_s": t1 - t0,
        "balance_s": t2 - t1,
        "model_s": sum(model.seconds.values()),
        "box_cells_s": model.seconds["box_cells"],
        "occ_build_s": occ_build,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--max-res", type=int, default=10)
    ap.add_argument("--alpha", type=float, default=0.1)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    model = Timed(load_model())
    build_quadtree(model, 3, args.alpha)  # warm-up (imports, caches)

    def best_of(res: int, n: int = 3) -> dict[str, Any]:  # the least disturbed of n runs (shared machine)
        return min((run(model, res, args.alpha) for _ in range(n)), key=lambda t: t["build_s"] + t["balance_s"])

    head = best_of(7)
    rows = [best_of(r) for r in range(6, args.max_res + 1)]
    # the same builds with the cells from OCCT's Splitter (the reference path: cells="splitter"),
    # interleaved with the default (assembled) path, best of 3 each
    inner = model._model
    paths = []
    for r in range(6, args.max_res + 1):
        best: dict[str, float] = {}
        for _ in range(3):
            for path in ("assembled", "splitter"):
                inner.cells = path
                t = run(model, r, args.alpha)
                best[path] = min(best.get(path, math.inf), t["box_cells_s"])
                best[path + "_total"] = min(best.get(path + "_total", math.inf), t["build_s"] + t["balance_s"])
        inner.cells = "assembled"
        paths.append((r, best))
    res = np.array([r["res"] for r in rows], dtype=float)
    leaves = np.array([r["leaves"] for r in rows], dtype=float)
    secs = np.array([r["build_s"] + r["balance_s"] for r in rows])
    a = float(np.polyfit(res, np.log2(leaves), 1)[0])
    b = float(np.polyfit(np.log(leaves), np.log(secs), 1)[0])
    lines = [
        "## Quadtree",
        "",
        f"`{' '.join(['python', 'benchmarks/bench_quadtree.py'] + (argv if argv is not None else sys.argv[1:]))}` "
        f"on {platform.machine()} / Python {platform.python_version()} ({os.cpu_count()} cores), "
        f"paper example H2 (examples/paper_h2.py), alpha {args.alpha:g}, samples 5 x 5, max_level = res + 4.",
        "",
        f"Resolution 7: build {head['build_s']:.2f} s + balancing {head['balance_s']:.2f} s = "
        f"{head['build_s'] + head['balance_s']:.2f} s (target < 0.5 s); {head['leaves']} leaves "
        f"({head['balanced_leaves']} balanced), cells of {head['box_cells']} + {head['box_cells_balance']} cut boxes "
        f"taking {head['box_cells_s']:.3f} s; time inside the model (OCCT + its numpy) {head['model_s']:.2f} s of "
        f"{head['build_s'] + head['balance_s']:.2f} s; {head['above_alpha']} leaves stopped above alpha at max_level.",
        "",
        "| res | leaves | balanced | boxes with cells (build + balance) | above alpha | build s | balance s | in model s | cells s |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['res']} | {r['leaves']} | {r['balanced_leaves']} | {r['box_cells']} + {r['box_cells_balance']} | "
            f"{r['above_alpha']} | {r['build_s']:.3f} | {r['balance_s']:.3f} | {r['model_s']:.3f} | {r['box_cells_s']:.3f} |"
        )
    lines += [
        "",
        f"Growth: leaves ~ 2^({a:.2f} res); seconds ~ leaves^{b:.2f}.",
        "",
        "The cut boxes' cells by the two paths of the model (`HetObject(cells=...)`), best of 3 interleaved "
        "runs each: 'assembled' (the default: features/cells.py, the region edges' crossings with the box "
        "sides chained into cells, exact Green areas) and 'splitter' (one OCCT BRepAlgoAPI_Splitter per "
        "level, the reference). The meshes are the same either way.",
        "",
        "| res | cells s, assembled | cells s, Splitter | ratio | build + balance s, assembled | build + balance s, Splitter |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for r, best in paths:
        lines.append(f"| {r} | {best['assembled']:.4f} | {best['splitter']:.4f} | "
                     f"{best['assembled'] / best['splitter']:.2f} | {best['assembled_total']:.3f} | "
                     f"{best['splitter_total']:.3f} |")
    lines.append("")
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        path = ROOT / "benchmarks" / "RESULTS.md"
        old = path.read_text() if path.exists() else "# Benchmarks\n\n"
        if "## Quadtree" in old:
            start = old.index("## Quadtree")
            nxt = old.find("\n## ", start + 3)
            old = old[:start] + (old[nxt + 1 :] if nxt >= 0 else "")
        new = old.rstrip("\n") + "\n\n" + text
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".RESULTS.", suffix=".md")
        with os.fdopen(fd, "w") as f:
            f.write(new)
        os.replace(tmp, path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
