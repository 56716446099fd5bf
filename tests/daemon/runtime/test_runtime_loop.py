"""The daemon's loop, state machine and supervision, in one process on the embedded (lockstep) plant.

A wrapper backend corrupts samples or valve commands on request, so each fault is produced the
way a device would show it, and the commands the loop wrote in the very tick of the fault are
checked: same-tick safe output.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

import hal
from daemon.config import load_config
from daemon.runtime.api import TargetRequest
from daemon.runtime.daemon import Daemon
from daemon.runtime.events import TickEvent
from daemon.runtime.faults import FaultCode
from daemon.runtime.loop import ControlLoop
from daemon.runtime.states import AxisState
from daemon.timing.clock import RealTimeClock

pytestmark = pytest.mark.timeout(120)


class Tampering(hal.HalBackend):
    """Embedded plant with hooks: ``on_read(samples)`` edits samples, ``on_write(cmds)`` commands."""

    name = "tampering"
    lockstep = True

    def __init__(self, axes, options, period):
        super().__init__(axes, {}, period)
        self.inner = hal.create("embedded", axes, options, period)
        self.on_read = None
        self.on_write = None
        self.written: list[list[tuple[float, bool]]] = []
        self.safe_calls = 0
        self.fail_read = False

    def open(self):
        self.inner.open()
        self.is_open = True

    def read(self):
        if self.fail_read:
            raise hal.HalLinkError("test: link down")
        samples = self.inner.read()
        if self.on_read:
            self.on_read(samples)
        return samples

    def write(self, commands):
        self.written.append([(c.current_A, c.enable) for c in commands])
        if self.on_write:
            self.on_write(commands)
        self.inner.write(commands)

    def safe(self):
        self.safe_calls += 1
        self.inner.safe()

    def close(self):
        self.inner.close()
        self.is_open = False

    def calibration(self, axis):
        return self.inner.calibration(axis)


@pytest.fixture
def cfg():
    return load_config()


def make(cfg, **opts) -> tuple[Daemon, Tampering]:
    b = Tampering(list(cfg.axes), opts, cfg.sample_period_s)
    d = Daemon(cfg, b)
    d.open()
    return d, b


def ticks(d: Daemon, n: int) -> None:
    loop = d.loop
    for _ in range(n):
        loop.tick(loop.clock.wait_next())


def command(d: Daemon, name: str, **args):
    """A command through the mailbox, served by the next tick (no loop thread: tick by hand)."""
    from daemon.runtime.mailbox import Command, CommandKind

    kind = {"enable": CommandKind.ENABLE, "disable": CommandKind.DISABLE, "reset": CommandKind.RESET}[name]
    cmd = Command(kind, -1 if "axis" not in args else d.axes.index(args["axis"]))
    d.loop.post(cmd)
    ticks(d, 1)
    assert cmd.done
    return cmd


def enabled(cfg, settle_ticks: int = 0, **opts) -> tuple[Daemon, Tampering]:
    """A daemon out of INIT, every axis enabled, then ``settle_ticks`` more ticks (by hand)."""
    d, b = make(cfg, **opts)
    ticks(d, 2)
    assert command(d, "enable").ok
    ticks(d, settle_ticks)
    return d, b


def moving(cfg, target_x_m: float) -> Daemon:
    """A daemon with its loop thread running, both axes enabled, x moving to ``target_x_m``."""
    d, _ = enabled(cfg)
    d.start_loop()
    assert d.submit_target(TargetRequest("a", {"x": target_x_m})).accepted
    return d


def wait_loop_time(d: Daemon, t_s: float) -> None:
    while d.loop.t_s < t_s:
        time.sleep(0.001)


def events(d: Daemon, kind: TickEvent):
    recs, _, _ = d.loop.events.drain(0)
    return [r for r in recs if r[0] == kind]


def test_states_init_disabled_enabled_moving_and_in_position(cfg):
    d, b = make(cfg)
    assert d.loop.states() == (AxisState.INIT, AxisState.INIT)
    ticks(d, 2)
    assert d.loop.states() == (AxisState.DISABLED, AxisState.DISABLED)
    assert all(not en and cur == 0.0 for cur, en in b.written[-1])  # disabled: valve off
    assert command(d, "enable").ok
    assert d.loop.states() == (AxisState.ENABLED, AxisState.ENABLED)
    d.start_loop()
    try:
        r = d.submit_target(TargetRequest("t1", {"x": 0.17, "y": 0.13}))
        assert r.accepted, r.reason
        deadline = d.loop.t_s + 2.0
        while not events(d, TickEvent.IN_POSITION) and d.loop.t_s < deadline:
            time.sleep(0.001)
    finally:
        d.stop_loop()
    (ev,) = events(d, TickEvent.IN_POSITION)
    axis_ev = events(d, TickEvent.AXIS_IN_POSITION)
    assert {r[2] for r in axis_ev} == {0, 1}
    for r in axis_ev:
        assert abs(r[5]) <= cfg.targets.in_position_tolerance_m
    x = d.loop.slots[0].ctrl.position_m
    assert abs(x - 0.17) <= cfg.targets.in_position_tolerance_m
    moving = [r for r in events(d, TickEvent.STATE) if r[3] == AxisState.MOVING]
    assert len(moving) == 2
    d.close()


def test_target_refused_while_disabled_and_the_axis_stays(cfg):
    d, b = make(cfg)
    ticks(d, 2)
    d.start_loop()
    try:
        x0 = d.loop.slots[0].ctrl.trajectory.position_m
        r = d.submit_target(TargetRequest("t1", {"x": 0.2}))
        assert not r.accepted and "DISABLED" in r.reason and "enable" in r.reason
        assert d.loop.slots[0].ctrl.trajectory.position_m == x0
    finally:
        d.close()


@pytest.mark.parametrize("kind,expect", [
    ("dropout", FaultCode.SENSOR_IMPLAUSIBLE),
    ("jump", FaultCode.SENSOR_IMPLAUSIBLE),
    ("open_circuit", FaultCode.PRESSURE_RANGE),
    ("stale", FaultCode.SENSOR_STALE),
    ("device", FaultCode.HAL_DEVICE),
    ("amplifier_failsafe", FaultCode.VALVE_FAILSAFE),
])
def test_sensor_and_device_faults_latch_and_output_is_safe_in_the_same_tick(cfg, kind, expect):
    d, b = enabled(cfg, 20)
    frozen = {}

    def corrupt(samples):
        s = samples[0]
        if kind == "dropout":
            s.position_valid = False
        elif kind == "jump":
            s.position_m += 0.004
        elif kind == "open_circuit":
            s.p_head_valid = False
        elif kind == "stale":
            frozen.setdefault("seq", s.seq)
            s.seq = frozen["seq"]
        elif kind == "device":
            s.device_fault = "EMCY 0x5000: valve electronics"
        elif kind == "amplifier_failsafe":
            s.valve_failsafe = True  # the amplifier's own watchdog took the spool (while we command it)

    b.on_read = corrupt
    n_before = len(b.written)
    for _ in range(40):
        ticks(d, 1)
        if d.loop.slots[0].state == AxisState.FAULT:
            break
    assert d.loop.slots[0].state == AxisState.FAULT
    assert d.loop.slots[0].fault_code == expect
    # The tick that detected it already wrote both valves disabled and zero.
    fault_tick = len(b.written) - 1
    assert all(cur == 0.0 and not en for cur, en in b.written[fault_tick]), b.written[fault_tick]
    assert b.written[fault_tick - 1][0][1], "the axis was enabled the tick before"
    assert d.loop.slots[1].state == AxisState.DISABLED  # the other axis stopped with it
    if kind == "stale":  # the time-out in 1 ms ticks, plus the tick that finds it exceeded
        ticks_expected = round(cfg.axes["x"].safety.stale_timeout_s / cfg.sample_period_s) + 1
        assert fault_tick - n_before == pytest.approx(ticks_expected, abs=1)
    else:
        assert fault_tick == n_before
    msg = d.active_faults()[0]["message"]
    assert msg and msg != expect.label
    # Latched: enable is refused until a reset finds the condition gone.
    assert not command(d, "enable").ok
    if True:
        r = command(d, "reset")
        if kind in ("dropout", "open_circuit", "device"):  # conditions every sample still shows
            assert not r.ok and "persists" in r.reason
        b.on_read = None
        b.inner.read()[0].device_fault = ""  # the embedded backend never sets these: clear by hand
        b.inner.read()[0].valve_failsafe = False
        frozen.clear()
        # A reset is judged on fresh evidence: the pressures back in range for the time filter's time.
        ticks(d, round(cfg.axes["x"].safety.pressure_fault_time_s / cfg.sample_period_s) + 2)
        r = command(d, "reset")
        assert r.ok, r.reason
        assert d.loop.slots[0].state == AxisState.DISABLED
        assert command(d, "enable").ok
    d.close()


def test_position_beyond_a_soft_limit_faults_even_when_disabled(cfg):
    d, b = make(cfg)
    ticks(d, 2)
    drift = [0.0]

    def creep(samples):  # the rod creeps (a disabled axis under load), 1 mm per sample: plausible
        drift[0] += 0.001
        samples[0].position_m += drift[0]

    b.on_read = creep
    limit = cfg.axes["x"].limits.soft_max_m + cfg.axes["x"].safety.soft_limit_margin_m
    for _ in range(400):
        ticks(d, 1)
        if d.loop.slots[0].state == AxisState.FAULT:
            break
    slot = d.loop.slots[0]
    assert slot.fault_code == FaultCode.SOFT_LIMIT
    assert limit < slot.fault_a <= limit + 0.0011 and slot.fault_b == limit
    d.close()


def test_valve_stuck_gives_a_following_error_fault(cfg):
    d, b = enabled(cfg, 10)

    def stuck(commands):
        commands[0].current_A = 0.004  # the spool stays open whatever the loop asks

    b.on_write = stuck
    for _ in range(2000):
        ticks(d, 1)
        if d.loop.slots[0].state == AxisState.FAULT:
            break
    assert d.loop.slots[0].fault_code == FaultCode.FOLLOWING_ERROR
    window = cfg.axes["x"].safety.following_error_m
    assert d.loop.slots[0].fault_a > window
    d.close()


def test_link_lost_faults_every_axis_and_calls_safe(cfg):
    d, b = enabled(cfg)
    b.fail_read = True
    ticks(d, 1)
    assert d.loop.states() == (AxisState.FAULT, AxisState.FAULT)
    assert {s.fault_code for s in d.loop.slots} == {FaultCode.HAL_LINK_LOST}
    assert b.safe_calls >= 1
    assert "link down" in d.active_faults()[0]["message"]
    r = command(d, "reset")
    assert not r.ok and "link" in r.reason
    b.fail_read = False
    # The link is back, but a reset is judged on fresh evidence: the time-filtered pressure check
    # starts again after the gap and must see the pressures in range for its whole time first.
    r = command(d, "reset")
    assert not r.ok and "pressure_range" in r.reason and "fresh samples" in r.reason, r.reason
    ticks(d, round(cfg.axes["x"].safety.pressure_fault_time_s / cfg.sample_period_s))
    assert command(d, "reset").ok
    d.close()


def test_overrun_streak_faults_the_machine(cfg):
    b = Tampering(list(cfg.axes), {}, cfg.sample_period_s)
    b.open()
    now = [0]

    def time_ns():
        return now[0]

    def sleep(s):
        now[0] += int(s * 1e9)

    clock = RealTimeClock(cfg.sample_period_s, time_ns=time_ns, sleep=sleep)
    loop = ControlLoop(cfg, b, clock)
    original = loop.tick
    count = [0]

    def slow_tick(t):
        original(t)
        count[0] += 1
        if count[0] > 50:
            now[0] += 2_500_000  # every tick from now on takes 2.5 periods
        if count[0] > 80:
            loop.request_stop()

    loop.tick = slow_tick
    loop.run()
    assert loop.states() == (AxisState.FAULT, AxisState.FAULT)
    assert {s.fault_code for s in loop.slots} == {FaultCode.OVERRUN_STREAK}
    (ev, *_) = [r for r in loop.events.drain(0)[0] if r[0] == TickEvent.FAULT]
    assert ev[5] == cfg.loop.overrun_streak_limit
    b.close()


def test_replan_during_a_move_is_continuous(cfg):
    d = moving(cfg, 0.22)
    start = 0  # every row since the loop began: the reference from rest, through the replan
    try:
        t_mid = d.loop.t_s + 0.12
        wait_loop_time(d, t_mid)
        r = d.submit_target(TargetRequest("b", {"x": 0.12}))
        assert r.accepted and r.replanned
        while d.loop.slots[0].state == AxisState.MOVING or d.loop.t_s < t_mid + 0.1:
            time.sleep(0.001)
    finally:
        d.stop_loop()
    rows, _, lost = d.loop.telemetry.read(start)
    assert lost == 0
    col = d.loop.telemetry.columns.index("x.desired_position_m")
    xd = rows[:, col]
    vmax = cfg.axes["x"].limits.velocity_m_per_s
    assert np.max(np.abs(np.diff(xd))) <= vmax * cfg.sample_period_s * 1.01  # no jump in the reference
    assert xd.max() < 0.22 and abs(xd[-1] - 0.12) < 1e-9
    aborted = events(d, TickEvent.ABORTED)
    assert [d.target_ids.get(r[4]) for r in aborted] == ["a"]  # superseded by "b"
    d.close()


def _scripted_run(cfg, tmp_path):
    from daemon.runtime.script import ScriptRunner, load_script
    from daemon.systemd.logging import get_logger

    script = tmp_path / "s.toml"
    script.write_text('[[step]]\nt_s = 0.01\ncmd = "enable"\n'
                      '[[step]]\nt_s = 0.05\ncmd = "move"\npositions_m = { x = 0.17, y = 0.11 }\n'
                      '[[step]]\nt_s = 0.20\ncmd = "move"\npositions_m = { x = 0.13 }\n')
    d, b = make(cfg, seed=5)
    runner = ScriptRunner(load_script(script), d, get_logger("test"))
    runner.arm()
    runner.start()
    d.start_loop(until_s=0.6)
    d._thread.join(30)
    runner.close()
    rows, _, lost = d.loop.telemetry.read(0)
    d.close()
    assert lost == 0 and all(r["ok"] for r in runner.results), runner.results
    return rows


def test_lockstep_script_runs_are_deterministic(cfg, tmp_path):
    a = _scripted_run(cfg, tmp_path)
    b = _scripted_run(cfg, tmp_path)
    assert a.shape == b.shape and a.shape[0] >= 590
    assert np.array_equal(a, b)
    x = a[:, 3]  # x.position_m (after tick, t_s, x.desired_position_m)
    assert np.ptp(x) > 0.02  # and it did move


def test_controller_switch_refused_while_moving(cfg):
    d = moving(cfg, 0.25)
    try:
        r = d.command("controller", {"kind": "pd"})
        assert not r["ok"] and "MOVING" in r["error"]
        assert d.command("controller", {"kind": "bogus"})["ok"] is False
        assert d.command("enable", {"axis": "z"})["ok"] is False
    finally:
        d.close()


def test_controlled_stop_brings_moving_axes_to_rest_then_disables(cfg):
    d = moving(cfg, 0.27)
    try:
        # a third into the 120 mm move (1.1 s at the 0.20 m/s limit): at speed, far from its end
        wait_loop_time(d, d.loop.t_s + 0.35)
        v_before = abs(d.loop.slots[0].ctrl.trajectory.velocity_m_per_s)
        assert v_before > 0.1
        assert d.controlled_stop(5.0)
    finally:
        d.stop_loop()
    assert d.loop.states() == (AxisState.DISABLED, AxisState.DISABLED)
    traj = d.loop.slots[0].ctrl.trajectory
    assert traj.t_end_s <= d.loop.t_s and math.isfinite(traj.target_m) and traj.target_m < 0.27
    d.close()
