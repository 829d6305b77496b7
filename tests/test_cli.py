"""The command line, called through main(argv) and once through the console script."""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hetcad.cli import main

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "examples" / "paper_h2.py"


def run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = main(argv, stdout=out, stderr=err)
    return code, out.getvalue(), err.getvalue()


def assert_bad_input(argv: list[str], *needles: str) -> str:
    code, _, err = run(argv)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def test_help_lists_commands() -> None:
    code, out, _ = run(["--help"])
    assert code == 0
    for cmd in ("mesh", "info", "export-step"):
        assert cmd in out
    for sub in ("mesh", "info", "export-step"):
        code, out, _ = run([sub, "--help"])
        assert code == 0 and "MODEL" in out


def test_no_command_prints_help_and_fails() -> None:
    code, out, _ = run([])
    assert code == 2 and "COMMAND" in out


def test_unknown_flag_is_one_line() -> None:
    assert_bad_input(["mesh", str(PAPER), "--frobnicate"], "unrecognized arguments")


def test_missing_file(tmp_path: Path) -> None:
    assert_bad_input(["mesh", str(tmp_path / "nope.py")], "nope.py", "no such file")


def test_model_file_without_model(tmp_path: Path) -> None:
    f = tmp_path / "empty.py"
    f.write_text("x = 1\n")
    assert_bad_input(["info", str(f)], "defines no 'model'")


def test_model_file_that_raises(tmp_path: Path) -> None:
    f = tmp_path / "boom.py"
    f.write_text("a = 1\nraise RuntimeError('kaboom')\n")
    line = assert_bad_input(["mesh", str(f), "-o", str(tmp_path / "o.vtu")], "kaboom", "boom.py:2")
    assert "RuntimeError" in line
    assert not (tmp_path / "o.vtu").exists()


def test_model_of_wrong_type(tmp_path: Path) -> None:
    f = tmp_path / "wrong.py"
    f.write_text("model = 42\n")
    assert_bad_input(["info", str(f)], "'model' is a int")


def test_syntax_error(tmp_path: Path) -> None:
    f = tmp_path / "syn.py"
    f.write_text("model = (\n")
    assert_bad_input(["info", str(f)], "syntax error")


@pytest.mark.parametrize("alpha", ["0", "-0.1", "nan", "inf", "abc"])
def test_bad_alpha(tmp_path: Path, alpha: str) -> None:
    out = tmp_path / "m.vtu"
    assert_bad_input(["mesh", str(PAPER), "--alpha", alpha, "-o", str(out)], "--alpha")
    assert not out.exists()


@pytest.mark.parametrize("res", ["0", "17", "-3", "2.5", "x"])
def test_bad_resolution(tmp_path: Path, res: str) -> None:
    out = tmp_path / "m.vtu"
    assert_bad_input(["mesh", str(PAPER), "--resolution", res, "-o", str(out)], "--resolution")
    assert not out.exists()


def test_unknown_output_extension(tmp_path: Path) -> None:
    out = tmp_path / "m.xyz"
    assert_bad_input(["mesh", str(PAPER), "-o", str(out)], "unknown output extension", ".xyz")
    assert not out.exists()


def test_unwritable_output_path(tmp_path: Path) -> None:
    out = tmp_path / "no" / "such" / "dir" / "m.vtu"
    assert_bad_input(["mesh", str(PAPER), "-o", str(out)], "does not exist")


def test_step_without_sidecar(tmp_path: Path) -> None:
    f = tmp_path / "part.step"
    f.write_text("ISO-10303-21;\nEND-ISO-10303-21;\n")
    assert_bad_input(["info", str(f)], "part.step")


def test_info_prints_summary() -> None:
    code, out, err = run(["info", str(PAPER)])
    assert code == 0, err
    assert "region" in out.lower() and "material" in out.lower()


