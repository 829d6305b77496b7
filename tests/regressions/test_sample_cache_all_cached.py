"""meshing.smooth._SampleCache (tests/smooth_reference.py's since session 11): a request whose sample
points are all cached (no corner changed since the last evaluation) evaluates nothing and returns the
cached variations. It raised "cannot reshape array of
size 0" before (np.zeros((0, 1)).reshape(0, -1)); the cache only turns on when the probe finds the model
slow, so the fuzz hit it on a loaded machine only (helper-26, session 7)."""

from __future__ import annotations

import numpy as np

from smooth_reference import _SampleCache


def _field(pts: np.ndarray, reg: np.ndarray) -> np.ndarray:
    x, y = pts[:, 0], pts[:, 1]
    return np.stack([x * x + 0.5 * y, 1.0 - x * x - 0.5 * y], axis=1) + 0.0 * reg[:, None]


def test_all_points_cached_returns_the_cached_variations():
    calls = []

    def ev(pts, reg):
        calls.append(len(pts))
        return _field(pts, reg)

    X = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]])
    ids = np.array([0, 1])
    reg = np.array([0, 0])
    cache = _SampleCache(ev, (2, 0))
    cache.on = True  # as after a probe that found the model slow
    first = cache.variation(0, ids, X, reg)
    assert calls and calls[-1] > 0
    n_calls = len(calls)
    again = cache.variations([(0, ids, X.copy(), reg), (0, ids[:1], X[:1].copy(), reg[:1])])
    assert len(calls) == n_calls  # nothing evaluated
    np.testing.assert_array_equal(again[0], first)
    np.testing.assert_array_equal(again[1], first[:1])
    assert (first > 0).all()


def test_one_moved_corner_is_evaluated_again():
    cache = _SampleCache(_field, (1, 0))
    cache.on = True
    X = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])
    cache.variation(0, np.array([0]), X, np.array([0]))
    Y = X.copy()
    Y[0, 1] = [0.5, 0.0]
    moved = cache.variation(0, np.array([0]), Y, np.array([0]))
    fresh = _SampleCache(_field, (1, 0))
    fresh.on = False
    np.testing.assert_array_equal(moved, fresh.variation(0, np.array([0]), Y, np.array([0])))
