"""The collector watch counts collections and their pauses per generation, and resets per interval."""

import gc

from daemon.timing.gcwatch import GcWatch


def test_counts_a_forced_full_collection_and_resets_on_take():
    w = GcWatch().install()
    try:
        junk = [[i] for i in range(20000)]  # something for the collector to walk
        gc.collect(2)
        first = w.take()
        assert first["gc2_count"] >= 1 and first["gc2_max_ms"] > 0.0
        assert w.take()["gc2_count"] == 0
        del junk
    finally:
        w.remove()
    gc.collect(2)
    assert w.take()["gc2_count"] == 0  # removed: no longer counting
