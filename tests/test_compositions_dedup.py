"""features.model: HetObject.compositions evaluates each distinct (point, region) row of a call once;
the values are those of the row-by-row evaluation, bit for bit."""

from __future__ import annotations

import numpy as np

from features.model import HetObject
from test_box_split import _example


def test_compositions_of_repeated_rows_are_evaluated_once_bit_for_bit():
    """HetObject.compositions evaluates each distinct (point, region) row of a call once: the result
    equals the row-by-row evaluation (``_compositions``) bit for bit, outside points (NaN) included."""
    model = _example("turbine_blade").model
    rng = np.random.default_rng(3)
    x0, y0, x1, y1 = model.bounds
    base = np.column_stack([rng.uniform(x0, x1, 3000), rng.uniform(y0, y1, 3000)])
    pts = base[rng.integers(0, len(base), 9000)]  # many repeats
    reg = model.regions_of(pts)
    assert (reg < 0).any() and (reg >= 0).any()
    calls: list[int] = []

    class Counting(HetObject):
        def _compositions(self, points, regions=None):
            calls.append(len(points))
            return super()._compositions(points, regions)

    cls = model.__class__
    try:
        model.__class__ = Counting
        got = model.compositions(pts, reg)
        got_none = model.compositions(pts)  # regions from regions_of
    finally:
        model.__class__ = cls
    want = model._compositions(pts, reg)
    assert got.tobytes() == want.tobytes() and got_none.tobytes() == want.tobytes()
    assert calls == [len(np.unique(pts, axis=0))] * 2
