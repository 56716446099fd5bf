"""Real time on the CAN path (the face's plant on its own 1 ms clock): SYNC and event-timer TPDOs.

In one process the face's thread and the test share the GIL, so a tick can be a few ms late; the
valves' 10 ms RPDO deadline is therefore raised here (it is tested process-separated in
``test_can_faults.py``).
"""

from __future__ import annotations

import time

import pytest

from hal import ValveCommand
from plant_emulator.can_face.harness import InProcessCan

SLACK_S = 0.015


def _run(b, cmds, n, period_s=0.001):
    t = time.monotonic()
    fresh = 0
    last = b.read()[0].seq
    for _ in range(n):
        s = b.read()
        if s[0].seq != last:
            fresh += 1
            last = s[0].seq
        b.write(cmds)
        t += period_s
        now = time.monotonic()
        if t < now:
            t = now  # late (a stall of this VM): skip the missed ticks as the daemon's clock does, no burst
        time.sleep(t - now)
    return fresh


def test_sync_mode_in_real_time_moves_the_plant_and_stamps_the_sync():
    with InProcessCan(["x"], lockstep=False) as rig:
        b = rig.backend(valve_rpdo_timeout_ms=200)
        assert not b.lockstep
        x0 = b.read()[0].position_m
        fresh = _run(b, [ValveCommand("x", 0.003)], 300)
        s = b.read()[0]
        assert not s.device_fault and s.valid
        # A new sample (the answer to the previous SYNC) at most ticks. How many is a timing figure of
        # this machine (`python -m bench can`): a loaded 2-core VM late by a tick loses the answer's
        # tick (210 of 300 seen so), a broken SYNC path gives none.
        assert fresh >= 0.5 * 300, fresh
        assert s.position_m > x0 + 1e-3  # 3 mA extends the rod
        assert abs(s.t_s - b._sync_t_s) < 0.005  # stamped with the monotonic time of its SYNC
        b.safe()  # real time: with a SYNC, so it acts now, without another write()
        # the next SYNC's frames reach the emulator's thread within a tick or two on a quiet machine;
        # a loaded one may take longer, which is scheduling, not the backend (no further write()s here)
        deadline = time.monotonic() + 0.5
        while (state := rig.call(lambda f: (f.valves[0].dsm.state.name, f.applied_A[0]))) != ("DISABLED", 0.0):
            assert time.monotonic() < deadline, state
            time.sleep(0.001)


def test_event_timer_mode_and_its_staleness_bound():
    with InProcessCan(["x"], lockstep=False) as rig:
        b = rig.backend(sensor_transmission="event", pdo_timeout_ms=5, valve_rpdo_timeout_ms=500,
                        heartbeat_ms=1000, heartbeat_timeout_ms=3000)  # a 300 ms pause of our ticks below
        transmissions = rig.call(lambda f: [n.tpdo.transmission for n in f.nodes])
        assert transmissions == [10, 254, 254, 254]  # the sensors on their own 1 ms timers
        fresh = _run(b, [ValveCommand("x")], 200)
        assert fresh >= 0.5 * 200 and not b.read()[0].device_fault  # two free-running 1 ms clocks beat
        # The sensor's own 1 ms timer, whatever our ticks do: 300 ms with no tick at all, and the
        # TPDOs still came at about 1 kHz. The window is long and the floor low (40 %) because this
        # shared VM stalls a process for 20-30 ms now and then (tests/support/hil.py); the ceiling
        # catches TPDOs sent per tick on top of the timer. The rate itself is a bench figure.
        pdos0 = b.watches[1].pdo_count
        t0 = time.monotonic()
        time.sleep(0.3)
        b.read()
        expected = (time.monotonic() - t0) * 1000.0
        got = b.watches[1].pdo_count - pdos0
        assert 0.4 * expected <= got <= 1.1 * expected + 5, (got, expected)
        rig.call(lambda f: f.inject("pdo_stop", "x", "p_head"))
        t0 = time.monotonic()
        while not b.read()[0].device_fault:
            _run(b, [ValveCommand("x")], 1)
            assert time.monotonic() - t0 < 1.0
        dt = time.monotonic() - t0
        s = b.read()[0]
        assert s.device_fault == "x head pressure transmitter (node 3): TPDO 0x183 missing for 5 ms"
        assert not s.p_head_valid and s.p_rod_valid
        assert 0.005 - 0.001 <= dt <= 0.005 + 0.001 + SLACK_S


def test_real_time_sync_mode_stale_after_n_plus_one_ticks():
    with InProcessCan(["x"], lockstep=False) as rig:
        b = rig.backend(pdo_timeout_ms=3, valve_rpdo_timeout_ms=200)
        _run(b, [ValveCommand("x")], 50)
        rig.call(lambda f: f.inject("pdo_stop", "x", "position"))
        ticks = 0
        while not b.read()[0].device_fault:
            _run(b, [ValveCommand("x")], 1)
            ticks += 1
            assert ticks < 100
        assert b.read()[0].device_fault.endswith("TPDO 0x182 missing for 3 SYNC cycles")
        # the injection lands between two SYNCs: 3 unanswered SYNCs, each window closed by the next one
        assert 3 <= ticks <= 5


def test_a_configuration_that_does_not_fit_the_bus_is_refused_before_opening():
    from hal.errors import HalConfigError

    with InProcessCan(["x", "y"], lockstep=False) as rig, pytest.raises(HalConfigError, match="kbit/s"):
        rig.backend(bitrate=500_000)  # 826 kbit/s of frames on a 500 kbit/s bus


def test_a_pause_of_the_daemon_is_not_a_silent_bus():
    with InProcessCan(["x"], lockstep=False) as rig:
        # bus_silent 60 ms (not 20): a stall of this shared VM inside a run of ticks is a silent bus
        # for real; the pauses below are 150 ms, so a judge that counted them would still trip.
        b = rig.backend(bus_silent_ms=60, heartbeat_ms=1000, heartbeat_timeout_ms=3000, valve_rpdo_timeout_ms=500,
                        pdo_timeout_ms=50)
        time.sleep(0.15)  # between open() and the first tick, and no heartbeat on the bus meanwhile
        assert not b.read()[0].device_fault
        _run(b, [ValveCommand("x")], 20)
        time.sleep(0.15)  # a 150 ms stall of the loop: no SYNC went out, so no TPDO was due
        _run(b, [ValveCommand("x")], 20)
        assert not b.read()[0].device_fault
