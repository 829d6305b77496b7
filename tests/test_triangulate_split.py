"""meshing/triangulate.py: the region rings' long segments, split by the local leaf sides. The parts each
segment needs are summed for the segments of few samples in one table (``SPLIT_TABLE_WIDTH``) instead of
one segment at a time: the same sums bit for bit, so the same split points and meshes (the table of the
default width and one holding every segment compared with the loop over all, on an example with a
segment split and on one without)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

import meshing.triangulate as tr
from meshing.balance import balanced
from meshing.quadtree import build_quadtree

ROOT = Path(__file__).resolve().parents[1]


def _model(name: str):
    spec = importlib.util.spec_from_file_location(f"hetcad_split_{name}", ROOT / "examples" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.model


def test_row_cumsum_is_the_sequential_sum_of_each_row() -> None:
    """What the table relies on: cumsum along the rows of a zero-padded table ends, bit for bit, at the
    1-D cumsum of each row (sequential sums; np.sum would sum pairwise)."""
    rng = np.random.default_rng(5)
    rows = [rng.uniform(0, 1, n) * 10.0 ** rng.uniform(-3, 3, n) for n in rng.integers(1, 400, 60)]
    tab = np.zeros((len(rows), max(len(r) for r in rows)))
    for i, r in enumerate(rows):
        tab[i, : len(r)] = r
    assert np.array_equal(np.cumsum(tab, axis=1)[:, -1], [np.cumsum(r)[-1] for r in rows])


@pytest.mark.parametrize("name,res,alpha,split", [("paper_h2", 5, 0.1, True), ("plate_holes_build123d", 4, 0.1, False)])
@pytest.mark.parametrize("delaunay,width", [(False, None), (True, None), (False, 10**6)])
def test_split_table_gives_the_loops_mesh(monkeypatch: pytest.MonkeyPatch, name: str, res: int, alpha: float,
                                          split: bool, delaunay: bool, width: int | None) -> None:
    if width is not None:
        monkeypatch.setattr(tr, "SPLIT_TABLE_WIDTH", width)  # every long segment in the table
    model = _model(name)
    tree = balanced(build_quadtree(model, res, alpha), model)
    opts = {"ring_layers": None, "zone_area": math.inf} if delaunay else {}
    n_interp = []
    interp = np.interp

    def counted(*a, **k):
        n_interp.append(1)
        return interp(*a, **k)

    monkeypatch.setattr(tr.np, "interp", counted)
    a = tr.triangulate(model, tree, **opts)
    n_table = len(n_interp)
    monkeypatch.setattr(tr, "SPLIT_TABLE_WIDTH", 0)  # every long segment through the loop
    b = tr.triangulate(model, tree, **opts)
    assert (n_table > 0) == split  # a segment split (np.interp places its points) or none
    assert np.array_equal(a.points, b.points)
    assert np.array_equal(a.triangles, b.triangles)
    assert np.array_equal(a.tri_region, b.tri_region)
