"""Property-based fuzzing of the whole pipeline on random models (tests/strategies.py).

Every random model (star polygons and circles, with holes, unions and differences of them, uniform or
graded with random laws, sizes 0.01..250 at offsets) meshed with random options (resolution 3-5, a few up
to 8, alpha 0.05-0.5, triangles or quads, smoothing on/off) must either give a mesh that passes every check
(conforming, closed boundary on the true model boundary, no element across regions, area within 1e-9
(straight) / 1e-3 or chord tolerance x boundary length (curved) of the model's and of an independent shapely reference, every element's
variation <= alpha on a dense lattice outside the reported above-alpha leaves), or raise a
``HetcadError`` with a message. Anything else (another exception, a case running past its deadline, a
silently broken mesh) fails. The counts are printed in the terminal summary (tests/conftest.py).

Runs derandomized (same cases every run). ``HETCAD_FUZZ_SCALE=4`` runs 4x the examples.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("build123d")

from hypothesis import HealthCheck, Phase, given, settings  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from meshcheck import (check_area, check_boundary, check_conforming, check_fidelity,  # noqa: E402
                       check_regions, in_above_alpha_leaves)
from strategies import build, mesh_options, model_specs  # noqa: E402

from hetcad.errors import HetcadError  # noqa: E402

# the shrunk failing cases are regular tests in tests/regressions/ (their bugs are fixed); no case is
# exempt here: any failure fails the fuzz test (the "known" count of the summary stays 0)

# shrinking re-runs failing cases for minutes: on only when asked (HETCAD_FUZZ_SHRINK=1)
PHASES = [Phase.explicit, Phase.reuse, Phase.generate] + ([Phase.shrink] if os.environ.get("HETCAD_FUZZ_SHRINK") else [])
SCALE = float(os.environ.get("HETCAD_FUZZ_SCALE", "1"))
_LOG = os.environ.get("HETCAD_FUZZ_LOG")  # append one line per case (outcome, seconds, options, spec)
CASE_DEADLINE = 60.0  # seconds per case: a hang fails the case


class CaseTimeout(Exception):
    pass


def with_deadline(fn: Any, seconds: float) -> Any:
    """``fn()``, interrupted by :class:`CaseTimeout` after ``seconds`` (SIGALRM; main thread only)."""
    def _alarm(signum: int, frame: Any) -> None:
        raise CaseTimeout(f"case ran past its deadline of {seconds:g} s")

    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        return fn()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def check_case(spec: dict[str, Any], opts: dict[str, Any]) -> str:
    """Run one case; return ``"meshed"`` or ``"error"`` (a clear HetcadError), raise AssertionError on a
    broken mesh (any other exception propagates)."""
    import hetcad as hc

    try:
        model, ref, straight = build(spec)
    except HetcadError as exc:
        assert str(exc).strip(), "HetcadError without a message"
        return "error"
    try:
        result = hc.mesh_model(model, opts["resolution"], opts["alpha"], element=opts["element"],
                               smooth=opts["smooth"], triangulation=opts.get("triangulation", "templates"))
    except HetcadError as exc:
        assert str(exc).strip(), "HetcadError without a message"
        return "error"
    mesh = result.mesh
    size = model.tolerances.size
    problems: list[str] = []
    problems += check_conforming(mesh)
    btol = 1.01 * mesh.info["chord_tolerance"] + 1e-7 * size
    boundary = check_boundary(mesh, model, btol)
    problems += boundary
    problems += check_regions(mesh, model, margin=btol)  # chords cut the sag of curved boundaries
    # curved: 1e-3 of the area, or what chords within the chord tolerance can miss along the whole boundary
    # (a thin or small part has a long boundary for its area), whichever is larger
    rel = 1e-9 if straight else max(1e-3, 1.01 * mesh.info["chord_tolerance"] * float(ref.length) / float(ref.area))
    area_problems = check_area(mesh, model, rel)
    problems += area_problems
    # the model's own area against the independent shapely reference
    A, R = model.area(), float(ref.area)
    if abs(A - R) > (1e-9 if straight else 1e-4) * R:
        problems.append(f"model area {A!r} != reference area {R!r}")
    tree = result.balanced
    above = in_above_alpha_leaves(mesh, tree)
    assert tree.info.get("n_above_alpha", 0) == int(tree.above_alpha.sum())
    problems += check_fidelity(mesh, model, opts["alpha"], exclude=above)
    # compositions: fractions in [0, 1] summing to one at every node and element
    for name, c in (("node", mesh.node_composition), ("element", mesh.element_composition)):
        if not (np.all(c >= -1e-12) and np.all(c <= 1 + 1e-12) and np.allclose(c.sum(axis=1), 1.0, atol=1e-9)):
            problems.append(f"{name} compositions are not fractions summing to one")
    assert not problems, f"spec={spec!r} opts={opts!r}: " + "; ".join(problems)
    return "meshed"


def _fuzz(record_property: Any, specs: Any, options: Any, n: int) -> None:
    stats = {"cases": 0, "passed": 0, "failed": 0, "errors": 0, "known": 0}

    @settings(max_examples=max(1, int(n * SCALE)), deadline=None, derandomize=True, database=None,
              print_blob=True, phases=PHASES,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                     HealthCheck.filter_too_much])
    @given(specs, options)
    def one(spec: dict[str, Any], opts: dict[str, Any]) -> None:
        stats["cases"] += 1
        t0 = time.perf_counter()
        try:
            outcome = with_deadline(lambda: check_case(spec, opts), CASE_DEADLINE)
        except BaseException:
            stats["failed"] += 1
            raise
        stats["passed"] += 1
        stats["errors"] += outcome == "error"
        stats["known"] += outcome == "known"
        if _LOG:
            with open(_LOG, "a") as fh:
                fh.write(f"{outcome} {time.perf_counter() - t0:.3f} {opts!r} {spec!r}\n")

    try:
        one()
    finally:
        record_property("fuzz", dict(stats))


def test_fuzz_single_shapes(record_property: Any) -> None:
    """Polygons and circles, with and without holes."""
    _fuzz(record_property, model_specs(ops=("single",)), mesh_options(5), 120)


def test_fuzz_unions(record_property: Any) -> None:
    _fuzz(record_property, model_specs(ops=("union",)), mesh_options(4), 80)


def test_fuzz_differences(record_property: Any) -> None:
    _fuzz(record_property, model_specs(ops=("difference",)), mesh_options(4), 100)


def test_fuzz_fine_resolutions(record_property: Any) -> None:
    """A few cases at resolution 6..8."""
    from hypothesis import strategies as st

    opts = st.fixed_dictionaries({
        "resolution": st.integers(6, 8), "alpha": st.sampled_from([0.2, 0.3, 0.5]),
        "element": st.just("triangle"), "smooth": st.booleans()})
    _fuzz(record_property, model_specs(ops=("single", "union")), opts, 6)


def test_fuzz_delaunay(record_property: Any) -> None:
    """triangulation="delaunay" (one quality Triangle run over every leaf) on all three kinds of model."""
    from hypothesis import strategies as st

    opts = st.fixed_dictionaries({
        "resolution": st.integers(3, 5), "alpha": st.sampled_from([0.05, 0.1, 0.2, 0.3, 0.5]),
        "element": st.just("triangle"), "smooth": st.booleans(), "triangulation": st.just("delaunay")})
    _fuzz(record_property, model_specs(ops=("single", "union", "difference")), opts, 60)


def test_case_deadline_stops_a_hang() -> None:
    """The per-case deadline really interrupts a case that does not return."""
    t0 = time.perf_counter()
    with pytest.raises(CaseTimeout):
        with_deadline(lambda: time.sleep(30), 0.2)
    assert time.perf_counter() - t0 < 5
    assert with_deadline(lambda: 42, 1.0) == 42
