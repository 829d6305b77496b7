"""How hetcad's time and memory grow with the element count: alpha in {0.2, 0.1, 0.05} x resolution
6..10 on the paper example H2 (hetcad.pipeline.mesh_model with its defaults), plus one large point of
more than 10^6 elements on the graded VM305 plate (small alpha, deep depth limit).

Run (from the repository root)::

    /work/venv/bin/python benchmarks/bench_scaling.py            # full sweep + the 10^6 point
    /work/venv/bin/python benchmarks/bench_scaling.py --quick    # resolutions 5-6, two alphas, no big point

Every point runs in its own Python process (``--point``), so that each memory figure starts from a fresh
process: "RSS delta" = peak RSS during ``mesh_model`` minus RSS before it (peak reset through
/proc/self/clear_refs; includes OCCT's C++ memory); "tracemalloc" = the peak of Python allocations in a
second, traced run in the same process (skipped when the first run took longer than --trace-limit
seconds). Time = wall seconds of the untraced run (model already built; the model's import is not
counted). Points slower than --timeout (twice that for the large point) are reported as such. The growth exponents are least-squares
slopes of log(time) and log(memory) against log(elements). Writes the "## Scaling" section of
benchmarks/RESULTS.md and benchmarks/scaling.png.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import (  # noqa: E402
    fit_exponent, load_example, machine_markdown, measure, replace_sections, table,
)

HERE = Path(__file__).resolve().parent
PNG = HERE / "scaling.png"
SWEEP_MODEL = "paper_h2"
ALPHAS = (0.2, 0.1, 0.05)
RESOLUTIONS = (6, 7, 8, 9, 10)
# the large point: VM305 plate graded along x, alpha 0.003 (fine grading), depth limit 11 (every leaf meets
# alpha within it: the templates alone; with alpha 0.002 and depth limit 10, the leaves the limit leaves above
# alpha are refined past it in the zone, measured 2,424,779 elements in 60 s), default smoothing
BIG = {"model": "vm305_plate", "resolution": 4, "alpha": 0.003, "max_level": 11, "smooth": True}


def run_point(model: str, resolution: int, alpha: float, *, max_level: int | None = None,
              smooth: bool = True, trace_limit: float = 20.0, model_object: Any = None) -> dict[str, Any]:
    """Mesh one example (or ``model_object``) in this process and measure it (module docstring)."""
    from hetcad.pipeline import mesh_model

    m = model_object if model_object is not None else load_example(model).model
    opts: dict[str, Any] = {"smooth": smooth}
    load1 = os.getloadavg()[0]
    if max_level is not None:
        opts["max_level"] = max_level
    with measure() as me:
        r = mesh_model(m, resolution, alpha, **opts)
    out = {"model": model, "resolution": resolution, "alpha": alpha, "max_level": max_level,
           "smooth": smooth, "elements": r.mesh.n_elements, "nodes": r.mesh.n_nodes,
           "seconds": me.seconds, "stages": dict(r.seconds), "rss_mib": me.rss_delta_mib,
           "leaves": int(r.balanced.level.size), "tracemalloc_mib": None, "load1": load1}
    del r
    if me.seconds <= trace_limit:
        with measure(trace=True) as tr:
            mesh_model(m, resolution, alpha, **opts)
        out["tracemalloc_mib"] = tr.tracemalloc_mib
    return out


def _subprocess_point(spec: dict[str, Any], timeout: float, trace_limit: float) -> dict[str, Any]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--point", json.dumps(spec),
           "--trace-limit", str(trace_limit)]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                              cwd=str(HERE.parent), env=dict(os.environ, PYTHONHASHSEED="0"))
    except subprocess.TimeoutExpired:
        return {**spec, "error": f"timed out after {timeout:.0f} s"}
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
    return {**spec, "error": f"failed ({time.perf_counter() - t0:.0f} s): {tail[:200]}"}


def sweep(model: str, alphas: tuple[float, ...], resolutions: tuple[int, ...], *, big: dict | None,
          timeout: float, trace_limit: float, inprocess: bool = False, log: Any = print) -> list[dict]:
    specs = [{"model": model, "resolution": r, "alpha": a} for a in alphas for r in resolutions]
    if big:
        big = dict(big)
        specs.append(big)
    rows = []
    for spec in specs:
        if inprocess:
            kw = {k: v for k, v in spec.items() if k in ("max_level", "smooth")}
            row = run_point(spec["model"], spec["resolution"], spec["alpha"], trace_limit=trace_limit, **kw)
        else:
            row = _subprocess_point(spec, 2 * timeout if spec is big else timeout, trace_limit)
        row["big"] = spec is big
        rows.append(row)
        if "error" in row:
            log(f"  {spec}: {row['error']}")
        else:
            log(f"  {row['model']} res {row['resolution']} alpha {row['alpha']}: {row['elements']} elements, "
                f"{row['seconds']:.2f} s, RSS delta {row['rss_mib']} MiB, tracemalloc {row['tracemalloc_mib']}")
    return rows


def plot(rows: list[dict], path: Path = PNG) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if "error" not in r]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    series: dict[str, list[dict]] = {}
    for r in ok:
        key = "10^6 point: " + r["model"] if r.get("big") else f"{r['model']} alpha {r['alpha']}"
        series.setdefault(key, []).append(r)
    for key, rs in series.items():
        rs = sorted(rs, key=lambda r: r["elements"])
        n = [r["elements"] for r in rs]
        mk = "*" if rs[0].get("big") else "o-"
        axes[0].loglog(n, [r["seconds"] for r in rs], mk, label=key, ms=9 if rs[0].get("big") else 5)
        (line,) = axes[1].loglog(n, [r["rss_mib"] or float("nan") for r in rs], mk,
                                 label=key + " (RSS delta)", ms=9 if rs[0].get("big") else 5)
        tm = [(r["elements"], r["tracemalloc_mib"]) for r in rs if r["tracemalloc_mib"]]
        if tm:
            axes[1].loglog(*zip(*tm), "x--", alpha=0.6, color=line.get_color(),
                           label=key + " (tracemalloc)")
    axes[0].set_xlabel("elements")
    axes[0].set_ylabel("wall time, model -> mesh [s]")
    axes[1].set_xlabel("elements")
    axes[1].set_ylabel("memory [MiB]")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("hetcad scaling (benchmarks/bench_scaling.py)")
    fig.tight_layout()
    tmp = path.with_name(path.stem + f".tmp{os.getpid()}.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def report(rows: list[dict], command: str, seconds: float) -> str:
    head = ["model", "res", "alpha", "depth limit", "smooth", "elements", "nodes", "seconds",
            "quadtree / balance / triangulate / smooth s", "RSS delta MiB", "tracemalloc MiB",
            "load avg"]
    body = []
    for r in rows:
        if "error" in r:
            body.append([r["model"], r["resolution"], r["alpha"], r.get("max_level") or "default",
                         "no" if r.get("smooth") is False else "yes", "-", "-", r["error"], "-", "-", "-",
                         "-"])
            continue
        st = r["stages"]
        body.append([r["model"], r["resolution"], r["alpha"], r.get("max_level") or "res+4",
                     "yes" if r["smooth"] else "no", r["elements"], r["nodes"], float(r["seconds"]),
                     " / ".join(f"{st.get(k, 0.0):.2f}" for k in ("quadtree", "balance", "triangulate",
                                                                   "smooth")),
                     r["rss_mib"], r["tracemalloc_mib"], f"{r.get('load1', float('nan')):.1f}"])
    ok = [r for r in rows if "error" not in r]
    sw = [r for r in ok if not r.get("big")]
    def ex(rs: list[dict], key: str) -> str:
        return f"{fit_exponent([r['elements'] for r in rs], [r[key] or 0 for r in rs]):.2f}"

    fits = [["sweep (" + ", ".join(sorted({r["model"] for r in sw})) + ")", len(sw),
             ex(sw, "seconds"), ex(sw, "rss_mib")]]
    for a in sorted({r["alpha"] for r in sw}, reverse=True):
        s = [r for r in sw if r["alpha"] == a]
        fits.append([f"alpha {a}", len(s), ex(s, "seconds"), ex(s, "rss_mib")])
    big = [r for r in ok if r.get("big")]
    lines = [machine_markdown(), "",
             f"Reproduce: `{command}` (this run: {seconds:.0f} s wall in total). Plot: "
             "benchmarks/scaling.png.", "",
             "Each point runs in a fresh process; seconds = wall time of hetcad.pipeline.mesh_model (model "
             "built beforehand); RSS delta = peak RSS during the call minus RSS before it (includes OCCT "
             "C++ memory); tracemalloc = Python allocation peak of a second, traced run (skipped for runs "
             "longer than the trace limit). 'load avg' = 1-minute load average when the point started "
             "(this machine has 2 CPUs; above ~2 other processes competed for them).", "",
             table(head, body), "",
             "Growth exponents (least-squares slope of log y against log elements):", "",
             table(["points", "n", "time exponent", "RSS-delta exponent"], fits)]
    if big:
        b = big[0]
        lines += ["", f"Large point: {b['elements']} elements in {b['seconds']:.1f} s, RSS delta "
                  f"{b['rss_mib']:.0f} MiB ({b['model']}, resolution {b['resolution']}, alpha {b['alpha']}, "
                  f"depth limit {b['max_level']}, smoothing {'on' if b['smooth'] else 'off'}); target was "
                  "10^6 elements under 30 s and 4 GB."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-results", action="store_true", help="do not edit RESULTS.md / scaling.png")
    ap.add_argument("--model", default=SWEEP_MODEL)
    ap.add_argument("--timeout", type=float, default=400.0, help="seconds per point")
    ap.add_argument("--trace-limit", type=float, default=20.0)
    ap.add_argument("--no-big", action="store_true", help="skip the 10^6-element point")
    ap.add_argument("--inprocess", action="store_true", help="run points in this process")
    ap.add_argument("--point", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.point:
        spec = json.loads(args.point)
        kw = {k: v for k, v in spec.items() if k in ("max_level", "smooth")}
        print(json.dumps(run_point(spec["model"], spec["resolution"], spec["alpha"],
                                   trace_limit=args.trace_limit, **kw), default=float))
        return 0
    t0 = time.perf_counter()
    if args.quick:
        alphas, resolutions, big = (0.2, 0.1), (5, 6), None
    else:
        alphas, resolutions, big = ALPHAS, RESOLUTIONS, (None if args.no_big else BIG)
    rows = sweep(args.model, alphas, resolutions, big=big, timeout=args.timeout,
                 trace_limit=args.trace_limit, inprocess=args.inprocess)
    seconds = time.perf_counter() - t0
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=float))
    cmd = "/work/venv/bin/python benchmarks/bench_scaling.py" + (" --quick" if args.quick else "")
    if not args.no_results:
        plot(rows)
        replace_sections({"## Scaling": report(rows, cmd, seconds)})
    print(f"done in {seconds:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
