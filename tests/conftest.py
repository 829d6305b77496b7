"""Shared pytest hooks.

Fuzz accounting: tests in ``tests/test_fuzz.py`` attach ``("fuzz", {"cases": n, "passed": p, "failed": f,
"errors": e})`` with ``record_property``; the counts travel with the test reports (also from pytest-xdist
workers) and the terminal summary prints one line ``fuzz: N cases, N passed, 0 failed``.
"""

from __future__ import annotations

from typing import Any

_FUZZ: dict[str, dict[str, int]] = {}


def pytest_runtest_logreport(report: Any) -> None:
    if report.when != "call":
        return
    for key, value in getattr(report, "user_properties", ()):
        if key == "fuzz" and isinstance(value, dict):
            _FUZZ[report.nodeid] = {k: int(v) for k, v in value.items()}


def pytest_terminal_summary(terminalreporter: Any, exitstatus: int, config: Any) -> None:
    if not _FUZZ:
        return
    tot = {k: sum(d.get(k, 0) for d in _FUZZ.values()) for k in ("cases", "passed", "failed", "errors", "known")}
    terminalreporter.write_sep("-", "fuzz summary")
    terminalreporter.write_line(
        f"fuzz: {tot['cases']} cases, {tot['passed'] - tot['known']} passed, {tot['failed']} failed"
        + (f", {tot['known']} known bug (see tests/regressions/)" if tot["known"] else "")
        + f" ({tot['passed'] - tot['errors'] - tot['known']} meshed and checked, {tot['errors']} raised a "
        f"clear HetcadError; "
        f"{len(_FUZZ)} fuzz tests)"
    )
