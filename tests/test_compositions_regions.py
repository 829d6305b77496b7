"""HetObject.compositions on points of several regions (and outside): the sorted-by-region path gives the
bits of each region's function evaluated on that region's points of the chunk, in their order."""

from __future__ import annotations

import build123d as bd
import numpy as np
import pytest

import features.model as fmodel
from features.functions import Graded, Uniform
from features.hft import Feature, Model, Union
from features.materials import Material
from features.sources import Source

MATS = [Material("A", E=100.0, nu=0.3), Material("B", E=200.0, nu=0.25)]


@pytest.fixture(scope="module")
def three():
    """A graded plate, a blended inclusion overlapping it and a separate uniform disc: 3 regions."""
    plate = bd.Rectangle(4, 3, align=bd.Align.MIN)
    left = [e for e in plate.edges() if abs(e.position_at(0.5).X) < 1e-9][0]
    g = Graded([Source(left, [1.0, 0.0]), Source((4.0, 1.5), [0.0, 1.0])])
    p = Feature(plate, g, "plate", edges={"left": left})
    inc = Feature(bd.Pos(3, 1.5) * bd.Circle(0.9), Uniform([0.0, 1.0]), "inc")
    far = Feature(bd.Pos(7, 1.5) * bd.Circle(0.5), Uniform([0.25, 0.75]), "far")
    return Model(Union(Union(p, inc, overlap="blend"), far), MATS)


def _reference(obj, pts, reg, chunk):
    """Chunk by chunk, each region's function on the chunk's points of that region (by mask)."""
    out = np.full((len(pts), obj.n_materials), np.nan)
    for s in range(0, len(pts), chunk):
        p, rg, o = pts[s : s + chunk], reg[s : s + chunk], out[s : s + chunk]
        for r in range(obj.n_regions):
            m = rg == r
            if m.any():
                o[m] = obj.region_functions[r].compositions(p[m], scale=obj.tolerances.size)
    return out


@pytest.mark.parametrize("chunk", [1, 7, 64, 1 << 15])
def test_mixed_regions_equal_per_region_masks_bit_for_bit(three, monkeypatch, chunk: int) -> None:
    assert three.n_regions == 3
    monkeypatch.setattr(fmodel, "_COMPOSITION_CHUNK", chunk)
    rng = np.random.default_rng(5)
    n = 700
    pts = rng.uniform([-0.5, -0.5], [8.0, 3.5], (n, 2))
    reg = rng.integers(-3, 3, n)  # every negative index is outside
    reg[100:200] = 1  # a run of one region (a whole chunk for small chunks: the one-region path)
    reg[300:400] = -1  # a run outside only
    reg[400:460] = 2
    got = three.compositions(pts, regions=reg)
    want = _reference(three, pts, reg, chunk)
    assert got.tobytes() == want.tobytes()
    assert np.isnan(got[reg < 0]).all() and not np.isnan(got[reg >= 0]).any()
    # the regions from the model's own lookup
    r2 = three.regions_of(pts)
    assert set(np.unique(r2).tolist()) == {-1, 0, 1, 2}
    assert three.compositions(pts).tobytes() == _reference(three, pts, r2, chunk).tobytes()
    assert three.compositions(pts[:0], regions=reg[:0]).shape == (0, 2)
