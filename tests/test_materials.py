"""Materials, composition checks and mixing rules (features/materials.py)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from features.materials import Material, MixingRule, check_compositions, mix_properties
from hetcad.errors import ModelError

STEEL = Material("steel", E=210e9, nu=0.3, density=7850, conductivity=50, expansion=12e-6, color="#ff8000")
ALU = Material("alu", E=70e9, nu=0.33, density=2700, conductivity=237, expansion=23e-6)
SIC = Material("sic", E=410e9, nu=0.14, density=3210, conductivity=120, expansion=4e-6)


# ------------------------------------------------------------------------------------------ Material
def test_hex_colour_is_normalised_and_round_trips() -> None:
    assert STEEL.color == (1.0, 128 / 255, 0.0)
    assert STEEL.hex_color == "#ff8000"
    d = json.loads(json.dumps(STEEL.to_dict()))
    assert Material.from_dict(d) == STEEL
    assert Material.from_dict(ALU.to_dict()) == ALU


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(E=0.0, nu=0.3), "E"),
        (dict(E=-1.0, nu=0.3), "E"),
        (dict(E=float("nan"), nu=0.3), "E"),
        (dict(E=1.0, nu=0.5), "nu"),
        (dict(E=1.0, nu=-1.0), "nu"),
        (dict(E=1.0, nu=0.3, density=-1.0), "density"),
        (dict(E=1.0, nu=0.3, conductivity=-2.0), "conductivity"),
        (dict(E=1.0, nu=0.3, expansion=float("inf")), "expansion"),
        (dict(E=1.0, nu=0.3, color=(1.2, 0, 0)), "color"),
        (dict(E=1.0, nu=0.3, color="#12345"), "color"),
        (dict(E=1.0, nu=0.3, color=(0.1, 0.2)), "color"),
        (dict(E="1", nu=0.3), "E"),
    ],
)
def test_bad_material_names_material_and_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ModelError) as info:
        Material("mat_x", **kwargs)
    assert "mat_x" in str(info.value) and field in str(info.value)


def test_from_dict_is_strict() -> None:
    d = STEEL.to_dict()
    with pytest.raises(ModelError, match="unknown keys.*'young'"):
        Material.from_dict({**d, "young": 1})
    with pytest.raises(ModelError, match="E"):
        Material.from_dict({**d, "E": "210e9"})
    with pytest.raises(ModelError, match="missing key 'nu'"):
        Material.from_dict({"name": "a", "E": 1.0})
    with pytest.raises(ModelError, match="color"):
        Material.from_dict({**d, "color": 3})


# -------------------------------------------------------------------------------- check_compositions
def test_check_compositions_normalises() -> None:
    c = check_compositions([[0.5, 0.5 + 5e-10], [1.0 + 1e-13, -1e-13]], 2, "here")
    assert c.shape == (2, 2) and c.dtype == np.float64
    np.testing.assert_allclose(c.sum(axis=1), 1.0, rtol=0, atol=1e-15)
    assert (c >= 0).all() and (c <= 1).all()
    assert check_compositions([0.2, 0.8], 2, "one").shape == (1, 2)


@pytest.mark.parametrize(
    "c, pattern",
    [
        ([[0.5, 0.5], [0.4, 0.5]], r"feature 'plate'.*row 1 .*sums to"),
        ([[0.5, 0.5], [1.2, -0.2]], r"feature 'plate'.*row 1 .*outside \[0, 1\]"),
        ([[0.5, 0.5], [float("nan"), 1.0]], r"feature 'plate'.*row 1 .*not finite"),
        ([[0.5, 0.3, 0.2]], r"feature 'plate'.*shape \(n, 2\)"),
        ([[[0.5, 0.5]]], r"feature 'plate'.*shape"),
    ],
)
def test_bad_compositions(c: list, pattern: str) -> None:
    with pytest.raises(ModelError, match=pattern):
        check_compositions(c, 2, "feature 'plate'")


# ------------------------------------------------------------------------------------ mixing rules
def test_voigt_and_reuss_against_hand_values() -> None:
    c = np.array([[1.0, 0.0], [0.0, 1.0], [0.25, 0.75]])
    v = mix_properties(c, [STEEL, ALU], MixingRule.VOIGT)
    r = mix_properties(c, [STEEL, ALU], "reuss")
    assert list(v) == ["E", "nu", "density", "conductivity", "expansion"]
    assert v["E"].tolist() == [210e9, 70e9, 0.25 * 210e9 + 0.75 * 70e9]
    np.testing.assert_allclose(v["nu"], [0.3, 0.33, 0.25 * 0.3 + 0.75 * 0.33], rtol=1e-15)
    np.testing.assert_allclose(r["E"], [210e9, 70e9, 1.0 / (0.25 / 210e9 + 0.75 / 70e9)], rtol=1e-14)
    np.testing.assert_allclose(r["E"][2], 84e9, rtol=1e-14)  # 1 / (1/840 + 3/280) GPa = 84 GPa
    for rule in MixingRule:
        p = mix_properties(c, [STEEL, ALU], rule)
        np.testing.assert_allclose(p["density"], [7850, 2700, 0.25 * 7850 + 0.75 * 2700], rtol=1e-15)
        np.testing.assert_allclose(p["conductivity"], [50, 237, 0.25 * 50 + 0.75 * 237], rtol=1e-15)
        np.testing.assert_allclose(p["expansion"], [12e-6, 23e-6, 0.25 * 12e-6 + 0.75 * 23e-6], rtol=1e-14)


def _hashin_shtrikman_lower(m: Material, i: Material, f: float) -> tuple[float, float]:
    """Independent reference: the Hashin-Shtrikman bound with the softer phase as reference (equal to
    Mori-Tanaka for a stiffer inclusion), in its textbook form."""
    km, gm = m.E / (3 * (1 - 2 * m.nu)), m.E / (2 * (1 + m.nu))
    ki, gi = i.E / (3 * (1 - 2 * i.nu)), i.E / (2 * (1 + i.nu))
    k = km + f / (1 / (ki - km) + 3 * (1 - f) / (3 * km + 4 * gm))
    g = gm + f / (1 / (gi - gm) + 6 * (1 - f) * (km + 2 * gm) / (5 * gm * (3 * km + 4 * gm)))
    return k, g


def test_mori_tanaka_against_hashin_shtrikman() -> None:
    fs = np.array([0.0, 0.1, 0.3, 0.5, 0.9])
    c = np.stack([1 - fs, fs], axis=1)
    mt = mix_properties(c, [ALU, SIC], MixingRule.MORI_TANAKA)
    assert mt["E"][0] == pytest.approx(ALU.E, rel=1e-14) and mt["nu"][0] == pytest.approx(ALU.nu, rel=1e-13)
    for j, f in enumerate(fs[1:], start=1):
        k, g = _hashin_shtrikman_lower(ALU, SIC, float(f))
        assert mt["E"][j] == pytest.approx(9 * k * g / (3 * k + g), rel=1e-12)
        assert mt["nu"][j] == pytest.approx((3 * k - 2 * g) / (2 * (3 * k + g)), rel=1e-12)
    # between the Reuss and Voigt bounds
    v = mix_properties(c, [ALU, SIC], "voigt")["E"]
    r = mix_properties(c, [ALU, SIC], "reuss")["E"]
    assert (mt["E"] <= v * (1 + 1e-12)).all() and (mt["E"] >= r * (1 - 1e-12)).all()
    # f = 1 gives the inclusion back
    one = mix_properties([[0.0, 1.0]], [ALU, SIC], "mori_tanaka")
    assert one["E"][0] == pytest.approx(SIC.E, rel=1e-13)


def test_mori_tanaka_phases() -> None:
    # three materials but only two used: fine, the lower-indexed is the matrix
    c = np.array([[0.7, 0.0, 0.3], [1.0, 0.0, 0.0]])
    p = mix_properties(c, [ALU, STEEL, SIC], "mori_tanaka")
    q = mix_properties(c[:, [0, 2]], [ALU, SIC], "mori_tanaka")
    np.testing.assert_array_equal(p["E"], q["E"])
    with pytest.raises(ModelError, match="two phases.*3 materials"):
        mix_properties([[0.5, 0.25, 0.25]], [ALU, STEEL, SIC], "mori_tanaka")
    with pytest.raises(ModelError, match="unknown"):
        mix_properties([[1.0, 0.0]], [ALU, SIC], "hill")
    with pytest.raises(ModelError, match="sums to"):
        mix_properties([[0.6, 0.6]], [ALU, SIC])


def test_vm305_voigt_composition_reproduces_exponential_modulus() -> None:
    beta = math.log(8.0)
    a, b = Material("A", E=1.0, nu=0.3), Material("B", E=8.0, nu=0.3)
    x = np.linspace(0, 1, 101)
    cb = np.expm1(beta * x) / 7.0
    e = mix_properties(np.stack([1 - cb, cb], axis=1), [a, b])["E"]
    np.testing.assert_allclose(e, np.exp(beta * x), rtol=1e-14)
