"""The emulator as a separate process on loopback, through the ``emulator`` HAL backend.

Every emulator is started with an ephemeral port and always killed in ``finally``; each test has a
hard time-out. Timing bounds are loose on purpose: these VMs have ~1 ms p99.9 wake-up latency.
"""

from __future__ import annotations

import contextlib
import json
import select
import signal
import socket
import subprocess
import sys
import time

import pytest

import hal
from hal import HalLinkError, HalOpenError, wire
from hal.sample import ValveCommand

pytestmark = pytest.mark.timeout(30)

AXES = ["x", "y"]


@contextlib.contextmanager
def emulator(*extra: str, lockstep: bool = True, seed: int = 11):
    args = [sys.executable, "-m", "plant_emulator", "serve", "--port", "0", "--seed", str(seed), *extra]
    if lockstep:
        args.append("--lockstep")
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 15.0)
        assert ready, "emulator did not start within 15 s"
        line = proc.stdout.readline()
        assert line, f"emulator exited: {proc.stderr.read()}"
        info = json.loads(line)
        assert info["event"] == "listening"
        yield proc, info["port"]
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(5)
        proc.stdout.close()
        proc.stderr.close()


def backend(port: int, lockstep: bool = True, timeout_ms: float = 300.0):
    b = hal.create("emulator", AXES, {"port": port, "lockstep": lockstep, "timeout_ms": timeout_ms}, 1e-3)
    b.open()
    return b


def cmds(ix: float, iy: float) -> list[ValveCommand]:
    return [ValveCommand("x", ix), ValveCommand("y", iy)]


def run_lockstep(seed: int, n: int = 300) -> list[tuple]:
    # The valve watchdog runs on wall time in lockstep too: a 20 ms stall of this process (a loaded
    # CI machine) trips it and adds its unsolicited frame (seq + 1, ST_VALVE_FAILSAFE), which is
    # right but not what this test is about. Its own tests give it a tight time-out.
    with emulator("--watchdog-ms", "5000", seed=seed) as (_, port):
        b = backend(port)
        try:
            out = []
            for k in range(n):
                b.write(cmds(0.008 if k < 150 else -0.004, -0.006))
                out.append(tuple((s.seq, s.t_s, s.position_counts, s.p_head_counts, s.p_rod_counts,
                                  b.status_bits[i]) for i, s in enumerate(b.read())))
            return out
        finally:
            b.close()


def test_lockstep_is_deterministic_and_advances_one_period_per_command():
    a = run_lockstep(5)
    b = run_lockstep(5)
    assert a == b
    assert a[-1][0][1] == pytest.approx(0.300) and a[-1][0][0] == 300
    assert a[-1][0][2] != a[0][0][2]  # the axis moved
    assert run_lockstep(6, 50) != a[:50]  # another seed: other sensor noise


def test_open_checks_mode_and_axes():
    with emulator() as (_, port):
        with pytest.raises(HalOpenError, match="lockstep"):
            backend(port, lockstep=False)
        b = hal.create("emulator", ["x", "z"], {"port": port, "lockstep": True}, 1e-3)
        with pytest.raises(HalOpenError, match="axes"):
            b.open()


def test_open_without_emulator_is_a_typed_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    with pytest.raises(HalOpenError):
        backend(port, timeout_ms=100)
    assert time.monotonic() - t0 < 1.0


def test_real_time_streams_at_the_sample_rate_and_truth_follows():
    with emulator(lockstep=False) as (_, port):
        b = backend(port, lockstep=False)
        try:
            truth = b.subscribe_truth()
            seqs = set()
            t_end = time.monotonic() + 0.3
            while time.monotonic() < t_end:
                b.write(cmds(0.01, 0.0))
                s = b.read()
                seqs.add(s[0].seq)
                time.sleep(0.0005)
            assert 150 <= len(seqs) <= 330  # 1 kHz for 0.3 s, loosely
            assert truth[0].velocity_m_per_s > 0.01 and truth[0].current_A == pytest.approx(0.01)
            assert abs(s[0].position_m - truth[0].position_m) < 0.005
            assert not s[0].valve_failsafe and s[0].valid
        finally:
            b.close()