def test_mesh_writes_every_format_and_report(tmp_path: Path) -> None:
    outs = [tmp_path / f"paper.{ext}" for ext in ("inp", "msh", "vtu")]
    report = tmp_path / "report.json"
    plot = tmp_path / "paper.png"
    argv = ["mesh", str(PAPER), "--resolution", "5", "--alpha", "0.2", "--report", str(report),
            "--plot", str(plot), "--quiet"]
    for o in outs:
        argv += ["-o", str(o)]
    code, out, err = run(argv)
    assert code == 0, err
    assert out == ""  # --quiet
    for o in outs:
        assert o.stat().st_size > 0
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads(report.read_text())
    for key in ("n_nodes", "n_elements", "n_quadrants", "n_cells", "resolution", "max_level", "alpha",
                "max_element_variation", "min_angle_deg", "max_aspect_ratio", "area_model",
                "area_mesh", "conforming", "seconds"):
        assert key in data, key
    assert set(data["n_quadrants"]) == {"void", "homo", "het_in", "het_bound"}
    assert set(data["n_cells"]) == {"homo_c", "het_c"}
    assert set(data["seconds"]) == {"model", "quadtree", "balance", "triangulate", "smooth", "export",
                                    "total"}
    assert data["resolution"] == 5 and data["alpha"] == 0.2
    assert data["conforming"] is True
    assert data["max_element_variation"] <= 0.2 + 1e-12
    assert abs(data["area_mesh"] - data["area_model"]) <= 1e-3 * data["area_model"]
    import meshio

    m = meshio.read(outs[2])
    assert sum(len(c.data) for c in m.cells) == data["n_elements"]


def test_summary_line_without_quiet(tmp_path: Path) -> None:
    code, out, err = run(["mesh", str(PAPER), "--resolution", "4", "--alpha", "0.3"])
    assert code == 0, err
    assert "elements" in out and len(out.strip().splitlines()) == 1
    assert err == ""  # not a terminal: no progress bar


