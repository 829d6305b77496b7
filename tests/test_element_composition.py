"""meshing/generate.py ``_element_composition``: the points and Jacobians by ``weighted_points`` give the
bits of the ``np.einsum`` formulas they replaced (triangles: 7-point Dunavant; quads: 3x3 Gauss)."""

from __future__ import annotations

import numpy as np
import pytest

from meshing import generate as gen


class _Model:
    """Compositions that depend on every bit of the point (sign of zero included) and on the region."""

    n_materials = 3

    def compositions(self, pts: np.ndarray, reg: np.ndarray) -> np.ndarray:
        x, y = pts[:, 0], pts[:, 1]
        a = np.exp(-np.abs(np.sin(3.0 * x + 1.0 / (y + 1e-3 * np.signbit(y) + 7.0)))) * (1 + reg)
        b = np.cos(x * y) ** 2 + 0.1
        c = np.copysign(1.0, x) * 0.01 + 0.5
        s = a + b + c
        return np.column_stack([a / s, b / s, c / s])


def _reference(model, P, E, reg):
    """The einsum version (before session 11)."""
    k = model.n_materials
    X = P[E]
    if E.shape[1] == 3:
        bary, w = gen.DUNAVANT7
        pts = np.einsum("pc,mcd->mpd", bary, X)
        wts = np.broadcast_to(w, (len(E), len(w)))
    else:
        u, v = (gen._GU + 1) / 2, (gen._GV + 1) / 2
        N = np.column_stack([(1 - u) * (1 - v), u * (1 - v), u * v, (1 - u) * v])
        dNu = np.column_stack([-(1 - v), 1 - v, v, -v])
        dNv = np.column_stack([-(1 - u), -u, u, 1 - u])
        pts = np.einsum("pc,mcd->mpd", N, X)
        xu = np.einsum("pc,mcd->mpd", dNu, X)
        xv = np.einsum("pc,mcd->mpd", dNv, X)
        J = xu[..., 0] * xv[..., 1] - xu[..., 1] * xv[..., 0]
        wts = gen._GW[None, :] * J
        wts = wts / wts.sum(axis=1, keepdims=True)
    p = pts.shape[1]
    comp = model.compositions(pts.reshape(-1, 2), np.repeat(reg, p)).reshape(len(E), p, k)
    return np.einsum("mp,mpk->mk", wts, comp)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # random quads: some fold (Jacobians summing to 0)
def test_element_composition_has_the_bits_of_the_einsum_version() -> None:
    rng = np.random.default_rng(11)
    P = np.vstack([rng.uniform(-3, 3, (300, 2)), rng.uniform(1e5, 1e5 + 1, (100, 2)),
                   [[0.0, 0.0], [-0.0, -0.0], [0.0, -0.0], [-0.0, 1.0], [1e-300, -1e-300], [-2.0, 0.0]]])
    model = _Model()
    for c in (3, 4):
        E = np.vstack([rng.integers(0, len(P), (500, c)), len(P) - 6 + np.arange(c)[None, :] % 6,
                       len(P) - 1 - np.arange(c)[None, :]])
        reg = rng.integers(0, 3, len(E))
        got = gen._element_composition(model, P, E, reg)
        want = _reference(model, P, E, reg)
        # bit for bit (NaN where a random quad's Jacobians sum to 0 in both)
        assert got.shape == want.shape == (len(E), 3)
        assert np.array_equal(got.view(np.uint64), want.view(np.uint64))
    assert gen._element_composition(model, P, np.zeros((0, 3), np.int64), np.zeros(0, np.int64)).shape == (0, 3)
