"""Each fault on the CAN path gives a HAL fault within a stated bound.

| fault                                 | becomes                          | bound (see hal/canopen/supervision.py)   |
|---------------------------------------|----------------------------------|------------------------------------------|
| a device's heartbeat stops            | device_fault "heartbeat lost"    | heartbeat_timeout_ms + one tick          |
| EMCY from the valve (internal fault)  | device_fault "EMCY ..."          | the first read() after the EMCY;         |
|                                       |                                  | valve_failsafe with its next status TPDO |
|                                       |                                  | (<= 10 SYNCs)                            |
| the sensor's PDOs stop                | device_fault "TPDO missing"      | lockstep: exactly                        |
|                                       |                                  | N = ceil(pdo_timeout/period) write()s;   |
|                                       |                                  | real time N + 1 ticks                    |
| garbage: wrong-length frames on a PDO | device_fault "malformed frames"  | the bad_frame_limit-th frame; values     |
|                                       |                                  | never decoded                            |
| garbage: foreign ids                  | ignored, counted                 | never a fault                            |
| a burst of CAN error frames           | device_fault on every axis       | the bus_error_limit-th error frame       |
| a sensor loses its measurement        | device_fault "EMCY sensor error" | the first read() after its EMCY 0x7300   |
| bus silent                            | HalLinkError                     | real time: bus_silent_ms + one tick;     |
|                                       |                                  | lockstep: the first write() (after       |
|                                       |                                  | lockstep_timeout_ms)                     |
| bus-off (error frame)                 | HalLinkError                     | the first read() after it                |
| the daemon is killed                  | the valve's own RPDO time-out    | valve_rpdo_timeout_ms + 1 ms (emulator   |
|                                       | (EMCY 0x8250, spool fail-safe)   | loop); 20 ms here, 10 ms by default      |

Timing bounds on this noisy virtual machine get a stated slack for scheduling (SLACK_S).
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import can
import pytest

from hal import ValveCommand
from hal.canopen import pdo
from hal.canopen import protocol as P
from hal.errors import HalLinkError
from plant_emulator.can_face.devices import ValveNode
from plant_emulator.can_face.harness import InProcessCan

SLACK_S = 0.015  # scheduling slack of a loaded 2-core VM on top of a stated bound
REPO = Path(__file__).resolve().parents[3]


def _tick(b, cmds, sleep_s=0.001):
    b.write(cmds)
    s = b.read()
    if sleep_s:
        time.sleep(sleep_s)
    return s


def _cmds(n=2, current=0.0):
    return [ValveCommand(ax, current) for ax in ("x", "y")[:n]]


def test_heartbeat_stop_is_a_device_fault_after_the_consumer_timeout():
    with InProcessCan(["x", "y"], lockstep=True) as rig:
        b = rig.backend(heartbeat_ms=10, heartbeat_timeout_ms=30)
        for _ in range(30):
            assert not _tick(b, _cmds())[0].device_fault
        rig.call(lambda f: f.inject("heartbeat_stop", "x", "p_rod"))
        t0 = time.monotonic()
        while not b.read()[0].device_fault:
            _tick(b, _cmds())
            assert time.monotonic() - t0 < 1.0, "no fault within 1 s"
        dt = time.monotonic() - t0
        s = b.read()
        assert s[0].device_fault == "x rod pressure transmitter (node 4): heartbeat lost (none for 30 ms)"
        assert not s[1].device_fault  # the other axis is healthy
        assert 0.030 - 0.010 <= dt <= 0.030 + 0.001 + SLACK_S  # the last heartbeat came <= 10 ms before


def test_emcy_from_the_valve_is_a_device_fault_at_the_next_read():
    with InProcessCan(["x", "y"], lockstep=True) as rig:
        b = rig.backend()
        for _ in range(5):
            _tick(b, _cmds(current=0.002), 0)
        rig.call(lambda f: f.inject("valve_fault", "y", code=0x5000))
        s = _tick(b, _cmds(current=0.002), 0)  # the first tick after the EMCY was sent
        assert s[1].device_fault == "y valve (node 5): EMCY device hardware"
        assert not s[0].device_fault
        for n in range(1, 11):  # noqa: B007 - n is read after the loop: the SYNCs it took
            if _tick(b, _cmds(current=0.002), 0)[1].valve_failsafe:
                break
        assert b.read()[1].valve_failsafe and n <= 10  # the status TPDO comes every 10th SYNC
        assert rig.call(lambda f: f.applied_A[1]) == 0.0  # the fail-safe current (spool fail-safe)
        assert rig.call(lambda f: f.applied_A[0]) != 0.0


def test_sensor_pdos_stop_exactly_n_cycles():
    with InProcessCan(["x", "y"], lockstep=True) as rig:
        b = rig.backend(pdo_timeout_ms=5, lockstep_timeout_ms=20)
        for _ in range(3):
            _tick(b, _cmds(), 0)
        seq0 = b.read()[0].seq
        rig.call(lambda f: f.inject("pdo_stop", "x", "position"))
        writes = 0
        while not b.read()[0].device_fault:
            _tick(b, _cmds(), 0)
            writes += 1
            assert writes < 50
        s = b.read()[0]
        assert writes == 5  # ceil(5 ms / 1 ms) SYNCs unanswered
        assert s.device_fault == "x position sensor (node 2): TPDO 0x182 missing for 5 SYNC cycles"
        assert not s.position_valid
        assert s.seq == seq0 + 1  # no new measurement, but the fault is delivered as a new sample
        assert b.counters["lockstep_timeouts"] == 5  # waited for it until it was declared stale, not after
        rig.call(lambda f: f.clear("x", "position", "pdo_stop"))
        s = _tick(b, _cmds(), 0)[0]
        assert not s.device_fault and s.position_valid  # it answers again: the condition is gone


def test_wrong_length_garbage_is_never_decoded_and_becomes_a_fault():
    with InProcessCan(["x"], lockstep=True) as rig:
        b = rig.backend(bad_frame_limit=5)
        _tick(b, _cmds(1), 0)
        rig.call(lambda f: f.inject("garbage", "x", "p_head", what="wrong_length"))
        writes = 0
        while not b.read()[0].device_fault:
            s = _tick(b, _cmds(1), 0)[0]
            writes += 1
            truth = rig.call(lambda f: f.ax[0].p_head.live[(0x7130, 1)])
            assert s.p_head_counts == truth and s.p_head_valid  # the 8-byte garbage never reached the sample
            assert writes < 50
        assert writes == 5
        assert b.read()[0].device_fault.startswith("x head pressure transmitter (node 3): malformed frames")
        assert b.counters["bad"] == 5


def test_foreign_garbage_is_ignored():
    with InProcessCan(["x"], lockstep=True) as rig:
        b = rig.backend()
        rig.call(lambda f: f.inject("garbage", what="foreign", per_sync=4))
        for _ in range(100):
            s = _tick(b, _cmds(1, 0.001), 0)[0]
            assert not s.device_fault and s.valid
        assert b.counters["foreign"] >= 4 * 99
        assert rig.call(lambda f: f.counters["garbage_sent"]) >= 400


def test_bus_error_frames_are_a_fault_on_every_axis():
    with InProcessCan(["x", "y"], lockstep=True) as rig:
        b = rig.backend(bus_error_limit=10)
        _tick(b, _cmds(), 0)
        rig.call(lambda f: f.inject("bus_errors", per_sync=2))  # protocol-violation error frames
        writes = 0
        while not b.read()[0].device_fault:
            _tick(b, _cmds(), 0)
            writes += 1
            assert writes < 50
        assert writes == 5  # the 10th error frame
        assert [s.device_fault.startswith("CAN bus errors: 10 error frames") for s in b.read()] == [True, True]
        assert b.counters["error_frames"] == 10


def test_a_sensor_losing_its_measurement_sends_emcy():
    with InProcessCan(["x"], lockstep=True) as rig:
        b = rig.backend()
        _tick(b, _cmds(1), 0)
        rig.call(lambda f: f.inject("dropout", "x"))  # the magnet is lost
        s = _tick(b, _cmds(1), 0)[0]
        assert not s.position_valid and s.device_fault == "x position sensor (node 2): EMCY sensor error"
        rig.call(lambda f: f.clear("x", None, "dropout"))
        s = _tick(b, _cmds(1), 0)[0]
        assert s.position_valid and not s.device_fault  # EMCY 0x0000: error reset


def test_bus_silent_is_a_link_error_in_real_time():
    with InProcessCan(["x"], lockstep=False) as rig:
        b = rig.backend(bus_silent_ms=20)
        for _ in range(50):
            _tick(b, _cmds(1))
        rig.call(lambda f: f.inject("bus_silent"))
        t0 = time.monotonic()
        with pytest.raises(HalLinkError, match="CAN bus silent"):
            while time.monotonic() - t0 < 1.0:
                _tick(b, _cmds(1))
        dt = time.monotonic() - t0
        assert 0.020 - 0.002 <= dt <= 0.020 + 0.001 + SLACK_S


def test_bus_silent_in_lockstep_fails_the_first_tick():
    with InProcessCan(["x"], lockstep=True) as rig:
        b = rig.backend(lockstep_timeout_ms=30)
        for _ in range(3):
            _tick(b, _cmds(1), 0.025)  # pauses between lockstep ticks longer than bus_silent_ms are fine
        rig.call(lambda f: f.inject("bus_silent"))
        b.write(_cmds(1))  # waits 30 ms for TPDOs that never come
        with pytest.raises(HalLinkError, match="no TPDO from any device within 30 ms after SYNC"):
            b.read()


def test_bus_off_error_frame_is_a_link_error():
    with InProcessCan(["x"], lockstep=True) as rig:
        b = rig.backend(lockstep_timeout_ms=20)
        _tick(b, _cmds(1), 0)
        rig.call(lambda f: f.inject("bus_off"))
        b.write(_cmds(1))
        with pytest.raises(HalLinkError, match="bus-off"):
            b.read()
        assert b.counters["error_frames"] == 1


def test_valve_heartbeat_consumer_and_rpdo_deadline():
    sent = []
    v = ValveNode(1, lambda cid, data: sent.append((cid, data)), 0.0357)
    v.store[(0x1016, 1)] = ((127 << 16) | 50).to_bytes(4, "little")
    v.store[(0x1400, 5)] = (10).to_bytes(2, "little")
    v.on_nmt(P.NMT_START, 0.0)
    v.on_rpdo(pdo.valve_rpdo_layout().encode(0x0007, 1000), 0.000)
    v.on_sync_actuate()
    v.on_master_heartbeat(127, 0.000)
    assert v.dsm.state.name == "ACTIVE" and v.applied_current_A() > 0
    t = 0.0
    while v.fault_code == 0 and t < 0.2:  # RPDOs keep coming every 2 ms, the master's heartbeat does not
        t = round(t + 0.002, 6)
        v.on_rpdo(pdo.valve_rpdo_layout().encode(0x0007, 1000), t)
        v.timers(t)
    assert v.fault_code == P.EMCY_HEARTBEAT and 0.050 < t <= 0.052  # 50 ms consumer time
    assert v.dsm.state.name in ("FAULT_REACTION", "FAULT_DISABLED") and v.applied_current_A() == 0.0
    emcy = [d for cid, d in sent if cid == P.EMCY_BASE + 1]
    assert len(emcy) == 1 and int.from_bytes(emcy[0][:2], "little") == P.EMCY_HEARTBEAT
    # the RPDO deadline on its own: armed by the first RPDO, expires 10 ms after the last
    w = ValveNode(2, lambda cid, data: sent.append((cid, data)), 0.0357)
    w.store[(0x1400, 5)] = (10).to_bytes(2, "little")
    w.on_nmt(P.NMT_START, 0.0)
    w.timers(1.0)
    assert w.dsm.state.name == "INIT"  # never armed: no fault
    w.on_rpdo(pdo.valve_rpdo_layout().encode(0x0007, 0), 1.000)
    w.timers(1.0099)
    assert w.fault_code == 0
    w.timers(1.0101)
    assert w.fault_code == P.EMCY_RPDO_TIMEOUT


_DAEMON = textwrap.dedent("""
    import sys, time
    import hal
    from hal import ValveCommand
    host, port, channel = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    # generous supervision on our side (a loaded test machine), the valve's own time-out under test
    b = hal.create("can", ["x", "y"], {"interface": "socketcand", "host": host, "port": port,
                                       "channel": channel, "valve_rpdo_timeout_ms": 20, "bus_silent_ms": 5000,
                                       "pdo_timeout_ms": 500, "heartbeat_timeout_ms": 5000}, 1e-3)
    b.open()
    cmds = [ValveCommand("x", 0.004), ValveCommand("y", -0.004)]
    t = time.monotonic()
    healthy = k = 0
    while True:
        s = b.read()
        ok = not any(x.valve_failsafe or x.device_fault for x in s)
        healthy = healthy + 1 if ok else 0
        k += 1
        for c in cmds:  # a stall of this loop on a busy machine trips the valve: reset it (enable edges)
            c.enable = ok or k % 2 == 0
        b.write(cmds)
        if healthy == 300:
            print("running", flush=True)
        t += 0.001
        time.sleep(max(0.0, t - time.monotonic()))
