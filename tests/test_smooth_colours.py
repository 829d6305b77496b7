"""meshing.smooth.greedy_sets: the smoothing's colouring (independent sets), checked against the
sequential greedy colouring it equals and against the Luby colouring it replaced."""

from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay

from meshing.smooth import greedy_sets, independent_sets


def _edges(n: int, seed: int) -> np.ndarray:
    pts = np.random.default_rng(seed).random((n, 2))
    T = Delaunay(pts).simplices
    return np.unique(np.sort(np.vstack([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]), axis=1), axis=0)


def _sequential(n: int, edges: np.ndarray, seed: int) -> np.ndarray:
    """The greedy colouring node by node in decreasing priority, each the smallest colour its coloured
    neighbours do not have (what the Jones-Plassmann rounds compute)."""
    prio = np.random.default_rng(seed).permutation(n)
    nb: list[list[int]] = [[] for _ in range(n)]
    for a, b in edges.tolist():
        nb[a].append(b)
        nb[b].append(a)
    colour = [-1] * n
    for v in np.argsort(-prio, kind="stable").tolist():
        taken = {colour[w] for w in nb[v]}
        c = 0
        while c in taken:
            c += 1
        colour[v] = c
    return np.array(colour)


def test_greedy_sets_is_the_sequential_greedy_colouring() -> None:
    for n, seed in ((300, 1), (2000, 2)):
        E = _edges(n, seed)
        c = greedy_sets(n, E)
        assert (c >= 0).all()
        assert not np.any(c[E[:, 0]] == c[E[:, 1]])
        assert np.array_equal(c, _sequential(n, E, 0))
        assert np.array_equal(c, greedy_sets(n, E))  # deterministic
        deg = np.bincount(E.ravel(), minlength=n)
        assert c.max() + 1 <= deg.max() + 1
        # fewer sets than the Luby rounds (one colour per round)
        assert c.max() + 1 < independent_sets(n, E).max() + 1


def test_greedy_sets_isolated_nodes_and_high_degree() -> None:
    # isolated nodes get colour 0; a hub of degree 70 (beyond the 62-colour mask) falls back to Luby
    assert np.array_equal(greedy_sets(5, np.zeros((0, 2), np.int64)), np.zeros(5, np.int64))
    hub = np.column_stack([np.zeros(70, np.int64), np.arange(1, 71)])
    ring = np.column_stack([np.arange(1, 71), np.r_[np.arange(2, 71), 1]])
    E = np.vstack([hub, ring])
    c = greedy_sets(71, E)
    assert not np.any(c[E[:, 0]] == c[E[:, 1]])
    assert np.array_equal(c, independent_sets(71, E))
