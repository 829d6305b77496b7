"""The ``hetcad`` command line: ``mesh``, ``info``, ``export-step``.

``main(argv)`` returns the exit code and is what the tests call: 0 done; 2 bad input (one line on
stderr saying what and where, no traceback, no output file written); 1 an internal error.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence, TextIO

from hetcad.errors import HetcadError, LoadError

__all__ = ["main", "load_model_file", "build_parser", "ModelFile"]

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT = 0, 1, 2

MAX_LEVEL_MAX = 20
"""Largest ``--max-level``: the quadtree's own limit (``meshing.quadtree``), kept here so that building the
parser imports no meshing code; tests/test_cli.py checks that the two agree."""
PAST_DEPTH_MAX = 8
"""Largest ``--past-depth``: ``meshing.triangulate.PAST_DEPTH_MAX`` (tests/test_cli.py checks they agree)."""
PAST_DEPTH_DEFAULT = 2
"""``--past-depth``'s default as the help gives it: ``meshing.delaunay.DELAUNAY_PAST_DEPTH`` (checked equal)."""


class BadInput(HetcadError):
    """A problem with what the user gave on the command line."""


# --------------------------------------------------------------------------------------------------
# loading MODEL
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ModelFile:
    """What a MODEL file provides: the model, and optionally an analysis, mesh and deck options."""

    model: Any
    analysis: Any = None
    mesh_options: dict[str, Any] = field(default_factory=dict)
    deck_options: dict[str, Any] = field(default_factory=dict)


def load_model_file(path: str | os.PathLike[str]) -> ModelFile:
    """Load MODEL: a Python file defining ``model`` (and optionally ``analysis``, ``mesh_options`` and
    ``deck_options``, the options of the ``.inp`` writer such as ``material_mode``), or a
    ``.step``/``.stp`` file with its JSON sidecar (data only: no code runs). Raises :class:`LoadError`.
    """
    p = Path(path)
    if not p.exists():
        raise LoadError(f"{p}: no such file")
    if not p.is_file():
        raise LoadError(f"{p}: not a file")
    suffix = p.suffix.lower()
    if suffix in (".step", ".stp"):
        from hetcad.loading import load

        return ModelFile(load(p))
    if suffix != ".py":
        raise LoadError(f"{p}: MODEL must be a Python file (.py) or a STEP file with its sidecar")
    import runpy

    try:
        namespace = runpy.run_path(str(p), run_name="__hetcad_model__")
    except HetcadError as exc:
        raise LoadError(f"{p}: {exc}") from exc
    except SyntaxError as exc:
        raise LoadError(f"{p}:{exc.lineno}: syntax error: {exc.msg}") from exc
    except BaseException as exc:  # the user's code raised: report where, without a traceback
        tb = exc.__traceback__
        line = None
        while tb is not None:
            if Path(tb.tb_frame.f_code.co_filename).resolve() == p.resolve():
                line = tb.tb_lineno
            tb = tb.tb_next
        where = f"{p}:{line}" if line else str(p)
        raise LoadError(f"{where}: the model file raised {type(exc).__name__}: {exc}") from exc
    if "model" not in namespace:
        raise LoadError(f"{p}: defines no 'model' (a heterogeneous object built with hetcad)")
    model = namespace["model"]
    from meshing.protocol import MeshableModel

    if not isinstance(model, MeshableModel):
        raise LoadError(
            f"{p}: 'model' is a {type(model).__name__}, not a heterogeneous object "
            "(build it with hetcad.Feature(...) and evaluate the tree)"
        )
    options = namespace.get("mesh_options", {}) or {}
    if not isinstance(options, dict):
        raise LoadError(f"{p}: 'mesh_options' must be a dict, got {type(options).__name__}")
    deck = namespace.get("deck_options", {}) or {}
    if not isinstance(deck, dict):
        raise LoadError(f"{p}: 'deck_options' must be a dict, got {type(deck).__name__}")
    return ModelFile(model, namespace.get("analysis"), dict(options), dict(deck))


