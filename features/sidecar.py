"""The JSON sidecar of a STEP file: the material data that STEP cannot hold, as pure data.

File naming: the sidecar of ``PART.step`` is ``PART.step.json`` (the STEP file's full name plus
``.json``), in the same directory. The sidecar names its STEP file (``step_file``, a plain file name in the
same directory: no directory part, no ``..``) and holds its SHA-256, so a pair that does not belong
together is refused.

Schema, version 1 (every key required, no other key allowed)::

    {
      "format": "hetcad-sidecar", "version": 1,
      "name": "<model name>",
      "units": "mm",                       # STEP coordinates are model units written as millimetres
      "step_file": "PART.step", "step_sha256": "<64 hex digits>",
      "materials": [Material.to_dict(), ...],                      # the composition axes, in order
      "regions": [{"name": str, "index": i, "function": MaterialFunction.to_dict(),
                   "sample_point": [x, y]}, ...],                   # a point inside region i's face
      "named_edges": [{"name": str, "curves": [[[x, y], ...], ...]}, ...],  # points on each curve
      "tolerances": {"size": .., "rel_merge": .., "rel_geometry": .., "rel_distance": .., "rel_area": ..}
    }

Reading is defensive, because a sidecar is user data that may be hostile. It is parsed with :mod:`json`
only (no eval, exec, pickle or imports of anything the file names); then, before any object is built,
every value is checked: the file size, nesting depth, list lengths, total number of values and string
lengths are capped (see the ``MAX_*`` constants); numbers must be finite with magnitude <= 1e300
(``NaN``/``Infinity`` tokens and overflowing literals are refused); keys must be plain identifiers, and
keys that ask for code (``callable``, ``python``, ``__class__`` ...) are refused; duplicate keys are
refused. Every failure is a :class:`~hetcad.errors.LoadError` that names the file and the JSON path of the
problem, e.g. ``part.step.json: regions[2].function.law.name: unknown law 'foo'``.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Any, Iterator, Sequence

import numpy as np
from numpy.typing import NDArray

from hetcad.errors import LoadError, ModelError
from hetcad.tolerances import Tolerances

__all__ = [
    "SIDECAR_FORMAT",
    "SIDECAR_VERSION",
    "SIDECAR_SUFFIX",
    "RegionRecord",
    "EdgeRecord",
    "Sidecar",
    "sidecar_path_for",
    "check_step_file_name",
    "dump_sidecar",
    "parse_sidecar",
    "MAX_BYTES",
    "MAX_DEPTH",
    "MAX_LIST",
    "MAX_VALUES",
    "MAX_STRING",
    "MAX_ABS",
]

SIDECAR_FORMAT = "hetcad-sidecar"
SIDECAR_VERSION = 1
SIDECAR_SUFFIX = ".json"
"""Appended to the STEP file's name: ``part.step`` -> ``part.step.json``."""

MAX_BYTES = 64 * 1024 * 1024
"""Largest sidecar file accepted (bytes)."""
MAX_DEPTH = 24
"""Deepest nesting of lists/objects accepted."""
MAX_LIST = 200_000
"""Longest list accepted (e.g. the polyline of a curved material source)."""
MAX_VALUES = 4_000_000
"""Most JSON values (numbers, strings, lists, objects) in one file."""
MAX_STRING = 4096
"""Longest string accepted (characters)."""
MAX_ABS = 1e300
"""Largest magnitude of a number."""
MAX_MATERIALS = 64
MAX_REGIONS = 100_000
MAX_EDGE_SAMPLES = 64
"""Most sample points stored per named curve."""

_KEY = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,63}$")
_CODE_KEYS = frozenset(
    {
        "callable", "python", "code", "eval", "exec", "lambda", "pickle", "module", "import", "imports",
        "class", "function_code", "source_code", "script", "expression", "expr", "bytecode", "marshal",
        "dill", "cloudpickle", "py", "func", "fn",
    }
)
_HEX64 = re.compile(r"^[0-9a-f]{64}$")
_TOP_KEYS = (
    "format", "version", "name", "units", "step_file", "step_sha256", "materials", "regions",
    "named_edges", "tolerances",
)
_UNITS = ("mm",)


