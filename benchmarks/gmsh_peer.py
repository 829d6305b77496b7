"""The Gmsh side of the benchmarks: the same geometry through Gmsh's OCC kernel, meshed with a size
field derived from the composition gradient, tuned to give the material quadtree's guarantee; and a
uniform Gmsh mesh bisected to the largest constant size that gives it.

Geometry: the model's region faces (``model.regions``, TopoDS_Face sharing their common edges) are written
to a BREP file with OCP ``BRepTools.Write_s`` (:func:`write_brep`) and read by
``gmsh.model.occ.importShapes``; ``gmsh.model.occ.fragment`` of all imported surfaces makes regions share
their edges in Gmsh too.

Size field (:class:`GradientSizeField`): |grad M| is estimated by central finite differences of
``model.compositions`` (each grid point with its own region's function) on a background grid; the
Frobenius norm of the (2 x k) Jacobian bounds the rate of change of M in every direction. A grid cell's
size is ``factor * alpha / max |grad M|`` over the cell's corners and their neighbours (a 3 x 3 maximum
filter: conservative inside the cell), capped above by ``h_max``, and also by
``h_boundary + grading * distance to the material boundaries`` (the boundary refinement of the quadtree,
growing away from the boundary). Boundary curves (callback ``dim <= 1``) get at most
``boundary_factor * h_boundary``. Gmsh reads the field through ``gmsh.model.mesh.setSizeCallback``
(a pure-Python lookup of a precomputed list: about a microsecond a call). The grid is classified by
the model's region polygons (``model.discretise`` at 1e-4 of the size, shapely) and the distance to the
boundaries comes from a distance transform and a k-d tree of the boundary polylines, all vectorised:
25-40 ms on the benchmark models (what a script preparing a field would spend; an earlier version with
exact OCCT point classification and shapely distances took 0.1-0.5 s, which inflated Gmsh's time).

:func:`tuned_gmsh_mesh` bisects ``factor`` (in log scale) to the largest value whose mesh passes
:func:`benchmarks.common.guarantee`; :func:`uniform_gmsh_mesh` bisects a constant size. Both return the
final mesh and a record of every attempt.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

try:  # run as a script from benchmarks/ or imported as benchmarks.gmsh_peer
    from benchmarks.common import Guarantee, guarantee, mesh_from_triangles
except ImportError:  # pragma: no cover
    from common import Guarantee, guarantee, mesh_from_triangles  # type: ignore[no-redef]

__all__ = [
    "write_brep", "GradientSizeField", "GmshRun", "gmsh_mesh", "tuned_gmsh_mesh", "uniform_gmsh_mesh",
    "TuneResult",
]


# ---------------------------------------------------------------------------------------------------
# geometry
# ---------------------------------------------------------------------------------------------------
def write_brep(faces: Any, path: str | Path) -> Path:
    """Write the region faces (a sequence of TopoDS_Face, or one shape) to a BREP file with OCP
    ``BRepTools.Write_s`` (one compound; shared edges stay shared). Returns the path."""
    from OCP.BRep import BRep_Builder
    from OCP.BRepTools import BRepTools
    from OCP.TopoDS import TopoDS_Compound, TopoDS_Shape

    p = Path(path)
    if isinstance(faces, TopoDS_Shape):
        shape = faces
    else:
        shape = TopoDS_Compound()
        builder = BRep_Builder()
        builder.MakeCompound(shape)
        for f in faces:
            builder.Add(shape, getattr(f, "wrapped", f))
    ok = BRepTools.Write_s(shape, str(p))
    if ok is False or not p.exists():
        raise OSError(f"BRepTools.Write_s could not write {p}")
    return p


def _region_faces(model: Any) -> list[Any]:
    faces = getattr(model, "regions", None)
    if faces is None:
        raise TypeError(f"{type(model).__name__} has no 'regions' (TopoDS faces) to give Gmsh")
    return list(faces)


# ---------------------------------------------------------------------------------------------------
# the size field
# ---------------------------------------------------------------------------------------------------
class GradientSizeField:
    """h(x) from the composition gradient on a background grid (see the module docstring).

    ``n`` grid cells along the longer side of the bounding box. ``sizes(factor)`` returns the flat list
    of cell sizes that the Gmsh callback reads.
    """

    NEAR = 8
    """Cells within this many cell sides of a boundary get their boundary distance from a k-d tree of the
    boundary samples (at most a quarter cell below the exact one), the others from the distance
    transform (within half a cell diagonal of it, either side)."""

    def __init__(self, model: Any, alpha: float, h_boundary: float, *, n: int = 256,
                 grading: float = 0.5, h_max: float | None = None) -> None:
        import shapely
        from scipy.ndimage import distance_transform_edt, maximum_filter
        from scipy.spatial import cKDTree

        t0 = time.perf_counter()
        x0, y0, x1, y1 = model.bounds
        w, h = x1 - x0, y1 - y0
        size = max(w, h)
        self.cell = size / n
        self.nx = max(1, int(math.ceil(w / self.cell)))
        self.ny = max(1, int(math.ceil(h / self.cell)))
        self.x0, self.y0 = x0, y0
        self.alpha = float(alpha)
        self.h_boundary = float(h_boundary)
        self.h_max = float(h_max if h_max is not None else size / 8.0)
        # the model's boundaries and regions as polylines / polygons (chord 1e-4 of the size): what a
        # script preparing a Gmsh size field would use; the grid needs no exact classification
        disc = model.discretise(1e-4 * size, size / 64.0)
        polys = []
        for rings in disc.region_rings:
            poly = shapely.Polygon(rings[0], list(rings[1:])) if len(rings) else shapely.Polygon()
            shapely.prepare(poly)
            polys.append(poly)

        def regions(pts: NDArray[np.float64]) -> NDArray[np.int64]:
            out = np.full(pts.shape[0], -1, dtype=np.int64)
            for r, poly in enumerate(polys):  # the first region whose closed polygon holds the point
                free = np.flatnonzero(out < 0)
                out[free[shapely.intersects_xy(poly, pts[free, 0], pts[free, 1])]] = r
            return out

        # grid corner points (ny + 1, nx + 1)
        gx = x0 + self.cell * np.arange(self.nx + 1)
        gy = y0 + self.cell * np.arange(self.ny + 1)
        X, Y = np.meshgrid(gx, gy)
        P = np.column_stack([X.ravel(), Y.ravel()])
        reg = regions(P)
        inside = reg >= 0
        grad = np.zeros(P.shape[0])
        if inside.any():
            e = 1e-3 * self.cell
            pi, ri = P[inside], reg[inside]
            stencil = np.array([[e, 0.0], [-e, 0.0], [0.0, e], [0.0, -e]])
            Q = (pi[:, None, :] + stencil[None, :, :]).reshape(-1, 2)
            C = np.asarray(model.compositions(Q, np.repeat(ri, 4)), dtype=np.float64)
            C = C.reshape(pi.shape[0], 4, -1)
            C = np.nan_to_num(C, nan=0.0)
            dx = (C[:, 0] - C[:, 1]) / (2 * e)
            dy = (C[:, 2] - C[:, 3]) / (2 * e)
            grad[inside] = np.sqrt(np.sum(dx * dx + dy * dy, axis=1))
        G = maximum_filter(grad.reshape(X.shape), size=3, mode="nearest")
        # cell value: max over its 4 corners (each already a 3x3 max)
        Gc = np.maximum.reduce([G[:-1, :-1], G[1:, :-1], G[:-1, 1:], G[1:, 1:]])
        self.grad = Gc  # (ny, nx)
        # distance of cell centres to the material boundaries (outer boundary, holes, interfaces), with
        # the boundary polylines sampled at spacing <= cell / 4: the cells they pass through are marked and
        # the Euclidean distance transform gives each cell centre's distance d to the nearest marked
        # centre, which lies within half a cell diagonal of the boundary (so the true distance is within
        # half a diagonal of d: d is used, the middle of that range); within NEAR cells of the boundary,
        # the distance to the nearest sample (k-d tree) minus half the spacing instead (the polyline is at
        # most that much nearer than its nearest sample)
        step = self.cell / 4.0
        half_diag = self.cell * math.sqrt(0.5)
        mask = np.ones((self.ny, self.nx), dtype=bool)
        samples = []
        for cv in disc.curves:
            q = np.asarray(cv.points, dtype=np.float64)
            seg = np.linalg.norm(np.diff(q, axis=0), axis=1)
            k = np.maximum(1, np.ceil(seg / step).astype(np.int64))
            i = np.repeat(np.arange(len(seg)), k)
            t = (np.arange(int(k.sum())) - np.repeat(np.cumsum(k) - k, k)) / np.repeat(k, k)
            pts = np.vstack([q[i] + t[:, None] * (q[i + 1] - q[i]), q[-1:]])
            ci = np.clip(np.floor((pts[:, 0] - x0) / self.cell).astype(np.int64), 0, self.nx - 1)
            cj = np.clip(np.floor((pts[:, 1] - y0) / self.cell).astype(np.int64), 0, self.ny - 1)
            mask[cj, ci] = False
            samples.append(pts)
        cx = x0 + self.cell * (np.arange(self.nx) + 0.5)
        cy = y0 + self.cell * (np.arange(self.ny) + 0.5)
        CX, CY = np.meshgrid(cx, cy)
        centres = np.column_stack([CX.ravel(), CY.ravel()])
        if samples:
            dist = (distance_transform_edt(mask) * self.cell).ravel()
            near = np.flatnonzero(dist <= self.NEAR * self.cell + half_diag)
            dist[near] = cKDTree(np.vstack(samples)).query(centres[near])[0] - 0.5 * step
        else:
            dist = np.full(centres.shape[0], np.inf)
        # distance from any point of the cell: centre distance minus half the cell diagonal
        dist = np.maximum(0.0, dist - half_diag).reshape(CX.shape)
        self.h_geom = np.minimum(self.h_max, self.h_boundary + grading * dist)
        self.inside = (regions(centres) >= 0).reshape(CX.shape)
        self.seconds = time.perf_counter() - t0

    def sizes(self, factor: float) -> NDArray[np.float64]:
        """``(ny, nx)`` cell sizes for a given factor."""
        with np.errstate(divide="ignore"):
            ha = np.where(self.grad > 0, factor * self.alpha / np.where(self.grad > 0, self.grad, 1.0),
                          np.inf)
        return np.minimum(ha, self.h_geom)

    def estimated_elements(self, factor: float) -> float:
        """About how many triangles the field asks for: sum over cells whose centre is inside of
        cell area / (area of an equilateral triangle of side h)."""
        h = self.sizes(factor)
        return float(np.sum(self.inside * self.cell**2 / (math.sqrt(3) / 4 * h * h)))

    def callback(self, factor: float, boundary_factor: float = 1.0):
        """A Gmsh size callback ``(dim, tag, x, y, z, lc) -> size``."""
        flat = self.sizes(factor).ravel().tolist()
        nx, ny, x0, y0, inv = self.nx, self.ny, self.x0, self.y0, 1.0 / self.cell
        hb = boundary_factor * self.h_boundary
        floor = math.floor

        def cb(dim: int, tag: int, x: float, y: float, z: float, lc: float) -> float:
            i = floor((x - x0) * inv)
            j = floor((y - y0) * inv)
            if i < 0:
                i = 0
            elif i >= nx:
                i = nx - 1
            if j < 0:
                j = 0
            elif j >= ny:
                j = ny - 1
            s = flat[j * nx + i]
            if dim <= 1 and s > hb:
                return hb
            return s

        return cb


# ---------------------------------------------------------------------------------------------------
# one Gmsh run
# ---------------------------------------------------------------------------------------------------
@dataclass
class GmshRun:
    """One Gmsh mesh: the hetcad Mesh, timings (``gmsh`` = import + mesh generation inside Gmsh,
    ``convert`` = to a hetcad Mesh with compositions) and the parameters."""

    mesh: Any
    seconds: dict[str, float]
    params: dict[str, Any]


_GMSH_UP = False


def _gmsh() -> Any:
    global _GMSH_UP
    import gmsh

    if not _GMSH_UP or not gmsh.isInitialized():
        gmsh.initialize(readConfigFiles=False)
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.Verbosity", 0)
        _GMSH_UP = True
    return gmsh


def gmsh_mesh(model: Any, brep: str | Path, *, callback: Any = None, constant: float | None = None,
              algorithm: int = 6, threads: int = 1) -> GmshRun:
    """Mesh the BREP of ``model`` with Gmsh (triangles): either a size ``callback`` or a ``constant``
    size. ``algorithm``: Gmsh's Mesh.Algorithm (6 Frontal-Delaunay, 5 Delaunay, 8 Frontal quads...)."""
    gmsh = _gmsh()
    t0 = time.perf_counter()
    gmsh.clear()
    gmsh.model.add("peer")
    gmsh.model.occ.importShapes(str(brep))
    surfs = gmsh.model.occ.getEntities(2)
    if len(surfs) > 1:
        gmsh.model.occ.fragment(surfs[:1], surfs[1:])
    gmsh.model.occ.synchronize()
    opt = gmsh.option.setNumber
    opt("Mesh.Algorithm", algorithm)
    opt("General.NumThreads", threads)
    opt("Mesh.MeshSizeFromCurvature", 0)
    opt("Mesh.MeshSizeFromPoints", 0)
    opt("Mesh.MeshSizeExtendFromBoundary", 0)
    opt("Mesh.ElementOrder", 1)
    opt("Mesh.Optimize", 1)
    if constant is not None:
        opt("Mesh.MeshSizeMin", constant)
        opt("Mesh.MeshSizeMax", constant)
        gmsh.model.mesh.setSizeCallback(lambda *a: constant)
    else:
        opt("Mesh.MeshSizeMin", 0.0)
        opt("Mesh.MeshSizeMax", 1e22)
        gmsh.model.mesh.setSizeCallback(callback)
    gmsh.model.mesh.generate(2)
    gmsh.model.mesh.removeSizeCallback()
    tags, coords, _ = gmsh.model.mesh.getNodes()
    xyz = coords.reshape(-1, 3)
    index = np.empty(int(tags.max()) + 1, dtype=np.int64)
    index[tags.astype(np.int64)] = np.arange(tags.size)
    tris, surf_of = [], []
    for _dim, stag in gmsh.model.getEntities(2):
        etypes, _etags, enodes = gmsh.model.mesh.getElements(2, stag)
        for et, en in zip(etypes, enodes):
            if et != 2:
                raise RuntimeError(f"gmsh produced element type {et} (expected 3-node triangles)")
            t = index[np.asarray(en, dtype=np.int64).reshape(-1, 3)]
            tris.append(t)
            surf_of.append(np.full(t.shape[0], stag))
    tri = np.vstack(tris)
    stag = np.concatenate(surf_of)
    t1 = time.perf_counter()
    # region of each Gmsh surface: majority of its triangles' centroid regions
    cen = xyz[tri, :2].mean(axis=1)
    creg = np.asarray(model.regions_of(cen), dtype=np.int64)
    reg = np.empty(tri.shape[0], dtype=np.int64)
    for s in np.unique(stag):
        sel = stag == s
        vals = creg[sel]
        vals = vals[vals >= 0]
        reg[sel] = np.bincount(vals).argmax() if vals.size else 0
    mesh = mesh_from_triangles(model, xyz[:, :2], tri, reg, info={"mesher": "gmsh"})
    t2 = time.perf_counter()
    return GmshRun(mesh, {"gmsh": t1 - t0, "convert": t2 - t1, "total": t2 - t0},
                   {"algorithm": algorithm, "constant": constant})


