"""meshing.quality and meshing.plot_mesh: exact values on known elements, summaries, pictures."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from meshing.mesh import ElementBlock, Mesh
from meshing.plot_mesh import composition_colors, plot_mesh, plot_quality
from meshing.quality import (element_quality, quality_histograms, quality_summary, triangle_angles,
                             triangle_aspect_ratio, triangle_mean_ratio)
from hetcad.errors import MeshingError


def _mesh(points, blocks, k=2):
    points = np.asarray(points, float)
    m = sum(len(n) for _, n in blocks)
    comp = np.tile(np.eye(k)[0], (m, 1))
    comp[::2] = np.eye(k)[1]
    return Mesh(points, tuple(ElementBlock(kind, np.asarray(n)) for kind, n in blocks), np.zeros(m, int),
                np.full((len(points), k), 1.0 / k), comp, ("r",), tuple(f"m{i}" for i in range(k)))


def _one(p):
    p = np.asarray(p, float)
    return p[None, 0], p[None, 1], p[None, 2]


def test_equilateral():
    p = _one([(0, 0), (1, 0), (0.5, math.sqrt(3) / 2)])
    np.testing.assert_allclose(triangle_angles(*p), [[60, 60, 60]], atol=1e-12)
    np.testing.assert_allclose(triangle_mean_ratio(*p), [1.0], atol=1e-14)
    np.testing.assert_allclose(triangle_aspect_ratio(*p), [1.0], atol=1e-14)


def test_right_isosceles():
    p = _one([(0, 0), (1, 0), (0, 1)])
    np.testing.assert_allclose(triangle_angles(*p), [[90, 45, 45]], atol=1e-12)
    np.testing.assert_allclose(triangle_mean_ratio(*p), [math.sqrt(3) / 2], atol=1e-14)
    r = (2 - math.sqrt(2)) / 2  # inradius (a + b - c) / 2
    np.testing.assert_allclose(triangle_aspect_ratio(*p), [math.sqrt(2) / (2 * math.sqrt(3) * r)], rtol=1e-14)


def test_inverted_and_degenerate():
    assert triangle_mean_ratio(*_one([(0, 0), (0, 1), (1, 0)]))[0] < 0
    assert math.isinf(triangle_aspect_ratio(*_one([(0, 0), (1, 0), (2, 0)]))[0])


def test_element_quality_mixed_blocks():
    pts = [(0, 0), (1, 0), (1, 1), (0, 1), (2, 0)]
    mesh = _mesh(pts, [("quad", [[0, 1, 2, 3]]), ("triangle", [[1, 4, 2]])])
    q = element_quality(mesh)
    np.testing.assert_allclose(q["min_angle"], [90, 45], atol=1e-12)
    np.testing.assert_allclose(q["max_angle"], [90, 90], atol=1e-12)
    np.testing.assert_allclose(q["mean_ratio"], [math.sqrt(3) / 2, math.sqrt(3) / 2], atol=1e-14)
    s = quality_summary(mesh)
    json.dumps(s)
    assert s["n_elements"] == 2 and s["kinds"] == {"quad": 1, "triangle": 1}
    assert s["min_angle"]["min"] == pytest.approx(45)
    assert s["n_min_angle_below"] == {"10": 0, "20": 0, "30": 0}
    h = quality_histograms(mesh)
    assert h["min_angle"][0].sum() == 2


def test_composition_colors_mix():
    c = composition_colors(np.array([[1.0, 0.0], [0.5, 0.5]]), [(1, 0, 0), (0, 0, 1)])
    np.testing.assert_allclose(c, [[1, 0, 0], [0.5, 0, 0.5]])
    np.testing.assert_allclose(composition_colors(np.array([[0.0, 1.0]]), [(255, 0, 0), (0, 255, 0)]), [[0, 1, 0]])
    with pytest.raises(MeshingError, match="colors"):
        composition_colors(np.array([[1.0, 0.0]]), [(1, 0, 0)])


def test_plots_written_atomically(tmp_path):
    pts = [(0, 0), (1, 0), (1, 1), (0, 1)]
    mesh = _mesh(pts, [("triangle", [[0, 1, 2], [0, 2, 3]])])
    out = tmp_path / "mesh.png"
    plot_mesh(mesh, out, colors=[(1, 0, 0), (0, 0, 1)])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    q = tmp_path / "quality.png"
    plot_quality(mesh, q)
    assert q.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mesh.png", "quality.png"]  # no temporaries left
    # deterministic bytes
    out2 = tmp_path / "mesh2.png"
    plot_mesh(mesh, out2, colors=[(1, 0, 0), (0, 0, 1)])
    assert out.read_bytes() == out2.read_bytes()


def test_plots_get_an_ordinary_new_files_permissions(tmp_path):
    """The PNG's temporary file (mkstemp: mode 0600) gets the umask's permissions before the rename, as
    the decks and meshes written next to it do (a picture readable only by its owner was a surprise)."""
    import os
    import stat

    pts = [(0, 0), (1, 0), (1, 1), (0, 1)]
    mesh = _mesh(pts, [("triangle", [[0, 1, 2], [0, 2, 3]])])
    old = os.umask(0o022)
    try:
        out = tmp_path / "mesh.png"
        plot_mesh(mesh, out, colors=[(1, 0, 0), (0, 0, 1)])
        assert stat.S_IMODE(out.stat().st_mode) == 0o644
        os.umask(0o027)
        q = tmp_path / "quality.png"
        plot_quality(mesh, q)
        assert stat.S_IMODE(q.stat().st_mode) == 0o640
    finally:
        os.umask(old)