@dataclass(frozen=True)
class RegionRecord:
    """One region of the sidecar: name, index, material function, a point inside its face ``(2,)``."""

    name: str
    index: int
    function: Any  # features.functions.MaterialFunction
    sample_point: tuple[float, float]


@dataclass(frozen=True)
class EdgeRecord:
    """A named edge: for each of its curves, ``(s, 2)`` points lying on the curve (not at its ends)."""

    name: str
    curves: tuple[NDArray[np.float64], ...]


@dataclass(frozen=True)
class Sidecar:
    """The content of a sidecar file (see the module docstring for the schema)."""

    name: str
    units: str
    step_file: str
    step_sha256: str
    materials: tuple[Any, ...]  # features.materials.Material
    regions: tuple[RegionRecord, ...]
    named_edges: tuple[EdgeRecord, ...]
    tolerances: Tolerances


def sidecar_path_for(step_path: str) -> str:
    """The sidecar's path for a STEP file path (``part.step`` -> ``part.step.json``)."""
    return str(step_path) + SIDECAR_SUFFIX


def check_step_file_name(name: Any) -> str | None:
    """The reason why ``name`` is not an acceptable STEP file name in a sidecar, or None if it is.

    Accepted: a plain file name (no directory part, no ``..``, no drive, no control characters) ending
    in ``.step`` or ``.stp`` (any case).
    """
    if not isinstance(name, str):
        return f"must be a string, got {type(name).__name__}"
    if not name or len(name) > 255:
        return "must be a file name of 1 to 255 characters"
    if any(ch in name for ch in "/\\:") or name in (".", "..") or name.startswith(".."):
        return f"{name!r} is not a plain file name in the sidecar's directory (no directories, no '..')"
    if any(ord(ch) < 32 or ord(ch) == 127 for ch in name):
        return f"{name!r} contains control characters"
    if not name.lower().endswith((".step", ".stp")):
        return f"{name!r} must end in .step or .stp"
    return None


# ----------------------------------------------------------------------------------------------- writing
def dump_sidecar(sidecar: Sidecar) -> str:
    """The sidecar as JSON text: keys sorted, floats in shortest round-trip form (reproducible)."""
    doc = {
        "format": SIDECAR_FORMAT,
        "version": SIDECAR_VERSION,
        "name": sidecar.name,
        "units": sidecar.units,
        "step_file": sidecar.step_file,
        "step_sha256": sidecar.step_sha256,
        "materials": [m.to_dict() for m in sidecar.materials],
        "regions": [
            {
                "name": r.name,
                "index": int(r.index),
                "function": r.function.to_dict(),
                "sample_point": [float(r.sample_point[0]), float(r.sample_point[1])],
            }
            for r in sidecar.regions
        ],
        "named_edges": [
            {"name": e.name, "curves": [np.asarray(c, dtype=float).tolist() for c in e.curves]}
            for e in sidecar.named_edges
        ],
        "tolerances": {
            "size": sidecar.tolerances.size,
            "rel_merge": sidecar.tolerances.rel_merge,
            "rel_geometry": sidecar.tolerances.rel_geometry,
            "rel_distance": sidecar.tolerances.rel_distance,
            "rel_area": sidecar.tolerances.rel_area,
        },
    }
    try:
        text = json.dumps(doc, sort_keys=True, indent=1, allow_nan=False, ensure_ascii=True)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"sidecar: the model holds data that JSON cannot store: {exc}") from exc
    # the writer's own output must pass the reader's checks (caps, keys): refuse to write what we can't read
    try:
        _Checker("sidecar").check(json.loads(text), "")
    except LoadError as exc:
        raise ModelError(f"the model does not fit in a sidecar: {exc}") from None
    # one line per point instead of one line per coordinate (same JSON value)
    num = r"-?[0-9][0-9.eE+-]*"
    text = re.sub(rf"\[\s*({num}),\s*({num})\s*\]", r"[\1, \2]", text)
    text = re.sub(rf"\[\s*({num}),\s*({num}),\s*({num})\s*\]", r"[\1, \2, \3]", text)
    return text + "\n"


# ----------------------------------------------------------------------------------------------- reading
class _BadNumber:
    """Placeholder for a numeric literal that does not fit (reported with its JSON path)."""

    def __init__(self, text: str) -> None:
        self.text = text