# ---------------------------------------------------------------------------------------------------
# tuning to the guarantee
# ---------------------------------------------------------------------------------------------------
@dataclass
class TuneResult:
    """The final (largest passing) mesh and every attempt ``(parameter, n_elements, Guarantee)``."""

    run: GmshRun | None
    parameter: float
    guarantee: Guarantee | None
    attempts: list[tuple[float, int, Guarantee]] = field(default_factory=list)
    seconds: float = 0.0
    field_seconds: float = 0.0


def _bisect(attempt_fn, start: float, lo_limit: float, hi_limit: float, steps: int,
            ) -> tuple[Any, float, Any, list]:
    """Largest parameter p in [lo_limit, hi_limit] (doubling / halving, then ``steps`` log-bisections)
    for which ``attempt_fn(p) -> (run, Guarantee)`` passes."""
    attempts: list[tuple[float, int, Guarantee]] = []
    best: list[Any] = [None, float("nan"), None]

    def attempt(p: float) -> bool:
        out = attempt_fn(p)
        if out is None:  # not tried (too many elements)
            return False
        r, g = out
        attempts.append((p, r.mesh.n_elements, g))
        if g.ok and (best[0] is None or p > best[1]):
            best[:] = [r, p, g]
        return g.ok

    p = min(max(start, lo_limit), hi_limit)
    if attempt(p):
        lo, hi = p, None
        while hi is None:
            q = min(hi_limit, lo * 2.0)
            if q <= lo:
                return best[0], best[1], best[2], attempts
            if attempt(q):
                lo = q
            else:
                hi = q
    else:
        hi, lo = p, None
        while lo is None:
            q = hi / 2.0
            if q < lo_limit:
                return best[0], best[1], best[2], attempts
            if attempt(q):
                lo = q
            else:
                hi = q
    for _ in range(steps):
        mid = math.sqrt(lo * hi)
        if attempt(mid):
            lo = mid
        else:
            hi = mid
    return best[0], best[1], best[2], attempts


