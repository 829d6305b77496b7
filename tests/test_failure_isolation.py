"""Failure isolation: a user's law that raises, a kernel failure on one box, hostile files through the
CLI, and loading that never runs code.

Complements tests/test_sidecar_hostile.py (hostile sidecars through ``hetcad.load``) and tests/test_cli.py
(bad options, model files that raise): only what those do not cover is here.
"""

from __future__ import annotations

import ast
import builtins
import io
import marshal
import pickle
import textwrap
from pathlib import Path

import numpy as np
import pytest

bd = pytest.importorskip("build123d")

import hetcad as hc  # noqa: E402
from features.functions import Graded, Uniform  # noqa: E402
from features.hft import Feature, Union  # noqa: E402
from features.laws import Callable  # noqa: E402
from features.materials import Material  # noqa: E402
from features.model import HetObject  # noqa: E402
from features.sources import Source  # noqa: E402
from hetcad.cli import main  # noqa: E402
from hetcad.errors import HetcadError, ModelError  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
MATS = [Material("a", E=100.0, nu=0.3), Material("b", E=200.0, nu=0.3)]


def run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = main(list(argv), stdout=out, stderr=err)
    return code, out.getvalue(), err.getvalue()


def _plate(law=None):
    face = bd.Rectangle(2, 1, align=None).faces()[0]
    g = Graded([Source((-1, 0), (1, 0), name="cold"), Source((1, 0), (0, 1), law=law, name="hot")])
    return Union(Feature(face, g, "plate"),
                 Feature((bd.Pos(0.3, 0.1) * bd.Circle(0.2)).faces()[0], Uniform((0, 1)), "inc"))


# ------------------------------------------------------------------------------ a user's law raising
def _boom(t: np.ndarray) -> np.ndarray:
    if (t > 0.5).any():
        raise ZeroDivisionError("boom")
    return t


def test_callable_law_raising_names_the_law_and_source() -> None:
    model = _plate(Callable(_boom, name="mylaw")).evaluate(MATS)
    with pytest.raises(ModelError) as ei:
        hc.mesh(model, 3, 0.2)
    msg = str(ei.value)
    assert "mylaw" in msg and "'hot'" in msg and "ZeroDivisionError" in msg and "boom" in msg, msg


@pytest.mark.parametrize("fn,fragment", [
    (lambda t: np.full_like(t, np.nan), "not finite"),
    (lambda t: -t - 1.0, "negative weight"),
    (lambda t: t[:1], "shape"),
])
def test_callable_law_bad_values_name_the_source(fn, fragment: str) -> None:
    with pytest.raises(ModelError, match=fragment) as ei:
        hc.mesh(_plate(Callable(fn, name="weird")).evaluate(MATS), 3, 0.2)
    assert "'hot'" in str(ei.value)


LAW_MODEL = textwrap.dedent('''
    import build123d as bd
    from features.functions import Graded
    from features.hft import Feature
    from features.laws import Callable
    from features.materials import Material
    from features.sources import Source

    def boom(t):
        raise KeyError("no such weight")

    g = Graded([Source((0, 0), (1, 0), name="cold"), Source((2, 0), (0, 1), law=Callable(boom, name="mylaw"),
                name="hot")])
    model = Feature(bd.Rectangle(2, 1, align=(bd.Align.MIN, bd.Align.MIN)), g, "plate").evaluate(
        [Material("a", E=1.0, nu=0.3), Material("b", E=2.0, nu=0.3)])
''')


def test_cli_law_raising_is_exit_2_one_line_no_output(tmp_path: Path) -> None:
    src = tmp_path / "law.py"
    src.write_text(LAW_MODEL)
    out = tmp_path / "out.inp"
    code, stdout, stderr = run("mesh", str(src), "-o", str(out), "--resolution", "3", "--quiet")
    assert code == 2
    assert stderr.count("\n") == 1 and "mylaw" in stderr and "'hot'" in stderr, stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["law.py"]