""")


def test_killed_daemon_the_valve_goes_failsafe_on_its_own():
    from plant_emulator.control_channel import request
    from plant_emulator.process import can_emulator_process

    logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)
    with can_emulator_process(["x", "y"], seed=1, lockstep=False) as emu:
        monitor = can.Bus(interface="socketcand", host=emu.host, port=emu.port, channel=emu.channel, tcp_tune=True)
        env = dict(os.environ, PYTHONPATH=str(REPO))
        err = tempfile.TemporaryFile()
        child = subprocess.Popen([sys.executable, "-c", _DAEMON, emu.host, str(emu.port), emu.channel],
                                 stdout=subprocess.PIPE, stderr=err, env=env)
        try:
            assert child.stdout is not None
            line = child.stdout.readline()
            if line.strip() != b"running":
                err.seek(0)
                pytest.fail(f"the daemon process did not start: {err.read().decode(errors='replace')[-1500:]}")
            sp = pdo.setpoint_from_current(0.004, 0.0357)  # 4 mA of the 35.7 mA valve: 1836
            for _ in range(100):
                status = request(emu.host, emu.control_port, "status")
                if status["nodes"]["1"] == f"x valve OPERATIONAL ACTIVE setpoint {sp}":
                    break
                time.sleep(0.01)
            assert status["nodes"]["1"] == f"x valve OPERATIONAL ACTIVE setpoint {sp}"
            os.kill(child.pid, signal.SIGKILL)
            last_rpdo = emcy = None
            deadline = time.monotonic() + 2.0
            while emcy is None and time.monotonic() < deadline:
                msg = monitor.recv(0.1)
                if msg is None:
                    continue
                if msg.arbitration_id == P.RPDO1_BASE + 1:
                    last_rpdo = msg.timestamp
                elif msg.arbitration_id == P.EMCY_BASE + 1:
                    emcy = msg
        finally:
            if child.poll() is None:
                child.kill()
            child.wait(5)
            err.close()
            monitor.shutdown()
        assert emcy is not None and last_rpdo is not None, "no EMCY from the x valve after the daemon died"
        assert int.from_bytes(emcy.data[:2], "little") == P.EMCY_RPDO_TIMEOUT
        dt = emcy.timestamp - last_rpdo  # both stamped by the emulator's bus (one clock)
        assert 0.020 <= dt <= 0.020 + 0.001 + SLACK_S, f"RPDO time-out reaction after {dt * 1e3:.1f} ms"
        time.sleep(0.05)
        status = request(emu.host, emu.control_port, "status")
        assert status["nodes"]["1"].startswith("x valve OPERATIONAL FAULT_DISABLED")
        assert status["nodes"]["5"].startswith("y valve OPERATIONAL FAULT_DISABLED")
        assert status["applied_current_A"] == [0.0, 0.0]  # both spools at their fail-safe position
        print(f"\nvalve RPDO time-out (20 ms) -> EMCY 0x8250 after {dt * 1e3:.2f} ms")
