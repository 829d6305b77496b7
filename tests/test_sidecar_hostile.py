"""Hostile sidecars and STEP files: every one is a LoadError naming the file and the JSON path, and no
code of any kind runs (features.sidecar, hetcad.load)."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import Any, Callable

import pytest

import hetcad as hc
from hetcad.errors import LoadError

pytest.importorskip("build123d")


@pytest.fixture(scope="module")
def pair(tmp_path_factory) -> Path:
    import build123d as bd

    from features.functions import Graded, Uniform
    from features.hft import Feature
    from features.laws import Linear
    from features.materials import Material
    from features.sources import Source

    mats = [Material("a", E=1.0, nu=0.3, color=(1, 0, 0)), Material("b", E=8.0, nu=0.3, color=(0, 0, 1))]
    left = bd.Rectangle(1, 1, align=(bd.Align.MIN, bd.Align.MIN))
    right = bd.Pos(1, 0) * bd.Rectangle(1, 1, align=(bd.Align.MIN, bd.Align.MIN))
    e_left = [e for e in left.faces()[0].edges() if abs(e.center().X) < 1e-9][0]
    g = Graded([Source(e_left, (1, 0)), Source((2.0, 0.5), (0, 1))], law=Linear())
    model = (Feature(left, g, "left", edges={"west": e_left}) | Feature(right, Uniform((0, 1)), "right")).evaluate(
        mats, name="two"
    )
    d = tmp_path_factory.mktemp("pair")
    hc.write_step(model, d / "part.step")
    return d / "part.step"


def _copy(pair: Path, tmp_path: Path) -> tuple[Path, Path]:
    step = tmp_path / "part.step"
    shutil.copy(pair, step)
    shutil.copy(str(pair) + ".json", str(step) + ".json")
    return step, Path(str(step) + ".json")


def _edit(pair: Path, tmp_path: Path, change: Callable[[dict[str, Any]], None]) -> tuple[Path, Path]:
    step, side = _copy(pair, tmp_path)
    doc = json.loads(side.read_text())
    change(doc)
    side.write_text(json.dumps(doc))
    return step, side


def _fails(path: Path, *fragments: str) -> str:
    with pytest.raises(LoadError) as info:
        hc.load(path)
    msg = str(info.value)
    for f in fragments:
        assert f in msg, msg
    return msg


def test_the_untouched_pair_loads(pair: Path, tmp_path: Path) -> None:
    step, side = _copy(pair, tmp_path)
    assert hc.load(step).region_names == ("left", "right")
    assert hc.load(side).named_edges.keys() == {"west"}


def test_truncated_json(pair: Path, tmp_path: Path) -> None:
    step, side = _copy(pair, tmp_path)
    text = side.read_text()
    side.write_text(text[: len(text) // 2])
    _fails(step, str(side), "not valid JSON (truncated or corrupt)")


def test_not_utf8(pair: Path, tmp_path: Path) -> None:
    step, side = _copy(pair, tmp_path)
    side.write_bytes(b"\xff\xfe{}")
    _fails(step, str(side), "not UTF-8")


@pytest.mark.parametrize(
    "change, where",
    [
        (lambda d: d["regions"][0].__setitem__("name", 5), "regions[0].name: expected a string"),
        (lambda d: d.__setitem__("regions", {"a": 1}), "regions: expected a list"),
        (lambda d: d["regions"][1].__setitem__("index", "1"), "regions[1].index: expected an integer"),
        (lambda d: d["regions"][1].__setitem__("index", True), "regions[1].index: expected an integer"),
        (lambda d: d["regions"][1].__setitem__("index", 0), "regions[1].index: region index 0 out of order"),
        (lambda d: d["regions"][0].__setitem__("sample_point", [0.5]), "regions[0].sample_point: list of 1"),
        (lambda d: d["tolerances"].__setitem__("size", -1.0), "tolerances.size: must be positive"),
        (lambda d: d["materials"][0].__setitem__("E", "big"), "materials[0]"),
        (lambda d: d["materials"][0].__setitem__("nu", 0.7), "materials[0]"),
        (lambda d: d.__setitem__("version", 2), "version: unsupported version 2"),
        (lambda d: d.__setitem__("format", "other"), "format: expected 'hetcad-sidecar'"),
        (lambda d: d.__setitem__("units", "furlong"), "units: unknown units 'furlong'"),
        (lambda d: d.pop("materials"), "(top level): missing key 'materials'"),
        (lambda d: d.__setitem__("extra", 1), "extra: unknown key 'extra'"),
        (lambda d: d["regions"][0].__setitem__("colour", 1), "regions[0].colour: unknown key 'colour'"),
        (lambda d: d.__setitem__("step_sha256", "xyz"), "step_sha256: expected 64"),
        (lambda d: d["regions"][1]["function"].__setitem__("composition", [0.5, 0.2]), "regions[1].function"),
        (lambda d: d["regions"][1]["function"].__setitem__("composition", [0.2, 0.3, 0.5]),
         "regions[1].function: the function has 3 materials, the sidecar lists 2"),
        (lambda d: d["regions"][1]["function"].__setitem__("type", "os.system"),
         "regions[1].function: material function type 'os.system' is unknown"),
        (lambda d: d["named_edges"][0].__setitem__("curves", [[[0.0, 0.5]] * 65]),
         "named_edges[0].curves[0]: list of 65 items"),
        (lambda d: d["named_edges"][0].__setitem__("curves", [[[0.7, 0.2]]]),
         "named_edges[0].curves[0]: no edge"),
        (lambda d: d["regions"][0].__setitem__("sample_point", [5.0, 5.0]),
         "regions[0].sample_point: [5.0, 5.0] lies in no face"),
        (lambda d: d["regions"][0].__setitem__("name", "other"),
         "regions[0].name: 'other', but the STEP face there is named 'left'"),
    ],
)
def test_wrong_types_and_values(pair: Path, tmp_path: Path, change, where: str) -> None:
    step, side = _edit(pair, tmp_path, change)
    _fails(step, str(side), where)


def test_unknown_law_name(pair: Path, tmp_path: Path) -> None:
    def change(d: dict[str, Any]) -> None:
        d["regions"][0]["function"]["law"] = {"law": "foo"}

    step, side = _edit(pair, tmp_path, change)
    _fails(step, str(side), "regions[0].function.law.law: law 'foo' is unknown")


def test_unknown_law_name_in_a_source(pair: Path, tmp_path: Path) -> None:
    def change(d: dict[str, Any]) -> None:
        d["regions"][0]["function"]["sources"][1]["law"] = {"law": "quadratic", "rate": 2}

    step, side = _edit(pair, tmp_path, change)
    _fails(step, str(side), "regions[0].function.sources[1].law.law: law 'quadratic': unknown keys ['rate']")


@pytest.mark.parametrize(
    "token, fragment",
    [("NaN", "number NaN is not finite"), ("Infinity", "number Infinity"), ("-Infinity", "number -Infinity"),
     ("1e999", "number 1e999"), ("1e301", "number 1e301"), ("1" * 30, "number 111111"),
     ("1" * 5000, "number 111111")],
)
def test_huge_and_non_finite_numbers(pair: Path, tmp_path: Path, token: str, fragment: str) -> None:
    step, side = _copy(pair, tmp_path)
    doc = json.loads(side.read_text())
    doc["tolerances"]["size"] = "@@"
    side.write_text(json.dumps(doc).replace('"@@"', token))
    _fails(step, str(side), "tolerances.size: " + fragment)


def test_extremely_long_list(pair: Path, tmp_path: Path) -> None:
    from features.sidecar import MAX_LIST

    def change(d: dict[str, Any]) -> None:
        d["regions"][1]["function"]["composition"] = [0.0] * (MAX_LIST + 1)

    step, side = _edit(pair, tmp_path, change)
    _fails(step, str(side), f"regions[1].function.composition: list of {MAX_LIST + 1} items")


def test_deep_nesting(pair: Path, tmp_path: Path) -> None:
    def change(d: dict[str, Any]) -> None:
        x: Any = 0
        for _ in range(40):
            x = [x]
        d["named_edges"][0]["curves"] = x

    step, side = _edit(pair, tmp_path, change)
    _fails(step, str(side), "nested deeper than")


def test_pathologically_deep_nesting_does_not_crash(pair: Path, tmp_path: Path) -> None:
    step, side = _copy(pair, tmp_path)
    side.write_text("[" * 200000 + "]" * 200000)
    _fails(step, str(side), "nested")


def test_file_too_large(pair: Path, tmp_path: Path, monkeypatch) -> None:
    import features.sidecar

    step, side = _copy(pair, tmp_path)
    monkeypatch.setattr(features.sidecar, "MAX_BYTES", 100)
    _fails(step, str(side), "larger than 100")


def test_duplicate_keys(pair: Path, tmp_path: Path) -> None:
    step, side = _copy(pair, tmp_path)
    text = side.read_text()
    side.write_text(text.replace('"format": "hetcad-sidecar"', '"format": "hetcad-sidecar", "format": "x"', 1))
    _fails(step, str(side), "duplicate key 'format'")


@pytest.mark.parametrize("key", ["callable", "python", "code", "eval", "pickle", "module"])
def test_keys_asking_for_code(pair: Path, tmp_path: Path, key: str) -> None:
    def change(d: dict[str, Any]) -> None:
        d["regions"][0]["function"][key] = "os.system('touch pwned')"

    step, side = _edit(pair, tmp_path, change)
    _fails(step, str(side), f"regions[0].function.{key}: key {key!r} asks for code")
    assert not (tmp_path / "pwned").exists()


@pytest.mark.parametrize("key", ["__class__", "__reduce__", "_private", "a-b", "1x"])
def test_keys_that_are_not_identifiers(pair: Path, tmp_path: Path, key: str) -> None:
    def change(d: dict[str, Any]) -> None:
        d["materials"][0][key] = {"module": "os"}

    step, side = _edit(pair, tmp_path, change)
    _fails(step, str(side), f"materials[0][{key!r}]: key {key!r} is not a plain identifier")


@pytest.mark.parametrize(
    "name", ["../part.step", "/etc/passwd.step", "sub/part.step", "..\\part.step", "C:part.step", "..", "part.txt",
             "a\x00.step", ""]
)
def test_step_file_must_be_a_plain_name_beside_the_sidecar(pair: Path, tmp_path: Path, name: str) -> None:
    (tmp_path / "inner").mkdir()
    step, side = _edit(pair, tmp_path / "inner", lambda d: d.__setitem__("step_file", name))
    shutil.copy(step, tmp_path / "part.step")  # a real pair one directory up: must not be reached
    _fails(side, str(side), "step_file:")
    _fails(step, str(side), "step_file:")


def test_step_file_named_by_the_sidecar_must_exist(pair: Path, tmp_path: Path) -> None:
    step, side = _edit(pair, tmp_path, lambda d: d.__setitem__("step_file", "other.step"))
    _fails(side, str(side), "step_file: 'other.step' does not exist")
    _fails(step, str(side), "step_file: the sidecar belongs to 'other.step', not to 'part.step'")


def test_step_that_is_not_step(pair: Path, tmp_path: Path) -> None:
    step, side = _copy(pair, tmp_path)
    step.write_text("solid ascii\nendsolid\n")
    _fails(step, str(step), "not a STEP file")


def test_step_that_is_garbage_with_a_matching_hash(pair: Path, tmp_path: Path) -> None:
    step, side = _copy(pair, tmp_path)
    step.write_text("ISO-10303-21;\nHEADER;\ngarbage\n")
    doc = json.loads(side.read_text())
    doc["step_sha256"] = hashlib.sha256(step.read_bytes()).hexdigest()
    side.write_text(json.dumps(doc))
    _fails(step, str(step))


def test_step_without_its_sidecar(pair: Path, tmp_path: Path) -> None:
    step, side = _copy(pair, tmp_path)
    side.unlink()
    _fails(step, str(step), "no sidecar 'part.step.json'")


def test_missing_step_file(tmp_path: Path) -> None:
    _fails(tmp_path / "nothing.step", "nothing.step", "no such STEP file")
    _fails(tmp_path / "nothing.step.json", "nothing.step.json", "no such sidecar file")


def test_hash_mismatch(pair: Path, tmp_path: Path) -> None:
    step, side = _copy(pair, tmp_path)
    step.write_bytes(step.read_bytes().replace(b"ENDSEC;", b"ENDSEC; ", 1))
    _fails(step, str(side), "step_sha256:", "was changed")


def test_regions_count_mismatch(pair: Path, tmp_path: Path) -> None:
    def change(d: dict[str, Any]) -> None:
        d["regions"] = d["regions"][:1]

    step, side = _edit(pair, tmp_path, change)
    _fails(step, str(step), "holds 2 faces but the sidecar")


def test_loading_never_imports_modules_named_by_the_data(pair: Path, tmp_path: Path) -> None:
    import sys

    def change(d: dict[str, Any]) -> None:
        d["regions"][1]["function"]["type"] = "antigravity"

    step, side = _edit(pair, tmp_path, change)
    _fails(step, str(side))
    assert "antigravity" not in sys.modules