class _Obj(dict):  # type: ignore[type-arg]
    """A JSON object that remembers its duplicate keys."""

    duplicates: tuple[str, ...] = ()


def _pairs(pairs: list[tuple[str, Any]]) -> _Obj:
    obj = _Obj()
    dups = []
    for k, v in pairs:
        if k in obj:
            dups.append(k)
        obj[k] = v
    obj.duplicates = tuple(dups)
    return obj


def _parse_float(text: str) -> Any:
    if len(text) > 64:
        return _BadNumber(text[:40] + "...")
    v = float(text)
    if not math.isfinite(v) or abs(v) > MAX_ABS:
        return _BadNumber(text)
    return v


def _parse_int(text: str) -> Any:
    if len(text.lstrip("-")) > 18:
        return _BadNumber(text[:40] + ("..." if len(text) > 40 else ""))
    return int(text)


def _parse_constant(text: str) -> Any:
    return _BadNumber(text)  # NaN, Infinity, -Infinity


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


class _Checker:
    """Walks a parsed document and refuses anything outside the caps (see the module docstring)."""

    def __init__(self, where: str) -> None:
        self.where = where
        self.count = 0

    def fail(self, path: str, msg: str) -> LoadError:
        return LoadError(f"{self.where}: {path or '(top level)'}: {msg}")

    def check(self, value: Any, path: str, depth: int = 0) -> None:
        self.count += 1
        if self.count > MAX_VALUES:
            raise self.fail(path, f"too many values (more than {MAX_VALUES})")
        if depth > MAX_DEPTH:
            raise self.fail(path, f"nested deeper than {MAX_DEPTH} levels")
        if isinstance(value, _BadNumber):
            raise self.fail(path, f"number {value.text} is not finite or larger than {MAX_ABS:g} in magnitude")
        if isinstance(value, bool) or value is None:
            return
        if isinstance(value, float):
            if not math.isfinite(value) or abs(value) > MAX_ABS:
                raise self.fail(path, f"number {value!r} is not finite or larger than {MAX_ABS:g}")
            return
        if isinstance(value, int):
            if abs(value) > 10**18:
                raise self.fail(path, f"integer {value} is too large")
            return
        if isinstance(value, str):
            if len(value) > MAX_STRING:
                raise self.fail(path, f"string of {len(value)} characters (at most {MAX_STRING})")
            return
        if isinstance(value, list):
            if len(value) > MAX_LIST:
                raise self.fail(path, f"list of {len(value)} items (at most {MAX_LIST})")
            for i, v in enumerate(value):
                self.check(v, _join(path, i), depth + 1)
            return
        if isinstance(value, dict):
            dups = getattr(value, "duplicates", ())
            if dups:
                raise self.fail(path, f"duplicate key {dups[0]!r}")
            if len(value) > 256:
                raise self.fail(path, f"object with {len(value)} keys (at most 256)")
            for k, v in value.items():
                kp = _join(path, k) if isinstance(k, str) and _KEY.match(k) else f"{path}[{k!r}]"
                if not isinstance(k, str) or not _KEY.match(k):
                    raise self.fail(kp, f"key {k!r} is not a plain identifier (keys like '__class__' are refused)")
                if k.lower() in _CODE_KEYS:
                    raise self.fail(kp, f"key {k!r} asks for code; a sidecar holds data only")
                self.check(v, kp, depth + 1)
            return
        raise self.fail(path, f"unexpected value of type {type(value).__name__}")


