"""meshing/delaunay.py: the region check's hits and the hole points' test without the STRtree query.

``_own_region_hits`` (the pieces of an element centroid's own region it meets) and ``_any_within``
(whether a hole point of the plain CDT lies within a piece) must give what the STRtree query with the
exact predicate gives, both by their bounds test per piece (few pieces) and by the tree (many): points
inside, outside, on a side, on a vertex and on a bounds line, in a piece's hole, of the other region.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from meshing import delaunay as dl


def _pieces() -> tuple[np.ndarray, np.ndarray]:
    ring = shapely.Polygon([(0, 0), (4, 0), (4, 4), (0, 4)], [[(1, 1), (3, 1), (3, 3), (1, 3)]])
    tri = shapely.Polygon([(4, 0), (6, 0), (4, 2)])
    inner = shapely.box(1, 1, 3, 3)  # fills the ring's hole
    other = shapely.box(5, 2, 7, 4)  # overlaps nothing; region 1
    polys = np.array([ring, tri, inner, other], dtype=object)
    preg = np.array([0, 0, 1, 1], np.int64)
    return polys, preg


def _points() -> np.ndarray:
    rng = np.random.default_rng(3)
    special = np.array([
        [0.5, 0.5], [2, 2], [4, 1], [4, 0], [5, 1], [5, 0.5], [6, 0], [0, 0], [4, 4], [0, 2], [1, 2], [3, 3],
        [7, 4], [5, 2], [6, 3], [-1, 2], [8, 8], [4.5, 1.6], [5.5, 0.4], [2, 0], [4, 2],
    ], dtype=np.float64)
    return np.vstack([special, rng.uniform(-1, 8, (400, 2)), np.round(rng.uniform(-1, 8, (200, 2)) * 2) / 2])


def _reference_hits(c, creg, polys, preg):
    pst = shapely.STRtree(polys)
    qi, pj = pst.query(shapely.points(c))
    hit = shapely.intersects_xy(polys[pj], c[qi, 0], c[qi, 1])
    qi, pj = qi[hit], pj[hit]
    own = preg[pj] == creg[qi]
    return set(zip(qi[own].tolist(), pj[own].tolist()))


@pytest.mark.parametrize("loop_pieces", [64, 0])
def test_own_region_hits_are_the_tree_query_hits_of_the_own_region(monkeypatch: pytest.MonkeyPatch,
                                                                   loop_pieces: int) -> None:
    monkeypatch.setattr(dl, "OWN_REGION_LOOP_PIECES", loop_pieces)
    polys, preg = _pieces()
    shapely.prepare(polys)
    c = _points()
    creg = np.arange(len(c)) % 2
    qi, pj = dl._own_region_hits(c, creg, polys, preg, shapely.bounds(polys), shapely.STRtree(polys))
    got = list(zip(qi.tolist(), pj.tolist()))
    assert len(got) == len(set(got))  # each pair once
    ref = _reference_hits(c, creg, polys, preg)
    assert set(got) == ref
    # (point, piece): (0.5, 0.5) inside the ring; (4, 1) on the ring's and the triangle's common side;
    # (5, 1) on the triangle's slanted side; (4, 4) the ring's corner, on its bounds; (5, 2) a corner of
    # the region-1 box; (2, 2) (region 1) in the inner box; (3, 3) (region 1) the inner box's corner;
    # (6, 0) the triangle's vertex
    assert {(0, 0), (2, 0), (2, 1), (4, 1), (8, 0), (13, 3), (1, 2), (11, 2), (6, 1)} <= set(got)
    # (4, 0) and (0, 0) (region 1) on the ring's corners: another region's piece is never a hit
    assert (3, 0) not in set(got) and (7, 0) not in set(got) and (3, 1) not in set(got)
    e = dl._own_region_hits(c[:0], creg[:0], polys, preg, shapely.bounds(polys), shapely.STRtree(polys))
    assert len(e[0]) == len(e[1]) == 0


@pytest.mark.parametrize("loop_pieces", [64, 0])
def test_any_within_is_the_tree_query_within(monkeypatch: pytest.MonkeyPatch, loop_pieces: int) -> None:
    monkeypatch.setattr(dl, "OWN_REGION_LOOP_PIECES", loop_pieces)
    polys, _ = _pieces()
    shapely.prepare(polys)
    pst = shapely.STRtree(polys)
    b = shapely.bounds(polys)
    c = _points()
    for k in range(len(c)):
        xy = c[k:k + 1]
        ref = bool(len(pst.query(shapely.points(xy), predicate="within")[0]))
        assert dl._any_within(xy, polys, b, pst) == ref, xy
    # on a side or a vertex only: not within (the interior); a point inside: within
    assert not dl._any_within(np.array([[0.0, 2.0], [4.0, 4.0], [6.0, 0.0], [8.0, 8.0]]), polys, b, pst)
    assert dl._any_within(np.array([[8.0, 8.0], [4.5, 0.5]]), polys, b, pst)
    assert not dl._any_within(np.zeros((0, 2)), polys, b, pst)