# ------------------------------------------------------------------------------ kernel failure on a box
def _fail_at(model: HetObject, where: tuple[float, float], exc_type: type[BaseException]) -> HetObject:
    """The same HetObject whose ``box_cells`` raises for the (first) box containing ``where``."""

    class OneBadBox(HetObject):
        def box_cells(self, box):  # noqa: D401
            x0, y0, x1, y1 = (float(v) for v in np.asarray(box).reshape(4))
            if x0 <= where[0] <= x1 and y0 <= where[1] <= y1:
                raise exc_type(f"OCCT Common failed on box [{x0:.6g}, {y0:.6g}, {x1:.6g}, {y1:.6g}]")
            return super().box_cells(box)

        def box_cells_many(self, boxes):  # the quadtree's batched call goes through box_cells here
            return [self.box_cells(b) for b in boxes]

    model.__class__ = OneBadBox
    return model


def test_kernel_failure_on_one_box_propagates_with_its_location() -> None:
    model = _fail_at(_plate().evaluate(MATS), (0.5, 0.1), ModelError)
    with pytest.raises(ModelError) as ei:
        hc.mesh(model, 3, 0.2)
    msg = str(ei.value)
    assert "box [" in msg
    x0, y0, x1, y1 = (float(v) for v in msg.split("box [")[1].split("]")[0].split(","))
    assert x0 <= 0.5 <= x1 and y0 <= 0.1 <= y1


def test_real_common_failure_names_the_box() -> None:
    """The real code path: ``_common_faces`` (BRepAlgoAPI_Common not done) fails for one box."""
    model = _plate().evaluate(MATS)

    class NotDone(HetObject):
        def _common_faces(self, box_face, r):
            from features.geometry import shape_bounds

            b = shape_bounds(box_face)
            if b[0] <= 0.5 <= b[2] and b[1] <= 0.1 <= b[3]:
                raise ModelError(f"model {self.name!r}: OCCT Common of a box with region {r} failed")
            return super()._common_faces(box_face, r)

    model.__class__ = NotDone
    model.cells = "splitter"  # the Booleans' path (the default assembled cells use no Common here)
    with pytest.raises(ModelError) as ei:
        hc.mesh(model, 3, 0.2)
    assert "box [" in str(ei.value) or "box (" in str(ei.value), str(ei.value)


def test_batched_common_failure_falls_back_box_by_box() -> None:
    """When the one-Boolean-per-region batch of ``box_cells_many`` fails, every box is done on its own:
    the same mesh, byte for byte."""
    calls: list[int] = []

    class BatchFails(HetObject):
        def _common_many(self, box_faces, r):
            calls.append(len(box_faces))
            return None

    model = _plate().evaluate(MATS)
    model.__class__ = BatchFails
    model.split_boxes = False  # the Commons path (the default Splitter path is tested in test_box_split.py)
    model.cells = "splitter"  # (the default assembled cells use no Boolean here)
    m1 = hc.mesh(model, 4, 0.2)
    assert calls and max(calls) > 1
    ref_model = _plate().evaluate(MATS)
    ref_model.cells = "splitter"
    ref = hc.mesh(ref_model, 4, 0.2)
    assert np.array_equal(m1.points, ref.points)
    assert np.array_equal(m1.blocks[0].nodes, ref.blocks[0].nodes)


