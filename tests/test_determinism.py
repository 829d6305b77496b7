"""Determinism: the same model and options give byte-identical outputs in every format (.inp, .msh, .vtu,
.step + sidecar, the report JSON minus its timings), run after run in one process and across fresh
processes with different hash seeds (``PYTHONHASHSEED``), and the same mesh arrays from the API.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("build123d")

from hetcad.cli import main  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

MODEL = textwrap.dedent('''
    import build123d as bd
    from features.functions import Graded, Uniform
    from features.hft import Difference, Feature, Union
    from features.laws import Exponential, Quadratic, Smoothstep
    from features.materials import Material
    from features.sources import Source

    mats = [Material("steel", E=210e3, nu=0.3, density=7.8e-9, color=(0.6, 0.6, 0.7)),
            Material("ceramic", E=380e3, nu=0.25, density=3.9e-9, color=(0.9, 0.8, 0.2)),
            Material("binder", E=70e3, nu=0.33, density=2.7e-9, color=(0.2, 0.5, 0.3))]
    plate_face = bd.Rectangle(4, 2, align=(bd.Align.MIN, bd.Align.MIN)).faces()[0]
    left = [e for e in plate_face.edges() if abs(e.center().X) < 1e-9][0]
    right = [e for e in plate_face.edges() if abs(e.center().X - 4) < 1e-9][0]
    g = Graded([Source(left, (1, 0, 0), law=Exponential(1.5), name="left"),
                Source(right, (0, 1, 0), name="right"),
                Source((2.0, 2.0), (0, 0, 1), law=Smoothstep(), name="top")], law=Quadratic())
    plate = Feature(plate_face, g, "plate", edges={"fixed": left, "load": right})
    inc = Feature(bd.Pos(1.2, 0.9) * bd.Circle(0.45), Uniform((0.2, 0.5, 0.3)), "inclusion")
    hole = Feature(bd.Pos(3.0, 1.0) * bd.Circle(0.3), Uniform((1, 0, 0)), "hole")
    model = Difference(Union(plate, inc, overlap="blend"), hole).evaluate(mats, name="det")
    mesh_options = {"resolution": 4, "alpha": 0.15}
''')

OUTPUTS = ("m.inp", "m.msh", "m.vtu", "m.step")


def _argv(model: Path, d: Path) -> list[str]:
    argv = ["mesh", str(model), "--quiet", "--report", str(d / "report.json")]
    for name in OUTPUTS:
        argv += ["-o", str(d / name)]
    return argv


def _contents(d: Path) -> dict[str, bytes]:
    out = {}
    for p in sorted(d.iterdir()):
        data = p.read_bytes()
        if p.name == "report.json":
            rep = json.loads(data)
            assert set(rep["seconds"]) >= {"total"}
            rep.pop("seconds")
            data = json.dumps(rep, sort_keys=True).encode()
        out[p.name] = data
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, dict[str, bytes]]:
    base = tmp_path_factory.mktemp("det")
    model = base / "model.py"
    model.write_text(MODEL)
    results = {}
    for tag in ("inproc1", "inproc2"):
        d = base / tag
        d.mkdir()
        code = main(_argv(model, d), stdout=io.StringIO(), stderr=io.StringIO())
        assert code == 0
        results[tag] = _contents(d)
    for seed in ("0", "4242"):
        d = base / f"proc{seed}"
        d.mkdir()
        env = dict(os.environ, PYTHONHASHSEED=seed)
        p = subprocess.run([sys.executable, "-m", "hetcad", *_argv(model, d)], env=env, cwd=str(base),
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        results[f"proc{seed}"] = _contents(d)
    return results


def test_every_format_is_written(runs) -> None:
    names = sorted(runs["inproc1"])
    assert names == sorted([*OUTPUTS, "m.step.json", "report.json"])
    for name, data in runs["inproc1"].items():
        assert len(data) > 100, name


@pytest.mark.parametrize("other", ["inproc2", "proc0", "proc4242"])
def test_byte_identical(runs, other: str) -> None:
    ref = runs["inproc1"]
    got = runs[other]
    assert sorted(got) == sorted(ref)
    different = [name for name in ref if ref[name] != got[name]]
    assert not different, f"{other}: {different} differ from the first run"


def test_api_mesh_arrays_identical() -> None:
    """Two evaluations of the same tree and two meshings: identical arrays, sets and info counts."""
    import hetcad as hc

    ns1: dict = {}
    ns2: dict = {}
    exec(compile(MODEL, "model", "exec"), ns1)  # the test's own model source, not a loader
    exec(compile(MODEL, "model", "exec"), ns2)
    a = hc.mesh_model(ns1["model"], 4, 0.2, element="quad")
    b = hc.mesh_model(ns2["model"], 4, 0.2, element="quad")
    c = hc.mesh_model(ns1["model"], 4, 0.2, element="quad")
    for r in (b, c):
        assert np.array_equal(a.mesh.points, r.mesh.points)
        assert len(a.mesh.blocks) == len(r.mesh.blocks)
        for x, y in zip(a.mesh.blocks, r.mesh.blocks):
            assert x.kind == y.kind and np.array_equal(x.nodes, y.nodes)
        assert np.array_equal(a.mesh.element_region, r.mesh.element_region)
        assert np.array_equal(a.mesh.node_composition, r.mesh.node_composition)
        assert list(a.mesh.node_sets) == list(r.mesh.node_sets)
        for k in a.mesh.node_sets:
            assert np.array_equal(a.mesh.node_sets[k], r.mesh.node_sets[k])
        for k in ("level", "anchor", "type", "region", "dmax"):
            assert np.array_equal(getattr(a.balanced, k), getattr(r.balanced, k)), k
