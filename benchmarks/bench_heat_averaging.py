"""Why graded meshes lose to uniform ones on the heat plate: element property averaging or the mesh?

    /work/venv/bin/python benchmarks/bench_heat_averaging.py               # write "## Heat plate: ..."
    /work/venv/bin/python benchmarks/bench_heat_averaging.py --no-results

The heat plate of bench_vs_gmsh.py (unit square, k = exp(beta x), T = 0 at x = 0, T = 100 at x = 1,
insulated sides) is solved by ccx on hetcad's mesh and on Gmsh's uniform mesh of the same element count,
each with four rules for the conductivity of an element:

- "deck": hetcad's deck writer (one material per element from its mean composition, Voigt);
- "arithmetic": the mean of k over the element (a 231-point barycentric lattice);
- "harmonic": 1 / mean(1/k) over the element;
- "laminate": orthotropic, harmonic along x (the direction k varies in) and arithmetic across it: the
  exact homogenisation of a layered medium, exact for 1D flux through the element.

If the averaging error made the graded mesh lose, the harmonic or laminate rows would close the gap. The
interpolation error, the largest error of the linear interpolant of the exact T inside the elements, is
what the mesh itself can represent, independent of any solver.

The last two columns relate the errors to the largest elements: T'' = -beta T', so an element of
x-extent dx has a relative error scale (beta dx)^2 wherever it lies, and the nodal error follows the
largest elements' scale on both meshes (the laminate rule, exact for 1D flux through a layered element,
does not remove it: it is the mesh's, not the conductivity's).

A second table asks whether any refinement criterion would let a graded quadtree mesh win on this
problem: hetcad meshes with an *oracle* variation metric, the exact solution's interpolation-optimal
grading for linear elements, g(x) = int_0^x |T''|^(1/2) (normalised to g(1) = 1; alpha then bounds the
change of g inside every element, so the element size follows h ~ |T''|^(-1/2), the equidistribution of
the linear interpolation error), in both triangulation modes, against Gmsh's uniform mesh of the same
element count.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.bench_vs_gmsh import BETA, HEAT_T0, HEAT_TW, graded_unit_plate, heat_exact  # noqa: E402
from benchmarks.common import machine_markdown, replace_sections, table  # noqa: E402
from benchmarks.gmsh_peer import constant_for_count, write_brep  # noqa: E402

RULES = ("deck", "arithmetic", "harmonic", "laminate")
RULE_TEXT = {
    "deck": "hetcad's deck writer (one material per element from its mean composition, Voigt)",
    "arithmetic": "the mean of k over the element (231-point barycentric lattice)",
    "harmonic": "1 / mean(1/k) over the element",
    "laminate": "orthotropic, harmonic along x (where k varies) and arithmetic across: the exact "
                "homogenisation of a layered medium for flux through the layers",
}
CASES = ((5, 0.2), (5, 0.1), (5, 0.05), (6, 0.1))
ORACLE_CASES = ((5, 0.1), (5, 0.05), (6, 0.05))
_N = 20  # barycentric lattice: (n + 1)(n + 2) / 2 = 231 points per element
LATTICE = np.array([(i, j, _N - i - j) for i in range(_N + 1) for j in range(_N + 1 - i)], float) / _N


def _conductivities(points: np.ndarray, tri: np.ndarray, rule: str) -> np.ndarray:
    """Per element: (k,) for the isotropic rules, (k_x, k_y) for "laminate"."""
    x = np.einsum("lk,ek->el", LATTICE, points[tri[:, :3], 0])  # (elements, lattice) x coordinates
    k = np.exp(BETA * x)
    arith = k.mean(axis=1)
    harm = 1.0 / (1.0 / k).mean(axis=1)
    if rule == "arithmetic":
        return arith[:, None]
    if rule == "harmonic":
        return harm[:, None]
    return np.column_stack([harm, arith])


def _heat_deck(path: Path, mesh, props: np.ndarray) -> None:
    """A ccx heat deck of ``mesh`` (3-node triangles) with one material per element: ``props`` (e, 1)
    isotropic or (e, 2) orthotropic conductivities in the global axes."""
    P, tri = mesh.points, mesh.blocks[0].nodes[:, :3]
    left = np.flatnonzero(np.abs(P[:, 0]) < 1e-12) + 1
    right = np.flatnonzero(np.abs(P[:, 0] - 1.0) < 1e-12) + 1
    out = ["*NODE, NSET=NALL"]
    out += [f"{i + 1}, {x!r}, {y!r}" for i, (x, y) in enumerate(P[:, :2].tolist())]
    out.append("*ELEMENT, TYPE=CPS3, ELSET=EALL")
    out += [f"{e + 1}, {a + 1}, {b + 1}, {c + 1}" for e, (a, b, c) in enumerate(tri.tolist())]
    for name, ids in (("LEFT", left), ("RIGHT", right)):
        out.append(f"*NSET, NSET={name}")
        out += [", ".join(str(int(v)) for v in ids[s:s + 16]) for s in range(0, len(ids), 16)]
    for e, p in enumerate(props.tolist()):
        ortho = len(p) == 2
        vals = f"{p[0]!r}, {p[1]!r}, {p[1]!r}" if ortho else f"{p[0]!r}"
        out += [f"*ELSET, ELSET=E{e + 1}", str(e + 1), f"*MATERIAL, NAME=E{e + 1}",
                "*CONDUCTIVITY, TYPE=ORTHO" if ortho else "*CONDUCTIVITY", vals,
                f"*SOLID SECTION, ELSET=E{e + 1}, MATERIAL=E{e + 1}", "1.0"]
    out += ["*STEP", "*HEAT TRANSFER, STEADY STATE", "1.0, 1.0", "*BOUNDARY", f"LEFT, 11, 11, {HEAT_T0!r}",
            f"RIGHT, 11, 11, {HEAT_TW!r}", "*NODE FILE", "NT", "*END STEP", ""]
    path.write_text("\n".join(out))


def heat_error(mesh, materials, rule: str, work: Path) -> float:
    """Largest nodal |T - T_exact| / (TW - T0) of ccx's solution with conductivity rule ``rule``."""
    import hetcad.io as hio
    from hetcad.analysis import Analysis, Temperature
    from hetcad.io.inp import run_ccx

    work.mkdir(parents=True, exist_ok=True)
    inp = work / f"heat_{rule}.inp"
    if rule == "deck":
        an = Analysis("heat", loads=[Temperature("left", HEAT_T0), Temperature("right", HEAT_TW)])
        hio.write(mesh, inp, materials=materials, analysis=an)
    else:
        _heat_deck(inp, mesh, _conductivities(mesh.points, mesh.blocks[0].nodes, rule))
    T = run_ccx(inp, work, n_nodes=mesh.n_nodes).temperature
    return float(np.nanmax(np.abs(T - heat_exact(mesh.points[:, 0]))) / (HEAT_TW - HEAT_T0))