BOX_MODEL = textwrap.dedent('''
    import numpy as np
    import build123d as bd
    from features.functions import Uniform
    from features.hft import Feature, Union
    from features.materials import Material
    from features.model import HetObject
    from hetcad.errors import ModelError

    EXC = {exc}

    class OneBadBox(HetObject):
        def box_cells(self, box):
            x0, y0, x1, y1 = (float(v) for v in np.asarray(box).reshape(4))
            if x0 <= 0.5 <= x1 and y0 <= 0.1 <= y1:
                raise EXC(f"OCCT Common failed on box [{{x0:.6g}}, {{y0:.6g}}, {{x1:.6g}}, {{y1:.6g}}]")
            return super().box_cells(box)

        def box_cells_many(self, boxes):
            return [self.box_cells(b) for b in boxes]

    plate = Feature(bd.Rectangle(2, 1, align=None), Uniform((1, 0)), "plate")
    inc = Feature(bd.Pos(0.3, 0.1) * bd.Circle(0.2), Uniform((0, 1)), "inc")
    model = Union(plate, inc).evaluate([Material("a", E=1.0, nu=0.3), Material("b", E=2.0, nu=0.3)])
    model.__class__ = OneBadBox
''')


@pytest.mark.parametrize("exc,code,prefix", [("ModelError", 2, "hetcad: error: "),
                                             ("RuntimeError", 1, "hetcad: internal error: RuntimeError")])
def test_cli_kernel_failure_exit_code_and_no_half_written_files(tmp_path: Path, exc: str, code: int,
                                                                 prefix: str) -> None:
    """A library error -> exit 2, anything else -> exit 1; one line naming the box; no output files (not
    even temporaries) are left in the output directory."""
    src = tmp_path / "model.py"
    src.write_text(BOX_MODEL.format(exc=exc))
    outdir = tmp_path / "out"
    outdir.mkdir()
    outs = [str(outdir / n) for n in ("m.inp", "m.msh", "m.vtu", "m.step")]
    argv = ["mesh", str(src), "--resolution", "3", "--quiet", "--report", str(outdir / "r.json")]
    for o in outs:
        argv += ["-o", o]
    rc, stdout, stderr = run(*argv)
    assert rc == code, stderr
    assert stderr.startswith(prefix) and stderr.count("\n") == 1 and "box [" in stderr, stderr
    assert stdout == ""
    assert list(outdir.iterdir()) == []


