"""What one tick costs beyond its arithmetic (issue 13): no allocation that outlives it, no reference
cycle, no exception raised on a steady tick, an empty socket included, and (through ``TickSocket``)
no moment inside the tick where another thread can take the GIL.

The tick runs on the ``emulator`` backend in real-time mode against the emulator's own socket,
stepped by hand (``bench/_tick_rig.py``): the backend's receive path, the control step and
supervision of both axes, the write and the telemetry row, moving and holding; and once through
the loop thread's own ``ControlLoop.run`` with the ``RealTimeClock`` on a simulated time base
(``TickRig(realtime=True)``). Timing figures are ``python -m bench tick-cost``'s, not asserts.
"""

from __future__ import annotations

import pytest

from bench._tick_rig import TickRig, tick_allocations, tick_exceptions, tick_gil_handoffs

pytestmark = pytest.mark.timeout(120)

TICKS = 10_000


# Both receive/send paths of the emulator backend: TickSocket (the default) and the socket methods.
@pytest.fixture(scope="module", params=[True, False], ids=["tick_socket", "socket_methods"])
def rig(request):
    with TickRig(tick_socket=request.param) as r:
        r.enable()
        assert (r.backend._tick is not None) == request.param
        yield r


def _blocks_report(r: dict) -> str:
    return (f"{TICKS} ticks left {r['net_blocks']} blocks allocated by daemon/ and hal/ ({r['total_blocks']} "
            "by all code); lines whose count changed:\n  "
            + "\n  ".join(f"{w}: {b:+d} blocks ({s:+d} B)" for w, b, s in r["moved"][:12]))


def _assert_nothing_kept(r: dict) -> None:
    assert r["faults"] == [0, 0], "the rig's axes faulted: the run is no steady tick"
    # Exactly zero: a tick that keeps one object in ten thousand ticks fails here (the harness
    # makes the count exact while holding: bench/_tick_rig.py tick_allocations).
    assert r["net_blocks"] == 0 and r["total_blocks"] == 0, _blocks_report(r)
    assert r["unreachable"] == 0, f"{TICKS} ticks made {r['unreachable']} objects in reference cycles"


def test_ten_thousand_holding_ticks_leave_nothing_allocated_and_no_cycle(rig):
    _assert_nothing_kept(tick_allocations(rig, TICKS, move=False))


# Through ControlLoop.run the count is not exact: one float charged to the backend's receive
# (emulator.py, ``_last_rx_s``) is there after the window and not before in 2 of 8 runs, 0 in
# the others (measured, holding); not found why. A leak of one block per thousand ticks is 10.
RUN_SLACK_BLOCKS = 3


def test_the_loop_threads_run_keeps_no_more_than_a_float():
    # ControlLoop.run with the daemon's RealTimeClock (wait_next, the histograms, end_compute, the
    # overrun streak), on the rig's simulated time base: the loop thread's whole path.
    with TickRig(realtime=True) as rig:
        rig.enable()
        r = tick_allocations(rig, TICKS, move=False)
        assert rig.clock.overruns == 0
    assert r["faults"] == [0, 0], "the rig's axes faulted: the run is no steady tick"
    assert abs(r["total_blocks"]) <= RUN_SLACK_BLOCKS and abs(r["net_blocks"]) <= RUN_SLACK_BLOCKS, _blocks_report(r)
    assert all(size == 24 * blocks for _, blocks, size in r["moved"]), "blocks other than floats: " + _blocks_report(r)
    assert r["unreachable"] == 0, f"{TICKS} ticks made {r['unreachable']} objects in reference cycles"


# Moving, a value may end in a fresh float where it began in a shared one (tick_allocations): a
# handful of 24-byte blocks either way (measured -1 to +3 over all code), fewer than the 10 of
# one block per thousand ticks, the smallest leak this must see (20 blocks in the test below).
MOVING_SLACK_BLOCKS = 6


def test_ten_thousand_ticks_with_moves_keep_no_more_than_a_state_holds(rig):
    r = tick_allocations(rig, TICKS, move=True)
    assert r["faults"] == [0, 0], "the rig's axes faulted: the run is no steady tick"
    assert abs(r["total_blocks"]) <= MOVING_SLACK_BLOCKS, _blocks_report(r)
    assert all(size == 24 * blocks for _, blocks, size in r["moved"] if "/daemon/" in _ or "/hal/" in _), (
        "blocks other than floats moved: " + _blocks_report(r))
    assert r["unreachable"] == 0, f"{TICKS} ticks made {r['unreachable']} objects in reference cycles"


def test_the_harness_sees_one_block_kept_in_a_thousand_ticks(monkeypatch):
    # The measurement itself: a tick that keeps one small object every thousandth tick (a list
    # that grows, what a leak in the tick looks like) must read as 10 blocks, not as noise.
    from daemon.runtime import loop as loop_module

    kept: list = []
    real_record = loop_module.ControlLoop._record

    def leaky_record(self, t_s):
        real_record(self, t_s)
        if self.tick_count % 1000 == 0:
            kept.append((self.tick_count, t_s))

    with TickRig() as rig:
        rig.enable()
        monkeypatch.setattr(loop_module.ControlLoop, "_record", leaky_record)
        r = tick_allocations(rig, TICKS, move=False)
    # A 2-tuple and the float in it per thousand ticks: 20 blocks, the list's growth on top.
    assert r["net_blocks"] >= 2 * TICKS // 1000, _blocks_report(r)


def test_a_tick_raises_no_exception_with_a_frame_or_without(rig):
    # Every fourth tick finds the socket empty: the receive must say so without raising.
    rig.move([0.16, 0.14])
    seen = tick_exceptions(rig, 400, no_frame_every=4)
    assert rig.faults() == [0, 0]
    assert not seen, f"{len(seen)} exceptions in 400 ticks, first: " + "; ".join(sorted(set(seen))[:5])


def test_a_tick_through_the_tick_socket_never_hands_the_gil_over():
    # A thread waits for the GIL all through every tick: a tick that released it (a socket method,
    # an ioctl) would let it run there. Through TickSocket it waits until the tick is over. The
    # socket methods let it in during 15 of 100 ticks when measured; 2 allow for a VM stall.
    with TickRig(tick_socket=True) as rig:
        rig.enable()
        handed = tick_gil_handoffs(rig, 150)
        assert rig.faults() == [0, 0]
    assert handed <= 2, f"another thread ran Python inside {handed} of 150 ticks"