def interpolation_error(mesh) -> float:
    """Largest |I_h T - T| / (TW - T0) over the lattice points of every element (I_h: the linear
    interpolant of the exact T at the nodes)."""
    P, tri = mesh.points, mesh.blocks[0].nodes[:, :3]
    x = np.einsum("lk,ek->el", LATTICE, P[tri, 0])
    lin = np.einsum("lk,ek->el", LATTICE, heat_exact(P[:, 0])[tri])
    return float(np.max(np.abs(lin - heat_exact(x)))) / (HEAT_TW - HEAT_T0)


I_INTERP = 4 + len(RULES)  # row columns after the errors: interpolation, largest x-extent, its model error
I_DX = I_INTERP + 1
I_MODEL = I_INTERP + 2
I_XC = I_INTERP + 3


def x_extent(mesh) -> tuple[float, float]:
    """The largest x-extent (max x - min x) of an element of ``mesh``, and the smallest centroid x among
    the elements that have it (within 1e-9)."""
    X = mesh.points[mesh.blocks[0].nodes[:, :3], 0]
    ext = X.max(axis=1) - X.min(axis=1)
    dx = float(ext.max())
    return dx, float(X[ext >= dx - 1e-9].mean(axis=1).min())


def model_error(dx: float) -> float:
    """(beta dx)^2: the relative error scale of an element of x-extent ``dx`` on the heat plate
    (T'' = -beta T')."""
    return (BETA * dx) ** 2


