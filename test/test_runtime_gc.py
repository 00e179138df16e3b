"""The startup heap is built with the collector paused and then frozen: no full collection
over it can stop the CAN thread for 0.1-0.3 s once the loops run."""
import gc

import pytest

from logspiral_ros.ros.runtime import build_frozen

pytestmark = pytest.mark.unit


def test_nodes_are_built_with_gc_paused_then_the_heap_is_frozen():
    seen, added = [], []

    def create():
        for k in range(3):
            seen.append(gc.isenabled())
            yield [k] * 1000                       # stands for a node and its tables
    gc.unfreeze()
    try:
        build_frozen(create, added.append)
        assert seen == [False, False, False] and len(added) == 3
        assert gc.isenabled() and gc.get_freeze_count() > 0
        # a full collection now scans only what was allocated since
        assert len(gc.get_objects()) < gc.get_freeze_count()
    finally:
        gc.unfreeze()


def test_a_failing_build_still_restores_the_collector():
    def create():
        yield 1
        raise ValueError('bad parameter')
    gc.unfreeze()
    try:
        with pytest.raises(ValueError):
            build_frozen(create, lambda node: None)
        assert gc.isenabled()
    finally:
        gc.unfreeze()