def test_watchdog_forces_the_fail_safe_within_its_time_and_a_command_clears_it():
    """Bound: watchdog 20 ms + one period (1 ms) + scheduling latency; asserted 19 ms <= r < 40 ms."""
    with emulator(lockstep=False) as (_, port):
        b = backend(port, lockstep=False)
        try:
            truth = b.subscribe_truth()
            for _ in range(100):
                b.write(cmds(0.01, 0.01))
                b.read()
                time.sleep(0.001)
            assert truth[0].spool > 0.1 and not b.read()[0].valve_failsafe
            b.write(cmds(0.01, 0.01))
            t_last = time.monotonic()
            while not b.read()[0].valve_failsafe:
                assert time.monotonic() - t_last < 0.5, "watchdog never tripped"
                time.sleep(0.0002)
            s = b.read()[0]
            reaction_s = s.t_s - t_last  # both CLOCK_MONOTONIC (same host)
            assert 0.019 <= reaction_s < 0.040, reaction_s
            assert truth[0].current_A == 0.0 and truth[1].current_A == 0.0
            time.sleep(0.06)
            b.read()
            assert abs(truth[0].spool) < 0.03 and b.read()[1].valve_failsafe
            b.write(cmds(0.0, 0.0))
            # A command clears it in the emulator's next tick; how soon that frame is read here is the
            # machine's scheduling (5 ms was not enough on a loaded CI machine), so wait for it.
            t_cmd = time.monotonic()
            while b.read()[0].valve_failsafe:
                assert time.monotonic() - t_cmd < 0.5, "a command did not clear the fail-safe"
                time.sleep(0.0005)
            print(f"watchdog reaction {reaction_s * 1e3:.2f} ms")
        finally:
            b.close()


def test_lockstep_watchdog_is_measured_in_wall_time():
    with emulator("--watchdog-ms", "20") as (_, port):
        b = backend(port)
        try:
            for _ in range(10):
                b.write(cmds(0.01, 0.0))
            time.sleep(0.05)
            assert b.read()[0].valve_failsafe  # unsolicited frame of the same instant
            b.write(cmds(0.01, 0.0))
            s = b.read()[0]
            assert not s.valve_failsafe and b.status_bits[0] & wire.ST_WATCHDOG_EXPIRED
            assert s.t_s == pytest.approx(0.011)
        finally:
            b.close()


def _steps(b, n, ix=0.008, iy=0.0):
    out = []
    for _ in range(n):
        b.write(cmds(ix, iy))
        s = b.read()
        out.append((s[0].position_counts, s[0].position_valid, s[0].p_head_counts, s[0].p_head_valid,
                    s[0].p_rod_counts, s[0].p_rod_valid, b.status_bits[0], b.status_bits[1]))
    return out


def test_each_fault_kind_is_visible_in_the_frames():
    with emulator() as (_, port):
        b = backend(port, timeout_ms=500)
        try:
            truth = b.subscribe_truth()
            _steps(b, 50)

            b.control("fault", kind="dropout", axis="x")
            f = _steps(b, 20)
            assert all(not r[1] for r in f) and len({r[0] for r in f}) == 1 and truth[0].velocity_m_per_s > 0
            assert all(r[6] & wire.ST_FAULT_INJECTED and not r[7] & wire.ST_FAULT_INJECTED for r in f)
            b.control("clear")
            assert _steps(b, 1)[0][1]

            b.control("fault", kind="stuck", axis="x", value_counts=1234)
            f = _steps(b, 20)
            assert all(r[1] and r[0] == 1234 for r in f)
            b.control("clear")

            b.control("fault", kind="spikes", axis="x", amplitude_counts=400, probability=0.5)
            f = []
            for _ in range(40):
                b.write(cmds(0.008, 0.0))
                f.append(b.read()[0].position_counts - round(truth[0].position_m / 25e-6))
            assert sum(abs(abs(d) - 400) <= 2 for d in f) >= 8 and sum(abs(d) <= 2 for d in f) >= 8
            b.control("clear")

            b.control("fault", kind="open_circuit", axis="x", which="head")
            r = _steps(b, 1)[0]
            assert r[2] == 0 and not r[3] and r[4] > 0 and r[5]
            b.control("clear")

            b.control("fault", kind="valve_stuck", axis="x")
            f = _steps(b, 20, ix=-0.01)
            assert truth[0].current_A == pytest.approx(0.008) and all(r[6] & wire.ST_VALVE_STUCK for r in f)
            assert tuple(b.plant_faults()) == ("valve spool stuck", "")
            b.control("clear")
            _steps(b, 1, ix=-0.01)
            assert truth[0].current_A == pytest.approx(-0.01)

            p_before = truth[0].p_head_Pa + truth[0].p_rod_Pa
            b.control("fault", kind="supply_loss", pressure_Pa=0.2e6)
            f = _steps(b, 200, ix=0.01)  # valve open: the chambers follow the lost supply
            assert all(r[6] & wire.ST_SUPPLY_LOST and r[7] & wire.ST_SUPPLY_LOST for r in f)
            assert truth[0].p_head_Pa + truth[0].p_rod_Pa < 0.25 * p_before
            assert tuple(b.plant_faults()) == ("supply pressure lost",) * 2
            b.control("fault", kind="valve_stuck", axis="y")
            _steps(b, 1, ix=0.01)
            assert tuple(b.plant_faults()) == ("supply pressure lost", "valve spool stuck; supply pressure lost")
            b.control("clear")
            assert not _steps(b, 1)[0][6] & (wire.ST_SUPPLY_LOST | wire.ST_FAULT_INJECTED)
            assert tuple(b.plant_faults()) == ("", "")

            # 4 ms each way: a round trip of >= 8 ms, below the 20 ms watchdog (more would trip it).
            b.control("fault", kind="delay", ms=4)
            t0 = time.monotonic()
            seq0 = b.read()[0].seq
            _steps(b, 5)
            per_step = (time.monotonic() - t0) / 5
            assert 0.0079 <= per_step < 0.05 and b.read()[0].seq == seq0 + 5
            b.control("clear")

            b.control("fault", kind="loss", fraction=1.0)
            t0 = time.monotonic()
            with pytest.raises(HalLinkError, match="lockstep reply"):
                b.write(cmds(0.0, 0.0))
            assert 0.45 <= time.monotonic() - t0 < 1.5
            b.control("clear")
            _steps(b, 2)  # the link recovers
        finally:
            b.close()