def oracle_metric():
    """The variation metric g(x) = int_0^x |T''|^(1/2) dx / (same to x = 1) of the heat plate's exact
    solution (|T''| ~ exp(-beta x)), as a function of the composition (c_B = (exp(beta x) - 1) / 7)."""
    from meshing.variation import VariationMetric

    def g(c: np.ndarray) -> np.ndarray:
        x = np.log1p(7.0 * np.clip(c[:, 1], 0.0, 1.0)) / BETA
        return (np.expm1(-0.5 * BETA * x) / np.expm1(-0.5 * BETA))[:, None]

    return VariationMetric(g, "oracle: int |T''|^(1/2)")


def run_oracle(work: Path, log=print) -> list[list]:
    """Rows [res, alpha, mode, hetcad elements, uniform elements, nodal error hetcad, uniform,
    interpolation error hetcad, uniform, largest x-extent hetcad, uniform]."""
    from hetcad.pipeline import mesh_model

    model, mats = graded_unit_plate(conductivity=True)
    brep = write_brep(model.regions, work / "heat_plate_oracle.brep")
    metric = oracle_metric()
    rows = []
    for res, alpha in ORACLE_CASES:
        for mode in ("templates", "delaunay"):
            hm = mesh_model(model, res, alpha, variation=metric, triangulation=mode).mesh
            um = constant_for_count(model, brep, hm.n_elements).mesh
            tag = f"o{res}_{alpha}_{mode[0]}"
            eh, eu = heat_error(hm, mats, "deck", work / f"{tag}_h"), heat_error(um, mats, "deck", work / f"{tag}_u")
            rows.append([res, alpha, mode, hm.n_elements, um.n_elements, eh, eu, interpolation_error(hm),
                         interpolation_error(um), x_extent(hm)[0], x_extent(um)[0]])
            log(f"  oracle res {res} alpha {alpha} {mode}: {hm.n_elements} el, error {eh:.2e} vs uniform "
                f"{um.n_elements} el {eu:.2e}", flush=True)
    return rows


def oracle_report(rows: list[list]) -> str:
    head = ["res", "alpha", "triangulation", "hetcad elements", "uniform elements", "error, hetcad",
            "error, uniform", "error ratio", "interpolation, hetcad", "interpolation, uniform",
            "interpolation ratio", "largest x-extent, hetcad", "largest x-extent, uniform"]
    body = [r[:7] + [r[5] / r[6]] + r[7:9] + [r[7] / r[8]] + r[9:] for r in rows]
    er = [r[5] / r[6] for r in rows]
    ir = [r[7] / r[8] for r in rows]
    nh = [r[5] / r[7] for r in rows]
    nu = [r[6] / r[8] for r in rows]
    return "\n\n".join([
        "Oracle grading (hetcad `variation=` the exact solution's g(x) = int |T''|^(1/2), normalised; "
        "deck rule; uniform: Gmsh at the same element count):",
        table(head, body),
        f"Reading: refined where the exact solution needs it, hetcad's interpolation error is "
        f"{min(ir):.2f}-{max(ir):.2f}x the uniform mesh's (below it in {sum(v < 1 for v in ir)} of "
        f"{len(ir)} rows), yet its nodal error stays {min(er):.1f}-{max(er):.1f}x. On the uniform meshes the "
        f"nodal error is {min(nu):.2f}-{max(nu):.2f} of the interpolation error, on hetcad's "
        f"{min(nh):.2f}-{max(nh):.2f}: on a quasi-uniform mesh the linear elements' nodal errors largely "
        "cancel (on a structured one exactly, see the FEA error section), and a quadtree mesh's grading in "
        "powers of 2, its 2:1 transitions and its boundary strip break that cancellation. |T''| varies by "
        "a factor 8 over the plate, so the optimal size varies by sqrt(8) = 2.8 only. The heat plate's "
        "target (hetcad below the uniform mesh at equal count) is not reached by choosing where to refine.",
    ])


def run(work: Path, log=print) -> list[list]:
    from hetcad.pipeline import mesh_model

    model, mats = graded_unit_plate(conductivity=True)
    brep = write_brep(model.regions, work / "heat_plate.brep")
    rows = []
    for res, alpha in CASES:
        hm = mesh_model(model, res, alpha).mesh
        um = constant_for_count(model, brep, hm.n_elements).mesh
        for label, mesh in (("hetcad", hm), ("uniform (same count)", um)):
            errs = [heat_error(mesh, mats, r, work / f"{res}_{alpha}_{label[:3]}") for r in RULES]
            dx, xc = x_extent(mesh)
            rows.append([res, alpha, label, mesh.n_elements, *errs, interpolation_error(mesh), dx,
                         model_error(dx), xc])
            log(f"  res {res} alpha {alpha} {label}: {mesh.n_elements} el, errors "
                + ", ".join(f"{r} {e:.2e}" for r, e in zip(RULES, errs)), flush=True)
    return rows


