"""The running daemon: assembles HAL, loop, planner and supervisor, and is the ``RuntimeHandle``.

Threads:

* the **loop thread** runs ``ControlLoop.run`` at real-time priority (``daemon/timing/rt.py``, asked
  for this thread only, after every other thread exists so none inherits it);
* the **main thread** runs the supervisor (``supervisor.py``): events to the log and listeners,
  READY/WATCHDOG/STATUS to systemd, timing summaries, SIGTERM's controlled stop;
* callers of the handle plan on their own threads and post to the loop's mailbox: under
  ``hydrotrack run`` the face thread (``face.py``) on behalf of the companion process, which runs
  Zenoh and the control socket; a script; in-process users (tests, experiments).

Everything a caller may do goes through ``submit_target`` and ``command``; both validate, then
either post to the tick and wait for its answer (a few ms) or return the reason at once.

Targets are taken in the order they arrived: each carries ``arrival_ns`` (stamped where it
arrived, or here on entry), the stamps are kept monotonic like a hybrid logical clock (never
less than one given or seen), and a target stamped before the newest accepted one is refused
``superseded`` under the same lock that accepts, so none queued behind a flood can replace it.
"""

from __future__ import annotations

import itertools
import queue
import sys
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, cast

import hal
from daemon.config import DaemonConfig
from daemon.control.controllers import ControllerKind
from daemon.runtime.api import Event, TargetRequest, TargetResult
from daemon.runtime.faults import FaultCode, fault_message
from daemon.runtime.loop import ControlLoop
from daemon.runtime.mailbox import ApplyMove, Command, CommandKind, Reply
from daemon.runtime.planner import Planner
from daemon.runtime.states import AxisState, machine_state
from daemon.timing.clock import LockstepClock, RealTimeClock
from daemon.timing.rt import RtReport, setup_realtime
from hal import HalBackend

_REPLY_TIMEOUT_S = 1.0
_PLAN_ATTEMPTS = 4


class DaemonError(RuntimeError):
    """Start-up failed (the HAL would not open, or no good samples in time)."""