def _loads(data: str | bytes, where: str) -> Any:
    if isinstance(data, bytes):
        if len(data) > MAX_BYTES:
            raise LoadError(f"{where}: file of {len(data)} bytes is larger than {MAX_BYTES}")
        try:
            data = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise LoadError(f"{where}: not UTF-8 text (byte {exc.start})") from None
    if len(data) > MAX_BYTES:
        raise LoadError(f"{where}: file larger than {MAX_BYTES} bytes")
    # json's C scanner guards its recursion (RecursionError below); the checker caps the depth
    try:
        return json.loads(
            data,
            object_pairs_hook=_pairs,
            parse_float=_parse_float,
            parse_int=_parse_int,
            parse_constant=_parse_constant,
        )
    except json.JSONDecodeError as exc:
        raise LoadError(
            f"{where}: not valid JSON (truncated or corrupt): {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from None
    except RecursionError:
        raise LoadError(f"{where}: not valid JSON: nested too deeply (at most {MAX_DEPTH} levels)") from None
    except ValueError as exc:
        raise LoadError(f"{where}: not valid JSON: {exc}") from None


def _expect(ck: _Checker, d: Any, path: str, keys: Sequence[str]) -> dict[str, Any]:
    if not isinstance(d, dict):
        raise ck.fail(path, f"expected an object, got {_kind(d)}")
    unknown = [k for k in d if k not in keys]
    if unknown:
        raise ck.fail(_join(path, unknown[0]), f"unknown key {unknown[0]!r} (allowed: {', '.join(keys)})")
    missing = [k for k in keys if k not in d]
    if missing:
        raise ck.fail(path, f"missing key {missing[0]!r}")
    return d


def _kind(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, (int, float)):
        return "a number"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, list):
        return "a list"
    if isinstance(v, dict):
        return "an object"
    return type(v).__name__


def _str(ck: _Checker, v: Any, path: str, *, nonempty: bool = True) -> str:
    if not isinstance(v, str):
        raise ck.fail(path, f"expected a string, got {_kind(v)}")
    if nonempty and not v:
        raise ck.fail(path, "must not be empty")
    return v