def reading(rows: list[list]) -> str:
    """What the rows say, from the figures: how much the best averaging rule changes hetcad's error, and
    the interpolation ratios."""
    hets = rows[0::2]
    change = max(abs(min(h[4 + i] for i in range(1, len(RULES))) / h[4] - 1.0) for h in hets)
    lost = [h[4] / u[4] for h, u in zip(rows[0::2], rows[1::2])]
    interp = [h[I_INTERP] / u[I_INTERP] for h, u in zip(rows[0::2], rows[1::2])]
    fit = [r[4] / r[I_MODEL] for r in rows]
    fit_h, fit_u = fit[0::2], fit[1::2]
    return (f"Reading: the best of the other rules changes hetcad's error by at most {100 * change:.0f} % "
            f"while hetcad's mesh is {min(lost):.1f}-{max(lost):.1f}x less accurate than the uniform one, so "
            "the element property averaging is not why the graded mesh loses. The interpolation error of "
            f"hetcad's mesh is {min(interp):.1f}-{max(interp):.1f}x the uniform mesh's: the mesh itself "
            "represents T worse (the composition, and so the mesh, is finest where k is large, at x = 1, "
            "while T curves most where k is small, at x = 0). The deck errors follow the largest elements: "
            f"{min(fit_h):.3f}-{max(fit_h):.3f}x (beta dx_max)^2 on hetcad's meshes, "
            f"{min(fit_u):.3f}-{max(fit_u):.3f}x on the uniform ones. hetcad's largest elements (x-extent "
            f"{max(r[I_DX] for r in hets):.3g}) lie at x = {min(r[I_XC] for r in hets):.3g}-"
            f"{max(r[I_XC] for r in hets):.3g} (centroids), where the composition hardly varies: alpha on "
            "the composition does not bound beta dx there; alpha on ln k (variation=\"log-properties\") "
            "bounds it by alpha.")


def report(rows: list[list], command: str, seconds: float, oracle: list[list] | None = None) -> str:
    head = (["res", "alpha", "mesh", "elements"] + [f"error, {r}" for r in RULES]
            + ["interpolation error", "largest x-extent dx", "(beta dx)^2", "its centroid x"])
    ratios = []
    for h, u in zip(rows[0::2], rows[1::2]):
        ratios.append([h[0], h[1], h[3], u[3]] + [h[4 + i] / u[4 + i] for i in range(len(RULES))]
                      + [h[I_INTERP] / u[I_INTERP]])
    return "\n\n".join([
        machine_markdown(),
        f"Reproduce: `{command}` (this run: {seconds:.0f} s). The heat plate of bench_vs_gmsh.py (k = "
        "exp(beta x)) solved by ccx on hetcad's mesh and on Gmsh's uniform mesh of the same element count, "
        "each with four rules for an element's conductivity:",
        "\n".join(f"- {r}: {RULE_TEXT[r]}" for r in RULES),
        "Errors: largest nodal |T - T_exact| / 100; interpolation error: largest |I_h T - T| / 100 over a "
        "231-point lattice per element (I_h: linear interpolant of the exact T at the nodes); largest "
        "x-extent: max over the elements of (max x - min x); (beta dx)^2: its relative error scale "
        "(T'' = -beta T'); its centroid x: the smallest centroid x of the elements with that extent.",
        table(head, rows),
        "Ratios hetcad / uniform (same count):",
        table(["res", "alpha", "hetcad elements", "uniform elements"] + [f"{r}" for r in RULES]
              + ["interpolation"], ratios),
        reading(rows),
    ] + ([oracle_report(oracle)] if oracle else []))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--no-results", action="store_true", help="do not write benchmarks/RESULTS.md")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="hetcad_heat_") as tmp:
        rows = run(Path(tmp))
        oracle = run_oracle(Path(tmp))
    seconds = time.perf_counter() - t0
    body = report(rows, "/work/venv/bin/python benchmarks/bench_heat_averaging.py", seconds, oracle)
    print(body)
    if not args.no_results:
        replace_sections({"## Heat plate: element property averaging vs the mesh": body})
    return 0


if __name__ == "__main__":
    sys.exit(main())
