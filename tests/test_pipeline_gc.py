"""hetcad.pipeline.long_lived_heap_frozen: the collector skips the pre-existing heap while meshing, and
the process's own gc state is what it was afterwards."""

from __future__ import annotations

import gc

import pytest

from hetcad.pipeline import long_lived_heap_frozen


@pytest.fixture(autouse=True)
def _clean_gc_state():
    was = gc.isenabled()
    gc.unfreeze()
    gc.enable()
    yield
    gc.unfreeze()
    (gc.enable if was else gc.disable)()


def test_frozen_inside_and_handed_back():
    kept = [object() for _ in range(10)]
    assert gc.get_freeze_count() == 0
    with long_lived_heap_frozen():
        assert gc.get_freeze_count() >= len(kept)
        # objects made inside stay collectable
        fresh = []
        fresh.append(fresh)
        assert gc.is_tracked(fresh)
    assert gc.get_freeze_count() == 0


def test_unfrozen_after_an_exception():
    with pytest.raises(RuntimeError):
        with long_lived_heap_frozen():
            assert gc.get_freeze_count() > 0
            raise RuntimeError("boom")
    assert gc.get_freeze_count() == 0


def test_a_process_freeze_is_left_alone():
    gc.freeze()
    n = gc.get_freeze_count()
    assert n > 0
    with long_lived_heap_frozen():
        assert gc.get_freeze_count() == n
    assert gc.get_freeze_count() == n  # not unfrozen by us


def test_collector_off_is_left_alone():
    gc.disable()
    with long_lived_heap_frozen():
        assert gc.get_freeze_count() == 0
    assert not gc.isenabled()
    assert gc.get_freeze_count() == 0


def test_mesh_model_leaves_no_frozen_objects():
    from exload import example
    from hetcad.pipeline import mesh_model

    r = mesh_model(example("paper_h2", "gc").model, 3, 0.3)
    assert r.mesh.n_elements > 0
    assert gc.get_freeze_count() == 0
    assert gc.isenabled()
