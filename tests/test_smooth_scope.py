"""The smoothing scopes of ``generate_mesh`` / ``mesh_model`` (``smooth=True | "full" | "poorest" | False``,
meshing.generate.SMOOTHINGS): each triangulation's default, both scopes with both triangulations and with
quads, on a model that the examples also use (the plate with holes, resolution 5)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from hetcad.errors import HetcadError
from hetcad.pipeline import mesh_model
from meshing.quality import element_quality

sys.path.insert(0, str(Path(__file__).resolve().parent))
from meshcheck import check_conforming, check_fidelity, in_above_alpha_leaves  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ALPHA = 0.1


@pytest.fixture(scope="module")
def model():
    ns: dict = {}
    exec((ROOT / "examples" / "plate_holes_build123d.py").read_text().split("def main")[0], ns)
    return ns["model"]


def _min_angles(mesh) -> np.ndarray:
    return element_quality(mesh)["min_angle"]


def _run(model, **opts):
    r = mesh_model(model, 5, ALPHA, **opts)
    m = r.mesh
    problems = check_conforming(m) + check_fidelity(m, model, ALPHA, exclude=in_above_alpha_leaves(m, r.balanced))
    assert not problems, (opts, problems)
    return m


@pytest.mark.parametrize("triangulation,default", [("templates", "full"), ("delaunay", "poorest")])
def test_default_scope_per_triangulation(model, triangulation: str, default: str) -> None:
    """``smooth=True`` is the triangulation's own scope: the same mesh as asking for it by name."""
    m = _run(model, triangulation=triangulation)
    named = _run(model, triangulation=triangulation, smooth=default)
    assert m.info["smooth_scope"] == named.info["smooth_scope"] == default
    assert np.array_equal(m.points, named.points)
    assert all(np.array_equal(a.nodes, b.nodes) for a, b in zip(m.blocks, named.blocks))
    assert _run(model, triangulation=triangulation, smooth=False).info["smooth_scope"] is None


@pytest.mark.parametrize("triangulation", ["templates", "delaunay"])
def test_both_scopes_keep_the_guarantee_and_order_quality(model, triangulation: str) -> None:
    """Both scopes keep alpha and conformity (checked in _run), keep the smallest angle at the quality bound
    (26 degrees; the plate's worst element, at a hole, stays at 26.1-26.4 in every variant), and "full"
    moves more nodes than "poorest", which moves some: the mean smallest angle orders them (measured
    on this model at resolution 6: templates 42.64 / 41.61, delaunay 42.99 / 40.57 degrees)."""
    raw = _run(model, triangulation=triangulation, smooth=False)
    poor = _run(model, triangulation=triangulation, smooth="poorest")
    full = _run(model, triangulation=triangulation, smooth="full")
    moved_p = np.any(poor.points != raw.points, axis=1).sum()
    moved_f = np.any(full.points != raw.points, axis=1).sum()
    assert 0 < moved_p < moved_f
    a_raw, a_p, a_f = (_min_angles(m) for m in (raw, poor, full))
    assert min(a_p.min(), a_f.min()) >= 26.0 - 1e-9
    assert a_f.mean() > a_p.mean() > a_raw.mean()


def test_poorest_leaves_template_and_quad_nodes(model) -> None:
    """With the templates, "poorest" moves neither the nodes that only template elements use nor any quad
    node (as the full scope): every quad of the quad-dominant mesh keeps its corners."""
    raw = _run(model, element="quad", smooth=False)
    poor = _run(model, element="quad", smooth="poorest")
    quads = [b for b in poor.blocks if b.corners.shape[1] == 4]
    assert quads and len(quads[0].corners)
    qn = np.unique(quads[0].corners)
    assert np.array_equal(poor.points[qn], raw.points[qn])
    assert np.any(poor.points != raw.points)


@pytest.mark.parametrize("bad", ["most", "Full", 1.5, None])
def test_bad_scope_is_refused_before_any_work(model, bad) -> None:
    with pytest.raises(HetcadError, match="smooth must be True, False or one of"):
        mesh_model(model, 5, ALPHA, smooth=bad)


def test_poorest_without_a_quality_bound_still_smooths(model) -> None:
    """With ``min_angle=0`` (the templates' plain CDT pieces, no Triangle) "poorest" smooths the elements
    below the default 26 degrees, not below 0 + margin (at this resolution the smallest angle is 1.02: that
    would move nothing); no changed element loses angle below min(its angle before, 26), so the smallest
    angle does not drop; "full" (with flips) lifts it further (7.8 degrees here). The mean smallest angle
    may drop slightly (36.60 -> 36.49 here: the moves serve the poorest elements)."""
    raw = _run(model, min_angle=0, smooth=False)
    poor = _run(model, min_angle=0, smooth="poorest")
    full = _run(model, min_angle=0, smooth="full")
    a_raw, a_p, a_f = (_min_angles(m) for m in (raw, poor, full))
    assert np.any(poor.points != raw.points, axis=1).sum() > 10
    assert a_p.min() >= a_raw.min() - 1e-9 and a_f.min() > a_p.min()
