"""What one tick costs beyond its arithmetic (issue 13): no allocation that outlives it, no reference
cycle, no exception raised on a steady tick, an empty socket included, and (through ``TickSocket``)
no moment inside the tick where another thread can take the GIL.

The tick runs on the ``emulator`` backend in real-time mode against the emulator's own socket,
stepped by hand (``bench/_tick_rig.py``): the backend's receive path, the control step and
supervision of both axes, the write and the telemetry row, moving and holding. Timing figures are
``python -m bench tick-cost``'s, not asserts.
"""

from __future__ import annotations

import pytest

from bench._tick_rig import TickRig, tick_allocations, tick_exceptions, tick_gil_handoffs

pytestmark = pytest.mark.timeout(120)

TICKS = 10_000
# A tick that allocates something it keeps shows as one block per tick: TICKS blocks on its line.
# What a tick replaces (a float attribute: the new value may come from another line than the old
# one, or be a constant) moves a 24-byte block from line to line and nets to nothing; measured: at
# most 2 blocks on a line and +3..+8 in all over 10 000 ticks. One block per thousand ticks on a
# line, or one per two hundred in all, is growth.
LINE_GROWTH_BLOCKS = TICKS // 1000
NET_GROWTH_BLOCKS = TICKS // 200


# Both receive/send paths of the emulator backend: TickSocket (the default) and the socket methods.
@pytest.fixture(scope="module", params=[True, False], ids=["tick_socket", "socket_methods"])
def rig(request):
    with TickRig(tick_socket=request.param) as r:
        r.enable()
        assert (r.backend._tick is not None) == request.param
        yield r


def test_ten_thousand_ticks_leave_nothing_allocated_and_no_cycle(rig):
    # An 8 s move that starts before the 2 s warm-up: 6 s of the run moving, 4 s holding.
    rig.move([0.18, 0.12], duration_s=8.0)
    r = tick_allocations(rig, TICKS, warmup=2_000)
    assert r["faults"] == [0, 0], "the rig's axes faulted: the run is no steady tick"
    grown = [f"{where}: +{blocks} blocks (+{size} B)" for where, blocks, size in r["growth"]
             if blocks >= LINE_GROWTH_BLOCKS]
    assert not grown and r["net_blocks"] < NET_GROWTH_BLOCKS, (
        f"{TICKS} ticks left {r['net_blocks']} blocks allocated; lines that hold more than before:\n  "
        + "\n  ".join(grown or [f"{w}: +{b} blocks (+{s} B)" for w, b, s in r["growth"][:10]]))
    assert r["unreachable"] == 0, f"{TICKS} ticks made {r['unreachable']} objects in reference cycles"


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
