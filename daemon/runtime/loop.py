"""The 1 kHz tick: read every axis, supervise, control, write every valve, record telemetry.

One ``ControlLoop`` owns the HAL backend, the clock and one ``AxisSlot`` per axis. ``run()`` is
the loop thread's body::

    t = clock.wait_next()          # absolute deadline (RealTimeClock) or simulated time (lockstep)
    tick(t)                        # read -> mailbox -> per axis: sensors, control, checks -> write
    clock.end_compute()

Safety is decided inside ``tick`` before the write, so a fault detected in tick k already sends
the safe output in tick k: the faulted axis's valve command is disabled and zero, and every other
axis is disabled with it (the blade's axes act together). HAL link errors fault every axis and
call ``backend.safe()``, which never raises.

The write path is the last line of defence against a bad number: every command about to be
written is checked finite (and, when enabled, the reference it follows), and a NaN or an infinity
is the fault ``control_nonfinite`` with the safe output in that tick; an arithmetic error raised
by the control step or by the backend's encoder is the same fault on every axis. Neither ends the
loop thread (a NaN once reached the wire encoder and killed it).

The tick never blocks, logs, formats strings or touches the network. Other threads reach it only
through the mailbox (``daemon/runtime/mailbox.py``); it reports through the event ring and the
telemetry ring. Its only allocations on a steady tick are the floats of the arithmetic; commands,
faults and applied moves cost a few objects when they happen.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import cast

from daemon.config import DaemonConfig
from daemon.control.axis import AxisControl
from daemon.control.controllers import ControlGains, ControllerKind
from daemon.runtime.events import AbortReason, EventRing, TickEvent
from daemon.runtime.faults import NONFINITE_CURRENT, NONFINITE_RAISED, NONFINITE_REFERENCE, FaultCode, fault_message
from daemon.runtime.mailbox import ApplyMove, Command, CommandKind
from daemon.runtime.planner import machine_fault_reason
from daemon.runtime.safety import AxisSafety
from daemon.runtime.states import AxisState
from daemon.runtime.telemetry import AXIS_FIELDS, AXIS_PIN, HEAD_FIELDS, HEAD_PIN, TelemetryRing
from daemon.timing.anchor import anchor_for
from hal import HalBackend, HalError, ValveCommand

_INIT, _DISABLED, _ENABLED, _MOVING, _FAULT = (int(s) for s in AxisState)
_N_AXIS_FIELDS = len(AXIS_FIELDS)
_N_HEAD = len(HEAD_FIELDS)
# The telemetry row's offsets, bound by field name from the ring's pin table once at import: the
# tick adds module constants (measured as fast as the literal offsets they replace), and no offset
# is counted by hand. ``_record`` writes exactly these fields; the table may not have others.
_TICK, _TS = HEAD_PIN["tick"], HEAD_PIN["t_s"]
_WRITTEN = ("desired_position_m", "position_m", "desired_velocity_m_per_s", "velocity_m_per_s",
            "accel_m_per_s2", "friction_N", "force_N", "p_head_Pa", "p_rod_Pa", "current_A",
            "desired_accel_m_per_s2", "coulomb_param_N", "static_weight", "net_friction_N", "observer_dt_s",
            "state")
if sorted(_WRITTEN) != sorted(AXIS_FIELDS):
    raise RuntimeError(f"ControlLoop._record writes {_WRITTEN}, the telemetry table has {AXIS_FIELDS}")
(_DES_X, _X, _DES_V, _V, _ACC, _FRIC, _FORCE, _P_HEAD, _P_ROD, _CUR, _DES_A, _COULOMB, _STATIC_W, _NET_FRIC,
 _OBS_DT, _STATE) = (AXIS_PIN[f] for f in _WRITTEN)
_EV_STATE, _EV_FAULT, _EV_APPLIED, _EV_LATE = (int(TickEvent.STATE), int(TickEvent.FAULT),
                                               int(TickEvent.APPLIED), int(TickEvent.LATE))
_EV_AXIS_INPOS, _EV_INPOS, _EV_ABORTED = (int(TickEvent.AXIS_IN_POSITION), int(TickEvent.IN_POSITION),
                                          int(TickEvent.ABORTED))
_EV_RESET, _EV_COMMAND = int(TickEvent.RESET), int(TickEvent.COMMAND)
_NONFINITE = int(FaultCode.CONTROL_NONFINITE)
_INF = math.inf
_HAL_DEVICE = int(FaultCode.HAL_DEVICE)
_ABORT_FAULT = int(AbortReason.FAULT)
_ABORT_NOT_SETTLED = int(AbortReason.NOT_SETTLED)


#: How long after its start time a planned move may still be taken (see ``_apply_move``).
LATE_TOLERANCE_S = 0.010


class AxisSlot:
    """Everything the tick keeps for one axis."""

    __slots__ = ("index", "name", "ctrl", "safety", "command", "state", "gen", "serial", "target_m",
                 "settle_since_s", "in_position", "peak_error_m", "pending_disable", "fault_code",
                 "fault_a", "fault_b", "fault_detail", "fault_t_s", "fault_mono_s", "sample", "p_head_Pa",
                 "p_rod_Pa")

    def __init__(self, index: int, name: str, ctrl: AxisControl, safety: AxisSafety) -> None:
        self.index = index
        self.name = name
        self.ctrl = ctrl
        self.safety = safety
        self.command = ValveCommand(name, 0.0, 0, False)
        self.state = _INIT
        self.gen = 0              # bumps whenever the reference changes owner (move, enable, disable, fault)
        self.serial = 0           # target serial being followed (0: none)
        self.target_m = 0.0
        self.settle_since_s = -1.0
        self.in_position = False
        self.peak_error_m = 0.0
        self.pending_disable = False
        self.fault_code = 0
        self.fault_a = self.fault_b = 0.0
        self.fault_detail = ""
        self.fault_t_s = 0.0
        self.fault_mono_s = 0.0   # CLOCK_MONOTONIC at detection: tests on the same host time reactions
        self.sample = None
        # The pressures of the sample this tick used: a lockstep write() updates the sample objects
        # in place to the next instant, so telemetry must not read them back after the write.
        self.p_head_Pa = self.p_rod_Pa = 0.0


class ControlLoop:
    def __init__(self, cfg: DaemonConfig, backend: HalBackend, clock, *, kind: ControllerKind | None = None,
                 telemetry: TelemetryRing | None = None, events: EventRing | None = None) -> None:
        self.cfg = cfg
        self.backend = backend
        self.clock = clock
        self.period_s = cfg.sample_period_s
        # Simulated time (lockstep) or real time: the clock says, not the backend's name or kind.
        self.simulated = bool(clock.simulated)
        self.slots = tuple(
            AxisSlot(i, name, AxisControl(name, cfg.axes[name], cfg.sample_period_s, kind,
                                      in_position_tolerance_m=cfg.targets.in_position_tolerance_m),
                     AxisSafety(cfg.axes[name], backend.calibration(name), cfg.sample_period_s))
            for i, name in enumerate(backend.axes))
        self.commands = [s.command for s in self.slots]
        self.telemetry = telemetry or TelemetryRing(backend.axes, cfg.loop.telemetry_rows)
        self.events = events or EventRing()
        self.mailbox: deque = deque()
        self.pending_move: ApplyMove | None = None
        self.in_position_tol_m = cfg.targets.in_position_tolerance_m
        self.in_position_settle_s = cfg.targets.in_position_settle_s
        self.in_position_timeout_s = cfg.targets.in_position_timeout_s
        self.startup_timeout_s = cfg.loop.startup_timeout_s
        self.overrun_limit = cfg.loop.overrun_streak_limit
        self.overrun_streak = 0
        self.active_serial = 0
        self.active_applied_s = 0.0
        self.link_ok = True
        self.link_error = ""
        self.stop_requested = False
        self.running = False
        # Lockstep scripts: the loop holds simulated time at pause_at_s until a script step ran.
        self.pause_at_s = math.inf
        self.paused = False
        self.paused_at_s = -1.0  # the tick time the loop holds at while paused
        self.t_s = 0.0
        self.tick_count = 0
        self.hal_errors = 0

    # -- state changes (tick side) ----------------------------------------------------------------
    def _set_state(self, slot: AxisSlot, state: int, t_s: float) -> None:
        if slot.state != state:
            slot.state = state
            self.events.record(_EV_STATE, t_s, slot.index, state)

    def _abort_target(self, slot: AxisSlot, reason: int, t_s: float, error_m: float = 0.0) -> None:
        if slot.serial and not slot.in_position:
            self.events.record(_EV_ABORTED, t_s, slot.index, reason, slot.serial, error_m)
            if slot.serial == self.active_serial:
                self.active_serial = 0
        slot.serial = 0

    def _disable(self, slot: AxisSlot, t_s: float, reason: int) -> None:
        self._abort_target(slot, reason, t_s)
        slot.pending_disable = False
        slot.gen += 1
        c = slot.command
        c.current_A, c.enable = 0.0, False
        self._set_state(slot, _DISABLED, t_s)

    def _fault(self, slot: AxisSlot, code: int, t_s: float, a: float, b: float, detail: str = "") -> None:
        """Latch FAULT and make this tick's command for the axis the safe output."""
        self._abort_target(slot, _ABORT_FAULT, t_s)
        slot.fault_code, slot.fault_a, slot.fault_b, slot.fault_detail = code, a, b, detail
        slot.fault_t_s = t_s
        slot.fault_mono_s = time.monotonic()
        slot.pending_disable = False
        slot.gen += 1
        c = slot.command
        c.current_A, c.enable = 0.0, False
        self.events.record(_EV_FAULT, t_s, slot.index, code, 0, a, b, 0.0, detail)
        self._set_state(slot, _FAULT, t_s)

    def fault_all(self, code: FaultCode, t_s: float, a: float = 0.0, b: float = 0.0, detail: str = "") -> None:
        for slot in self.slots:
            if slot.state != _FAULT:
                self._fault(slot, int(code), t_s, a, b, detail)

    # -- the tick ---------------------------------------------------------------------------------
    def tick(self, t_s: float) -> None:
        self.t_s = t_s
        self.tick_count += 1
        backend = self.backend
        try:
            samples = backend.read()
        except HalError as err:
            self._link_lost(err, t_s)
            samples = None
        if self.mailbox:
            self._service_mailbox(t_s, samples)
        pm = self.pending_move
        if pm is not None and t_s >= pm.t_apply_s - 0.5 * self.period_s:
            self.pending_move = None
            self._apply_move(pm, t_s)
        if samples is not None:
            dev = backend.faults()
            try:
                self._control(samples, dev, t_s)
            except (ArithmeticError, ValueError) as err:  # a NaN/overflow the step could not take
                self._control_raised(err, t_s)
            self._guard_outputs(t_s)
            try:
                backend.write(self.commands)
            except HalError as err:
                self._link_lost(err, t_s)
            except (ArithmeticError, ValueError) as err:  # the encoder refused a value: safe, not dead
                self._control_raised(err, t_s)
                backend.safe()
        self._record(t_s)

    def _guard_outputs(self, t_s: float) -> None:
        """Every command about to be written is finite; a NaN or an infinity faults its axis with
        the safe output now (and the others stop with it). Two comparisons per axis: a NaN fails
        both, an infinity one."""
        inf = _INF
        bad = False
        for slot in self.slots:
            c = slot.command
            i_A = c.current_A
            if not -inf < i_A < inf:
                self._fault(slot, _NONFINITE, t_s, NONFINITE_CURRENT, i_A)
                bad = True
            elif c.enable:
                p_m = slot.ctrl.trajectory.position_m
                if not -inf < p_m < inf:
                    self._fault(slot, _NONFINITE, t_s, NONFINITE_REFERENCE, p_m)
                    bad = True
        if bad:
            self._stop_controlled(t_s)

    def _stop_controlled(self, t_s: float) -> None:
        """An axis faulted: every other controlled axis stops with it, in this same tick (the blade's
        axes act together)."""
        for slot in self.slots:
            if slot.state == _ENABLED or slot.state == _MOVING:
                self._disable(slot, t_s, _ABORT_FAULT)

    def _control_raised(self, err: BaseException, t_s: float) -> None:
        """The control step or the write raised on a bad number: every axis safe, the loop lives."""
        self.fault_all(FaultCode.CONTROL_NONFINITE, t_s, NONFINITE_RAISED, 0.0, type(err).__name__)

    def _control(self, samples: Sequence, dev: Sequence[str], t_s: float) -> None:
        """``dev``: the backend's fault channel this tick, a device's reason per axis ("" if none)."""
        faulted_now = False
        for slot in self.slots:
            s = samples[slot.index]
            slot.sample = s
            slot.p_head_Pa, slot.p_rod_Pa = s.p_head_Pa, s.p_rod_Pa
            state = slot.state
            ctrl = slot.ctrl
            c = slot.command
            c.seq += 1
            if state == _FAULT:
                ctrl.position_m = s.position_m
                slot.safety.observe(s, t_s)  # the evidence a reset is judged on runs on while latched
                continue
            safety = slot.safety
            code = safety.check_sensors(s, t_s)
            if not code and dev[slot.index]:  # the backend's fault channel: a device's reason beside the samples
                code = _HAL_DEVICE
                safety.a = safety.b = 0.0
                safety.detail = dev[slot.index]
            if code:
                if state == _INIT and t_s < self.startup_timeout_s:
                    continue  # still waiting for good samples: not a fault yet
                self._fault(slot, code, t_s, safety.a, safety.b, safety.detail)
                faulted_now = True
                continue
            if state == _INIT:
                if s.seq < 0:
                    if t_s >= self.startup_timeout_s:
                        self._fault(slot, int(FaultCode.STARTUP), t_s, self.startup_timeout_s, 0.0)
                        faulted_now = True
                    continue
                ctrl.start(s, t_s)
                self._set_state(slot, _DISABLED, t_s)
                continue
            if state == _DISABLED:
                ctrl.position_m = s.position_m
                c.current_A, c.enable = 0.0, False
                continue
            # ENABLED or MOVING: control.
            i_A = ctrl.step(s, t_s)
            code = safety.check_control(s, ctrl, t_s)
            if code:
                self._fault(slot, code, t_s, safety.a, safety.b, safety.detail)
                faulted_now = True
                continue
            c.current_A, c.enable = i_A, True
            moving = t_s < ctrl.trajectory.t_end_s
            if moving:
                if state != _MOVING:
                    self._set_state(slot, _MOVING, t_s)
            elif slot.pending_disable:
                self._disable(slot, t_s, int(AbortReason.STOPPING))
                continue
            elif state != _ENABLED:
                self._set_state(slot, _ENABLED, t_s)
            if slot.serial and not slot.in_position:
                self._track_target(slot, t_s, moving)
        if faulted_now:
            self._stop_controlled(t_s)
        if self.active_serial:
            self._check_target_done(t_s)

    def _track_target(self, slot: AxisSlot, t_s: float, moving: bool) -> None:
        e = slot.ctrl.error_m
        if e < 0.0:
            e = -e
        if e > slot.peak_error_m:
            slot.peak_error_m = e
        if moving:
            return
        err = slot.ctrl.position_m - slot.target_m
        if -self.in_position_tol_m <= err <= self.in_position_tol_m:
            if slot.settle_since_s < 0.0:
                slot.settle_since_s = t_s
            if t_s - slot.settle_since_s >= self.in_position_settle_s:
                slot.in_position = True
                self.events.record(_EV_AXIS_INPOS, t_s, slot.index, 0, slot.serial, err,
                                   t_s - slot.ctrl.trajectory.t_end_s, slot.peak_error_m)
        else:
            slot.settle_since_s = -1.0
            # Not in position this long after the reference ended: say so (the axis holds on).
            if 0.0 < self.in_position_timeout_s <= t_s - slot.ctrl.trajectory.t_end_s:
                self._abort_target(slot, _ABORT_NOT_SETTLED, t_s, err)

    def _check_target_done(self, t_s: float) -> None:
        serial = self.active_serial
        for slot in self.slots:
            if slot.serial == serial and not slot.in_position:
                return
        self.events.record(_EV_INPOS, t_s, -1, 0, serial, t_s - self.active_applied_s)
        self.active_serial = 0

    def _link_lost(self, err: HalError, t_s: float) -> None:
        self.hal_errors += 1
        if self.link_ok:
            self.link_ok = False
            self.link_error = str(err)
            self.fault_all(FaultCode.HAL_LINK_LOST, t_s, detail=self.link_error)
        self.backend.safe()

    # -- moves and commands -----------------------------------------------------------------------
    def _apply_move(self, pm: ApplyMove, t_s: float) -> None:
        slots = self.slots
        for idx, gen in pm.expect:
            if slots[idx].gen != gen:
                self.events.record(_EV_LATE, t_s, idx, 1, pm.serial)
                pm.finish(False, "the axis changed state while the move was planned", retry=True)
                return
        # A plan that arrives a few ticks after its start time is still taken: the new and the old
        # reference share position, velocity and acceleration at t_apply (the planner started
        # from there), so by t they differ by jerk * (t - t_apply)^3 / 6, about 10 um after 10 ms
        # at this axis's jerks. Later than LATE_TOLERANCE_S it is refused and planned again.
        if t_s > pm.t_apply_s + LATE_TOLERANCE_S:
            self.events.record(_EV_LATE, t_s, -1, 0, pm.serial, pm.t_apply_s)
            pm.finish(False, "planned too late for its start time", retry=True)
            return
        if pm.serial:
            for slot in slots:  # no axis takes a target while the machine is FAULT, named or not
                if slot.state == _FAULT:
                    pm.finish(False, "the machine is FAULT: reset first")
                    return
        for idx in pm.axes:
            if slots[idx].state not in (_ENABLED, _MOVING):
                pm.finish(False, f"axis {slots[idx].name} is {AxisState(slots[idx].state).name}")
                return
            if slots[idx].ctrl.open_loop is not None:
                pm.finish(False, f"axis {slots[idx].name} runs open loop: it follows no reference")
                return
        t_end = t_s
        for idx, traj in zip(pm.axes, pm.trajectories, strict=True):
            slot = slots[idx]
            if pm.serial and slot.serial != pm.serial:
                self._abort_target(slot, int(AbortReason.SUPERSEDED), t_s)
            slot.ctrl.follow(traj)
            slot.gen += 1
            slot.pending_disable = pm.then_disable
            if traj.t_end_s > t_end:
                t_end = traj.t_end_s
            if pm.serial:
                slot.serial = pm.serial
                slot.target_m = traj.target_m
                slot.settle_since_s = -1.0
                slot.in_position = False
                slot.peak_error_m = 0.0
        if pm.serial:
            self.active_serial = pm.serial
            self.active_applied_s = t_s
        self.events.record(_EV_APPLIED, t_s, -1, 0, pm.serial, t_end, t_s)
        pm.t_applied_s = t_s
        pm.finish(True)

    def _service_mailbox(self, t_s: float, samples) -> None:
        box = self.mailbox
        while box:
            msg = box.popleft()
            if isinstance(msg, ApplyMove):
                if self.simulated:
                    self._apply_move(msg, t_s)  # simulated time waits: applied exactly now
                else:
                    old = self.pending_move
                    if old is not None:
                        old.finish(False, "superseded by a newer move before it started")  # final: the newer one runs
                    self.pending_move = msg
            else:
                self._command(msg, t_s, samples)

    def _command(self, cmd: Command, t_s: float, samples) -> None:
        """All the axes a command names or none: every refusal is found before anything is applied
        (reset excepted: each axis's own condition decides it). ``cmd.result`` is the outcome per
        axis, so the reply says exactly what happened."""
        targets = self.slots if cmd.axis < 0 else (self.slots[cmd.axis],)
        kind = cmd.kind
        refused = []
        if kind == CommandKind.PLAN:
            # cmd.arg's type is the kind's (see CommandKind). cast() only returns its argument; the
            # quoted type builds no typing object in the tick.
            plan = cast("Callable[[float], ApplyMove | str | None]", cmd.arg)
            result = plan(t_s)  # lockstep planning: time stands still while it runs
            cmd.result = result
            if isinstance(result, ApplyMove):
                self._apply_move(result, t_s)
                cmd.finish(result.ok, result.reason)
            else:
                cmd.finish(result is None, "" if result is None else str(result))
            return
        outcome: dict[str, str] = {}
        cmd.result = outcome
        # Check every axis first.
        if kind == CommandKind.ENABLE:
            faulted = machine_fault_reason(self.slots)
            if faulted:  # the machine is FAULT: no axis is enabled until reset, named or not
                refused.append(faulted)
            elif samples is None:
                refused.append(f"HAL link down ({self.link_error})")
            for slot in targets:
                # INIT with a sample in hand (a lockstep experiment's first tick) enables like
                # DISABLED: the sensor checks judge that sample in this same tick, without grace.
                if slot.state == _INIT and (samples is None or samples[slot.index].seq < 0):
                    refused.append(f"{slot.name} is INIT: no good samples yet")
        elif kind == CommandKind.SELECT:
            for slot in targets:
                if slot.state == _MOVING:
                    refused.append(f"{slot.name} is MOVING: switch controllers at rest")
        elif kind == CommandKind.GAINS:
            for slot in targets:
                if slot.state == _MOVING:
                    refused.append(f"{slot.name} is MOVING: change gains at rest")
        elif kind == CommandKind.OPEN_LOOP and cmd.arg is not None:
            for slot in targets:
                if slot.state != _ENABLED:
                    refused.append(f"{slot.name} is {AxisState(slot.state).name}: open loop starts from an "
                                   "enabled axis at rest")
        if refused and kind != CommandKind.RESET:
            for slot in targets:
                outcome[slot.name] = "unchanged"
        # Then apply to all of them.
        for slot in targets:
            if refused and kind != CommandKind.RESET:
                break
            st = slot.state
            if kind == CommandKind.ENABLE:
                # INIT with a sample in hand enables like DISABLED (see the check above).
                if samples is not None and (st == _DISABLED or (st == _INIT and samples[slot.index].seq >= 0)):
                    slot.ctrl.start(samples[slot.index], t_s)
                    slot.safety.restart_control()
                    slot.gen += 1
                    self._set_state(slot, _ENABLED, t_s)
                    outcome[slot.name] = "enabled"
                else:
                    outcome[slot.name] = "already enabled"
            elif kind == CommandKind.DISABLE:
                # An axis in a controlled stop disables itself at rest (ApplyMove.then_disable).
                if st in (_ENABLED, _MOVING) and not slot.pending_disable:
                    self._disable(slot, t_s, int(AbortReason.DISABLED))
                    outcome[slot.name] = "disabled"
                elif slot.pending_disable:
                    outcome[slot.name] = "stopping, then disabled"
                else:
                    outcome[slot.name] = "unchanged"
            elif kind == CommandKind.RESET:
                if st == _FAULT:
                    before = len(refused)
                    self._reset(slot, t_s, samples, refused)
                    outcome[slot.name] = "reset" if len(refused) == before else "still FAULT"
                else:
                    outcome[slot.name] = "unchanged"
            elif kind == CommandKind.SELECT:
                slot.ctrl.select(cast(ControllerKind, cmd.arg))
                outcome[slot.name] = "selected"
            elif kind == CommandKind.GAINS:
                slot.ctrl.set_gains(cast(ControlGains, cmd.arg))
                outcome[slot.name] = "gains set"
            elif kind == CommandKind.OPEN_LOOP:
                self._open_loop(slot, cmd.arg, t_s, samples)
                outcome[slot.name] = "open loop" if cmd.arg is not None else "closed loop"
        if kind == CommandKind.RESET and samples is not None and not refused:
            self.link_ok = True
            self.overrun_streak = 0
        self.events.record(_EV_COMMAND, t_s, cmd.axis, int(kind), 0, 0.0 if refused else 1.0)
        cmd.finish(not refused, "; ".join(refused))

    def _open_loop(self, slot: AxisSlot, source, t_s: float, samples) -> None:
        """Hand the axis's current to a preset reference (``source.current_at(t)``), or take it back
        (None): the axis then holds where it is, closed loop. Sensors and soft limits stay supervised.
        ``_command`` has refused a hand-over unless every named axis is ENABLED."""
        st = slot.state
        if source is not None:
            slot.ctrl.open_loop = source
            slot.gen += 1
            return
        if slot.ctrl.open_loop is None:
            return
        slot.ctrl.open_loop = None
        if st in (_ENABLED, _MOVING) and samples is not None:
            slot.ctrl.start(samples[slot.index], t_s)  # hold here
            slot.safety.restart_control()
        slot.gen += 1

    def _reset(self, slot: AxisSlot, t_s: float, samples, refused: list[str]) -> None:
        if samples is None:
            refused.append(f"{slot.name}: HAL link still down ({self.link_error})")
            self.events.record(_EV_RESET, t_s, slot.index, 0)
            return
        s = samples[slot.index]
        safety = slot.safety
        # Fresh evidence, not one sample: the pressures' time-filtered state (kept up while in
        # FAULT), a new and plausible position. While it says the condition persists: refused.
        code = safety.check_reset(s, t_s)
        if code:
            refused.append(f"{slot.name}: fault condition persists ({FaultCode(code).label}: "
                           f"{fault_message(code, safety.a, safety.b, safety.detail)})")
            self.events.record(_EV_RESET, t_s, slot.index, 0, 0, safety.a, safety.b)
            return
        slot.fault_code = 0
        slot.fault_detail = ""
        slot.ctrl.start(s, t_s)
        slot.gen += 1
        self.events.record(_EV_RESET, t_s, slot.index, 1)
        self._set_state(slot, _DISABLED, t_s)

    # -- telemetry --------------------------------------------------------------------------------
    def _record(self, t_s: float) -> None:
        ring = self.telemetry
        buf = ring.buffer
        o = ring.row_offset()
        buf[o + _TICK] = self.clock.tick_index
        buf[o + _TS] = t_s
        o += _N_HEAD
        for slot in self.slots:
            ctrl = slot.ctrl
            traj = ctrl.trajectory
            obs = ctrl.observer
            s = slot.sample
            buf[o + _DES_X] = traj.position_m
            buf[o + _X] = ctrl.position_m
            buf[o + _DES_V] = traj.velocity_m_per_s
            buf[o + _V] = obs.velocity_m_per_s
            buf[o + _ACC] = obs.accel_m_per_s2
            buf[o + _FRIC] = obs.coulomb_friction_N
            buf[o + _FORCE] = ctrl.force_N
            if s is not None:
                buf[o + _P_HEAD] = slot.p_head_Pa
                buf[o + _P_ROD] = slot.p_rod_Pa
            buf[o + _CUR] = slot.command.current_A if slot.command.enable else 0.0
            buf[o + _DES_A] = traj.accel_m_per_s2
            buf[o + _COULOMB] = obs.coulomb_param_N
            buf[o + _STATIC_W] = obs.static_weight
            buf[o + _NET_FRIC] = obs.net_friction_N
            buf[o + _OBS_DT] = obs.dt_used_s if obs.stale_ticks == 0 else 0.0
            buf[o + _STATE] = slot.state
            o += _N_AXIS_FIELDS
        ring.commit()

    # -- the loop thread --------------------------------------------------------------------------
    def run(self, until_s: float = math.inf) -> None:
        """Tick until ``request_stop()`` (or loop time ``until_s``); then safe output. The HAL stays
        open: whoever opened it closes it."""
        clock = self.clock
        wait, end = clock.wait_next, clock.end_compute
        limit = self.overrun_limit
        lockstep = self.simulated
        ring = self.telemetry
        self.running = True
        try:
            if clock.ticks == 0:
                clock.start()  # not again: a loop ticked by hand before run() keeps its time
            if ring.anchor is None:  # once, before the first tick: the tick never reads the wall clock
                ring.anchor = anchor_for(None if lockstep else getattr(clock, "t0_ns", None))
            while not self.stop_requested:
                before = clock.overruns
                t = wait()
                if t > until_s:
                    break
                if t >= self.pause_at_s:
                    self._hold_time(t)
                self.tick(t)
                end()
                if clock.overruns != before:
                    self.overrun_streak += 1
                    if self.overrun_streak == limit:
                        self.fault_all(FaultCode.OVERRUN_STREAK, t, float(limit), float(limit))
                else:
                    self.overrun_streak = 0
                if lockstep and ring.backpressure():
                    time.sleep(0.001)  # simulated time: let a slow recorder catch up, lose nothing
        finally:
            self.running = False
            for c in self.commands:
                c.current_A, c.enable = 0.0, False
            self.backend.safe()

    def _hold_time(self, t_s: float) -> None:
        """Lockstep only (the script runner sets ``pause_at_s``): serve the mailbox at ``t_s``
        without advancing until the script step has run, so it lands on this exact tick."""
        self.paused_at_s = t_s
        self.paused = True
        try:
            while self.pause_at_s <= t_s and not self.stop_requested:
                if self.mailbox:
                    try:
                        samples = self.backend.read()
                    except HalError:
                        samples = None
                    self._service_mailbox(t_s, samples)
                time.sleep(0.0002)
        finally:
            self.paused = False

    def request_stop(self) -> None:
        self.stop_requested = True

    # -- off-tick views -----------------------------------------------------------------------------
    def states(self) -> tuple[AxisState, ...]:
        return tuple(AxisState(s.state) for s in self.slots)

    def post(self, msg) -> None:
        self.mailbox.append(msg)

