"""The import rules of DESIGN.md: meshing sees no OCCT and no features; features sees no meshing."""

from __future__ import annotations

import subprocess
import sys

import pytest

CHECK = """
import sys
import {module}
bad = sorted(m for m in sys.modules if m.split('.')[0] in {forbidden!r})
print(','.join(bad))
"""


@pytest.mark.parametrize(
    "module, forbidden",
    [
        ("meshing", ("OCP", "build123d", "cadquery", "features")),
        ("meshing.quadtree", ("OCP", "build123d", "cadquery", "features")),
        ("meshing.balance", ("OCP", "build123d", "cadquery", "features")),
        ("meshing.generate", ("OCP", "build123d", "cadquery", "features")),
        ("meshing.verify", ("OCP", "build123d", "cadquery", "features")),
        ("features", ("meshing",)),
        ("features.model", ("meshing",)),
        ("features.hft", ("meshing",)),
    ],
)
def test_layer_does_not_import(module: str, forbidden: tuple[str, ...]) -> None:
    out = subprocess.run(
        [sys.executable, "-c", CHECK.format(module=module, forbidden=forbidden)],
        capture_output=True, text=True, check=True,
    ).stdout.strip()
    assert out == "", f"{module} imports {out}"


def test_lower_layers_use_only_leaf_modules_of_hetcad() -> None:
    """features and meshing may import hetcad.errors and hetcad.tolerances only (both import nothing)."""
    code = (
        "import sys, features.model, meshing.generate\n"
        "print(','.join(sorted(m for m in sys.modules if m.startswith('hetcad.'))))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert set(filter(None, out.stdout.strip().split(","))) <= {"hetcad.errors", "hetcad.tolerances"}