def tuned_gmsh_mesh(model: Any, brep: str | Path, alpha: float, h_boundary: float, *,
                    grid: int = 256, grading: float = 0.5, steps: int = 3,
                    algorithm: int = 6, max_elements: int = 1_000_000) -> TuneResult:
    """Gmsh with the gradient size field, its factor bisected to the largest whose mesh passes the
    guarantee (variation <= alpha, material-boundary edges <= h_boundary). When only the boundary part
    fails (Gmsh's 1D mesher may overshoot the requested size slightly), the same factor is retried with
    the boundary size reduced by 10 % (up to 3 times; the reduction is kept for later attempts).
    Factors whose field asks for more than ``max_elements`` triangles (estimate) are not tried."""
    t0 = time.perf_counter()
    fld = GradientSizeField(model, alpha, h_boundary, n=grid, grading=grading)
    bfac = [1.0]

    def attempt(f: float) -> tuple[GmshRun, Guarantee] | None:
        if fld.estimated_elements(f) > max_elements:
            return None
        for _ in range(4):
            r = gmsh_mesh(model, brep, callback=fld.callback(f, bfac[0]), algorithm=algorithm)
            r.params.update(factor=f, boundary_factor=bfac[0], grid=grid, grading=grading)
            g = guarantee(r.mesh, model, alpha, h_boundary)
            if g.boundary_ok:
                break
            bfac[0] *= 0.9
        return r, g

    run, p, g, att = _bisect(attempt, 1.0, 1e-3, 64.0, steps)
    return TuneResult(run, p, g, att, time.perf_counter() - t0, fld.seconds)


