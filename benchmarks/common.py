"""Shared pieces of the benchmarks: machine facts, measuring time and memory, loading the example
models, turning foreign triangulations (Gmsh) into hetcad :class:`~meshing.mesh.Mesh` objects, the
guarantee check used for every mesher, FEA error measures, and editing our sections of RESULTS.md.

Memory is measured two ways, and the tables say which is which:

* ``tracemalloc`` peak: Python-level allocations (numpy arrays included) during the measured call. It does
  not see memory allocated by C/C++ libraries outside Python's allocator (OCCT, Gmsh).
* ``max RSS delta``: the process's peak resident set size during the call minus the resident set size
  just before it. The peak is reset before the call by writing ``5`` to ``/proc/self/clear_refs``
  (Linux), so each figure is the peak of that call alone; it includes C/C++ memory.
"""

from __future__ import annotations

import contextlib
import importlib.util
import math
import os
import platform
import re
import sys
import time
import tracemalloc
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
RESULTS = Path(__file__).resolve().parent / "RESULTS.md"

__all__ = [
    "ROOT", "EXAMPLES", "RESULTS", "machine_info", "machine_markdown", "Measured", "measure",
    "load_example", "mesh_from_triangles", "boundary_edge_lengths", "guarantee", "Guarantee",
    "min_angles", "quality_figures", "replace_sections", "fit_exponent", "table",
]


# ---------------------------------------------------------------------------------------------------
# the machine
# ---------------------------------------------------------------------------------------------------
def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _mem_total_gib() -> float:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return int(line.split()[1]) / 1024**2
    except OSError:
        pass
    return float("nan")