# --------------------------------------------------------------------------------------------------
# progress
# --------------------------------------------------------------------------------------------------
class ProgressBar:
    """A one-line progress bar on a terminal stream; silent when the stream is not a terminal."""

    def __init__(self, stream: TextIO, enabled: bool) -> None:
        self.stream = stream
        self.enabled = enabled and hasattr(stream, "isatty") and stream.isatty()
        self._last = 0.0
        self._stage = ""

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if stage == self._stage and done < total and now - self._last < 0.1:
            return
        self._stage, self._last = stage, now
        width = 30
        frac = 0.0 if total <= 0 else min(1.0, done / total)
        bar = "#" * int(round(frac * width))
        self.stream.write(f"\r{stage:<12} [{bar:<{width}}] {done}/{total}")
        if done >= total:
            self.stream.write("\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self._stage:
            self.stream.write("\r" + " " * 60 + "\r")
            self.stream.flush()


# --------------------------------------------------------------------------------------------------
# commands
# --------------------------------------------------------------------------------------------------
def _check_outputs(paths: Sequence[str], known: Sequence[str]) -> list[Path]:
    out = []
    for raw in paths:
        p = Path(raw)
        ext = p.suffix.lower()
        if ext not in known:
            raise BadInput(f"{raw}: unknown output extension {ext or '(none)'!r}; known: {', '.join(known)}")
        parent = p.parent if str(p.parent) else Path(".")
        if not parent.is_dir():
            raise BadInput(f"{raw}: directory {parent} does not exist")
        if not os.access(parent, os.W_OK):
            raise BadInput(f"{raw}: directory {parent} is not writable")
        if p.exists() and p.is_dir():
            raise BadInput(f"{raw}: is a directory")
        out.append(p)
    return out


def _check_int(flag: str, value: Any, lo: int, hi: int) -> int:
    """``value`` (a CLI string or a model file's option) as an integer in ``[lo, hi]``, else BadInput naming
    ``flag``."""
    try:
        r = int(value)
    except (TypeError, ValueError):
        raise BadInput(f"{flag}: expected an integer, got {value!r}") from None
    if isinstance(value, bool) or (r != value and not (isinstance(value, str) and str(r) == value.strip())):
        raise BadInput(f"{flag}: expected an integer, got {value!r}")
    if not lo <= r <= hi:
        raise BadInput(f"{flag}: must be between {lo} and {hi}, got {r}")
    return r


def _check_resolution(value: Any) -> int:
    return _check_int("--resolution", value, 1, 16)


def _check_alpha(value: Any) -> float:
    try:
        a = float(value)
    except (TypeError, ValueError):
        raise BadInput(f"--alpha: expected a number, got {value!r}") from None
    if not math.isfinite(a) or a <= 0:
        raise BadInput(f"--alpha: must be a positive finite number, got {value!r}")
    return a


def _check_variation(value: str) -> str:
    from hetcad.pipeline import VARIATIONS

    v = value.strip()
    if v in VARIATIONS or (v.startswith("log:") and len(v) > 4):
        return v
    raise BadInput(f"--variation: expected one of {', '.join(VARIATIONS)} or log:NAME[,NAME...], got {value!r}")


def _cmd_mesh(args: argparse.Namespace, stderr: TextIO, stdout: TextIO) -> int:
    from hetcad import io as hio
    from hetcad.pipeline import DEFAULT_ALPHA, DEFAULT_RESOLUTION, mesh_model
    from hetcad.report import build_report

    t0 = time.perf_counter()
    known = sorted(f.extension for f in hio.formats())
    outputs = _check_outputs(args.output or [], known)
    aux = _check_outputs([p for p in (args.report, args.plot) if p], [".json", ".png"])
    if args.report and Path(args.report).suffix.lower() != ".json":
        raise BadInput(f"{args.report}: the report must be a .json file")
    if args.plot and Path(args.plot).suffix.lower() != ".png":
        raise BadInput(f"{args.plot}: the plot must be a .png file")
    del aux
    loaded = load_model_file(args.model)
    model, analysis, file_options = loaded.model, loaded.analysis, loaded.mesh_options
    t_model = time.perf_counter() - t0
    resolution = _check_resolution(
        args.resolution if args.resolution is not None else file_options.get("resolution", DEFAULT_RESOLUTION)
    )
    alpha = _check_alpha(args.alpha if args.alpha is not None else file_options.get("alpha", DEFAULT_ALPHA))
    extra = {k: v for k, v in file_options.items() if k not in ("resolution", "alpha")}
    if args.element:
        extra["element"] = args.element
    if args.triangulation:
        extra["triangulation"] = args.triangulation
    if args.smooth:
        extra["smooth"] = False if args.smooth == "none" else args.smooth
    if args.variation is not None:
        extra["variation"] = _check_variation(args.variation)
    if args.max_level is not None:
        extra["max_level"] = _check_int("--max-level", args.max_level, resolution, MAX_LEVEL_MAX)
    if args.past_depth is not None:
        extra["past_depth"] = _check_int("--past-depth", args.past_depth, 0, PAST_DEPTH_MAX)
    bar = ProgressBar(stderr, enabled=not args.quiet)
    try:
        result = mesh_model(model, resolution, alpha, progress=bar, **extra)
    except TypeError as exc:
        raise BadInput(f"{args.model}: mesh_options: {exc}") from exc
    except BadInput:
        raise
    except HetcadError as exc:  # name the model it happened to (e.g. a bad value in its mesh_options)
        raise BadInput(f"{args.model}: {exc}") from exc
    finally:
        bar.close()
    t = time.perf_counter()
    materials = getattr(model, "materials", None)
    for out in outputs:
        suffix = out.suffix.lower()
        extra_args: dict[str, Any] = {}
        if suffix in (".step", ".stp"):
            extra_args = {"model": model}
        elif suffix == ".inp":
            extra_args = dict(loaded.deck_options)
        hio.write(result.mesh, out, materials=materials, analysis=analysis, **extra_args)
    if args.plot:
        from hetcad.plots import plot_result

        plot_result(result, model, args.plot)
    t_export = time.perf_counter() - t
    seconds = dict(result.seconds)
    seconds["model"] = t_model
    seconds["export"] = t_export
    seconds["total"] = time.perf_counter() - t0
    from meshing.variation import with_variation

    # the report's max_element_variation is measured on what alpha bounded (--variation)
    report = build_report(result, with_variation(model, result.variation), seconds)
    if args.report:
        from hetcad.io._atomic import atomic_open

        with atomic_open(args.report) as fh:
            fh.write(json.dumps(report, indent=2, sort_keys=True) + "\n")
    if not args.quiet:
        stdout.write(
            f"{Path(args.model).name}: {report['n_elements']} elements, {report['n_nodes']} nodes, "
            f"min angle {report['min_angle_deg']:.1f} deg, max variation "
            f"{report['max_element_variation']:.3g} (alpha {alpha:g}), "
            f"{report['seconds']['total']:.2f} s"
            + (f" -> {', '.join(str(o) for o in outputs)}" if outputs else "")
            + "\n"
        )
    return EXIT_OK


def _cmd_info(args: argparse.Namespace, stderr: TextIO, stdout: TextIO) -> int:
    loaded = load_model_file(args.model)
    stdout.write(loaded.model.summary().rstrip("\n") + "\n")
    if loaded.mesh_options:
        stdout.write(f"mesh options: {json.dumps(loaded.mesh_options, sort_keys=True)}\n")
    if loaded.deck_options:
        stdout.write(f"deck options: {json.dumps(loaded.deck_options, sort_keys=True)}\n")
    if loaded.analysis is not None:
        stdout.write(f"analysis: {loaded.analysis}\n")
    return EXIT_OK


def _cmd_export_step(args: argparse.Namespace, stderr: TextIO, stdout: TextIO) -> int:
    from hetcad import io as hio

    (out,) = _check_outputs([args.output], [".step", ".stp"])
    hio.write(load_model_file(args.model).model, out)
    if not args.quiet:
        stdout.write(f"wrote {out} and its sidecar {out}.json\n")
    return EXIT_OK


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line (through BadInput) instead of usage + exit."""

    def error(self, message: str) -> Any:  # type: ignore[override]
        raise BadInput(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="hetcad",
        description="Adaptive FEA meshes of 2D heterogeneous objects with the material quadtree "
        "(Chiu, Kou & Tan 2011): meshes that follow both the geometry and the material composition.",
        epilog="MODEL is a Python file that defines `model` (and may define `analysis` and "
        "`mesh_options`), or a .step file with its JSON sidecar (data only: loading it runs no code). "
        "Exit codes: 0 done, 2 bad input, 1 internal error.",
    )
    parser.add_argument("--version", action="version", version=f"hetcad {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("mesh", help="mesh a model and write the mesh in the formats the -o extensions name",
                       description="Mesh MODEL and write each OUT in the format its extension names.")
    p.add_argument("model", metavar="MODEL")
    p.add_argument("-o", "--output", action="append", metavar="OUT",
                   help="output file (.inp CalculiX/Abaqus deck, .msh Gmsh 4.1, .vtu VTK, .step STEP + "
                   "sidecar); repeat for several")
    p.add_argument("--resolution", metavar="L", default=None,
                   help="quadtree resolution: material boundaries are refined to level L (1..16)")
    p.add_argument("--alpha", metavar="A", default=None,
                   help="material composition variation threshold: no element varies by more (> 0)")
    p.add_argument("--variation", metavar="V", default=None,
                   help="what alpha bounds: 'composition' (the paper, default), 'log-properties' (the "
                   "logarithms of the mixed E and conductivity: no element's properties vary by more than "
                   "a factor exp(alpha)) or 'log:NAME,NAME' (chosen material properties)")
    p.add_argument("--element", choices=["triangle", "triangle6", "quad"], default=None,
                   help="element type: 3-node triangles (default), 6-node triangles, quad-dominant")
    p.add_argument("--triangulation", choices=["templates", "delaunay"], default=None,
                   help="templates (default, the paper's: template triangles in the Homo quadrants) or "
                   "delaunay (one quality Delaunay triangulation refined by alpha: fewer elements)")
    p.add_argument("--smooth", choices=["full", "poorest", "none"], default=None,
                   help="smoothing scope: full (the templates' default: every node of the quality zone, with "
                   "edge flips), poorest (the delaunay mode's default: only the nodes of the elements below "
                   "the quality bound; much faster, a lower mean angle) or none")
    p.add_argument("--max-level", metavar="M", default=None,
                   help="depth limit of the refinement by alpha: no quadrant is split past level M "
                   f"(resolution..{MAX_LEVEL_MAX}; default resolution + 4, at most {MAX_LEVEL_MAX})")
    p.add_argument("--past-depth", metavar="N", default=None,
                   help="how many levels past the depth limit the elements that it left above alpha are "
                   f"refined by alpha (0..{PAST_DEPTH_MAX}; default {PAST_DEPTH_DEFAULT}; 0: stop at the limit)")
    p.add_argument("--report", metavar="R.json", help="write a JSON report (counts, quality, timings)")
    p.add_argument("--plot", metavar="P.png",
                   help="write a picture: quadtree by type, mesh coloured by composition, quality histogram")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary line")
    p.set_defaults(func=_cmd_mesh)

    p = sub.add_parser("info", help="materials, regions, named edges, bounding box, areas of a model",
                       description="Print a summary of MODEL.")
    p.add_argument("model", metavar="MODEL")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("export-step", help="write the geometry as STEP with its material sidecar",
                       description="Write MODEL's regions as a STEP file plus a JSON sidecar that rebuilds "
                       "the model without running code.")
    p.add_argument("model", metavar="MODEL")
    p.add_argument("-o", "--output", required=True, metavar="PART.step")
    p.add_argument("--quiet", action="store_true", help="no summary line")
    p.set_defaults(func=_cmd_export_step)
    return parser


def _version() -> str:
    from hetcad import __version__

    return __version__


def main(argv: Sequence[str] | None = None, *, stdout: TextIO | None = None,
         stderr: TextIO | None = None) -> int:
    """Run the CLI; returns the exit code (0 done, 2 bad input, 1 internal error)."""
    stdout = stdout or sys.stdout
    stderr = stderr or sys.stderr
    parser = build_parser()
    import contextlib

    try:
        with contextlib.redirect_stdout(stdout):  # --help / --version go to the caller's stream
            args = parser.parse_args(list(argv) if argv is not None else None)
    except SystemExit as exc:  # argparse: --help / --version
        return int(exc.code or 0)
    except BadInput as exc:
        stderr.write(f"hetcad: error: {_one_line(exc)}\n")
        return EXIT_BAD_INPUT
    if not getattr(args, "command", None):
        parser.print_help(stdout)
        return EXIT_BAD_INPUT
    try:
        return int(args.func(args, stderr, stdout))
    except HetcadError as exc:
        stderr.write(f"hetcad: error: {_one_line(exc)}\n")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        stderr.write("hetcad: interrupted\n")
        return EXIT_INTERNAL
    except Exception as exc:  # a bug of ours: one line, exit 1 (HETCAD_DEBUG=1 shows the traceback)
        if os.environ.get("HETCAD_DEBUG"):
            raise
        stderr.write(f"hetcad: internal error: {type(exc).__name__}: {_one_line(exc)} "
                     "(set HETCAD_DEBUG=1 for a traceback)\n")
        return EXIT_INTERNAL


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