class Daemon:
    """``RuntimeHandle`` over a ``ControlLoop``; see the module docstring."""

    def __init__(self, cfg: DaemonConfig, backend: HalBackend | None = None, *, source: str = "",
                 telemetry: Callable[[tuple[str, ...]], Any] | None = None) -> None:
        """``telemetry(axes)``: builds the loop's telemetry ring (``hydrotrack run``: one in shared
        memory, ``daemon/runtime/shm_telemetry.py``); None: the in-process ``TelemetryRing``."""
        self.cfg = cfg
        self._telemetry_factory = telemetry
        self.face: Any = None  # hydrotrack run: the companion's FaceLink (daemon/runtime/face.py)
        self.source = source
        self.machine = cfg.machine
        self.axes = tuple(cfg.axes)
        self._backend = backend
        self.loop: ControlLoop | None = None
        self.planner: Planner | None = None
        self.rt_report: RtReport | None = None
        self._thread: threading.Thread | None = None
        self._loop_error: BaseException | None = None
        self._listeners: list[Callable[[Event], None]] = []
        self.outbox: queue.SimpleQueue[Event] = queue.SimpleQueue()  # off-tick events, drained in order
        self._serials = itertools.count(1)
        self.target_ids: dict[int, str] = {}  # serial -> the caller's target id
        self.lockstep = False
        self._order_lock = threading.Lock()   # check order, plan, apply, record: one target at a time
        self._stamp_lock = threading.Lock()
        self._last_stamp_ns = 0
        self.newest_accepted_ns = -1          # arrival stamp of the newest accepted target
        self.newest_accepted_id: str | None = None
        self.superseded = 0                   # targets refused because a newer one was accepted
        self._arrival_clocks: list[Callable[[], int]] = []  # e.g. the Zenoh session's HLC (ns)

    # -- start and stop ---------------------------------------------------------------------------
    @property
    def telemetry(self):
        assert self.loop is not None
        return self.loop.telemetry

    def open(self, before_open: Callable[[HalBackend], object] | None = None) -> None:
        """Open the HAL and build the loop (raises ``DaemonError`` with the reason).

        ``before_open(backend)`` runs once the backend is built and before it touches its devices:
        ``hydrotrack run`` takes its instance lock on the backend's ``endpoint`` there, so a refused
        second daemon never opens the bus or the link (its error propagates as it is)."""
        cfg = self.cfg
        if self._backend is None:
            try:  # the one opener (hal.open_backend): it also starts an emulator the options ask for
                self._backend = hal.open_backend(cfg.hal.backend, list(cfg.axes), cfg.hal.options,
                                                 cfg.sample_period_s, before_open=before_open)
            except hal.HalOpenError as err:
                raise DaemonError(f"HAL backend {cfg.hal.backend!r} did not open: {err}") from None
            except hal.HalError as err:
                raise DaemonError(f"HAL backend {cfg.hal.backend!r}: {err}") from None
        b = self._backend
        if before_open is not None and not b.is_open:
            before_open(b)
        try:
            b.open()  # idempotent: an open backend stays as it is
        except hal.HalError as err:
            raise DaemonError(f"HAL backend {b.name!r} did not open: {err}") from None
        self.lockstep = bool(b.lockstep)
        clock = (LockstepClock(cfg.sample_period_s) if self.lockstep
                 else RealTimeClock(cfg.sample_period_s, cfg.loop.busy_wait_s))
        ring = self._telemetry_factory(tuple(b.axes)) if self._telemetry_factory is not None else None
        self.loop = ControlLoop(cfg, b, clock, telemetry=ring)
        self.planner = Planner(self.loop)

    def start_loop(self, until_s: float = float("inf")) -> None:
        """Start the loop thread (after every other thread: they must not inherit its priority)."""
        loop = self.loop
        assert loop is not None
        sys.setswitchinterval(self.cfg.loop.gil_switch_interval_s)
        ready = threading.Event()

        def body() -> None:
            lc = self.cfg.loop
            if not self.lockstep:
                self.rt_report = setup_realtime(lc.rt_priority, lc.cpus, lc.lock_memory, lc.gc_freeze,
                                                helper_cpus=lc.helper_cpus)
            ready.set()
            try:
                loop.run(until_s)
            except BaseException as exc:  # re-raised; the supervisor reports it and exits non-zero
                self._loop_error = exc
                raise

        self._thread = threading.Thread(target=body, name="hydrotrack-loop", daemon=True)
        self._thread.start()
        ready.wait(5.0)

    @property
    def loop_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def loop_error(self) -> BaseException | None:
        return self._loop_error

    def stop_loop(self, timeout_s: float = 5.0) -> None:
        if self.loop is not None:
            self.loop.request_stop()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def close(self) -> None:
        self.stop_loop()
        if self._backend is not None:
            self._backend.close()

    def controlled_stop(self, timeout_s: float) -> bool:
        """Bring moving axes to rest, disable all; True if every axis was at rest in time."""
        assert self.loop is not None
        deadline = time.monotonic() + timeout_s
        self._post_stop(deadline)
        self.command("disable")
        while time.monotonic() < deadline:
            if all(s not in (AxisState.MOVING, AxisState.ENABLED) for s in self.loop.states()):
                return True
            if not self.loop_alive:
                return False
            time.sleep(0.002)
        return False

    def _post_stop(self, deadline: float) -> None:
        planner = self.planner
        assert planner is not None
        for attempt in range(_PLAN_ATTEMPTS):
            pm, ok, reason = self._plan_and_apply(planner.plan_stop, deadline - time.monotonic(), attempt)
            if pm is None or ok or not (isinstance(pm, ApplyMove) and pm.retry):
                return

    # -- the handle: targets ----------------------------------------------------------------------
    def _apply_time_s(self, attempt: int = 0) -> float:
        """When a plan made now should start: ``target_apply_margin_s`` ahead, doubled per retry
        (a plan that missed its start time was slowed by something; give the next one room)."""
        loop = self.loop
        assert loop is not None
        if self.lockstep:
            return loop.t_s
        return loop.clock.now_s() + self.cfg.loop.target_apply_margin_s * (2 ** attempt)

    def _plan_and_apply(self, plan: Callable[[float], ApplyMove | str | None], timeout_s: float = _REPLY_TIMEOUT_S,
                        attempt: int = 0) -> tuple[ApplyMove | str | None, bool, str]:
        """Plan with ``plan(t_apply_s)`` and have the tick apply it: (plan result, applied, reason).

        Real time: planned here, for a start ``target_apply_margin_s`` ahead, then posted. Lockstep:
        the tick itself plans, at its own time, while simulated time waits (deterministic).
        """
        planner = self.planner
        assert planner is not None
        with planner.lock:
            if self.lockstep:
                cmd = Command(CommandKind.PLAN, arg=plan)
                self._post_and_wait(cmd, timeout_s)
                # a PLAN command's result is what plan() returned
                result = cast("ApplyMove | str | None", cmd.result)
                return result, cmd.ok and isinstance(result, ApplyMove), cmd.reason
            pm = plan(self._apply_time_s(attempt))
            if not isinstance(pm, ApplyMove):
                return pm, False, "" if pm is None else pm
            self._post_and_wait(pm, timeout_s)
            return pm, pm.ok, pm.reason

    def _post_and_wait(self, msg: Reply, timeout_s: float = _REPLY_TIMEOUT_S) -> Reply:
        loop = self.loop
        assert loop is not None
        loop.post(msg)
        deadline = time.monotonic() + max(timeout_s, 0.0)
        while not msg.done:
            if time.monotonic() > deadline or not self.loop_alive:
                msg.finish(False, "the control loop did not answer in time")
                break
            time.sleep(0.0005)
        return msg

    def add_arrival_clock(self, now_ns: Callable[[], int]) -> None:
        """Another clock that stamps targets before they reach here (the Zenoh session's HLC):
        stamps given here are never below it, so a target through the control socket is ordered
        after a Zenoh put that arrived before it, even one whose sender's clock runs ahead."""
        self._arrival_clocks.append(now_ns)

    def remove_arrival_clock(self, now_ns: Callable[[], int]) -> None:
        if now_ns in self._arrival_clocks:
            self._arrival_clocks.remove(now_ns)

    def arrival_ns(self, observed_ns: int | None = None) -> int:
        """A stamp for a target arriving now (wall-clock ns, strictly above every stamp given or
        ``observed_ns`` seen: a clock step back or a peer's clock ahead cannot reorder arrivals)."""
        others = []
        for clock in list(self._arrival_clocks):
            try:
                others.append(clock())
            except Exception:  # noqa: BLE001 - a closing session: its clock no longer counts
                continue
        with self._stamp_lock:
            t = max(time.time_ns(), *others) if others else time.time_ns()
            last = self._last_stamp_ns
            if observed_ns is not None and observed_ns > last:
                last = observed_ns
            if t <= last:
                t = last + 1
            self._last_stamp_ns = t
            return t

    def _observe_stamp(self, stamp_ns: int) -> None:
        with self._stamp_lock:
            if stamp_ns > self._last_stamp_ns:
                self._last_stamp_ns = stamp_ns

    def submit_target(self, request: TargetRequest) -> TargetResult:
        arrival = request.arrival_ns
        if arrival is None:
            arrival = self.arrival_ns()
        else:
            self._observe_stamp(arrival)
        with self._order_lock:
            if arrival < self.newest_accepted_ns:
                self.superseded += 1
                return self._rejected(request, f"superseded: target {self.newest_accepted_id!r} arrived "
                                               f"{(self.newest_accepted_ns - arrival) * 1e-6:.3f} ms after this one "
                                               "and was accepted first", superseded=True)
            result = self._submit_in_order(request)
            if result.accepted:
                self.newest_accepted_ns = arrival
                self.newest_accepted_id = request.target_id
            return result

    def _submit_in_order(self, request: TargetRequest) -> TargetResult:
        loop, planner = self.loop, self.planner
        if loop is None or planner is None or not self.loop_alive:
            return self._rejected(request, "the daemon is not running")
        serial = next(self._serials)
        self.target_ids[serial] = request.target_id
        was_moving = any(s.state == AxisState.MOVING for s in loop.slots)
        reason = "no attempt"
        for attempt in range(_PLAN_ATTEMPTS):
            pm, ok, reason = self._plan_and_apply(lambda t: planner.plan_target(request, t, serial), attempt=attempt)
            if ok:
                assert isinstance(pm, ApplyMove)
                duration = max(t.t_end_s for t in pm.trajectories) - pm.t_apply_s
                result = TargetResult(True, "", was_moving, duration)
                t0_ns = getattr(loop.clock, "t0_ns", None)  # real time only: simulated time has none
                self.outbox.put(Event("accepted", pm.t_apply_s, request.target_id, None,
                                      {"positions_m": dict(request.positions_m), "planned_duration_s": duration,
                                       "replanned": was_moving,
                                       # CLOCK_MONOTONIC of the tick that applied the move (the
                                       # target-to-tick latency benchmark reads it): the planned
                                       # start, or later if the plan reached the tick late.
                                       "t_apply_mono_s": None if t0_ns is None else t0_ns * 1e-9 + pm.t_applied_s,
                                       # ... and when its planning started (_apply_time_s): the
                                       # network and the face before, planning and the tick after.
                                       "t_plan_mono_s": None if t0_ns is None else (
                                           t0_ns * 1e-9 + pm.t_apply_s
                                           - self.cfg.loop.target_apply_margin_s * (2 ** attempt)),
                                       "late_ms": round((pm.t_applied_s - pm.t_apply_s) * 1e3, 3)}))
                if was_moving:
                    self.outbox.put(Event("replanned", pm.t_apply_s, request.target_id))
                return result
            if not (isinstance(pm, ApplyMove) and pm.retry):
                break  # refused on its merits, not by a race with the tick: do not retry
        self.target_ids.pop(serial, None)
        return self._rejected(request, reason)

    def _rejected(self, request: TargetRequest, reason: str, superseded: bool = False) -> TargetResult:
        t = self.loop.t_s if self.loop is not None else 0.0
        data: dict[str, Any] = {"reason": reason}
        if superseded:
            data["superseded"] = True
        self.outbox.put(Event("rejected", t, request.target_id, None, data))
        return TargetResult(False, reason, superseded=superseded)

    # -- the handle: commands ---------------------------------------------------------------------
    def _axis_index(self, args: Mapping[str, Any]) -> int:
        axis = args.get("axis")
        if axis in (None, "", "all"):
            return -1
        if axis not in self.axes:
            raise ValueError(f"unknown axis {axis!r}; configured: {', '.join(self.axes)}")
        return self.axes.index(axis)

    def command(self, name: str, args: Mapping[str, Any] | None = None) -> dict[str, Any]:
        args = dict(args or {})
        try:
            if name == "status":
                return {"ok": True, **self.status()}
            if name == "gains":
                return {"ok": True, "gains": self.gains()}
            if name == "config":
                return {"ok": True, "config": self.cfg.model_dump(mode="json"), "source": self.source}
            if self.loop is None or not self.loop_alive:
                return {"ok": False, "error": "the daemon is not running"}
            axis = self._axis_index(args)
            if name == "enable":
                return self._run_command(Command(CommandKind.ENABLE, axis))
            if name == "disable":
                if any(s.state == AxisState.MOVING for s in self.loop.slots):
                    self._post_stop(time.monotonic() + _REPLY_TIMEOUT_S)  # moving axes stop smoothly first
                return self._run_command(Command(CommandKind.DISABLE, axis))
            if name == "reset":
                self.loop.backend.reset_faults()  # the devices' own latched faults first (off the tick)
                return self._run_command(Command(CommandKind.RESET, axis))
            if name == "controller":
                kind = args.get("kind")  # case-sensitive, as on every face ("PD" is refused)
                if kind not in {k.value for k in ControllerKind}:
                    return {"ok": False, "error": f"controller kind must be one of {[k.value for k in ControllerKind]}"}
                return self._run_command(Command(CommandKind.SELECT, axis, ControllerKind(kind)))
        except ValueError as err:
            return {"ok": False, "error": str(err)}
        return {"ok": False, "error": f"unknown command {name!r}; known: enable, disable, reset, controller, "
                                      "status, gains, config"}

    def _run_command(self, cmd: Command) -> dict[str, Any]:
        """``axes``: what the command did to each axis it named (``enabled``, ``unchanged``, ...):
        a refused command changed none of them (reset excepted, see ``ControlLoop._command``)."""
        self._post_and_wait(cmd)
        out: dict[str, Any] = {"ok": cmd.ok, "axes": dict(cmd.result) if isinstance(cmd.result, dict) else {},
                               "states": self.axis_states()}
        if not cmd.ok:
            out["error"] = cmd.reason
        return out

    # -- the handle: views ------------------------------------------------------------------------
    def axis_states(self) -> dict[str, str]:
        assert self.loop is not None
        return {s.name: AxisState(s.state).name for s in self.loop.slots}

    def gains(self) -> dict[str, Any]:
        assert self.loop is not None
        out = {}
        for s in self.loop.slots:
            g = s.ctrl.controller.gains
            out[s.name] = {"kind": g.kind.value, "k1_mA_per_m": g.k1_A_per_m * 1e3,
                           "k2_mA_per_m_per_s": g.k2_A_per_m_per_s * 1e3,
                           "k3_mA_per_m_per_s2": g.k3_A_per_m_per_s2 * 1e3,
                           "threshold_current_mA": g.threshold_current_A * 1e3,
                           "current_limit_mA": g.current_limit_A * 1e3}
        return out

    def active_faults(self) -> list[dict[str, Any]]:
        assert self.loop is not None
        out = []
        for s in self.loop.slots:
            if s.state == AxisState.FAULT:
                out.append({"axis": s.name, "code": FaultCode(s.fault_code).label,
                            "message": fault_message(s.fault_code, s.fault_a, s.fault_b, s.fault_detail),
                            "t_s": s.fault_t_s, "t_mono_s": s.fault_mono_s})
        return out

    def status(self) -> dict[str, Any]:
        loop = self.loop
        if loop is None:
            return {"machine": self.machine, "state": "INIT", "running": False}
        states = loop.states()
        clock = loop.clock
        axes = {}
        for s in loop.slots:
            c = s.ctrl
            axes[s.name] = {"state": AxisState(s.state).name, "position_m": c.position_m,
                            "desired_position_m": c.trajectory.position_m, "current_mA": s.command.current_A * 1e3,
                            "controller": c.kind.value, "target_id": self.target_ids.get(s.serial),
                            # The valve held at its null until the position reading changes (rest_guard):
                            # true for long means a rod that did not spring back, or a frozen sensor.
                            "rest_probe": c.guard.probing}
        return {
            "machine": self.machine, "state": machine_state(states).name, "running": self.loop_alive,
            "lockstep": self.lockstep, "t_s": loop.t_s, "axes": axes, "faults": self.active_faults(),
            "targets": {"newest_accepted_id": self.newest_accepted_id, "superseded": self.superseded},
            # the wall-clock anchor of loop time (daemon/timing/anchor.py): t_s + loop_start_utc_ns = UTC
            "time": None if loop.telemetry.anchor is None else loop.telemetry.anchor.as_json(),
            "loop": {"ticks": clock.ticks, "overruns": clock.overruns, "skipped_deadlines": clock.skipped_deadlines,
                     "wake_latency_us": clock.wake_latency.snapshot(), "compute_time_us": clock.compute_time.snapshot(),
                     "hal_errors": loop.hal_errors},
            "hal": {"backend": loop.backend.name, **({"counters": dict(loop.backend.counters)}
                                                     if loop.backend.counters else {})},
            "config_file": self.source,  # which file the daemon runs on (daemon/config_locate.py)
            # hydrotrack run: the companion process that serves Zenoh and the control socket
            **({"face": self.face.status()} if self.face is not None else {}),
        }

    def add_event_listener(self, callback: Callable[[Event], None]) -> None:
        self._listeners.append(callback)

    def remove_event_listener(self, callback: Callable[[Event], None]) -> None:
        if callback in self._listeners:
            self._listeners.remove(callback)

    @property
    def listeners(self) -> list[Callable[[Event], None]]:
        return self._listeners