def test_export_failure_leaves_no_partial_file(tmp_path: Path, monkeypatch) -> None:
    """An exception while a mesh file is being written leaves neither the file nor a temporary."""
    from hetcad import io as hio

    mesh = hc.mesh(_plate().evaluate(MATS), 3, 0.3)
    target = tmp_path / "m.vtu"
    import meshio

    def broken(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(meshio, "write", broken)
    monkeypatch.setattr(meshio.vtu, "write", broken, raising=False)
    try:
        hio.write(mesh, target)
    except (HetcadError, OSError):
        pass
    else:  # the writer does not use meshio: then the file must be complete and readable
        assert meshio.read(target).points.shape[0] == mesh.n_nodes
        return
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------ hostile files, CLI
@pytest.mark.parametrize("content", [b"", b"hello, this is not STEP\n", bytes(range(256)) * 4,
                                     b"ISO-10303-21;\nHEADER;\nENDSEC;\nDATA;\n#1=FOO(;\n"])
@pytest.mark.parametrize("name", ["bad.step", "bad.STP"])
def test_cli_info_on_a_file_that_is_not_step(tmp_path: Path, content: bytes, name: str) -> None:
    bad = tmp_path / name
    bad.write_bytes(content)
    code, stdout, stderr = run("info", str(bad))
    assert code == 2, stderr
    assert stderr.startswith("hetcad: error: ") and stderr.count("\n") == 1, stderr
    assert name in stderr
    assert stdout == ""


def test_cli_mesh_on_a_file_that_is_not_step_writes_nothing(tmp_path: Path) -> None:
    bad = tmp_path / "bad.step"
    bad.write_bytes(b"not step at all")
    code, _, stderr = run("mesh", str(bad), "-o", str(tmp_path / "o.inp"), "--quiet")
    assert code == 2 and stderr.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.step"]


def test_cli_step_that_is_a_directory(tmp_path: Path) -> None:
    d = tmp_path / "dir.step"
    d.mkdir()
    code, _, stderr = run("info", str(d))
    assert code == 2 and stderr.count("\n") == 1 and "not a file" in stderr


# ------------------------------------------------------------------------------ no code runs on load
@pytest.fixture(scope="module")
def pair(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("pair")
    path = d / "part.step"
    hc.write_step(_plate().evaluate(MATS), path)
    return path


def test_load_runs_without_eval_exec_pickle(pair: Path, monkeypatch) -> None:
    """eval/exec/compile, pickle and marshal trapped while loading a valid pair (after one warm-up load so
    that every lazy import has happened: importing compiles and unmarshals, loading must not)."""
    hc.load(pair)
    calls: list[str] = []

    def trap(name):
        def f(*a, **k):
            calls.append(name)
            raise AssertionError(f"{name} called while loading")
        return f

    monkeypatch.setattr(builtins, "eval", trap("eval"))
    monkeypatch.setattr(builtins, "exec", trap("exec"))
    monkeypatch.setattr(builtins, "compile", trap("compile"))
    for name in ("loads", "load", "Unpickler"):
        monkeypatch.setattr(pickle, name, trap(f"pickle.{name}"))
    monkeypatch.setattr(marshal, "loads", trap("marshal.loads"))
    try:
        model = hc.load(pair)
    finally:
        monkeypatch.undo()
    assert calls == []
    assert model.region_names == ("plate", "inc")
    m = hc.mesh(model, 3, 0.3)
    assert m.n_elements > 0


FORBIDDEN_CALLS = {"eval", "exec", "compile", "__import__", "execfile", "input"}
FORBIDDEN_MODULES = {"pickle", "cPickle", "dill", "cloudpickle", "marshal", "shelve", "importlib", "runpy",
                     "code", "codeop", "subprocess", "yaml"}


@pytest.mark.parametrize("rel", ["hetcad/loading.py", "features/sidecar.py"])
def test_loader_source_has_no_code_execution(rel: str) -> None:
    """Scan the loaders' syntax trees (not their strings: the sidecar checker lists 'eval' as a forbidden
    key): no call of eval/exec/compile/__import__, no import of pickle-like or import machinery."""
    bad = _code_execution((ROOT / rel).read_text(), rel)
    assert not bad, f"{rel}: " + "; ".join(bad)


def test_the_scanner_finds_code_execution() -> None:
    src = ("import pickle\nimport importlib.util\nfrom marshal import loads\nx = eval('1')\n"
           "builtins.exec('x')\npickle.loads(b'')\nf = __import__\nre.compile('ok')\n")
    bad = _code_execution(src, "sample")
    assert {int(b.split(":")[0].split()[1]) for b in bad} == set(range(1, 8)), bad  # not line 8


def _code_execution(text: str, rel: str) -> list[str]:
    tree = ast.parse(text, filename=rel)
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id in FORBIDDEN_CALLS:
                bad.append(f"line {node.lineno}: call of {f.id}")
            elif isinstance(f, ast.Attribute) and (
                    f.attr in ("eval", "exec", "__import__", "import_module")
                    or isinstance(f.value, ast.Name) and f.value.id in FORBIDDEN_MODULES | {"builtins"}):
                bad.append(f"line {node.lineno}: call of {ast.unparse(f)}")
        elif isinstance(node, ast.Import):
            bad += [f"line {node.lineno}: import {a.name}" for a in node.names
                    if a.name.split(".")[0] in FORBIDDEN_MODULES]
        elif isinstance(node, ast.ImportFrom):
            if (node.module or "").split(".")[0] in FORBIDDEN_MODULES:
                bad.append(f"line {node.lineno}: from {node.module} import ...")
        elif isinstance(node, ast.Name) and node.id in ("eval", "exec", "__import__") and \
                isinstance(node.ctx, ast.Load):
            bad.append(f"line {node.lineno}: reference to {node.id}")
    return bad
