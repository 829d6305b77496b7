"""features.model: ``project`` on B-spline edges by Newton from a polyline seed (Extrema_LocateExtPC)
gives the closest points of the full search (Extrema_ExtPC, ``_exact_projection``)."""

from __future__ import annotations

import numpy as np

from meshcheck import exact_project
from test_box_split import _example


def test_located_projection_equals_full_search_on_the_blade_splines():
    model = _example("turbine_blade").model
    rng = np.random.default_rng(5)
    disc = model.discretise(1e-3, 0.5)
    lo, hi = np.array(model.bounds[:2]), np.array(model.bounds[2:])
    splines = [k for k, c in enumerate(disc.curves) if not c.straight and len(c.points) > 100]
    assert len(splines) >= 2  # the outer profile and the interface (the channels are circles)
    for k in splines:
        pts = disc.curves[k].points
        near = pts[rng.integers(0, len(pts), 400)] + rng.normal(0.0, 0.05, (400, 2))
        far = rng.uniform(lo, hi, (200, 2))
        x = np.vstack([near, far, pts[[0, -1]]])
        ids = np.full(len(x), k)
        fast = model.project(x, ids)
        ref = exact_project(model, x, ids)
        np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-9 * model.tolerances.size)
        # never farther than the full search's answer
        d_fast = np.hypot(*(x - fast).T)
        d_ref = np.hypot(*(x - ref).T)
        assert (d_fast <= d_ref + 1e-12 * model.tolerances.size).all()