def uniform_gmsh_mesh(model: Any, brep: str | Path, alpha: float, h_boundary: float, *,
                      steps: int = 3, algorithm: int = 6, max_elements: int = 3_000_000) -> TuneResult:
    """Gmsh with a constant size, bisected to the largest size whose mesh passes the guarantee.
    Sizes that would give more than ``max_elements`` triangles (estimated from the area) are not tried."""
    t0 = time.perf_counter()
    area = float(model.area())
    h_min = math.sqrt(4 * area / (math.sqrt(3) * max_elements))

    def attempt(h: float) -> tuple[GmshRun, Guarantee] | None:
        r = gmsh_mesh(model, brep, constant=h, algorithm=algorithm)
        return r, guarantee(r.mesh, model, alpha, h_boundary)

    run, p, g, att = _bisect(attempt, h_boundary, h_min, h_boundary, steps)
    return TuneResult(run, p, g, att, time.perf_counter() - t0)


def constant_for_count(model: Any, brep: str | Path, n_elements: int, *, algorithm: int = 6,
                       tries: int = 3) -> GmshRun:
    """A uniform Gmsh mesh with about ``n_elements`` triangles (size from the area, corrected twice)."""
    area = float(model.area())
    h = math.sqrt(4 * area / (math.sqrt(3) * n_elements))
    run = gmsh_mesh(model, brep, constant=h, algorithm=algorithm)
    for _ in range(tries - 1):
        ratio = run.mesh.n_elements / n_elements
        if abs(ratio - 1) < 0.05:
            break
        h *= math.sqrt(ratio)
        run = gmsh_mesh(model, brep, constant=h, algorithm=algorithm)
    return run
