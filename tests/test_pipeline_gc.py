"""hetcad.pipeline.collector_paused: Python's cyclic collector does not run while meshing (a full
collection walks the ~370k objects the imports leave), and the process's own gc state is what it was
afterwards."""

from __future__ import annotations

import gc

import pytest

from hetcad.pipeline import collector_paused


@pytest.fixture(autouse=True)
def _gc_restored():
    was = gc.isenabled()
    gc.enable()
    yield
    (gc.enable if was else gc.disable)()


def test_paused_inside_and_back_on_after():
    assert gc.isenabled()
    with collector_paused():
        assert not gc.isenabled()
        with collector_paused():  # nested: the outer one owns the pause
            assert not gc.isenabled()
        assert not gc.isenabled()
    assert gc.isenabled()


def test_back_on_after_an_exception():
    with pytest.raises(RuntimeError):
        with collector_paused():
            raise RuntimeError("boom")
    assert gc.isenabled()


def test_a_collector_switched_off_by_the_caller_stays_off():
    gc.disable()
    with collector_paused():
        assert not gc.isenabled()
    assert not gc.isenabled()


def test_frozen_objects_of_the_caller_are_left_frozen():
    # a sentinel container frozen by the caller must still be frozen afterwards (frozen objects are not
    # in gc.get_objects()); comparing gc.get_freeze_count() before and after is not exact under
    # pytest-xdist, whose IO thread may free frozen objects in between (seen: off by 2)
    sentinel = [[0]]
    gc.freeze()
    try:
        assert not any(o is sentinel for o in gc.get_objects())
        with collector_paused():
            pass
        assert not any(o is sentinel for o in gc.get_objects())
        assert gc.get_freeze_count() > 0
    finally:
        gc.unfreeze()
    assert any(o is sentinel for o in gc.get_objects())  # (the check can see it when it is not frozen)


def test_mesh_model_pauses_the_collector_and_switches_it_back_on():
    from exload import example
    from hetcad.pipeline import mesh_model

    seen = []
    model = example("paper_h2", "gc").model
    r = mesh_model(model, 3, 0.3, progress=lambda stage, done, total: seen.append(gc.isenabled()))
    assert r.mesh.n_elements > 0
    assert seen and not any(seen)  # off during the stages
    assert gc.isenabled()
