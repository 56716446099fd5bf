"""The ``emulator`` backend's receive path in real time (hal/backends/emulator.py ``_drain``), both
ways (``TickSocket``'s ``recvmmsg``, the socket's FIONREAD + ``recv_into``): the newest of several
waiting frames is the one read, a zero-length datagram (FIONREAD cannot tell it from none) does not
hold back the frames behind it, and more frames waiting than one ``recvmmsg`` takes are all read."""

from __future__ import annotations

import time

import pytest

from bench._tick_rig import TickRig

pytestmark = pytest.mark.timeout(60)


@pytest.fixture(params=[True, False], ids=["tick_socket", "socket_methods"])
def rig(request):
    with TickRig(tick_socket=request.param) as r:
        r.enable()
        yield r


def test_the_newest_of_the_waiting_frames_is_the_one_read(rig):
    for _ in range(3):
        rig.send_frame()
    rig.loop.tick(rig.clock.wait_next())
    assert [slot.sample.seq for slot in rig.loop.slots] == [rig.seq, rig.seq]
    assert rig.backend.counters["rx_stale"] == 0 and rig.backend.counters["rx_bad"] == 0


def test_an_empty_datagram_does_not_hold_back_the_frames_behind_it(rig):
    b = rig.backend
    frames = b.counters["frames"]
    rig.server.sock.sendto(b"", rig.server.peer)  # FIONREAD reads 0 for it, as for no datagram at all
    rig.send_frame()
    rig.loop.tick(rig.clock.wait_next())  # not overdue yet: the frame waits behind the empty one
    time.sleep(3 * rig.cfg.sample_period_s)  # now it is (2 periods): the backend probes
    rig.loop.tick(rig.clock.wait_next())
    assert b.counters["rx_bad"] == 1, b.counters  # the empty datagram, counted and dropped
    assert b.counters["frames"] == frames + 1 and rig.loop.slots[0].sample.seq == rig.seq
    rig.step()
    assert rig.faults() == [0, 0] and rig.loop.slots[0].sample.seq == rig.seq


def test_more_frames_than_one_receive_takes_are_all_read(rig):
    n = rig.backend.TICK_BUFFERS * 2 + 3  # three calls of recvmmsg
    for _ in range(n):
        rig.send_frame()
    frames = rig.backend.counters["frames"]
    rig.loop.tick(rig.clock.wait_next())
    assert rig.backend.counters["frames"] == frames + n and rig.loop.slots[0].sample.seq == rig.seq


def test_an_emulator_gone_from_its_port_is_a_link_error_naming_it(rig):
    from hal import HalLinkError

    b = rig.backend
    rig.server.sock.close()  # the port closes: the kernel answers our next datagram with a refusal
    cmds = rig.loop.commands
    with pytest.raises(HalLinkError, match="connection refused"):
        for _ in range(50):  # the refusal comes back on the send or receive after the one it answers
            b.write(cmds)
            b.read()
            time.sleep(0.001)