def test_fault_cli_and_malformed_datagrams():
    with emulator(lockstep=False) as (_, port):
        b = backend(port, lockstep=False)
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for junk in (b"", b"hello", b"HT\x09\x01\x02\x00", wire.pack_hello(0, 0)[:-1]):
                    s.sendto(junk, ("127.0.0.1", port))
            cli = [sys.executable, "-m", "plant_emulator"]
            r = subprocess.run([*cli, "fault", "--port", str(port), "open-circuit", "--axis", "y"],
                               capture_output=True, text=True, timeout=10)
            assert r.returncode == 0, r.stderr
            for _ in range(20):
                b.write(cmds(0.0, 0.0))
                time.sleep(0.002)
                s = b.read()
            assert s[0].valid and not s[1].p_head_valid and not s[1].p_rod_valid and s[1].p_rod_counts == 0
            r = subprocess.run([*cli, "fault", "--port", str(port), "bogus"], capture_output=True, timeout=10)
            assert r.returncode != 0
            st = b.control("status")
            assert st["counters"]["rx_bad"] >= 4
            r = subprocess.run([*cli, "clear", "--port", str(port)], capture_output=True, text=True, timeout=10)
            assert r.returncode == 0, r.stderr
        finally:
            b.close()


def test_killed_emulator_is_a_link_error_within_the_timeout():
    with emulator(lockstep=False) as (proc, port):
        b = backend(port, lockstep=False, timeout_ms=100)
        try:
            b.write(cmds(0.0, 0.0))
            time.sleep(0.01)
            b.read()
            proc.kill()
            proc.wait(5)
            t0 = time.monotonic()
            with pytest.raises(HalLinkError):
                while time.monotonic() - t0 < 2.0:
                    b.read()
                    time.sleep(0.001)
            assert time.monotonic() - t0 < 0.1 + 0.05
        finally:
            b.close()  # safe() on a dead link must not raise


def test_sigterm_is_a_clean_shutdown():
    with emulator() as (proc, port):
        b = backend(port)
        b.write(cmds(0.0, 0.0))
        b.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(5) == 0
        assert '"event": "stopped"' in proc.stderr.read()


# -- issue 13 item 2: both faces ask for SCHED_FIFO and their CPUs the same way ------------------------
def _face(kind: str, **kw):
    from plant_emulator.process import can_emulator_process, emulator_process

    if kind == "udp":
        return emulator_process(["x", "y"], seed=1, lockstep=kw["lockstep"], watchdog_ms=50.0,
                                cpus=kw.get("cpus"))
    extra = ["--cpus", ",".join(map(str, kw["cpus"]))] if kw.get("cpus") else []
    return can_emulator_process(["x", "y"], seed=1, lockstep=kw["lockstep"], extra=extra)


@pytest.mark.parametrize("kind", ["udp", "can"])
def test_a_real_time_face_asks_for_fifo_and_is_pinned_where_told(kind):
    import os

    cpu = max(os.sched_getaffinity(0))
    with _face(kind, lockstep=False, cpus=[cpu]) as emu:
        rt = emu.info["rt"]
        assert f"CPUs [{cpu}]" in rt and os.sched_getaffinity(emu.proc.pid) == {cpu}, rt
        assert rt.startswith("SCHED_FIFO 70")
        if "refused" not in rt.split(";")[0]:  # granted where the machine allows it (root here)
            assert os.sched_getscheduler(emu.proc.pid) == os.SCHED_FIFO
    with _face(kind, lockstep=True) as emu:
        assert emu.info["rt"] == "not asked (lockstep)"  # no clock of its own: nothing to keep up with