def test_console_script_and_module(tmp_path: Path) -> None:
    exe = shutil.which("hetcad", path=os.path.dirname(sys.executable)) or shutil.which("hetcad")
    assert exe is not None, "console script hetcad is not installed"
    r = subprocess.run([exe, "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "mesh" in r.stdout
    r = subprocess.run([sys.executable, "-m", "hetcad", "info", str(tmp_path / "missing.py")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr


@pytest.mark.parametrize("element, kinds", [("triangle6", {"triangle6"}), ("quad", {"quad", "triangle"})])
def test_element_flag(tmp_path: Path, element: str, kinds: set[str]) -> None:
    out = tmp_path / "m.vtu"
    report = tmp_path / "r.json"
    code, _, err = run(["mesh", str(PAPER), "--resolution", "4", "--alpha", "0.3", "--element", element,
                        "-o", str(out), "--report", str(report), "--quiet"])
    assert code == 0, err
    import meshio

    assert {c.type for c in meshio.read(out).cells} <= kinds
    assert json.loads(report.read_text())["element"] == element


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_only_on_a_terminal_and_never_with_quiet() -> None:
    for quiet, expect_bar in ((False, True), (True, False)):
        out, err = io.StringIO(), _Terminal()
        argv = ["mesh", str(PAPER), "--resolution", "4", "--alpha", "0.3"] + (["--quiet"] if quiet else [])
        assert main(argv, stdout=out, stderr=err) == 0
        assert ("[" in err.getvalue() and "\r" in err.getvalue()) is expect_bar, err.getvalue()


def test_export_step_and_mesh_the_step(tmp_path: Path) -> None:
    step = tmp_path / "part.step"
    code, out, err = run(["export-step", str(PAPER), "-o", str(step)])
    assert code == 0, err
    assert step.exists() and Path(str(step) + ".json").exists()
    code, out, err = run(["info", str(step)])
    assert code == 0 and "region" in out.lower(), err
    code, _, err = run(["mesh", str(step), "--resolution", "4", "--alpha", "0.3", "-o",
                        str(tmp_path / "m.msh"), "--quiet"])
    assert code == 0, err


def test_corrupt_sidecar_is_one_line(tmp_path: Path) -> None:
    step = tmp_path / "part.step"
    assert run(["export-step", str(PAPER), "-o", str(step), "--quiet"])[0] == 0
    Path(str(step) + ".json").write_text("{ not json")
    out = tmp_path / "m.vtu"
    assert_bad_input(["mesh", str(step), "-o", str(out)], "part.step")
    assert not out.exists()


@pytest.mark.parametrize("option,value", [("past_depth", -1), ("max_level", 99)])
def test_bad_mesh_option_in_the_model_file_names_the_file(tmp_path: Path, option: str, value: int) -> None:
    """A value the mesher refuses in a model file's mesh_options: exit 2, one line naming the file and
    the option, and no output file written."""
    f = tmp_path / "opts.py"
    f.write_text(f"exec(open({str(PAPER)!r}).read().split('def main')[0])\n"
                 f"mesh_options = {{'resolution': 3, 'alpha': 0.3, {option!r}: {value}}}\n")
    out = tmp_path / "m.inp"
    line = assert_bad_input(["mesh", str(f), "-o", str(out), "--quiet"], "opts.py", option)
    assert line.startswith("hetcad: error: "), line
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["opts.py"]


@pytest.mark.parametrize("flag,value", [("--max-level", "x"), ("--max-level", "4.5"), ("--max-level", "3"),
                                        ("--max-level", "21"), ("--past-depth", "-1"), ("--past-depth", "9"),
                                        ("--past-depth", "two")])
def test_bad_depth_flags(tmp_path: Path, flag: str, value: str) -> None:
    """--max-level below the resolution (4 here) or past the quadtree's limit, --past-depth outside 0..8, or
    not integers: exit 2, one line naming the flag, nothing written."""
    out = tmp_path / "m.inp"
    line = assert_bad_input(["mesh", str(PAPER), "--resolution", "4", flag, value, "-o", str(out), "--quiet"],
                            flag)
    assert value in line, line
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_depth_flags_limits_agree_with_the_library() -> None:
    """The CLI's bounds and the default its help names are the library's own."""
    import hetcad.cli as cli
    from hetcad.errors import HetcadError
    from meshing.delaunay import DELAUNAY_PAST_DEPTH
    from meshing.quadtree import build_quadtree
    from meshing.triangulate import PAST_DEPTH_MAX

    assert cli.PAST_DEPTH_MAX == PAST_DEPTH_MAX and cli.PAST_DEPTH_DEFAULT == DELAUNAY_PAST_DEPTH
    exec(PAPER.read_text().split("def main")[0], ns := {})
    with pytest.raises(HetcadError, match="max_level"):
        build_quadtree(ns["model"], 4, 0.3, max_level=cli.MAX_LEVEL_MAX + 1)
    # the largest allowed value passes the check (a coarse alpha keeps the tree at the resolution)
    assert build_quadtree(ns["model"], 2, 10.0, max_level=cli.MAX_LEVEL_MAX).max_level == cli.MAX_LEVEL_MAX


def test_depth_flags_reach_the_mesher(tmp_path: Path) -> None:
    """--max-level 4 with --past-depth 0 stops at the limit (elements above alpha remain, as the report
    says); the default past depth refines them further: more elements, a smaller largest variation. The
    report states both values; the command-line values win over a model file's mesh_options."""
    reports = {}
    for extra in (["--past-depth", "0"], []):
        rep = tmp_path / f"r{len(extra)}.json"
        code, _, err = run(["mesh", str(PAPER), "--resolution", "4", "--alpha", "0.05", "--max-level", "4",
                            *extra, "--report", str(rep), "--quiet"])
        assert code == 0, err
        reports[len(extra)] = json.loads(rep.read_text())
    stop, past = reports[2], reports[0]
    assert stop["max_level"] == past["max_level"] == 4
    assert stop["past_depth"] == 0 and past["past_depth"] == 2
    assert stop["n_elements_above_alpha"] > 0
    assert past["n_elements"] > stop["n_elements"]
    assert past["max_element_variation"] < stop["max_element_variation"]
    f = tmp_path / "opts.py"
    f.write_text(f"exec(open({str(PAPER)!r}).read().split('def main')[0])\n"
                 "mesh_options = {'resolution': 4, 'alpha': 0.05, 'max_level': 6, 'past_depth': 2}\n")
    rep = tmp_path / "r.json"
    code, _, err = run(["mesh", str(f), "--max-level", "4", "--past-depth", "0", "--report", str(rep), "--quiet"])
    assert code == 0, err
    got = json.loads(rep.read_text())
    assert (got["max_level"], got["past_depth"], got["n_elements"]) == (4, 0, stop["n_elements"])


def test_smooth_flag_reaches_the_mesher(tmp_path: Path) -> None:
    """--smooth full / poorest / none is the scope the report states; none leaves the mesh unsmoothed
    (fewer moved nodes than poorest, which moves fewer than full: the mean smallest angle orders them), and
    a bad value is one line, exit 2, naming the flag."""
    got = {}
    for scope in ("full", "poorest", "none"):
        rep = tmp_path / f"{scope}.json"
        code, _, err = run(["mesh", str(PAPER), "--resolution", "5", "--alpha", "0.1", "--smooth", scope,
                            "--report", str(rep), "--quiet"])
        assert code == 0, err
        got[scope] = json.loads(rep.read_text())
    assert got["full"]["smoothing"] == "full" and got["poorest"]["smoothing"] == "poorest"
    assert got["none"]["smoothing"] is None
    assert {r["n_elements"] for r in got.values()} == {got["full"]["n_elements"]}  # smoothing adds nothing
    assert all(r["conforming"] and r["n_elements_above_alpha"] == 0 for r in got.values())
    assert_bad_input(["mesh", str(PAPER), "--smooth", "most"], "--smooth", "invalid choice")