def _int(ck: _Checker, v: Any, path: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ck.fail(path, f"expected an integer, got {_kind(v)}")
    return v


def _num(ck: _Checker, v: Any, path: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ck.fail(path, f"expected a number, got {_kind(v)}")
    return float(v)


def _list(ck: _Checker, v: Any, path: str, lo: int, hi: int) -> list[Any]:
    if not isinstance(v, list):
        raise ck.fail(path, f"expected a list, got {_kind(v)}")
    if not lo <= len(v) <= hi:
        raise ck.fail(path, f"list of {len(v)} items (expected {lo} to {hi})")
    return v


def _point(ck: _Checker, v: Any, path: str) -> tuple[float, float]:
    pts = _list(ck, v, path, 2, 2)
    return (_num(ck, pts[0], _join(path, 0)), _num(ck, pts[1], _join(path, 1)))


def _law_dicts(d: Any, path: str) -> Iterator[tuple[str, Any]]:
    """The law dictionaries (objects whose ``law`` key is a string) inside ``d``, innermost first."""
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _law_dicts(v, _join(path, k))
        if isinstance(d.get("law"), str):
            yield path, d
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _law_dicts(v, _join(path, i))


def _function(ck: _Checker, d: Any, path: str, n_materials: int) -> Any:
    from features.functions import function_from_dict

    if not isinstance(d, dict):
        raise ck.fail(path, f"expected an object, got {_kind(d)}")
    try:
        fn = function_from_dict(d)
    except ModelError as exc:
        # find the innermost law that fails on its own, to report its JSON path
        try:
            from features.laws import law_from_dict
        except ImportError:  # pragma: no cover
            law_from_dict = None
        if law_from_dict is not None:
            for sub, law in _law_dicts(d, path):
                try:
                    law_from_dict(law)
                except ModelError as lexc:
                    raise ck.fail(_join(sub, "law"), str(lexc)) from None
                except Exception as lexc:  # noqa: BLE001 - any failure of a law is the user's data
                    raise ck.fail(sub, f"bad law: {type(lexc).__name__}: {lexc}") from None
        raise ck.fail(path, str(exc)) from None
    except (TypeError, ValueError, KeyError, IndexError, AttributeError) as exc:
        raise ck.fail(path, f"bad material function: {type(exc).__name__}: {exc}") from None
    k = getattr(fn, "n_materials", None)
    if k != n_materials:
        raise ck.fail(path, f"the function has {k} materials, the sidecar lists {n_materials}")
    return fn


def parse_sidecar(data: str | bytes, where: str) -> Sidecar:
    """Parse and validate a sidecar's text; ``where`` (the file name) prefixes every error message.

    Raises LoadError naming ``where`` and the JSON path of the first problem.
    """
    from features.materials import Material

    doc = _loads(data, where)
    ck = _Checker(where)
    ck.check(doc, "")
    top = _expect(ck, doc, "", _TOP_KEYS)
    if top["format"] != SIDECAR_FORMAT:
        raise ck.fail("format", f"expected {SIDECAR_FORMAT!r}, got {top['format']!r}")
    version = _int(ck, top["version"], "version")
    if version != SIDECAR_VERSION:
        raise ck.fail("version", f"unsupported version {version} (this hetcad reads version {SIDECAR_VERSION})")
    name = _str(ck, top["name"], "name")
    units = _str(ck, top["units"], "units")
    if units not in _UNITS:
        raise ck.fail("units", f"unknown units {units!r} (known: {', '.join(_UNITS)})")
    step_file = top["step_file"]
    reason = check_step_file_name(step_file)
    if reason:
        raise ck.fail("step_file", reason)
    sha = _str(ck, top["step_sha256"], "step_sha256")
    if not _HEX64.match(sha):
        raise ck.fail("step_sha256", "expected 64 lower-case hexadecimal digits")

    materials = []
    for i, m in enumerate(_list(ck, top["materials"], "materials", 1, MAX_MATERIALS)):
        p = _join("materials", i)
        if not isinstance(m, dict):
            raise ck.fail(p, f"expected an object, got {_kind(m)}")
        try:
            materials.append(Material.from_dict(m))
        except ModelError as exc:
            raise ck.fail(p, str(exc)) from None
        except (TypeError, ValueError) as exc:
            raise ck.fail(p, f"bad material: {exc}") from None
    mnames = [m.name for m in materials]
    if len(set(mnames)) != len(mnames):
        raise ck.fail("materials", f"duplicate material names in {mnames}")

    regions = []
    for i, r in enumerate(_list(ck, top["regions"], "regions", 1, MAX_REGIONS)):
        p = _join("regions", i)
        r = _expect(ck, r, p, ("name", "index", "function", "sample_point"))
        rname = _str(ck, r["name"], _join(p, "name"))
        idx = _int(ck, r["index"], _join(p, "index"))
        if idx != i:
            raise ck.fail(_join(p, "index"), f"region index {idx} out of order (expected {i})")
        fn = _function(ck, r["function"], _join(p, "function"), len(materials))
        pt = _point(ck, r["sample_point"], _join(p, "sample_point"))
        regions.append(RegionRecord(rname, idx, fn, pt))

    edges = []
    seen: set[str] = set()
    for i, e in enumerate(_list(ck, top["named_edges"], "named_edges", 0, MAX_LIST)):
        p = _join("named_edges", i)
        e = _expect(ck, e, p, ("name", "curves"))
        ename = _str(ck, e["name"], _join(p, "name"))
        if ename in seen:
            raise ck.fail(_join(p, "name"), f"edge name {ename!r} appears twice")
        seen.add(ename)
        curves = []
        for j, c in enumerate(_list(ck, e["curves"], _join(p, "curves"), 1, MAX_LIST)):
            cp = _join(_join(p, "curves"), j)
            pts = _list(ck, c, cp, 1, MAX_EDGE_SAMPLES)
            curves.append(np.array([_point(ck, q, _join(cp, k)) for k, q in enumerate(pts)], dtype=np.float64))
        edges.append(EdgeRecord(ename, tuple(curves)))

    t = _expect(ck, top["tolerances"], "tolerances", ("size", "rel_merge", "rel_geometry", "rel_distance", "rel_area"))
    tvals = {k: _num(ck, t[k], _join("tolerances", k)) for k in t}
    for k, v in tvals.items():
        if not v > 0.0:
            raise ck.fail(_join("tolerances", k), f"must be positive, got {v!r}")
        if k != "size" and v >= 1.0:
            raise ck.fail(_join("tolerances", k), f"a relative tolerance must be < 1, got {v!r}")
    tol = Tolerances(**tvals)

    return Sidecar(
        name=name,
        units=units,
        step_file=step_file,
        step_sha256=sha,
        materials=tuple(materials),
        regions=tuple(regions),
        named_edges=tuple(edges),
        tolerances=tol,
    )
