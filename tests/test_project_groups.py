"""features.model.HetObject.project on several curves at once: the straight and circular edges' closed
forms run on all their points together (``_project_closed_forms``) and give, bit for bit, each curve's own
call (the per-curve form, the previous behaviour of every call), in any mix with B-spline edges (Newton,
OCCT fallback), for points near the curves, far away, beyond the arcs' ends, and in the exact mode."""

from __future__ import annotations

import numpy as np
import pytest

import exload
import features.model as fm


def _near_and_far(model, ks, rng, n: int):
    """Points ``(m, 2)`` and their curve ids ``(m,)``, shuffled: near each curve of ``ks`` (0.1 % and 5 %
    of the model), its end points, and anywhere in the bounding box."""
    disc = model.discretise(1e-3, 0.5)
    size = model.tolerances.size
    lo, hi = np.array(model.bounds[:2]), np.array(model.bounds[2:])
    xs, ids = [], []
    for k in ks:
        pts = disc.curves[k].points
        for s in (1e-3, 5e-2):
            xs.append(pts[rng.integers(0, len(pts), n)] + rng.normal(0.0, s * size, (n, 2)))
        xs.append(pts[[0, -1]])
        xs.append(rng.uniform(lo, hi, (n, 2)))
        ids.append(np.full(3 * n + 2, k))
    x, i = np.vstack(xs), np.concatenate(ids)
    perm = rng.permutation(len(i))
    return x[perm], i[perm]


def _per_curve(model, x, ids) -> np.ndarray:
    out = np.empty_like(x)
    for k in np.unique(ids):
        m = ids == k
        out[m] = model.project(x[m], np.full(int(m.sum()), k))
    return out


def _check(model, ks, rng, n: int) -> None:
    x, ids = _near_and_far(model, ks, rng, n)
    together = model.project(x, ids)
    assert together.tobytes() == _per_curve(model, x, ids).tobytes()
    # fewer closed-form curves than _CLOSED_FORMS_TOGETHER: curve by curve, the same bits
    t = fm._CLOSED_FORMS_TOGETHER
    for sub in (ks[:1], ks[:2], ks[:t - 1], ks[:t], ks[:t + 1]):
        m = np.isin(ids, sub)
        assert model.project(x[m], ids[m]).tobytes() == together[m].tobytes()


@pytest.mark.parametrize("name", ["plate_holes_build123d", "turbine_blade", "paper_h2"])
def test_closed_forms_together_equal_each_curve_alone(name: str) -> None:
    model = exload.example(name, "project_groups").model
    rng = np.random.default_rng(len(name))
    kinds = [model._projection_data(k)[0] for k in range(len(model.edges))]
    ks = list(range(len(model.edges)))
    assert kinds.count(0) + kinds.count(1) >= fm._CLOSED_FORMS_TOGETHER
    _check(model, ks, rng, 25)
    lines, arcs = [k for k in ks if kinds[k] == 0], [k for k in ks if kinds[k] == 1]
    if len(arcs) >= fm._CLOSED_FORMS_TOGETHER:
        _check(model, arcs, rng, 40)
    if len(lines) >= fm._CLOSED_FORMS_TOGETHER:
        _check(model, lines, rng, 40)


def test_plate_has_lines_and_arcs_and_the_blade_splines() -> None:
    plate = exload.example("plate_holes_build123d", "project_groups").model
    kinds = {plate._projection_data(k)[0] for k in range(len(plate.edges))}
    assert kinds == {0, 1}
    blade = exload.example("turbine_blade", "project_groups").model
    kinds = [blade._projection_data(k)[0] for k in range(len(blade.edges))]
    assert kinds.count(2) == 2 and kinds.count(1) >= 3


def test_exact_mode_and_the_occt_newton_take_the_per_curve_path() -> None:
    model = exload.example("turbine_blade", "project_groups").model
    rng = np.random.default_rng(8)
    ks = list(range(len(model.edges)))
    x, ids = _near_and_far(model, ks, rng, 6)
    for attr, value in (("_exact_projection", True), ("numpy_projection", False)):
        old = getattr(model, attr)
        setattr(model, attr, value)
        try:
            assert model.project(x, ids).tobytes() == _per_curve(model, x, ids).tobytes()
        finally:
            setattr(model, attr, old)


def test_arc_points_beyond_the_ends_go_to_the_nearer_end() -> None:
    model = exload.example("plate_holes_build123d", "project_groups").model
    arcs = [k for k in range(len(model.edges)) if model._projection_data(k)[0] == 1]
    rng = np.random.default_rng(1)
    x, ids = _near_and_far(model, arcs, rng, 60)
    q = model.project(x, ids)
    kind, base, d1, d2, dd, rad, u0s, u1s, a0s, a1s = model._closed_form_tables()
    dv = x - base[ids]
    u = u0s[ids] + np.mod(np.arctan2(np.sum(dv * d2[ids], 1), np.sum(dv * d1[ids], 1)) - u0s[ids], 2 * np.pi)
    beyond = u > u1s[ids] + 1e-9
    if not beyond.any():
        pytest.skip("the plate's arcs are whole circles")
    ends = np.where((np.sum((x - a0s[ids]) ** 2, 1) <= np.sum((x - a1s[ids]) ** 2, 1))[:, None], a0s[ids], a1s[ids])
    np.testing.assert_array_equal(q[beyond], ends[beyond])