def machine_info() -> dict[str, str]:
    """Facts about this machine and the software versions (strings, for the RESULTS tables)."""
    import numpy
    import OCP

    info = {
        "nproc": str(os.cpu_count()),
        "memory": f"{_mem_total_gib():.1f} GiB",
        "cpu": _cpu_model(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "OCP": getattr(OCP, "__version__", "?"),
    }
    try:
        import gmsh

        info["gmsh"] = gmsh.__version__
    except ImportError:  # pragma: no cover
        info["gmsh"] = "not installed"
    try:
        import scipy
        import shapely

        info["scipy"] = scipy.__version__
        info["shapely"] = shapely.__version__
    except ImportError:  # pragma: no cover
        pass
    return info


def machine_markdown() -> str:
    """The machine facts as a markdown bullet line."""
    i = machine_info()
    try:
        load = " Load average (1/5/15 min) when the report was written: " + " / ".join(
            f"{v:.1f}" for v in os.getloadavg()) + " (other processes share the CPUs when it exceeds 1)."
    except OSError:  # pragma: no cover
        load = ""
    return (f"Machine: {i['nproc']} CPUs ({i['cpu']}), {i['memory']} RAM; Python {i['python']}, "
            f"numpy {i['numpy']}, scipy {i.get('scipy', '?')}, shapely {i.get('shapely', '?')}, "
            f"OCP {i['OCP']}, gmsh {i['gmsh']}.{load}")


# ---------------------------------------------------------------------------------------------------
# measuring
# ---------------------------------------------------------------------------------------------------
def _status_kib(key: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _reset_peak_rss() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


@dataclass
class Measured:
    """What :func:`measure` recorded: ``seconds`` (wall, perf_counter), ``rss_delta_mib`` (peak RSS during
    the call minus RSS before it; None if /proc is unavailable), ``tracemalloc_mib`` (Python allocation
    peak; None unless asked for)."""

    seconds: float = 0.0
    rss_delta_mib: float | None = None
    tracemalloc_mib: float | None = None
    value: Any = None


@contextlib.contextmanager
def measure(trace: bool = False) -> Iterator[Measured]:
    """Measure the wall time and memory of the ``with`` body.

    ``trace=True`` also runs tracemalloc (which slows allocation-heavy Python code: do not report the
    time of a traced run as the time).
    """
    out = Measured()
    reset = _reset_peak_rss()
    rss0 = _status_kib("VmRSS")
    if trace:
        tracemalloc.start()
        tracemalloc.reset_peak()
    t0 = time.perf_counter()
    try:
        yield out
    finally:
        out.seconds = time.perf_counter() - t0
        if trace:
            _cur, peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
            out.tracemalloc_mib = peak / 2**20
        hwm = _status_kib("VmHWM")
        if reset and rss0 is not None and hwm is not None:
            out.rss_delta_mib = max(0, hwm - rss0) / 1024


# ---------------------------------------------------------------------------------------------------
# models
# ---------------------------------------------------------------------------------------------------
_EXAMPLE_CACHE: dict[str, Any] = {}


def load_example(name: str) -> Any:
    """Import ``examples/<name>.py`` (once per process) and return the module."""
    if name in _EXAMPLE_CACHE:
        return _EXAMPLE_CACHE[name]
    path = EXAMPLES / f"{name}.py"
    if not path.exists():
        raise FileNotFoundError(f"example {name!r} not found at {path}")
    spec = importlib.util.spec_from_file_location(f"hetcad_example_{name}", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    _EXAMPLE_CACHE[name] = mod
    return mod


# ---------------------------------------------------------------------------------------------------
# foreign triangulations -> hetcad Mesh
# ---------------------------------------------------------------------------------------------------
# degree-2 exact rule on a triangle: the three edge midpoints, equal weights
_MID_BARY = np.array([[0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.5, 0.0, 0.5]])


def mesh_from_triangles(
    model: Any,
    points: NDArray[np.float64],
    triangles: NDArray[np.int64],
    element_region: NDArray[np.int64] | None = None,
    *,
    info: dict[str, Any] | None = None,
) -> Any:
    """A hetcad :class:`~meshing.mesh.Mesh` from a plain triangulation of ``model``.

    ``points`` (n, 2), ``triangles`` (m, 3) (any orientation: made counter-clockwise here; unused points
    are dropped). ``element_region`` (m,) if known (e.g. from the Gmsh surface of each triangle), else
    the region of each triangle's centroid (``model.regions_of``). Compositions as hetcad's mesher
    defines them: nodes with the region of their first element, elements by a degree-2 quadrature with
    their own region. Node and edge sets for every named model edge: boundary edges of the mesh whose
    two nodes and midpoint lie on the named curve (within the discretisation's chord tolerance).
    """
    import shapely
    from meshing.mesh import ElementBlock, Mesh

    pts = np.asarray(points, dtype=np.float64)[:, :2]
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    used = np.unique(tri)
    if used.size != pts.shape[0]:
        remap = -np.ones(pts.shape[0], dtype=np.int64)
        remap[used] = np.arange(used.size)
        pts, tri = pts[used], remap[tri]
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    cw = cross < 0
    tri[cw] = tri[cw][:, [0, 2, 1]]
    if element_region is None:
        element_region = model.regions_of((a + b + c) / 3.0)
    reg = np.asarray(element_region, dtype=np.int64)
    if (reg < 0).any():
        # a centroid just outside a curved boundary (chord vs arc): take the region of the nearest vertex
        bad = np.flatnonzero(reg < 0)
        vr = model.regions_of(pts[tri[bad]].reshape(-1, 2)).reshape(-1, 3)
        reg[bad] = vr.max(axis=1)
    # node compositions: the region of the node's first element
    first = np.full(pts.shape[0], -1, dtype=np.int64)
    flat = tri.ravel()
    order = np.arange(flat.size)[::-1]
    first[flat[order]] = np.repeat(reg, 3)[order]
    node_comp = model.compositions(pts, first)
    q = np.einsum("qc,mcd->mqd", _MID_BARY, pts[tri])
    ec = model.compositions(q.reshape(-1, 2), np.repeat(reg, 3)).reshape(len(tri), 3, -1).mean(axis=1)

    node_sets: dict[str, NDArray[np.int64]] = {}
    edge_sets: dict[str, NDArray[np.int64]] = {}
    size = max(model.bounds[2] - model.bounds[0], model.bounds[3] - model.bounds[1])
    ct = 1e-6 * size
    disc = model.discretise(ct, size / 16.0)
    names: dict[str, list[Any]] = {}
    for cv in disc.curves:
        for nm in cv.names:
            names.setdefault(nm, []).append(shapely.LineString(cv.points))
    if names:
        # boundary edges of the mesh (used by one element), with (element, local edge)
        e = np.vstack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
        owner = np.column_stack([np.tile(np.arange(len(tri)), 3), np.repeat(np.arange(3), len(tri))])
        key = np.sort(e, axis=1)
        _u, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        once = cnt[inv.ravel()] == 1
        be, bo = e[once], owner[once]
        tol = 10 * ct + 1e-9 * size
        for nm in sorted(names):
            geom = shapely.union_all(names[nm])
            on_node = shapely.dwithin(geom, shapely.points(pts), tol)
            mid = 0.5 * (pts[be[:, 0]] + pts[be[:, 1]])
            on_edge = on_node[be[:, 0]] & on_node[be[:, 1]] & shapely.dwithin(geom, shapely.points(mid), tol)
            edge_sets[nm] = bo[on_edge]
            node_sets[nm] = np.unique(be[on_edge].ravel()) if on_edge.any() else np.flatnonzero(on_node)
    return Mesh(points=pts, blocks=(ElementBlock("triangle", tri),), element_region=reg,
                node_composition=node_comp, element_composition=ec,
                region_names=tuple(model.region_names), material_names=tuple(model.material_names),
                node_sets=node_sets, edge_sets=edge_sets, info=dict(info or {}))


# ---------------------------------------------------------------------------------------------------
# the guarantee, quality
# ---------------------------------------------------------------------------------------------------
def _corner_edges(mesh: Any) -> NDArray[np.int64]:
    out = []
    for b in mesh.blocks:
        c = b.corners
        k = c.shape[1]
        out += [c[:, [j, (j + 1) % k]] for j in range(k)]
    return np.vstack(out)


def boundary_edge_lengths(mesh: Any) -> NDArray[np.float64]:
    """``(b,)`` lengths of the mesh's boundary edges (corner-to-corner edges used by one element: the
    object's outer boundary and holes; interfaces between regions are interior edges here)."""
    e = _corner_edges(mesh)
    key = np.sort(e, axis=1)
    _u, idx, cnt = np.unique(key, axis=0, return_index=True, return_counts=True)
    be = key[idx[cnt == 1]]
    return np.linalg.norm(mesh.points[be[:, 1]] - mesh.points[be[:, 0]], axis=1)


def interface_edge_lengths(mesh: Any) -> NDArray[np.float64]:
    """``(i,)`` lengths of the edges between elements of two different regions."""
    e, owner = [], []
    off = 0
    for b in mesh.blocks:
        c = b.corners
        k = c.shape[1]
        for j in range(k):
            e.append(c[:, [j, (j + 1) % k]])
            owner.append(off + np.arange(b.n_elements))
        off += b.n_elements
    e = np.vstack(e)
    own = np.concatenate(owner)
    key = np.sort(e, axis=1)
    _u, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    twice = np.flatnonzero(cnt[inv] == 2)
    order = twice[np.argsort(inv[twice], kind="stable")].reshape(-1, 2)
    r = mesh.element_region[own[order]]
    diff = order[r[:, 0] != r[:, 1], 0]
    return np.linalg.norm(mesh.points[e[diff, 1]] - mesh.points[e[diff, 0]], axis=1)


def boundary_deviation(mesh: Any, model: Any, rel_chord: float = 1e-6) -> float:
    """Largest distance from the midpoint of a material-boundary edge of ``mesh`` (outer boundary, holes,
    interfaces: the edges :func:`boundary_edge_lengths` and :func:`interface_edge_lengths` measure) to the
    model's boundary curves, discretised with chord error ``rel_chord`` x the model size (shapely). The
    same measure for every mesher: how far its boundary chords cut across the true curves."""
    import shapely

    size = float(model.tolerances.size)
    disc = model.discretise(rel_chord * size, math.inf)
    ref = shapely.multilinestrings([shapely.linestrings(c.points) for c in disc.curves if len(c.points) >= 2])
    e = _corner_edges(mesh)
    key = np.sort(e, axis=1)
    _u, idx, inv, cnt = np.unique(key, axis=0, return_index=True, return_inverse=True, return_counts=True)
    bnd = key[idx[cnt == 1]]
    # interface edges: used twice, by elements of two regions
    own = np.concatenate([np.arange(b.n_elements) + sum(bb.n_elements for bb in mesh.blocks[:k])
                          for k, b in enumerate(mesh.blocks) for _ in range(b.corners.shape[1])])
    inv = inv.ravel()
    twice = np.flatnonzero(cnt[inv] == 2)
    pair = twice[np.argsort(inv[twice], kind="stable")].reshape(-1, 2)
    r = mesh.element_region[own[pair]]
    itf = key[pair[r[:, 0] != r[:, 1], 0]]
    E = np.vstack([bnd, itf])
    if len(E) == 0:
        return 0.0
    mid = 0.5 * (mesh.points[E[:, 0]] + mesh.points[E[:, 1]])
    return float(shapely.distance(shapely.points(mid), ref).max())


@dataclass
class Guarantee:
    """The guarantee of the material quadtree, as checked on any mesh: every element's composition
    variation (meshing.verify.element_variation, the same measure for all meshers) <= alpha and no
    material-boundary edge (outer boundary, holes and interfaces) longer than ``h_boundary``."""

    max_variation: float
    max_boundary_edge: float
    alpha: float
    h_boundary: float
    seconds: float = 0.0

    @property
    def variation_ok(self) -> bool:
        return self.max_variation <= self.alpha * (1 + 1e-9) + 1e-12

    @property
    def boundary_ok(self) -> bool:
        return self.max_boundary_edge <= self.h_boundary * (1 + 1e-6)

    @property
    def ok(self) -> bool:
        return self.variation_ok and self.boundary_ok


def guarantee(mesh: Any, model: Any, alpha: float, h_boundary: float) -> Guarantee:
    """Check :class:`Guarantee` on ``mesh``."""
    from meshing.verify import element_variation

    t = time.perf_counter()
    var = element_variation(mesh, model)
    lb = np.concatenate([boundary_edge_lengths(mesh), interface_edge_lengths(mesh)])
    return Guarantee(float(var.max()) if var.size else 0.0, float(lb.max()) if lb.size else 0.0,
                     alpha, h_boundary, time.perf_counter() - t)


def min_angles(mesh: Any) -> NDArray[np.float64]:
    """``(m,)`` smallest interior angle (degrees) of each element's corner polygon."""
    out = []
    for b in mesh.blocks:
        c = mesh.points[b.corners]
        k = c.shape[1]
        ang = []
        for j in range(k):
            u = c[:, (j + 1) % k] - c[:, j]
            v = c[:, (j - 1) % k] - c[:, j]
            cosv = np.einsum("ij,ij->i", u, v) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
            ang.append(np.degrees(np.arccos(np.clip(cosv, -1.0, 1.0))))
        out.append(np.min(ang, axis=0))
    return np.concatenate(out)


def quality_figures(mesh: Any) -> dict[str, Any]:
    """``min_angle`` (degrees, smallest over all elements), ``p01_min_angle`` (1st percentile of the
    elements' minimum angles), ``mean_min_angle`` (their mean) and ``source``: meshing.quality's summary when it is importable (H4), else
    :func:`min_angles` here (the same definition)."""
    try:
        from meshing.quality import quality_summary

        q = quality_summary(mesh)
        ma = q["min_angle"]
        return {"min_angle": float(ma["min"]), "p01_min_angle": float(ma["p01"]),
                "mean_min_angle": float(ma["mean"]), "source": "meshing.quality"}
    except ImportError:
        a = min_angles(mesh)
        return {"min_angle": float(a.min()), "p01_min_angle": float(np.percentile(a, 1)),
                "mean_min_angle": float(a.mean()), "source": "benchmarks.common"}


# ---------------------------------------------------------------------------------------------------
# reporting
# ---------------------------------------------------------------------------------------------------
def fit_exponent(x: Sequence[float], y: Sequence[float]) -> float:
    """Least-squares slope of log(y) against log(x) (growth exponent); NaN with fewer than 2 points."""
    xa, ya = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = (xa > 0) & (ya > 0) & np.isfinite(xa) & np.isfinite(ya)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(xa[ok]), np.log(ya[ok]), 1)[0])


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "-"
        if v == 0:
            return "0"
        a = abs(v)
        if a >= 1e5:
            return f"{v:.3g}"
        if a >= 100:
            return f"{v:.0f}"
        if a >= 1:
            return f"{v:.3g}"
        return f"{v:.3g}"
    return str(v)


def table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(_fmt(v) for v in r) + " |" for r in rows]
    return "\n".join(lines)


def replace_sections(sections: dict[str, str], path: Path = RESULTS) -> None:
    """Write ``sections`` (heading -> body, heading like ``"## Scaling"``) into ``path``.

    Each section runs from its heading to the next ``## `` heading (or the end). Existing sections with
    these headings are replaced in place; new ones are appended. Everything else is kept byte for byte.
    The file is rewritten atomically (temporary file + rename).
    """
    text = path.read_text() if path.exists() else "# hetcad benchmarks\n"
    for heading, body in sections.items():
        block = heading.rstrip() + "\n\n" + body.strip() + "\n\n"
        pat = re.compile(r"^" + re.escape(heading.rstrip()) + r"[ \t]*\n.*?(?=^## |\Z)", re.S | re.M)
        if pat.search(text):
            text = pat.sub(lambda _m: block, text, count=1)
        else:
            if not text.endswith("\n"):
                text += "\n"
            if not text.endswith("\n\n"):
                text += "\n"
            text += block
    text = text.rstrip("\n") + "\n"
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)
